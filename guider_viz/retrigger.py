"""Re-running F_static during the evolving phase (beyond the paper): ``evaluate --retrigger-every S``.

GUIDER runs F_static once, at the trigger; this replays a step as if it ran again every S seconds on
the frame the system had then (its camera pose and joint state, as at the trigger) and every
estimator carried its belief over to the new candidates.

Timing. The first re-run takes the frame at t_s + S; its candidates arrive one latency later (the
measured runtime, or the fixed latency, as at the trigger) and replace the current ones from that
moment (the *switch*). F_static runs one frame at a time, so the next re-run takes the frame at
max(the previous re-run's time + S, its switch). When there is no newer frame than the one the last
perception ran on, it waits for the next frame (the same frame would give the same candidates); no
re-run switches at or after the step's end.

Identity (tracks). Candidates stand for objects; an object seen by one perception and the next is
the same *track*. A new object continues the track whose last-seen 3D points overlap it most: the
overlap is the larger of the two shares of points (each subsampled to :data:`MATCH_POINTS`) that lie
within :data:`MATCH_RADIUS_M` of the other's points, and it must reach :data:`MIN_OVERLAP`. Tracks
are remembered after they vanish, so an object that is missed once (occluded by the approaching
gripper) keeps its identity when it is seen again. The first set's tracks are its object ids; a
new object that matches no track starts one with the next free id. Re-perceived candidates are
renumbered after the first set's ids and carry their track as ``object_id``.

Carrying the belief (per estimator, at the switch). Let B(t) be the estimator's mass on track t
(its candidates' probabilities summed) and p_new the belief it would start from on the new set
(the perception prior, or uniform for an estimator that ignores it), P_new(o) its sum over object o.
A new object that continues no track of the current set (a new object, or one seen again after
vanishing) keeps its share P_new(o); the rest, 1 - sum of those shares, goes to the continued
tracks in proportion to their old mass B (a track the estimator had ruled out stays at zero), split
among the new objects of one track by P_new, and among an object's candidates by p_new. The mass of
a track that is not seen again is dropped. When the continued tracks held no mass (or none
continues), the belief starts again from p_new.

Scoring. The belief trace of a retriggered step has a column for every candidate of every set
(zero while the candidate is not in the current set), and the target is the first set's labelled
target object mapped through the tracks: while the target's track is unseen its probability is
zero and every prediction is wrong, and it counts again only once an object matches it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from guider_viz.intent import IntentConfig, belief_trace, make_estimator
from guider_viz.intent.base import Estimator, GatedEstimator
from guider_viz.perception.pipeline import Pipeline
from guider_viz.perception.products import PerceptionMode, PerceptionResult
from guider_viz.replay import (
    Latency,
    PerceptionMaps,
    ReplayConfig,
    StepReplay,
    StepWindow,
    frame_at_or_before,
    perceive_at,
)
from guider_viz.session import Session
from guider_viz.types import BeliefTrace, Candidate, StageTiming

#: A point of one object "overlaps" another object within this distance of one of its points ...
MATCH_RADIUS_M = 0.02
#: ... and a new object continues a track when at least this share of either's points overlaps the other.
MIN_OVERLAP = 0.3
#: Points per object compared (an even subsample).
MATCH_POINTS = 400


@dataclass(frozen=True)
class Reperception:
    """One re-run of F_static during the evolving phase: from ``switch_ns`` on, its candidates are the step's."""

    frame_ns: int  # the frame it ran on
    switch_ns: int  # when its candidates replaced the previous ones (the frame time + the latency)
    candidates: tuple[Candidate, ...]  # renumbered; object_id is the track
    reason: str | None  # why there are no candidates, when there are none
    timings: tuple[StageTiming, ...]


def _subsample(points: np.ndarray, n: int = MATCH_POINTS) -> np.ndarray:
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(int)]


def overlap(a: np.ndarray, b: np.ndarray, radius_m: float = MATCH_RADIUS_M) -> float:
    """The larger of the shares of ``a``'s points within ``radius_m`` of ``b``'s and of ``b``'s within it of ``a``'s."""
    if len(a) == 0 or len(b) == 0:
        return 0.0
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)
    close = d2 <= radius_m**2
    return float(max(close.any(axis=1).mean(), close.any(axis=0).mean()))


def object_points(candidates: Sequence[Candidate]) -> dict[int, np.ndarray]:
    """Each object's points (its candidates' points together, subsampled), by object id."""
    parts: dict[int, list[np.ndarray]] = {}
    for c in candidates:
        parts.setdefault(c.object_id, []).append(np.asarray(c.points_base, dtype=float).reshape(-1, 3))
    return {k: _subsample(np.vstack(v)) for k, v in parts.items()}


