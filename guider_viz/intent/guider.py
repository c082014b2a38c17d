"""GUIDER's evolving-phase operator U: a recursive Bayesian filter over the fixed candidates.

Each scored step (see :class:`~guider_viz.intent.base.MotionGate`: smoothed x_eef, at
least ``min_step_m`` of travel) from x to x' updates the belief as

    p_k  <-  (1 - eta) p_k + eta / N                            (sticky transition)
    e_k   =  clip(beta * (V_k(x) - V_k(x')), -E, E)             (Boltzmann-rational evidence, saturated)
    p_k  <-  p_k exp(e_k) / sum_j p_j exp(e_j)

with the cost-to-go ``V_k(x) = 1/2 ln(epsilon^2 + ||M_k (x - c_k)||^2)`` (a smooth
``ln(epsilon + d)``), c_k the candidate's grasp centre and ``M_k`` scaling offsets across
the approach axis by ``lateral_scale``. This is the step likelihood
``exp(-beta (cost(step) - progress_k))`` of the spec with progress measured in
log-distance; the step's own cost is common to every candidate and cancels in the
normalisation. Why it is robust rather than fitted:

* the evidence telescopes: without transition and saturation the log-odds of two
  candidates only depend on where the path started and where it is now, so jitter,
  detours and back-and-forth moves cancel instead of accumulating;
* log-distance makes the evidence relative (1 cm closer counts more at 5 cm than at
  50 cm), so the last centimetres of a slow final approach separate candidates 3-5 cm
  apart, and a far candidate on the same line gains less than the near one;
* lateral_scale models the teleoperated top-down grasp: the operator aligns above the
  target and then descends, so sideways offsets are the expensive ones;
* evidence and forgetting are per distance travelled (scored steps are about
  min_step_m long at any practical sample rate), never per sample or per second:
  pauses, sample rate and speed do not matter, and at standstill the belief holds exactly;
* saturation bounds what one glitch can do, and the transition keeps every probability
  above eta/N * exp(-2E) > 0 (the floor), so belief recovers after a detour.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from guider_viz.intent.base import GatedEstimator, MotionGate, frozen
from guider_viz.intent.config import ApproachAxis, GuiderConfig
from guider_viz.types import Candidate

_Z = np.array([0.0, 0.0, 1.0])


def approach_axes(candidates: Sequence[Candidate], axis: ApproachAxis) -> np.ndarray:
    """Unit approach axes (N, 3): base z, or each candidate's ``approach_base`` (base z where unusable)."""
    out = np.tile(_Z, (len(candidates), 1))
    if axis is ApproachAxis.CANDIDATE:
        for k, c in enumerate(candidates):
            a = np.asarray(c.approach_base, dtype=float).reshape(-1)
            norm = float(np.sqrt(a @ a)) if a.size == 3 and np.all(np.isfinite(a)) else 0.0
            if norm > 1e-9:
                out[k] = a / norm
    return out


def potential_coefficients(anchors: np.ndarray, axes: np.ndarray, lateral_scale: float, offset_m: float) -> np.ndarray:
    """Coefficients F (N, 10) with ``F @ phi(x) = epsilon^2 + ||M_k (x - c_k)||^2`` (see :func:`features`)."""
    s2 = lateral_scale ** 2
    G = s2 * np.eye(3)[None] + (1.0 - s2) * axes[:, :, None] * axes[:, None, :]  # M_k^T M_k, (N, 3, 3)
    Gc = np.einsum("kij,kj->ki", G, anchors)
    return np.column_stack([
        G[:, 0, 0], G[:, 1, 1], G[:, 2, 2], 2 * G[:, 0, 1], 2 * G[:, 0, 2], 2 * G[:, 1, 2],
        -2 * Gc, np.einsum("ki,ki->k", anchors, Gc) + offset_m ** 2,
    ])


def features(x: float, y: float, z: float) -> np.ndarray:
    """The monomials phi(x) that :func:`potential_coefficients` weighs."""
    return np.array((x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, 1.0))


class GuiderEstimator(GatedEstimator):
    """The default estimator ("guider"); with ``use_prior=False`` the uniform-prior ablation."""

    def __init__(self, config: GuiderConfig = GuiderConfig()) -> None:
        super().__init__(config.motion, config.use_prior)
        self.config = config
        self._half_beta = config.beta / 2
        bound = np.exp(2 * config.max_step_evidence / config.beta)  # |e_k| <= E as a bound on the ratio
        self._ratio_lo, self._ratio_hi = 1 / bound, bound

    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        cfg = self.config
        n = len(anchors)
        axes = approach_axes(candidates, cfg.approach_axis)
        self._coef = potential_coefficients(anchors, axes, cfg.lateral_scale, cfg.distance_offset_m)
        self._d_ref = np.empty(n)  # epsilon^2 + ||M_k (x - c_k)||^2 at the anchor
        self._d = np.empty(n)
        self._spread = cfg.eta / (n * (1 - cfg.eta))  # (1 - eta) p + eta/N, up to the normaliser

    def _start(self, gate: MotionGate) -> None:
        np.dot(self._coef, features(gate.x, gate.y, gate.z), out=self._d_ref)

    def _score(self, gate: MotionGate) -> np.ndarray:
        d = self._d
        np.dot(self._coef, features(gate.x, gate.y, gate.z), out=d)
        ratio = self._d_ref / d  # exp(e_k) = ratio_k ** (beta / 2)
        self._d, self._d_ref = self._d_ref, d
        np.minimum(ratio, self._ratio_hi, out=ratio)
        np.maximum(ratio, self._ratio_lo, out=ratio)
        np.power(ratio, self._half_beta, out=ratio)
        p = self._p + self._spread
        p *= ratio
        p /= np.add.reduce(p)
        return frozen(p)
