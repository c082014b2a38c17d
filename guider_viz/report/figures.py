"""Report figures with matplotlib (Agg): belief over time per step, the distance figure of the
paper's Fig. 5, runtime per stage, and calibration's speed-stability trade-off. Each is saved as
PNG and SVG without timestamps, so the same inputs give the same files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.typing import RcKeyType  # noqa: E402

from guider_viz.evaluation import StepEvaluation  # noqa: E402
from guider_viz.report.tables import PAPER_STAGE_SECONDS, stage_medians  # noqa: E402

_STYLE: dict[RcKeyType, Any] = {
    "svg.hashsalt": "guider-viz",
    "font.size": 9,
    "figure.dpi": 100,
}  # fixed ids: same inputs, same SVG bytes
_METADATA = {"png": {"Software": None}, "svg": {"Date": None, "Creator": None}}


def save(figure: plt.Figure, stem: Path) -> tuple[Path, Path]:
    """Write ``stem``.png and ``stem``.svg, cropped to what is drawn (laid out once for both: ``bbox_inches="tight"``
    would lay the figure out again for each file, a third of the time); returns both paths."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = (stem.with_suffix(".png"), stem.with_suffix(".svg"))
    with plt.rc_context(_STYLE):
        figure.draw_without_rendering()
        drawn = figure.get_tightbbox().padded(plt.rcParams["savefig.pad_inches"])
        figure.savefig(paths[0], metadata=_METADATA["png"], bbox_inches=drawn)
        figure.savefig(paths[1], metadata=_METADATA["svg"], bbox_inches=drawn)
    plt.close(figure)
    return paths


