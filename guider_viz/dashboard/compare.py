"""``guider-viz compare A[:STEP] B[:STEP]``: two steps side by side in lock-step.

Two trials, or one trial under two estimators (``--estimator E1,E2``), or two
settings (two recordings of one scene). One viser app, served through the
guard like the dashboard (loopback only, the same page script): one playhead in
seconds since each step's trigger t0, two scenes in one 3D view (A at +y, B at
-y, each in its own robot base frame; each side's candidates as spheres in its colour,
sized and labelled by their probability at the playhead), the two belief plots with their events,
and a table of both steps' metrics with the differences (TCP, stability). The
keys that move the playhead and clicks in the plots work as in the dashboard;
labels are edited in the dashboard, not here.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from guider_viz.annotations import LabelStore
from guider_viz.annotations.location import default_db_path
from guider_viz.dashboard.app import DashboardOptions, TrialPool, check_loopback
from guider_viz.dashboard.belief_plot import BeliefPlot
from guider_viz.dashboard.compare_candidates import SIDE_COLORS, SideCandidates, probabilities_at
from guider_viz.dashboard.keyboard import KeyChannel, TabKeys
from guider_viz.dashboard.overlays import candidate_colors
from guider_viz.dashboard.scene import SceneView
from guider_viz.dashboard.served import GuardedApp
from guider_viz.dashboard.step_panel import metrics_markdown
from guider_viz.dashboard.timeline import Timeline
from guider_viz.dashboard.trial import StepView, TrialState
from guider_viz.errors import ConfigError
from guider_viz.evaluation import StepEvaluation
from guider_viz.intent import ESTIMATOR_NAMES

log = logging.getLogger(__name__)
NAMES = ("A", "B")
OFFSET_M = 0.9  # each side's base frame this far from the middle, along y


@dataclass(frozen=True)
class Side:
    """One side of the comparison: recording ``path``, its 1-based ``step``, shown under ``estimator``."""

    path: Path
    step: int
    estimator: str


def parse_sides(specs: list[str], estimators: str | None) -> tuple[Side, Side]:
    """Two sides from ``PATH[:STEP]`` specs (step 1 by default) and ``E`` or ``E1,E2`` (default: guider)."""
    if len(specs) != 2:
        raise ConfigError(f"compare takes two steps (A[:STEP] B[:STEP]), got {len(specs)}")
    names = [n.strip() for n in (estimators or "guider").split(",") if n.strip()]
    unknown = [n for n in names if n not in ESTIMATOR_NAMES]
    if unknown or not 1 <= len(names) <= 2:
        raise ConfigError(f"--estimator takes one or two of {', '.join(ESTIMATOR_NAMES)} (got {estimators!r})")
    names = names * (3 - len(names))
    sides = []
    for spec, estimator in zip(specs, names):
        head, colon, tail = spec.rpartition(":")
        path, step = (Path(head), int(tail)) if colon and head and tail.isdigit() else (Path(spec), 1)
        if not path.exists():
            raise ConfigError(f"{path}: no such recording")
        if step < 1:
            raise ConfigError(f"{spec}: steps are numbered from 1")
        sides.append(Side(path, step, estimator))
    return sides[0], sides[1]


def _seconds(ns: int | None) -> str:
    return "–" if ns is None else f"{ns / 1e9:.2f} s"


def difference_markdown(sides: tuple[Side, Side], evaluations: list[StepEvaluation | None]) -> str:
    """The two steps' metrics side by side and B − A (TCP in seconds since t_s, stability in points)."""
    metrics = [e.metrics if e is not None else None for e in evaluations]

    def cell(k: int, what: str) -> str:
        m = metrics[k]
        if m is None:
            return "computing…"
        if what == "tcp":
            return _seconds(m.tcp_ns)
        if what == "stability":
            return "–" if m.stability is None else f"{100 * m.stability:.1f} %"
        if what == "within":
            return {None: "–", True: "yes", False: "no"}[m.target_within]
        return _seconds(m.human_time_ns)

    def diff(what: str) -> str:
        a, b = metrics
        if a is None or b is None:
            return "–"
        if what == "tcp" and a.tcp_ns is not None and b.tcp_ns is not None:
            return f"{(b.tcp_ns - a.tcp_ns) / 1e9:+.2f} s"
        if what == "stability" and a.stability is not None and b.stability is not None:
            return f"{100 * (b.stability - a.stability):+.1f} points"
        if what == "within":
            return "same" if a.target_within == b.target_within else "**differs**"
        return "–"

    head = [f"{n}: {s.path.name} step {s.step} ({s.estimator})" for n, s in zip(NAMES, sides)]
    rows = ["| | " + " | ".join(head) + " | B − A |", "|---|---|---|---|"]
    for what, label in (
        ("tcp", "TCP (since t_s)"),
        ("stability", "stability"),
        ("within", "target within"),
        ("human", "human time"),
    ):
        rows.append(f"| {label} | {cell(0, what)} | {cell(1, what)} | {diff(what)} |")
    return "\n".join(rows)


