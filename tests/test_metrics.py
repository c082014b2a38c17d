"""Step metrics on hand-made belief traces (table-driven), unlabelled steps, and aggregates."""

from __future__ import annotations

import numpy as np
import pytest

from guider_viz.metrics import (
    Aggregate,
    Label,
    StepMetrics,
    StepStatus,
    aggregate,
    aggregate_by_scenario,
    correct_predictions,
    step_metrics,
    time_to_confident_prediction,
)
from guider_viz.types import BeliefTrace, Candidate, CandidateKind, StageTiming

S = 1_000_000_000
TARGET = 1
# index 0 and 2 are grasp regions of the target object 1; 1 and 3 belong to other objects.
OBJECT_IDS = (1, 2, 1, 3)


def candidate(index: int, object_id: int) -> Candidate:
    return Candidate(
        10 + index,
        CandidateKind.GRASP_REGION,
        object_id,
        np.zeros((2, 2), bool),
        np.zeros((1, 3)),
        np.zeros(3),
        np.array([0.0, 0.0, -1.0]),
        0.04,
        0.25,
    )


CANDIDATES = [candidate(i, o) for i, o in enumerate(OBJECT_IDS)]


def ns(t_s: float) -> int:
    return int(round(t_s * S))


def trace(rows: list[tuple[float, int]]) -> BeliefTrace:
    """One row per (time in s, index of the top candidate); the top gets 0.55, the others 0.15."""
    p = np.full((len(rows), len(CANDIDATES)), 0.15)
    for i, (_, top) in enumerate(rows):
        p[i, top] = 0.55
    return BeliefTrace(tuple(c.candidate_id for c in CANDIDATES), np.array([ns(t) for t, _ in rows], dtype=np.int64), p)


def score(rows: list[tuple[float, int]], t_g: float = 10.0, t_s: float = 0.0, **kw) -> StepMetrics:
    return step_metrics(trace(rows), CANDIDATES, start_ns=ns(t_s), grasp_ns=ns(t_g), target_object_id=TARGET, **kw)


# (case, rows [(t, top index)], t_g, expected TCP s, RTCP s, stability); t_s = 0, h = 1 s. Index 0/2: correct.
CASES = [
    ("correct from the start", [(0, 0)], 10, 0.0, 10.0, 1.0),
    ("never correct", [(0, 1), (4, 3)], 10, None, None, None),
    ("correct from 3 s on", [(0, 1), (3, 0)], 10, 3.0, 7.0, 1.0),
    ("short correct run is skipped", [(0, 1), (2, 0), (2.5, 1), (4, 0)], 10, 4.0, 6.0, 1.0),
    ("flip-flop after TCP", [(0, 1), (1, 0), (5, 1), (6, 0)], 10, 1.0, 9.0, 8 / 9),
    ("run of exactly h counts", [(0, 1), (2, 0), (3, 1)], 10, 2.0, 8.0, 1 / 8),
    ("run just under h does not", [(0, 1), (2, 0), (3 - 1e-9, 1), (5, 0)], 10, 5.0, 5.0, 1.0),
    ("window clipped at t_g", [(0, 1), (9.5, 0)], 10, 9.5, 0.5, 1.0),
    ("correct exactly at t_g: zero-length interval", [(0, 1), (10, 0)], 10, 10.0, 0.0, 1.0),
    ("wrong exactly at t_g still sustains by time", [(0, 1), (9.5, 0), (10, 1)], 10, 9.5, 0.5, 1.0),
    ("regions of the target object are all correct", [(0, 0), (2, 2), (3, 0), (7, 2)], 10, 0.0, 10.0, 1.0),
    ("switch to another object's region is wrong", [(0, 0), (2, 2), (3, 3), (3.5, 2)], 10, 0.0, 10.0, 0.95),
    ("no prediction before the first row", [(2, 0)], 10, 2.0, 8.0, 1.0),
    ("the row in force at t_s counts", [(-1, 0), (5, 0)], 10, 0.0, 10.0, 1.0),
    ("rows after t_g are ignored", [(0, 1), (10.5, 0)], 10, None, None, None),
    ("short run then wrong, later sustained", [(0, 0), (0.5, 1), (6, 2)], 10, 6.0, 4.0, 1.0),
]


