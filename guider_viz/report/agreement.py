"""The annotators' agreement in an evaluation report, next to the metrics.

    agreement.md    per step each annotator's target and times, their differences, the status
                    (reviewed / agreed / single / flagged); totals: same object, Cohen's or Fleiss'
                    kappa, trigger and first-grasp differences (mean, max)
    agreement.json  the same as data
    report.html     gains an "Annotators' agreement" section before the comparison of the metrics

The metrics of the report are scored on the adjudicated labels (see
:mod:`guider_viz.annotations.agreement`; flagged steps count as unlabelled), or
on one annotator's labels for ``evaluate --annotator NAME``.
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from guider_viz.annotations import LabelStore
from guider_viz.annotations.agreement import Agreement, StepAgreement, agreement
from guider_viz.recording.recording import content_fingerprint, resolve_mcap_path

_ANCHOR = "<h2>Comparison</h2>"  # the section goes before the metrics' first table


def recordings_agreement(db_path: Path | None, paths: Sequence[Path], reviewer: str | None = None) -> Agreement | None:
    """The agreement of the annotators of ``paths`` in the store at ``db_path``; None without a store."""
    if db_path is None or not Path(db_path).exists():
        return None
    with LabelStore(db_path) as store:
        return agreement({fp: store.annotations(fp) for fp in recording_names(paths)}, reviewer)


def recording_names(paths: Sequence[Path]) -> dict[str, str]:
    """Each recording's fingerprint -> its name (folder or file name)."""
    return {content_fingerprint(resolve_mcap_path(p)): Path(p).name for p in paths}


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _target(step: StepAgreement, who: str) -> str:
    labels = step.labels.get(who)
    if labels is None:
        return "(no step)"
    t = labels.target
    return "-" if t is None else (t.object_name or "(" + ", ".join(f"{c:.2f}" for c in t.point_base) + ")")


def step_rows(result: Agreement, names: Mapping[str, str]) -> list[dict[str, str]]:
    """One row per recording step: its annotators' targets, the time differences (s) and the status."""
    return [
        {
            "recording": names.get(fp, fp),
            "step": str(step.index + 1),
            **{f"target ({who})": _target(step, who) for who in result.annotators},
            "same object": "-" if step.same_target is None else ("yes" if step.same_target else "no"),
            "trigger diff (s)": _seconds(step.trigger_diff_s),
            "first grasp diff (s)": _seconds(step.first_grasp_diff_s),
            "status": step.status,
        }
        for fp, step in result.steps
    ]


def summary_rows(result: Agreement) -> list[dict[str, str]]:
    """The totals: one row per compared label."""
    kappa = "n/a" if result.kappa is None else f"{result.kappa:.3f}"
    share = "n/a" if result.target_agreement is None else f"{result.target_agreement:.0%}"
    rows = [
        {
            "label": "target",
            "steps compared": str(result.target_steps),
            "agreement": f"same object {share}",
            "kappa / mean diff (s)": f"{result.kappa_kind} kappa {kappa}",
            "max diff (s)": "-",
        }
    ]
    for what, t in (("trigger", result.trigger), ("first grasp", result.first_grasp)):
        rows.append(
            {
                "label": what,
                "steps compared": str(t.steps),
                "agreement": "absolute difference",
                "kappa / mean diff (s)": _seconds(t.mean_s),
                "max diff (s)": _seconds(t.max_s),
            }
        )
    return rows


def _description(result: Agreement) -> str:
    who = ", ".join(result.annotators) or "none"
    reviewer = f"; reviewer {result.reviewer}" if result.reviewer else ""
    return (
        f"Annotators: {who}{reviewer}. The metrics use each step's adjudicated label (the reviewer's, else the "
        f"annotators' common one, else none: {result.flagged} flagged steps are scored as unlabelled)."
    )


def _markdown_table(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "No steps.\n"
    head = "| " + " | ".join(rows[0]) + " |\n|" + "---|" * len(rows[0]) + "\n"
    return head + "".join("| " + " | ".join(r.values()) + " |\n" for r in rows)


def markdown(result: Agreement, names: Mapping[str, str]) -> str:
    return (
        f"# Annotators' agreement\n\n{_description(result)}\n\n{_markdown_table(summary_rows(result))}\n"
        f"## Steps\n\n{_markdown_table(step_rows(result, names))}"
    )


def _labels_json(step: StepAgreement) -> dict[str, Any]:
    """Each annotator's labels of a step (times as decimal-string ns, as the REST API sends them)."""
    ns = lambda t: None if t is None else str(t)  # noqa: E731
    return {
        who: {
            "name": s.name,
            "trigger_ns": ns(s.trigger_ns),
            "first_grasp_ns": ns(s.first_grasp_ns),
            "target": None
            if s.target is None
            else {
                "point_base": list(s.target.point_base),
                "candidate_id": s.target.candidate_id,
                "object_name": s.target.object_name,
            },
        }
        for who, s in step.labels.items()
    }


def data(result: Agreement, names: Mapping[str, str]) -> dict[str, Any]:
    """The agreement as JSON: totals, and per step the table's row with every annotator's labels."""
    return {
        "annotators": list(result.annotators),
        "reviewer": result.reviewer,
        "flagged": result.flagged,
        "target": {
            "steps": result.target_steps,
            "same_object": result.target_agreement,
            "kappa": result.kappa,
            "kappa_kind": result.kappa_kind,
        },
        "trigger_s": {"steps": result.trigger.steps, "mean": result.trigger.mean_s, "max": result.trigger.max_s},
        "first_grasp_s": {
            "steps": result.first_grasp.steps,
            "mean": result.first_grasp.mean_s,
            "max": result.first_grasp.max_s,
        },
        "steps": [
            {**row, "labels": _labels_json(step)} for row, (_, step) in zip(step_rows(result, names), result.steps)
        ],
    }


def _html_table(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "<p>No steps.</p>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in rows[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r.values()) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def html_section(result: Agreement, names: Mapping[str, str]) -> str:
    return (
        f'<section id="agreement"><h2>Annotators\' agreement</h2><p>{html.escape(_description(result))}</p>'
        f"{_html_table(summary_rows(result))}<h3>Agreement per step</h3>{_html_table(step_rows(result, names))}"
        "</section>"
    )


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def add_to_report(out: Path, result: Agreement, names: Mapping[str, str]) -> None:
    """Write agreement.md and agreement.json into the report folder ``out`` and the section into its report.html."""
    _write(out / "agreement.md", markdown(result, names))
    _write(out / "agreement.json", json.dumps(data(result, names), indent=1) + "\n")
    page_path = out / "report.html"
    page = page_path.read_text()
    section = html_section(result, names)
    page = (
        page.replace(_ANCHOR, section + _ANCHOR, 1) if _ANCHOR in page else page.replace("</body>", section + "</body>")
    )
    _write(page_path, page)