class CompareTab:
    """One browser tab of the comparison: the lock-step timeline, two scenes, two plots, the differences."""

    def __init__(
        self,
        client: viser.ClientHandle,
        sides: tuple[Side, Side],
        trials: tuple[TrialState, TrialState],
        options: DashboardOptions,
        keys: KeyChannel,
    ) -> None:
        self.client = client
        self.sides = sides
        self.trials = trials
        self._closed = threading.Event()
        self._lock = threading.RLock()
        self.windows = [t.windows()[s.step - 1] for s, t in zip(sides, trials)]
        gui = client.gui
        self.status = gui.add_markdown(
            "**Comparing** "
            + " · ".join(f"{n}: {s.path.name} step {s.step} ({s.estimator})" for n, s in zip(NAMES, sides))
        )
        self.scenes = []
        self.candidates = [SideCandidates(client, f"/{name}", name, color) for name, color in zip(NAMES, SIDE_COLORS)]
        self._traces: list = [None, None]  # each side's belief, once computed
        for k, (name, trial) in enumerate(zip(NAMES, trials)):
            y = OFFSET_M * (1 if k == 0 else -1)
            client.scene.add_frame(f"/{name}", position=(0.0, y, 0.0), show_axes=False)
            client.scene.add_label(
                f"/{name}/title", f"{name}: {trial.session.name} step {sides[k].step}", position=(0.4, 0.0, 0.6)
            )
            self.scenes.append(SceneView(client, trial.session, options.scene, root=f"/{name}"))
        client.camera.position = (2.4, 0.0, 1.6)
        client.camera.look_at = (0.45, 0.0, 0.1)
        length_ns = max(w.end_ns - w.trigger_ns for w in self.windows)
        frames = np.unique(
            np.concatenate(
                [
                    t.session.recording.color.times_ns - w.trigger_ns
                    if t.session.recording.profile.topic("color")
                    else t.session.tcp.times_ns - w.trigger_ns
                    for t, w in zip(trials, self.windows)
                ]
            )
        )
        self.differences = gui.add_markdown(difference_markdown(sides, [None, None]))
        self.message = gui.add_markdown("")
        self.plots: list[BeliefPlot] = []
        self.metrics = []
        for name, side in zip(NAMES, sides):
            folder = gui.add_folder(f"{name}: {side.path.name} · step {side.step} · {side.estimator}")
            with folder:
                self.metrics.append(gui.add_markdown("*computing perception and belief…*"))
                self.plots.append(BeliefPlot(gui, folder, f"p_k(t) · {name}"))
        # The playhead: seconds since the triggers (0 = both t0); the frames are both recordings'.
        self.timeline: Timeline = Timeline(
            client, 0, length_ns, frames[(frames >= 0) & (frames <= length_ns)], self._events, self._moved
        )
        self._keys = keys
        self.tab_id, marker = keys.register(TabKeys(lambda: self.timeline, lambda: self, lambda n, s: self._refuse()))
        gui.add_html(marker)
        for trial, window in zip(trials, self.windows):
            trial.on_change(self.refresh)
            trial.request(window)
        self.refresh()

    def _views(self) -> list[StepView | None]:
        return [t.step(s.step - 1) for s, t in zip(self.sides, self.trials)]

    @staticmethod
    def _evaluation(view: StepView | None, estimator: str) -> StepEvaluation | None:
        return next((e for e in view.evaluations if e.estimator == estimator), None) if view is not None else None

    def _events(self) -> list[tuple[int, str]]:
        """Both steps' events, in ns since their triggers: t0, t_s, TCP and the first grasp."""
        events = [(0, "trigger")]
        for side, view, window in zip(self.sides, self._views(), self.windows):
            if view is None or view.replay is None:
                continue
            events.append((view.replay.start_ns - window.trigger_ns, "evolving start"))
            evaluation = self._evaluation(view, side.estimator)
            if evaluation is not None and evaluation.metrics.tcp_ns is not None:
                events.append((view.replay.start_ns + evaluation.metrics.tcp_ns - window.trigger_ns, "TCP"))
            if view.labels is not None and view.labels.first_grasp_ns is not None:
                events.append((view.labels.first_grasp_ns - window.trigger_ns, "first grasp"))
        return events

    def _moved(self, since_ns: int) -> None:
        """Show both recordings ``since_ns`` after their step's trigger."""
        for k, (scene, plot, trial, window) in enumerate(zip(self.scenes, self.plots, self.trials, self.windows)):
            rec = trial.session.recording
            t = min(max(window.trigger_ns + since_ns, rec.start_ns), rec.end_ns)
            scene.update(t)
            plot.set_cursor(t)
            self.candidates[k].update(probabilities_at(self._traces[k], t))

    def refresh(self) -> None:
        """Redraw plots, metrics and differences from the replays computed so far."""
        if self._closed.is_set():
            return
        try:
            with self._lock:
                evaluations = []
                for k, (side, view, plot, metrics) in enumerate(
                    zip(self.sides, self._views(), self.plots, self.metrics)
                ):
                    evaluation = self._evaluation(view, side.estimator)
                    evaluations.append(evaluation)
                    if view is None:
                        continue
                    metrics.content = metrics_markdown(evaluation, view)
                    if view.replay is None:
                        continue
                    self.candidates[k].show(view.replay.candidates)
                    self._traces[k] = evaluation.trace if evaluation is not None else None
                    ids = [c.candidate_id for c in view.replay.candidates]
                    colors = candidate_colors(max(ids, default=0) + 1)[ids] if ids else np.zeros((0, 3), np.uint8)
                    tcp = evaluation.metrics.tcp_ns if evaluation is not None else None
                    plot.show(
                        evaluation.trace if evaluation else None,
                        view.replay.start_ns,
                        colors,
                        [f"#{i}" for i in ids],
                        {
                            "t0": view.window.trigger_ns,
                            "t_s": view.replay.start_ns,
                            "TCP": None if tcp is None else view.replay.start_ns + tcp,
                            "t_g": view.labels.first_grasp_ns if view.labels is not None else None,
                        },
                    )
                self.differences.content = difference_markdown(self.sides, evaluations)
                self._moved(self.timeline.t_ns)
        except Exception:
            if not self._closed.is_set():
                log.exception("redrawing the comparison failed")
                self.message.content = "**internal error while redrawing** (see the server log)"

    # -- what the keys and the plots ask (see dashboard.keyboard.TabKeys) ---------------------
    def _refuse(self) -> str:
        self.message.content = "labels and links are the dashboard's (guider-viz view); this view compares"
        return "not here"

    def label(self, action: str) -> None:
        self._refuse()

    def choose_target(self, rank: int) -> None:
        self._refuse()

    def time_in_plot(self, title: str, fraction: float) -> int | None:
        """The time since the triggers at ``fraction`` across plot ``title`` (the playhead's clock)."""
        for plot, window in zip(self.plots, self.windows):
            if plot.title == title:
                t = plot.time_at(fraction)
                return None if t is None else t - window.trigger_ns
        return None

    def close(self) -> None:
        self._closed.set()
        self.timeline.close()
        self._keys.unregister(self.tab_id)


