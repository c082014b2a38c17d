"""Labelled steps, ready to score with any estimator: from goal sets (CSV trajectories + a goal file) or recordings.

A :class:`LabelledStep` holds what the evolving phase and the metrics need and nothing
of perception: the step's fixed candidates and prior, t_s, t_g, the target object and
the end-effector samples. Goal-set steps take their candidates from a goal file
(:mod:`guider_viz.goals`) and their trajectories from ``t, x, y, z`` CSV files or from
recordings (the TCP from the joint states); recorded steps come from the replay (F_static
once per step, cached), so calibration and comparisons re-run only the estimators.

Goal-set labels are a JSON file::

    {"trajectories": {"reach_07": {"scenario": "shelf", "trial": "p1",
        "steps": [{"name": "cup", "start_s": 12.0, "grasp_s": 14.1, "target": 1, "goals": [1, 2, 3]}]}}}

``start_s`` is the evolving start t_s in the trajectory's clock (default: its first
sample), ``trigger_s`` the trigger (default t_s), ``grasp_s`` the first grasp t_g and
``target`` the goal id (either missing: the step is scored as unlabelled), ``goals`` the
goal ids that are candidates of the step (default: all of the trajectory's goals).
A trajectory with no labels is one unlabelled step over its whole length.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from guider_viz.errors import ConfigError, GuiderVizError, LabelError
from guider_viz.goals import GoalSet, goal_candidates
from guider_viz.intent import GateTapes, IntentConfig, belief_trace, make_estimator
from guider_viz.metrics import StepMetrics, step_metrics
from guider_viz.perception.products import PerceptionMode
from guider_viz.trajectory_csv import Trajectory, load_trajectory_csv
from guider_viz.types import BeliefTrace, Candidate, StageTiming

if TYPE_CHECKING:
    from guider_viz.engines import Engine

#: A labels file larger than this is refused.
MAX_LABELS_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class LabelledStep:
    """One step: candidates, prior (None: uniform), t_s, labels, and the end-effector samples from the trigger on."""

    recording: str
    scenario: str
    trial: str
    step_index: int
    step: str
    mode: PerceptionMode
    candidates: tuple[Candidate, ...]
    prior: np.ndarray | None
    trigger_ns: int
    start_ns: int
    grasp_ns: int | None
    target_object_id: int | None  # -1: labelled but on no candidate
    target_point: np.ndarray | None
    times_ns: np.ndarray  # samples from the trigger to the step's end (the one before t_s included)
    positions: np.ndarray
    timings: tuple[StageTiming, ...] = ()

    @property
    def labelled(self) -> bool:
        return self.grasp_ns is not None and self.target_object_id is not None and self.grasp_ns >= self.start_ns


def run_estimator(step: LabelledStep, name: str, intent: IntentConfig, tapes: GateTapes | None = None) -> BeliefTrace:
    """The belief trace of estimator ``name`` over ``step`` (``tapes``: this step's gate tapes, see belief_trace)."""
    if not step.candidates:
        return BeliefTrace((), np.array([step.start_ns], dtype=np.int64), np.zeros((1, 0)))
    return belief_trace(
        make_estimator(name, intent), step.candidates, step.prior, step.start_ns, step.times_ns, step.positions, tapes
    )


def labelled_step_metrics(step: LabelledStep, trace: BeliefTrace, estimator: str) -> StepMetrics:
    """The paper's metrics of ``estimator``'s ``trace`` over ``step``."""
    return step_metrics(
        trace,
        step.candidates,
        start_ns=step.start_ns,
        grasp_ns=step.grasp_ns,
        target_object_id=step.target_object_id,
        eef_times_ns=step.times_ns,
        eef_positions=step.positions,
        target_point=step.target_point,
        stage_timings=step.timings,
        scenario=step.scenario,
        step=step.step,
        estimator=estimator,
    )


def evaluate_steps(
    steps: Sequence[LabelledStep],
    estimators: Sequence[str],
    intent: IntentConfig,
    progress: Callable[[], None] | None = None,
) -> list:
    """Every step scored for every estimator, as the report's StepEvaluation records."""
    from guider_viz.evaluation import NO_OBJECT, StepEvaluation

    out = []
    for step in steps:
        tapes: GateTapes = {}  # estimators with the same motion setting gate the step once
        for name in estimators:
            trace = run_estimator(step, name, intent, tapes)
            metrics = labelled_step_metrics(step, trace, name)
            out.append(
                StepEvaluation(
                    recording=step.recording,
                    scenario=step.scenario,
                    trial=step.trial,
                    step_index=step.step_index,
                    step=step.step,
                    estimator=name,
                    mode=step.mode,
                    metrics=metrics,
                    trace=trace,
                    candidate_object_ids=tuple(c.object_id for c in step.candidates),
                    target_object_id=None if step.target_object_id in (None, NO_OBJECT) else step.target_object_id,
                    trigger_ns=step.trigger_ns,
                    start_ns=step.start_ns,
                    grasp_ns=step.grasp_ns,
                )
            )
        if progress:
            progress()
    return out


# --- goal sets --------------------------------------------------------------------------------------------------


def load_goal_labels(path: str | Path | None) -> dict[str, Any]:
    """The ``trajectories`` table of a goal-set labels file ({} when ``path`` is None)."""
    if path is None:
        return {}
    path = Path(path)
    try:
        if path.stat().st_size > MAX_LABELS_BYTES:
            raise LabelError(f"{path}: too large for a labels file (at most {MAX_LABELS_BYTES} bytes)")
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LabelError(f"{path}: cannot read labels: {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LabelError(f"{path}: invalid JSON: {exc}") from None
    trajectories = data.get("trajectories") if isinstance(data, dict) else None
    if not isinstance(trajectories, dict):
        raise LabelError(f'{path}: expected {{"trajectories": {{name: {{"steps": [...]}}}}}}')
    return {str(k): v for k, v in trajectories.items()}


def _seconds(step: dict, key: str, where: str) -> int | None:
    value = step.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise LabelError(f"{where}.{key} must be a number of seconds")
    return int(round(value * 1e9))


def find_trajectories(folder: str | Path) -> list[Path]:
    """The trajectory sources in ``folder`` (or ``folder`` itself): ``*.csv`` files and recordings, sorted."""
    from guider_viz.recording import find_recordings, is_recording

    folder = Path(folder)
    if not folder.exists():
        raise GuiderVizError(f"{folder}: no such file or folder")
    if folder.is_file() and folder.suffix.lower() == ".csv" or is_recording(folder):
        return [folder]
    out = sorted(folder.rglob("*.csv")) + find_recordings(folder)
    if not out:
        raise GuiderVizError(f"{folder}: no trajectories (*.csv) or recordings found")
    return out


def load_trajectory(path: Path, time_unit: str = "s", length_unit: str = "m") -> Trajectory:
    """A trajectory from a CSV file, or the TCP of a recording (from its joint states)."""
    if path.suffix.lower() == ".csv":
        return load_trajectory_csv(path, time_unit, length_unit)
    from guider_viz.session import Session

    session = Session(path)
    try:
        tcp = session.tcp
        return Trajectory(session.name, tcp.times_ns, tcp.positions)
    finally:
        session.close()


def goal_set_steps(trajectory: Trajectory, goals: GoalSet, labels: dict[str, Any], where: str) -> list[LabelledStep]:
    """The labelled steps of one trajectory (see the module docstring for the labels)."""
    entry = labels.get(trajectory.name, {})
    if not isinstance(entry, dict):
        raise LabelError(f"{where}: labels of {trajectory.name!r} must be a table with 'steps'")
    raw_steps = entry.get("steps", [{}])
    if not isinstance(raw_steps, list):
        raise LabelError(f"{where}: {trajectory.name}.steps must be a list")
    scenario = str(entry.get("scenario", trajectory.name))
    trial = str(entry.get("trial", trajectory.name))
    all_goals = goals.for_trajectory(trajectory.name)
    by_id = {g.goal_id: g for g in all_goals}
    times, positions = trajectory.times_ns, trajectory.positions
    parsed = []
    for i, raw in enumerate(raw_steps):
        at = f"{where}: {trajectory.name}.steps[{i}]"
        if not isinstance(raw, dict):
            raise LabelError(f"{at} must be a table")
        start = _seconds(raw, "start_s", at)
        start = int(times[0]) if start is None else start
        trigger = _seconds(raw, "trigger_s", at)
        parsed.append((at, raw, start if trigger is None else min(trigger, start), start))
    steps = []
    for i, (at, raw, trigger, start) in enumerate(parsed):
        end = parsed[i + 1][2] if i + 1 < len(parsed) else int(times[-1]) + 1
        ids = raw.get("goals", list(by_id))
        unknown = [g for g in ids if g not in by_id] if isinstance(ids, list) else ids
        if not isinstance(ids, list) or unknown:
            raise LabelError(f"{at}.goals: unknown goal ids {unknown}; known: {sorted(by_id)}")
        try:
            candidates, prior = goal_candidates([by_id[g] for g in ids])
        except ConfigError as exc:
            raise ConfigError(f"{at}: {exc}") from None
        target = raw.get("target")
        if target is not None and target not in by_id:
            raise LabelError(f"{at}.target: {target!r} is not a goal id; known: {sorted(by_id)}")
        first = max(int(np.searchsorted(times, trigger, side="left")) - 1, 0)
        keep = slice(first, int(np.searchsorted(times, end, side="left")))
        steps.append(
            LabelledStep(
                recording=trajectory.name,
                scenario=scenario,
                trial=trial,
                step_index=i,
                step=str(raw.get("name", f"step {i + 1}")),
                mode=PerceptionMode.OBJECT,
                candidates=candidates,
                prior=prior,
                trigger_ns=trigger,
                start_ns=start,
                grasp_ns=_seconds(raw, "grasp_s", at),
                target_object_id=None if target is None else (target if target in ids else -1),
                target_point=None if target is None else np.array(by_id[target].position),
                times_ns=times[keep],
                positions=positions[keep],
            )
        )
    return steps


def goal_set_dataset(
    folder: str | Path, goals: GoalSet, labels_path: str | Path | None, time_unit: str = "s", length_unit: str = "m"
) -> list[LabelledStep]:
    """Every step of every trajectory in ``folder``."""
    labels = load_goal_labels(labels_path)
    where = str(labels_path) if labels_path else "labels"
    steps: list[LabelledStep] = []
    for path in find_trajectories(folder):
        steps.extend(goal_set_steps(load_trajectory(path, time_unit, length_unit), goals, labels, where))
    return steps


# --- recordings ---------------------------------------------------------------------------------------------------


def recorded_steps(
    paths: Sequence[Path],
    config,
    db_path: Path | None,
    cache,
    progress: Callable[[Path], None] | None = None,
    engine: Engine | None = None,
) -> list[LabelledStep]:
    """The labelled steps of recordings, in the order of ``paths``: F_static replayed (cached) once per step, labels
    from the store or ground truth. ``engine`` (default: inline) gets a task per recording."""
    from guider_viz.engines import LocalEngine

    tasks = [(path, config, db_path, cache) for path in paths]
    done = (lambda i: progress(paths[i])) if progress else None
    per_recording = (engine or LocalEngine()).map(recording_steps, tasks, done=done)
    return [step for steps in per_recording for step in steps]


def recording_steps(path: Path, config, db_path: Path | None, cache) -> list[LabelledStep]:
    """The labelled steps of one recording (see :func:`recorded_steps`)."""
    from guider_viz.annotations import LabelStore
    from guider_viz.evaluation import (
        NO_OBJECT,
        recording_labels,
        recording_scenario,
        recording_trial,
        replay_cached,
        resolve_target,
        scenario_pipeline,
        windows_for,
    )
    from guider_viz.session import Session

    out: list[LabelledStep] = []
    session = Session(path, config.recording)
    store = LabelStore(db_path) if db_path is not None and Path(db_path).exists() else None
    try:
        labels = recording_labels(session, store)
        scenario, trial = recording_scenario(session, labels), recording_trial(session, labels)
        pipeline = scenario_pipeline(config, scenario)
        by_index = {s.index: s for s in labels.steps} if labels else {}
        for window in windows_for(session, labels):
            replay = replay_cached(session, window, pipeline, config, cache)
            step_labels = by_index.get(window.index)
            target = step_labels.target if step_labels else None
            target_object = resolve_target(replay.candidates, target, config.target_radius_m)
            if target is not None and target_object is None:
                target_object = NO_OBJECT
            eef = session.tcp.between(window.trigger_ns, window.end_ns)
            prior = np.array([c.probability for c in replay.candidates]) if replay.candidates else None
            out.append(
                LabelledStep(
                    recording=session.name,
                    scenario=scenario,
                    trial=trial,
                    step_index=window.index,
                    step=(step_labels.name if step_labels and step_labels.name else f"step {window.index + 1}"),
                    mode=replay.mode,
                    candidates=replay.candidates,
                    prior=prior,
                    trigger_ns=window.trigger_ns,
                    start_ns=replay.start_ns,
                    grasp_ns=step_labels.first_grasp_ns if step_labels else None,
                    target_object_id=target_object,
                    target_point=None if target is None else np.asarray(target.point_base, dtype=float),
                    times_ns=eef.times_ns,
                    positions=eef.positions,
                    timings=replay.timings,
                )
            )
    finally:
        if store is not None:
            store.close()
        session.close()
    return out
