"""Report tables: steps.csv, summary.json and .md, and LaTeX (booktabs) tables shaped like the paper's.

Seconds are shown to people; the records keep integer nanoseconds.
"""

from __future__ import annotations

import csv
import io
from typing import Any, Sequence

import numpy as np

from guider_viz.evaluation import StepEvaluation
from guider_viz.metrics import Aggregate, Summary, aggregate_by_scenario
from guider_viz.perception.products import STAGE_NAMES
from guider_viz.types import StageTiming

STEP_COLUMNS = (
    "scenario",
    "trial",
    "step",
    "estimator",
    "mode",
    "target_within",
    "tcp_s",
    "rtcp_s",
    "stability",
    "human_time_s",
    "runtime_s",
    "dist_trigger_m",
    "dist_tcp_m",
    "status",
)
#: The paper's Table I: stage -> (mean s, median s).
PAPER_STAGE_SECONDS = {
    "2D->3D point cloud reconstruction": (0.671, 0.745),
    "RANSAC plane fitting": (0.421, 0.354),
    "HDBSCAN clustering": (0.863, 0.813),
    "U2-Net saliency detection": (0.370, 0.404),
    "FastSAM filtering": (2.007, 1.894),
    "saliency probability fusion": (0.002839, 0.002732),
    "gripper bounding box check": (0.001788, 0.001727),
    "morphological graspability": (0.193, 0.199),
    "advanced graspability": (0.292, 0.218),
    "refined saliency combination": (0.010, 0.009766),
    "probability rescaling": (0.025, 0.022),
}
PAPER_TOTAL_SECONDS = (4.857, 4.474)
#: The paper's headline figures for GUIDER over its 20 steps.
#: What every report format says when there is nothing to score.
NO_STEPS = (
    "No steps were evaluated: the recordings have no trigger presses (or no readable Joy topic), "
    "so there is nothing to score."
)
PAPER_GUIDER = {
    "tcp_mean_s": 3.7,
    "tcp_median_s": 3.0,
    "rtcp_mean_s": 49.6,
    "rtcp_median_s": 41.8,
    "stability_mean": 0.964,
    "full_stability": 14,
    "target_within": 20,
    "steps": 20,
}


def _s(ns: int | None) -> float | None:
    return None if ns is None else ns / 1e9


def _fmt(value: float | None, digits: int = 3) -> str:
    return "" if value is None else f"{value:.{digits}f}"


def step_rows(evaluations: Sequence[StepEvaluation]) -> list[dict[str, str | int]]:
    """One row per step and estimator, with the columns of :data:`STEP_COLUMNS`."""
    rows = []
    for e in evaluations:
        m = e.metrics
        rows.append(
            {
                "scenario": e.scenario,
                "trial": e.trial,
                "step": e.step,
                "estimator": e.estimator,
                "mode": e.mode.value,
                "target_within": "" if m.target_within is None else int(m.target_within),
                "tcp_s": _fmt(_s(m.tcp_ns)),
                "rtcp_s": _fmt(_s(m.rtcp_ns)),
                "stability": _fmt(m.stability, 4),
                "human_time_s": _fmt(_s(m.human_time_ns)),
                "runtime_s": _fmt(m.runtime_s, 4),
                "dist_trigger_m": _fmt(m.distance_at_start_m, 4),
                "dist_tcp_m": _fmt(m.distance_at_tcp_m, 4),
                "status": m.status.value
                if not m.missing
                else f"{m.status.value}: missing " + " ".join(label.value for label in m.missing),
            }
        )
    return rows