class Compare(GuardedApp[CompareTab]):
    """A running comparison of ``sides`` (served on ``options.host:port``); ``stop()`` shuts it down."""

    def __init__(self, sides: tuple[Side, Side], options: DashboardOptions = DashboardOptions()) -> None:
        check_loopback(options.host)
        paths = list(dict.fromkeys(s.path for s in sides))
        estimators = tuple(dict.fromkeys(s.estimator for s in sides))
        options = dataclasses.replace(
            options, evaluation=dataclasses.replace(options.evaluation, estimators=estimators)
        )
        self.store = LabelStore(options.db_path or default_db_path(paths))
        self.pool = TrialPool(paths, self.store, options)
        try:
            trials = []
            for side in sides:
                trial = self.pool.get(side.path)
                if isinstance(trial, str):
                    raise ConfigError(f"{side.path}: {trial}")
                if side.step > len(trial.windows()):
                    raise ConfigError(f"{side.path}: no step {side.step} (it has {len(trial.windows())})")
                trials.append(trial)
        except ConfigError:
            self.pool.close()
            self.store.close()
            raise
        self.sides, self.trials = sides, (trials[0], trials[1])
        self.options = options
        self.keys = KeyChannel()
        super().__init__(options.host, options.port, options.token, options.public_name, self.keys)

    def open_tab(self, client: viser.ClientHandle) -> CompareTab:
        return CompareTab(client, self.sides, self.trials, self.options, self.keys)

    def release(self) -> None:
        self.pool.close()
        self.store.close()
