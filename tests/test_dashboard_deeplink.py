"""Deep links: the trial browser's "open in 3D" address opens that recording at that step in the dashboard."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from guider_viz.dashboard.app import Dashboard, DashboardOptions
from guider_viz.web.app import create_app

from browser import browser, free_port
from conftest import wait_for

NAMES = ("fetching_medicine_trial1", "making_tea_trial1")


def test_the_trial_browsers_open_in_3d_link_opens_that_recording_and_step(sample_dir: Path, tmp_path: Path, caplog):
    folder = tmp_path / "recordings"
    folder.mkdir()
    for name in NAMES:
        (folder / name).symlink_to(sample_dir / name)
    db = tmp_path / "labels.sqlite"
    dashboard = Dashboard([folder / n for n in NAMES], DashboardOptions(port=free_port(), db_path=db))
    try:
        trial = dashboard.pool.get(folder / NAMES[1])
        assert not isinstance(trial, str), trial
        windows = trial.windows()
        step = len(windows)  # the last step (1-based), so a link that ignored it would land elsewhere
        app = create_app(folder, db, token=None, dashboard_url=dashboard.url)
        with TestClient(app, base_url="http://127.0.0.1", client=("127.0.0.1", 50000)) as client:
            listed = {r["name"]: r for r in client.get("/api/recordings").json()}
            detail = client.get(f"/api/recordings/{listed[NAMES[1]]['id']}").json()
        link = detail["steps"][step - 1]["dashboard_url"]
        assert link == f"{dashboard.url}/?recording={NAMES[1]}&step={step}"
        with browser() as b:
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(link)
            tab = wait_for(lambda: next(iter(dashboard.tabs()), None), what="the tab")
            wait_for(
                lambda: (
                    tab._panel is not None
                    and tab._panel.trial.session.name == NAMES[1]
                    and tab._timeline.t_ns == windows[step - 1].trigger_ns
                ),
                what="the linked recording and step",
            )
            assert tab.picker.value == NAMES[1]
            wait_for(lambda: tab._panel._index == step - 1, what="the step panel on the linked step")
            assert "showing" not in " ".join(caplog.messages)  # no second view raced the first one

            other = b.new_page(viewport={"width": 1280, "height": 800})
            other.goto(f"{dashboard.url}/?recording=no_such_trial&step=1")
            second = wait_for(lambda: next((t for t in dashboard.tabs() if t is not tab), None), what="a second tab")
            wait_for(lambda: "names no recording" in second.status.content, what="the refusal of an unknown recording")
            assert second._panel.trial.session.name == NAMES[0]  # it keeps showing the first recording
    finally:
        dashboard.stop()
