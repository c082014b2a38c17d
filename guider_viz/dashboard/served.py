"""A viser app served the one safe way: viser on an internal loopback port, the guard on the public one.

The dashboard, the goal-set view and the side-by-side comparison are each a :class:`GuardedApp`: one
object per connected browser tab (made by :meth:`GuardedApp.open_tab`, closed when its browser leaves),
and ``stop()`` closing tabs, guard, server and then whatever the app holds (:meth:`GuardedApp.release`).
A connection to viser's internal port that did not come through the guard (a local process, a page that
found the port) gets no tab and is closed.
"""

from __future__ import annotations

import asyncio
import time
from typing import Generic, NoReturn, Protocol, TypeVar

import viser

from guider_viz.dashboard.guard import ANNOTATOR_HEADER, DashboardGuard, PageExtension
from guider_viz.web.annotator_cookie import cookie_annotator


class Tab(Protocol):
    def close(self) -> None: ...


TabT = TypeVar("TabT", bound=Tab)


class GuardedApp(Generic[TabT]):
    """A viser server reached only through a :class:`DashboardGuard` on ``host:port``, one tab per browser."""

    def __init__(
        self,
        host: str,
        port: int,
        token: str | None = None,
        public_name: str | None = None,
        extension: PageExtension | None = None,
    ) -> None:
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)  # reached only through the guard
        self.guard = DashboardGuard(self.server.get_port(), host, port, token, public_name, extension)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        self._tabs: dict[int, TabT] = {}
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def url(self) -> str:
        return self.guard.url

    def tabs(self) -> list[TabT]:
        """The open tabs, oldest first."""
        return [self._tabs[k] for k in sorted(self._tabs)]

    def open_tab(self, client: viser.ClientHandle) -> TabT:
        """The view a newly connected browser gets."""
        raise NotImplementedError

    def release(self) -> None:
        """Close what the app holds besides its server (label store, recordings); called last by ``stop()``."""

    def stop(self) -> None:
        for tab in list(self._tabs.values()):
            tab.close()
        self.guard.stop()
        self.server.stop()
        self.release()

    def serve_until_interrupted(self) -> NoReturn:
        """Serve until Ctrl+C (KeyboardInterrupt), then :meth:`stop`."""
        try:
            while True:
                time.sleep(3600)
        finally:
            self.stop()

    def _connect(self, client: viser.ClientHandle) -> None:
        if self._through_guard(client.client_id):
            self._tabs[client.client_id] = self.open_tab(client)

    def annotator_of(self, client: viser.ClientHandle) -> str | None:
        """The annotator that ``client``'s browser chose before (its cookie, passed on by the guard), or None."""
        connection = self.server._websock_server._live_connections.get(client.client_id)
        request = connection.request if connection is not None else None
        return None if request is None else cookie_annotator(request.headers.get(ANNOTATOR_HEADER))

    def _through_guard(self, client_id: int) -> bool:
        """Whether ``client_id``'s WebSocket came through the guard; any other is closed (viser has no handshake
        hook, so its live connections are read here)."""
        infra = self.server._websock_server
        connection = infra._live_connections.get(client_id)
        request = connection.request if connection is not None else None
        if request is not None and self.guard.relayed(request.headers):
            return True
        loop = infra._background_event_loop
        if connection is not None and loop is not None:
            asyncio.run_coroutine_threadsafe(connection.close(1008, "not through the dashboard's guard"), loop)
        return False

    def _disconnect(self, client: viser.ClientHandle) -> None:
        tab = self._tabs.pop(client.client_id, None)
        if tab is not None:
            tab.close()
