"""Fitting each estimator's free parameters on labelled steps, with leave-one-trial-out cross-validation.

A calibration scores every estimator on a fixed set of parameter vectors: the defaults
plus a scrambled Sobol sample of each parameter's range (:data:`SPACES`, log-uniform
where a parameter is a scale). Each step is run once per vector, so every fold of the
cross-validation chooses among the same vectors at no extra cost, and the held-out
figures come from exactly the procedure that gives the final parameters. An optional
local search (``refine``, :func:`refine_vectors`) then adds points around each fit's best,
found on that fit's training trials only, so the held-out figures stay out-of-sample; the
grid's budget and the search's rule are the same for every estimator (a grid of M points is
spaced about M^(-1/d) in d dimensions: the search matters most where d is large). Objectives:

* ``logprob`` (default): maximise the mean over steps of the time-averaged log-probability
  of the labelled target over the approach [t_s, t_g] (see
  :func:`guider_viz.metrics.target_log_probability`);
* ``tcp``: minimise the mean TCP (a never-confident step counts as its whole human time)
  subject to mean prediction stability >= ``min_stability`` (when no vector meets it,
  the most stable one).

guider and guider-uniform share the ``[intent.guider]`` section: the fit is guider's (with
the prior where steps have one), and the ablation takes the same parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from guider_viz.errors import ConfigError
from guider_viz.intent.base import GateTapes
from guider_viz.intent.config import IntentConfig
from guider_viz.metrics import StepMetrics, target_log_probability


@dataclass(frozen=True)
class Parameter:
    """A free parameter: ``name`` in the estimator's section (``motion.x`` in its motion table), its range and scale.

    A log-scaled parameter is a scale, and its range a search window rather than its domain: a fit at an end of it is
    flagged (:func:`edge_parameters`). A linear one here spans its domain (a share, an angle)."""

    name: str
    low: float
    high: float
    log: bool = True


#: Config section of each estimator.
SECTIONS = {
    "guider": "guider",
    "guider-uniform": "guider",
    "dragan": "dragan",
    "javdani": "javdani",
    "vosa": "vosa",
    "velocity-angle": "velocity_angle",
}

#: The free parameters of each estimator's published rule (and guider's filter), with the ranges searched.
SPACES: dict[str, tuple[Parameter, ...]] = {
    "guider": (
        Parameter("beta", 0.5, 500.0),
        Parameter("distance_offset_m", 0.003, 3.0),
        Parameter("transition_rate_per_s", 0.001, 2.0),
        Parameter("max_evidence_per_m", 10.0, 2000.0),
        Parameter("motion.smoothing_s", 0.005, 0.5),
        Parameter("prior_weight", 0.0, 1.0, log=False),
    ),  # not the heading evidence (heading_gain_per_m, heading_memory_m): no measurable gain, two more dimensions;
    # nor the proximity term (proximity_per_m), the lateral scale or the effort prior: each further dimension lost
    # more to grid density and selection noise than it gained (issue 11's goal sets, held-out wins at equal
    # stability of 24: with the proximity term 13 vs 18, 8 vs 11, 10 vs 13 on three seeds; with lateral_scale and
    # effort_prior 12 vs 14 on seed 8191; with lateral_scale alone, 1-6, 27 vs 31 of 48 on seeds 1234 and 9001)
    "dragan": (Parameter("beta_per_m", 2.0, 400.0),),
    "javdani": (
        Parameter("huber_delta_m", 0.0005, 0.3),
        Parameter("cost_per_m", 2.0, 20000.0),
    ),  # was 0.005-0.3 m and 2-400 /m: fits sat at both ends (issue 11's goal sets); with these, held-out TCP fell on
    # all 18 style-seed pairs measured (seeds 1234, 9001, 4242), at lower held-out stability nearer the bound
    "vosa": (
        Parameter("direction_weight", 0.01, 3.0),
        Parameter("proximity_scale_m", 0.02, 2.0),
        Parameter("temperature", 0.01, 2.0),
    ),
    "velocity-angle": (Parameter("max_angle_deg", 10.0, 89.0, log=False), Parameter("switch_probability", 1e-4, 0.3)),
}

OBJECTIVES = ("logprob", "tcp")


def _get(intent: IntentConfig, estimator: str, name: str) -> float:
    section = getattr(intent, SECTIONS[estimator])
    if name.startswith("motion."):
        return float(getattr(section.motion, name.split(".", 1)[1]))
    return float(getattr(section, name))


def with_parameters(intent: IntentConfig, estimator: str, values: dict[str, float]) -> IntentConfig:
    """``intent`` with ``values`` (names as in :data:`SPACES`) set in ``estimator``'s section."""
    key = SECTIONS[estimator]
    section = getattr(intent, key)
    plain = {k: v for k, v in values.items() if not k.startswith("motion.")}
    motion = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("motion.")}
    if motion:
        plain["motion"] = replace(section.motion, **motion)
    return replace(intent, **{key: replace(section, **plain)})


