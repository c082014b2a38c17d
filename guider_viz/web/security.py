"""Safe defaults of the web app: loopback only without a token, an access token otherwise, bounded bodies.

Without a token the app serves loopback clients only and only under a loopback
host name (``Host: 127.0.0.1`` / ``localhost``), which also defeats DNS
rebinding. With a token every request must carry it: ``Authorization: Bearer
<token>``, the ``guider_viz_token`` cookie, or ``?token=<token>``, which sets the
cookie (a page request is then redirected to its address without the token).
Requests that change something must come from this origin (``Origin``) and send
JSON under /api; request bodies are limited to :data:`MAX_BODY_BYTES` and must
arrive within :data:`BODY_TIMEOUT_S` (a client trickling a body gets 408).

The cookie is ``HttpOnly`` and ``SameSite=Strict``, and ``Secure`` when the app
is served over TLS (``serve --ssl-certfile``). Off loopback without TLS the
token and cookie cross the network in clear: put a reverse proxy with TLS in
front, and have it mark the cookie ``Secure`` (e.g. nginx ``proxy_cookie_flags
guider_viz_token secure``).
"""

from __future__ import annotations

import asyncio
import ipaddress
import secrets
from urllib.parse import urlencode, urlsplit

from starlette.datastructures import MutableHeaders
from starlette.requests import Request
from starlette.responses import RedirectResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from guider_viz.web.errors import error_response, is_api

MAX_BODY_BYTES = 64 * 1024
BODY_TIMEOUT_S = 30.0
COOKIE = "guider_viz_token"
_UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'; form-action 'self'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (``127.0.0.0/8``, ``::1``)."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def access_token(host: str, token: str | None) -> str | None:
    """The token a server on ``host`` needs: the one given, a new random one off loopback, else None."""
    if token is not None:
        if not token.strip():
            raise ValueError("the access token must not be empty")
        return token
    return None if is_loopback(host) else secrets.token_urlsafe(24)


def _host_name(header: str) -> str:
    return urlsplit(f"//{header}").hostname or ""


def same_secret(a: str, b: str) -> bool:
    """Whether two secrets are equal, compared in constant time."""
    return secrets.compare_digest(a.encode("utf-8", "surrogateescape"), b.encode("utf-8", "surrogateescape"))


class Guard:
    """ASGI middleware enforcing the rules of this module and adding security headers to every response."""

    def __init__(
        self,
        app: ASGIApp,
        token: str | None,
        max_body: int = MAX_BODY_BYTES,
        body_timeout_s: float = BODY_TIMEOUT_S,
        secure_cookie: bool = False,
    ) -> None:
        self.app = app
        self.token = token
        self.max_body = max_body
        self.body_timeout_s = body_timeout_s
        self.secure_cookie = secure_cookie  # served over TLS: the cookie is never sent in clear

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_secured(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS.items():
                    headers.setdefault(name, value)
            await send(message)

        request = Request(scope)
        refusal, set_cookie = self._check(request)
        if refusal is not None:
            await refusal(scope, receive, send_secured)
            return
        if set_cookie and request.method == "GET" and not is_api(request.url.path):
            query = urlencode([(k, v) for k, v in request.query_params.multi_items() if k != "token"])
            redirect = RedirectResponse(request.url.path + (f"?{query}" if query else ""), status_code=303)
            self._set_cookie(redirect)
            await redirect(scope, receive, send_secured)
            return
        body_or_refusal = await self._body(request, receive)
        if isinstance(body_or_refusal, Response):
            await body_or_refusal(scope, receive, send_secured)
            return

        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body_or_refusal, "more_body": False}
            return await receive()

        async def send_with_cookie(message: Message) -> None:
            if set_cookie and message["type"] == "http.response.start":
                cookie = Response()
                self._set_cookie(cookie)
                MutableHeaders(scope=message).append("set-cookie", cookie.headers["set-cookie"])
            await send_secured(message)

        await self.app(scope, replay, send_with_cookie)

    def _set_cookie(self, response: Response) -> None:
        assert self.token is not None
        response.set_cookie(COOKIE, self.token, httponly=True, samesite="strict", path="/", secure=self.secure_cookie)

    def _check(self, request: Request) -> tuple[Response | None, bool]:
        """A refusal (or None) and whether the request authenticated by ``?token=`` (so the cookie is set)."""

        def refuse(status: int, message: str, **headers: str) -> tuple[Response, bool]:
            return error_response(request, status, message, headers=headers), False

        from_query = False
        if self.token is None:
            client = request.client.host if request.client else ""
            try:
                remote = not ipaddress.ip_address(client).is_loopback
            except ValueError:  # a Unix socket or an in-process test client: not from the network
                remote = False
            if remote:
                return refuse(
                    403, "this server only answers its own machine (start it with --host and a token to serve others)"
                )
            host = request.headers.get("host")
            if host is not None and not is_loopback(_host_name(host)):
                return refuse(403, f"host {host!r} is not a loopback name (open http://127.0.0.1:PORT/)")
        else:
            bearer = request.headers.get("authorization", "")
            offered = [bearer[7:].strip()] if bearer[:7].lower() == "bearer " else []
            offered += [request.cookies[COOKIE]] if COOKIE in request.cookies else []
            query = request.query_params.get("token")
            if not any(same_secret(t, self.token) for t in offered):
                if query is None or not same_secret(query, self.token):
                    what = "a wrong access token" if offered or query is not None else "no access token"
                    return refuse(
                        401,
                        f"this server needs its access token and got {what}: open the address "
                        "guider-viz serve printed (it ends in ?token=...) or send "
                        "'Authorization: Bearer <token>'",
                        **{"WWW-Authenticate": "Bearer"},
                    )
                from_query = True
        if request.method in _UNSAFE:
            origin = request.headers.get("origin")
            if origin is not None and urlsplit(origin).netloc != request.headers.get("host", ""):
                return refuse(403, f"cross-origin request from {origin!r} refused")
        return None, from_query

    async def _body(self, request: Request, receive: Receive) -> bytes | Response:
        """The whole request body (at most ``max_body`` bytes), or the response refusing it."""
        too_large = error_response(request, 413, f"request body is larger than {self.max_body} bytes")
        declared = request.headers.get("content-length", "")
        if declared.isdigit() and int(declared) > self.max_body:
            return too_large
        chunks, size = [], 0
        deadline = asyncio.get_running_loop().time() + self.body_timeout_s
        while True:
            try:
                async with asyncio.timeout_at(deadline):
                    message = await receive()
            except TimeoutError:
                return error_response(request, 408, f"the request body did not arrive within {self.body_timeout_s:g} s")
            if message["type"] != "http.request":
                break
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > self.max_body:
                return too_large
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if body and request.method in _UNSAFE and is_api(request.url.path) and content_type != "application/json":
            return error_response(
                request, 415, f"send the request body as application/json, not {content_type or 'untyped'}"
            )
        return body