@pytest.mark.parametrize("case, rows, t_g, tcp, rtcp, stability", CASES, ids=[c[0] for c in CASES])
def test_tcp_rtcp_stability(case, rows, t_g, tcp, rtcp, stability):
    m = score(rows, t_g)
    assert m.status is StepStatus.OK and m.missing == ()
    assert m.human_time_ns == ns(t_g)
    if tcp is None:
        assert m.tcp_ns is None and m.rtcp_ns is None and m.stability is None
        return
    assert m.tcp_ns == ns(tcp)
    assert m.rtcp_ns == ns(rtcp)
    assert m.tcp_ns + m.rtcp_ns == m.human_time_ns
    assert m.stability == pytest.approx(stability, abs=1e-9)


def test_grasp_at_the_evolving_start():
    m = score([(0, 0)], t_g=0.0)
    assert (m.tcp_ns, m.rtcp_ns, m.stability, m.human_time_ns) == (0, 0, 1.0, 0)
    assert score([(0, 1)], t_g=0.0).tcp_ns is None


def test_sustain_window_is_a_parameter():
    rows = [(0, 1), (2, 0), (3.5, 1), (5, 0)]
    assert score(rows).tcp_ns == ns(2)
    assert score(rows, sustain_ns=2 * S).tcp_ns == ns(5)


def test_evolving_start_after_the_trace_start():
    m = score([(0, 1), (3, 0), (4, 1), (6, 0)], t_s=3.5, t_g=10)
    assert m.human_time_ns == ns(6.5)
    assert m.tcp_ns == ns(6 - 3.5)  # [3.5, 4) is only 0.5 s long


# ties: correct only when every tied top candidate belongs to the target object.
TIES = [
    ("target tied with another object", [0.4, 0.4, 0.1, 0.1], False),
    ("two other objects tied", [0.1, 0.4, 0.1, 0.4], False),
    ("other first, target second", [0.2, 0.3, 0.3, 0.2], False),
    ("all equal", [0.25, 0.25, 0.25, 0.25], False),
    ("target region tied with another object", [0.1, 0.1, 0.4, 0.4], False),
    ("two regions of the target tied", [0.4, 0.1, 0.4, 0.1], True),
    ("unique top on the target", [0.1, 0.2, 0.6, 0.1], True),
]


@pytest.mark.parametrize("case, row, correct", TIES, ids=[t[0] for t in TIES])
def test_ties_count_only_when_all_tied_belong_to_the_target(case, row, correct):
    tr = BeliefTrace(tuple(c.candidate_id for c in CANDIDATES), np.array([0], dtype=np.int64), np.array([row]))
    assert bool(correct_predictions(tr, CANDIDATES, TARGET)[0]) is correct
    m = step_metrics(tr, CANDIDATES, start_ns=0, grasp_ns=ns(5), target_object_id=TARGET)
    assert (m.tcp_ns == 0) is correct


@pytest.mark.parametrize(
    "start, grasp, target, missing",
    [
        (None, ns(10), TARGET, (Label.TRIGGER,)),
        (0, None, TARGET, (Label.FIRST_GRASP,)),
        (0, ns(10), None, (Label.TARGET,)),
        (None, None, None, (Label.TRIGGER, Label.FIRST_GRASP, Label.TARGET)),
    ],
)
def test_missing_labels_give_an_unlabelled_step(start, grasp, target, missing):
    m = step_metrics(
        trace([(0, 0)]),
        CANDIDATES,
        start_ns=start,
        grasp_ns=grasp,
        target_object_id=target,
        stage_timings=[StageTiming("a", 1.0)],
    )
    assert m.status is StepStatus.UNLABELLED
    assert m.missing == missing
    assert m.tcp_ns is None and m.rtcp_ns is None and m.stability is None and m.human_time_ns is None
    assert m.target_within == (None if target is None else True)
    assert m.runtime_s == 1.0  # what is known is still reported


def test_grasp_before_start_is_not_scored():
    m = score([(0, 0)], t_s=5.0, t_g=4.0)
    assert m.status is StepStatus.GRASP_BEFORE_START
    assert m.tcp_ns is None and m.human_time_ns is None


def test_target_within_predicted_items():
    assert score([(0, 0)]).target_within is True
    m = step_metrics(trace([(0, 0)]), CANDIDATES, start_ns=0, grasp_ns=ns(10), target_object_id=99)
    assert m.target_within is False and m.tcp_ns is None and m.target_probability_at_start is None


