"""Suggested labels from a recording: on a sample trial (finger joints, Joy buttons) against its ground truth, and
the end effector coming to rest on a made-up trajectory (with and without a candidate near it)."""

from __future__ import annotations

import numpy as np

from guider_viz.annotations.ground_truth import load_ground_truth
from guider_viz.kinematics_trace import TcpTrajectory
from guider_viz.recording import open_recording
from guider_viz.replay import step_windows
from guider_viz.suggestions import (
    AT_REST,
    FINGERS,
    FIRST_GRASP,
    GRIPPER_BUTTON,
    REST_S,
    TRIGGER,
    TRIGGER_BUTTON,
    comes_to_rest,
    fingers_closing,
    gripper_press,
    suggest_first_grasp,
    suggest_trigger,
)
from guider_viz.types import Candidate, CandidateKind

TEA = "making_tea_trial1"
S = 1_000_000_000


def test_suggestions_on_a_sample_trial_are_near_its_ground_truth(sample_dir):
    truth = load_ground_truth(sample_dir / TEA)
    with open_recording(sample_dir / TEA) as rec:
        windows = step_windows(rec.trigger_times_ns(), rec.end_ns)
        assert len(windows) == len(truth.steps) == 2
        sources = []
        for w, step in zip(windows, truth.steps):
            trigger = suggest_trigger(rec, w.trigger_ns + 2 * S, rec.start_ns, rec.end_ns)  # a label 2 s late
            assert trigger.field == TRIGGER and trigger.source == TRIGGER_BUTTON and trigger.t_ns == w.trigger_ns
            grasp = suggest_first_grasp(rec, None, w.trigger_ns, w.end_ns)
            assert grasp.field == FIRST_GRASP
            sources.append(grasp.source)
            assert abs(grasp.t_ns - step.grasp_ns) <= S // 2
            assert w.trigger_ns < grasp.t_ns < w.end_ns
            assert abs(gripper_press(rec, w.trigger_ns, w.end_ns) - step.grasp_ns) <= S // 2
        assert sources == [FINGERS, GRIPPER_BUTTON]  # the simulated hand does not close on the water container
        # nothing to suggest where nothing happens: the fingers do not close before the first trigger
        assert fingers_closing(rec, rec.start_ns, windows[0].trigger_ns) is None
        assert gripper_press(rec, rec.start_ns, windows[0].trigger_ns) is None
        assert suggest_trigger(rec, rec.start_ns, rec.start_ns, windows[0].trigger_ns) is None


def _candidate(points: np.ndarray) -> Candidate:
    return Candidate(
        0,
        CandidateKind.OBJECT,
        0,
        np.zeros((2, 2), bool),
        points,
        points.mean(axis=0),
        np.array([0.0, 0.0, -1.0]),
        0.05,
        1.0,
    )


def test_the_end_effector_at_rest_after_moving_and_near_a_candidate():
    times = np.arange(0, 10 * S, S // 50)  # 50 Hz for 10 s
    t = times / S
    # still for 1 s at the start (not a rest: it has not moved yet), moves 0.3 m in x by 5 s, then rests
    x = np.clip((t - 1.0) / 4.0, 0.0, 1.0) * 0.3
    tcp = TcpTrajectory(times, np.stack([x, np.zeros_like(x), np.full_like(x, 0.2)], axis=1))
    found = comes_to_rest(tcp, 0, 10 * S)
    assert found is not None and abs(found - 5 * S) <= S // 10
    assert comes_to_rest(tcp, 0, 5 * S + int(REST_S * S) - S // 10) is None  # the rest is cut short by the end
    near = _candidate(np.array([[0.3, 0.05, 0.2], [0.32, 0.0, 0.18]]))
    far = _candidate(np.array([[0.0, 0.5, 0.2]]))
    assert comes_to_rest(tcp, 0, 10 * S, (near,)) == found
    assert comes_to_rest(tcp, 0, 10 * S, (far,)) is None


def test_without_fingers_or_buttons_the_rest_is_suggested(sample_dir):
    times = np.arange(0, 10 * S, S // 50)
    x = np.clip((times / S - 1.0) / 4.0, 0.0, 1.0) * 0.3
    tcp = TcpTrajectory(times, np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1))
    with open_recording(sample_dir / TEA) as rec:  # a span of the recording without finger motion or presses
        start = rec.start_ns
        shifted = TcpTrajectory(tcp.times_ns + start, tcp.positions)
        suggestion = suggest_first_grasp(rec, shifted, start, start + 10 * S)
    assert suggestion is not None and suggestion.source == AT_REST
