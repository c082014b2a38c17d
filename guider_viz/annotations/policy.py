"""The label policy: which labels of a recording count, and what the first edit of it stores.

A recording's labels are the store's once it holds steps for it (or their count), else its simulator ground truth,
else none. Viewing writes nothing; the first edit stores the steps shown with it (the ground truth's, the trigger
presses giving the count and the unlabelled triggers), audited as the ground truth's where they are, so editing one
label never hides the others. The dashboard, the web app, the ``labels`` commands and the workspace all decide here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from guider_viz.annotations.io import GROUND_TRUTH_ACTOR, shown_steps
from guider_viz.annotations.store import RecordingLabels

LabelSource = Literal["store", "ground_truth", "none"]


def holds_steps(stored: RecordingLabels | None) -> bool:
    """Whether the store's labels of a recording are its steps (it holds steps, or their count)."""
    return stored is not None and bool(stored.steps or stored.step_count is not None)


@dataclass(frozen=True)
class ShownLabels:
    """The labels shown for a recording and where they come from."""

    labels: RecordingLabels | None
    source: LabelSource  # "store", "ground_truth" (until the first edit) or "none"


def shown_labels(stored: RecordingLabels | None, truth: RecordingLabels | None) -> ShownLabels:
    """The store's labels (one annotator's) once it holds the steps, else the ground truth as labels, else
    whatever the store has (None, or a recording without steps)."""
    if holds_steps(stored):
        return ShownLabels(stored, "store")
    if truth is not None:
        return ShownLabels(truth, "ground_truth")
    return ShownLabels(stored, "none")


def first_edit(
    shown: ShownLabels,
    fingerprint: str,
    path: str | Path,
    start_ns: int,
    end_ns: int,
    pressed: Sequence[int],
    annotator: str,
) -> dict[str, Any]:
    """The keyword arguments of ``annotator``'s next store write: the annotator only once the store holds the
    steps; before that also the steps shown (with the trigger presses ``pressed``), for the store to adopt in the
    same transaction, audited as the ground truth's when they are."""
    if shown.source == "store":
        return {"annotator": annotator}
    return {
        "shown": shown_steps(fingerprint, path, start_ns, end_ns, shown.labels, pressed),
        "shown_by": GROUND_TRUTH_ACTOR if shown.source == "ground_truth" else None,
        "annotator": annotator,
    }