def match_objects(new: dict[int, np.ndarray], tracks: dict[int, np.ndarray]) -> dict[int, int | None]:
    """For each new object, the track it continues (the best overlap of at least :data:`MIN_OVERLAP`), or None."""
    out: dict[int, int | None] = {}
    for o, points in new.items():
        scores = {t: overlap(points, p) for t, p in tracks.items()}
        best = max(scores, key=lambda t: (scores[t], -t), default=None)
        out[o] = best if best is not None and scores[best] >= MIN_OVERLAP else None
    return out


def carry_belief(
    old: np.ndarray, old_tracks: Sequence[int], start: np.ndarray, new_tracks: Sequence[int], continued: Sequence[bool]
) -> np.ndarray:
    """The belief over the new candidates (see the module's "Carrying the belief").

    ``old`` are the probabilities of the current candidates, ``old_tracks`` their tracks; ``start`` the
    belief the estimator would start from on the new candidates, ``new_tracks`` their tracks and
    ``continued`` whether each one's object continues a track (False: a new object).
    """
    old, start = np.asarray(old, dtype=float), np.asarray(start, dtype=float)
    mass: dict[int, float] = {}
    for t, p in zip(old_tracks, old):
        mass[t] = mass.get(t, 0.0) + float(p)
    carried = np.array([bool(c) and t in mass for t, c in zip(new_tracks, continued)])
    tracks = sorted({t for t, c in zip(new_tracks, carried) if c})
    total = sum(mass[t] for t in tracks)
    if total <= 0:
        return start / start.sum()
    fresh_share = float(start[~carried].sum())
    out = np.where(carried, 0.0, start)
    for t in tracks:
        mine = np.array([c and nt == t for nt, c in zip(new_tracks, carried)])
        within = start[mine]
        within = within / within.sum() if within.sum() > 0 else np.full(within.size, 1.0 / within.size)
        out[mine] = (1.0 - fresh_share) * mass[t] / total * within
    return out / out.sum()


def resume(estimator: Estimator, candidates: Sequence[Candidate], belief: np.ndarray, t_ns: int) -> None:
    """Reset ``estimator`` on ``candidates`` at ``t_ns`` starting from ``belief`` exactly: a carried belief is the
    estimator's own, so even one that ignores perception's prior (guider-uniform, the baselines) starts from it."""
    if isinstance(estimator, GatedEstimator):
        use_prior, estimator._use_prior = estimator._use_prior, True
        try:
            estimator.reset(candidates, belief, t_ns)
        finally:
            estimator._use_prior = use_prior
    else:
        estimator.reset(candidates, belief, t_ns)


def _latency_s(result: PerceptionResult, config: ReplayConfig) -> float:
    return result.total_seconds if config.latency is Latency.FAITHFUL else config.fixed_latency_s


def _prior(candidates: Sequence[Candidate]) -> np.ndarray | None:
    return np.array([c.probability for c in candidates]) if candidates else None


class _Tracker:
    """The tracks seen so far (last-seen points) and the next free candidate and track ids."""

    def __init__(self, first: Sequence[Candidate]) -> None:
        self.points = object_points(first)
        self.next_track = max(self.points, default=-1) + 1
        self.next_candidate = max((c.candidate_id for c in first), default=-1) + 1

    def identify(self, candidates: Sequence[Candidate]) -> tuple[tuple[Candidate, ...], tuple[bool, ...]]:
        """``candidates`` renumbered with their tracks as object ids, and whether each continues a track."""
        new = object_points(candidates)
        matched = match_objects(new, self.points)
        track: dict[int, int] = {}
        for o in new:
            found = matched[o]
            if found is None:
                found, self.next_track = self.next_track, self.next_track + 1
            track[o] = found
        seen: dict[int, list[np.ndarray]] = {}
        for o, t in track.items():
            seen.setdefault(t, []).append(new[o])
        self.points.update({t: _subsample(np.vstack(v)) for t, v in seen.items()})
        out = []
        for c in candidates:
            out.append(dataclasses.replace(c, candidate_id=self.next_candidate, object_id=track[c.object_id]))
            self.next_candidate += 1
        return tuple(out), tuple(matched[c.object_id] is not None for c in candidates)


def reperceive(
    session: Session,
    window: StepWindow,
    start_ns: int,
    first: Sequence[Candidate],
    first_frame_ns: int,
    pipeline: Pipeline,
    mode: PerceptionMode,
    config: ReplayConfig,
) -> tuple[list[Reperception], list[tuple[bool, ...]]]:
    """The step's re-runs of F_static (see the module's "Timing"), each with whether its candidates continue a track."""
    if config.retrigger_every_s is None:
        return [], []
    every_ns = max(int(round(config.retrigger_every_s * 1e9)), 1)
    tracker = _Tracker(first)
    out: list[Reperception] = []
    continued: list[tuple[bool, ...]] = []
    times = session.recording.color.times_ns
    last_frame, at_ns, switch_ns = first_frame_ns, start_ns + every_ns, start_ns
    while at_ns < window.end_ns:
        i = frame_at_or_before(session, at_ns)
        if int(times[i]) == last_frame:  # no newer frame yet: wait for the next one
            if i + 1 >= len(times):
                break
            at_ns = max(at_ns + every_ns, int(times[i + 1]))
            continue
        frame_ns, result = perceive_at(session, at_ns, pipeline, mode)
        switch = max(at_ns + int(round(_latency_s(result, config) * 1e9)), switch_ns + 1)
        if switch >= window.end_ns:
            break
        candidates, links = tracker.identify(result.candidates)
        out.append(Reperception(frame_ns, switch, candidates, result.reason, result.timings))
        continued.append(links)
        last_frame, switch_ns = frame_ns, switch
        at_ns = max(at_ns + every_ns, switch_ns)
    return out, continued


