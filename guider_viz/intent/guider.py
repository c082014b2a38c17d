"""GUIDER's evolving-phase operator U: a recursive Bayesian filter over the fixed candidates.

Each scored step (see :class:`~guider_viz.intent.base.MotionGate`: smoothed x_eef, at
least ``min_step_m`` of travel) from x to x', of length L taking dt seconds, updates the
belief as

    w    =  1 - exp(-lambda * min(dt, T_gap))                  (sticky transition, a rate per second)
    p_k  <-  (1 - w) p_k + w / N
    e_k   =  clip(beta * (V_k(x) - V_k(x')), -E L, E L)          (Boltzmann-rational evidence, saturated per metre)
    p_k  <-  max(p_k exp(e_k) / sum_j p_j exp(e_j), floor)      (renormalised)

with the cost-to-go ``V_k(x) = ln(epsilon + ||M_k (x - c_k)||)``, c_k the candidate's grasp
centre and ``M_k`` scaling offsets across the approach axis by ``lateral_scale``. This is the step likelihood
``exp(-beta (cost(step) - progress_k))`` of the spec with progress measured in
log-distance; the step's own cost is common to every candidate and cancels in the
normalisation.

The goal is the grasp, not its centre point: the fingers close around the object, so the
TCP ends up to ``grasp_depth_m`` (D) past c_k along the approach direction a_k (down, or the
candidate's approach). The potential's goal is the half-line past g_k = c_k + D a_k: with
s = a_k . (x - g_k) the offset along the approach, the along-axis part of ``||M_k (x - g_k)||^2``
is ``min(s, 0)^2`` instead of s^2 (lateral offsets keep their cost), so a descent into the grasp
is progress toward k all the way to D, and free beyond. The default 0.045 m is the Franka hand's:
the pads' centre is 0.1034 m out along the hand, the fingers start at 0.0584 m, so the TCP can sink
0.045 m below the top it grasps. With a point goal at c_k (D = 0) the last centimetres of a descent
into the grasp counted against the target, with a log-distance's weight near c_k (the stability lost
within 5 cm of the target in issue 11's simulated trials); with the segment from c_k to g_k free
(the first fix) the descent was no progress for the target but progress toward every candidate lower
down, which with a large beta took the target's place within 2 cm of it (tested: descending into the
grasp raises the target). V_k is still a potential, so the evidence telescopes as before.

Heading evidence (``heading_gain_per_m`` kappa > 0; off by default). Each candidate also
keeps a directional log-likelihood H_k, a von Mises-like ``kappa (cos theta_k - 1)`` per
metre travelled (theta_k the angle between the motion and the direction to c_k), forgotten
over ``heading_memory_m`` (l) metres. Over a straight piece of length L from x to x'

    H_k  <-  exp(-L / l) H_k + kappa s(L / l) (|x - c_k| - |x' - c_k| - L),   s(a) = (1 - exp(-a)) / a

(the integral of cos theta_k over the piece is exactly the Euclidean progress
``|x - c_k| - |x' - c_k|``, weighted as if spread evenly over the piece), and the output belief
is ``p_k exp(H_k)`` renormalised (then floored), with p the filter above. Forgetting is what
makes it a heading term: never forgotten (l = inf) it telescopes to ``kappa (d_k(start) -
d_k(now))``, Dragan's rule with ``beta_per_m = kappa`` (tested), which again depends on the
start and the current position only; forgotten over l it weighs the last l metres, so the
current heading counts, as in vosa, but accumulated per metre: the same path at another sample
rate or speed gives the same H (tested), jitter under the gate's ``min_step_m`` is never
scored, and |H_k| <= 2 kappa l bounds what one heading can do. It is kept outside the filter
(no transition, saturation or floor act on it): it is recent evidence, not a belief to recover.

Effort prior (``effort_prior`` gamma in [0, 1]; 0 by default). At the step's first sample x_s the prior
is weighted by how cheap each candidate is to reach from there,

    p_k(t0)  <-  p_k(t0) exp(-gamma beta V_k(x_s))                  (renormalised, floored)

Dragan's rule (gamma = 0) assumes the goal was chosen regardless of its cost, so the evidence is
relative to the start: a candidate next to the hand at the trigger gains least from being approached.
An operator who picks goal and path together, Boltzmann-rationally with the same beta (MaxEnt over
every path to every goal, P(g) proportional to exp(-beta V_g(x_s))), gives gamma = 1: the start's term of
the telescoped evidence cancels and, without transition, saturation and floor, the belief is
``p_k(t0) exp(-beta V_k(x))`` at the present x, the nearest candidate in the filter's potential,
memoryless as vosa's proximity term (tested). gamma in between mixes the two models. It depends on x_s
only, so every invariance below holds with it (tested); a re-anchored gate (drift) does not apply it again.

Proximity term (``proximity_per_m`` lambda >= 0; 0 by default). The output belief is also weighted by how far the
present anchor x is from each grasp, ``exp(-lambda d_k(x))`` with ``d_k = ||M_k (x - g_k)||`` in the filter's
metric (lateral offsets scaled, the grasp's depth included). It is Dragan's MaxEnt posterior for an operator who
chooses goal and path together with path length as the cost (the prior exp(-lambda C*(x_s -> g)) cancels the
start's term and leaves exp(-lambda C*(x -> g))): the effort prior above with path length instead of log-distance.
Log-distance is relative, so 30-40 cm out, where goals differ by 1-2 cm in distance, V_k barely separates them
(1 cm there weighs about a ninth of 1 cm at 4 cm); an absolute distance does, as vosa's proximity term
``exp(-||x - g|| / s)`` does. Like the heading evidence it is kept outside the filter and is not accumulated:
it depends on the present anchor only (set at the first sample and at each scored step; drift is no evidence),
so every invariance below holds with it (tested) and a point of a path gets the same term however it was reached.

Prior weight (``prior_weight`` alpha in [0, 1]; 1 by default = the prior as given). The filter starts from
``p(t0) ** alpha`` renormalised: how far the perception prior is trusted. 0 is the uniform-prior ablation; ``guider-viz
calibrate`` fits alpha on labelled steps, so a prior that does not predict the targets (the simulator's target-agnostic
footprint prior, F_static's saliency on a table whose objects are all equally likely goals) is discounted, and one that
does keeps its weight. It acts on p(t0) only, so every invariance below holds with it.

Invariances (tested in tests/test_intent_properties.py):

* the evidence telescopes: without transition, saturation and floor the log-odds of two
  candidates only depend on where the path started and where it is now, so jitter,
  detours and back-and-forth moves cancel, and neither the sample rate nor the speed
  changes the belief at a point of the path;
* the saturation is per metre of the step (E L), not per step, and a step longer than
  ``min_step_m`` is scored piece by piece (pieces of at most ``min_step_m``: transition,
  saturation and floor, the parts that do not telescope), so they act the same way whether a
  metre is cut into 200 steps (100 Hz, slow) or into 5 (20 Hz, fast);
* the transition is a rate per second of motion: mixing over dt1 then dt2 equals mixing
  over dt1 + dt2, so it does not depend on the sample rate either. It does depend on
  the time a path takes (that is what re-targeting is: changing one's mind takes
  time, not distance); set ``transition_rate_per_s = 0`` for a belief that depends on
  the path only. One step spreads mass for at most ``max_transition_gap_s``, so a pause
  (no step is scored while still) is not taken as a change of mind.

Deviation from the first version (which mixed ``eta`` per scored step and saturated
each step at a fixed number of nats): per-step constants made the forgetting per metre
proportional to the number of steps, so fast or sparsely sampled reaches lost most of
their evidence (the lag on real 20 Hz reaches in issue 11). The spec's "mix eta/N of mass
before each update" is kept as the same mixing with ``eta = w(dt)``.

Why it is robust rather than fitted:

* log-distance makes the evidence relative (1 cm closer counts more at 5 cm than at
  50 cm), so the last centimetres of a slow final approach separate candidates 3-5 cm
  apart, and a far candidate on the same line gains less than the near one; a larger
  ``distance_offset_m`` moves it toward path-length progress (``ln(epsilon + d)`` is
  ``ln(epsilon) + d / epsilon`` for d << epsilon: Dragan's rule with ``beta_per_m = beta / epsilon``),
  which ``guider-viz calibrate`` can choose. (The potential was ``1/2 ln(epsilon^2 + d^2)`` before:
  quadratic within epsilon, so no offset gave path-length progress and dragan's rule was outside
  guider's family);
* lateral_scale models the teleoperated top-down grasp: the operator aligns above the
  target and then descends, so sideways offsets are the expensive ones;
* at standstill the belief holds exactly (no step is scored);
* saturation bounds what one glitch can do, and the floor keeps every candidate alive,
  so belief recovers after a detour within a bounded amount of evidence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from guider_viz.intent.base import GatedEstimator, MotionGate, frozen
from guider_viz.intent.config import ApproachAxis, GuiderConfig
from guider_viz.types import Candidate

_DOWN = np.array([0.0, 0.0, -1.0])


def approach_axes(candidates: Sequence[Candidate], axis: ApproachAxis) -> np.ndarray:
    """Unit approach directions (N, 3), the way the gripper moves into the grasp: down (base -z), or each
    candidate's ``approach_base`` (down where unusable)."""
    out = np.tile(_DOWN, (len(candidates), 1))
    if axis is ApproachAxis.CANDIDATE:
        for k, c in enumerate(candidates):
            a = np.asarray(c.approach_base, dtype=float).reshape(-1)
            norm = float(np.sqrt(a @ a)) if a.size == 3 and np.all(np.isfinite(a)) else 0.0
            if norm > 1e-9:
                out[k] = a / norm
    return out


