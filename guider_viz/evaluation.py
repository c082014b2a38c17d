"""Evaluating estimators on recordings: replay every step, join its labels, score it.

Labels come from the label store (each step's adjudicated label over its
annotators, or one annotator's: see ``EvaluationConfig.annotator``); a
recording the store knows nothing about falls back to its simulator ground
truth (read, not written). Triggers are the
labelled ones where set, else the recording's trigger-button presses. Replays
are cached by recording content and configuration.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Collection, Sequence

import numpy as np

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels, Target
from guider_viz.annotations.agreement import adjudicated_labels
from guider_viz.annotations.io import ground_truth_labels
from guider_viz.annotations.policy import holds_steps
from guider_viz.cache import ResultCache, config_hash
from guider_viz.config import RecordingConfig
from guider_viz.engines.base import Engine, LocalEngine
from guider_viz.engines.worker import worker_session
from guider_viz.evaluation_config import EvaluationConfig
from guider_viz.metrics import StepMetrics, step_metrics
from guider_viz.perception.pipeline import Pipeline
from guider_viz.perception.products import PerceptionMode
from guider_viz.replay import StepReplay, StepWindow, replay_step, step_windows
from guider_viz.retrigger import replay_step_retriggered
from guider_viz.session import Session
from guider_viz.types import BeliefTrace, Candidate

#: The object id of a labelled target that lies on no candidate (matches none).
NO_OBJECT = -1
#: A labelled target point belongs to the object of the nearest candidate point within
#: EvaluationConfig.target_radius_m, or to an object whose 3D bounding box, grown by this margin, holds it.
BOX_MARGIN_M = 0.01


@dataclass(frozen=True)
class StepEvaluation:
    """One step scored for one estimator, with what the report plots."""

    recording: str
    scenario: str
    trial: str
    step_index: int
    step: str
    estimator: str
    mode: PerceptionMode
    metrics: StepMetrics
    trace: BeliefTrace
    candidate_object_ids: tuple[int, ...]
    target_object_id: int | None
    trigger_ns: int
    start_ns: int
    grasp_ns: int | None


def resolve_target(candidates: Sequence[Candidate], target: Target | None, radius_m: float) -> int | None:
    """The perception object a labelled target point stands for, or None when it is on none.

    An object is all candidates with its ``object_id``. The labelled candidate's object wins when the
    point is within ``radius_m`` of it; otherwise the object whose 3D bounding box (grown by
    :data:`BOX_MARGIN_M`) holds the point, nearest box first (a grasp point may sit inside a ring or
    under a handle bar, off the surface); otherwise the object of the nearest point within ``radius_m``.
    """
    if target is None or not candidates:
        return None
    point = np.asarray(target.point_base, dtype=float)
    objects: dict[int, np.ndarray] = {}
    for c in candidates:
        if len(c.points_base):
            objects[c.object_id] = (
                np.vstack([objects[c.object_id], c.points_base]) if c.object_id in objects else c.points_base
            )
    if not objects:
        return None
    nearest = {k: float(np.min(np.linalg.norm(p - point, axis=1))) for k, p in objects.items()}
    labelled = next((c.object_id for c in candidates if c.candidate_id == target.candidate_id), None)
    if labelled in nearest and nearest[labelled] <= radius_m:
        return labelled
    box_distance = {
        k: float(np.linalg.norm(np.maximum(np.maximum(p.min(axis=0) - point, point - p.max(axis=0)), 0.0)))
        for k, p in objects.items()
    }
    inside = [k for k, d in box_distance.items() if d <= BOX_MARGIN_M]
    if inside:
        return min(inside, key=lambda k: (box_distance[k], nearest[k]))
    best = min(nearest, key=lambda k: nearest[k])
    return best if nearest[best] <= radius_m else None


def recording_labels(
    session: Session, store: LabelStore | None, annotator: str | None = None, reviewer: str | None = None
) -> RecordingLabels | None:
    """The store's labels of this recording (``annotator``'s, else adjudicated with ``reviewer``), else its ground
    truth as labels, else None."""
    fingerprint = session.recording.fingerprint
    stored = (
        None
        if store is None
        else (
            store.recording(fingerprint, annotator=annotator)
            if annotator is not None
            else adjudicated_labels(store, fingerprint, reviewer)
        )
    )
    if holds_steps(stored):
        return stored
    truth = session.ground_truth
    return ground_truth_labels(session.path, truth) if truth is not None else stored


def windows_for(session: Session, labels: RecordingLabels | None) -> tuple[StepWindow, ...]:
    """Step windows from the labelled triggers where set, else from the trigger button.

    The steps are the store's once it holds the recording's list (its ``step_count``), else as many as the
    trigger presses or labelled steps, whichever reach further.
    """
    pressed = list(session.recording.trigger_times_ns())
    by_index = {s.index: s for s in labels.steps} if labels else {}
    count = (
        labels.step_count
        if labels is not None and labels.step_count is not None
        else max(len(pressed), max(by_index, default=-1) + 1)
    )
    triggers = []
    for i in range(count):
        labelled = by_index.get(i)
        if labelled is not None and labelled.trigger_ns is not None:
            triggers.append(labelled.trigger_ns)
        elif i < len(pressed):
            triggers.append(int(pressed[i]))
    return step_windows(triggers, session.recording.end_ns)


def score_step(
    session: Session, replay: StepReplay, labels: StepLabels | None, scenario: str, trial: str, config: EvaluationConfig
) -> list[StepEvaluation]:
    target = labels.target if labels else None
    target_object = resolve_target(replay.candidates, target, config.target_radius_m)  # on the trigger's candidates
    if target is not None and target_object is None:
        target_object = NO_OBJECT  # labelled, but on no candidate: scored as never correct
    grasp_ns = labels.first_grasp_ns if labels else None
    name = labels.name if labels and labels.name else f"step {replay.window.index + 1}"
    eef = session.tcp.between(replay.window.trigger_ns, replay.window.end_ns)  # includes the sample before t_s
    columns = replay.scored_candidates  # with re-runs of F_static: every set's, their objects tracked (retrigger.py)
    out = []
    for estimator, trace in replay.traces.items():
        metrics = step_metrics(
            trace,
            columns,
            start_ns=replay.start_ns,
            grasp_ns=grasp_ns,
            target_object_id=target_object,
            eef_times_ns=eef.times_ns,
            eef_positions=eef.positions,
            target_point=None if target is None else np.asarray(target.point_base),
            stage_timings=replay.timings,
            scenario=scenario,
            step=name,
            estimator=estimator,
        )
        out.append(
            StepEvaluation(
                recording=session.name,
                scenario=scenario,
                trial=trial,
                step_index=replay.window.index,
                step=name,
                estimator=estimator,
                mode=replay.mode,
                metrics=metrics,
                trace=trace,
                candidate_object_ids=tuple(c.object_id for c in columns),
                target_object_id=None if target_object == NO_OBJECT else target_object,
                trigger_ns=replay.window.trigger_ns,
                start_ns=replay.start_ns,
                grasp_ns=grasp_ns,
            )
        )
    return out


def recording_scenario(session: Session, labels: RecordingLabels | None) -> str:
    """The scenario a recording belongs to: its labels', else its ground truth's, else its name."""
    return (labels.scenario if labels and labels.scenario else None) or (
        session.ground_truth.scenario if session.ground_truth else session.name
    )


def recording_trial(session: Session, labels: RecordingLabels | None) -> str:
    """The trial a recording is: its labels', else its ground truth's, else its name."""
    return (labels.trial if labels and labels.trial else None) or (
        str(session.ground_truth.trial) if session.ground_truth else session.name
    )


def scenario_pipeline(config: EvaluationConfig, scenario: str) -> Pipeline:
    """F_static as it runs for ``scenario``: the perception config with that scenario's overrides."""
    perception = (
        config.perception.for_scenario(scenario) if scenario in config.perception.scenarios else config.perception
    )
    return Pipeline(perception)


