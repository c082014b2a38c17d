"""The step panel's table of every annotator's labels of the active step, their agreement and the adjudicated label.

Read from the label store at each full redraw of the panel (a step change, a replay, any writer's change, which
the tabs poll for), so a tab sees the other tabs' and the web app's annotators too. The adjudication is the one
the metrics use without a reviewer (:func:`~guider_viz.annotations.agreement.step_agreement`): the annotators'
common label when they agree, a single annotator's label, else flagged.
"""

from __future__ import annotations

from collections.abc import Mapping

from guider_viz.annotations import RecordingLabels, StepLabels, Target
from guider_viz.annotations.agreement import AGREE_S, FLAGGED, step_agreement

HEADER = "| annotator | trigger | true target | first grasp |\n|---|---|---|---|"


def target_text(target: Target | None) -> str:
    """A target as the step list shows it: its object's name, else its candidate, else "point"."""
    if target is None:
        return "–"
    return target.object_name or (f"#{target.candidate_id}" if target.candidate_id is not None else "point")


def _row(who: str, step: StepLabels | None, start_ns: int) -> str:
    at = lambda t: "–" if t is None else f"{(t - start_ns) / 1e9:.2f} s"  # noqa: E731
    if step is None:
        return f"| {who} | – | – | – |"
    return f"| {who} | {at(step.trigger_ns)} | {target_text(step.target)} | {at(step.first_grasp_ns)} |"


def _seconds(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f} s"


def annotators_markdown(annotations: Mapping[str, RecordingLabels], index: int | None, start_ns: int, you: str) -> str:
    """Every annotator's labels of step ``index`` (times in seconds since ``start_ns``; ``you``: this tab's)."""
    if index is None:
        return "**annotators:** no step"
    labels = {who: s for who, rec in sorted(annotations.items()) for s in rec.steps if s.index == index}
    if not labels:
        return f"**annotators of step {index + 1}:** nobody has labelled it in the store yet"
    result = step_agreement(index, labels)
    rows = [_row(f"{who} (you)" if who == you else who, labels[who], start_ns) for who in labels]
    verdict = {
        "agreed": f"agreed (times within {AGREE_S:g} s)",
        "single": "one annotator",
        FLAGGED: "**flagged**: no adjudicated label",
    }[result.status]
    same = {None: "–", True: "yes", False: "**no**"}[result.same_target]
    rows.append(_row("*adjudicated*", result.adjudicated, start_ns))
    return (
        f"**annotators of step {index + 1}:** {verdict} · same target: {same} · trigger spread "
        f"{_seconds(result.trigger_diff_s)} · first grasp spread {_seconds(result.first_grasp_diff_s)}\n\n"
        + HEADER
        + "\n"
        + "\n".join(rows)
    )
