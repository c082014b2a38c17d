"""The shared state of one trial in the dashboard: its steps, their replays, labels and metrics.

All tabs showing a recording share one TrialState. Labels live in the label
store (every change at once, actor ``dashboard:<tab>``), which validates them;
viewing writes nothing, and the first edit stores the steps shown (ground truth,
trigger presses) with it. Replays are computed in a background thread (and
cached on disk), so moving a trigger never freezes a tab; labels, windows and
per-step scores are cached until the store or the replay changes. Labels are
one annotator's (``annotator=``, default the default annotator); a tab sees its
annotator's through an :class:`AnnotatorTrial`.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels, Target, ground_truth_labels
from guider_viz.annotations.policy import LabelSource, ShownLabels, first_edit, shown_labels
from guider_viz.annotations.store import DEFAULT_ANNOTATOR
from guider_viz.cache import ResultCache
from guider_viz.evaluation import (
    EvaluationConfig,
    StepEvaluation,
    recording_labels,
    recording_scenario,
    replay_cached,
    scenario_pipeline,
    score_step,
    windows_for,
)
from guider_viz.replay import StepReplay, StepWindow
from guider_viz.errors import GuiderVizError
from guider_viz.session import Session

log = logging.getLogger(__name__)
_MAX_SCORES = 256  # cached per-step scores (replay x labels) before the cache starts over


@dataclass(frozen=True)
class StepView:
    """What a tab shows for one step: its window, labels, replay (None while computing or failed) and scores."""

    window: StepWindow
    labels: StepLabels | None
    replay: StepReplay | None
    evaluations: tuple[StepEvaluation, ...]
    failure: str | None = None  # why the replay could not be computed


class TrialState:
    """Steps of one session with labels from ``store`` and replays from a background worker."""

    def __init__(self, session: Session, store: LabelStore, config: EvaluationConfig, cache: ResultCache) -> None:
        self.session = session
        self.store = store
        self.config = config
        self.cache = cache
        self._pipeline = scenario_pipeline(config, recording_scenario(session, recording_labels(session, store)))
        self._lock = threading.RLock()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"replay-{session.name}")
        self._replays: dict[tuple[int, int], StepReplay] = {}
        self._pending: dict[tuple[int, int], Future] = {}
        self._listeners: list[Callable[[], None]] = []
        # by annotator: (store token, labels, their source, step windows)
        self._labels: dict[str, tuple[int, RecordingLabels | None, LabelSource, tuple[StepWindow, ...]]] = {}
        self._scores: dict[tuple, tuple[StepEvaluation, ...]] = {}
        self._failures: dict[tuple[int, int], str] = {}
        self._closed = False

    @property
    def fingerprint(self) -> str:
        return self.session.recording.fingerprint

    def on_change(self, listener: Callable[[], None]) -> None:
        """Call ``listener`` (from a worker thread) when a replay finishes."""
        with self._lock:
            self._listeners.append(listener)

    def _current(
        self, annotator: str = DEFAULT_ANNOTATOR
    ) -> tuple[int, RecordingLabels | None, LabelSource, tuple[StepWindow, ...]]:
        """(store token, labels, their source, step windows) of ``annotator``, read again only after a change to
        the store."""
        token = self.store.change_token()
        with self._lock:
            cached = self._labels.get(annotator)
            if cached is None or cached[0] != token:
                stored = self.store.recording(self.fingerprint, annotator=annotator)
                truth = self.session.ground_truth
                shown = shown_labels(  # the ground truth is shown until the first edit (not copied)
                    stored, None if truth is None else ground_truth_labels(self.session.path, truth)
                )
                labels, source = shown.labels, shown.source
                cached = self._labels[annotator] = (token, labels, source, windows_for(self.session, labels))
            return cached

    def labels(self, annotator: str = DEFAULT_ANNOTATOR) -> RecordingLabels | None:
        """Stored labels, or (for a recording never labelled) its simulator ground truth."""
        return self._current(annotator)[1]

    def source(self, annotator: str = DEFAULT_ANNOTATOR) -> str:
        """Where the labels shown come from: "store", "ground_truth" (not edited yet) or "none"."""
        return self._current(annotator)[2]

    def windows(self, annotator: str = DEFAULT_ANNOTATOR) -> tuple[StepWindow, ...]:
        return self._current(annotator)[3]

    def step_at(self, t_ns: int, annotator: str = DEFAULT_ANNOTATOR) -> int | None:
        """Index of the step whose window holds ``t_ns`` (the first step before its trigger)."""
        windows = self.windows(annotator)
        if not windows:
            return None
        for w in windows:
            if w.trigger_ns <= t_ns < w.end_ns:
                return w.index
        return 0 if t_ns < windows[0].trigger_ns else windows[-1].index

    def pending(self) -> int:
        with self._lock:
            return sum(1 for f in self._pending.values() if not f.done())

    def _compute(self, window: StepWindow) -> None:
        key = (window.trigger_ns, window.end_ns)
        try:
            replay = replay_cached(self.session, window, self._pipeline, self.config, self.cache)
        except Exception as exc:  # a step that cannot be replayed is reported, not retried on every redraw
            log.exception("replaying %s step %d failed", self.session.name, window.index + 1)
            message = str(exc) if isinstance(exc, GuiderVizError) else "internal error (see the server log)"
            with self._lock:
                self._failures[key] = message
        else:
            with self._lock:
                self._replays[key] = replay
        with self._lock:
            listeners = list(self._listeners)
        for listener in listeners:
            listener()

    def failure(self, window: StepWindow) -> str | None:
        """Why ``window`` could not be replayed (None: it was, or it is being computed)."""
        if self.session.perception_unavailable is not None:
            return f"perception unavailable: {self.session.perception_unavailable}"
        with self._lock:
            return self._failures.get((window.trigger_ns, window.end_ns))

    def request(self, window: StepWindow) -> StepReplay | None:
        """The replay of ``window`` if ready; otherwise schedule it (unless perception is unavailable) and return
        None."""
        if self.session.perception_unavailable is not None:
            return None
        key = (window.trigger_ns, window.end_ns)
        with self._lock:
            if key in self._replays:
                return self._replays[key]
            if self._closed or key in self._failures:
                return None
            if key not in self._pending or self._pending[key].done():
                self._pending[key] = self._worker.submit(self._compute, window)
        return None

    def step(self, index: int, annotator: str = DEFAULT_ANNOTATOR) -> StepView | None:
        """Labels, replay (if ready) and metrics of step ``index``."""
        windows = self.windows(annotator)
        if not 0 <= index < len(windows):
            return None
        window = windows[index]
        labels = self.labels(annotator)
        step_labels = next((s for s in labels.steps if s.index == index), None) if labels else None
        replay = self.request(window)
        scores = self._scored(window, replay, step_labels, labels) if replay else ()
        return StepView(window, step_labels, replay, scores, None if replay else self.failure(window))

    def _scored(
        self, window: StepWindow, replay: StepReplay, step_labels: StepLabels | None, labels: RecordingLabels | None
    ) -> tuple[StepEvaluation, ...]:
        """The step's scores, computed again only when its replay or labels change."""
        scenario = (labels.scenario if labels else None) or self.session.name
        trial = (labels.trial if labels else None) or self.session.name
        key = (window, id(replay), step_labels, scenario, trial)
        with self._lock:
            if key not in self._scores:
                if len(self._scores) > _MAX_SCORES:
                    self._scores.clear()
                try:
                    self._scores[key] = tuple(
                        score_step(self.session, replay, step_labels, scenario, trial, self.config)
                    )
                except Exception:  # one step that cannot be scored must not stop the panel (logged once)
                    log.exception("scoring %s step %d failed", self.session.name, window.index + 1)
                    self._scores[key] = ()
            return self._scores[key]

    # -- labelling (each call is one transaction in the store, which validates it) --------------
    def _shown(self, annotator: str) -> dict:
        """What the store adopts with ``annotator``'s first edit (:func:`guider_viz.annotations.policy.first_edit`)."""
        _, labels, source, _ = self._current(annotator)
        rec = self.session.recording
        pressed = [int(t) for t in rec.trigger_times_ns()]
        shown = ShownLabels(labels, source)
        return first_edit(shown, self.fingerprint, self.session.path, rec.start_ns, rec.end_ns, pressed, annotator)

    def set_step(self, index: int, values: dict, actor: str, annotator: str = DEFAULT_ANNOTATOR) -> StepLabels:
        """Set fields (trigger, first_grasp, target, name; None clears) of step ``index``."""
        return self.store.set_step(self.fingerprint, index, values, actor, **self._shown(annotator))

    def set_target(
        self,
        index: int,
        point_base: np.ndarray,
        candidate_id: int | None,
        object_name: str | None,
        actor: str,
        annotator: str = DEFAULT_ANNOTATOR,
    ) -> StepLabels:
        x, y, z = (float(v) for v in point_base)
        target = Target((x, y, z), candidate_id, object_name)
        return self.set_step(index, {"target": target}, actor, annotator)

    def add_step(self, t_ns: int, actor: str, annotator: str = DEFAULT_ANNOTATOR) -> StepLabels:
        """A new step triggered at ``t_ns`` (numbered by time; later steps move up one)."""
        return self.store.insert_step(self.fingerprint, int(t_ns), actor, **self._shown(annotator))

    def delete_step(self, index: int, actor: str, annotator: str = DEFAULT_ANNOTATOR) -> bool:
        """Delete step ``index`` and its labels (later steps move down one)."""
        return self.store.remove_step(self.fingerprint, index, actor, **self._shown(annotator))

    def undo(self, index: int, actor: str, annotator: str = DEFAULT_ANNOTATOR) -> bool:
        """Revert the annotator's latest change to step ``index``, whoever made it (audited under ``actor``)."""
        return self.store.undo(self.fingerprint, index, actor, annotator=annotator)

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._worker.shutdown(wait=False, cancel_futures=True)