def retriggered_trace(
    estimator: Estimator,
    first: Sequence[Candidate],
    start_ns: int,
    reruns: Sequence[Reperception],
    continued: Sequence[tuple[bool, ...]],
    times_ns: np.ndarray,
    positions: np.ndarray,
) -> BeliefTrace:
    """One estimator over a step whose candidates change at each re-run's switch, its belief carried over.

    Columns: every candidate of every set (the first set's, then each re-run's). A re-run without
    candidates changes nothing (there is nothing to carry the belief to); after a first set without
    candidates, the first re-run with some starts from its prior. Samples stamped exactly at a switch
    are skipped, as the one at t_s is.
    """
    times = np.asarray(times_ns, dtype=np.int64)
    xs = np.asarray(positions, dtype=float)
    sets: list[tuple[Candidate, ...]] = [tuple(first)]
    links: list[tuple[bool, ...]] = [()]
    starts = [start_ns]
    for rerun, link in zip(reruns, continued):
        if rerun.candidates:
            sets.append(rerun.candidates)
            links.append(link)
            starts.append(rerun.switch_ns)
    ends = starts[1:] + [int(np.iinfo(np.int64).max)]
    row_times: list[np.ndarray] = []
    blocks: list[np.ndarray] = []
    for j, candidates in enumerate(sets):
        segment = (times > starts[j]) & (times < ends[j])
        if not candidates:  # only the first set can be empty
            row_times.append(np.array([start_ns], dtype=np.int64))
            blocks.append(np.zeros((1, 0)))
            continue
        if j == 0 or not sets[j - 1]:
            trace = belief_trace(estimator, candidates, _prior(candidates), starts[j], times[segment], xs[segment])
            row_times.append(trace.times_ns)
            blocks.append(trace.probabilities)
            continue
        old = estimator.probabilities
        estimator.reset(candidates, _prior(candidates), starts[j])
        belief = carry_belief(
            old,
            [c.object_id for c in sets[j - 1]],
            np.array(estimator.probabilities),
            [c.object_id for c in candidates],
            links[j],
        )
        resume(estimator, candidates, belief, starts[j])
        updates = [np.array(estimator.probabilities)]
        updates.extend(estimator.update(int(t), x) for t, x in zip(times[segment], xs[segment]))
        row_times.append(np.concatenate([[starts[j]], times[segment]]).astype(np.int64))
        blocks.append(np.array(updates))
    offsets = np.cumsum([0] + [len(s) for s in sets])
    probabilities = np.zeros((sum(len(t) for t in row_times), int(offsets[-1])))
    r = 0
    for j, block in enumerate(blocks):
        probabilities[r : r + len(block), offsets[j] : offsets[j + 1]] = block
        r += len(block)
    return BeliefTrace(
        tuple(c.candidate_id for s in sets for c in s), np.concatenate(row_times).astype(np.int64), probabilities
    )


def replay_step_retriggered(
    session: Session,
    window: StepWindow,
    pipeline: Pipeline,
    mode: PerceptionMode,
    estimators: Sequence[str],
    intent: IntentConfig,
    config: ReplayConfig,
) -> StepReplay:
    """:func:`guider_viz.replay.replay_step` with F_static re-run every ``config.retrigger_every_s`` seconds."""
    frame_ns, result = perceive_at(session, window.trigger_ns, pipeline, mode)
    start_ns = window.trigger_ns + int(round(_latency_s(result, config) * 1e9))
    first = result.candidates
    reruns, continued = reperceive(session, window, start_ns, first, frame_ns, pipeline, mode, config)
    eef = session.tcp.between(start_ns, window.end_ns)
    traces = {
        name: retriggered_trace(
            make_estimator(name, intent), first, start_ns, reruns, continued, eef.times_ns, eef.positions
        )
        for name in estimators
    }
    return StepReplay(
        window=window,
        mode=mode,
        frame_ns=frame_ns,
        start_ns=start_ns,
        candidates=first,
        reason=result.reason,
        timings=result.timings,
        maps=PerceptionMaps.from_result(result),
        traces=traces,
        retriggers=tuple(reruns),
    )
