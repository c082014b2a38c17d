"""Keyboard shortcuts and the belief plot as a timeline: the guard's page script, real viser, Chromium, SQLite."""

from __future__ import annotations

import sqlite3
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import viser

from guider_viz.dashboard.app import Dashboard, DashboardOptions
from guider_viz.dashboard.guard import DashboardGuard
from guider_viz.dashboard.keyboard import ACTION_PATH, HEADER, KEYS, SCRIPT_PATH, KeyChannel, TabKeys

from browser import browser, free_port
from conftest import wait_for

VIEWPORT = {"width": 1280, "height": 800}


def get(url: str, headers: dict[str, str] | None = None):
    """Status, headers (an email.message.Message: repeated headers kept) and body of ``GET url``."""
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=30) as answer:
            return answer.status, answer.headers, answer.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers, exc.read()


@pytest.fixture()
def guarded():
    """A real viser server behind a guard with a key channel; one tab registered that records its requests."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    channel = KeyChannel()
    guard = DashboardGuard(server.get_port(), "127.0.0.1", free_port(), extension=channel)
    seen: list[dict[str, str]] = []
    tab, marker = channel.register(lambda params: seen.append(dict(params)) or "done")
    yield guard, channel, tab, marker, seen
    guard.stop()
    server.stop()


def test_the_page_gets_the_script_and_keeps_its_security_headers(guarded):
    guard, *_ = guarded
    status, headers, body = get(guard.url + "/")
    assert status == 200 and f'<script src="{SCRIPT_PATH}" defer></script></head>'.encode() in body
    assert headers["Content-Security-Policy"] == "frame-ancestors 'none'" and headers["X-Frame-Options"] == "DENY"
    assert headers.get_all("Content-Length") == [str(len(body))]
    status, headers, script = get(guard.url + SCRIPT_PATH)
    assert status == 200 and headers["Content-Type"].startswith("text/javascript")
    assert b"__KEYS__" not in script and b'"shift+right"' in script and headers["X-Content-Type-Options"] == "nosniff"


def test_an_action_needs_the_header_the_tab_id_and_the_guards_checks(guarded):
    guard, _, tab, marker, seen = guarded
    assert f'"{tab}"' in marker
    assert get(f"{guard.url}{ACTION_PATH}?tab={tab}&key=t")[0] == 403  # no header: a foreign page's <img>
    assert get(f"{guard.url}{ACTION_PATH}?tab=guessed&key=t", {HEADER: "1"})[0] == 404
    foreign = {HEADER: "1", "Origin": "http://evil.example"}
    assert get(f"{guard.url}{ACTION_PATH}?tab={tab}&key=t", foreign)[0] == 403
    assert seen == []
    status, headers, body = get(f"{guard.url}{ACTION_PATH}?tab={tab}&key=t", {HEADER: "1"})
    assert (status, body) == (200, b"done\n") and headers["Cache-Control"] == "no-store"
    assert seen == [{"tab": tab, "key": "t"}]


def test_the_token_guards_actions_too():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    channel = KeyChannel()
    guard = DashboardGuard(server.get_port(), "127.0.0.1", free_port(), token="s3cret", extension=channel)
    try:
        tab, _ = channel.register(lambda params: "done")
        assert get(f"{guard.url}{ACTION_PATH}?tab={tab}&key=t", {HEADER: "1"})[0] == 401
        assert (
            get(f"{guard.url}{ACTION_PATH}?tab={tab}&key=t", {HEADER: "1", "Cookie": "guider_viz_token=s3cret"})[0]
            == 200
        )
    finally:
        guard.stop()
        server.stop()


def test_requests_a_tab_cannot_act_on_are_answered_with_the_reason():
    opened = []
    keys = TabKeys(lambda: None, lambda: None, lambda name, step: opened.append((name, step)) or "ok")
    assert keys({"key": "t"}) == "no recording shown"
    assert keys({"key": "q"}).startswith("no shortcut") and "q" not in KEYS
    assert keys({"plot": "p_k(t) of this step", "x": "0.5"}) == "no recording shown"
    assert keys({"open": "1"}) == "the link names no recording" and keys({}) == "nothing asked"
    assert keys({"key": "right", "count": "0"}) == keys({"key": "right", "count": "x"}) == "count must be 1 to 1000"
    assert keys({"key": "right", "count": "3"}) == "no recording shown"
    assert keys({"open": "1", "recording": "a", "step": "2"}) == "ok"
    keys({"open": "1", "recording": "a", "step": "-1"})
    assert opened == [("a", 2), ("a", None)]


# -- in the browser --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dashboard(sample_dir: Path, tmp_path_factory):
    folder = tmp_path_factory.mktemp("keyboard")
    paths = [sample_dir / "fetching_medicine_trial1", sample_dir / "making_tea_trial1"]
    d = Dashboard(
        paths, DashboardOptions(port=free_port(), db_path=folder / "labels.sqlite", cache_dir=folder / "cache")
    )
    yield d
    d.stop()


def open_tab(dashboard: Dashboard, b, query: str = ""):
    """A new page on the dashboard (address + ``query``) and the TabView it created, once its step is computed."""
    known = {id(t) for t in dashboard.tabs()}
    page = b.new_page(viewport=VIEWPORT)
    page.goto(dashboard.url + query)
    page.wait_for_selector("text=Timeline", timeout=180_000)
    tab = wait_for(lambda: next((t for t in dashboard.tabs() if id(t) not in known), None), what="a new tab")
    page.wait_for_selector(f"[data-guider-tab='{tab.tab_id}']", state="attached", timeout=180_000)
    return page, tab


def computed(tab) -> bool:
    panel = tab._panel
    return panel is not None and panel._view is not None and panel._view.replay is not None


def stored_step(dashboard: Dashboard, fingerprint: str, index: int) -> dict:
    with sqlite3.connect(dashboard.store.path) as db:
        db.row_factory = sqlite3.Row
        row = db.execute(
            "SELECT * FROM steps WHERE fingerprint = ? AND step_index = ?", (fingerprint, index)
        ).fetchone()
        return dict(row) if row else {}


def test_a_whole_step_labelled_with_the_keyboard_only(dashboard):
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        trial = tab._panel.trial
        window = trial.windows()[0]
        frames = tab._timeline._frames
        page.keyboard.press("]")  # the first event after the start: step 1's trigger
        wait_for(lambda: tab._timeline.t_ns == window.trigger_ns, what="the playhead at the trigger")
        page.keyboard.press("t")
        wait_for(
            lambda: stored_step(dashboard, trial.fingerprint, 0).get("trigger_ns") == window.trigger_ns,
            what="the trigger in SQLite",
        )
        wait_for(lambda: computed(tab) and tab._panel._index == 0, what="the step's candidates")
        candidates = tab._panel._view.replay.candidates
        page.keyboard.press("2" if len(candidates) > 1 else "1")
        rank = 2 if len(candidates) > 1 else 1
        wait_for(
            lambda: (
                stored_step(dashboard, trial.fingerprint, 0).get("target_candidate_id")
                == candidates[rank - 1].candidate_id
            ),
            what="the true target in SQLite",
        )
        for _ in range(4):
            page.keyboard.press("Shift+ArrowRight")
        expected = window.trigger_ns + 4 * 10**9
        wait_for(lambda: tab._timeline.t_ns == expected, what="four seconds on")
        for _ in range(3):
            page.keyboard.press("ArrowRight")
        for _ in range(3):
            expected = int(frames[frames > expected + 1_000_000][0])
        wait_for(lambda: tab._timeline.t_ns == expected, what="three frames on")
        page.keyboard.press("ArrowLeft")
        expected = int(frames[frames < expected - 1_000_000][-1])
        wait_for(lambda: tab._timeline.t_ns == expected, what="one frame back")
        page.keyboard.press("g")
        wait_for(
            lambda: stored_step(dashboard, trial.fingerprint, 0).get("first_grasp_ns") == expected,
            what="the first grasp in SQLite",
        )
        page.keyboard.press("z")
        wait_for(
            lambda: stored_step(dashboard, trial.fingerprint, 0).get("first_grasp_ns") != expected, what="the undo"
        )
        page.keyboard.press("g")
        wait_for(
            lambda: stored_step(dashboard, trial.fingerprint, 0).get("first_grasp_ns") == expected, what="the redo"
        )
        step = stored_step(dashboard, trial.fingerprint, 0)
        assert (step["trigger_ns"], step["target_candidate_id"], step["first_grasp_ns"]) == (
            window.trigger_ns,
            candidates[rank - 1].candidate_id,
            expected,
        )
        page.keyboard.press("[")  # back to the previous event, whatever it is: earlier than the grasp
        wait_for(lambda: tab._timeline.t_ns < expected, what="the previous event")
        page.keyboard.press(" ")
        wait_for(lambda: tab._timeline._playing.is_set(), what="playing")
        page.keyboard.press(" ")
        wait_for(lambda: not tab._timeline._playing.is_set(), what="paused")


def test_keys_typed_into_a_text_field_do_nothing_and_the_help_lists_the_keys(dashboard):
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        trial = tab._panel.trial
        before = stored_step(dashboard, trial.fingerprint, 1)
        page.evaluate("() => { const i = document.createElement('input'); i.id = 'notes'; document.body.prepend(i); }")
        t = tab._timeline.t_ns
        page.locator("#notes").type("tg] z?")
        assert page.locator("#notes").input_value() == "tg] z?"
        assert page.locator("#guider-viz-help").count() == 0
        page.locator("#notes").blur()
        page.keyboard.press("?")
        help_box = page.locator("#guider-viz-help")
        help_box.wait_for(state="visible", timeout=30_000)
        for text in ("first grasp here", "trigger here", "one second back / forward", "undo", "the step's suggestions"):
            assert text in help_box.inner_text()
        page.keyboard.press("Escape")
        help_box.wait_for(state="hidden", timeout=30_000)
        assert tab._timeline.t_ns == t and stored_step(dashboard, trial.fingerprint, 1) == before
        page.keyboard.press("a")  # the step panel's "accept suggestion": its answer in the status line
        wait_for(lambda: "suggestion" in tab._panel.message.content, what="the suggestion's answer")


def test_a_click_and_a_drag_in_the_belief_plot_move_the_playhead(dashboard):
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        window = tab._panel.trial.windows()[0]
        tab._timeline.seek(window.trigger_ns + 10**9)
        wait_for(
            lambda: computed(tab) and tab._panel._index == 0 and tab._panel.plot.time_at(0.5) is not None,
            what="the step's belief plot",
        )
        plot = tab._panel.plot
        labels = [s["label"] for s in plot._plot.series]
        assert {"now", "t0", "t_s", "TCP", "t_g"} <= set(labels)
        area = page.locator(".uplot", has=page.locator(".u-title", has_text=plot.title)).locator(".u-over")
        area.scroll_into_view_if_needed()
        box = area.bounding_box()
        area.click(position={"x": 0.25 * box["width"], "y": box["height"] / 2})
        expected = plot.time_at(0.25)
        wait_for(lambda: abs(tab._timeline.t_ns - expected) < 5_000_000, what="the playhead at the click")
        box = area.bounding_box()
        page.mouse.move(box["x"] + 0.2 * box["width"], box["y"] + box["height"] / 2)
        page.mouse.down()
        for f in np.linspace(0.2, 0.7, 6):
            page.mouse.move(box["x"] + f * box["width"], box["y"] + box["height"] / 2)
        page.mouse.up()
        expected = plot.time_at(0.7)
        wait_for(lambda: abs(tab._timeline.t_ns - expected) < 5_000_000, what="the playhead at the end of the drag")


def test_every_estimators_belief_is_shown_together(dashboard):
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        wait_for(lambda: computed(tab), what="the step's replay")
        page.get_by_text("p_k(t) of every estimator").click()
        others = [e for e in tab._panel.trial.config.estimators if e != tab._panel.estimator.value]
        wait_for(lambda: set(tab._panel._other_plots) == set(others), what="one plot per other estimator")
        for name in others:
            page.locator(".u-title", has_text=f"p_k(t) · {name}").wait_for(timeout=180_000)
        plot = tab._panel._other_plots[others[0]]
        wait_for(lambda: plot.time_at(0.5) is not None, what="a small multiple with its belief")
        area = page.locator(".uplot", has=page.locator(".u-title", has_text=plot.title)).locator(".u-over")
        area.scroll_into_view_if_needed()
        box = area.bounding_box()
        area.click(position={"x": 0.6 * box["width"], "y": box["height"] / 2})
        expected = plot.time_at(0.6)
        wait_for(lambda: abs(tab._timeline.t_ns - expected) < 5_000_000, what="the playhead at the click")
