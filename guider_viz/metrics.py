"""The paper's step metrics (TCP, RTCP, prediction stability, ...) made exact, and their aggregates.

Pure functions, no I/O. Times are integer nanoseconds. A belief trace is piecewise
constant: the row at ``times_ns[i]`` holds on ``[times_ns[i], times_ns[i+1])``, the last
row holds until the first grasp, and before the first row there is no prediction (it
counts as incorrect). The evolving phase is the closed interval ``[t_s, t_g]``.

Prediction rule: ``prediction(t) = argmax_k p_k(t)``. A prediction is correct when the
predicted candidate's ``object_id`` is the target object (in Grasping Mode several grasp
regions may belong to it). When several candidates tie for the top, the prediction is
correct only if all of them belong to the target object: a coin flip between objects
(e.g. a uniform prior before any evidence) is not a confident prediction.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from guider_viz.types import BeliefTrace, Candidate, StageTiming

#: Default sustain window h of TCP: 1 s.
SUSTAIN_NS = 1_000_000_000
#: Probabilities this close to the maximum tie with it.
TIE_TOLERANCE = 1e-12
#: The paper counts steps whose TCP is within 8 s.
TCP_WITHIN_NS = 8_000_000_000
#: Shares of the approach [t_s, t_g] at which accuracy over normalised time is read (issue 11).
APPROACH_FRACTIONS = (0.25, 0.5, 0.75, 0.9)


class StepStatus(str, Enum):
    """Whether a step's metrics could be computed."""

    OK = "ok"
    UNLABELLED = "unlabelled"  # some label is missing: see StepMetrics.missing
    GRASP_BEFORE_START = "grasp_before_start"  # t_g < t_s: no evolving phase to score


class Label(str, Enum):
    """The labels a step needs."""

    TRIGGER = "trigger"  # gives the evolving start t_s
    FIRST_GRASP = "first_grasp"  # t_g
    TARGET = "target"  # the true target object


@dataclass(frozen=True)
class StepMetrics:
    """The metrics of one step for one estimator; ``None`` where a metric is undefined or unlabelled."""

    scenario: str
    step: str
    estimator: str
    status: StepStatus
    missing: tuple[Label, ...]  # labels that are missing (status UNLABELLED)
    target_within: bool | None  # some candidate belongs to the target object
    human_time_ns: int | None  # t_g - t_s
    tcp_ns: int | None  # time to confident prediction; None when never
    rtcp_ns: int | None  # t_g - (t_s + TCP)
    stability: float | None  # fraction in [0, 1] of [t_s + TCP, t_g] with a correct prediction
    distance_at_start_m: float | None  # ||x_eef(t_s) - target point||
    distance_at_tcp_m: float | None  # ||x_eef(t_s + TCP) - target point||
    probabilities_at_start: tuple[float, ...] | None  # p(t_s) / max p(t_s), per candidate
    probabilities_at_tcp: tuple[float, ...] | None  # p(t_s + TCP) / max p(t_s + TCP)
    target_probability_at_start: float | None  # best target candidate / max, at t_s (Fig. 5)
    target_probability_at_tcp: float | None  # the same at t_s + TCP
    runtime_s: float | None  # static pipeline wall time, total
    stage_runtimes: tuple[StageTiming, ...]  # and per stage
    correct_at: tuple[bool, ...] | None = None  # prediction correct at t_s + f (t_g - t_s), f in APPROACH_FRACTIONS


@dataclass(frozen=True)
class Summary:
    """Mean and median of one metric over the steps where it is defined (``count`` of them)."""

    mean: float | None
    median: float | None
    count: int


@dataclass(frozen=True)
class Aggregate:
    """Aggregates of one estimator over one scenario (``scenario`` None: over all scenarios)."""

    scenario: str | None
    estimator: str
    steps: int  # all steps, scored or not
    scored: int  # steps with status OK
    target_within: int  # steps whose candidates include the target object
    tcp_within: int  # steps with TCP <= tcp_within_ns
    tcp_within_ns: int
    full_stability: int  # steps with 100 % prediction stability
    never_confident: int  # scored steps without a TCP
    tcp_ns: Summary
    rtcp_ns: Summary
    stability: Summary
    human_time_ns: Summary
    distance_at_start_m: Summary
    distance_at_tcp_m: Summary
    runtime_s: Summary


