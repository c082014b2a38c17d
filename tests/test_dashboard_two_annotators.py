"""Two annotators in two browsers (real Chromium, each its own cookies) label the same steps differently with the
keyboard: each browser keeps its annotator in a cookie (a second tab starts with it), every tab's step panel shows
both annotators' labels, and the evaluation report shows their agreement and scores the adjudicated labels."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from guider_viz import cli
from guider_viz.annotations.agreement import AGREE_S
from guider_viz.dashboard.app import Dashboard, TabView, dashboard_options
from guider_viz.web.annotator_cookie import ANNOTATOR_COOKIE, encoded

from browser import browser, free_port
from conftest import wait_for

TEA = "making_tea_trial1"  # 2 steps
VIEWPORT = {"width": 1280, "height": 800}


@pytest.fixture
def dashboard(sample_dir: Path, tmp_path: Path):
    options = dashboard_options(
        [sample_dir / TEA], "127.0.0.1", free_port(), None, tmp_path / "labels.sqlite", tmp_path / "cache"
    )
    d = Dashboard([sample_dir / TEA], options)
    yield d
    d.stop()


def open_tab(dashboard: Dashboard, context) -> tuple:
    """A new page of ``context`` on the dashboard and its TabView, once the page shows the tab's id."""
    known = {id(t) for t in dashboard.tabs()}
    page = context.new_page()
    page.goto(dashboard.url)
    page.wait_for_selector("text=Timeline", timeout=180_000)
    tab: TabView = wait_for(lambda: next((t for t in dashboard.tabs() if id(t) not in known), None), what="a tab")
    page.wait_for_selector(f"[data-guider-tab='{tab.tab_id}']", state="attached", timeout=180_000)
    return page, tab


def annotator_field(page):
    """The "annotator" text field (viser's text inputs have no label element for them)."""
    return page.locator(
        "xpath=//p[normalize-space(.)='annotator']/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input"
    )


def choose_annotator(page, tab: TabView, name: str) -> None:
    annotator_field(page).fill(name)
    annotator_field(page).blur()  # keys typed into the field are the field's
    wait_for(lambda: tab._panel is not None and tab._panel.trial.annotator == name, what=f"{name}'s panel")
    wait_for(
        lambda: any(c["name"] == ANNOTATOR_COOKIE and c["value"] == encoded(name) for c in page.context.cookies()),
        what=f"{name} in the cookie",
    )


def at_step(tab: TabView, index: int, t_ns: int) -> None:
    """The playhead at ``t_ns`` (the slider's place) and the step's candidates drawn."""
    tab._timeline.seek(t_ns)
    wait_for(
        lambda: tab._panel._index == index and tab._panel._view is not None and tab._panel._view.replay is not None,
        what=f"step {index + 1}'s candidates",
    )


def press(page, tab: TabView, key: str, confirmation: str) -> None:
    page.keyboard.press(key)
    wait_for(lambda: confirmation in tab._panel.message.content, what=f"{key}: {confirmation}")