def replay_key(config: EvaluationConfig, pipeline: Pipeline) -> str:
    """The cache key of the steps ``pipeline`` replays under ``config``: every setting that changes a replay."""
    return config_hash(config.estimators, config.mode, pipeline.config, config.intent, config.replay)


def replay_cached(
    session: Session, window: StepWindow, pipeline: Pipeline, config: EvaluationConfig, cache: ResultCache
) -> StepReplay:
    """The replay of one step, from the cache when this recording and configuration ran before.

    The key is taken from the pipeline's own (resolved) perception config, so two callers that
    resolve a scenario's overrides differently can never share an entry.
    """
    key = replay_key(config, pipeline)
    name = f"step_{window.trigger_ns}_{window.end_ns}"
    hit = cache.get(session.recording.fingerprint, key, name)
    if isinstance(hit, StepReplay):
        return hit
    run = replay_step if config.replay.retrigger_every_s is None else replay_step_retriggered
    replay = run(session, window, pipeline, config.mode, config.estimators, config.intent, config.replay)
    cache.put(session.recording.fingerprint, key, name, replay)
    return replay


def labels_from(
    session: Session, db_path: Path | None, annotator: str | None = None, reviewer: str | None = None
) -> RecordingLabels | None:
    """:func:`recording_labels` with the label store at ``db_path`` (when it exists) opened for the read."""
    if db_path is None or not Path(db_path).exists():
        return recording_labels(session, None)
    with LabelStore(db_path) as store:
        return recording_labels(session, store, annotator, reviewer)


