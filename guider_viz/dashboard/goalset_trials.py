"""Goal-set trials as the goal-set dashboard shows them: a trajectory, its labelled steps and every estimator's belief.

A goal-set trial (issue 11) is a trajectory (a ``t, x, y, z`` CSV or a recording's TCP), the
goals of a goal file and, optionally, labels (see :mod:`guider_viz.labelled_steps`). There is
no camera and no perception: a step's candidates are the goals. :class:`GoalSetPool` opens
each trajectory once, on first use, for every browser tab; a trajectory that cannot be read
is remembered as its error message and never takes the server down.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from guider_viz.errors import GuiderVizError
from guider_viz.goals import GoalSet
from guider_viz.intent import IntentConfig
from guider_viz.labelled_steps import LabelledStep, evaluate_steps, goal_set_steps, load_trajectory


@dataclass(frozen=True)
class GoalSetTrial:
    """One trajectory with its steps; ``evaluations[i][name]`` is step i scored by estimator ``name``."""

    name: str
    times_ns: np.ndarray
    positions: np.ndarray
    steps: tuple[LabelledStep, ...]
    evaluations: tuple[dict, ...]  # per step: estimator name -> StepEvaluation (metrics and belief trace)
    goal_names: dict[int, str]

    @property
    def start_ns(self) -> int:
        return int(self.times_ns[0])

    @property
    def end_ns(self) -> int:
        return int(self.times_ns[-1])

    def position_at(self, t_ns: int) -> np.ndarray:
        """The end-effector position at ``t_ns``, linearly interpolated (held beyond the ends)."""
        t = np.asarray(self.times_ns, dtype=np.float64)
        return np.array([np.interp(float(t_ns), t, self.positions[:, k]) for k in range(3)])

    def step_at(self, t_ns: int) -> int | None:
        """The step on show at ``t_ns``: the last one triggered at or before it (the first before any trigger)."""
        if not self.steps:
            return None
        triggers = np.array([s.trigger_ns for s in self.steps], dtype=np.int64)
        return max(int(np.searchsorted(triggers, t_ns, side="right")) - 1, 0)

    def events(self) -> list[tuple[int, str]]:
        """Times the timeline's event buttons jump between: triggers, evolving starts, TCPs and first grasps."""
        out: list[tuple[int, str]] = []
        for step, by_name in zip(self.steps, self.evaluations):
            out += [(step.trigger_ns, "trigger"), (step.start_ns, "evolving start")]
            first = next(iter(by_name.values()), None)
            if first is not None and first.metrics.tcp_ns is not None:
                out.append((step.start_ns + first.metrics.tcp_ns, "TCP"))
            if step.grasp_ns is not None:
                out.append((step.grasp_ns, "first grasp"))
        return sorted(out)


def open_goal_set_trial(
    path: Path,
    goals: GoalSet,
    labels: dict,
    labels_where: str,
    estimators: Sequence[str],
    intent: IntentConfig,
    time_unit: str = "s",
    length_unit: str = "m",
) -> GoalSetTrial:
    """Read the trajectory at ``path`` and score each of its steps with every estimator in ``estimators``."""
    trajectory = load_trajectory(path, time_unit, length_unit)
    if len(trajectory.times_ns) < 2:
        raise GuiderVizError(f"{path}: a trajectory needs at least two samples to be shown")
    steps = goal_set_steps(trajectory, goals, labels, labels_where)
    evaluations = evaluate_steps(steps, estimators, intent)
    per_step = tuple({e.estimator: e for e in evaluations if e.step_index == s.step_index} for s in steps)
    names = {g.goal_id: g.name for g in goals.for_trajectory(trajectory.name)}
    return GoalSetTrial(trajectory.name, trajectory.times_ns, trajectory.positions, tuple(steps), per_step, names)


class GoalSetPool:
    """Opens each trajectory once, for every tab; remembers failures as messages."""

    def __init__(
        self,
        paths: Sequence[Path],
        goals: GoalSet,
        labels: dict,
        labels_where: str,
        estimators: Sequence[str],
        intent: IntentConfig,
        time_unit: str = "s",
        length_unit: str = "m",
    ) -> None:
        if not paths:
            raise GuiderVizError("no trajectories to show")
        self.paths = list(paths)
        self._args = (goals, labels, labels_where, tuple(estimators), intent, time_unit, length_unit)
        self._opened: dict[Path, GoalSetTrial | str] = {}
        self._lock = threading.Lock()

    @property
    def estimators(self) -> tuple[str, ...]:
        return self._args[3]

    def get(self, path: Path) -> GoalSetTrial | str:
        """The trial of ``path``, or the error message that opening it gave."""
        with self._lock:  # opening is quick (no perception): one at a time keeps the machine calm
            if path not in self._opened:
                try:
                    self._opened[path] = open_goal_set_trial(path, *self._args)
                except GuiderVizError as exc:
                    self._opened[path] = str(exc)
            return self._opened[path]
