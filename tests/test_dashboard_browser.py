"""The dashboard in a real browser: a real viser server, Debian's headless Chromium, a real SQLite store."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from guider_viz.dashboard.app import Dashboard, DashboardOptions

from browser import browser, free_port
from conftest import wait_for

VIEWPORT = {"width": 1280, "height": 800}
PANEL_PX = 420  # the GUI panel on the right; the 3D canvas is the rest


@pytest.fixture(scope="module")
def dashboard(sample_dir: Path, tmp_path_factory):
    folder = tmp_path_factory.mktemp("dashboard")
    paths = [sample_dir / "fetching_medicine_trial1", sample_dir / "making_tea_trial1"]
    d = Dashboard(
        paths, DashboardOptions(port=free_port(), db_path=folder / "labels.sqlite", cache_dir=folder / "cache")
    )
    yield d
    d.stop()


def open_tab(dashboard: Dashboard, b):
    """A new page on the dashboard and the server-side TabView it created, once its step is computed."""
    known = {id(t) for t in dashboard.tabs()}
    page = b.new_page(viewport=VIEWPORT)
    page.goto(dashboard.url)
    page.wait_for_selector("text=Timeline", timeout=180_000)  # a busy 2-core machine: the first tab is slow
    tab = wait_for(lambda: next((t for t in dashboard.tabs() if id(t) not in known), None), what="a new tab")
    wait_for(lambda: tab._panel is not None and "candidates" in tab._panel.metrics.content, what="the step's replay")
    return page, tab


def canvas(page) -> np.ndarray:
    shot = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)
    return shot[:, : shot.shape[1] - PANEL_PX]


def stored_step(dashboard: Dashboard, fingerprint: str, index: int) -> dict:
    with sqlite3.connect(dashboard.store.path) as db:
        db.row_factory = sqlite3.Row
        row = db.execute(
            "SELECT * FROM steps WHERE fingerprint = ? AND step_index = ?", (fingerprint, index)
        ).fetchone()
        return dict(row) if row else {}


def test_canvas_renders_the_robot(dashboard):
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        time.sleep(2.0)
        with_robot = canvas(page)
        assert with_robot.std() > 20, "the 3D canvas is blank"
        tab._scene.robot_frame.visible = False
        time.sleep(2.0)
        without_robot = canvas(page)
        changed = np.abs(with_robot.astype(int) - without_robot.astype(int)).max(axis=2) > 40
        assert changed.mean() > 0.01, "hiding the robot changed nothing: it was not drawn"
        tab._scene.robot_frame.visible = True


def test_labelling_through_the_gui_lands_in_sqlite_and_updates_metrics(dashboard):
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        trial = tab._panel.trial
        window = trial.windows()[0]
        tab._timeline.seek(window.trigger_ns + 30_000_000_000)
        wait_for(lambda: tab._panel._index == 0, what="the playhead in step 1")
        before = tab._panel.metrics.content
        t_click = tab._timeline.t_ns
        page.get_by_role("button", name="first grasp here").click()
        wait_for(
            lambda: stored_step(dashboard, trial.fingerprint, 0).get("first_grasp_ns") == t_click,
            what="the label in SQLite",
        )
        wait_for(lambda: tab._panel.metrics.content != before, what="the metrics panel to change")
        human_s = (t_click - tab._panel._view.replay.start_ns) / 1e9
        assert f"human time: {human_s:.2f} s" in tab._panel.metrics.content
        page.get_by_role("button", name="undo").click()
        wait_for(
            lambda: stored_step(dashboard, trial.fingerprint, 0).get("first_grasp_ns") != t_click,
            what="the undo in SQLite",
        )


def test_two_tabs_labelling_different_steps_lose_nothing(dashboard):
    with browser() as b:
        page_a, tab_a = open_tab(dashboard, b)
        page_b, tab_b = open_tab(dashboard, b)
        trial = tab_a._panel.trial
        w0, w1 = trial.windows()[:2]
        last = {}
        for i in range(4):
            t_a, t_b = w0.trigger_ns + (20 + i) * 10**9, w1.trigger_ns + (20 + i) * 10**9
            tab_a._timeline.seek(t_a)
            tab_b._timeline.seek(t_b)
            wait_for(lambda: tab_a._panel._index == 0 and tab_b._panel._index == 1, what="both playheads placed")
            last = {0: tab_a._timeline.t_ns, 1: tab_b._timeline.t_ns}
            # force: two pages redrawing at once on a busy machine may never look "stable" to Playwright
            page_a.get_by_role("button", name="first grasp here").click(no_wait_after=True, force=True)
            page_b.get_by_role("button", name="first grasp here").click(no_wait_after=True, force=True)
            wait_for(
                lambda last=last: all(
                    stored_step(dashboard, trial.fingerprint, k).get("first_grasp_ns") == v for k, v in last.items()
                ),
                what="both labels in SQLite",
            )
        with sqlite3.connect(dashboard.store.path) as db:
            actors = dict(
                db.execute(
                    "SELECT c.actor, count(*) FROM audit a JOIN changes c ON a.change_id = c.id "
                    "WHERE a.field = 'first_grasp' GROUP BY c.actor"
                ).fetchall()
            )
        assert actors.get(tab_a._panel.actor) == 4 and actors.get(tab_b._panel.actor) == 4
        # Each tab sees the other's label (labels are shared; playheads are not).
        wait_for(lambda: tab_b._panel.trial.step(0).labels.first_grasp_ns == last[0], what="tab B to see tab A's label")
        assert tab_a._timeline.t_ns != tab_b._timeline.t_ns


def test_a_full_step_labelled_in_the_browser_shows_each_confirmation(dashboard):
    """Trigger, true target and first grasp from the page; each confirmation appears in the status line."""
    with browser() as b:
        page, tab = open_tab(dashboard, b)
        panel = tab._panel
        trial = panel.trial
        window = trial.windows()[0]
        start = trial.session.recording.start_ns
        for action, t in (
            ("trigger here", window.trigger_ns + 500_000_000),
            ("first grasp here", window.trigger_ns + 25 * 10**9),
        ):
            tab._timeline.seek(t)
            wait_for(lambda t=t: tab._panel._index == 0 and tab._timeline.t_ns == t, what="the playhead placed")
            page.get_by_role("button", name=action).click()
            saved = f"{action.replace(' here', '')} saved at {(t - start) / 1e9:.2f} s"
            page.get_by_text(saved).wait_for(timeout=180_000)
        field = {"trigger": "trigger_ns", "first grasp": "first_grasp_ns"}
        step = stored_step(dashboard, trial.fingerprint, 0)
        assert (step[field["trigger"]], step[field["first grasp"]]) == (
            window.trigger_ns + 500_000_000,
            window.trigger_ns + 25 * 10**9,
        )
        wait_for(
            lambda: (
                tab._panel._view is not None
                and tab._panel._view.replay is not None
                and len(tab._panel.target.options) > 2
            ),
            what="the recomputed step's candidates",
        )
        option = tab._panel.target.options[1]
        page.get_by_label("true target").click()
        page.get_by_role("option", name=option).click()
        page.get_by_text(f"true target {option.split()[0]}").wait_for(timeout=180_000)
        step = stored_step(dashboard, trial.fingerprint, 0)
        assert step["target_candidate_id"] == int(option.split()[0][1:])