def step_indices(
    path: Path,
    recording: RecordingConfig,
    db_path: Path | None,
    annotator: str | None = None,
    reviewer: str | None = None,
    keep_open: bool = False,
) -> tuple[int, ...]:
    """The indices of the steps :func:`evaluate_recording` scores in one recording read with ``recording``
    (``keep_open``: as there)."""
    session = worker_session(path, recording) if keep_open else Session(path, recording)
    try:
        return tuple(w.index for w in windows_for(session, labels_from(session, db_path, annotator, reviewer)))
    finally:
        if not keep_open:
            session.close()


def evaluate_recording(
    path: Path,
    config: EvaluationConfig,
    db_path: Path | None,
    cache: ResultCache,
    steps: Collection[int] | None = None,
    keep_open: bool = False,
) -> list[StepEvaluation]:
    """Every step of one recording (or those with an index in ``steps``), scored for every estimator.

    ``keep_open``: leave the recording open in this process for the next task on it (a task per step:
    see guider_viz/engines/worker.py) instead of opening it and reading its series for each.
    """
    session = worker_session(path, config.recording) if keep_open else Session(path, config.recording)
    try:
        labels = labels_from(session, db_path, config.annotator, config.reviewer)
        scenario = recording_scenario(session, labels)
        trial = recording_trial(session, labels)
        pipeline = scenario_pipeline(config, scenario)
        by_index = {s.index: s for s in labels.steps} if labels else {}
        out: list[StepEvaluation] = []
        for window in windows_for(session, labels):
            if steps is not None and window.index not in steps:
                continue
            replay = replay_cached(session, window, pipeline, config, cache)
            out.extend(score_step(session, replay, by_index.get(window.index), scenario, trial, config))
        return out
    finally:
        if not keep_open:
            session.close()


def evaluate(
    paths: Sequence[Path],
    config: EvaluationConfig,
    db_path: Path | None,
    cache: ResultCache,
    jobs: int = 1,
    progress: Callable[[Path], object] | None = None,
    engine: Engine | None = None,
) -> list[StepEvaluation]:
    """Evaluate recordings on ``engine`` (default: ``jobs`` local processes), results in the order of ``paths``."""
    report = None if progress is None else (lambda _config, path: progress(path))
    return evaluate_configs(paths, [config], db_path, cache, engine or LocalEngine(max(jobs, 1)), report)[0]


def evaluate_configs(
    paths: Sequence[Path],
    configs: Sequence[EvaluationConfig],
    db_path: Path | None,
    cache: ResultCache,
    engine: Engine,
    progress: Callable[[int, Path], object] | None = None,
) -> list[list[StepEvaluation]]:
    """Every recording under every config, as one batch of tasks on ``engine``: one list per config, in
    the order of ``paths``. ``progress(config index, path)`` is called once a recording is done.

    An engine that splits steps gets one task per recording-step (after one task per recording and
    recording config that lists its steps); otherwise one per recording.
    """
    jobs = [(k, p) for k in range(len(configs)) for p in paths]
    if engine.splits_steps:
        alike = lambda c: (c.recording, c.annotator, c.reviewer)  # noqa: E731 (same recordings, same labels)
        reading = [next(i for i, c in enumerate(configs) if alike(c) == alike(config)) for config in configs]
        listing = list(dict.fromkeys((p, reading[k]) for k, p in jobs))  # configs that read recordings alike share one
        found = dict(
            zip(
                listing,
                engine.map(
                    step_indices,
                    [
                        (p, configs[r].recording, db_path, configs[r].annotator, configs[r].reviewer, True)
                        for p, r in listing
                    ],
                ),
            )
        )
        steps = [found[p, reading[k]] for k, p in jobs]
        owners = [j for j, indices in enumerate(steps) for _ in indices]
        tasks: list[tuple] = [
            (p, configs[k], db_path, cache, (i,), True) for (k, p), indices in zip(jobs, steps) for i in indices
        ]
    else:
        owners = list(range(len(jobs)))
        tasks = [(p, configs[k], db_path, cache) for k, p in jobs]
    counts = Counter(owners)
    left = [counts[j] for j in range(len(jobs))]

    def done(task: int) -> None:
        left[owners[task]] -= 1
        if progress and not left[owners[task]]:
            progress(*jobs[owners[task]])

    for j, count in enumerate(left):
        if progress and not count:
            progress(*jobs[j])  # no steps: nothing to run
    results = engine.map(evaluate_recording, tasks, done)
    out: list[list[StepEvaluation]] = [[] for _ in configs]
    for owner, result in zip(owners, results):
        out[jobs[owner][0]].extend(result)
    return out
