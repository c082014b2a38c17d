"""Fitting each estimator's free parameters on labelled steps, with leave-one-trial-out cross-validation.

A calibration scores every estimator on a fixed set of parameter vectors: the defaults
plus a scrambled Sobol sample of each parameter's range (:data:`SPACES`, log-uniform
where a parameter is a scale). Each step is run once per vector, so every fold of the
cross-validation chooses among the same vectors at no extra cost, and the held-out
figures come from exactly the procedure that gives the final parameters (no local
refinement that could see the held-out trial). Objectives:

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
from guider_viz.intent.config import IntentConfig
from guider_viz.metrics import StepMetrics, target_log_probability


@dataclass(frozen=True)
class Parameter:
    """A free parameter: ``name`` in the estimator's section (``motion.x`` in its motion table), its range and scale."""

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
        Parameter("beta", 0.5, 200.0),
        Parameter("distance_offset_m", 0.003, 0.3),
        Parameter("transition_rate_per_s", 0.001, 2.0),
        Parameter("max_evidence_per_m", 10.0, 2000.0),
        Parameter("motion.smoothing_s", 0.005, 0.5),
        Parameter("lateral_scale", 1.0, 6.0),
        Parameter("heading_gain_per_m", 1.0, 400.0),
        Parameter("heading_memory_m", 0.01, 1.0),
    ),
    "dragan": (Parameter("beta_per_m", 2.0, 400.0),),
    "javdani": (Parameter("huber_delta_m", 0.005, 0.3), Parameter("cost_per_m", 2.0, 400.0)),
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


def parameter_vectors(estimator: str, base: IntentConfig, count: int, seed: int = 0) -> list[dict[str, float]]:
    """The defaults of ``base`` followed by ``count - 1`` scrambled-Sobol points of the estimator's space."""
    from scipy.stats import qmc

    space = SPACES["guider" if estimator == "guider-uniform" else estimator]
    out = [{p.name: _get(base, estimator, p.name) for p in space}]
    if count > 1:
        unit = qmc.Sobol(len(space), scramble=True, seed=seed).random_base2(math.ceil(math.log2(count - 1)))[
            : count - 1
        ]
        for row in unit:
            values = {}
            for u, p in zip(row, space):
                v = (
                    math.exp(math.log(p.low) + u * (math.log(p.high) - math.log(p.low)))
                    if p.log
                    else p.low + u * (p.high - p.low)
                )
                values[p.name] = float(f"{v:.4g}")
            out.append(values)
    return out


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
    (labelled steps only: see ``LabelledStep.labelled``)."""
    from guider_viz.labelled_steps import labelled_step_metrics, run_estimator

    m, s = len(vectors), len(steps)
    logp, tcp, stab = np.full((m, s), np.nan), np.full((m, s), np.nan), np.full((m, s), np.nan)
    metrics: list[list[StepMetrics]] = [[] for _ in range(m)]
    for i in range(m) if only is None else only:
        values = vectors[i]
        intent = with_parameters(base, estimator, values)
        row = []
        for j, step in enumerate(steps):
            trace = run_estimator(_until_grasp(step), estimator, intent)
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
    with np.errstate(invalid="ignore"):
        stability = (
            np.nan_to_num(np.nanmean(scores.stability[:, columns], axis=1), nan=0.0)
            if len(columns)
            else np.zeros(len(tcp))
        )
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

    @property
    def parameters(self) -> dict[str, float]:
        return self.vectors[self.chosen]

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
) -> Calibration:
    """Fit ``estimator`` on ``steps`` (all labelled); ``groups`` names each step's trial for leave-one-trial-out.

    With ``follow`` (guider's calibration, for guider-uniform: one config section) the vectors, the
    choice and every fold's choice are ``follow``'s; only the figures are this estimator's.
    """
    if objective not in OBJECTIVES:
        raise ConfigError(f"unknown objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    if not steps:
        raise ConfigError("calibration needs labelled steps (a first grasp and a target)")
    vectors = follow.vectors if follow else parameter_vectors(estimator, base, count, seed)
    if follow:
        used = sorted({follow.chosen, *follow.picks.tolist(), 0})
        scores = score_steps(steps, estimator, base, vectors, progress, only=used)
        chosen, picks = follow.chosen, follow.picks
    else:
        scores = score_steps(steps, estimator, base, vectors, progress)
        chosen, picks = cross_validated_choice(scores, groups, objective, min_stability)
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
    )


def cross_validated_choice(
    scores: StepScores, groups: Sequence[str], objective: str, min_stability: float
) -> tuple[int, np.ndarray]:
    """The vector fitted on every step, and per step the vector fitted without the step's trial."""
    trials = np.asarray(groups)
    steps = scores.tcp_s.shape[1]
    chosen = int(np.argmax(objective_values(scores, np.arange(steps), objective, min_stability)))
    picks = np.full(steps, chosen)
    for g in dict.fromkeys(trials.tolist()):
        train = np.flatnonzero(trials != g)
        if train.size:
            picks[trials == g] = int(np.argmax(objective_values(scores, train, objective, min_stability)))
    return chosen, picks


def at_stability(calibration: Calibration, min_stability: float) -> dict[str, float]:
    """Held-out figures of ``calibration``'s estimator refitted (same vectors, same folds) for the lowest mean TCP
    at mean stability >= ``min_stability`` on each fold's training steps: its TCP at another estimator's stability."""
    _, picks = cross_validated_choice(calibration.scores, calibration.groups, "tcp", min_stability)
    return figures(calibration.scores, picks)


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
        rows.append(row)
    return rows
