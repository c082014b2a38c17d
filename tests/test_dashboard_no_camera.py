"""Recordings without a camera calibration or depth open in the dashboard: LeRobot episodes (v2.1 and v3.0, written
with the real writers) show the robot, the end-effector trail, the timeline and labelling, and the panel says
plainly that perception is unavailable and why, instead of refusing the recording. Driven over viser's WebSocket
as in test_dashboard_labels, with a real SQLite label store.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from guider_viz.dashboard.app import Dashboard, DashboardOptions

from browser import free_port
from lerobot_datasets import FPS, LENGTHS, write_v21, write_v30
from conftest import wait_for
from test_dashboard_labels import Browser

WRITERS = {"v2.1": write_v21, "v3.0": write_v30}
NO_DEPTH = "perception unavailable:** no aligned depth topic; a LeRobot dataset holds no depth"


@pytest.fixture(scope="module", params=sorted(WRITERS))
def dataset(request, tmp_path_factory) -> Path:
    return WRITERS[request.param](tmp_path_factory.mktemp("lerobot") / f"franka_{request.param}")


@pytest.fixture
def browser(dataset: Path, tmp_path: Path):
    dashboard = Dashboard(
        [dataset / "episode_000000", dataset / "episode_000001"],
        DashboardOptions(port=free_port(), db_path=tmp_path / "labels.sqlite"),
    )
    b = Browser(dashboard)
    yield dashboard, b
    b.close()
    dashboard.stop()


def test_a_lerobot_episode_opens_with_robot_trail_timeline_and_a_reason_for_no_perception(browser) -> None:
    dashboard, b = browser
    tab = b.tab
    panel = wait_for(
        lambda: tab._panel is not None and "no steps" in tab._panel.metrics.content and tab._panel,
        what="the step panel drawn",
    )
    assert tab.status.content.startswith("**episode_000000**"), tab.status.content
    scene, timeline, trial = tab._scene, tab._timeline, panel.trial
    assert scene._urdf is not None and scene._frustum is None  # the robot from the joint states; no camera pose
    assert len(scene.points) == 0
    assert NO_DEPTH in panel.metrics.content

    # The timeline steps through the episode's frames; the robot and the trail follow the playhead.
    b.set(timeline.slider, 0.5)
    wait_for(lambda: timeline.t_ns == timeline.start_ns + 500_000_000, what="the slider")
    t = timeline.t_ns
    # The playhead moves first, the scene follows in the same update: wait for the scene, not for time.
    wait_for(lambda: np.allclose(scene._tcp.position, trial.session.tcp.at(t)), what="the TCP marker at the playhead")
    b.set(timeline.steps, "frame ▶")
    wait_for(lambda: timeline.t_ns == t + 10**9 // FPS, what="the next frame")
    frames = int(round(0.6 * FPS)) + 1  # the TCP of every frame up to the playhead
    wait_for(lambda: len(scene._trail.points) == frames, what=f"a trail of {frames} points")

    # Labelling works: a step added at the playhead, its first grasp later; nothing is replayed.
    b.set(panel.step_buttons, "add step here")
    wait_for(lambda: len(trial.windows()) == 1 and "step 1 added" in panel.message.content, what="the new step")
    store = dashboard.store
    assert store.step(trial.fingerprint, 0).trigger_ns == timeline.t_ns
    grasp = timeline.start_ns + (LENGTHS[0] - 2) * 10**9 // FPS
    timeline.seek(grasp)
    wait_for(lambda: timeline.t_ns == grasp, what="the playhead at the grasp")
    b.set(panel.label_buttons, "first grasp here")
    wait_for(lambda: store.step(trial.fingerprint, 0).first_grasp_ns == grasp, what="the first grasp")
    wait_for(
        lambda: "cannot compute this step:** perception unavailable: no aligned depth topic" in panel.metrics.content,
        what="the step's reason",
    )
    assert trial.pending() == 0 and trial.step(0).replay is None

    # The other episode opens too.
    b.set(tab.picker, "episode_000001")
    wait_for(
        lambda: (
            tab._panel is not None
            and tab._panel is not panel
            and tab._panel.trial.session.name == "episode_000001"
            and NO_DEPTH in tab._panel.metrics.content
        ),
        what="the other episode",
    )
