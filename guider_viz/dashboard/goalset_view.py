"""The 3D dashboard of goal-set trials (``guider-viz view --goals``): trajectory, goals and belief, without a camera.

Each browser tab picks a trajectory and has its own playhead (the dashboard's
:class:`~guider_viz.dashboard.timeline.Timeline`, stepping through the trajectory's
samples and its events). The scene shows the whole path faintly, the trail of the last
``trail_s`` seconds and a marker at the end-effector position at the playhead; the goals
of the step on show (the last one triggered) are spheres coloured per goal and sized by
p_k(t) of the chosen estimator (:class:`~guider_viz.dashboard.candidates.CandidateLayer`),
with the labelled target marked. The panel shows the step's metrics per estimator and
one belief plot per estimator (:class:`~guider_viz.dashboard.belief_plot.BeliefPlot`)
with a cursor at the playhead. No robot is drawn: a trajectory is a point's path.

The viser server listens on loopback on a free port and is reached only through
:class:`~guider_viz.dashboard.guard.DashboardGuard` (Host and Origin checks), as in ``view``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from guider_viz.dashboard.app import check_loopback
from guider_viz.dashboard.belief_plot import BeliefPlot
from guider_viz.dashboard.candidates import CandidateLayer
from guider_viz.dashboard.goalset_trials import GoalSetPool, GoalSetTrial
from guider_viz.dashboard.overlays import candidate_colors
from guider_viz.dashboard.served import GuardedApp
from guider_viz.dashboard.timeline import Timeline
from guider_viz.dashboard.widgets import chosen, on_user_update
from guider_viz.metrics import APPROACH_FRACTIONS, StepStatus
from guider_viz.types import BeliefTrace, Candidate

log = logging.getLogger(__name__)

_PATH_POINTS = 400  # points of the faint whole path sent to the browser
_TRAIL_POINTS = 200  # points of the trail
_AT_50 = APPROACH_FRACTIONS.index(0.5)


@dataclass(frozen=True)
class GoalSetViewOptions:
    """Where the goal-set dashboard listens and how long its trail is."""

    host: str = "127.0.0.1"
    port: int = 8080
    trail_s: float = 20.0  # length of the end-effector trail behind the playhead


def belief_at(trace: BeliefTrace, t_ns: int) -> np.ndarray | None:
    """The belief of ``trace`` at ``t_ns`` (its last row at or before it); None before the step's t_s."""
    row = int(np.searchsorted(trace.times_ns, t_ns, side="right")) - 1
    return None if row < 0 or trace.probabilities.shape[1] == 0 else trace.probabilities[row]


