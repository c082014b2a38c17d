"""The one interface every intent estimator implements, and the motion conditioning they share.

An estimator is reset once per step with the step's fixed candidates and their prior
p(t0), then fed end-effector samples x_eef (3D, robot base frame, integer-ns stamps).
:class:`MotionGate` turns samples into scored *steps*: it smooths x_eef exponentially
and only emits a step once the smoothed position has travelled ``min_step_m`` from
where the last step ended, so sensor noise at standstill never changes a belief.
Samples that are not finite, or not newer than the previous one, are ignored.

The smoothing is the exact response of a first-order low-pass (time constant
``smoothing_s``) to the path interpolated linearly between samples, not a per-sample
exponential average: the same piecewise-linear path sampled at 20 Hz or at 100 Hz gives
the same smoothed position at every common sample, so the sample rate does not shift
where steps are cut. (Its lag of about speed x ``smoothing_s`` along the path is the one
part of the conditioning that depends on speed; ``smoothing_s = 0`` removes it.)

Most samples only pass the gate, and gating costs more than scoring over a recorded step, so
:func:`belief_trace` gates a step once per motion setting: a :class:`GateTape` keeps the samples
the gate did not hold with what an estimator reads of it, and every estimator and parameter vector
with that setting replays it (evaluate's estimators, calibrate's vectors), each seeing exactly what
:meth:`Estimator.update` per sample would show it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from guider_viz.intent.config import MotionConfig
from guider_viz.types import BeliefTrace, Candidate

_LIMIT = 1e6  # |coordinate| at or beyond this (or NaN) marks a sample as invalid


class Estimator(ABC):
    """A belief over a step's fixed candidates, updated from end-effector samples."""

    @abstractmethod
    def reset(self, candidates: Sequence[Candidate], prior: np.ndarray | None, t_ns: int) -> None:
        """Start a step at ``t_ns`` with ``candidates`` and their prior (None: uniform)."""

    @abstractmethod
    def update(self, t_ns: int, x_eef: np.ndarray) -> np.ndarray:
        """Take one end-effector sample; return the probabilities (read-only, never modified later)."""

    @property
    @abstractmethod
    def probabilities(self) -> np.ndarray:
        """The current probabilities, one per candidate, summing to 1 (read-only)."""


class GateEvent(Enum):
    """What one sample means to an estimator."""

    HOLD = 0  # nothing to score: the belief holds exactly
    START = 1  # the first valid sample of the step: the anchor is set
    REANCHOR = 2  # min_step_m travelled slower than min_speed_mps (drift): anchor moved, no evidence
    STEP = 3  # a step from the previous anchor to the smoothed position is to be scored