def test_distances_and_normalised_probabilities_at_start_and_tcp():
    times = np.array([ns(t) for t in (0, 1, 2, 3, 4)], dtype=np.int64)
    positions = np.array([[0.5, 0.0, 0.3], [0.45, 0.0, 0.3], [0.4, 0.0, 0.3], [0.35, 0.0, 0.3], [0.3, 0.0, 0.3]])
    target = np.array([0.3, 0.0, 0.0])
    probs = np.array([[0.1, 0.4, 0.3, 0.2], [0.5, 0.2, 0.2, 0.1]])
    tr = BeliefTrace(tuple(c.candidate_id for c in CANDIDATES), np.array([0, ns(2.5)], dtype=np.int64), probs)
    m = step_metrics(
        tr,
        CANDIDATES,
        start_ns=0,
        grasp_ns=ns(10),
        target_object_id=TARGET,
        eef_times_ns=times,
        eef_positions=positions,
        target_point=target,
    )
    assert m.tcp_ns == ns(2.5)
    assert m.distance_at_start_m == pytest.approx(np.hypot(0.2, 0.3))
    assert m.distance_at_tcp_m == pytest.approx(np.hypot(0.1, 0.3))  # the sample at 2 s holds at 2.5 s
    assert m.probabilities_at_start == pytest.approx((0.25, 1.0, 0.75, 0.5))
    assert m.probabilities_at_tcp == pytest.approx((1.0, 0.4, 0.4, 0.2))
    assert m.target_probability_at_start == pytest.approx(0.75)  # best target region (index 2) / max
    assert m.target_probability_at_tcp == pytest.approx(1.0)


def test_distances_are_none_without_a_trajectory():
    m = score([(0, 0)])
    assert m.distance_at_start_m is None and m.distance_at_tcp_m is None


def test_runtime_is_passed_through():
    stages = [StageTiming("2D->3D point cloud reconstruction", 0.5), StageTiming("RANSAC plane fitting", 0.25)]
    m = score([(0, 0)], stage_timings=stages)
    assert m.runtime_s == pytest.approx(0.75) and m.stage_runtimes == tuple(stages)
    assert score([(0, 0)]).runtime_s is None


def test_unknown_trace_candidate_is_an_error():
    tr = BeliefTrace((10, 999), np.array([0], dtype=np.int64), np.array([[0.5, 0.5]]))
    with pytest.raises(ValueError, match="999"):
        step_metrics(tr, CANDIDATES, start_ns=0, grasp_ns=S, target_object_id=TARGET)


def test_unsorted_trace_is_an_error():
    tr = BeliefTrace((10, 11, 12, 13), np.array([0, 2 * S, S], dtype=np.int64), np.eye(4)[:3])
    with pytest.raises(ValueError, match="non-decreasing"):
        step_metrics(tr, CANDIDATES, start_ns=0, grasp_ns=3 * S, target_object_id=TARGET)


def test_time_to_confident_prediction_on_raw_arrays():
    times = np.array([0, 2 * S, 3 * S], dtype=np.int64)
    assert time_to_confident_prediction(times, np.array([False, True, False]), 0, 10 * S) == 2 * S
    assert time_to_confident_prediction(times, np.array([False, True, False]), 0, 10 * S, sustain_ns=S + 1) is None


def metric(
    scenario: str,
    estimator: str,
    tcp_s: float | None,
    stability: float | None,
    human_s: float = 40.0,
    status: StepStatus = StepStatus.OK,
    within: bool | None = True,
) -> StepMetrics:
    tcp = None if tcp_s is None else ns(tcp_s)
    return StepMetrics(
        scenario=scenario,
        step="s",
        estimator=estimator,
        status=status,
        missing=(),
        target_within=within,
        human_time_ns=ns(human_s) if status is StepStatus.OK else None,
        tcp_ns=tcp,
        rtcp_ns=None if tcp is None else ns(human_s) - tcp,
        stability=stability,
        distance_at_start_m=0.3 if status is StepStatus.OK else None,
        distance_at_tcp_m=None if tcp is None else 0.2,
        probabilities_at_start=None,
        probabilities_at_tcp=None,
        target_probability_at_start=None,
        target_probability_at_tcp=None,
        runtime_s=4.0,
        stage_runtimes=(),
    )