def steps_csv(evaluations: Sequence[StepEvaluation]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=STEP_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(step_rows(evaluations))
    return out.getvalue()


def _summary_dict(summary: Summary, to_seconds: bool) -> dict[str, float | int | None]:
    scale = 1e-9 if to_seconds else 1.0
    return {
        "mean": None if summary.mean is None else summary.mean * scale,
        "median": None if summary.median is None else summary.median * scale,
        "count": summary.count,
    }


def aggregate_dict(a: Aggregate) -> dict[str, Any]:
    """An Aggregate in seconds, as summary.json holds it."""
    return {
        "scenario": a.scenario or "overall",
        "estimator": a.estimator,
        "steps": a.steps,
        "scored": a.scored,
        "target_within": a.target_within,
        "tcp_within_8s": a.tcp_within,
        "full_stability": a.full_stability,
        "never_confident": a.never_confident,
        "tcp_s": _summary_dict(a.tcp_ns, True),
        "rtcp_s": _summary_dict(a.rtcp_ns, True),
        "stability": _summary_dict(a.stability, False),
        "human_time_s": _summary_dict(a.human_time_ns, True),
        "dist_trigger_m": _summary_dict(a.distance_at_start_m, False),
        "dist_tcp_m": _summary_dict(a.distance_at_tcp_m, False),
        "runtime_s": _summary_dict(a.runtime_s, False),
    }


def stage_medians(evaluations: Sequence[StepEvaluation]) -> dict[str, tuple[float, float]]:
    """Per stage (paper names, paper order): mean and median seconds over the evaluated steps (one per step)."""
    per_step: dict[tuple[str, int], tuple[StageTiming, ...]] = {}
    for e in evaluations:
        per_step.setdefault((e.recording, e.step_index), e.metrics.stage_runtimes)
    out = {}
    for name in STAGE_NAMES:
        values = [t.seconds for timings in per_step.values() for t in timings if t.name == name]
        if values:
            out[name] = (float(np.mean(values)), float(np.median(values)))
    return out


def summary(evaluations: Sequence[StepEvaluation]) -> dict[str, Any]:
    """summary.json: aggregates per scenario and estimator and overall, stage runtimes, the paper's figures."""
    aggregates = aggregate_by_scenario(e.metrics for e in evaluations)
    return {
        "format": "guider-viz-summary/1",
        "steps": len({(e.recording, e.step_index) for e in evaluations}),
        **({"note": NO_STEPS} if not evaluations else {}),
        "modes": sorted({e.mode.value for e in evaluations}),
        "estimators": list(dict.fromkeys(e.estimator for e in evaluations)),
        "aggregates": [aggregate_dict(a) for a in aggregates],
        "stage_runtime_s": {k: {"mean": v[0], "median": v[1]} for k, v in stage_medians(evaluations).items()},
        "paper": {
            "guider": PAPER_GUIDER,
            "stage_runtime_s": {k: {"mean": v[0], "median": v[1]} for k, v in PAPER_STAGE_SECONDS.items()},
            "total_runtime_s": {"mean": PAPER_TOTAL_SECONDS[0], "median": PAPER_TOTAL_SECONDS[1]},
        },
    }


def _cell(summary: dict, digits: int = 2, percent: bool = False) -> str:
    if summary["mean"] is None:
        return "–"
    k = 100.0 if percent else 1.0
    return f"{summary['mean'] * k:.{digits}f} / {summary['median'] * k:.{digits}f}"


def comparison_rows(evaluations: Sequence[StepEvaluation]) -> list[dict[str, str]]:
    """The comparison table: per estimator and scenario (and overall), mean / median of each metric."""
    rows = []
    for a in (aggregate_dict(x) for x in aggregate_by_scenario(e.metrics for e in evaluations)):
        rows.append(
            {
                "estimator": a["estimator"],
                "scenario": a["scenario"],
                "steps": str(a["steps"]),
                "within": f"{a['target_within']}/{a['steps']}",
                "TCP s": _cell(a["tcp_s"]),
                "RTCP s": _cell(a["rtcp_s"]),
                "stability %": _cell(a["stability"], 1, percent=True),
                "100 %": str(a["full_stability"]),
                "TCP ≤ 8 s": str(a["tcp_within_8s"]),
                "never": str(a["never_confident"]),
                "human s": _cell(a["human_time_s"]),
                "dist t_s m": _cell(a["dist_trigger_m"], 3),
                "dist TCP m": _cell(a["dist_tcp_m"], 3),
            }
        )
    return rows


def markdown(evaluations: Sequence[StepEvaluation]) -> str:
    """summary.md: the comparison table (mean / median) and the runtime table beside the paper's."""
    rows = comparison_rows(evaluations)
    lines = ["# guider-viz evaluation", "", "Cells are mean / median." if evaluations else NO_STEPS, ""]
    if rows:
        head = list(rows[0])
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r[h] for h in head) + " |" for r in rows]
    lines += [
        "",
        "## Static pipeline runtime (s)",
        "",
        "| stage | mean | median | paper mean | paper median | ratio (median) |",
        "|---|---|---|---|---|---|",
    ]
    stages = stage_medians(evaluations)
    for name, (mean, median) in stages.items():
        pm, pmed = PAPER_STAGE_SECONDS[name]
        lines.append(f"| {name} | {mean:.4f} | {median:.4f} | {pm} | {pmed} | {median / pmed:.3f} |")
    if stages:
        total = _total_runtime(evaluations)
        lines.append(
            f"| **total** | {total[0]:.4f} | {total[1]:.4f} | {PAPER_TOTAL_SECONDS[0]} | {PAPER_TOTAL_SECONDS[1]} | "
            f"{total[1] / PAPER_TOTAL_SECONDS[1]:.3f} |"
        )
    return "\n".join(lines) + "\n"