def test_two_browsers_label_as_two_annotators_and_the_report_shows_their_agreement(
    dashboard, sample_dir, tmp_path, monkeypatch
):
    with browser() as b:
        ann_context, bob_context = b.new_context(viewport=VIEWPORT), b.new_context(viewport=VIEWPORT)
        ann, ann_tab = open_tab(dashboard, ann_context)
        bob, bob_tab = open_tab(dashboard, bob_context)
        choose_annotator(ann, ann_tab, "ann")
        choose_annotator(bob, bob_tab, "bob b.")  # a name the cookie must encode
        second, second_tab = open_tab(dashboard, ann_context)  # the same browser: it starts as ann
        assert second_tab.annotator == second_tab.annotator_field.value == "ann"
        second.close()
        trial = ann_tab._panel.trial
        windows = trial.windows()
        truth = {s.index: s for s in trial.labels().steps}  # the ground truth, shown until edited

        # step 1: both move the first grasp to about the ground truth's, a frame apart (agreement)
        grasp = truth[0].first_grasp_ns
        start = ann_tab._timeline.t_ns
        first_event = min(t for t, _ in ann_tab._timeline._events() if t > start + 1_000_000)
        ann.keyboard.press("]")  # the first event: step 1's trigger or its suggested trigger, whichever is first
        wait_for(lambda: ann_tab._timeline.t_ns == first_event, what="ann at the first event")
        assert abs(first_event - windows[0].trigger_ns) < 500_000_000
        at_step(ann_tab, 0, grasp - 1_000_000_000)
        suggested = wait_for(ann_tab._suggested_events, what="step 1's suggestions")  # ] and [ stop at them too
        first = min(t for t, _ in suggested)
        ann_tab._timeline.seek(first - 2_000_000)
        ann.keyboard.press("]")
        wait_for(lambda: ann_tab._timeline.t_ns == first, what="the playhead at the first suggestion")
        ann_tab._timeline.seek(grasp - 1_000_000_000)
        ann.keyboard.press("Shift+ArrowRight")
        wait_for(lambda: ann_tab._timeline.t_ns == grasp, what="one second on")
        press(ann, ann_tab, "g", "first grasp saved")
        at_step(bob_tab, 0, grasp)
        bob.keyboard.press("ArrowRight")
        wait_for(lambda: bob_tab._timeline.t_ns > grasp, what="one frame on")
        press(bob, bob_tab, "g", "first grasp saved")

        # step 2: different targets (flagged)
        at_step(ann_tab, 1, windows[1].trigger_ns + 1_000_000_000)
        at_step(bob_tab, 1, windows[1].trigger_ns + 1_000_000_000)
        candidates = ann_tab._panel._view.replay.candidates
        other = next(k for k, c in enumerate(candidates) if c.object_id != candidates[0].object_id)  # another object
        assert other < 9
        press(ann, ann_tab, "1", "true target")
        press(bob, bob_tab, str(other + 1), "true target")

        # each tab's panel shows both annotators of its step (the other's write found by polling the store)
        table = wait_for(
            lambda: (lambda c: c if "bob b." in c and "**flagged**" in c else None)(ann_tab._panel.annotators.content),
            what="bob's labels in ann's panel",
        )
        assert "ann (you)" in table and "same target: **no**" in table
        ann.locator("td", has_text="bob b.").first.wait_for(timeout=120_000)  # the table in ann's page
        at_step(bob_tab, 0, grasp)
        wait_for(lambda: "agreed" in bob_tab._panel.annotators.content, what="step 1 agreed in bob's panel")

    monkeypatch.setenv("GUIDER_VIZ_CACHE", str(tmp_path / "cache"))  # the dashboard's replays
    db = str(dashboard.store.path)
    runs = {}
    for name, extra in (("adjudicated", []), ("reviewed", ["--reviewer", "ann"])):
        out = tmp_path / name
        args = ["evaluate", str(sample_dir / TEA), "--db", db, "--out", str(out), "--estimator", "all", *extra]
        assert cli.main(args) == 0
        runs[name] = out

    def statuses(run: str) -> list[set[str]]:
        """Each step's statuses (one per estimator), in step order."""
        rows = list(csv.DictReader(io.StringIO((runs[run] / "steps.csv").read_text())))
        return [{r["status"] for r in rows if r["step"] == step} for step in dict.fromkeys(r["step"] for r in rows)]

    first, flagged = statuses("adjudicated")
    assert first == {"ok"} and all(s.startswith("unlabelled") for s in flagged)  # a flagged step is unlabelled
    assert statuses("reviewed") == [{"ok"}, {"ok"}]  # ann's labels decide both steps
    agreement = json.loads((runs["adjudicated"] / "agreement.json").read_text())
    assert agreement["annotators"] == ["ann", "bob b."] and agreement["flagged"] == 1
    assert agreement["target"]["kappa"] == pytest.approx(1 / 3)  # one step the same object, one not
    assert 0 < agreement["first_grasp_s"]["max"] < AGREE_S and agreement["trigger_s"]["max"] == 0.0  # a frame
    page = (runs["adjudicated"] / "report.html").read_text()
    assert page.index('id="agreement"') < page.index("<h2>Comparison</h2>") and "Cohen kappa 0.333" in page
