"""A recording's labels as the web app shows and edits them, over the shared label store.

What is shown follows the evaluation (:func:`guider_viz.evaluation.recording_labels`): the store's
labels when it has steps for the recording, else the simulator's ground truth. The first edit of a
recording that shows ground truth writes that ground truth into the store first (as
``guider-viz labels import-ground-truth`` would), so editing one label never hides the others.
Writes go through :class:`LabelStore` under the actor ``"api"``; the store keeps concurrent
writers (the dashboard, the CLI, other requests) from losing each other's changes.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from typing import Any, Mapping

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels
from guider_viz.annotations.io import GROUND_TRUTH_ACTOR
from guider_viz.errors import LabelError
from guider_viz.web.catalog import CatalogEntry, RecordingInfo
from guider_viz.web.errors import Conflict, NotFound

ACTOR = "api"
#: Step attribute -> the store's field name (for ``clear``).
_FIELD = {"name": "name", "trigger_ns": "trigger", "first_grasp_ns": "first_grasp", "target": "target"}


@dataclass(frozen=True)
class LabelsView:
    """A recording's labels: where they come from, scenario and trial, and its steps by index."""

    source: str  # "store", "ground_truth" or "none"
    scenario: str | None
    trial: str | None
    steps: dict[int, StepLabels]
    step_count: int  # trigger presses or labelled steps, whichever reach further

    def step(self, index: int) -> StepLabels:
        """Step ``index`` (unlabelled fields None); NotFound when the recording has no such step."""
        if not 0 <= index < self.step_count:
            raise NotFound(f"step {index} does not exist (this recording has {self.step_count} steps)")
        return self.steps.get(index) or StepLabels(index)

    @property
    def fields_set(self) -> int:
        return sum(4 - len(self.step(i).missing) for i in range(self.step_count))

    @property
    def complete_steps(self) -> int:
        return sum(not self.step(i).missing for i in range(self.step_count))


def opened(entry: CatalogEntry) -> RecordingInfo:
    """The recording's info; Conflict when it could not be opened."""
    if entry.info is None:
        raise Conflict(f"recording {entry.name} cannot be read: {entry.error}")
    return entry.info


def labels_view(entry: CatalogEntry, store: LabelStore) -> LabelsView:
    """The labels shown for a recording now."""
    info = opened(entry)
    stored = store.recording(info.fingerprint)
    labels: RecordingLabels | None
    if stored is not None and stored.steps:
        labels, source = stored, "store"
    elif info.truth is not None:
        labels, source = info.truth, "ground_truth"
    else:
        labels, source = stored, "none"
    steps = {s.index: s for s in labels.steps} if labels else {}
    truth = info.truth
    scenario = (labels.scenario if labels else None) or (truth.scenario if truth else None)
    trial = (labels.trial if labels else None) or (truth.trial if truth else None)
    count = max(len(info.trigger_times_ns), max(steps, default=-1) + 1)
    return LabelsView(source, scenario, trial, steps, count)


def trigger_ns(info: RecordingInfo, view: LabelsView, index: int) -> int | None:
    """When step ``index`` starts: its labelled trigger, else the trigger button's press."""
    labelled = view.step(index).trigger_ns
    if labelled is not None:
        return labelled
    return info.trigger_times_ns[index] if index < len(info.trigger_times_ns) else None


def _check_time(info: RecordingInfo, what: str, t_ns: int | None) -> None:
    if t_ns is not None and not info.start_ns <= t_ns <= info.end_ns:
        raise LabelError(f"{what} {t_ns} ns is outside the recording ({info.start_ns} to {info.end_ns} ns, "
                         f"{(t_ns - info.start_ns) / 1e9:.3f} s from its start)")


class LabelWriter:
    """Writes a step's labels for the web app; one per app, so seeding ground truth happens once."""

    def __init__(self, store: LabelStore) -> None:
        self.store = store
        self._seed = threading.Lock()

    def write(self, entry: CatalogEntry, index: int, values: Mapping[str, Any]) -> StepLabels:
        """Set the step attributes in ``values`` (name, trigger_ns, first_grasp_ns, target; None clears).

        ``index`` may be one past the last step, which adds a step. Times must lie within the recording and
        the first grasp not before the trigger; LabelError says what is wrong and nothing is written.
        """
        info = opened(entry)
        view = labels_view(entry, self.store)
        if not 0 <= index <= view.step_count:
            raise NotFound(f"step {index} does not exist (this recording has {view.step_count} steps; "
                           f"step {view.step_count} adds one)")
        _check_time(info, "trigger", values.get("trigger_ns"))
        _check_time(info, "first grasp", values.get("first_grasp_ns"))
        new = replace(view.steps.get(index) or StepLabels(index), **values)
        if new.trigger_ns is not None and new.first_grasp_ns is not None and new.first_grasp_ns < new.trigger_ns:
            raise LabelError(f"first grasp at {new.first_grasp_ns} ns is before the trigger at {new.trigger_ns} ns")
        with self._seed:
            if view.source == "ground_truth" and not self.store.steps(info.fingerprint):
                self.store.merge([info.truth], GROUND_TRUTH_ACTOR, update_paths=True)
        for attribute in (a for a, v in values.items() if v is None):
            self.store.clear(info.fingerprint, index, _FIELD[attribute], ACTOR)
        step = StepLabels(index, **{a: v for a, v in values.items() if v is not None})
        self.store.merge([RecordingLabels(info.fingerprint, str(entry.path), steps=(step,))], ACTOR)
        stored = self.store.step(info.fingerprint, index)
        assert stored is not None  # merge created it
        return stored