def _thinned(points: np.ndarray, budget: int) -> np.ndarray:
    return points[:: max(len(points) // budget, 1)].astype(np.float32)


def _metrics_line(name: str, evaluation) -> str:
    m = evaluation.metrics
    tcp = "never confident" if m.tcp_ns is None else f"TCP {m.tcp_ns / 1e9:.2f} s"
    stability = "" if m.stability is None else f", stability {100 * m.stability:.0f} %"
    at_50 = "" if m.correct_at is None else f", correct at 50 %: {'yes' if m.correct_at[_AT_50] else 'no'}"
    return f"- **{name}**: {tcp}{stability}{at_50}" if m.status is StepStatus.OK else f"- **{name}**: {m.status.value}"


class GoalSetTab:
    """What one browser tab shows: a trajectory picker, then that trajectory's scene, timeline, metrics and plots."""

    def __init__(self, client: viser.ClientHandle, pool: GoalSetPool, options: GoalSetViewOptions) -> None:
        self.client = client
        self.pool = pool
        self.options = options
        self._lock = threading.RLock()  # the timeline's playback thread and GUI callbacks both move the view
        self.trial: GoalSetTrial | None = None
        self.timeline: Timeline | None = None
        self.layer = CandidateLayer(client, self._picked)
        self.plots: dict[str, BeliefPlot] = {}
        self.step_index: int | None = None
        self._folders: list = []
        self._nodes: list = []
        gui = client.gui
        names = [p.name for p in pool.paths]
        self.picker = gui.add_dropdown("trajectory", names, initial_value=names[0])
        self.status = gui.add_markdown("")
        self.sized_by = gui.add_dropdown("spheres sized by", pool.estimators, initial_value=pool.estimators[0])
        self.message = gui.add_markdown("")
        on_user_update(self.picker, self._picked_trajectory)
        on_user_update(self.sized_by, self._restyle)
        self.show(pool.paths[0])

    # -- what is on show ---------------------------------------------------------
    def show(self, path: Path) -> None:
        """Replace the view with trajectory ``path`` (or its error), the playhead at its first trigger."""
        with self._lock:
            self._teardown()
            trial = self.pool.get(path)
            if isinstance(trial, str):
                self.status.content = f"**Cannot open {path.name}:** {trial}"
                return
            self.trial = trial
            self.status.content = (
                f"**{trial.name}** · {(trial.end_ns - trial.start_ns) / 1e9:.1f} s · "
                f"{len(trial.times_ns)} samples · {len(trial.steps)} steps"
            )
            try:
                self._build(trial)
                first = trial.steps[0].trigger_ns if trial.steps else trial.start_ns
                if self.timeline is not None:
                    self.timeline.seek(first)
            except Exception:  # a bug must not take the tab (or the server) down; it is logged in full
                log.exception("showing %s failed", path)
                self.status.content = f"**Cannot show {path.name}:** internal error (see the server log)"

    def _build(self, trial: GoalSetTrial) -> None:
        scene, gui = self.client.scene, self.client.gui
        scene.set_up_direction("+z")
        centre = trial.positions.mean(axis=0)
        self.client.camera.look_at = tuple(centre)
        self.client.camera.position = tuple(centre + np.array([0.8, -0.6, 0.6]))
        self._nodes = [
            scene.add_grid(
                "/grid", width=2.0, height=2.0, cell_size=0.1, position=(float(centre[0]), float(centre[1]), 0.0)
            ),
            scene.add_spline_catmull_rom(
                "/path", _thinned(trial.positions, _PATH_POINTS), color=(190, 190, 190), thickness=0.0015
            ),
        ]
        self.trail = scene.add_spline_catmull_rom(
            "/trail", _thinned(trial.positions[:2], 2), color=(255, 140, 0), thickness=0.003
        )
        self.marker = scene.add_icosphere("/eef", radius=0.008, color=(255, 140, 0), position=tuple(trial.positions[0]))
        self._nodes += [self.trail, self.marker]
        self.timeline = Timeline(self.client, trial.start_ns, trial.end_ns, trial.times_ns, trial.events, self._moved)
        self.step_folder = gui.add_folder("Step")
        with self.step_folder:
            self.step_title = gui.add_markdown("")
            self.metrics = gui.add_markdown("")
        self._folders = [self.timeline.folder, self.step_folder]
        for name in self.pool.estimators:
            folder = gui.add_folder(f"belief: {name}")
            with folder:
                self.plots[name] = BeliefPlot(gui, folder)
            self._folders.append(folder)

    def _teardown(self, connected: bool = True) -> None:
        if self.timeline is not None:
            self.timeline.close()
        if connected:
            self.layer.clear()
            for node in self._nodes:
                node.remove()
            for folder in self._folders:
                folder.remove()
        self.trial, self.timeline, self.step_index = None, None, None
        self.plots, self._folders, self._nodes = {}, [], []

    def _show_step(self, index: int | None) -> None:
        self.step_index = index
        trial = self.trial
        if trial is None:  # torn down meanwhile
            return
        if index is None:
            self.layer.clear()
            self.step_title.content = "**no steps** (the labels name none for this trajectory)"
            self.metrics.content = ""
            return
        step, by_name = trial.steps[index], trial.evaluations[index]
        ids = [c.candidate_id for c in step.candidates]
        colors = candidate_colors(max(ids, default=0) + 1)[ids] if ids else np.zeros((0, 3), np.uint8)
        self.layer.show(step.candidates, colors)
        names = [f"#{c.candidate_id} {trial.goal_names.get(c.object_id, '')}".strip() for c in step.candidates]
        for name, plot in self.plots.items():
            plot.show(by_name[name].trace, step.start_ns, colors, names)
        target = (
            "unlabelled"
            if step.target_object_id is None
            else "target on no goal"
            if step.target_object_id == -1
            else f"target #{step.target_object_id} {trial.goal_names.get(step.target_object_id, '')}"
        )
        self.step_title.content = (
            f"**step {index + 1} of {len(trial.steps)}: {step.step}** · {len(ids)} goals · {target}"
        )
        self.metrics.content = "\n".join(_metrics_line(name, by_name[name]) for name in self.pool.estimators)

    def _moved(self, t_ns: int) -> None:
        with self._lock:
            trial = self.trial
            if trial is None:
                return
            index = trial.step_at(t_ns)
            if index != self.step_index or (index is None and not self.step_title.content):
                self._show_step(index)
            keep = (trial.times_ns >= t_ns - int(self.options.trail_s * 1e9)) & (trial.times_ns <= t_ns)
            trail = np.vstack([trial.positions[keep], trial.position_at(t_ns)])
            with self.client.atomic():
                if len(trail) >= 2:
                    self.trail.points = _thinned(trail, _TRAIL_POINTS)
                self.marker.position = tuple(trail[-1])
                self._restyle_at(t_ns)
                for plot in self.plots.values():
                    plot.set_cursor(t_ns)

    def probabilities_at(self, t_ns: int) -> np.ndarray | None:
        """p_k(t) of the estimator the spheres are sized by, for the step on show (None before its t_s)."""
        name = chosen(self.sized_by)
        if self.trial is None or self.step_index is None or name is None:
            return None
        return belief_at(self.trial.evaluations[self.step_index][name].trace, t_ns)

    def _restyle_at(self, t_ns: int) -> None:
        if self.step_index is None or self.trial is None:
            return
        step = self.trial.steps[self.step_index]
        self.layer.update(self.probabilities_at(t_ns), step.target_point)

    # -- user actions ------------------------------------------------------------
    def _picked_trajectory(self) -> None:
        name = chosen(self.picker)
        if name is None:
            self.status.content = f"**no such trajectory:** {self.picker.value!r}"
            return
        self.show(self.pool.paths[[p.name for p in self.pool.paths].index(name)])

    def _restyle(self) -> None:
        with self._lock:
            if chosen(self.sized_by) is None:
                self.message.content = f"**no such estimator:** {self.sized_by.value!r}"
                return
            self.message.content = ""
            if self.timeline is not None:
                self._restyle_at(self.timeline.t_ns)

    def _picked(self, candidate: Candidate) -> None:
        self.message.content = (
            f"goal #{candidate.candidate_id}: a goal-set step's target comes from the labels file "
            "(--labels); edit it there"
        )

    def close(self) -> None:
        """Stop this tab's threads (its browser has gone: nothing is sent to it)."""
        with self._lock:
            self._teardown(connected=False)


class GoalSetDashboard(GuardedApp[GoalSetTab]):
    """A running viser server over the trajectories of ``pool``; ``stop()`` shuts it down."""

    def __init__(self, pool: GoalSetPool, options: GoalSetViewOptions = GoalSetViewOptions()) -> None:
        check_loopback(options.host)
        self.pool = pool
        self.options = options
        super().__init__(options.host, options.port)

    def open_tab(self, client: viser.ClientHandle) -> GoalSetTab:
        return GoalSetTab(client, self.pool, self.options)
