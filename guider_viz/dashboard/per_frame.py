"""Perception on every frame of a step (beyond the paper), in the step panel of one tab.

GUIDER runs F_static once, at the trigger. With "F_static on every frame" ticked, a background
worker of the tab runs it on every colour frame of the step under the playhead (from the frame the
trigger used to the step's end), as the replay does at the trigger: the frame's camera pose and
joint state, the scenario's pipeline. It never runs on the GUI thread. Frames are taken coarse to
fine (every 16th first, then the ones between, ...), the frame under the playhead first whenever
it is not done, so the plot fills in over the whole approach at once. Results are cached per frame
and shared by every tab on the recording (:class:`FrameCache`, without masks and with at most
:data:`MAX_POINTS` points per candidate).

It shows how the candidate set and the prior change over the approach: a plot of the candidate
count and of the labelled target's prior (its object's candidates summed; 0 when no candidate is
the target) over seconds since the trigger, and the candidates of the frame under the playhead in
3D (points in their object's colour, a sphere at each grasp centre sized by its prior).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np
import viser
import viser.uplot as uplot

from guider_viz.annotations import Target
from guider_viz.dashboard.overlays import candidate_colors
from guider_viz.dashboard.trial import TrialState
from guider_viz.dashboard.widgets import on_user_update
from guider_viz.errors import GuiderVizError
from guider_viz.evaluation import recording_scenario, resolve_target, scenario_pipeline
from guider_viz.perception.pipeline import Pipeline
from guider_viz.replay import StepWindow, frame_at_or_before, perceive_at
from guider_viz.types import Candidate

log = logging.getLogger(__name__)

#: Points kept per cached candidate (drawing and target resolution need no more).
MAX_POINTS = 1500
#: Frames kept per recording in the cache (the oldest computed go first).
MAX_FRAMES = 4000
#: The plot is redrawn at most this often while frames arrive.
PLOT_EVERY_S = 0.5
_SCALES = {"x": uplot.Scale(time=False), "n": uplot.Scale(auto=True), "p": uplot.Scale(auto=False, range=(0.0, 1.0))}
_AXES = (uplot.Axis(), uplot.Axis(scale="n", label="candidates"), uplot.Axis(scale="p", side=1, label="target prior"))
_SERIES = (
    uplot.Series(label="t − t0 (s)"),
    uplot.Series(label="candidates", scale="n", stroke="#1f77b4", width=1.5),
    uplot.Series(label="target prior", scale="p", stroke="#2ca02c", width=1.5),
)


@dataclass(frozen=True)
class FramePerception:
    """F_static on one frame: its candidates (no masks, points subsampled), or why there are none."""

    frame_ns: int
    candidates: tuple[Candidate, ...]
    reason: str | None
    seconds: float


def _light(c: Candidate) -> Candidate:
    step = max(len(c.points_base) // MAX_POINTS, 1)
    return dataclasses.replace(c, mask=np.zeros((0, 0), dtype=bool), points_base=c.points_base[::step].copy())


class FrameCache:
    """Per-frame perception of one recording, shared by its tabs (thread-safe, at most :data:`MAX_FRAMES`)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frames: dict[int, FramePerception] = {}

    def get(self, frame_ns: int) -> FramePerception | None:
        with self._lock:
            return self._frames.get(frame_ns)

    def put(self, result: FramePerception) -> None:
        with self._lock:
            self._frames[result.frame_ns] = result
            while len(self._frames) > MAX_FRAMES:
                self._frames.pop(next(iter(self._frames)))


_caches: weakref.WeakKeyDictionary[TrialState, FrameCache] = weakref.WeakKeyDictionary()
_caches_lock = threading.Lock()


def frame_cache(trial: TrialState) -> FrameCache:
    """The per-frame cache of ``trial``'s recording (one per TrialState, so one per recording and dashboard)."""
    with _caches_lock:
        if trial not in _caches:
            _caches[trial] = FrameCache()
        return _caches[trial]


def coarse_to_fine(count: int) -> list[int]:
    """0..count-1 ordered every 16th first, then every 8th, ... (each index once)."""
    order, seen = [], set()
    stride = 16
    while stride >= 1:
        for i in range(0, count, stride):
            if i not in seen:
                seen.add(i)
                order.append(i)
        stride //= 2
    return order