def _space(estimator: str) -> tuple[Parameter, ...]:
    return SPACES["guider" if estimator == "guider-uniform" else estimator]


def _from_unit(p: Parameter, u: float) -> float:
    """The value at ``u`` in [0, 1] of ``p``'s range (log-uniform where ``p.log``), to 4 significant digits."""
    v = math.exp(math.log(p.low) + u * (math.log(p.high) - math.log(p.low))) if p.log else p.low + u * (p.high - p.low)
    return float(f"{v:.4g}")


def _to_unit(p: Parameter, v: float) -> float:
    """Where ``v`` lies in ``p``'s range, as a share in [0, 1] (clipped; a default of 0 on a log scale: 0)."""
    u = (math.log(max(v, p.low) / p.low) / math.log(p.high / p.low)) if p.log else (v - p.low) / (p.high - p.low)
    return min(max(u, 0.0), 1.0)


def parameter_vectors(estimator: str, base: IntentConfig, count: int, seed: int = 0) -> list[dict[str, float]]:
    """The defaults of ``base`` followed by ``count - 1`` scrambled-Sobol points of the estimator's space."""
    from scipy.stats import qmc

    space = _space(estimator)
    out = [{p.name: _get(base, estimator, p.name) for p in space}]
    if count > 1:
        unit = qmc.Sobol(len(space), scramble=True, seed=seed).random_base2(math.ceil(math.log2(count - 1)))[
            : count - 1
        ]
        out += [{p.name: _from_unit(p, u) for u, p in zip(row, space)} for row in unit]
    return out


def local_vectors(
    estimator: str, center: dict[str, float], count: int, scale: float, seed: Sequence[int]
) -> list[dict[str, float]]:
    """``count`` points around ``center``: Gaussian steps of ``scale`` in the unit cube of the estimator's space
    (the same log or linear scale as :func:`parameter_vectors`), clipped to the ranges. The random steps depend on
    ``seed`` and on ``center``'s values only."""
    space = _space(estimator)
    unit = np.array([_to_unit(p, center[p.name]) for p in space])
    rng = np.random.default_rng([*seed, *np.round(unit * 1e6).astype(int).tolist()])
    steps = np.clip(unit + rng.normal(scale=scale, size=(count, len(space))), 0.0, 1.0)
    return [{p.name: _from_unit(p, float(u)) for u, p in zip(row, space)} for row in steps]


@dataclass(frozen=True)
class StepScores:
    """Per parameter vector (rows) and step (columns): the objective's ingredients and the full step metrics."""

    log_probability: np.ndarray  # (M, S) time-averaged ln P(target) over the approach
    tcp_s: np.ndarray  # (M, S) TCP, the human time where never confident
    stability: np.ndarray  # (M, S) stability, NaN where never confident
    metrics: list[list[StepMetrics]] = field(repr=False)