class MotionGate:
    """Exponential smoothing of x_eef plus a minimum-travel gate that cuts the path into steps.

    ``x``, ``y``, ``z`` are the smoothed position; after START, REANCHOR or STEP it is also
    the new anchor, and after STEP ``dx``, ``dy``, ``dz`` hold the displacement from the
    previous anchor, ``step_length`` its length (>= ``min_step_m``) and ``step_ns`` the
    time it took (since the previous anchor). The speed check
    uses the time since the last anchor, so the first step after a pause may count as
    drift: at most one step of evidence is lost per pause.
    """

    __slots__ = (
        "_tau_ns",
        "_min_step2",
        "_min_speed",
        "_started",
        "_t",
        "_anchor_t",
        "_u0",
        "_u1",
        "_u2",
        "x",
        "y",
        "z",
        "_r0",
        "_r1",
        "_r2",
        "dx",
        "dy",
        "dz",
        "step_length",
        "step_ns",
    )

    def __init__(self, config: MotionConfig) -> None:
        self._tau_ns = config.smoothing_s * 1e9
        self._min_step2 = config.min_step_m**2
        self._min_speed = config.min_speed_mps * 1e-9  # metres per nanosecond
        self.dx = self.dy = self.dz = self.step_length = 0.0
        self.step_ns = 0
        self.reset(0)

    def reset(self, t_ns: int) -> None:
        """Forget the path; samples older than ``t_ns`` are ignored."""
        self._started = False
        self._t = self._anchor_t = int(t_ns)
        self.x = self.y = self.z = self._r0 = self._r1 = self._r2 = self._u0 = self._u1 = self._u2 = 0.0

    def push(self, t_ns: int, x0: float, x1: float, x2: float) -> GateEvent:
        """Take one sample and say what it means."""
        if not (-_LIMIT < x0 < _LIMIT and -_LIMIT < x1 < _LIMIT and -_LIMIT < x2 < _LIMIT):
            return GateEvent.HOLD
        dt = t_ns - self._t
        if not self._started:
            if dt < 0:
                return GateEvent.HOLD
            self._started = True
            self._t = self._anchor_t = t_ns
            self.x = self._r0 = self._u0 = x0
            self.y = self._r1 = self._u1 = x1
            self.z = self._r2 = self._u2 = x2
            return GateEvent.START
        if dt <= 0:
            return GateEvent.HOLD
        self._t = t_ns
        if self._tau_ns > 0:  # exact low-pass response to the segment from the previous sample to this one
            e = math.exp(-dt / self._tau_ns)
            lag = self._tau_ns * (1.0 - e) / dt
            s0 = self.x = x0 - lag * (x0 - self._u0) + e * (self.x - self._u0)
            s1 = self.y = x1 - lag * (x1 - self._u1) + e * (self.y - self._u1)
            s2 = self.z = x2 - lag * (x2 - self._u2) + e * (self.z - self._u2)
        else:
            s0, s1, s2 = self.x, self.y, self.z = x0, x1, x2
        self._u0, self._u1, self._u2 = x0, x1, x2
        d0, d1, d2 = s0 - self._r0, s1 - self._r1, s2 - self._r2
        length2 = d0 * d0 + d1 * d1 + d2 * d2
        if length2 < self._min_step2:
            return GateEvent.HOLD
        self._r0, self._r1, self._r2 = s0, s1, s2
        length = math.sqrt(length2)
        elapsed = t_ns - self._anchor_t
        self._anchor_t = t_ns
        if length < self._min_speed * elapsed:
            return GateEvent.REANCHOR
        self.dx, self.dy, self.dz = d0, d1, d2
        self.step_length = length
        self.step_ns = elapsed
        return GateEvent.STEP

    def reading(self) -> tuple[float, float, float, float, float, float, float, int]:
        """What an estimator reads of the gate after an event (x, y, z, dx, dy, dz, step_length, step_ns), for
        :meth:`show`."""
        return (self.x, self.y, self.z, self.dx, self.dy, self.dz, self.step_length, self.step_ns)

    def show(self, reading: tuple[float, float, float, float, float, float, float, int]) -> None:
        """Set what an estimator reads as :meth:`reading` took it (the smoothing and the anchor stay as they are)."""
        self.x, self.y, self.z, self.dx, self.dy, self.dz, self.step_length, self.step_ns = reading

    def snapshot(self) -> tuple:
        """Every field of the gate, for :meth:`restore`."""
        return tuple(getattr(self, name) for name in self.__slots__)

    def restore(self, snapshot: tuple) -> None:
        """Set every field as :meth:`snapshot` took it."""
        for name, value in zip(self.__slots__, snapshot):
            setattr(self, name, value)

    @property
    def position(self) -> np.ndarray:
        """The smoothed position (the anchor) as an array."""
        return np.array((self.x, self.y, self.z))

    @property
    def step(self) -> np.ndarray:
        """The last step's displacement as an array."""
        return np.array((self.dx, self.dy, self.dz))


@dataclass(frozen=True)
class GateTape:
    """What a gate made of one step's samples: each sample it did not hold (index, event, what an estimator reads of
    the gate after it) and every field of the gate after the last sample. Cut once per motion setting, it is replayed
    by every estimator and parameter vector that shares the setting (:func:`belief_trace`), and each sees exactly
    what its own gate would show it."""

    marks: tuple[tuple[int, GateEvent, tuple[float, float, float, float, float, float, float, int]], ...]
    end: tuple

    @classmethod
    def cut(
        cls, motion: MotionConfig, start_ns: int, times_ns: Sequence[int], points: Sequence[Sequence[float]]
    ) -> GateTape:
        """The tape of a gate reset at ``start_ns`` and given the samples (plain ints; 3 floats each)."""
        gate = MotionGate(motion)
        gate.reset(start_ns)
        push, hold, marks = gate.push, GateEvent.HOLD, []
        for i, (t_ns, (x0, x1, x2)) in enumerate(zip(times_ns, points)):
            event = push(t_ns, x0, x1, x2)
            if event is not hold:
                marks.append((i, event, gate.reading()))
        return cls(tuple(marks), gate.snapshot())


#: Tapes of one step's samples by (motion setting, start, sample count): see :func:`belief_trace`.
GateTapes = dict[tuple[MotionConfig, int, int], GateTape]


def xyz(x_eef: np.ndarray | Sequence[float]) -> tuple[float, float, float]:
    """The three coordinates of one end-effector sample as floats."""
    try:
        x0, x1, x2 = x_eef.tolist() if isinstance(x_eef, np.ndarray) else x_eef
        return float(x0), float(x1), float(x2)
    except (TypeError, ValueError):
        raise ValueError(f"x_eef must be 3 coordinates, got {x_eef!r}") from None


def frozen(p: np.ndarray) -> np.ndarray:
    """Mark ``p`` read-only and return it (a returned belief is never modified later)."""
    p.flags.writeable = False
    return p


def candidate_anchors(candidates: Sequence[Candidate]) -> np.ndarray:
    """The grasp centres c_k of ``candidates`` as an (N, 3) array; at least one candidate, all finite."""
    if len(candidates) == 0:
        raise ValueError("an estimator needs at least one candidate")
    anchors = np.array([np.asarray(c.anchor_base, dtype=float).reshape(3) for c in candidates])
    if not np.all(np.isfinite(anchors)):
        raise ValueError("candidate anchors must be finite")
    return anchors


