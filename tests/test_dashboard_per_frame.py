"""Perception on every frame in the dashboard, driven over viser's WebSocket as a browser drives it (a real viser
server, a real SQLite label store): ticking the box runs F_static on the step's frames in a background worker (the
frame under the playhead first), caches them per frame, plots the candidate count and the target's prior, draws the
playhead frame's candidates in 3D, and stops when unticked.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from guider_viz.dashboard.app import Dashboard, DashboardOptions
from guider_viz.dashboard.per_frame import coarse_to_fine, step_frames, target_prior
from guider_viz.replay import frame_at_or_before

from browser import free_port
from conftest import wait_for
from test_dashboard_labels import Browser

TEA = "making_tea_trial1"


def test_coarse_to_fine_takes_every_frame_once_spread_over_the_step():
    order = coarse_to_fine(40)
    assert sorted(order) == list(range(40))
    assert order[:3] == [0, 16, 32]


@pytest.fixture
def browser(sample_dir: Path, tmp_path: Path):
    dashboard = Dashboard(
        [sample_dir / TEA],
        DashboardOptions(port=free_port(), db_path=tmp_path / "labels.sqlite", cache_dir=tmp_path / "replays"),
    )
    b = Browser(dashboard)
    yield dashboard, b
    b.close()
    dashboard.stop()


def test_every_frame_of_the_step_is_perceived_in_the_background_and_shown(browser):
    dashboard, b = browser
    tab = b.tab
    panel = wait_for(lambda: tab._panel, what="the step panel")
    trial, view = panel.trial, panel.per_frame
    window = trial.windows()[0]
    tab._timeline.seek(window.trigger_ns)
    step = wait_for(
        lambda: (s := trial.step(0)) is not None and s.replay is not None and s,
        timeout_s=600,
        what="step 1 replayed at the trigger",
    )
    assert view.worker is None and not view.plot.visible  # off by default: nothing runs

    b.set(view.enabled, True)
    frames = step_frames(trial, window)
    assert len(frames) > 10
    trigger_frame = int(trial.session.recording.color.times_ns[frame_at_or_before(trial.session, window.trigger_ns)])
    assert frames[0] == trigger_frame
    first = wait_for(lambda: view.cache.get(trigger_frame), timeout_s=300, what="the playhead's frame perceived")
    worker = view.worker
    assert worker is not None and worker.is_alive() and worker is not threading.current_thread()
    assert worker.name.startswith("per-frame-")
    # The trigger's frame gives the replay's candidates and prior: F_static runs as the replay runs it.
    assert len(first.candidates) == len(step.replay.candidates)
    np.testing.assert_allclose(
        [c.probability for c in first.candidates], [c.probability for c in step.replay.candidates]
    )
    np.testing.assert_allclose(
        [c.anchor_base for c in first.candidates], [c.anchor_base for c in step.replay.candidates]
    )
    wait_for(lambda: view._drawn_frame == trigger_frame and view._nodes, what="the playhead frame's candidates in 3D")
    assert len(view._nodes) >= len(first.candidates)

    # More frames follow in the background, coarse to fine; the plot and the status line count them.
    wait_for(lambda: sum(view.cache.get(int(f)) is not None for f in frames) >= 3, timeout_s=300, what="three frames")
    wait_for(lambda: len(view.plot.data[0]) >= 3, what="the plot of three frames")
    x, count, prior = view.plot.data
    assert np.all(np.diff(x) > 0) and x[0] == pytest.approx(0.0, abs=1.0)
    target = step.labels.target
    assert prior[0] == pytest.approx(target_prior(first.candidates, target, trial.config.target_radius_m))
    assert count[0] == len(first.candidates)
    assert "frames of step 1" in view.status.content

    # The frame under a new playhead is computed next and drawn.
    later = int(frames[len(frames) // 2 + 1])  # not among the first coarse frames
    tab._timeline.seek(later)
    wait_for(lambda: view._drawn_frame == later, timeout_s=300, what="the new playhead frame drawn")
    assert view.cache.get(later) is not None

    # Unticked: the worker stops after its frame and the 3D layer goes.
    b.set(view.enabled, False)
    wait_for(lambda: not worker.is_alive(), timeout_s=300, what="the worker stopped")
    assert not view._nodes and not view.plot.visible
