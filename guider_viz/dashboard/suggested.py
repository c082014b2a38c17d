"""The step panel's suggested labels: one line naming them and an "accept suggestion" button.

The suggestions (:mod:`guider_viz.suggestions`: the trigger press, the fingers closing, the gripper button, the
end effector at rest near a candidate once the step's replay is ready) are shown for the active step; nothing is
written until the button (or its key) accepts them, and then only the suggested fields that differ from the
labels, in one write (undo takes it back).
"""

from __future__ import annotations

import threading
from typing import Any, Callable

from guider_viz.dashboard.trial import StepView
from guider_viz.errors import GuiderVizError
from guider_viz.suggestions import Suggestion, suggest_first_grasp, suggest_trigger

ACCEPT = "accept suggestion"
_SAME_NS = 1_000_000  # a suggestion within 1 ms of the label is the label


class SuggestedLabels:
    """The suggestion line and button, for one step panel; :meth:`accept` writes what is suggested."""

    def __init__(
        self, gui: Any, trial: Any, actor: str, report: Callable[[str], None], written: Callable[[], None]
    ) -> None:
        self.trial = trial
        self.actor = actor
        self._report = report
        self._written = written
        self._lock = threading.Lock()
        self._cache: dict[tuple, tuple[Suggestion, ...]] = {}
        self._offer: tuple[int, dict[str, int]] | None = None  # (step index, field -> time) not yet in the labels
        self._shown: tuple[Suggestion, ...] = ()  # the active step's suggestions
        self.text = gui.add_markdown("suggested: -")
        self.button = gui.add_button(ACCEPT, disabled=True)
        self.button.on_click(lambda _event: self.accept())

    def _since_start(self, t_ns: int) -> str:
        return f"{(t_ns - self.trial.session.recording.start_ns) / 1e9:.2f} s"

    def _suggestions(self, view: StepView) -> tuple[Suggestion, ...]:
        rec = self.trial.session.recording
        w = view.window
        candidates = view.replay.candidates if view.replay is not None else None
        key = (w, candidates is not None)
        with self._lock:
            if key not in self._cache:
                found = (
                    suggest_trigger(rec, w.trigger_ns, rec.start_ns, w.end_ns),
                    suggest_first_grasp(rec, self.trial.session.tcp, w.trigger_ns, w.end_ns, candidates),
                )
                self._cache[key] = tuple(s for s in found if s is not None)
            return self._cache[key]

    def show(self, index: int | None, view: StepView | None) -> None:
        """Show the suggestions for step ``index`` (its view) and offer those that differ from its labels."""
        if index is None or view is None:
            self._offer = None
            self._shown = ()
            self.text.content = "suggested: -"
            self.button.disabled = True
            return
        labels = view.labels
        current: dict[str, int | None] = {
            "trigger": view.window.trigger_ns if labels is None or labels.trigger_ns is None else labels.trigger_ns,
            "first_grasp": labels.first_grasp_ns if labels is not None else None,
        }
        suggestions = self._shown = self._suggestions(view)
        offer = {}
        for s in suggestions:
            label = current[s.field]
            if label is None or abs(label - s.t_ns) > _SAME_NS:
                offer[s.field] = s.t_ns
        parts = [
            f"{s.field.replace('_', ' ')} {self._since_start(s.t_ns)} ({s.source})"
            + ("" if s.field in offer else " = label")
            for s in suggestions
        ]
        self.text.content = "suggested: " + (" · ".join(parts) if parts else "-")
        self._offer = (index, offer) if offer else None
        self.button.disabled = not offer

    def events(self) -> list[tuple[int, str]]:
        """The times of the suggestions shown (the timeline's event keys stop at them)."""
        return [(s.t_ns, f"suggested {s.field.replace('_', ' ')}") for s in self._shown]

    def accept(self) -> None:
        """Write the suggestions offered for the step shown (one write); say what was done."""
        offer = self._offer
        if offer is None:
            self._report("**accept suggestion:** nothing suggested differs from the labels")
            return
        index, values = offer
        try:
            self.trial.set_step(index, dict(values), self.actor)
        except GuiderVizError as exc:
            self._report(f"**accept suggestion refused:** {exc}")
            return
        self._offer = None
        self.button.disabled = True
        done = ", ".join(f"{f.replace('_', ' ')} at {self._since_start(t)}" for f, t in values.items())
        self._report(f"step {index + 1}: suggestion accepted ({done})")
        self._written()
