"""Access control in front of the 3D dashboard: the viser server is reached only through this guard.

viser accepts a WebSocket with any ``Origin`` and any ``Host``, so any web page
the labeller visits could drive the dashboard, and DNS rebinding would let a
foreign name reach it. viser has no hook for the handshake, so the viser
server listens on an internal loopback port and :class:`DashboardGuard`
listens on the dashboard's address instead. Every request (the page, its
assets and the WebSocket handshake) must

- name a loopback host or the configured public name in ``Host``;
- come from this very origin when it carries an ``Origin`` (a browser always
  sends one with a WebSocket handshake);
- carry the access token when the server has one: the ``guider_viz_token``
  cookie (which the web app sets too), ``Authorization: Bearer <token>`` or
  ``?token=<token>`` (a page request with it gets the cookie and is redirected
  to its address without the token).

Refused handshakes get an HTTP error before any WebSocket exists. Admitted
WebSockets are relayed message by message to the viser server; page requests
are forwarded to it and each connection answers one request only. A
:class:`PageExtension` (the keyboard channel) answers the admitted requests under
its prefix itself and has its ``head`` inserted into viser's page.
"""

from __future__ import annotations

import asyncio
import http
import http.client
import secrets
import threading
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from typing import Mapping, Protocol, Sequence
from urllib.parse import parse_qsl, urlencode, urlsplit

import websockets.asyncio.client
import websockets.asyncio.server
import websockets.exceptions
from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from guider_viz.errors import ConfigError
from guider_viz.web.annotator_cookie import annotator_in, encoded
from guider_viz.web.security import COOKIE, is_loopback, same_secret

