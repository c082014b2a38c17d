"""The step panel of one tab: step list, labelling, metrics, overlays, the p_k(t) plot, exports.

Labels are written through the shared TrialState at once; the panel redraws
when the playhead enters another step, when a replay finishes and when any tab
changes a label (it polls the store's change counter).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable

import numpy as np
import viser

from guider_viz.dashboard.belief_plot import BeliefPlot
from guider_viz.dashboard.candidates import CandidateLayer
from guider_viz.dashboard.overlays import Overlay, candidate_colors, overlay_colors
from guider_viz.dashboard.scene import nearest_to_ray
from guider_viz.dashboard.trial import StepView, TrialState
from guider_viz.errors import GuiderVizError
from guider_viz.evaluation import StepEvaluation, evaluate
from guider_viz.metrics import aggregate
from guider_viz.report import write_report
from guider_viz.types import Candidate

_POLL_S = 0.5
LABELLED_POINT = "(labelled point)"


def _s(ns: int | None) -> str:
    return "–" if ns is None else f"{ns / 1e9:.2f} s"


def metrics_markdown(evaluation: StepEvaluation | None, view: StepView) -> str:
    """The metrics panel of one step for one estimator."""
    if view.replay is None:
        return "*computing perception and belief…*"
    lines = [f"**F_static** {view.replay.runtime_s:.3f} s · {len(view.replay.candidates)} candidates"
             + (f" · {view.replay.reason}" if view.replay.reason else "")]
    if evaluation is None:
        return "\n\n".join(lines)
    m = evaluation.metrics
    if m.missing:
        lines.append("**unlabelled:** missing " + ", ".join(label.value.replace("_", " ") for label in m.missing))
    within = {None: "–", True: "yes", False: "**no**"}[m.target_within]
    stability = "–" if m.stability is None else f"{100 * m.stability:.1f} %"
    lines.append(f"target within: {within} · TCP: {_s(m.tcp_ns)} · RTCP: {_s(m.rtcp_ns)} · stability: {stability} · "
                 f"human time: {_s(m.human_time_ns)}")
    return "\n\n".join(lines)


def step_list_markdown(trial: TrialState, current: int | None) -> str:
    """A table of the trial's steps with their label status."""
    labels = trial.labels()
    by_index = {s.index: s for s in labels.steps} if labels else {}
    rows = ["| | step | trigger | grasp | target |", "|---|---|---|---|---|"]
    for w in trial.windows():
        s = by_index.get(w.index)
        mark = lambda ok: "✓" if ok else "✗"  # noqa: E731
        name = (s.name if s and s.name else f"step {w.index + 1}")
        rows.append(f"| {'▶' if w.index == current else ''} | {name} | {mark(s is not None and s.trigger_ns is not None)} | "
                    f"{mark(s is not None and s.first_grasp_ns is not None)} | {mark(s is not None and s.target is not None)} |")
    scenario = (labels.scenario if labels and labels.scenario else "?")
    return f"**{scenario}** · trial {labels.trial if labels and labels.trial else '?'}\n\n" + "\n".join(rows)


