"""Published goal-inference rules run on GUIDER's candidates, for comparison with guider.

Every baseline sees the same conditioned motion as guider (smoothed x_eef, cut into
steps of at least ``min_step_m`` by :class:`~guider_viz.intent.base.MotionGate`), so a
comparison isolates the inference rule; a step's displacement plays the role of the
user's action u. Goals g are the candidates' grasp centres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from guider_viz.intent.base import GatedEstimator, MotionGate, frozen
from guider_viz.intent.config import DraganConfig, JavdaniConfig, VelocityAngleConfig, VosaConfig
from guider_viz.types import Candidate


def _distance_coefficients(anchors: np.ndarray) -> np.ndarray:
    """F (N, 5) with ``F @ (|x|^2, x, y, z, 1) = ||x - c_k||^2``."""
    return np.column_stack([np.ones(len(anchors)), -2 * anchors, np.einsum("ki,ki->k", anchors, anchors)])


def _distances(coef: np.ndarray, x: float, y: float, z: float) -> np.ndarray:
    d2 = coef @ np.array((x * x + y * y + z * z, x, y, z, 1.0))
    np.maximum(d2, 0.0, out=d2)
    return np.sqrt(d2, out=d2)


def _softmax(logits: np.ndarray) -> np.ndarray:
    logits -= logits.max()
    np.exp(logits, out=logits)
    logits /= np.add.reduce(logits)
    return frozen(logits)


class DraganEstimator(GatedEstimator):
    """Dragan & Srinivasa 2013: ``P(g | xi) ∝ P(g) exp(-beta s_g)``, ``s_g = C(xi_0:t) + C*(x_t -> g) - C*(x_0 -> g)``.

    Path length is the cost, so C* is the straight-line distance. C(xi_0:t) is the same
    for every goal and cancels in the normalisation; the belief is a function of x_0
    (the first sample of the step) and x_t only, so holding still changes nothing.
    """

    def __init__(self, config: DraganConfig = DraganConfig()) -> None:
        super().__init__(config.motion, config.use_prior)
        self.config = config

    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        self._coef = _distance_coefficients(anchors)
        self._log_prior = np.log(np.maximum(self._p, 1e-300))

    def _start(self, gate: MotionGate) -> None:
        self._d0 = _distances(self._coef, gate.x, gate.y, gate.z)

    def _reanchor(self, gate: MotionGate) -> None:
        """x_0 stays the first sample: a re-anchored gate changes nothing here."""

    def _score(self, gate: MotionGate) -> np.ndarray:
        s = _distances(self._coef, gate.x, gate.y, gate.z)
        s -= self._d0
        s *= -self.config.beta_per_m
        s += self._log_prior
        return _softmax(s)


class JavdaniEstimator(GatedEstimator):
    """Javdani et al. 2015/2018 predictor: ``log b(g) -= Q_g(x, u) - V_g(x)``, probabilities capped.

    ``V_g`` is a Huber function of the distance to g (quadratic within ``huber_delta_m``,
    linear with slope ``cost_per_m`` beyond) and ``Q_g(x, u) = c_g(x, u) + V_g(x + u)``
    with the action cost ``c_g(x, u) = V_g(d) - V_g(max(d - ||u||, 0))``, d = ||x - g||:
    what travelling ``||u||`` straight at g would have cost, so the cost is consistent
    with the value. Hence ``Q - V >= 0``, with equality exactly when moving straight at
    g, and ``u = 0`` (holding still) changes nothing. After each update no goal keeps
    more than ``max_probability``; the excess is spread evenly over the others.
    """

    def __init__(self, config: JavdaniConfig = JavdaniConfig()) -> None:
        super().__init__(config.motion, config.use_prior)
        self.config = config

    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        self._coef = _distance_coefficients(anchors)
        self._log_b = np.log(np.maximum(self._p, 1e-300))

    def _value(self, d: np.ndarray) -> np.ndarray:
        delta, slope = self.config.huber_delta_m, self.config.cost_per_m
        return np.where(d <= delta, slope * d * d / (2 * delta), slope * (d - delta / 2))

    def _start(self, gate: MotionGate) -> None:
        self._d_ref = _distances(self._coef, gate.x, gate.y, gate.z)

    def _score(self, gate: MotionGate) -> np.ndarray:
        cfg = self.config
        d = _distances(self._coef, gate.x, gate.y, gate.z)
        straight = np.maximum(self._d_ref - gate.step_length, 0.0)
        q_minus_v = self._value(d) - self._value(straight)  # c_g + V_g(x + u) - V_g(x)
        self._d_ref = d
        log_b = self._log_b - q_minus_v
        log_b -= log_b.max()
        p = np.exp(log_b)
        p /= p.sum()
        if p.size > 1 and p.max() > cfg.max_probability:
            top = int(np.argmax(p))
            excess = p[top] - cfg.max_probability
            p += excess / (p.size - 1)
            p[top] = cfg.max_probability
        self._log_b = np.log(np.maximum(p, 1e-300))
        return frozen(p)


class VosaEstimator(GatedEstimator):
    """Belsare et al. 2025: memoryless ``c_g = clip(0.3 u_h . unit(g - x) + 0.7 exp(-||x - g||), 0, 1)``, softmax
    over goals.

    u_h is the unit direction of the last step; x the smoothed position at its end.
    The confidences are recomputed at every scored step and held in between; at the
    first sample (and after drift) the hand counts as still (u_h = 0). The rule has no
    prior: ``reset``'s prior is not used.
    """

    def __init__(self, config: VosaConfig = VosaConfig()) -> None:
        super().__init__(config.motion, use_prior=False)
        self.config = config

    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        self._anchors = anchors

    def _confidence(self, position: np.ndarray, direction: np.ndarray | None) -> np.ndarray:
        cfg = self.config
        to_goal = self._anchors - position
        dist = np.sqrt(np.einsum("ki,ki->k", to_goal, to_goal))
        c = cfg.proximity_weight * np.exp(-dist / cfg.proximity_scale_m)
        if direction is not None:
            c += cfg.direction_weight * (to_goal @ direction) / np.maximum(dist, 1e-12)
        np.clip(c, 0.0, 1.0, out=c)
        c /= cfg.temperature
        return _softmax(c)

    def _start(self, gate: MotionGate) -> None:
        self._p = self._confidence(gate.position, None)

    def _score(self, gate: MotionGate) -> np.ndarray:
        return self._confidence(gate.position, gate.step / gate.step_length)


class VelocityAngleEstimator(GatedEstimator):
    """Sticky Markov filter: likelihood ``(cos theta + 1) / 2`` for theta <= 45° (else 0); stay 1 - p, switch
    p / (N - 1).

    theta is the angle between a step and the direction from its start to the goal.
    Each step first applies the transition, then the likelihood; when no goal lies
    within the angle the transition alone is kept (there is no evidence to normalise).
    """

    def __init__(self, config: VelocityAngleConfig = VelocityAngleConfig()) -> None:
        super().__init__(config.motion, config.use_prior)
        self.config = config
        self._cos_max = math.cos(math.radians(config.max_angle_deg))

    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        self._anchors = anchors

    def _start(self, gate: MotionGate) -> None:
        self._to_goal = self._anchors - gate.position
        self._dist = np.maximum(np.sqrt(np.einsum("ki,ki->k", self._to_goal, self._to_goal)), 1e-12)

    def _score(self, gate: MotionGate) -> np.ndarray:
        cos = (self._to_goal @ gate.step) / (self._dist * gate.step_length)
        self._start(gate)
        n = cos.size
        p = self._p
        if n > 1:
            switch = self.config.switch_probability
            p = (1 - switch) * p + switch / (n - 1) * (1 - p)
        likelihood = np.where(cos >= self._cos_max, (cos + 1) / 2, 0.0)
        posterior = p * likelihood
        total = posterior.sum()
        return frozen(posterior / total if total > 0 else p / p.sum())