#: The header of the guard's own handshakes with viser; its value (a secret per guard) tells them apart from a
#: connection made to viser's internal port directly (see :meth:`DashboardGuard.relayed`).
RELAY_HEADER = "X-Guider-Viz-Relay"
#: The header of the guard's handshakes with viser that names the annotator the browser's cookie holds (URL-encoded,
#: validated; absent without one): the guard makes these headers itself, a browser cannot send them to viser.
ANNOTATOR_HEADER = "X-Guider-Viz-Annotator"
#: The largest message a browser may send (viser's own limit).
MAX_MESSAGE_BYTES = 50 * 1024 * 1024
#: Headers every answer carries: the dashboard is never framed by another page, and never leaks its address.
SECURITY_HEADERS = {
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
_FORWARDED_HEADERS = ("Content-Type", "Content-Length", "Content-Encoding", "Cache-Control", "Last-Modified", "ETag")
_PORT_ATTEMPTS = 100  # like viser: a busy port moves the dashboard to the next free one


@dataclass(frozen=True)
class ExtensionAnswer:
    """A page extension's answer to one request."""

    status: int
    content_type: str
    body: bytes


class PageExtension(Protocol):
    """Requests under ``prefix`` that the guard answers without viser, and markup for viser's ``<head>``."""

    prefix: str
    head: bytes

    def answer(self, path: str, params: Mapping[str, str], headers: Mapping[str, str]) -> ExtensionAnswer: ...


def _host_name(netloc: str) -> str:
    """The host name of ``host[:port]`` (IPv6 brackets removed), lower case; empty if it does not parse."""
    try:
        return (urlsplit(f"//{netloc}").hostname or "").lower()
    except ValueError:
        return ""


class DashboardGuard:
    """Listens on ``host:port`` and relays what it admits to the viser server on loopback ``upstream_port``.

    ``token`` (when given) must come with every request; ``public_name`` is one more accepted
    ``Host`` name (the name a reverse proxy forwards under); ``extension`` answers its own paths
    (after the same checks). ``stop()`` closes it.
    """

    def __init__(
        self,
        upstream_port: int,
        host: str,
        port: int,
        token: str | None = None,
        public_name: str | None = None,
        extension: PageExtension | None = None,
    ) -> None:
        if token is not None and not token.strip():
            raise ConfigError("the dashboard's access token must not be empty")
        self.upstream_port = upstream_port
        self.host = host
        self.token = token
        self.public_name = public_name.lower() if public_name else None
        self.extension = extension
        self._relay_secret = secrets.token_urlsafe(32)
        self._upstreams: dict[ServerConnection, websockets.asyncio.client.ClientConnection] = {}
        self._loop = asyncio.new_event_loop()
        self._stopped: asyncio.Event | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self.port = port
        self._thread = threading.Thread(target=self._run, args=(port,), name="guider-viz-dashboard-guard", daemon=True)
        self._thread.start()
        self._started.wait()
        if self._error is not None:
            raise ConfigError(f"the 3D dashboard cannot listen on {host}:{port}: {self._error}")

    def relayed(self, headers: Headers) -> bool:
        """Whether a WebSocket handshake viser received (its ``headers``) was made by this guard.

        viser's internal port is on loopback but takes any client, so an app gives a tab only to connections
        that carry this guard's secret (:class:`~guider_viz.dashboard.served.GuardedApp`).
        """
        return same_secret(headers.get(RELAY_HEADER) or "", self._relay_secret)

    @property
    def url(self) -> str:
        name = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{name}:{self.port}"

    # -- serving -----------------------------------------------------------------
    def _run(self, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve(port))
        self._loop.close()

    async def _serve(self, port: int) -> None:
        self._stopped = asyncio.Event()
        error: OSError | None = None
        for attempt in range(port, port + _PORT_ATTEMPTS) if port else [0]:
            try:
                server = await websockets.asyncio.server.serve(
                    self._relay,
                    self.host,
                    attempt,
                    process_request=self._admit,
                    process_response=self._answered,
                    select_subprotocol=self._subprotocol,
                    max_size=MAX_MESSAGE_BYTES,
                    compression=None,
                    server_header=None,
                )
            except OSError as exc:
                error = exc
                continue
            self.port = server.sockets[0].getsockname()[1]
            break
        else:
            self._error = error
            self._started.set()
            return
        self._started.set()
        async with server:
            await self._stopped.wait()

    def stop(self) -> None:
        """Stop listening and close every relayed connection."""
        if self._stopped is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stopped.set)
        self._thread.join(timeout=10)

    # -- checks ------------------------------------------------------------------
    def _allowed_host(self, name: str) -> bool:
        return is_loopback(name) or (self.public_name is not None and name == self.public_name)

    def refusal(self, request: Request) -> tuple[int, str] | None:
        """Why ``request`` is refused (HTTP status and message), or None when it may pass."""
        hosts = request.headers.get_all("Host")
        host = hosts[0] if len(hosts) == 1 else ""
        if not self._allowed_host(_host_name(host)):
            return 403, f"host {host!r} is not a loopback name: open the dashboard at http://127.0.0.1:PORT/"
        origins = request.headers.get_all("Origin")
        if origins:
            origin = origins[0] if len(origins) == 1 else "null"
            netloc = urlsplit(origin).netloc if origin != "null" else ""
            if not self._allowed_host(_host_name(netloc)) or netloc.lower() != host.lower():
                return 403, f"requests from the page at {origin!r} are refused: the dashboard answers its own page only"
        if self.token is not None and not self._authenticated(request):
            return 401, (
                "the dashboard needs its access token: open the address guider-viz serve printed "
                "(it ends in ?token=...)"
            )
        return None

    def _offered_tokens(self, request: Request) -> list[str]:
        offered = []
        bearer = request.headers.get("Authorization", "")
        if bearer[:7].lower() == "bearer ":
            offered.append(bearer[7:].strip())
        for header in request.headers.get_all("Cookie"):
            try:
                cookies = SimpleCookie(header)
            except CookieError:
                continue
            if COOKIE in cookies:
                offered.append(cookies[COOKIE].value)
        offered += [value for key, value in parse_qsl(urlsplit(request.path).query) if key == "token"]
        return offered

    def _authenticated(self, request: Request) -> bool:
        assert self.token is not None
        return any(same_secret(t, self.token) for t in self._offered_tokens(request))

    # -- websockets hooks --------------------------------------------------------
    async def _admit(self, connection: ServerConnection, request: Request) -> Response | None:
        refused = self.refusal(request)
        if refused is not None:
            return self._response(*refused)
        path, query = self._without_token(request.path)
        if request.headers.get("Upgrade", "").lower() != "websocket":
            if self.token is not None and "token=" in urlsplit(request.path).query:
                return self._redirect_with_cookie(path + (f"?{query}" if query else ""))
            if self.extension is not None and path.startswith(self.extension.prefix):
                return await asyncio.to_thread(self._extended, path, query, request.headers)
            return await asyncio.to_thread(self._forward, path, request.headers)
        offered = [
            Subprotocol(p.strip()) for h in request.headers.get_all("Sec-WebSocket-Protocol") for p in h.split(",")
        ]
        relayed = {RELAY_HEADER: self._relay_secret}
        annotator = annotator_in(request.headers.get_all("Cookie"))
        if annotator is not None:
            relayed[ANNOTATOR_HEADER] = encoded(annotator)
        try:
            self._upstreams[connection] = await websockets.asyncio.client.connect(
                f"ws://127.0.0.1:{self.upstream_port}{path}",
                subprotocols=offered or None,
                additional_headers=relayed,
                max_size=None,
                compression=None,
                open_timeout=30,
            )
        except (OSError, TimeoutError, websockets.exceptions.WebSocketException) as exc:
            return self._response(502, f"the dashboard's viser server does not answer: {exc}")
        return None

    def _subprotocol(self, connection: ServerConnection, offered: Sequence[Subprotocol]) -> Subprotocol | None:
        upstream = self._upstreams.get(connection)
        return upstream.subprotocol if upstream is not None else None

    async def _answered(self, connection: ServerConnection, request: Request, response: Response) -> None:
        for name, value in SECURITY_HEADERS.items():
            response.headers[name] = value
        if response.status_code != http.HTTPStatus.SWITCHING_PROTOCOLS:
            upstream = self._upstreams.pop(connection, None)
            if upstream is not None:
                await upstream.close()

    async def _relay(self, client: ServerConnection) -> None:
        upstream = self._upstreams.pop(client)

        async def pump(source, sink) -> None:
            async for message in source:
                await sink.send(message)

        tasks = [asyncio.create_task(pump(client, upstream)), asyncio.create_task(pump(upstream, client))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await asyncio.gather(upstream.close(), client.close(), return_exceptions=True)

    # -- answers -----------------------------------------------------------------
    @staticmethod
    def _without_token(path: str) -> tuple[str, str]:
        parts = urlsplit(path)
        return parts.path or "/", urlencode(
            [(k, v) for k, v in parse_qsl(parts.query, keep_blank_values=True) if k != "token"]
        )

    @staticmethod
    def _response(status: int, message: str, headers: Headers | None = None, body: bytes | None = None) -> Response:
        headers = headers if headers is not None else Headers()
        if body is None:
            body = (message + "\n").encode()
            headers["Content-Type"] = "text/plain; charset=utf-8"
        headers["Content-Length"] = str(len(body))
        headers["Connection"] = "close"
        return Response(status, http.HTTPStatus(status).phrase, headers, body)

    def _redirect_with_cookie(self, location: str) -> Response:
        headers = Headers()
        headers["Location"] = location
        headers["Set-Cookie"] = f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/"
        return self._response(303, f"see {location}", headers)

    def _extended(self, path: str, query: str, headers: Headers) -> Response:
        """The extension's answer to ``GET path?query``; never cached (a tab's actions are not pages)."""
        assert self.extension is not None
        answer = self.extension.answer(path, dict(parse_qsl(query)), headers)
        out = Headers()
        out["Content-Type"] = answer.content_type
        out["Cache-Control"] = "no-store"
        return self._response(answer.status, http.HTTPStatus(answer.status).phrase, out, answer.body)

    def _forward(self, path: str, headers: Headers) -> Response:
        """The viser server's answer to ``GET path`` (its page and assets); the extension's head goes into the page."""
        page = self.extension is not None and (path == "/" or path.endswith(".html"))
        upstream = http.client.HTTPConnection("127.0.0.1", self.upstream_port, timeout=30)
        try:
            encoding = "identity" if page else headers.get("Accept-Encoding", "identity")
            upstream.request("GET", path, headers={"Accept-Encoding": encoding})
            answer = upstream.getresponse()
            body = answer.read()
            forwarded = Headers()
            for name in _FORWARDED_HEADERS:
                value = answer.getheader(name)
                if value is not None:
                    forwarded[name] = value
            end = body.rfind(b"</head>")  # the last one: viser's inline scripts come before it
            if page and "text/html" in answer.getheader("Content-Type", "") and end >= 0:
                assert self.extension is not None
                body = body[:end] + self.extension.head + body[end:]
                for name in ("ETag", "Last-Modified", "Content-Length"):  # no longer viser's bytes
                    if name in forwarded:
                        del forwarded[name]
            return self._response(answer.status, answer.reason, forwarded, body)
        except (OSError, http.client.HTTPException) as exc:
            return self._response(502, f"the dashboard's viser server does not answer: {exc}")
        finally:
            upstream.close()
