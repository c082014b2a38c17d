"""The web app: trial browser pages, the REST API and report downloads over one folder of recordings.

:func:`create_app` wires the pieces (catalog, label store, evaluation jobs,
reports) into a FastAPI app; routes live in :mod:`.api` and :mod:`.pages`.
Errors are JSON ``{"error", "detail"}`` under /api and a friendly page
elsewhere, never a stack trace. The OpenAPI schema is at /api/openapi.json.
"""

from __future__ import annotations

import logging
import re
import tempfile
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response

from guider_viz import __version__
from guider_viz.annotations import LabelStore
from guider_viz.annotations.location import default_db_path
from guider_viz.cache import ResultCache
from guider_viz.config import find_config
from guider_viz.errors import GuiderVizError, LabelError, RecordingError
from guider_viz.web import api, pages
from guider_viz.web.catalog import Catalog
from guider_viz.web.errors import WebError, error_response
from guider_viz.web.jobs import JobManager
from guider_viz.web.labels import LabelWriter
from guider_viz.web.reports import Reports
from guider_viz.web.security import Guard
from guider_viz.web.templating import STATIC_DIR
from guider_viz.workspace import Settings, Workspace

log = logging.getLogger(__name__)
_HTTP_METHODS = frozenset({"get", "put", "post", "delete", "patch", "head", "options", "trace"})


@dataclass(frozen=True)
class WebState:
    """What every route works with while the app runs (``request.app.state.web``), opened at startup."""

    catalog: Catalog
    store: LabelStore
    labels: LabelWriter
    jobs: JobManager
    reports: Reports
    dashboard_url: str | None  # the 3D dashboard, for "open in 3D" links; None when it is not running
    report_dir: tempfile.TemporaryDirectory
    settings: Settings  # the workspace's: how recordings are read, and what an evaluation job runs with

    @classmethod
    def open(cls, folder: Path, workspace: Workspace, dashboard_url: str | None) -> "WebState":
        store = workspace.open_store()
        report_dir = tempfile.TemporaryDirectory(prefix="guider-viz-reports-")
        reports = Reports(Path(report_dir.name), workspace.settings.source)
        return cls(
            Catalog(folder, workspace.settings.recording),
            store,
            LabelWriter(store),
            JobManager(store, workspace.cache, prepare=reports.prepare),
            reports,
            dashboard_url,
            report_dir,
            workspace.settings,
        )

    def close(self) -> None:
        """Stop the evaluations (after the recording being evaluated), close recordings and store, drop reports."""
        self.jobs.close()
        self.catalog.close()
        self.store.close()
        self.report_dir.cleanup()


def _validation_detail(exc: RequestValidationError) -> list[dict[str, Any]]:
    return [
        {"loc": [str(p) for p in e.get("loc", ())], "msg": e.get("msg", ""), "type": e.get("type", "")}
        for e in exc.errors()
    ]


def _allowed_methods(request: Request) -> list[str]:
    """The methods the OpenAPI schema lists for the request's path (so that ``Allow`` and the schema agree)."""
    methods: set[str] = set()
    for template, operations in request.app.openapi().get("paths", {}).items():
        if re.fullmatch(re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template)), request.url.path):
            methods |= {m.upper() for m in operations if m in _HTTP_METHODS}
    return sorted(methods)


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        message = exc.detail if isinstance(exc.detail, str) else "request refused"
        if exc.status_code == 404 and message == "Not Found":  # no route matched
            message = f"nothing at {request.url.path}"
        headers = exc.headers
        if exc.status_code == 405:  # every method of the path, as the schema lists them (not only one route's)
            headers = {**(headers or {}), "Allow": ", ".join(_allowed_methods(request))}
            message = f"{request.method} is not allowed on {request.url.path} (allowed: {headers['Allow']})"
        return error_response(request, exc.status_code, message, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> Response:
        detail = _validation_detail(exc)
        where = "; ".join(f"{'.'.join(d['loc'])}: {d['msg']}" for d in detail[:5])
        return error_response(request, 422, f"invalid request: {where}", detail)

    @app.exception_handler(GuiderVizError)
    async def refused(request: Request, exc: GuiderVizError) -> Response:
        if isinstance(exc, WebError):
            status = exc.status
        elif isinstance(exc, LabelError):
            status = 422
        elif isinstance(exc, RecordingError):
            status = 409
        else:
            status = 400
        return error_response(request, status, str(exc))

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> Response:
        log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return error_response(request, 500, "internal error", "the server log has the details")


def create_app(
    folder: str | Path,
    db_path: str | Path | None = None,
    token: str | None = None,
    cache: ResultCache | None = None,
    dashboard_url: str | None = None,
    tls: bool = False,
    workspace: Workspace | None = None,
) -> FastAPI:
    """The web app over the recordings in ``folder`` and the label database ``db_path``.

    Its state (open recordings, the label store, evaluation jobs) lives from startup to shutdown of the
    app's lifespan, as uvicorn or ``with TestClient(app)`` run it. Without ``token`` it answers loopback clients
    only; with one, every request must carry it (see :mod:`guider_viz.web.security`). ``cache`` holds replayed
    steps (default: the CLI's cache folder); ``dashboard_url`` is where "open in 3D" links point; ``tls`` (the
    server speaks HTTPS) marks the token cookie ``Secure``. ``workspace`` gives the settings, label store and cache
    (default: those of ``folder``, with ``db_path`` and ``cache`` when given; ``serve`` hands the dashboard's own).
    """
    folder = Path(folder)
    if workspace is None:
        if cache is None:
            from guider_viz.cache import default_cache_dir

            cache = ResultCache(default_cache_dir())
        workspace = Workspace(
            (folder,),
            Settings.load(find_config([folder])),
            Path(db_path) if db_path is not None else default_db_path([folder]),
            cache,
        )
    workspace.open_store().close()  # a database that cannot be opened fails here, not at the first request
    dashboard_url = dashboard_url.rstrip("/") if dashboard_url else None

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state = app.state.web = WebState.open(folder, workspace, dashboard_url)
        threading.Thread(target=state.catalog.entries, name="guider-viz-scan", daemon=True).start()
        try:
            yield
        finally:
            state.close()

    app = FastAPI(
        title="guider-viz",
        version=__version__,
        lifespan=lifespan,
        description=__doc__.split("\n\n")[0] + "\n\n" + api.__doc__,
        openapi_url="/api/openapi.json",
        docs_url=None,
        redoc_url=None,
    )
    _install_error_handlers(app)
    app.add_middleware(Guard, token=token, secure_cookie=tls)
    app.include_router(api.router)
    app.include_router(pages.router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    if token is not None:
        api.document_token(app)
    return app