def _no_data(ax: plt.Axes, what: str) -> None:
    """Say on an empty axes that there is nothing to plot (instead of scaling empty or non-positive data)."""
    ax.text(0.5, 0.5, what, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def belief_figure(evaluations: Sequence[StepEvaluation]) -> plt.Figure:
    """p_k(t) of one step, one panel per estimator: target-object candidates solid, others dashed;
    t_s, t_s + TCP and t_g marked."""
    figure, axes = plt.subplots(
        len(evaluations), 1, figsize=(6.4, 1.7 * len(evaluations) + 0.6), sharex=True, squeeze=False
    )
    for ax, e in zip(axes[:, 0], evaluations):
        t = (np.asarray(e.trace.times_ns) - e.start_ns) / 1e9
        end_s = ((e.grasp_ns - e.start_ns) / 1e9) if e.grasp_ns is not None else (t[-1] if len(t) else 0.0)
        for k, object_id in enumerate(e.candidate_object_ids):
            is_target = object_id == e.target_object_id
            ax.step(
                t,
                e.trace.probabilities[:, k],
                where="post",
                lw=1.6 if is_target else 0.9,
                ls="-" if is_target else "--",
                label=f"#{e.trace.candidate_ids[k]} (object {object_id})" + (" target" if is_target else ""),
            )
        ax.axvline(0.0, color="k", lw=0.8)
        if e.metrics.tcp_ns is not None:
            ax.axvline(e.metrics.tcp_ns / 1e9, color="tab:green", lw=1.0)
        if e.grasp_ns is not None:
            ax.axvline(end_s, color="tab:red", lw=1.0)
        ax.set_xlim(min(-0.5, t[0] if len(t) else 0.0), max(end_s * 1.02, 1.0))
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("p_k(t)")
        ax.set_title(f"{e.estimator}  (black t_s, green TCP, red t_g)", fontsize=8)
    first = evaluations[0]
    axes[-1, 0].set_xlabel("time since the evolving start t_s (s)")
    figure.suptitle(f"{first.recording} · {first.step}", fontsize=9)
    if len(first.candidate_object_ids) <= 8:
        axes[0, 0].legend(fontsize=6, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return figure


def distance_figure(evaluations: Sequence[StepEvaluation], estimator: str) -> plt.Figure:
    """Like the paper's Fig. 5: distance to the target and the target's max-normalised probability, at t_s and at
    TCP."""
    mine = [e for e in evaluations if e.estimator == estimator and e.metrics.distance_at_start_m is not None]
    figure, ax = plt.subplots(figsize=(4.8, 3.4))
    for key, label, marker in (("start", "at t_s", "o"), ("tcp", "at TCP", "^")):
        d = [getattr(e.metrics, f"distance_at_{key}_m") for e in mine]
        p = [getattr(e.metrics, f"target_probability_at_{key}") for e in mine]
        pairs = [(x, y) for x, y in zip(d, p) if x is not None and y is not None]
        if pairs:
            x, y = zip(*pairs)
            ax.scatter(x, y, marker=marker, label=f"{label} (mean {np.mean(x):.3f} m)", alpha=0.8)
    ax.set_xlabel("end-effector distance to the target (m)")
    ax.set_ylabel("target probability / max probability")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"distance and normalised probability · {estimator}", fontsize=9)
    if ax.collections:
        ax.legend(fontsize=7)
    else:
        _no_data(ax, "no step with a distance to its target")
    return figure


def runtime_figure(evaluations: Sequence[StepEvaluation]) -> plt.Figure:
    """Median seconds per stage, this run beside the paper's Table I (log scale)."""
    stages = {name: seconds for name, seconds in stage_medians(evaluations).items() if seconds[1] > 0}
    names = list(stages)
    figure, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.set_title("static pipeline runtime per stage", fontsize=9)
    if not names:
        _no_data(ax, "no stage timings (no steps were replayed)")
        return figure
    y = np.arange(len(names))
    ax.barh(y - 0.2, [stages[n][1] for n in names], height=0.4, label="this run (median)")
    ax.barh(y + 0.2, [PAPER_STAGE_SECONDS[n][1] for n in names], height=0.4, label="paper (median)")
    ax.set_yticks(y, names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("seconds (log scale)")
    ax.legend(fontsize=7)
    return figure


def trade_off_figure(
    curves: Mapping[str, Sequence[Mapping[str, float]]],
    fits: Mapping[str, Mapping[str, float]],
    min_stability: float | None = None,
) -> plt.Figure:
    """Held-out mean TCP against held-out mean stability: per estimator of ``curves`` a line through its points
    refitted at rising stability bounds (:func:`guider_viz.intent.calibrate.trade_off`), and a star at each
    estimator's calibrated fit (``fits``: its held-out figures; a diamond for a fit without a curve). Lower and further
    right is better; the dotted line is the calibration's stability bound."""
    figure, ax = plt.subplots(figsize=(6.4, 4.2))
    colours = plt.get_cmap("tab10")
    for i, name in enumerate(dict.fromkeys([*curves, *fits])):
        colour = colours(i % 10)
        points = [p for p in curves.get(name, ()) if np.isfinite(p["stability"]) and np.isfinite(p["tcp_s"])]
        if points:
            x, y = [100 * p["stability"] for p in points], [p["tcp_s"] for p in points]
            ax.plot(x, y, "-o", color=colour, markersize=3, linewidth=1, alpha=0.8, label=name)
        fit = fits.get(name)
        if fit is not None and np.isfinite(fit["stability"]) and np.isfinite(fit["tcp_s"]):
            # a fit without a curve (guider-uniform: guider's fit) is a smaller diamond, so it shows on a star it hides
            marker, size, label = ("*", 12, None) if points else ("D", 5, f"{name} (fit only)")
            ax.plot(100 * fit["stability"], fit["tcp_s"], marker, color=colour, markersize=size, label=label, zorder=3)
    if not ax.lines:
        _no_data(ax, "no held-out figures")
        return figure
    if min_stability is not None:
        ax.axvline(100 * min_stability, color="0.5", linestyle=":", linewidth=1)
    ax.set_xlabel("held-out mean stability (%)")
    ax.set_ylabel("held-out mean TCP (s; never confident: its human time)")
    ax.set_title("speed-stability trade-off, leave-one-trial-out (star, diamond: the calibrated fit)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes: the curves fill them
    return figure
