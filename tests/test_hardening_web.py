"""The web app's hardening: reports drawn by the job (not the request), slow bodies cut off, the cookie's Secure
flag under TLS, ``Allow`` headers as the schema says, candidate ids the schema bounds; ``view`` refusing a public
address before loading anything."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest
import uvicorn
from fastapi.testclient import TestClient
from starlette.applications import Starlette
from starlette.responses import PlainTextResponse
from starlette.routing import Route

from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.web.app import create_app
from guider_viz.web.models import CANDIDATE_ID_MAX, INT64_MAX
from guider_viz.web.reports import figure_key
from guider_viz.web.security import COOKIE, Guard

from browser import free_port
from conftest import write_small_recording
from test_web_api import LOCAL, TEA, link_recording, wait_for


@pytest.fixture(scope="module")
def small_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("hardening") / "recordings"
    write_small_recording(folder / "small_bag")
    return folder


def test_a_finished_job_has_its_figures_and_html_report_drawn_already(sample_dir, tmp_path):
    folder = tmp_path / "recordings"
    link_recording(sample_dir / TEA, folder / TEA)
    app = create_app(folder, tmp_path / "labels.sqlite", cache=ResultCache(tmp_path / "cache"))
    with TestClient(app, **LOCAL) as client:
        tea = client.get("/api/recordings").json()[0]["id"]
        started = client.post("/api/evaluations", json={"recordings": [tea], "estimators": ["guider", "vosa"]})
        job = wait_for(client, started.json()["id"])
        assert job["state"] == "done"
        reports = app.state.web.reports
        results = app.state.web.jobs.get(job["id"]).results[tea]
        steps = sorted({e.step_index for e in results})
        wanted = [
            figure_key("runtime", job["id"]),
            figure_key("distance", job["id"], "guider"),
            figure_key("distance", job["id"], "vosa"),
        ]
        wanted += [figure_key("belief", job["id"], tea, i, ("guider", "vosa")) for i in steps]
        drawn = dict(reports._figures)
        assert all(key in drawn for key in wanted), set(wanted) - set(drawn)  # before any request asked for them
        assert (reports.root / job["id"] / "report.html").exists()
        urls = [
            f"/api/reports/{job['id']}/figures/runtime.svg",
            f"/api/reports/{job['id']}/figures/distance/vosa.svg",
            *(f"/api/recordings/{tea}/steps/{i}/belief.svg" for i in steps),
        ]
        for url, key in zip(urls, [wanted[0], wanted[2], *wanted[3:]]):
            response = client.get(url)
            assert response.status_code == 200 and response.content == drawn[key]  # served, not drawn again
        assert client.get(f"/api/reports/{job['id']}/html").status_code == 200
        assert len(reports._figures) == len(drawn)


def _serve(app, port: int) -> uvicorn.Server:
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    return server


def _answer(s: socket.socket) -> str:
    """What the server sends until it closes the connection (or is quiet for 30 s: a busy machine can
    leave seconds between a response's head and its body)."""
    s.settimeout(30)
    data = b""
    try:
        while chunk := s.recv(65536):
            data += chunk
    except TimeoutError:
        pass
    return data.decode()


def test_a_trickled_request_body_times_out():
    async def echo(request):
        return PlainTextResponse(f"got {len(await request.body())} bytes")

    app = Guard(Starlette(routes=[Route("/api/echo", echo, methods=["POST"])]), token=None, body_timeout_s=1.0)
    port = free_port()
    server = _serve(app, port)
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
            s.sendall(
                f"POST /api/echo HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
                'Content-Length: 100\r\n\r\n{"a": '.encode()
            )  # and then nothing more
            answer = _answer(s)
        assert answer.startswith("HTTP/1.1 408"), answer
        assert "did not arrive within 1 s" in answer
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
            s.sendall(
                f"POST /api/echo HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
                "Content-Length: 2\r\nConnection: close\r\n\r\n{}".encode()
            )
            assert "got 2 bytes" in _answer(s)
    finally:
        server.should_exit = True


@pytest.mark.parametrize("tls", [False, True])
def test_the_token_cookie_is_secure_under_tls(small_folder, tmp_path, tls):
    app = create_app(
        small_folder, tmp_path / "labels.sqlite", token="t0ken", cache=ResultCache(tmp_path / "cache"), tls=tls
    )
    with TestClient(app, base_url="https://127.0.0.1" if tls else "http://127.0.0.1") as client:
        response = client.get("/?token=t0ken", follow_redirects=False)
    cookie = response.headers["set-cookie"]
    assert response.status_code == 303 and cookie.startswith(f"{COOKIE}=t0ken")
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie
    assert ("Secure" in cookie) == tls


def test_allow_headers_list_every_method_the_schema_has(small_folder, tmp_path):
    app = create_app(small_folder, tmp_path / "labels.sqlite", cache=ResultCache(tmp_path / "cache"))
    with TestClient(app, **LOCAL) as client:
        schema = client.get("/api/openapi.json").json()["paths"]
        rid = "0123456789abcdef"
        for path, template in (
            (f"/api/recordings/{rid}/steps/0/labels", "/api/recordings/{rid}/steps/{index}/labels"),
            ("/api/evaluations", "/api/evaluations"),
        ):
            response = client.request("TRACE", path)
            assert response.status_code == 405
            assert response.headers["allow"] == ", ".join(sorted(m.upper() for m in schema[template]))
            assert "allowed:" in response.json()["error"]
        target = client.get("/api/openapi.json").json()["components"]["schemas"]["TargetModel"]["properties"]
        maximum = next(s["maximum"] for s in target["candidate_id"]["anyOf"] if s.get("type") == "integer")
        assert int(maximum) == CANDIDATE_ID_MAX <= INT64_MAX  # the schema's float states the bound exactly


def test_view_refuses_a_public_address_before_loading_anything(capsys, tmp_path):
    assert main(["view", str(tmp_path / "not-there"), "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert "loopback only" in err and "not-there" not in err  # refused before the recordings were looked for