def score_steps(
    steps: Sequence,
    estimator: str,
    base: IntentConfig,
    vectors: Sequence[dict[str, float]],
    progress: Callable[[], None] | None = None,
    only: Sequence[int] | None = None,
) -> StepScores:
    """Run ``estimator`` with every parameter vector (or the indices ``only``; the rest stay NaN) over every step
    (labelled steps only: see ``LabelledStep.labelled``). Where no motion parameter is searched, every vector gates a
    step the same way, so the gate runs once per step (its tape is replayed); otherwise each vector gates anew (a tape
    per vector would cost memory for nothing)."""
    from guider_viz.labelled_steps import labelled_step_metrics, run_estimator

    m, s = len(vectors), len(steps)
    logp, tcp, stab = np.full((m, s), np.nan), np.full((m, s), np.nan), np.full((m, s), np.nan)
    metrics: list[list[StepMetrics]] = [[] for _ in range(m)]
    shared_gate = not any(p.name.startswith("motion.") for p in _space(estimator))
    tapes: list[GateTapes | None] = [{} if shared_gate else None for _ in steps]
    until_grasp = [_until_grasp(step) for step in steps]
    for i in range(m) if only is None else only:
        values = vectors[i]
        intent = with_parameters(base, estimator, values)
        row = []
        for j, step in enumerate(steps):
            trace = run_estimator(until_grasp[j], estimator, intent, tapes[j])
            mt = labelled_step_metrics(step, trace, estimator)
            row.append(mt)
            logp[i, j] = target_log_probability(
                trace, step.candidates, step.target_object_id, step.start_ns, step.grasp_ns
            )
            elapsed_ns = mt.tcp_ns if mt.tcp_ns is not None else mt.human_time_ns
            tcp[i, j] = np.nan if elapsed_ns is None else elapsed_ns / 1e9
            if mt.stability is not None:
                stab[i, j] = mt.stability
        metrics[i] = row
        if progress:
            progress()
    return StepScores(logp, tcp, stab, metrics)


def _until_grasp(step):
    """The step without the samples after its first grasp (they cannot change its metrics)."""
    keep = int(np.searchsorted(step.times_ns, step.grasp_ns, side="right"))
    return replace(step, times_ns=step.times_ns[:keep], positions=step.positions[:keep])


def objective_values(scores: StepScores, columns: np.ndarray, objective: str, min_stability: float) -> np.ndarray:
    """The objective of every vector over the steps ``columns`` (to maximise)."""
    if objective == "logprob":
        return scores.log_probability[:, columns].mean(axis=1)
    tcp = scores.tcp_s[:, columns].mean(axis=1)
    stabilities = scores.stability[:, columns]
    counted = np.isfinite(stabilities).sum(axis=1)  # a vector with no stability on these steps has 0
    stability = np.where(counted > 0, np.nansum(stabilities, axis=1) / np.maximum(counted, 1), 0.0)
    feasible = stability >= min_stability
    if not feasible.any():
        return stability
    return np.where(feasible, -tcp, -np.inf)


def figures(scores: StepScores, picks: np.ndarray) -> dict[str, float]:
    """Mean log-probability, TCP (s, never-confident as human time) and stability when step j uses vector
    ``picks[j]``."""
    columns = np.arange(len(picks))
    stability = scores.stability[picks, columns]
    return {
        "logprob": float(scores.log_probability[picks, columns].mean()),
        "tcp_s": float(scores.tcp_s[picks, columns].mean()),
        "stability": float(np.nanmean(stability)) if np.isfinite(stability).any() else float("nan"),
    }


@dataclass(frozen=True)
class Calibration:
    """One estimator's calibration: the vectors searched, the chosen one and the cross-validated figures."""

    estimator: str
    objective: str
    vectors: list[dict[str, float]]
    scores: StepScores
    chosen: int  # index of the vector fitted on every step
    picks: np.ndarray  # per step: the vector fitted without the step's trial (leave-one-trial-out)
    default: dict[str, float]  # figures with the defaults
    train: dict[str, float]  # figures of the vector fitted on every step, on every step (in-sample)
    held_out: dict[str, float]  # figures of each step with its fold's vector (out-of-sample)
    groups: tuple[str, ...] = ()  # each step's trial (the folds)
    allowed: np.ndarray | None = field(default=None, repr=False)  # (1 + trials, M): the vectors each fit may choose
    follows: str | None = None  # the estimator whose fit this one takes (guider-uniform: guider), or None: its own

    @property
    def parameters(self) -> dict[str, float]:
        return self.vectors[self.chosen]

    @property
    def insensitive(self) -> bool:
        """Whether every vector gives every step the same objective ingredients (log-probability; or TCP and
        stability), so no parameter matters here and the chosen vector is the defaults, not a fit: dragan's TCP and
        stability with a uniform prior, since the argmax of its belief is the goal with the most progress whatever
        beta is."""
        s = self.scores
        ingredients = (s.log_probability,) if self.objective == "logprob" else (s.tcp_s, s.stability)
        return all(np.array_equal(m, np.broadcast_to(m[:1], m.shape), equal_nan=True) for m in ingredients)

    @property
    def cross_validated(self) -> list[StepMetrics]:
        """Each step's metrics with the parameters fitted without its trial."""
        return [self.scores.metrics[k][j] for j, k in enumerate(self.picks)]