def _total_runtime(evaluations: Sequence[StepEvaluation]) -> tuple[float, float]:
    per_step = {
        (e.recording, e.step_index): e.metrics.runtime_s for e in evaluations if e.metrics.runtime_s is not None
    }
    values = list(per_step.values())
    return (float(np.mean(values)), float(np.median(values))) if values else (0.0, 0.0)


def _tex(text: str) -> str:
    return text.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&").replace("≤", r"$\le$").replace("–", "--")


def latex(evaluations: Sequence[StepEvaluation]) -> str:
    """Two booktabs tables: runtime per stage (like the paper's Table I) and the metrics comparison (Table II)."""
    out = [r"% Generated by guider-viz. Requires \usepackage{booktabs}."] + (
        [f"% {NO_STEPS}"] if not evaluations else []
    )
    out += [
        r"\begin{table}[t]",
        r"\centering",
        r"\caption{Static pipeline runtime per stage (s): this run beside the paper.}",
        r"\begin{tabular}{lrrrr}",
        r"\toprule",
        r"Stage & Mean & Median & Paper mean & Paper median \\",
        r"\midrule",
    ]
    for name, (mean, median) in stage_medians(evaluations).items():
        pm, pmed = PAPER_STAGE_SECONDS[name]
        out.append(f"{_tex(name)} & {mean:.4f} & {median:.4f} & {pm} & {pmed} \\\\")
    total = _total_runtime(evaluations)
    out += [
        r"\midrule",
        f"Total & {total[0]:.4f} & {total[1]:.4f} & {PAPER_TOTAL_SECONDS[0]} & {PAPER_TOTAL_SECONDS[1]} \\\\",
        r"\bottomrule",
        r"\end{tabular}",
        r"\end{table}",
        "",
        r"\begin{table}[t]",
        r"\centering",
        r"\caption{Intent inference per estimator and scenario (mean / median).}",
        r"\begin{tabular}{llrrrrrr}",
        r"\toprule",
        r"Estimator & Scenario & Within & TCP (s) & RTCP (s) & Stability (\%) & 100\,\% & Human (s) \\",
        r"\midrule",
    ]
    if not evaluations:
        out.append(r"\multicolumn{8}{c}{No steps were evaluated.} \\")
    for r in comparison_rows(evaluations):
        out.append(
            " & ".join(
                _tex(r[k])
                for k in ("estimator", "scenario", "within", "TCP s", "RTCP s", "stability %", "100 %", "human s")
            )
            + r" \\"
        )
    out += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(out)
