"""The step panel of one tab: status line, step list, labelling, metrics, overlays, the p_k(t) plot, exports.

Labels are written through the shared TrialState at once (the label store
validates them; a refusal is shown in the status line at the top). The step
labelled is the one chosen in "step" (by default the one under the playhead),
so a trigger can be moved anywhere. Only what a person does in the browser
edits labels: the program's own widget updates never reach the callbacks (see
:mod:`guider_viz.dashboard.widgets`). The panel redraws when the playhead
enters another step, when a replay finishes and when any tab or the web app
changes a label (it polls the store's change counter); the widgets keep their
places while background work runs. At its foot, every annotator's labels of the
active step (:mod:`guider_viz.dashboard.annotators_table`).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Callable

import numpy as np
import viser

from guider_viz.annotations import FIELDS
from guider_viz.annotations.store import DEFAULT_ANNOTATOR
from guider_viz.dashboard.annotators_table import annotators_markdown
from guider_viz.dashboard.belief_plot import BeliefPlot
from guider_viz.dashboard.candidates import CandidateLayer
from guider_viz.dashboard.overlays import Overlay, candidate_colors, overlay_colors
from guider_viz.dashboard.per_frame import PerFrameView
from guider_viz.dashboard.scene import nearest_to_ray
from guider_viz.dashboard.suggested import SuggestedLabels
from guider_viz.dashboard.trial import AnnotatorTrial, StepView, TrialState
from guider_viz.dashboard.widgets import chosen, on_user_update, send_now, set_value
from guider_viz.errors import GuiderVizError
from guider_viz.evaluation import StepEvaluation, evaluate, resolve_target
from guider_viz.metrics import aggregate
from guider_viz.report import write_report
from guider_viz.report.agreement import add_to_report, recording_names, recordings_agreement
from guider_viz.types import Candidate

log = logging.getLogger(__name__)
_POLL_S = (
    0.25  # how often a tab reads the store's change counter (one small SELECT): other writers' labels show within it
)
NONE = "(none)"
LABELLED_POINT = "(labelled point)"
FOLLOW = "under the playhead"
LABEL_ACTIONS = ("trigger here", "first grasp here", "undo", "clear")
STEP_ACTIONS = ("add step here", "delete step")
SOURCES = {"store": "label store", "ground_truth": "ground truth, not edited", "none": "no labels yet"}


def _s(ns: int | None) -> str:
    return "–" if ns is None else f"{ns / 1e9:.2f} s"


def metrics_markdown(evaluation: StepEvaluation | None, view: StepView) -> str:
    """The metrics panel of one step for one estimator."""
    if view.replay is None:
        return f"**cannot compute this step:** {view.failure}" if view.failure else "*computing perception and belief…*"
    lines = [
        f"**F_static** {view.replay.runtime_s:.3f} s · {len(view.replay.candidates)} candidates"
        + (f" · {view.replay.reason}" if view.replay.reason else "")
    ]
    if evaluation is None:
        return "\n\n".join(lines)
    m = evaluation.metrics
    if m.missing:
        lines.append("**unlabelled:** missing " + ", ".join(label.value.replace("_", " ") for label in m.missing))
    within = {None: "–", True: "yes", False: "**no**"}[m.target_within]
    stability = "–" if m.stability is None else f"{100 * m.stability:.1f} %"
    lines.append(
        f"target within: {within} · TCP: {_s(m.tcp_ns)} · RTCP: {_s(m.rtcp_ns)} · stability: {stability} · "
        f"human time: {_s(m.human_time_ns)}"
    )
    return "\n\n".join(lines)


def stale_markdown(old: str) -> str:
    """The metrics of before a change, greyed (quoted) under a recomputing note, so nobody reads them as new."""
    quoted = "\n>\n".join(f"> *{line}*" for line in old.split("\n\n") if line)
    return "**recomputing perception and belief…** (below: before the change)\n\n" + quoted


def step_list_markdown(trial: TrialState | AnnotatorTrial, current: int | None) -> str:
    """A table of the trial's steps: labelled times (seconds since the start), target, and where labels come from."""
    labels = trial.labels()
    by_index = {s.index: s for s in labels.steps} if labels else {}
    start = trial.session.recording.start_ns
    at = lambda t: "–" if t is None else f"{(t - start) / 1e9:.2f} s"  # noqa: E731
    rows = ["| | step | trigger | first grasp | target |", "|---|---|---|---|---|"]
    for w in trial.windows():
        s = by_index.get(w.index)
        name = f"{w.index + 1}" + (f" {s.name}" if s and s.name else "")
        target = "–"
        if s is not None and s.target is not None:
            t = s.target
            target = t.object_name or (f"#{t.candidate_id}" if t.candidate_id is not None else "point")
        rows.append(
            f"| {'▶' if w.index == current else ''} | {name} | {at(s.trigger_ns if s else None)} | "
            f"{at(s.first_grasp_ns if s else None)} | {target} |"
        )
    scenario = labels.scenario if labels and labels.scenario else "?"
    return (
        f"**{scenario}** · trial {labels.trial if labels and labels.trial else '?'} · labels: {SOURCES[trial.source()]}"
        "\n\n" + "\n".join(rows)
    )


