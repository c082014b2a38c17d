"""The dashboard server: one viser server over a set of recordings, one view per browser tab.

Sessions (recordings) are shared by all tabs; each tab has its own recording
choice, playhead and camera. A recording that cannot be opened is listed with
its error and never takes the server down.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import viser

from guider_viz.config import RecordingConfig
from guider_viz.dashboard.scene import SceneOptions, SceneView
from guider_viz.dashboard.timeline import Timeline
from guider_viz.errors import ConfigError, GuiderVizError
from guider_viz.session import Session

log = logging.getLogger(__name__)


def check_loopback(host: str) -> None:
    """The dashboard has no access control, so it only listens on loopback addresses."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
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
    recording: RecordingConfig = RecordingConfig()


class SessionPool:
    """Opens each recording once, on first use, for every tab; remembers failures as messages."""

    def __init__(self, paths: list[Path], config: RecordingConfig) -> None:
        self.paths = list(paths)
        self._config = config
        self._sessions: dict[Path, Session] = {}
        self._errors: dict[Path, str] = {}
        self._lock = threading.Lock()

    def get(self, path: Path) -> Session | str:
        """The session of ``path``, or the error message that opening it gave."""
        with self._lock:
            if path in self._sessions:
                return self._sessions[path]
            if path in self._errors:
                return self._errors[path]
            try:
                session = Session(path, self._config)
                session.tcp  # fail now, not inside a scene update
                self._sessions[path] = session
                return session
            except GuiderVizError as exc:
                self._errors[path] = str(exc)
                return self._errors[path]

    def close(self) -> None:
        for session in self._sessions.values():
            session.close()


class TabView:
    """What one browser tab shows: a recording picker, then that recording's scene and timeline."""

    def __init__(self, client: viser.ClientHandle, pool: SessionPool, options: DashboardOptions) -> None:
        self.client = client
        self.pool = pool
        self.options = options
        self._scene: SceneView | None = None
        self._timeline: Timeline | None = None
        self._panel: list = []
        names = [p.name for p in pool.paths]
        self.picker = client.gui.add_dropdown("recording", names, initial_value=names[0])
        self.status = client.gui.add_markdown("")
        self.picker.on_update(lambda _: self.show(self.pool.paths[names.index(self.picker.value)]))
        self.show(pool.paths[0])

    def show(self, path: Path) -> None:
        """Replace the view with recording ``path`` (or its error)."""
        if self._timeline is not None:
            self._timeline.close()
        for handle in self._panel:
            handle.remove()
        self._panel, self._scene, self._timeline = [], None, None
        self.client.scene.reset()
        session = self.pool.get(path)
        if isinstance(session, str):
            self.status.content = f"**Cannot open {path.name}:** {session}"
            return
        self.status.content = f"**{session.name}** · {session.recording.duration_s:.1f} s"
        try:
            self._scene = SceneView(self.client, session, self.options.scene)
            rec = session.recording
            self._timeline = Timeline(self.client, rec.start_ns, rec.end_ns, rec.color.times_ns,
                                      lambda: self.events(session), self._scene.update)
            self._panel.append(self._timeline.folder)
            self._timeline.seek(rec.start_ns)
        except GuiderVizError as exc:
            self.status.content = f"**Cannot show {path.name}:** {exc}"
        except Exception:  # a bug must not take the tab (or the server) down; it is logged in full
            log.exception("showing %s failed", path)
            self.status.content = f"**Cannot show {path.name}:** internal error (see the server log)"

    @staticmethod
    def events(session: Session) -> list[tuple[int, str]]:
        """Times the event buttons jump between: triggers and first grasp attempts."""
        rec = session.recording
        events = [(int(t), "trigger") for t in rec.trigger_times_ns()]
        events += [(int(t), "first grasp") for t in rec.gripper_times_ns()]
        return events

    def close(self) -> None:
        if self._timeline is not None:
            self._timeline.close()


class Dashboard:
    """A running viser server over ``paths``; ``stop()`` shuts it down."""

    def __init__(self, paths: list[Path], options: DashboardOptions = DashboardOptions()) -> None:
        if not paths:
            raise ConfigError("no recordings to show")
        check_loopback(options.host)
        self.options = options
        self.pool = SessionPool(paths, options.recording)
        self.server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        self._tabs: dict[int, TabView] = {}
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def url(self) -> str:
        return f"http://{self.options.host}:{self.server.get_port()}"

    def _connect(self, client: viser.ClientHandle) -> None:
        self._tabs[client.client_id] = TabView(client, self.pool, self.options)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        tab = self._tabs.pop(client.client_id, None)
        if tab is not None:
            tab.close()

    def stop(self) -> None:
        for tab in self._tabs.values():
            tab.close()
        self.server.stop()
        self.pool.close()