def test_aggregate_counts_means_and_medians():
    steps = [
        metric("tea", "guider", 2.0, 1.0),
        metric("tea", "guider", 8.0, 0.9),
        metric("tea", "guider", 17.0, 1.0),
        metric("tea", "guider", None, None),
        metric("tea", "guider", None, None, status=StepStatus.UNLABELLED, within=None),
    ]
    a = aggregate(steps, "tea", "guider")
    assert isinstance(a, Aggregate)
    assert (a.steps, a.scored, a.target_within, a.never_confident) == (5, 4, 4, 1)
    assert a.tcp_within == 2  # 2 s and exactly 8 s
    assert a.full_stability == 2
    assert a.tcp_ns.mean == pytest.approx(ns(9.0)) and a.tcp_ns.median == pytest.approx(ns(8.0)) and a.tcp_ns.count == 3
    assert a.rtcp_ns.mean == pytest.approx(ns(40 - 9.0))
    assert a.stability.mean == pytest.approx(2.9 / 3) and a.stability.median == 1.0
    assert a.human_time_ns.count == 4 and a.distance_at_tcp_m.mean == pytest.approx(0.2)
    assert a.runtime_s.count == 5


def test_aggregate_of_nothing_scored():
    a = aggregate([metric("x", "e", None, None, status=StepStatus.UNLABELLED, within=None)], "x", "e")
    assert a.scored == 0 and a.tcp_ns.mean is None and a.tcp_ns.median is None and a.tcp_ns.count == 0


def test_aggregate_by_scenario_and_estimator():
    steps = [
        metric("tea", "guider", 1.0, 1.0),
        metric("med", "guider", 3.0, 0.5),
        metric("tea", "dragan", 9.0, 1.0),
        metric("tea", "guider", 5.0, 1.0),
    ]
    groups = aggregate_by_scenario(steps)
    assert [(a.estimator, a.scenario, a.steps) for a in groups] == [
        ("guider", "tea", 2),
        ("guider", "med", 1),
        ("guider", None, 3),
        ("dragan", "tea", 1),
        ("dragan", None, 1),
    ]
    overall = groups[2]
    assert overall.tcp_ns.mean == pytest.approx(ns(3.0)) and overall.full_stability == 2 and overall.tcp_within == 3
    assert groups[3].tcp_within == 0


def test_correct_at_fractions_reads_the_prediction_in_force():
    from guider_viz.metrics import correct_at_fractions

    times = np.array([0, 100, 600], dtype=np.int64)
    correct = np.array([False, True, False])
    # t_s = 0, t_g = 1000: 250 and 500 fall in the correct row [100, 600), 750 and 900 in the wrong one
    assert correct_at_fractions(times, correct, 0, 1000) == (True, True, False, False)
    assert correct_at_fractions(times + 300, correct, 0, 1000, (0.1, 0.5)) == (False, True)  # no prediction yet: wrong


def test_target_log_probability_is_a_time_average_over_the_approach():
    from guider_viz.metrics import target_log_probability

    cands = [
        Candidate(
            k,
            CandidateKind.GRASP_REGION,
            obj,
            np.zeros((1, 1), bool),
            np.zeros((1, 3)),
            np.zeros(3),
            np.array([0, 0, -1.0]),
            0.04,
            1 / 3,
        )
        for k, obj in enumerate((7, 7, 8))
    ]
    trace = BeliefTrace((0, 1, 2), np.array([0, 250], dtype=np.int64), np.array([[0.2, 0.2, 0.6], [0.4, 0.5, 0.1]]))
    # object 7 has two grasp regions: 0.4 for the first quarter, 0.9 for the rest
    expected = 0.25 * np.log(0.4) + 0.75 * np.log(0.9)
    assert target_log_probability(trace, cands, 7, 0, 1000) == pytest.approx(expected)
    assert target_log_probability(trace, cands, 8, 500, 1000) == pytest.approx(np.log(0.1))


def test_a_step_without_candidates_scores_as_never_correct():
    """Perception found nothing (or the step is too short to replay): the metrics say so, no exception."""
    trace = BeliefTrace((), np.array([0, 10], dtype=np.int64), np.zeros((2, 0)))
    m = step_metrics(trace, [], start_ns=0, grasp_ns=100, target_object_id=3)
    assert m.target_within is False and m.tcp_ns is None and m.stability is None
    assert m.probabilities_at_start == () and not any(m.correct_at)