class StepPanel:
    """GUI and 3D layer of the step chosen (by default: under the playhead), for one tab."""

    def __init__(
        self,
        client: viser.ClientHandle,
        trial: TrialState | AnnotatorTrial,
        actor: str,
        now: Callable[[], int],
        seek: Callable[[int], None],
        project: Callable[[np.ndarray | None, int | None], None],
        export_folder: Callable[[], tuple[list[Path], Path]],
        cloud_points: Callable[[], np.ndarray],
    ) -> None:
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
        self._drawn_once = False  # a trial without steps is drawn once too (its index stays None)
        self._drawn: tuple | None = None  # (replay, overlay settings) the 3D layer and image show
        self._metrics_of: dict[int, str] = {}  # the last metrics shown per step, greyed while it is recomputed
        self._token = trial.store.change_token()
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self.redrawn: list[Callable[[], None]] = []  # called after each full redraw (labels or a replay changed)
        self.layer = CandidateLayer(client, self._pick)
        gui = client.gui
        self.folder = gui.add_folder("Step")
        with self.folder:
            self.message = gui.add_markdown("*ready*")  # the status line: every confirmation and refusal
            self.steps = gui.add_markdown("")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.step_choice = gui.add_dropdown("step", (FOLLOW,), initial_value=FOLLOW)
            self.estimator = gui.add_dropdown(
                "estimator", trial.config.estimators, initial_value=trial.config.estimators[0]
            )
            self.label_buttons = gui.add_button_group("label", LABEL_ACTIONS)
            self.suggested = SuggestedLabels(
                gui, trial, actor, lambda text: setattr(self.message, "content", text), lambda: self.refresh(force=True)
            )
            self.step_buttons = gui.add_button_group("steps", STEP_ACTIONS)
            self.target = gui.add_dropdown("true target", (NONE,), initial_value=NONE)
            self.pick_point = gui.add_checkbox("pick target point in 3D", initial_value=False)
            self.metrics = gui.add_markdown("")
            self.summary = gui.add_markdown("")
            self.overlay = gui.add_dropdown(
                "overlay", tuple(o.value for o in Overlay), initial_value=Overlay.GRASP.value
            )
            self.on_cloud = gui.add_checkbox("overlay on point cloud", initial_value=False)
            self.image = gui.add_image(np.zeros((48, 64, 3), np.uint8), label="trigger frame")
            self.every_belief = gui.add_checkbox("p_k(t) of every estimator", initial_value=False)
            self.plot = BeliefPlot(gui, self.folder)
            shared = trial.shared if isinstance(trial, AnnotatorTrial) else trial  # one per-frame cache per recording
            self.per_frame = PerFrameView(client, shared, lambda: (self._now(), self._index))
            exports = gui.add_button_group("report", ("export trial", "export folder"))
            self.annotators = gui.add_markdown("")  # last: its rows come and go without moving a widget
        self.label_buttons.on_click(lambda event: self.label(event.target.value))
        self.step_buttons.on_click(lambda event: self._step_action(event.target.value))
        on_user_update(self.step_choice, self._step_chosen)
        on_user_update(self.target, self._target_chosen)
        on_user_update(self.pick_point, self._arm_point_picking)
        on_user_update(self.estimator, lambda: self.refresh(force=True))
        on_user_update(self.every_belief, self._show_every_belief)
        self._other_plots: dict[str, BeliefPlot] = {}  # small multiples: the other estimators' beliefs
        on_user_update(self.overlay, self._draw_overlay)
        on_user_update(self.on_cloud, self._draw_overlay)
        exports.on_click(
            lambda event: threading.Thread(target=self._export, args=(event.target.value,), daemon=True).start()
        )
        trial.on_change(lambda: self.refresh(force=True))
        threading.Thread(target=self._poll, daemon=True).start()
        for window in trial.windows():
            trial.request(window)

    # -- which step -------------------------------------------------------------------------
    def _pinned(self) -> int | None:
        """The step chosen in the "step" dropdown (None: the one under the playhead)."""
        value = chosen(self.step_choice)
        if value is None or value == FOLLOW:
            return None
        index = int(value.split()[1]) - 1
        return index if 0 <= index < len(self.trial.windows()) else None

    def _active(self, t_ns: int) -> int | None:
        pinned = self._pinned()
        return pinned if pinned is not None else self.trial.step_at(t_ns)

    # -- drawing ------------------------------------------------------------------------
    def refresh(self, force: bool = False) -> None:
        """Redraw for the playhead: everything on a new step (or ``force``), else only time-dependent parts.

        A bug while redrawing is logged and shown in the status line; it never stops the panel's threads.
        """
        if self._closed.is_set():
            return
        try:
            self._refresh(force)
        except Exception:
            if self._closed.is_set():
                return  # the tab showed another recording while this redraw ran: its widgets are gone
            log.exception("redrawing the step panel of %s failed", self.trial.session.name)
            self.message.content = "**internal error while redrawing** (see the server log)"

    def _refresh(self, force: bool) -> None:
        with self._lock:
            t = self._now()
            index = self._active(t)
            waiting = self._view is not None and self._view.replay is None and self._view.failure is None
            if force or not self._drawn_once or index != self._index or waiting:
                self._drawn_once = True
                self._index = index
                self._view = self.trial.step(index) if index is not None else None
                self._redraw()
                for listener in self.redrawn:
                    listener()
            self._at_time(t)
        self.per_frame.follow(t, index)

    def _evaluation(self) -> StepEvaluation | None:
        if self._view is None:
            return None
        wanted = chosen(self.estimator)
        return next((e for e in self._view.evaluations if e.estimator == wanted), None)

    def _colors(self) -> np.ndarray:
        ids = [c.candidate_id for c in self._view.replay.candidates] if self._view and self._view.replay else []
        return candidate_colors(max(ids, default=0) + 1)[ids] if ids else np.zeros((0, 3), np.uint8)

    def _redraw(self) -> None:
        view = self._view
        windows = self.trial.windows()
        self.steps.content = step_list_markdown(self.trial, self._index)
        options = (FOLLOW,) + tuple(f"step {w.index + 1}" for w in windows)
        if self.step_choice.options != options:
            self.step_choice.options = options  # a programmatic update: no callback runs
        pending = self.trial.pending()
        self.progress.animated = pending > 0
        set_value(self.progress, 100.0 * (1 - pending / max(len(windows), 1)))
        self.metrics.content = self._metrics_text(view)
        self.summary.content = self._trial_summary()
        self.suggested.show(self._index, view)
        self.annotators.content = annotators_markdown(
            self.trial.store.annotations(self.trial.fingerprint),
            self._index,
            self.trial.session.recording.start_ns,
            getattr(self.trial, "annotator", DEFAULT_ANNOTATOR),
        )
        send_now(self.client)  # these texts reach the page now; the 3D layer's updates below wait for a frame there
        if view is None or view.replay is None:
            self.layer.clear()
            self._drawn = None
            for plot in (self.plot, *self._other_plots.values()):
                plot.show(None, 0, np.zeros((0, 3)), [])
            self._draw_targets((NONE,), NONE)
            return
        candidates = view.replay.candidates
        colors = self._colors()
        if self._drawn is None or self._drawn[0] is not view.replay:
            self.layer.show(candidates, colors)
        chosen_target = view.labels.target if view.labels else None
        options = (NONE,) + tuple(f"#{c.candidate_id} (object {c.object_id})" for c in candidates)
        matching = next(
            (
                o
                for o, c in zip(options[1:], candidates)
                if chosen_target and chosen_target.candidate_id == c.candidate_id
            ),
            None,
        )
        if chosen_target is not None and matching is None:
            options += (LABELLED_POINT,)  # a target labelled as a point (e.g. ground truth), on no listed candidate id
        self._draw_targets(options, matching or (LABELLED_POINT if chosen_target is not None else NONE))
        names = [f"#{c.candidate_id}" for c in candidates]
        for plot, evaluation in [(self.plot, self._evaluation())] + [
            (plot, next((e for e in view.evaluations if e.estimator == name), None))
            for name, plot in self._other_plots.items()
        ]:
            plot.show(
                evaluation.trace if evaluation else None,
                view.replay.start_ns,
                colors,
                names,
                self._markers(view, evaluation),
            )
        if self._drawn is None or self._drawn[0] is not view.replay:
            self._draw_overlay()

    @staticmethod
    def _markers(view: StepView, evaluation: StepEvaluation | None) -> dict[str, int | None]:
        """The events drawn on a belief plot: trigger t0, evolving start t_s, TCP, first grasp t_g."""
        assert view.replay is not None
        tcp = evaluation.metrics.tcp_ns if evaluation is not None else None
        return {
            "t0": view.window.trigger_ns,
            "t_s": view.replay.start_ns,
            "TCP": None if tcp is None else view.replay.start_ns + tcp,
            "t_g": view.labels.first_grasp_ns if view.labels is not None else None,
        }

    def _show_every_belief(self) -> None:
        """Small multiples below the plot: one p_k(t) per other estimator (on), or none (off)."""
        with self._lock:
            for plot in self._other_plots.values():
                plot.remove()
            self._other_plots = {}
            if self.every_belief.value is True:
                others = [e for e in self.trial.config.estimators if e != chosen(self.estimator)]
                with self.folder:
                    for k, name in enumerate(others, 1):
                        self._other_plots[name] = BeliefPlot(
                            self.client.gui,
                            self.folder,
                            f"p_k(t) · {name}",
                            order=self.plot.order + k / (len(others) + 1),
                        )
        self.refresh(force=True)

    def time_in_plot(self, title: str, fraction: float) -> int | None:
        """The time at ``fraction`` across the belief plot titled ``title``, or None (no such plot, no belief)."""
        plot = next((p for p in (self.plot, *self._other_plots.values()) if p.title == title), None)
        return None if plot is None else plot.time_at(fraction)

    def choose_target(self, rank: int) -> None:
        """Label the ``rank``-th (1-based) candidate of the "true target" list as the step's true target."""
        view = self._view
        candidates = view.replay.candidates if view is not None and view.replay is not None else ()
        if not 1 <= rank <= len(candidates):
            self.message.content = (
                f"**target {rank} refused:** this step has {len(candidates)} candidates"
                if view is not None and view.replay is not None
                else f"**target {rank} refused:** the step's candidates are not computed yet"
            )
            return
        self._pick(candidates[rank - 1])

    def _draw_targets(self, options: tuple[str, ...], value: str) -> None:
        """The "true target" dropdown; both assignments are programmatic, so they never edit the label."""
        if self.target.options != options:
            self.target.options = options
        set_value(self.target, value)

    def _metrics_text(self, view: StepView | None) -> str:
        if view is None:
            unavailable = self.trial.session.perception_unavailable
            return "no steps: add a step at the playhead" + (
                f"\n\n**perception unavailable:** {unavailable}" if unavailable is not None else ""
            )
        if view.replay is None and view.failure is None and view.window.index in self._metrics_of:
            return stale_markdown(self._metrics_of[view.window.index])
        text = metrics_markdown(self._evaluation(), view)
        if view.replay is not None:
            self._metrics_of[view.window.index] = text
        return text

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
        overlay = chosen(self.overlay)
        if view is None or view.replay is None or overlay is None:
            self._project(None, None)
            return
        frame = self.trial.session.recording.rgbd_at(view.replay.frame_ns)
        colored = overlay_colors(frame.color.rgb, view.replay.maps, Overlay(overlay))
        self.image.image = colored[::2, ::2]
        on_cloud = self.on_cloud.value is True
        self._project(colored if on_cloud else None, view.replay.frame_ns if on_cloud else None)
        self._drawn = (view.replay, overlay, on_cloud)

    def _trial_summary(self) -> str:
        """Aggregates over the trial's computed steps for the chosen estimator (scores are cached per step)."""
        metrics = []
        wanted = chosen(self.estimator)
        if wanted is None:
            return ""
        for window in self.trial.windows():
            view = self.trial.step(window.index)
            metrics += [e.metrics for e in (view.evaluations if view else ()) if e.estimator == wanted]
        if not metrics:
            return ""
        a = aggregate(metrics, None, wanted)
        tcp = "–" if a.tcp_ns.mean is None else f"{a.tcp_ns.mean / 1e9:.2f} s"
        stability = "–" if a.stability.mean is None else f"{100 * a.stability.mean:.1f} %"
        return (
            f"**trial ({a.steps} steps, {a.scored} scored):** within {a.target_within}/{a.steps} · mean TCP {tcp} · "
            f"mean stability {stability} · 100 % stable {a.full_stability} · TCP ≤ 8 s {a.tcp_within}"
        )

    # -- labelling ------------------------------------------------------------------------
    def _since_start(self, t_ns: int) -> str:
        return f"{(t_ns - self.trial.session.recording.start_ns) / 1e9:.2f} s"

    def label(self, action: str) -> None:
        """Do one of :data:`LABEL_ACTIONS` for the active step at the playhead."""
        index, t = self._index, self._now()
        if action not in LABEL_ACTIONS:
            self.message.content = f"**unknown action {action!r}**"
            return
        if index is None:
            self.message.content = f"**{action}:** there are no steps yet; add a step at the playhead first"
            return
        step = f"step {index + 1}"
        try:
            if action == "trigger here":
                self.trial.set_step(index, {"trigger": t}, self.actor)
                self.message.content = f"{step}: trigger saved at {self._since_start(t)}"
                if index in self._metrics_of:  # greyed with the confirmation, before the redraw finds the step pending
                    self.metrics.content = stale_markdown(self._metrics_of[index])
            elif action == "first grasp here":
                self.trial.set_step(index, {"first_grasp": t}, self.actor)
                self.message.content = f"{step}: first grasp saved at {self._since_start(t)}"
            elif action == "undo":
                done = self.trial.undo(index, self.actor)
                self.message.content = f"{step}: " + ("change undone" if done else "nothing to undo")
            else:
                self.trial.set_step(index, dict.fromkeys(FIELDS), self.actor)
                self.message.content = f"{step}: labels cleared"
        except GuiderVizError as exc:
            self.message.content = f"**{action} refused:** {exc}"
        self._edited()

    def _step_action(self, action: str) -> None:
        t = self._now()
        try:
            if action == "add step here":
                step = self.trial.add_step(t, self.actor)
                set_value(self.step_choice, FOLLOW)
                self.message.content = f"step {step.index + 1} added, triggered at {self._since_start(t)}"
            elif action == "delete step" and self._index is not None:
                index = self._index
                self.trial.delete_step(index, self.actor)
                set_value(self.step_choice, FOLLOW)
                self.message.content = f"step {index + 1} deleted (the audit trail keeps its labels)"
            else:
                self.message.content = f"**{action}:** no step to act on"
        except GuiderVizError as exc:
            self.message.content = f"**{action} refused:** {exc}"
        self._edited()

    def _step_chosen(self) -> None:
        pinned = self._pinned()
        if pinned is None and chosen(self.step_choice) != FOLLOW:
            self.message.content = f"**no such step:** {self.step_choice.value!r}"
            return
        if pinned is not None:
            self.message.content = f"step {pinned + 1} chosen: labels go to it wherever the playhead is"
            self._seek(self.trial.windows()[pinned].trigger_ns)
        else:
            self.message.content = "labels go to the step under the playhead"
            self.refresh(force=True)

    def _object_name(self, candidate: Candidate) -> str | None:
        """The labelled target's object name, kept when the candidate chosen is that same object."""
        view = self._view
        if view is None or view.labels is None or view.replay is None:
            return None
        old = view.labels.target
        if old is None or old.object_name is None:
            return None
        same = resolve_target(view.replay.candidates, old, self.trial.config.target_radius_m) == candidate.object_id
        return old.object_name if same else None

    def _pick(self, candidate: Candidate) -> None:
        if self._index is None:
            return
        try:
            name = self._object_name(candidate)
            self.trial.set_target(self._index, candidate.anchor_base, candidate.candidate_id, name, self.actor)
            self.message.content = f"step {self._index + 1}: true target #{candidate.candidate_id}" + (
                f" ({name})" if name else ""
            )
        except GuiderVizError as exc:
            self.message.content = f"**target refused:** {exc}"
        self._edited()

    def _arm_point_picking(self) -> None:
        scene = self.client.scene
        if self.pick_point.value is not True:
            scene.remove_click_callback()
            self.message.content = "point picking cancelled"
            return

        @scene.on_click()
        def _clicked(event: viser.SceneClickEvent) -> None:
            if self._index is None:
                return
            try:
                origin, direction = np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float)
            except (TypeError, ValueError):
                origin = direction = np.full(3, np.nan)
            if origin.shape != (3,) or direction.shape != (3,) or not np.isfinite([*origin, *direction]).all():
                self.message.content = "**target refused:** the click's ray is not 3 finite numbers"
                return
            point = nearest_to_ray(self._cloud_points(), origin, direction, 0.02)
            if point is None:
                self.message.content = "no point of the cloud under the click"
                return
            try:
                self.trial.set_target(self._index, point, None, None, self.actor)
                self.message.content = f"step {self._index + 1}: true target at point {np.round(point, 3).tolist()}"
            except GuiderVizError as exc:
                self.message.content = f"**target refused:** {exc}"
            set_value(self.pick_point, False)
            scene.remove_click_callback()
            self._edited()

        self.message.content = "click a point of the cloud to make it the true target (untick to cancel)"

    def _target_chosen(self) -> None:
        view = self._view
        if view is None or view.replay is None or self._index is None:
            return
        value = chosen(self.target)
        if value is None:
            self.message.content = f"**no such target:** {self.target.value!r}"
            return
        current = view.labels.target if view.labels else None
        if value == LABELLED_POINT:
            return
        if value == NONE:
            if current is not None:
                try:
                    self.trial.set_step(self._index, {"target": None}, self.actor)
                    self.message.content = f"step {self._index + 1}: true target cleared"
                except GuiderVizError as exc:
                    self.message.content = f"**target refused:** {exc}"
                self._edited()
            return
        candidate_id = int(value.split()[0][1:])
        if current is None or candidate_id != current.candidate_id:
            self._pick(next(c for c in view.replay.candidates if c.candidate_id == candidate_id))

    def _edited(self) -> None:
        """After an edit: its confirmation (the status line) goes to the browser first, then the panel redraws.

        The store change this tab made counts as seen, so the poll does not redraw the panel a second time.
        """
        send_now(self.client)
        self._token = self.trial.store.change_token()
        self.refresh(force=True)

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
                paths, out = (
                    [self.trial.session.path],
                    self.trial.session.path.parent / "reports" / self.trial.session.name,
                )
            else:
                paths, out = self._export_folder()
            evaluations = evaluate(paths, self.trial.config, self.trial.store.path, self.trial.cache)
            report = write_report(evaluations, out)
            agreement = recordings_agreement(self.trial.store.path, paths)  # the annotators', beside the metrics
            if agreement is not None:
                add_to_report(out, agreement, recording_names(paths))
            self.message.content = f"report written: `{report}`"
        except GuiderVizError as exc:
            self.message.content = f"**{which} failed:** {exc}"

    def close(self) -> None:
        self._closed.set()
        self.per_frame.close()
