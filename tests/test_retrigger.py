"""Re-running F_static during the evolving phase: object tracks, the belief carried over, scoring on the sample."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.evaluation import EvaluationConfig, evaluate_recording, recording_labels, windows_for
from guider_viz.intent import IntentConfig, belief_trace, make_estimator
from guider_viz.perception.config import load_perception_config
from guider_viz.perception.pipeline import Pipeline
from guider_viz.perception.products import PerceptionMode
from guider_viz.replay import Latency, ReplayConfig, replay_step
from guider_viz.retrigger import (
    MATCH_RADIUS_M,
    Reperception,
    carry_belief,
    match_objects,
    object_points,
    replay_step_retriggered,
    retriggered_trace,
)
from guider_viz.session import Session
from guider_viz.types import Candidate, CandidateKind


def blob(centre, n: int = 200, size: float = 0.04, seed: int = 0) -> np.ndarray:
    """``n`` points in a cube of side ``size`` around ``centre``."""
    return np.asarray(centre, dtype=float) + np.random.default_rng(seed).uniform(-size / 2, size / 2, (n, 3))


def candidate(cid: int, object_id: int, centre, probability: float, seed: int = 0) -> Candidate:
    return Candidate(
        cid,
        CandidateKind.GRASP_REGION,
        object_id,
        np.zeros((2, 2), dtype=bool),
        blob(centre, seed=seed),
        np.asarray(centre, dtype=float),
        np.array([0.0, 0.0, 1.0]),
        0.04,
        probability,
    )


A, B, C = (0.5, 0.2, 0.05), (0.5, -0.2, 0.05), (0.7, 0.0, 0.05)


def test_objects_match_by_3d_overlap_not_by_id():
    old = object_points([candidate(0, 0, A, 0.5), candidate(1, 1, B, 0.5)])
    seen_again = object_points(
        [
            candidate(7, 3, np.add(A, (0.01, 0, 0)), 1.0, seed=1),  # A, seen from elsewhere
            candidate(8, 4, C, 1.0),
        ]
    )  # never seen before
    assert match_objects(seen_again, old) == {3: 0, 4: None}
    far = object_points([candidate(9, 5, np.add(A, (3 * MATCH_RADIUS_M + 0.04, 0, 0)), 1.0)])
    assert match_objects(far, old) == {5: None}


def test_carry_belief_keeps_object_mass_gives_new_objects_their_prior_share_and_drops_vanished_ones():
    old = np.array([0.6, 0.3, 0.1])  # tracks 0, 0, 1: track 0 holds 0.9, track 1 0.1
    start = np.array([0.2, 0.3, 0.5])  # new candidates: track 0, track 1, a new object (track 2)
    p = carry_belief(old, [0, 0, 1], start, [0, 1, 2], [True, True, False])
    assert p[2] == pytest.approx(0.5)  # the new object keeps its prior share
    assert p[0] / p[1] == pytest.approx(9.0)  # the continued tracks keep their old ratio
    assert p.sum() == pytest.approx(1.0)
    gone = carry_belief(old, [0, 0, 1], np.array([0.5, 0.5]), [1, 1], [True, True])  # track 0 is not seen again
    np.testing.assert_allclose(gone, [0.5, 0.5])  # all mass on what is there, split by the prior
    fresh = carry_belief(old, [0, 0, 1], np.array([0.25, 0.75]), [5, 6], [False, False])
    np.testing.assert_allclose(fresh, [0.25, 0.75])  # nothing continues: start again from the prior


def eef_path(start_ns: int, end_ns: int, goal) -> tuple[np.ndarray, np.ndarray]:
    times = np.arange(start_ns, end_ns, 50_000_000, dtype=np.int64)
    f = ((times - start_ns) / (end_ns - start_ns))[:, None]
    return times, np.array([0.3, 0.0, 0.4]) * (1 - f) + np.asarray(goal) * f


def test_without_reruns_the_trace_is_the_plain_one():
    first = (candidate(0, 0, A, 0.5), candidate(1, 1, B, 0.5))
    times, xs = eef_path(0, 4_000_000_000, A)
    plain = belief_trace(make_estimator("guider"), first, np.array([0.5, 0.5]), 0, times, xs)
    got = retriggered_trace(make_estimator("guider"), first, 0, [], [], times, xs)
    assert got.candidate_ids == plain.candidate_ids
    np.testing.assert_array_equal(got.times_ns, plain.times_ns)
    np.testing.assert_array_equal(got.probabilities, plain.probabilities)


@pytest.mark.parametrize("estimator", ["guider", "guider-uniform", "velocity-angle"])
def test_the_belief_is_carried_to_the_new_set_at_the_switch(estimator):
    first = (candidate(0, 0, A, 0.5), candidate(1, 1, B, 0.5))
    switch = 2_000_000_000
    rerun = Reperception(
        frame_ns=1_500_000_000,
        switch_ns=switch,
        timings=(),
        reason=None,
        candidates=(candidate(2, 0, A, 0.4, seed=3), candidate(3, 1, B, 0.4, seed=4), candidate(4, 2, C, 0.2)),
    )
    times, xs = eef_path(0, 4_000_000_000, A)
    trace = retriggered_trace(make_estimator(estimator), first, 0, [rerun], [(True, True, False)], times, xs)
    assert trace.candidate_ids == (0, 1, 2, 3, 4)
    np.testing.assert_allclose(trace.probabilities.sum(axis=1), 1.0)
    at = int(np.searchsorted(trace.times_ns, switch))
    assert trace.times_ns[at] == switch
    before, after = trace.probabilities[at - 1], trace.probabilities[at]
    assert np.all(before[2:] == 0) and np.all(after[:2] == 0)  # one set in force at a time
    share = 0.2 if estimator == "guider" else 1 / 3  # the new object's share of the belief the estimator starts from
    assert after[4] == pytest.approx(share)
    np.testing.assert_allclose(after[2:4] / after[2:4].sum(), before[:2])  # the approach towards A is not forgotten
    assert after[2] > after[3]


@pytest.fixture(scope="module")
def sample_step(sample_dir: Path):
    session = Session(sample_dir / "making_tea_trial1")
    window = windows_for(session, recording_labels(session, None))[0]
    yield session, window
    session.close()


FIXED = ReplayConfig(Latency.FIXED, 0.5)


def test_a_retriggered_sample_step_is_scored_on_the_tracked_target(sample_dir, sample_step, tmp_path):
    session, window = sample_step
    pipeline = Pipeline(load_perception_config(sample_dir / "guider-viz.toml"))
    config = replace(FIXED, retrigger_every_s=10.0)
    replay = replay_step_retriggered(
        session, window, pipeline, PerceptionMode.GRASP, ("guider", "dragan"), IntentConfig(), config
    )
    assert replay.retriggers, "a 40 s step re-runs F_static every 10 s"
    frames = [r.frame_ns for r in replay.retriggers]
    switches = [r.switch_ns for r in replay.retriggers]
    assert frames == sorted(set(frames)) and all(s == f or s > f for s, f in zip(switches, frames))
    assert all(replay.start_ns < s < window.end_ns for s in switches)
    ids = [c.candidate_id for c in replay.scored_candidates]
    assert len(ids) == len(set(ids))  # re-perceived candidates are renumbered
    for trace in replay.traces.values():
        assert trace.candidate_ids == tuple(ids)
        np.testing.assert_allclose(trace.probabilities.sum(axis=1), 1.0)
        assert np.all(np.diff(trace.times_ns) >= 0)
    plain = replay_step(session, window, pipeline, PerceptionMode.GRASP, ("guider", "dragan"), IntentConfig(), FIXED)
    for name, trace in replay.traces.items():  # identical up to the first switch
        k = int(np.searchsorted(trace.times_ns, switches[0]))
        np.testing.assert_array_equal(
            trace.probabilities[:k, : len(replay.candidates)], plain.traces[name].probabilities[:k]
        )
    evaluation = EvaluationConfig(
        estimators=("guider", "dragan"),
        replay=config,
        perception=load_perception_config(sample_dir / "guider-viz.toml"),
    )
    scored = evaluate_recording(session.path, evaluation, None, ResultCache(tmp_path), steps={window.index})
    target = scored[0].target_object_id
    assert target is not None and target in scored[0].candidate_object_ids[: len(replay.candidates)]
    assert scored[0].metrics.target_within
    assert len(scored[0].candidate_object_ids) == len(ids)


def test_retrigger_is_part_of_the_cache_key(sample_dir, sample_step, tmp_path):
    session, window = sample_step
    cache = ResultCache(tmp_path)
    base = EvaluationConfig(
        estimators=("guider",), replay=FIXED, perception=load_perception_config(sample_dir / "guider-viz.toml")
    )
    plain = evaluate_recording(session.path, base, None, cache, steps={window.index})
    again = evaluate_recording(
        session.path, replace(base, replay=replace(FIXED, retrigger_every_s=15.0)), None, cache, steps={window.index}
    )
    assert len(again[0].candidate_object_ids) > len(plain[0].candidate_object_ids)


def test_a_bad_retrigger_period_is_a_one_line_error(sample_dir, tmp_path, capsys):
    code = main(
        ["evaluate", str(sample_dir / "making_tea_trial1"), "--out", str(tmp_path / "r"), "--retrigger-every", "0"]
    )
    err = capsys.readouterr().err
    assert code != 0 and "--retrigger-every must be > 0" in err and "Traceback" not in err
