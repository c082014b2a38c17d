"""A recording's labels as the web app shows and edits them, over the shared label store.

What is shown follows the label policy (:mod:`guider_viz.annotations.policy`): the store's
labels when it has steps for the recording, else the simulator's ground truth, with the trigger
presses giving the steps' count and unlabelled triggers. Viewing writes nothing; the first edit of a
recording stores the steps shown (:meth:`LabelStore.adopt`), so editing one label never hides the
others. Writes go through :class:`LabelStore` under the actor ``"api"``; it validates every write
and makes each one transaction, so concurrent writers (the dashboard, the CLI, other requests)
never see or leave a mix of two writes. Every view and write is one annotator's (the request's
``X-Annotator`` header; the default annotator without one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from guider_viz.annotations import LabelStore, StepLabels
from guider_viz.annotations.store import DEFAULT_ANNOTATOR
from guider_viz.annotations.policy import first_edit, shown_labels
from guider_viz.web.catalog import CatalogEntry, RecordingInfo
from guider_viz.web.errors import Conflict, NotFound
from guider_viz.web.models import LabelSource

ACTOR = "api"
#: Step attribute -> the store's field name (for ``clear``).
_FIELD = {"name": "name", "trigger_ns": "trigger", "first_grasp_ns": "first_grasp", "target": "target"}


@dataclass(frozen=True)
class LabelsView:
    """A recording's labels: where they come from, scenario and trial, and its steps by index."""

    source: LabelSource  # "store", "ground_truth" or "none"
    scenario: str | None
    trial: str | None
    steps: dict[int, StepLabels]
    step_count: (
        int  # the store's once it holds the list, else trigger presses or labelled steps, whichever reach further
    )

    def step(self, index: int) -> StepLabels:
        """Step ``index`` (unlabelled fields None); NotFound when the recording has no such step."""
        if not 0 <= index < self.step_count:
            raise NotFound(
                f"step index {index} does not exist (this recording has {self.step_count} steps, indexes 0 to "
                f"{self.step_count - 1}; POST to its steps adds one)"
            )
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


def labels_view(entry: CatalogEntry, store: LabelStore, annotator: str = DEFAULT_ANNOTATOR) -> LabelsView:
    """The labels shown to ``annotator`` for a recording now."""
    info = opened(entry)
    shown = shown_labels(store.recording(info.fingerprint, annotator=annotator), info.truth)
    labels, source = shown.labels, shown.source
    steps = {s.index: s for s in labels.steps} if labels else {}
    truth = info.truth
    scenario = (labels.scenario if labels else None) or (truth.scenario if truth else None)
    trial = (labels.trial if labels else None) or (truth.trial if truth else None)
    if labels is not None and labels.step_count is not None:
        count = labels.step_count
    else:
        count = max(len(info.trigger_times_ns), max(steps, default=-1) + 1)
    return LabelsView(source, scenario, trial, steps, count)


def trigger_ns(info: RecordingInfo, view: LabelsView, index: int) -> int | None:
    """When step ``index`` starts: its labelled trigger, else the trigger button's press."""
    labelled = view.step(index).trigger_ns
    if labelled is not None:
        return labelled
    return info.trigger_times_ns[index] if index < len(info.trigger_times_ns) else None


class LabelWriter:
    """Writes a recording's steps and their labels for the web app, through the store (which validates)."""

    def __init__(self, store: LabelStore) -> None:
        self.store = store

    def _shown(self, entry: CatalogEntry, info: RecordingInfo, annotator: str) -> dict[str, Any]:
        """What the store adopts with ``annotator``'s first edit (:func:`guider_viz.annotations.policy.first_edit`)."""
        shown = shown_labels(self.store.recording(info.fingerprint, annotator=annotator), info.truth)
        return first_edit(
            shown, info.fingerprint, entry.path, info.start_ns, info.end_ns, info.trigger_times_ns, annotator
        )

    def write(
        self, entry: CatalogEntry, index: int, values: Mapping[str, Any], annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels:
        """Set the step attributes in ``values`` (name, trigger_ns, first_grasp_ns, target; None clears), at once.

        The step must exist (a step is added with :meth:`add`, never by writing one past the last); the store
        refuses times outside the recording, a first grasp before the trigger, steps out of time order and
        targets outside the workspace (LabelError, nothing written).
        """
        info = opened(entry)
        view = labels_view(entry, self.store, annotator)
        view.step(index)  # NotFound past the last step
        return self.store.set_step(
            info.fingerprint,
            index,
            {_FIELD[a]: v for a, v in values.items()},
            ACTOR,
            **self._shown(entry, info, annotator),
        )

    def add(
        self, entry: CatalogEntry, trigger_ns: int, name: str | None, annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels:
        """Add a step whose trigger is ``trigger_ns`` (numbered by time: later steps move up one)."""
        info = opened(entry)
        return self.store.insert_step(
            info.fingerprint,
            trigger_ns,
            ACTOR,
            name,
            **self._shown(entry, info, annotator),
        )

    def delete(self, entry: CatalogEntry, index: int, annotator: str = DEFAULT_ANNOTATOR) -> None:
        """Delete step ``index`` and its labels (later steps move down one)."""
        info = opened(entry)
        view = labels_view(entry, self.store, annotator)
        view.step(index)
        self.store.remove_step(info.fingerprint, index, ACTOR, **self._shown(entry, info, annotator))