def step_frames(trial: TrialState, window: StepWindow) -> np.ndarray:
    """Stamps of the colour frames of ``window``: the one the trigger used, then every one before the step's end."""
    times = trial.session.recording.color.times_ns
    first = frame_at_or_before(trial.session, window.trigger_ns)
    last = int(np.searchsorted(times, window.end_ns, side="left"))
    return np.asarray(times[first : max(last, first + 1)], dtype=np.int64)


def target_prior(candidates: tuple[Candidate, ...], target: Target | None, radius_m: float) -> float:
    """The prior of the labelled target's object among ``candidates`` (0: on none of them; NaN: no target labelled)."""
    if target is None:
        return float("nan")
    object_id = resolve_target(candidates, target, radius_m)
    return float(sum(c.probability for c in candidates if c.object_id == object_id)) if object_id is not None else 0.0


class PerFrameView:
    """The checkbox, status line and plot in the step panel, the 3D layer, and the tab's background worker."""

    def __init__(
        self, client: viser.ClientHandle, trial: TrialState, where: Callable[[], tuple[int, int | None]]
    ) -> None:
        """Made inside the step panel's folder's ``with`` block, where its widgets take their place; ``where()`` is
        the playhead and the index of the panel's step (None: no step)."""
        self.client = client
        self.trial = trial
        self._where = where
        self.cache = frame_cache(trial)
        gui = client.gui
        self.enabled = gui.add_checkbox(
            "F_static on every frame",
            initial_value=False,
            hint="beyond the paper: perception on each camera frame of this step, in the background",
        )
        self.status = gui.add_markdown("")
        self.plot = gui.add_uplot(
            (np.zeros(1), np.full(1, np.nan), np.full(1, np.nan)),
            _SERIES,
            title="candidates over the step",
            scales=_SCALES,
            axes=_AXES,
            aspect=2.0,
            visible=False,
        )
        on_user_update(self.enabled, self._toggled)
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._window: StepWindow | None = None
        self._frames = np.zeros(0, dtype=np.int64)
        self._order: list[int] = []
        self._playhead_ns: int | None = None
        self._drawn_frame: int | None = None
        self._nodes: list = []
        self._scene_lock = threading.RLock()  # either thread draws or removes the 3D nodes: one at a time
        self._closed = False
        self._plotted_at = 0.0
        self._pipeline: Pipeline | None = None
        self.worker: threading.Thread | None = None

    # -- GUI thread ---------------------------------------------------------------------------
    def _toggled(self) -> None:
        on = self.enabled.value is True
        unavailable = self.trial.session.perception_unavailable
        if on and unavailable is not None:
            self.status.content = f"**perception unavailable:** {unavailable}"
            return
        self.plot.visible = on
        if on:
            with self._lock:
                if self.worker is None or not self.worker.is_alive():
                    self.worker = threading.Thread(
                        target=self._work, name=f"per-frame-{self.trial.session.name}", daemon=True
                    )
                    self.worker.start()
                self._wake.notify_all()
            self.follow(*self._where())
            self._redraw(force_plot=True)
        else:
            with self._lock:
                self._wake.notify_all()  # the worker sees the box unticked and stops
            self._clear_nodes()
            self.status.content = ""

    def follow(self, t_ns: int, index: int | None) -> None:
        """The playhead is at ``t_ns`` in step ``index``: work on that step, show the frame under the playhead."""
        if self.enabled.value is not True:
            return
        window = self.trial.windows()[index] if index is not None and index < len(self.trial.windows()) else None
        with self._lock:
            moved = window != self._window
            if moved:
                self._window = window
                self._frames = step_frames(self.trial, window) if window is not None else np.zeros(0, dtype=np.int64)
                self._order = coarse_to_fine(len(self._frames))
            self._playhead_ns = t_ns
            self._wake.notify_all()
        if moved:
            self._clear_nodes()
        self._redraw(force_plot=moved)

    # -- either thread ------------------------------------------------------------------------
    def _playhead_frame(self) -> int | None:
        with self._lock:
            frames, t = self._frames, self._playhead_ns
        if not len(frames) or t is None:
            return None
        return int(frames[max(int(np.searchsorted(frames, t, side="right")) - 1, 0)])

    def _redraw(self, force_plot: bool) -> None:
        """Status, plot (throttled unless ``force_plot``) and the 3D candidates of the frame under the playhead."""
        if self._closed or self.enabled.value is not True:
            return
        with self._lock:
            frames, window = self._frames, self._window
        if window is None:
            self.status.content = "*no step here*"
            return
        results = [self.cache.get(int(f)) for f in frames]
        done = [r for r in results if r is not None]
        seconds = np.median([r.seconds for r in done]) if done else None
        self.status.content = (
            f"F_static on every frame: {len(done)}/{len(frames)} frames of step {window.index + 1}"
            + (f" · {seconds:.2f} s per frame" if seconds is not None else " · computing…")
        )
        now = time.monotonic()
        if force_plot or now - self._plotted_at >= PLOT_EVERY_S or len(done) == len(frames):
            self._plotted_at = now
            self._plot(window, done)
        frame = self._playhead_frame()
        result = self.cache.get(frame) if frame is not None else None
        with self._scene_lock:  # two draws at once would each remove the other's nodes and leave a mix
            if result is not None and frame != self._drawn_frame:
                self._draw(result)

    def _plot(self, window: StepWindow, done: list[FramePerception]) -> None:
        if not done:
            self.plot.data = (np.zeros(1), np.full(1, np.nan), np.full(1, np.nan))
            return
        done = sorted(done, key=lambda r: r.frame_ns)
        view = self.trial.step(window.index)
        target = view.labels.target if view is not None and view.labels is not None else None
        radius = self.trial.config.target_radius_m
        x = np.array([(r.frame_ns - window.trigger_ns) / 1e9 for r in done])
        count = np.array([len(r.candidates) for r in done], dtype=float)
        prior = np.array([target_prior(r.candidates, target, radius) for r in done])
        self.plot.data = (x, count, prior)

    def _draw(self, result: FramePerception) -> None:
        """The candidates of ``result`` in 3D, instead of those drawn before (under the scene lock)."""
        self._clear_nodes()
        scene = self.client.scene
        objects = sorted({c.object_id for c in result.candidates})
        colors = candidate_colors(len(objects) + 1)
        for c in result.candidates:
            color = colors[objects.index(c.object_id) + 1]
            if len(c.points_base):
                self._nodes.append(
                    scene.add_point_cloud(
                        f"/per_frame/candidate_{c.candidate_id}/points",
                        c.points_base.astype(np.float32),
                        color,
                        point_size=0.003,
                    )
                )
            self._nodes.append(
                scene.add_icosphere(
                    f"/per_frame/candidate_{c.candidate_id}/centre",
                    radius=0.006 + 0.02 * float(c.probability),
                    color=(int(color[0]), int(color[1]), int(color[2])),
                    position=tuple(c.anchor_base),
                    opacity=0.6,
                )
            )
        self._drawn_frame = result.frame_ns

    def _clear_nodes(self) -> None:
        with self._scene_lock:
            for node in self._nodes:
                node.remove()
            self._nodes = []
            self._drawn_frame = None

    # -- the worker ---------------------------------------------------------------------------
    def _next(self) -> tuple[StepWindow, int] | None:
        """The frame to compute next (the playhead's first), or None when every frame of the step is done."""
        frame = self._playhead_frame()
        with self._lock:
            window, frames, order = self._window, self._frames, self._order
        if window is None:
            return None
        if frame is not None and self.cache.get(frame) is None:
            return window, frame
        todo = next((int(frames[i]) for i in order if self.cache.get(int(frames[i])) is None), None)
        return None if todo is None else (window, todo)

    def _work(self) -> None:
        try:
            pipeline = self._pipeline = self._pipeline or scenario_pipeline(
                self.trial.config, recording_scenario(self.trial.session, self.trial.labels())
            )
            while True:
                with self._lock:
                    if self._closed or self.enabled.value is not True:
                        return
                job = self._next()
                if job is None:
                    with self._lock:
                        if not self._closed and self.enabled.value is True:
                            self._wake.wait(1.0)
                    continue
                window, frame_ns = job
                started = time.perf_counter()
                stamp, result = perceive_at(self.trial.session, frame_ns, pipeline, self.trial.config.mode)
                self.cache.put(
                    FramePerception(
                        stamp, tuple(_light(c) for c in result.candidates), result.reason, time.perf_counter() - started
                    )
                )
                self._redraw(force_plot=False)
        except GuiderVizError as exc:
            self.status.content = f"**F_static on every frame stopped:** {exc}"
        except Exception:  # a bug must not pass silently nor take the tab down
            if not self._closed:
                log.exception("per-frame perception of %s failed", self.trial.session.name)
                self.status.content = "**F_static on every frame stopped:** internal error (see the server log)"

    def close(self) -> None:
        """Stop the worker (after the frame it is on) and drop the 3D layer's nodes from this object."""
        with self._lock:
            self._closed = True
            self._wake.notify_all()
        self._nodes = []