class StepPanel:
    """GUI and 3D layer of the step under the playhead, for one tab."""

    def __init__(self, client: viser.ClientHandle, trial: TrialState, actor: str, now: Callable[[], int],
                 seek: Callable[[int], None], project: Callable[[np.ndarray | None, int | None], None],
                 export_folder: Callable[[], tuple[list[Path], Path]], cloud_points: Callable[[], np.ndarray]) -> None:
        self.client = client
        self.trial = trial
        self.actor = actor
        self._now = now
        self._seek = seek
        self._project = project
        self._export_folder = export_folder
        self._cloud_points = cloud_points
        self._index: int | None = None
        self._view: StepView | None = None
        self._token = trial.store.change_token()
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self.layer = CandidateLayer(client, self._pick)
        gui = client.gui
        self.folder = gui.add_folder("Step")
        with self.folder:
            self.steps = gui.add_markdown("")
            self.progress = gui.add_progress_bar(0.0, animated=True, visible=False)
            self.estimator = gui.add_dropdown("estimator", trial.config.estimators, initial_value=trial.config.estimators[0])
            buttons = gui.add_button_group("label", ("trigger here", "first grasp here", "undo", "clear"))
            self.target = gui.add_dropdown("true target", ("(none)",), initial_value="(none)")
            self.pick_point = gui.add_checkbox("pick target point in 3D", initial_value=False)
            self.metrics = gui.add_markdown("")
            self.summary = gui.add_markdown("")
            self.overlay = gui.add_dropdown("overlay", tuple(o.value for o in Overlay), initial_value=Overlay.GRASP.value)
            self.on_cloud = gui.add_checkbox("overlay on point cloud", initial_value=False)
            self.image = gui.add_image(np.zeros((48, 64, 3), np.uint8), label="trigger frame")
            self.plot = BeliefPlot(gui)
            exports = gui.add_button_group("report", ("export trial", "export folder"))
            self.message = gui.add_markdown("")
        buttons.on_click(lambda event: self._label(event.target.value))
        self.target.on_update(lambda _: self._target_chosen())
        self.pick_point.on_update(lambda _: self._arm_point_picking())
        self.estimator.on_update(lambda _: self.refresh(force=True))
        self.overlay.on_update(lambda _: self._draw_overlay())
        self.on_cloud.on_update(lambda _: self._draw_overlay())
        exports.on_click(lambda event: threading.Thread(target=self._export, args=(event.target.value,), daemon=True).start())
        trial.on_change(lambda: self.refresh(force=True))
        threading.Thread(target=self._poll, daemon=True).start()
        for window in trial.windows():
            trial.request(window)

    # -- drawing ------------------------------------------------------------------------
    def refresh(self, force: bool = False) -> None:
        """Redraw for the playhead: everything on a new step (or ``force``), else only time-dependent parts."""
        if self._closed.is_set():
            return
        with self._lock:
            t = self._now()
            index = self.trial.step_at(t)
            if force or index != self._index or (self._view is not None and self._view.replay is None):
                self._index = index
                self._view = self.trial.step(index) if index is not None else None
                self._redraw()
            self._at_time(t)

    def _evaluation(self) -> StepEvaluation | None:
        if self._view is None:
            return None
        return next((e for e in self._view.evaluations if e.estimator == self.estimator.value), None)

    def _colors(self) -> np.ndarray:
        ids = [c.candidate_id for c in self._view.replay.candidates] if self._view and self._view.replay else []
        return candidate_colors(max(ids, default=0) + 1)[ids] if ids else np.zeros((0, 3), np.uint8)

    def _redraw(self) -> None:
        view = self._view
        self.steps.content = step_list_markdown(self.trial, self._index)
        pending = self.trial.pending()
        self.progress.visible = pending > 0
        self.progress.value = 100.0 * (1 - pending / max(len(self.trial.windows()), 1))
        self.metrics.content = "no steps: set a trigger" if view is None else metrics_markdown(self._evaluation(), view)
        self.summary.content = self._trial_summary()
        if view is None or view.replay is None:
            self.layer.clear()
            self.plot.show(None, 0, np.zeros((0, 3)), [])
            return
        candidates = view.replay.candidates
        colors = self._colors()
        self.layer.show(candidates, colors)
        chosen = view.labels.target if view.labels else None
        options = ("(none)",) + tuple(f"#{c.candidate_id} (object {c.object_id})" for c in candidates)
        matching = next((o for o, c in zip(options[1:], candidates) if chosen and chosen.candidate_id == c.candidate_id), None)
        if chosen is not None and matching is None:
            options += (LABELLED_POINT,)  # a target labelled as a point (e.g. ground truth), on no listed candidate id
        self.target.options = options
        self.target.value = matching or (LABELLED_POINT if chosen is not None else "(none)")
        evaluation = self._evaluation()
        self.plot.show(evaluation.trace if evaluation else None, view.replay.start_ns, colors,
                       [f"#{c.candidate_id}" for c in candidates])
        self._draw_overlay()

    def _at_time(self, t_ns: int) -> None:
        evaluation = self._evaluation()
        if evaluation is None or self._view is None:
            return
        trace = evaluation.trace
        row = int(np.searchsorted(trace.times_ns, t_ns, side="right")) - 1
        p = trace.probabilities[row] if row >= 0 and trace.probabilities.shape[1] else None
        target = self._view.labels.target if self._view.labels else None
        self.layer.update(p, None if target is None else np.asarray(target.point_base))
        self.plot.set_cursor(t_ns)

    def _draw_overlay(self) -> None:
        view = self._view
        if view is None or view.replay is None:
            self._project(None, None)
            return
        frame = self.trial.session.recording.rgbd_at(view.replay.frame_ns)
        colored = overlay_colors(frame.color.rgb, view.replay.maps, Overlay(self.overlay.value))
        self.image.image = colored[::2, ::2]
        self._project(colored if self.on_cloud.value else None, view.replay.frame_ns if self.on_cloud.value else None)

    def _trial_summary(self) -> str:
        """Aggregates over the trial's computed steps for the chosen estimator."""
        metrics = []
        for window in self.trial.windows():
            view = self.trial.step(window.index)
            metrics += [e.metrics for e in (view.evaluations if view else ()) if e.estimator == self.estimator.value]
        if not metrics:
            return ""
        a = aggregate(metrics, None, self.estimator.value)
        tcp = "–" if a.tcp_ns.mean is None else f"{a.tcp_ns.mean / 1e9:.2f} s"
        stability = "–" if a.stability.mean is None else f"{100 * a.stability.mean:.1f} %"
        return (f"**trial ({a.steps} steps, {a.scored} scored):** within {a.target_within}/{a.steps} · mean TCP {tcp} · "
                f"mean stability {stability} · 100 % stable {a.full_stability} · TCP ≤ 8 s {a.tcp_within}")

    # -- labelling ------------------------------------------------------------------------
    def _label(self, action: str) -> None:
        index = self._index if self._index is not None else 0  # with no steps yet, a trigger makes step 1
        t = self._now()
        try:
            if action == "trigger here":
                self.trial.set_trigger(index, t, self.actor)
                self.message.content = f"step {index + 1}: trigger saved"
            elif action == "first grasp here":
                self.trial.set_first_grasp(index, t, self.actor)
                self.message.content = f"step {index + 1}: first grasp saved"
            elif action == "undo":
                done = self.trial.undo(index, self.actor)
                self.message.content = f"step {index + 1}: " + ("change undone" if done else "nothing to undo")
            elif action == "clear":
                self.trial.clear(index, None, self.actor)
                self.message.content = f"step {index + 1}: labels cleared"
        except GuiderVizError as exc:
            self.message.content = f"**{action} failed:** {exc}"
        self.refresh(force=True)

    def _pick(self, candidate: Candidate) -> None:
        if self._index is None:
            return
        try:
            self.trial.set_target(self._index, candidate.anchor_base, candidate.candidate_id, self.actor)
            self.message.content = f"true target: #{candidate.candidate_id}"
        except GuiderVizError as exc:
            self.message.content = f"**target failed:** {exc}"
        self.refresh(force=True)

    def _arm_point_picking(self) -> None:
        scene = self.client.scene
        if not self.pick_point.value:
            scene.remove_click_callback()
            return

        @scene.on_click()
        def _clicked(event: viser.SceneClickEvent) -> None:
            if self._index is None:
                return
            point = nearest_to_ray(self._cloud_points(), np.array(event.ray_origin), np.array(event.ray_direction), 0.02)
            if point is None:
                self.message.content = "no point of the cloud under the click"
                return
            try:
                self.trial.set_target(self._index, point, None, self.actor)
                self.message.content = f"true target: point {np.round(point, 3).tolist()}"
            except GuiderVizError as exc:
                self.message.content = f"**target failed:** {exc}"
            self.pick_point.value = False
            self.refresh(force=True)

    def _target_chosen(self) -> None:
        view = self._view
        if view is None or view.replay is None or self._index is None:
            return
        value = self.target.value
        current = view.labels.target.candidate_id if view.labels and view.labels.target else None
        if value == LABELLED_POINT:
            return
        if value == "(none)":
            if view.labels is not None and view.labels.target is not None:
                self.trial.clear(self._index, "target", self.actor)
                self.refresh(force=True)
            return
        candidate_id = int(value.split()[0][1:])
        if candidate_id != current:
            self._pick(next(c for c in view.replay.candidates if c.candidate_id == candidate_id))

    # -- background -----------------------------------------------------------------------
    def _poll(self) -> None:
        while not self._closed.wait(_POLL_S):
            token = self.trial.store.change_token()
            if token != self._token:
                self._token = token
                self.refresh(force=True)

    def _export(self, which: str) -> None:
        self.message.content = f"*{which}: evaluating…*"
        try:
            if which == "export trial":
                paths, out = [self.trial.session.path], self.trial.session.path.parent / "reports" / self.trial.session.name
            else:
                paths, out = self._export_folder()
            evaluations = evaluate(paths, self.trial.config, self.trial.store.path, self.trial.cache)
            report = write_report(evaluations, out)
            self.message.content = f"report written: `{report}`"
        except GuiderVizError as exc:
            self.message.content = f"**{which} failed:** {exc}"

    def close(self) -> None:
        self._closed.set()
