"""The honest comparison of estimators (issue 11): accuracy over normalised time, TCP and stability.

Per estimator: the share of scored steps whose prediction is correct at 25 / 50 / 75 / 90 %
of the approach [t_s, t_g], the mean TCP (over steps with one; never-confident steps
counted apart) and the mean prediction stability, optionally for two parameter sets
(default and calibrated) side by side.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from guider_viz.metrics import APPROACH_FRACTIONS, StepMetrics, StepStatus


def comparison_rows(metrics: Sequence[StepMetrics]) -> list[dict[str, Any]]:
    """One row per estimator (first-seen order) over the scored steps among ``metrics``."""
    rows = []
    for name in dict.fromkeys(m.estimator for m in metrics):
        scored = [m for m in metrics if m.estimator == name and m.status is StepStatus.OK]
        correct = np.array([m.correct_at for m in scored if m.correct_at is not None], dtype=float).reshape(
            -1, len(APPROACH_FRACTIONS)
        )
        tcp = [m.tcp_ns / 1e9 for m in scored if m.tcp_ns is not None]
        stability = [m.stability for m in scored if m.stability is not None]
        row: dict[str, Any] = {"estimator": name, "steps": len(scored)}
        for k, f in enumerate(APPROACH_FRACTIONS):
            row[f"correct_at_{round(f * 100)}"] = float(correct[:, k].mean()) if len(correct) else None
        row["tcp_mean_s"] = float(np.mean(tcp)) if tcp else None
        row["stability_mean"] = float(np.mean(stability)) if stability else None
        row["never_confident"] = len(scored) - len(tcp)
        rows.append(row)
    return rows


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * float(v):.0f} %"


def _sec(v: float | None) -> str:
    return "-" if v is None else f"{float(v):.1f}"


def formatted_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, str]]:
    """``comparison_rows`` as display strings (percentages, seconds)."""
    out = []
    for r in rows:
        out.append(
            {
                k: (
                    _pct(v)
                    if k.startswith("correct_at") or k == "stability_mean"
                    else _sec(v)
                    if k == "tcp_mean_s"
                    else str(v)
                )
                for k, v in r.items()
            }
        )
    return out


def markdown(results: Mapping[str, Sequence[dict[str, Any]]]) -> str:
    """A markdown table of ``comparison_rows`` per parameter set (e.g. {"default": rows, "calibrated": rows}),
    the sets side by side in each cell as ``default / calibrated``."""
    labels = list(results)
    by_set = [{r["estimator"]: r for r in rows} for rows in results.values()]
    names = list(dict.fromkeys(n for rows in results.values() for n in (r["estimator"] for r in rows)))
    fractions = [f"correct_at_{round(f * 100)}" for f in APPROACH_FRACTIONS]
    head = (
        ["estimator", "steps"]
        + [f"@{round(f * 100)} %" for f in APPROACH_FRACTIONS]
        + ["TCP mean s", "stability mean", "never"]
    )
    lines = [f"values: {' / '.join(labels)}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in names:
        rows = [s.get(name, {}) for s in by_set]

        def cell(key, fmt, rows=rows):
            return " / ".join(fmt(r.get(key)) for r in rows)

        lines.append(
            "| "
            + " | ".join(
                [name, str(rows[0].get("steps", "-"))]
                + [cell(k, _pct) for k in fractions]
                + [
                    cell("tcp_mean_s", _sec),
                    cell("stability_mean", _pct),
                    " / ".join(str(r.get("never_confident", "-")) for r in rows),
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"