def potential_coefficients(anchors: np.ndarray, axes: np.ndarray, lateral_scale: float) -> np.ndarray:
    """Coefficients F (N, 10) with ``F @ phi(x) = ||M_k (x - c_k)||^2`` (see :func:`features`)."""
    s2 = lateral_scale**2
    G = s2 * np.eye(3)[None] + (1.0 - s2) * axes[:, :, None] * axes[:, None, :]  # M_k^T M_k, (N, 3, 3)
    Gc = np.einsum("kij,kj->ki", G, anchors)
    return np.column_stack(
        [
            G[:, 0, 0],
            G[:, 1, 1],
            G[:, 2, 2],
            2 * G[:, 0, 1],
            2 * G[:, 0, 2],
            2 * G[:, 1, 2],
            -2 * Gc,
            np.einsum("ki,ki->k", anchors, Gc),
        ]
    )


def features(x: float, y: float, z: float) -> np.ndarray:
    """The monomials phi(x) that :func:`potential_coefficients` weighs."""
    return np.array((x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, 1.0))


class GuiderEstimator(GatedEstimator):
    """The default estimator ("guider"); with ``use_prior=False`` the uniform-prior ablation."""

    def __init__(self, config: GuiderConfig = GuiderConfig()) -> None:
        super().__init__(config.motion, config.use_prior)
        self.config = config
        self._beta = config.beta
        self._ratio_log_bound = config.max_evidence_per_m / config.beta  # |e_k| <= E L as a bound on ln(ratio) per m
        self._rate_per_ns = config.transition_rate_per_s * 1e-9
        self._gap_ns = config.max_transition_gap_s * 1e9
        self._resolution = config.motion.min_step_m  # the saturation acts on pieces of at most this length
        self._kappa = config.heading_gain_per_m
        self._memory = config.heading_memory_m
        self._depth = config.grasp_depth_m
        self._effort = config.effort_prior * config.beta  # exp(-effort beta V_k) = r_k ** -(effort beta)
        self._proximity = config.proximity_per_m
        self._offset = config.distance_offset_m  # epsilon: r_k - epsilon = ||M_k (x - g_k)||

    def _prepare(self, candidates: Sequence[Candidate], anchors: np.ndarray) -> None:
        cfg = self.config
        n = len(anchors)
        axes = approach_axes(candidates, cfg.approach_axis)
        goals = anchors + self._depth * axes  # g_k: the bottom of the grasp
        coef = potential_coefficients(goals, axes, cfg.lateral_scale)
        if self._kappa > 0:  # and ||x - c_k||^2, for the heading evidence: one product gives all
            coef = np.vstack([coef, potential_coefficients(anchors, axes, 1.0)])
        if self._depth > 0:  # and s_k = a_k . (x - g_k), the offset along the approach (the last N rows)
            along = np.zeros((n, coef.shape[1]))
            along[:, 6:9], along[:, 9] = axes, -np.einsum("ki,ki->k", axes, goals)
            coef = np.vstack([coef, along])
        # s_k <= 0 for every k above the highest g_k when the approach is down: no correction (a shortcut, exact)
        self._top = float(goals[:, 2].max()) if cfg.approach_axis is ApproachAxis.VERTICAL and n else math.inf
        self._coef = coef
        self._n = n
        self._d_ref = np.empty(len(coef))  # r_k = exp(V_k) (then ||x - c_k||^2, s_k) at the anchor
        self._d = np.empty(len(coef))
        self._floor = min(cfg.min_probability, 0.5 / n)
        if cfg.prior_weight != 1 and n:  # the prior tempered: p(t0) ** alpha, renormalised (0 ** 0 = 1: uniform)
            tempered = np.power(self._p, cfg.prior_weight)
            self._p = frozen(tempered / tempered.sum())
        self._filter = self._p  # the filter's belief; the output adds the heading evidence to it
        self._heading = np.zeros(n)  # H_k: the heading log-likelihood, forgotten over heading_memory_m

    def _start(self, gate: MotionGate) -> None:
        self._potential(gate.x, gate.y, gate.z, self._d_ref)
        if self._effort > 0:  # the effort prior, at the step's first sample
            weight = np.log(self._d_ref[: self._n])  # V_k(x_s)
            weight *= -self._effort
            weight -= weight.max()
            self._filter = self._floored(self._filter * np.exp(weight, out=weight))
        if self._effort > 0 or self._proximity > 0:
            self._p = self._output()

    def _reanchor(self, gate: MotionGate) -> None:
        """Drift moved the anchor without evidence: only the potential's reference moves (no second effort prior)."""
        self._potential(gate.x, gate.y, gate.z, self._d_ref)

    def _potential(self, x: float, y: float, z: float, out: np.ndarray) -> np.ndarray:
        """``out`` <- r_k = exp(V_k(x)) = epsilon + ||M_k (x - g_k)|| with the offset along the approach past g_k
        free (then ||x - c_k||^2 for the heading evidence, and s_k); returns ``out``."""
        np.dot(self._coef, features(x, y, z), out=out)
        r = out[: self._n]
        if self._depth > 0 and z < self._top:  # s^2 - min(s, 0)^2 = max(s, 0)^2
            past = np.maximum(out[-self._n :], 0.0)
            r -= past * past
        np.maximum(r, 0.0, out=r)  # a square: only rounding makes it negative
        np.sqrt(r, out=r)
        r += self._offset
        return out

    def _clipped_ratio(self, d_from: np.ndarray, d_to: np.ndarray, length: float) -> np.ndarray:
        """exp(e_k) of a straight piece of ``length`` metres: the ratio r_k(x) / r_k(x') = exp(V_k(x) - V_k(x'))
        clipped at exp(E L / beta), to the power beta."""
        ratio = d_from / d_to
        bound = math.exp(min(self._ratio_log_bound * length, 700.0))  # 700: below float overflow
        np.minimum(ratio, bound, out=ratio)
        np.maximum(ratio, 1 / bound, out=ratio)
        return np.power(ratio, self._beta, out=ratio)

    def _score(self, gate: MotionGate) -> np.ndarray:
        d = self._d
        self._potential(gate.x, gate.y, gate.z, d)
        # a long step (fast motion, sparse samples) is scored piece by piece, as if it had been sampled densely:
        # transition, saturation and floor are what does not telescope
        pieces = max(math.ceil(gate.step_length / self._resolution - 1e-9), 1)
        spread = 0.0
        if self._rate_per_ns > 0:
            w = -math.expm1(-self._rate_per_ns * min(gate.step_ns, self._gap_ns) / pieces)
            spread = w / (self._n * (1 - w))  # (1 - w) p + w / N, up to the normaliser
        start = np.array((gate.x - gate.dx, gate.y - gate.dy, gate.z - gate.dz))
        n, length = self._n, gate.step_length / pieces
        p, d_from = self._filter, self._d_ref
        for i in range(1, pieces + 1):
            if i < pieces:
                x, y, z = start + gate.step * (i / pieces)
                d_to = self._potential(float(x), float(y), float(z), np.empty(len(d)))
            else:
                d_to = d
            p = p + spread
            p *= self._clipped_ratio(d_from[:n], d_to[:n], length)
            p = self._floored(p)
            if self._kappa > 0:
                self._add_heading(d_from[n : 2 * n], d_to[n : 2 * n], length)
            d_from = d_to
        self._d, self._d_ref = self._d_ref, d
        self._filter = p
        return self._output()

    def _output(self) -> np.ndarray:
        """The output belief: the filter's, times the heading evidence and the proximity term at the anchor."""
        if self._kappa == 0 and self._proximity == 0:
            return frozen(self._filter)  # never changed in place: each step's filter is a fresh array
        out = np.log(self._filter)
        if self._kappa > 0:
            out += self._heading
        if self._proximity > 0:
            out -= self._proximity * (self._d_ref[: self._n] - self._offset)
        return frozen(self._floored(np.exp(out - out.max(), out=out)))

    def _add_heading(self, d2_from: np.ndarray, d2_to: np.ndarray, length: float) -> None:
        """Forget over ``length`` metres, then add a straight piece's kappa (d_k(x) - d_k(x') - L) = kappa L (cos - 1).

        The piece's evidence is weighted as if it were spread evenly over it (exact for a constant heading).
        """
        fade = length / self._memory
        share = -math.expm1(-fade) / fade if fade > 0 else 1.0  # mean of exp(-s / memory) over the piece
        progress = np.sqrt(np.maximum(d2_from, 0.0)) - np.sqrt(np.maximum(d2_to, 0.0))
        self._heading *= math.exp(-fade)
        self._heading += (self._kappa * share) * (progress - length)

    def _floored(self, p: np.ndarray) -> np.ndarray:
        """``p`` normalised, then floored at the minimum probability and normalised again (in place)."""
        p /= np.add.reduce(p)
        if p.min() < self._floor:
            np.maximum(p, self._floor, out=p)
            p /= np.add.reduce(p)
        return p