def calibrate_estimator(
    steps: Sequence,
    groups: Sequence[str],
    estimator: str,
    base: IntentConfig,
    objective: str = "logprob",
    min_stability: float = 0.9,
    count: int = 48,
    seed: int = 0,
    progress: Callable[[], None] | None = None,
    follow: Calibration | None = None,
    refine: int = 0,
    rounds: int = 2,
) -> Calibration:
    """Fit ``estimator`` on ``steps`` (all labelled); ``groups`` names each step's trial for leave-one-trial-out.

    With ``refine`` > 0 the grid is followed by ``rounds`` of local search (:func:`refine_vectors`), the same
    rule for every estimator. With ``follow`` (guider's calibration, for guider-uniform: one config section)
    the vectors, the choice and every fold's choice are ``follow``'s; only the figures are this estimator's.
    """
    if objective not in OBJECTIVES:
        raise ConfigError(f"unknown objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    if not steps:
        raise ConfigError("calibration needs labelled steps (a first grasp and a target)")
    vectors = follow.vectors if follow else parameter_vectors(estimator, base, count, seed)
    allowed = follow.allowed if follow else None
    if follow:
        used = sorted({follow.chosen, *follow.picks.tolist(), 0})
        scores = score_steps(steps, estimator, base, vectors, progress, only=used)
        chosen, picks = follow.chosen, follow.picks
    else:
        scores = score_steps(steps, estimator, base, vectors, progress)
        if refine > 0:
            vectors, scores, allowed = refine_vectors(
                steps,
                groups,
                estimator,
                base,
                vectors,
                scores,
                objective,
                min_stability,
                refine,
                rounds,
                seed,
                progress,
            )
        chosen, picks = cross_validated_choice(scores, groups, objective, min_stability, allowed)
    return Calibration(
        estimator=estimator,
        objective=objective,
        vectors=vectors,
        scores=scores,
        chosen=chosen,
        picks=picks,
        default=figures(scores, np.zeros(len(steps), dtype=int)),
        train=figures(scores, np.full(len(steps), chosen)),
        held_out=figures(scores, picks),
        groups=tuple(groups),
        allowed=allowed,
        follows=follow.estimator if follow else None,
    )


def _training_columns(groups: Sequence[str]) -> list[np.ndarray]:
    """The steps each fit sees: every step, then per trial (in order of first appearance) the other trials' steps."""
    trials = np.asarray(groups)
    return [np.arange(len(trials))] + [np.flatnonzero(trials != g) for g in dict.fromkeys(trials.tolist())]


def _best(scores: StepScores, columns: np.ndarray, objective: str, min_stability: float, allowed: np.ndarray) -> int:
    values = objective_values(scores, columns, objective, min_stability)
    return int(np.argmax(np.where(allowed, values, -np.inf)))


def _stacked(a: StepScores, b: StepScores) -> StepScores:
    return StepScores(
        np.vstack([a.log_probability, b.log_probability]),
        np.vstack([a.tcp_s, b.tcp_s]),
        np.vstack([a.stability, b.stability]),
        a.metrics + b.metrics,
    )


def refine_vectors(
    steps: Sequence,
    groups: Sequence[str],
    estimator: str,
    base: IntentConfig,
    vectors: list[dict[str, float]],
    scores: StepScores,
    objective: str,
    min_stability: float,
    per_center: int,
    rounds: int,
    seed: int = 0,
    progress: Callable[[], None] | None = None,
) -> tuple[list[dict[str, float]], StepScores, np.ndarray]:
    """Local search after the grid, with every fold searching on its own training steps only.

    Each round, every fit (all steps, and each fold of the cross-validation) takes its best vector so far and
    may then also choose among ``per_center`` Gaussian steps around it (:func:`local_vectors`; the scale is half
    the grid's spacing ``M^(-1/d)`` in the unit cube, halved each round). Fits that agree share the points, so
    a vector is scored once. What a fold may choose depends on its training trials only, so its held-out
    figures stay out-of-sample. Returns the vectors, their scores and the (1 + trials, M) choice mask.
    """
    columns = _training_columns(groups)
    allowed = np.ones((len(columns), len(vectors)), dtype=bool)
    scale = 0.5 * len(vectors) ** (-1 / len(_space(estimator)))
    vectors = list(vectors)
    for r in range(rounds):
        best = [
            _best(scores, cols, objective, min_stability, allowed[f]) if cols.size else None
            for f, cols in enumerate(columns)
        ]  # None: a fold without training steps (one trial only) chooses nothing
        around: dict[int, np.ndarray] = {}
        for center in dict.fromkeys(b for b in best if b is not None):
            new = local_vectors(estimator, vectors[center], per_center, scale / 2**r, (seed, r))
            around[center] = np.arange(len(vectors), len(vectors) + len(new))
            vectors += new
            scores = _stacked(scores, score_steps(steps, estimator, base, new, progress))
        allowed = np.pad(allowed, ((0, 0), (0, len(vectors) - allowed.shape[1])))
        for f, b in enumerate(best):
            if b is not None:
                allowed[f, around[b]] = True
    return vectors, scores, allowed


def cross_validated_choice(
    scores: StepScores,
    groups: Sequence[str],
    objective: str,
    min_stability: float,
    allowed: np.ndarray | None = None,
) -> tuple[int, np.ndarray]:
    """The vector fitted on every step, and per step the vector fitted without the step's trial (each fit among
    the vectors its row of ``allowed`` marks, as :func:`refine_vectors` returns it; None: all)."""
    trials = np.asarray(groups)
    columns = _training_columns(groups)
    if allowed is None:
        allowed = np.ones((len(columns), scores.tcp_s.shape[0]), dtype=bool)
    chosen = _best(scores, columns[0], objective, min_stability, allowed[0])
    picks = np.full(len(trials), chosen)
    for f, g in enumerate(dict.fromkeys(trials.tolist()), start=1):
        if columns[f].size:
            picks[trials == g] = _best(scores, columns[f], objective, min_stability, allowed[f])
    return chosen, picks


def at_stability(calibration: Calibration, min_stability: float) -> dict[str, float]:
    """Held-out figures of ``calibration``'s estimator refitted (same vectors, same folds) for the lowest mean TCP
    at mean stability >= ``min_stability`` on each fold's training steps: its TCP at another estimator's stability."""
    _, picks = cross_validated_choice(calibration.scores, calibration.groups, "tcp", min_stability, calibration.allowed)
    return figures(calibration.scores, picks)


#: The stability bounds of :func:`trade_off`: 0.50, 0.51, ..., 1.00.
TRADE_OFF_BOUNDS = tuple(round(0.5 + 0.01 * i, 2) for i in range(51))


def trade_off(calibration: Calibration, bounds: Sequence[float] = TRADE_OFF_BOUNDS) -> list[dict[str, float]]:
    """The estimator's speed-stability trade-off, out-of-sample: its held-out TCP and stability when refitted at each
    bound (:func:`at_stability`), each distinct point once, in the order of the bounds (``bound``: the first that gave
    it). Only for an estimator with its own fit: one that follows another's scored only the vectors that one chose."""
    if calibration.follows is not None:
        raise ConfigError(f"{calibration.estimator} takes {calibration.follows}'s fit: it has no trade-off of its own")
    points: list[dict[str, float]] = []
    for bound in bounds:
        figs = at_stability(calibration, bound)
        if not points or (points[-1]["tcp_s"], points[-1]["stability"]) != (figs["tcp_s"], figs["stability"]):
            points.append({"bound": bound, "tcp_s": figs["tcp_s"], "stability": figs["stability"]})
    return points


def equal_stability_rows(reference: Calibration, others: Sequence[Calibration]) -> list[dict[str, object]]:
    """Per other estimator: its held-out TCP and stability, and ``reference``'s held-out figures when fitted to at
    least that stability (a comparison at equal stability; the bound holds on the training folds, so the
    reference's held-out stability is reported too, and may fall short of it)."""
    rows = []
    for other in others:
        bound = other.held_out["stability"]
        if other.estimator == reference.estimator or not math.isfinite(bound):
            continue
        figs = at_stability(reference, bound)
        rows.append(
            {
                "baseline": other.estimator,
                "baseline_tcp_s": other.held_out["tcp_s"],
                "stability_bound": bound,
                "tcp_s": figs["tcp_s"],
                "stability": figs["stability"],
                "faster": figs["tcp_s"] < other.held_out["tcp_s"] and figs["stability"] >= bound - 1e-9,
            }
        )
    return rows


def equal_stability_markdown(reference: Calibration, rows: Sequence[dict[str, Any]]) -> str:
    """:func:`equal_stability_rows` as a markdown table."""
    name = reference.estimator
    lines = [
        f"{name} at each baseline's held-out stability (leave-one-trial-out; TCP counts a never-confident step as "
        "its human time)",
        "",
        f"| baseline | baseline TCP s | baseline stability | {name} TCP s | {name} stability "
        f"| {name} faster at >= stability |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['baseline']} | {r['baseline_tcp_s']:.2f} | {100 * r['stability_bound']:.1f} % | {r['tcp_s']:.2f} | "
            f"{100 * r['stability']:.1f} % | {'yes' if r['faster'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def calibrated_intent(base: IntentConfig, calibrations: Sequence[Calibration]) -> IntentConfig:
    """``base`` with every calibration's chosen parameters (guider-uniform's only when guider was not calibrated)."""
    names = {c.estimator for c in calibrations}
    out = base
    for c in calibrations:
        if c.estimator == "guider-uniform" and "guider" in names:
            continue
        out = with_parameters(out, c.estimator, c.parameters)
    return out


def edge_parameters(c: Calibration) -> list[str]:
    """The log-scaled parameters of ``c``'s chosen vector at an end of their searched range (within 0.1 % of it in
    the unit cube), where the best value may lie outside the range; none where no parameter matters."""
    if c.insensitive:
        return []
    ends = []
    for p in _space(c.estimator):
        u = _to_unit(p, c.parameters[p.name])
        if p.log and (u <= 1e-3 or u >= 1 - 1e-3):
            ends.append(p.name)
    return ends


def fit_notes(c: Calibration) -> list[str]:
    """What the figures alone do not say about ``c``'s chosen vector: that no parameter mattered, or which scales sit
    at an end of their searched range."""
    if c.insensitive:
        what = "log-probability" if c.objective == "logprob" else "TCP and stability"
        return [f"every vector gave every step the same {what}: no parameter matters to this objective, defaults kept"]
    ends = edge_parameters(c)
    return [f"at an end of the searched range, the best value may lie beyond it: {', '.join(ends)}"] if ends else []


def _fmt(figs: dict[str, float]) -> str:
    return f"logprob {figs['logprob']:.3f}, TCP {figs['tcp_s']:.2f} s, stability {100 * figs['stability']:.1f} %"


def toml_fragment(calibrations: Sequence[Calibration], note: str = "") -> str:
    """``[intent.<section>]`` tables with the chosen parameters (what ``--config`` of evaluate, view and serve read)."""
    lines = [
        f"# guider-viz calibrate{': ' + note if note else ''}",
        f"# objective: {calibrations[0].objective if calibrations else '-'}",
        "",
    ]
    done = set()
    for c in calibrations:
        section = SECTIONS[c.estimator]
        if section in done:
            continue
        done.add(section)
        lines += [
            f"# {c.estimator} default:   {_fmt(c.default)}",
            f"# {c.estimator} train:     {_fmt(c.train)}",
            f"# {c.estimator} held-out:  {_fmt(c.held_out)} (leave-one-trial-out)",
        ]
        lines += [f"# {c.estimator}: {note}" for note in fit_notes(c)]
        plain = {k: v for k, v in c.parameters.items() if not k.startswith("motion.")}
        motion = {k.split(".", 1)[1]: v for k, v in c.parameters.items() if k.startswith("motion.")}
        lines.append(f"[intent.{section}]")
        lines += [f"{k} = {float(v)!r}" for k, v in plain.items()]
        if motion:
            lines += ["", f"[intent.{section}.motion]"] + [f"{k} = {float(v)!r}" for k, v in motion.items()]
        lines.append("")
    return "\n".join(lines)


def summary_rows(calibrations: Sequence[Calibration]) -> list[dict[str, str]]:
    """Default, train and held-out figures per estimator, for printing side by side."""
    rows = []
    for c in calibrations:
        row = {"estimator": c.estimator}
        for label, figs in (("default", c.default), ("train", c.train), ("held-out", c.held_out)):
            row[label] = f"{figs['logprob']:7.3f} | {figs['tcp_s']:6.2f} s | {100 * figs['stability']:5.1f} %"
        row["parameters"] = ", ".join(f"{k}={v:.4g}" for k, v in c.parameters.items())
        row["parameters"] += "".join(f" ({note})" for note in fit_notes(c))
        rows.append(row)
    return rows
