"""The dashboard's guard: a real viser server behind it, real WebSocket handshakes, a real cross-origin page in
Chromium."""

from __future__ import annotations

import http.client
import http.server
import socket
import threading
from pathlib import Path

import msgspec.msgpack
import pytest
import viser
import websockets.exceptions
import websockets.sync.client
from websockets.exceptions import InvalidStatus

from guider_viz.dashboard.app import Dashboard, DashboardOptions, check_loopback
from guider_viz.errors import ConfigError
from guider_viz.web.security import COOKIE

from browser import CHROMIUM_ARGS, chromium_path, free_port
from conftest import wait_for, write_small_recording

TOKEN = "s3cret-token"
PROTOCOL = f"viser-v{viser.__version__}"


def start_dashboard(folder: Path, token: str | None) -> Dashboard:
    recording = folder / "small.mcap"
    if not recording.exists():
        write_small_recording(recording, n=4)
    return Dashboard(
        [recording], DashboardOptions(port=free_port(), db_path=folder / f"labels_{token}.sqlite", token=token)
    )


@pytest.fixture(scope="module")
def open_dashboard(tmp_path_factory):
    d = start_dashboard(tmp_path_factory.mktemp("open"), None)
    yield d
    d.stop()


@pytest.fixture(scope="module")
def token_dashboard(tmp_path_factory):
    d = start_dashboard(tmp_path_factory.mktemp("token"), TOKEN)
    yield d
    d.stop()


def handshake(dashboard: Dashboard, path: str = "/", host: str = "127.0.0.1", **headers: str) -> str:
    """Open the dashboard's WebSocket under the name ``host`` with ``headers``: 'open' (then closed again) or the
    HTTP status refusing it."""
    port = dashboard.guard.port
    try:
        with websockets.sync.client.connect(
            f"ws://{host}:{port}{path}",
            sock=socket.create_connection(("127.0.0.1", port)),
            subprotocols=[PROTOCOL],
            additional_headers=headers,
            open_timeout=30,
        ) as ws:
            ws.recv(timeout=30)  # the viser server speaks through the guard
            return "open"
    except InvalidStatus as exc:
        return str(exc.response.status_code)


def get(dashboard: Dashboard, path: str = "/", **headers: str) -> http.client.HTTPResponse:
    connection = http.client.HTTPConnection("127.0.0.1", dashboard.guard.port, timeout=30)
    connection.request("GET", path, headers=headers)
    response = connection.getresponse()
    response.read()
    connection.close()
    return response


def test_the_guard_admits_loopback_names_and_this_origin_only(open_dashboard):
    port = open_dashboard.guard.port
    assert handshake(open_dashboard) == "open"
    assert handshake(open_dashboard, Origin=f"http://127.0.0.1:{port}") == "open"
    assert handshake(open_dashboard, host="localhost", Origin=f"http://localhost:{port}") == "open"
    assert handshake(open_dashboard, host="[::1]", Origin=f"http://[::1]:{port}") == "open"
    assert handshake(open_dashboard, Origin="http://evil.example") == "403"
    assert handshake(open_dashboard, Origin=f"http://127.0.0.1:{port + 1}") == "403"  # another local page
    assert handshake(open_dashboard, Origin="null") == "403"
    assert handshake(open_dashboard, host="evil.example") == "403"  # DNS rebinding
    assert handshake(open_dashboard, host="evil.example", Origin=f"http://evil.example:{port}") == "403"
    page = get(open_dashboard)
    assert page.status == 200 and page.getheader("X-Frame-Options") == "DENY"
    assert get(open_dashboard, Host="rebound.example").status == 403


#: What viser's page sends first: a client counts as connected (and gets a tab) after its first camera message.
FIRST_CAMERA = msgspec.msgpack.encode(
    {
        "type": "ViewerCameraMessage",
        "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [0.0, 0.0, 1.0],
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 480,
        "image_width": 640,
        "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 0.0, 1.0],
    }
)


def test_viser_s_internal_port_gives_no_tab_to_a_connection_that_bypasses_the_guard(open_dashboard):
    """viser itself takes any client on its loopback port: such a connection is closed and gets no view."""
    before = len(open_dashboard.tabs())
    with websockets.sync.client.connect(
        f"ws://127.0.0.1:{open_dashboard.server.get_port()}/", subprotocols=[PROTOCOL], open_timeout=30
    ) as ws:
        ws.send(FIRST_CAMERA)
        with pytest.raises(websockets.exceptions.ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=30)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    assert len(open_dashboard.tabs()) == before
    with websockets.sync.client.connect(
        f"ws://127.0.0.1:{open_dashboard.guard.port}/", subprotocols=[PROTOCOL], open_timeout=30
    ) as ws:  # the same client through the guard gets a tab
        ws.send(FIRST_CAMERA)
        wait_for(lambda: len(open_dashboard.tabs()) == before + 1, 60, "a tab for the guarded connection")


def test_a_token_is_needed_for_the_page_and_the_websocket(token_dashboard):
    assert handshake(token_dashboard) == "401"
    assert handshake(token_dashboard, Cookie=f"{COOKIE}=wrong") == "401"
    assert handshake(token_dashboard, Cookie=f"{COOKIE}={TOKEN}") == "open"
    assert handshake(token_dashboard, Authorization=f"Bearer {TOKEN}") == "open"
    assert handshake(token_dashboard, path=f"/?token={TOKEN}") == "open"
    assert handshake(token_dashboard, Cookie=f"{COOKIE}={TOKEN}", Origin="http://evil.example") == "403"
    assert get(token_dashboard).status == 401
    redirect = get(token_dashboard, f"/?token={TOKEN}&recording=a")
    assert redirect.status == 303 and redirect.getheader("Location") == "/?recording=a"
    assert f"{COOKIE}={TOKEN}" in redirect.getheader("Set-Cookie") and "HttpOnly" in redirect.getheader("Set-Cookie")
    assert get(token_dashboard, Cookie=f"{COOKIE}={TOKEN}").status == 200