def initial_belief(prior: np.ndarray | Sequence[float] | None, n: int, use_prior: bool) -> np.ndarray:
    """The normalised prior over ``n`` candidates (uniform when ``prior`` is None or ``use_prior`` is False)."""
    if prior is None or not use_prior:
        return frozen(np.full(n, 1.0 / n))
    p = np.array(prior, dtype=float).reshape(-1)
    if p.size != n:
        raise ValueError(f"prior has {p.size} entries for {n} candidates")
    total = float(p.sum())
    if not (np.all(np.isfinite(p)) and np.all(p >= 0) and total > 0):
        raise ValueError("prior must be finite, non-negative and not all zero")
    return frozen(p / total)


class GatedEstimator(Estimator):
    """Base of the estimators here: the gate decides when a step is scored; subclasses score it."""

    def __init__(self, motion: MotionConfig, use_prior: bool) -> None:
        self.motion = motion
        self._gate = MotionGate(motion)
        self._use_prior = use_prior
        self._p = frozen(np.ones(0))

    @property
    def probabilities(self) -> np.ndarray:
        return self._p

    def reset(self, candidates: Sequence[Candidate], prior: np.ndarray | None, t_ns: int) -> None:
        anchors = candidate_anchors(candidates)
        self._p = initial_belief(prior, len(anchors), self._use_prior)
        self._gate.reset(t_ns)
        self._prepare(candidates, anchors)

    def update(self, t_ns: int, x_eef: np.ndarray) -> np.ndarray:
        x0, x1, x2 = xyz(x_eef)
        return self._take(self._gate.push(t_ns, x0, x1, x2))

    def replay(self, tape: GateTape, out: np.ndarray) -> None:
        """``out[i]`` <- the belief after the tape's sample i, as :meth:`update` per sample would give it after a reset
        at the tape's start (only the samples the gate did not hold are visited); the gate ends as it would."""
        gate, take = self._gate, self._take
        p, since = self._p, 0
        for i, event, reading in tape.marks:
            gate.show(reading)
            q = take(event)
            if q is not p:
                out[since:i] = p
                p, since = q, i
        out[since:] = p
        gate.restore(tape.end)

    def _take(self, event: GateEvent) -> np.ndarray:
        """Act on what the gate made of a sample; return the belief."""
        if event is GateEvent.STEP:
            self._p = self._score(self._gate)
        elif event is GateEvent.START:
            self._start(self._gate)
        elif event is GateEvent.REANCHOR:
            self._reanchor(self._gate)
        return self._p

    @abstractmethod
    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        """Precompute per-candidate arrays for a new step."""

    @abstractmethod
    def _start(self, gate: MotionGate) -> None:
        """The first sample of the step: cache what the first step will be scored against."""

    def _reanchor(self, gate: MotionGate) -> None:
        """The anchor moved without evidence; by default the same as a start."""
        self._start(gate)

    @abstractmethod
    def _score(self, gate: MotionGate) -> np.ndarray:
        """Score the step the gate holds; return the new belief (a fresh array)."""


def belief_trace(
    estimator: Estimator,
    candidates: Sequence[Candidate],
    prior: np.ndarray | None,
    start_ns: int,
    times_ns: np.ndarray,
    positions: np.ndarray,
    tapes: GateTapes | None = None,
) -> BeliefTrace:
    """Run ``estimator`` over a step: reset at ``start_ns``, then one row per sample after it.

    Row 0 is the belief at ``start_ns`` (the prior); samples at or before ``start_ns`` are skipped. ``tapes`` (one
    dict per step, for the estimators here): the gate's tapes of these samples, used and filled, so that estimators
    and parameter vectors with the same motion setting gate the step once.
    """
    times = np.asarray(times_ns, dtype=np.int64)
    xs = np.asarray(positions, dtype=float)
    if xs.shape != (times.size, 3):
        raise ValueError(f"positions must be one 3D point per time ({times.size}, 3), got shape {xs.shape}")
    estimator.reset(candidates, prior, start_ns)
    keep = np.flatnonzero(times > start_ns)
    rows = np.empty((keep.size + 1, len(candidates)))
    rows[0] = estimator.probabilities
    if isinstance(estimator, GatedEstimator):
        key = (estimator.motion, int(start_ns), int(keep.size))
        tape = tapes.get(key) if tapes is not None else None
        if tape is None:
            tape = GateTape.cut(estimator.motion, start_ns, times[keep].tolist(), xs[keep].tolist())
            if tapes is not None:
                tapes[key] = tape
        estimator.replay(tape, rows[1:])
    else:
        for i, k in enumerate(keep, start=1):
            rows[i] = estimator.update(int(times[k]), xs[k])
    return BeliefTrace(
        tuple(c.candidate_id for c in candidates), np.concatenate([[start_ns], times[keep]]).astype(np.int64), rows
    )