class AnnotatorTrial:
    """A :class:`TrialState` as one annotator sees and labels it (what a tab's panel is given).

    The label methods read and write ``annotator``'s labels; everything else (session, store, replays) is the
    shared trial's.
    """

    def __init__(self, trial: TrialState, annotator: str) -> None:
        self.shared = trial
        self.annotator = annotator

    def __getattr__(self, name: str):
        return getattr(self.shared, name)

    def labels(self) -> RecordingLabels | None:
        return self.shared.labels(self.annotator)

    def source(self) -> str:
        return self.shared.source(self.annotator)

    def windows(self) -> tuple[StepWindow, ...]:
        return self.shared.windows(self.annotator)

    def step_at(self, t_ns: int) -> int | None:
        return self.shared.step_at(t_ns, self.annotator)

    def step(self, index: int) -> StepView | None:
        return self.shared.step(index, self.annotator)

    def set_step(self, index: int, values: dict, actor: str) -> StepLabels:
        return self.shared.set_step(index, values, actor, self.annotator)

    def set_target(
        self, index: int, point_base: np.ndarray, candidate_id: int | None, object_name: str | None, actor: str
    ) -> StepLabels:
        return self.shared.set_target(index, point_base, candidate_id, object_name, actor, self.annotator)

    def add_step(self, t_ns: int, actor: str) -> StepLabels:
        return self.shared.add_step(t_ns, actor, self.annotator)

    def delete_step(self, index: int, actor: str) -> bool:
        return self.shared.delete_step(index, actor, self.annotator)

    def undo(self, index: int, actor: str) -> bool:
        return self.shared.undo(index, actor, self.annotator)


def export_paths(folder: Path, name: str) -> Path:
    """Where the dashboard writes a report for ``name`` (a trial or the folder)."""
    return folder / "reports" / name
