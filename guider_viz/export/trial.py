"""What an export writes out for one recording: every step replayed and scored, and the events of the trial.

The steps are the evaluation's own (same labels, windows, replay cache and
scores), so an exported file shows exactly what ``guider-viz evaluate``
reports. Events are the labels (:mod:`guider_viz.annotations.events`) and the
metrics' moments: each step's window, its evolving start t_s and, per
estimator, the span from t_s to the confident prediction (t_s + TCP).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels
from guider_viz.annotations.events import LabelEvent, recording_events
from guider_viz.cache import ResultCache
from guider_viz.evaluation import (
    EvaluationConfig,
    StepEvaluation,
    recording_labels,
    recording_scenario,
    recording_trial,
    replay_cached,
    scenario_pipeline,
    score_step,
    windows_for,
)
from guider_viz.replay import StepReplay
from guider_viz.session import Session

#: Event names of the metrics (labels use those of :mod:`guider_viz.annotations.events`).
STEP_WINDOW, EVOLVING_START, CONFIDENT = "step_window", "evolving_start", "confident_prediction"


@dataclass(frozen=True)
class ExportedStep:
    """One step: its replay (candidates, maps, belief traces), its labels and its scores per estimator."""

    replay: StepReplay
    labels: StepLabels | None
    evaluations: tuple[StepEvaluation, ...]

    @property
    def number(self) -> int:
        """The step's number as people count (1, 2, ...)."""
        return self.replay.window.index + 1


@dataclass(frozen=True)
class ExportedTrial:
    """A recording's steps with their labels; ``session`` stays open until :meth:`close`.

    ``replay_missing`` says why no step was replayed (the recording lacks what F_static needs); its labels
    are exported all the same.
    """

    session: Session
    labels: RecordingLabels | None
    steps: tuple[ExportedStep, ...]
    replay_missing: tuple[str, ...] = ()

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> "ExportedTrial":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_labels(session: Session, db_path: Path | None) -> RecordingLabels | None:
    if db_path is None or not Path(db_path).exists():
        return recording_labels(session, None)
    with LabelStore(db_path) as store:
        return recording_labels(session, store)


def collect_trial(path: Path, config: EvaluationConfig, db_path: Path | None, cache: ResultCache) -> ExportedTrial:
    """Replay and score every step of the recording at ``path`` as :func:`~guider_viz.evaluation.evaluate_recording`
    does (same labels, windows, scenario overrides and replay cache)."""
    session = Session(path, config.recording)
    try:
        labels = _read_labels(session, db_path)
        scenario, trial = recording_scenario(session, labels), recording_trial(session, labels)
        pipeline = scenario_pipeline(config, scenario)
        by_index = {s.index: s for s in labels.steps} if labels else {}
        missing = tuple(session.recording.profile.missing_for_replay())
        if missing:
            return ExportedTrial(session, labels, (), missing)
        steps = []
        for window in windows_for(session, labels):
            replay = replay_cached(session, window, pipeline, config, cache)
            step_labels = by_index.get(window.index)
            scores = score_step(session, replay, step_labels, scenario, trial, config)
            steps.append(ExportedStep(replay, step_labels, tuple(scores)))
    except BaseException:
        session.close()
        raise
    return ExportedTrial(session, labels, tuple(steps))


def _seconds(ns: int | None) -> str:
    return "" if ns is None else f"{ns / 1e9:.3f}"


def metric_events(step: ExportedStep, fingerprint: str) -> list[LabelEvent]:
    """The step's window, its evolving start t_s and, per estimator with a TCP, the span [t_s, t_s + TCP]."""
    replay = step.replay
    common = {"recording": fingerprint, "step": str(replay.window.index)}
    if step.evaluations:
        common["step_name"] = step.evaluations[0].step
    window = {
        **common,
        "candidates": str(len(replay.candidates)),
        "frame_ns": str(replay.frame_ns),
        "runtime_s": f"{replay.runtime_s:.4f}",
    }
    if replay.reason:
        window["no_candidates_because"] = replay.reason
    out = [
        LabelEvent(STEP_WINDOW, replay.window.trigger_ns, replay.window.end_ns, window),
        LabelEvent(EVOLVING_START, replay.start_ns, replay.start_ns, dict(common)),
    ]
    for e in step.evaluations:
        m = e.metrics
        if m.tcp_ns is None:
            continue
        out.append(
            LabelEvent(
                CONFIDENT,
                e.start_ns,
                e.start_ns + m.tcp_ns,
                {
                    **common,
                    "estimator": e.estimator,
                    "tcp_s": _seconds(m.tcp_ns),
                    "rtcp_s": _seconds(m.rtcp_ns),
                    "stability": "" if m.stability is None else f"{m.stability:.4f}",
                    "status": m.status.value,
                },
            )
        )
    return out


def trial_events(trial: ExportedTrial) -> list[LabelEvent]:
    """Every event of a trial: its labels, then each step's metric events, sorted by start time."""
    fingerprint = trial.session.recording.fingerprint
    labels = recording_events(trial.labels) if trial.labels else []
    metrics = [e for step in trial.steps for e in metric_events(step, fingerprint)]
    return sorted(labels + metrics, key=lambda e: (e.start_ns, e.end_ns))
