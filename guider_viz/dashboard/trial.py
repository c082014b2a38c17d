"""The shared state of one trial in the dashboard: its steps, their replays, labels and metrics.

All tabs showing a recording share one TrialState. Labels live in the label
store (every change at once, actor ``dashboard:<tab>``); replays are computed in
a background thread (and cached on disk), so moving a trigger never freezes a tab.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels
from guider_viz.annotations.io import import_ground_truth
from guider_viz.cache import ResultCache
from guider_viz.evaluation import EvaluationConfig, StepEvaluation, recording_labels, replay_cached, score_step, windows_for
from guider_viz.perception.pipeline import Pipeline
from guider_viz.replay import StepReplay, StepWindow
from guider_viz.session import Session


@dataclass(frozen=True)
class StepView:
    """What a tab shows for one step: its window, labels, replay (None while computing) and scores."""

    window: StepWindow
    labels: StepLabels | None
    replay: StepReplay | None
    evaluations: tuple[StepEvaluation, ...]


class TrialState:
    """Steps of one session with labels from ``store`` and replays from a background worker."""

    def __init__(self, session: Session, store: LabelStore, config: EvaluationConfig, cache: ResultCache) -> None:
        self.session = session
        self.store = store
        self.config = config
        self.cache = cache
        self._pipeline = Pipeline(config.perception)
        self._lock = threading.RLock()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"replay-{session.name}")
        self._replays: dict[tuple[int, int], StepReplay] = {}
        self._pending: dict[tuple[int, int], Future] = {}
        self._listeners: list[Callable[[], None]] = []
        stored = store.recording(session.recording.fingerprint)
        if stored is None or not stored.steps:
            if session.ground_truth is not None:
                import_ground_truth(store, session.path, session.ground_truth)
            else:
                store.upsert_recording(session.recording.fingerprint, str(session.path), actor="dashboard")

    @property
    def fingerprint(self) -> str:
        return self.session.recording.fingerprint

    def on_change(self, listener: Callable[[], None]) -> None:
        """Call ``listener`` (from a worker thread) when a replay finishes."""
        with self._lock:
            self._listeners.append(listener)

    def labels(self) -> RecordingLabels | None:
        """Stored labels, or (for a recording never labelled) its simulator ground truth."""
        return recording_labels(self.session, self.store)

    def windows(self) -> tuple[StepWindow, ...]:
        return windows_for(self.session, self.labels())

    def step_at(self, t_ns: int) -> int | None:
        """Index of the step whose window holds ``t_ns`` (the first step before its trigger)."""
        windows = self.windows()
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
        replay = replay_cached(self.session, window, self._pipeline, self.config, self.cache)
        with self._lock:
            self._replays[(window.trigger_ns, window.end_ns)] = replay
            listeners = list(self._listeners)
        for listener in listeners:
            listener()

    def request(self, window: StepWindow) -> StepReplay | None:
        """The replay of ``window`` if ready; otherwise schedule it and return None."""
        key = (window.trigger_ns, window.end_ns)
        with self._lock:
            if key in self._replays:
                return self._replays[key]
            if key not in self._pending or self._pending[key].done():
                self._pending[key] = self._worker.submit(self._compute, window)
        return None

    def step(self, index: int) -> StepView | None:
        """Labels, replay (if ready) and metrics of step ``index``."""
        windows = self.windows()
        if not 0 <= index < len(windows):
            return None
        window = windows[index]
        labels = self.labels()
        step_labels = next((s for s in labels.steps if s.index == index), None) if labels else None
        replay = self.request(window)
        scenario = (labels.scenario if labels else None) or self.session.name
        trial = (labels.trial if labels else None) or self.session.name
        evaluations = tuple(score_step(self.session, replay, step_labels, scenario, trial, self.config)) if replay else ()
        return StepView(window, step_labels, replay, evaluations)

    # -- labelling (each call is one transaction in the store) -----------------------------
    def _ensure_step(self, index: int, actor: str) -> None:
        if self.store.step(self.fingerprint, index) is None:
            self.store.add_step(self.fingerprint, index, actor)

    def set_trigger(self, index: int, t_ns: int, actor: str) -> None:
        self._ensure_step(index, actor)
        self.store.set_trigger(self.fingerprint, index, int(t_ns), actor)

    def set_first_grasp(self, index: int, t_ns: int, actor: str) -> None:
        self._ensure_step(index, actor)
        self.store.set_first_grasp(self.fingerprint, index, int(t_ns), actor)

    def set_target(self, index: int, point_base: np.ndarray, candidate_id: int | None, actor: str) -> None:
        self._ensure_step(index, actor)
        self.store.set_target(self.fingerprint, index, tuple(float(v) for v in point_base), candidate_id, None, actor)

    def clear(self, index: int, field: str | None, actor: str) -> None:
        if self.store.step(self.fingerprint, index) is not None:
            self.store.clear(self.fingerprint, index, field, actor)

    def undo(self, index: int, actor: str) -> bool:
        """Revert the latest change to step ``index``, whoever made it (the undo is audited under ``actor``)."""
        return self.store.undo(self.fingerprint, index, actor)

    def close(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)


def export_paths(folder: Path, name: str) -> Path:
    """Where the dashboard writes a report for ``name`` (a trial or the folder)."""
    return folder / "reports" / name