def _times(times_ns: np.ndarray) -> np.ndarray:
    times = np.asarray(times_ns, dtype=np.int64)
    if np.any(np.diff(times) < 0):
        raise ValueError("belief trace times must be non-decreasing")
    return times


def _row_at(times_ns: np.ndarray, t_ns: int) -> int:
    """Index of the row in force at ``t_ns`` (the last one at or before it), -1 when none."""
    return int(np.searchsorted(times_ns, t_ns, side="right")) - 1


def _correct_segments(
    times_ns: np.ndarray, correct: np.ndarray, start_ns: int, grasp_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Maximal runs ``[a, b)`` inside ``[start_ns, grasp_ns]`` of positive length where the prediction is correct."""
    ends_all = np.append(times_ns[1:], np.iinfo(np.int64).max)
    a = np.maximum(times_ns, start_ns)
    b = np.minimum(ends_all, grasp_ns)
    keep = correct & (b > a)
    a, b = a[keep], b[keep]
    if a.size == 0:
        return a, b
    new_run = np.ones(a.size, dtype=bool)
    new_run[1:] = a[1:] != b[:-1]
    last_of_run = np.append(new_run[1:], True)
    return a[new_run], b[last_of_run]


def time_to_confident_prediction(
    times_ns: np.ndarray, correct: np.ndarray, start_ns: int, grasp_ns: int, sustain_ns: int = SUSTAIN_NS
) -> int | None:
    """TCP: the first ``t >= start_ns`` from which the prediction stays correct for ``sustain_ns``, minus ``start_ns``.

    The window is clipped at ``grasp_ns`` and correctness is judged by time, so a run
    ``[a, b)`` is sustained when ``b - a >= min(sustain_ns, grasp_ns - a)``; a prediction
    that turns correct exactly at ``grasp_ns`` has a zero-length window and gives
    TCP = ``grasp_ns - start_ns``.
    """
    times_ns = _times(times_ns)
    correct = np.asarray(correct, dtype=bool)
    starts, stops = _correct_segments(times_ns, correct, start_ns, grasp_ns)
    sustained = (stops - starts) >= np.minimum(sustain_ns, grasp_ns - starts)
    if sustained.any():
        return int(starts[np.argmax(sustained)]) - start_ns
    row = _row_at(times_ns, grasp_ns)
    if row >= 0 and correct[row]:
        return grasp_ns - start_ns
    return None


def correct_time_ns(times_ns: np.ndarray, correct: np.ndarray, from_ns: int, to_ns: int) -> int:
    """Total time in ``[from_ns, to_ns]`` during which the prediction is correct."""
    starts, stops = _correct_segments(_times(times_ns), np.asarray(correct, dtype=bool), from_ns, to_ns)
    return int((stops - starts).sum())


def correct_predictions(trace: BeliefTrace, candidates: Sequence[Candidate], target_object_id: int) -> np.ndarray:
    """Per trace row: whether every top candidate (all of them when several tie) belongs to the target object."""
    object_ids = _object_ids(trace, candidates)
    p = np.asarray(trace.probabilities, dtype=float)
    if p.shape[1] == 0:
        return np.zeros(len(p), dtype=bool)
    top = p >= p.max(axis=1, keepdims=True) - TIE_TOLERANCE
    return ~np.any(top & (object_ids != target_object_id)[None, :], axis=1)


def correct_at_fractions(
    times_ns: np.ndarray,
    correct: np.ndarray,
    start_ns: int,
    grasp_ns: int,
    fractions: Sequence[float] = APPROACH_FRACTIONS,
) -> tuple[bool, ...]:
    """Whether the prediction in force at ``start_ns + f (grasp_ns - start_ns)`` is correct, per ``f`` (none yet:
    False)."""
    times_ns = _times(times_ns)
    out = []
    for f in fractions:
        row = _row_at(times_ns, start_ns + int(round(f * (grasp_ns - start_ns))))
        out.append(bool(row >= 0 and correct[row]))
    return tuple(out)


def target_log_probability(
    trace: BeliefTrace,
    candidates: Sequence[Candidate],
    target_object_id: int,
    start_ns: int,
    grasp_ns: int,
    floor: float = 1e-6,
) -> float:
    """Time average over ``[start_ns, grasp_ns]`` of ln P(target object) (candidates of the object summed,
    >= ``floor``).

    The score a calibration maximises: the log-probability of the labelled target over the approach.
    """
    times = _times(trace.times_ns)
    object_ids = _object_ids(trace, candidates)
    p = np.asarray(trace.probabilities, dtype=float)[:, object_ids == target_object_id].sum(axis=1)
    log_p = np.log(np.maximum(p, floor))
    if grasp_ns <= start_ns:
        row = _row_at(times, start_ns)
        return float(log_p[row]) if row >= 0 else float(np.log(floor))
    a = np.clip(times, start_ns, grasp_ns)
    b = np.clip(np.append(times[1:], grasp_ns), start_ns, grasp_ns)
    covered = float((b - a).sum())
    before = max(min(int(times[0]), grasp_ns) - start_ns, 0)  # no prediction yet: the floor
    return float(((b - a) * log_p).sum() + before * np.log(floor)) / (covered + before)


def _object_ids(trace: BeliefTrace, candidates: Sequence[Candidate]) -> np.ndarray:
    by_id = {c.candidate_id: c.object_id for c in candidates}
    missing = [cid for cid in trace.candidate_ids if cid not in by_id]
    if missing:
        raise ValueError(f"trace candidates {missing} are not among the step's candidates")
    return np.array([by_id[cid] for cid in trace.candidate_ids], dtype=np.int64)


def _position_at(eef_times_ns: np.ndarray | None, eef_positions: np.ndarray | None, t_ns: int) -> np.ndarray | None:
    if eef_times_ns is None or eef_positions is None:
        return None
    row = _row_at(np.asarray(eef_times_ns, dtype=np.int64), t_ns)
    return None if row < 0 else np.asarray(eef_positions, dtype=float)[row]


def _normalized(trace: BeliefTrace, t_ns: int) -> tuple[float, ...] | None:
    row = _row_at(np.asarray(trace.times_ns, dtype=np.int64), t_ns)
    if row < 0:
        return None
    p = np.asarray(trace.probabilities[row], dtype=float)
    top = float(p.max(initial=0.0))  # a step without candidates has an empty row
    return tuple(float(v) for v in (p / top if top > 0 else p))


def step_metrics(
    trace: BeliefTrace,
    candidates: Sequence[Candidate],
    *,
    start_ns: int | None,
    grasp_ns: int | None,
    target_object_id: int | None,
    eef_times_ns: np.ndarray | None = None,
    eef_positions: np.ndarray | None = None,
    target_point: np.ndarray | None = None,
    stage_timings: Sequence[StageTiming] = (),
    sustain_ns: int = SUSTAIN_NS,
    scenario: str = "",
    step: str = "",
    estimator: str = "",
) -> StepMetrics:
    """Score one step: ``start_ns`` is t_s (None: trigger unlabelled), ``grasp_ns`` t_g, ``target_object_id`` the
    target.

    Distances need the end-effector trajectory (``eef_times_ns`` (T,), ``eef_positions``
    (T, 3)) and ``target_point`` (3,); the position at a time is the last sample at or
    before it. ``stage_timings`` are passed through; the total runtime is their sum.
    """
    missing = tuple(
        label
        for label, value in ((Label.TRIGGER, start_ns), (Label.FIRST_GRASP, grasp_ns), (Label.TARGET, target_object_id))
        if value is None
    )
    object_ids = _object_ids(trace, candidates)
    target_within = None if target_object_id is None else bool(np.any(object_ids == target_object_id))
    stages = tuple(stage_timings)
    runtime = float(sum(s.seconds for s in stages)) if stages else None
    empty: dict[str, Any] = dict(
        human_time_ns=None,
        tcp_ns=None,
        rtcp_ns=None,
        stability=None,
        distance_at_start_m=None,
        distance_at_tcp_m=None,
        probabilities_at_start=None,
        probabilities_at_tcp=None,
        target_probability_at_start=None,
        target_probability_at_tcp=None,
    )
    ident: dict[str, Any] = dict(
        scenario=scenario,
        step=step,
        estimator=estimator,
        target_within=target_within,
        runtime_s=runtime,
        stage_runtimes=stages,
    )
    if start_ns is None or grasp_ns is None or target_object_id is None:
        return StepMetrics(status=StepStatus.UNLABELLED, missing=missing, **ident, **empty)
    if grasp_ns < start_ns:
        return StepMetrics(status=StepStatus.GRASP_BEFORE_START, missing=(), **ident, **empty)

    times = _times(trace.times_ns)
    correct = correct_predictions(trace, candidates, target_object_id)
    tcp = time_to_confident_prediction(times, correct, start_ns, grasp_ns, sustain_ns)
    rtcp = stability = None
    if tcp is not None:
        rtcp = grasp_ns - start_ns - tcp
        stability = 1.0 if rtcp == 0 else correct_time_ns(times, correct, start_ns + tcp, grasp_ns) / rtcp

    def distance(t_ns: int) -> float | None:
        x = _position_at(eef_times_ns, eef_positions, t_ns)
        if x is None or target_point is None:
            return None
        return float(np.sqrt(np.sum((x - np.asarray(target_point, dtype=float)) ** 2)))

    def target_probability(p: tuple[float, ...] | None) -> float | None:
        return None if p is None or not target_within else float(np.max(np.asarray(p)[object_ids == target_object_id]))

    p_start = _normalized(trace, start_ns)
    p_tcp = None if tcp is None else _normalized(trace, start_ns + tcp)
    return StepMetrics(
        correct_at=correct_at_fractions(times, correct, start_ns, grasp_ns),
        status=StepStatus.OK,
        missing=(),
        **ident,
        human_time_ns=grasp_ns - start_ns,
        tcp_ns=tcp,
        rtcp_ns=rtcp,
        stability=stability,
        distance_at_start_m=distance(start_ns),
        distance_at_tcp_m=None if tcp is None else distance(start_ns + tcp),
        probabilities_at_start=p_start,
        probabilities_at_tcp=p_tcp,
        target_probability_at_start=target_probability(p_start),
        target_probability_at_tcp=target_probability(p_tcp),
    )


def _summary(values: Iterable[float | int | None]) -> Summary:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return Summary(None, None, 0)
    return Summary(float(v.mean()), float(np.median(v)), int(v.size))


def aggregate(
    metrics: Sequence[StepMetrics], scenario: str | None, estimator: str, tcp_within_ns: int = TCP_WITHIN_NS
) -> Aggregate:
    """Aggregate ``metrics`` (already selected by the caller) under the given scenario/estimator names."""
    scored = [m for m in metrics if m.status is StepStatus.OK]
    return Aggregate(
        scenario=scenario,
        estimator=estimator,
        steps=len(metrics),
        scored=len(scored),
        target_within=sum(1 for m in metrics if m.target_within),
        tcp_within=sum(1 for m in scored if m.tcp_ns is not None and m.tcp_ns <= tcp_within_ns),
        tcp_within_ns=tcp_within_ns,
        full_stability=sum(1 for m in scored if m.stability is not None and m.stability >= 1.0),
        never_confident=sum(1 for m in scored if m.tcp_ns is None),
        tcp_ns=_summary(m.tcp_ns for m in scored),
        rtcp_ns=_summary(m.rtcp_ns for m in scored),
        stability=_summary(m.stability for m in scored),
        human_time_ns=_summary(m.human_time_ns for m in scored),
        distance_at_start_m=_summary(m.distance_at_start_m for m in scored),
        distance_at_tcp_m=_summary(m.distance_at_tcp_m for m in scored),
        runtime_s=_summary(m.runtime_s for m in metrics),
    )


def aggregate_by_scenario(metrics: Iterable[StepMetrics], tcp_within_ns: int = TCP_WITHIN_NS) -> tuple[Aggregate, ...]:
    """Per estimator (in first-seen order): one Aggregate per scenario (first-seen order), then the overall one."""
    metrics = list(metrics)
    out: list[Aggregate] = []
    for estimator in dict.fromkeys(m.estimator for m in metrics):
        mine = [m for m in metrics if m.estimator == estimator]
        for scenario in dict.fromkeys(m.scenario for m in mine):
            out.append(aggregate([m for m in mine if m.scenario == scenario], scenario, estimator, tcp_within_ns))
        out.append(aggregate(mine, None, estimator, tcp_within_ns))
    return tuple(out)
