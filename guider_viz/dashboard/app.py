"""The dashboard server: one viser server over a set of recordings, one view per browser tab.

Sessions (recordings) are shared by all tabs; each tab has its own recording
choice, playhead and camera. A recording that cannot be opened is listed with
its error and never takes the server down.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from guider_viz.annotations import LabelStore
from guider_viz.annotations.location import default_db_path
from guider_viz.annotations.store import DEFAULT_ANNOTATOR, annotator_name
from guider_viz.cache import ResultCache
from guider_viz.dashboard.keyboard import KeyChannel, TabKeys, tab_marker
from guider_viz.dashboard.robot_meshes import prepare as prepare_robot
from guider_viz.dashboard.scene import SceneOptions, SceneView
from guider_viz.dashboard.served import GuardedApp
from guider_viz.dashboard.step_panel import StepPanel
from guider_viz.dashboard.timeline import Timeline
from guider_viz.dashboard.trial import AnnotatorTrial, TrialState
from guider_viz.dashboard.widgets import chosen, on_user_update, send_now, set_value
from guider_viz.errors import ConfigError, GuiderVizError, LabelError
from guider_viz.evaluation import EvaluationConfig
from guider_viz.intent import ESTIMATOR_NAMES
from guider_viz.session import Session
from guider_viz.web.security import is_loopback
from guider_viz.workspace import Workspace

log = logging.getLogger(__name__)
_WARM_POLL_S = 0.2


def check_loopback(host: str) -> None:
    """The dashboard only listens on loopback addresses (its guard admits loopback names, a public name, a token)."""
    if not is_loopback(host):
        raise ConfigError(
            f"the 3D dashboard listens on loopback only (asked for {host}); to reach it from another machine, "
            "forward the port over SSH (ssh -L 8080:127.0.0.1:8080 HOST)"
        )


@dataclass(frozen=True)
class DashboardOptions:
    """Server-wide settings of the dashboard."""

    host: str = "127.0.0.1"
    port: int = 8080
    scene: SceneOptions = SceneOptions()
    evaluation: EvaluationConfig = field(default_factory=lambda: EvaluationConfig(estimators=ESTIMATOR_NAMES))
    db_path: Path | None = None  # label store (default: labels.sqlite beside the recordings)
    cache_dir: Path | None = None  # replay cache (None: no cache)
    token: str | None = None  # access token every page and WebSocket must carry (None: loopback checks only)
    public_name: str | None = None  # one more accepted Host name, e.g. behind a reverse proxy


def workspace_options(workspace: Workspace, host: str, port: int, token: str | None = None) -> DashboardOptions:
    """Options that show ``workspace``: its settings, label store and replay cache."""
    cache = workspace.cache
    return DashboardOptions(
        host=host,
        port=port,
        evaluation=workspace.config,
        db_path=workspace.db_path,
        cache_dir=cache.root if cache.enabled else None,
        token=token,
    )


def dashboard_options(
    paths: list[Path], host: str, port: int, config_path: Path | None, db_path: Path | None, cache_dir: Path | None
) -> DashboardOptions:
    """Options for ``paths``: the config file given, else the guider-viz.toml beside the recordings."""
    workspace = Workspace.open(
        paths, config_path, db_path, cache_dir, use_cache=cache_dir is not None, estimators=ESTIMATOR_NAMES
    )
    return workspace_options(workspace, host, port)


class TrialPool:
    """Opens each recording once, for every tab; remembers failures as messages.

    :meth:`warm` opens them all in the background (and starts the first one's replays), so the first tab and
    a switch of recording find them ready; a tab asking for one being opened waits for that one only.
    """

    def __init__(self, paths: list[Path], store: LabelStore, options: DashboardOptions) -> None:
        self.paths = list(paths)
        self.store = store
        self._options = options
        self._cache = ResultCache(options.cache_dir or Path(), enabled=options.cache_dir is not None)
        self._trials: dict[Path, TrialState] = {}
        self._errors: dict[Path, str] = {}
        self._opening = {path: threading.Lock() for path in self.paths}
        self._lock = threading.Lock()  # guards the dictionaries, never held while a recording opens
        self._closed = False

    def get(self, path: Path) -> TrialState | str:
        """The trial of ``path``, or the error message that opening it gave."""
        with self._lock:
            opening = self._opening.setdefault(path, threading.Lock())
        with opening:
            with self._lock:
                if self._closed:
                    return "the dashboard is stopping"
                if path in self._trials or path in self._errors:
                    return self._trials.get(path) or self._errors[path]
            try:
                session = Session(path, self._options.evaluation.recording)
                session.tcp  # noqa: B018 - fail now, not inside a scene update
                trial: TrialState | str = TrialState(session, self.store, self._options.evaluation, self._cache)
            except GuiderVizError as exc:
                trial = str(exc)
            with self._lock:
                if isinstance(trial, str):
                    self._errors[path] = trial
                elif self._closed:
                    trial.close()
                    trial.session.close()
                    return "the dashboard is stopping"
                else:
                    self._trials[path] = trial
            return trial

    def warm(self) -> None:
        """Open every recording (and export its robot's meshes) and compute their steps, the first one's first, then
        one recording at a time (run it in a background thread), so switching to any recording finds them ready."""
        try:
            self._warm()
        except LabelError:
            if not self._closed:  # a store closed by a stopping dashboard ends the warming; anything else is a fault
                raise

    def _warm(self) -> None:
        trials = []
        for k, path in enumerate(self.paths):
            trial = self.get(path)
            if self._closed:
                return
            if not isinstance(trial, str):
                trials.append(trial)
                if k == 0:
                    for window in trial.windows():
                        trial.request(window)
                self._prepare_robot(trial.session)
        for trial in trials:
            for window in trial.windows():
                trial.request(window)
            while trial.pending() and not self._closed:  # one recording's replays at a time: the CPU stays for the tabs
                time.sleep(_WARM_POLL_S)

    @staticmethod
    def _prepare_robot(session: Session) -> None:
        """The robot's meshes as the 3D view sends them (a robot that cannot be loaded is reported by the tab)."""
        if session.recording.profile.topic("joint_states") is None:
            return
        try:
            prepare_robot(session.robot_with_meshes.urdf)
        except GuiderVizError:
            pass

    def close(self) -> None:
        with self._lock:
            self._closed = True
            trials = list(self._trials.values())
        for trial in trials:
            trial.close()
            trial.session.close()


class TabView:
    """What one browser tab shows: a recording picker, then that recording's scene, timeline and step panel."""

    def __init__(
        self,
        client: viser.ClientHandle,
        pool: TrialPool,
        options: DashboardOptions,
        keys: KeyChannel | None = None,
        annotator: str | None = None,
    ) -> None:
        """``keys``: the channel that brings this tab's keys, plot clicks and deep link (see dashboard.keyboard);
        ``annotator``: the one the browser chose before (its cookie), else the default one."""
        self.client = client
        self.pool = pool
        self.options = options
        self._scene: SceneView | None = None
        self._timeline: Timeline | None = None
        self._panel: StepPanel | None = None
        self._keys = keys
        self.tab_id: str | None = None
        marker = None
        if keys is not None:
            self.tab_id, marker = keys.register(TabKeys(lambda: self._timeline, lambda: self._panel, self.open_link))
        names = [p.name for p in pool.paths]
        self.picker = client.gui.add_dropdown("recording", names, initial_value=names[0])
        self.annotator = annotator or DEFAULT_ANNOTATOR  # whose labels this tab shows and writes
        self.annotator_field = client.gui.add_text(
            "annotator", initial_value=self.annotator, hint="your name, kept for this browser: the labels are yours"
        )
        self.status = client.gui.add_markdown("")
        on_user_update(self.picker, self._picked)
        on_user_update(self.annotator_field, self._annotator_chosen)
        self.show(pool.paths[0])
        self._marker = None
        if marker is not None:  # only now: the page's script sends a deep link once it sees the tab's id
            self._marker = client.gui.add_html(marker)

    def _picked(self) -> None:
        name = chosen(self.picker)
        if name is None:
            self.status.content = f"**no such recording:** {self.picker.value!r}"
            return
        self.show(self.pool.paths[[p.name for p in self.pool.paths].index(name)])

    def open_link(self, name: str, step: int | None) -> str:
        """Show recording ``name`` at the trigger of 1-based ``step`` (a deep link); returns what was done."""
        names = [p.name for p in self.pool.paths]
        if name not in names:
            self.status.content = f"**the link names no recording of this dashboard:** {name!r}"
            return "no such recording"
        path = self.pool.paths[names.index(name)]
        set_value(self.picker, name)  # a programmatic update: no callback runs
        panel, timeline = self._panel, self._timeline
        if panel is not None and timeline is not None and panel.trial.session.path == path:
            windows = panel.trial.windows()
            if step is not None and step <= len(windows):
                timeline.seek(windows[step - 1].trigger_ns)
        else:
            self.show(path, None if step is None else step - 1)
        if step is not None and self._panel is not None and step > len(self._panel.trial.windows()):
            self.status.content += f" · **the link's step {step} does not exist**"
        return "ok"

    def _annotator_chosen(self) -> None:
        """Show and write the labels of the annotator named in the field (the recording shown again)."""
        try:
            name = annotator_name(self.annotator_field.value)
        except LabelError as exc:
            self.status.content = f"**{exc}**"
            return
        if self._marker is not None and self.tab_id is not None:  # the page keeps the name in its cookie
            self._marker.content = tab_marker(self.tab_id, name)
        if name != self.annotator:
            self.annotator = name
            self.show(self._panel.trial.session.path if self._panel is not None else self.pool.paths[0])

    def _teardown(self, connected: bool = True) -> None:
        for part in (self._timeline, self._panel):
            if part is not None:
                part.close()
                if connected:
                    part.folder.remove()
        self._scene = self._timeline = self._panel = None
        if connected:
            self.client.scene.reset()

    def show(self, path: Path, step: int | None = None) -> None:
        """Replace the view with recording ``path`` (or its error), at the trigger of ``step`` if given."""
        self._teardown()
        opened = self.pool.get(path)
        if isinstance(opened, str):
            self.status.content = f"**Cannot open {path.name}:** {opened}"
            return
        trial = AnnotatorTrial(opened, self.annotator)
        rec = trial.session.recording
        self.status.content = f"**{trial.session.name}** · {rec.duration_s:.1f} s · labels of {self.annotator}"
        try:
            frame_times_ns = rec.color.times_ns if rec.profile.topic("color") else trial.session.tcp.times_ns
            timeline = self._timeline = Timeline(
                self.client,
                rec.start_ns,
                rec.end_ns,
                frame_times_ns,
                lambda: self.events(trial) + self._suggested_events(),
                self._moved,
            )
            self._panel = StepPanel(
                self.client,
                trial,
                f"dashboard:{self.client.client_id}",
                lambda: timeline.t_ns,
                timeline.seek,
                self._project,
                lambda: (self.pool.paths, self._folder_report()),
                lambda: self._scene.points if self._scene else np.zeros((0, 3)),
            )
            self._panel.redrawn.append(self._timeline.refresh_marks)  # the slider's event marks follow the labels
            send_now(self.client)  # the panel first: the browser shows it without waiting for a 3D frame
            self._scene = SceneView(self.client, trial.session, self.options.scene)
            windows = trial.windows()
            self._timeline.seek(
                windows[step].trigger_ns if step is not None and 0 <= step < len(windows) else rec.start_ns
            )
        except GuiderVizError as exc:
            self.status.content = f"**Cannot show {path.name}:** {exc}"
        except Exception:  # a bug must not take the tab (or the server) down; it is logged in full
            log.exception("showing %s failed", path)
            self.status.content = f"**Cannot show {path.name}:** internal error (see the server log)"

    def _suggested_events(self) -> list[tuple[int, str]]:
        """The active step's suggested labels, as events [ and ] stop at too."""
        panel = self._panel
        return [] if panel is None else panel.suggested.events()

    def _folder_report(self) -> Path:
        return self.pool.paths[0].parent / "reports" / "all"

    def _moved(self, t_ns: int) -> None:
        if self._scene is not None:
            self._scene.update(t_ns)
        if self._panel is not None:
            self._panel.refresh()

    def _project(self, colors, frame_ns) -> None:
        if self._scene is not None and self._timeline is not None:
            self._scene.project(colors, frame_ns, self._timeline.t_ns)

    @staticmethod
    def events(trial: TrialState | AnnotatorTrial) -> list[tuple[int, str]]:
        """Times the event buttons jump between: triggers, evolving starts, TCPs and first grasps."""
        events = []
        for window in trial.windows():
            events.append((window.trigger_ns, "trigger"))
            view = trial.step(window.index)
            if view is None:
                continue
            if view.replay is not None:
                events.append((view.replay.start_ns, "evolving start"))
                for e in view.evaluations[:1]:
                    if e.metrics.tcp_ns is not None:
                        events.append((view.replay.start_ns + e.metrics.tcp_ns, "TCP"))
            if view.labels is not None and view.labels.first_grasp_ns is not None:
                events.append((view.labels.first_grasp_ns, "first grasp"))
        return events

    def close(self) -> None:
        """Stop this tab's threads (its browser has gone: nothing is sent to it)."""
        self._teardown(connected=False)
        if self._keys is not None and self.tab_id is not None:
            self._keys.unregister(self.tab_id)


class Dashboard(GuardedApp[TabView]):
    """A running viser server over ``paths``; ``stop()`` shuts it down."""

    def __init__(self, paths: list[Path], options: DashboardOptions = DashboardOptions()) -> None:
        if not paths:
            raise ConfigError("no recordings to show")
        check_loopback(options.host)
        self.options = options
        db = options.db_path or default_db_path(paths)
        self.store = LabelStore(db)
        self.pool = TrialPool(paths, self.store, options)
        self.keys = KeyChannel()
        super().__init__(options.host, options.port, options.token, options.public_name, self.keys)
        threading.Thread(target=self.pool.warm, name="open-recordings", daemon=True).start()

    def open_tab(self, client: viser.ClientHandle) -> TabView:
        return TabView(client, self.pool, self.options, self.keys, self.annotator_of(client))

    def release(self) -> None:
        self.pool.close()
        self.store.close()