def test_a_configured_public_name_is_admitted_too():
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    from guider_viz.dashboard.guard import DashboardGuard

    def request(host: str, origin: str | None = None) -> Request:
        headers = Headers(Host=host)
        if origin is not None:
            headers["Origin"] = origin
        return Request("/", headers)

    guard = DashboardGuard(free_port(), "127.0.0.1", 0, public_name="Lab-PC.example")
    try:
        assert guard.refusal(request("lab-pc.example:8080", "http://lab-pc.example:8080")) is None
        assert guard.refusal(request("[::1]:8080", "http://[::1]:8080")) is None
        assert guard.refusal(request("other.example:8080"))[0] == 403
        assert guard.refusal(request("lab-pc.example:8080", "http://other.example:8080"))[0] == 403
        assert guard.refusal(request("lab-pc.example:8080", "http://lab-pc.example:9999"))[0] == 403
    finally:
        guard.stop()


def test_the_loopback_check_is_the_web_apps(tmp_path):
    for host in ("127.0.0.1", "::1", "[::1]", "localhost", "127.0.0.2"):
        check_loopback(host)
    for host in ("0.0.0.0", "192.168.1.2", "example.com", "[::]"):
        with pytest.raises(ConfigError):
            check_loopback(host)


# -- in the browser ------------------------------------------------------------------
ATTACK = """<!doctype html><title>attack</title><script>
const results = {};
for (const [name, url] of Object.entries(TARGETS)) {
  const ws = new WebSocket(url, ["PROTOCOL"]);
  ws.binaryType = "arraybuffer";
  let bytes = 0;
  ws.onopen = () => { results[name] = "open"; };
  ws.onmessage = (e) => { bytes += e.data.byteLength || e.data.length; results[name + "_bytes"] = bytes; };
  ws.onclose = (e) => { if (results[name] !== "open") results[name] = "closed " + e.code; };
}
window.results = results;
</script>"""


def serve_attack_page(page: str) -> tuple[http.server.ThreadingHTTPServer, int]:
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = page.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, server.server_address[1]


@pytest.fixture(scope="module")
def chromium():
    from playwright.sync_api import sync_playwright

    path = chromium_path()
    with sync_playwright() as p:
        # evil.test resolves to this machine: the page is foreign by name, and the name can rebind to loopback
        b = p.chromium.launch(
            executable_path=path, args=CHROMIUM_ARGS + ["--host-resolver-rules=MAP evil.test 127.0.0.1"]
        )
        yield b
        b.close()


@pytest.mark.parametrize("which", ["open_dashboard", "token_dashboard"])
def test_a_foreign_page_cannot_open_the_dashboards_websocket(which, chromium, request):
    dashboard = request.getfixturevalue(which)
    port = dashboard.guard.port
    targets = {
        "direct": f"ws://127.0.0.1:{port}/",
        "rebound": f"ws://evil.test:{port}/",
        "with_token": f"ws://127.0.0.1:{port}/?token={TOKEN}",
    }
    page_html = ATTACK.replace("TARGETS", repr(targets).replace("'", '"')).replace("PROTOCOL", PROTOCOL)
    server, page_port = serve_attack_page(page_html)
    tabs_before = len(dashboard.tabs())
    context = chromium.new_context()
    try:
        if which == "token_dashboard":  # the labeller's browser holds the cookie: SameSite keeps it from foreign pages
            context.add_cookies(
                [
                    {
                        "name": COOKIE,
                        "value": TOKEN,
                        "url": f"http://127.0.0.1:{port}/",
                        "httpOnly": True,
                        "sameSite": "Strict",
                    }
                ]
            )
        page = context.new_page()
        page.goto(f"http://evil.test:{page_port}/")
        results = wait_for(
            lambda: (r := page.evaluate("window.results")) and all(name in r for name in targets) and r,
            what="every WebSocket to settle",
        )
        assert all(results[name].startswith("closed") for name in targets), results
        assert not any(key.endswith("_bytes") for key in results), results
        assert len(dashboard.tabs()) == tabs_before  # no client ever reached the viser server
    finally:
        context.close()
        server.shutdown()


def test_the_dashboard_works_in_the_browser_without_a_token(open_dashboard, chromium):
    context = chromium.new_context()
    try:
        page = context.new_page()
        tabs_before = len(open_dashboard.tabs())
        page.goto(open_dashboard.url)
        page.wait_for_selector("text=small.mcap", timeout=60_000)  # the recording picker came over the WebSocket
        wait_for(lambda: len(open_dashboard.tabs()) == tabs_before + 1, what="the tab on the server")
    finally:
        context.close()


def test_the_dashboard_works_in_the_browser_with_a_token(token_dashboard, chromium):
    context = chromium.new_context()
    try:
        page = context.new_page()
        refused = page.goto(token_dashboard.url)
        assert refused.status == 401
        tabs_before = len(token_dashboard.tabs())
        page.goto(f"{token_dashboard.url}/?token={TOKEN}")
        assert "token" not in page.url  # redirected to the address without it, the cookie set
        page.wait_for_selector("text=small.mcap", timeout=60_000)
        wait_for(lambda: len(token_dashboard.tabs()) == tabs_before + 1, what="the tab on the server")
        cookie = next(c for c in context.cookies() if c["name"] == COOKIE)
        assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
    finally:
        context.close()
