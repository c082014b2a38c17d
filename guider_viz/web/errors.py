"""Errors of the web app and how they reach a client: JSON under /api, a friendly page elsewhere.

Every error body is ``{"error": "<message for people>", "detail": <structured detail or null>}``;
no response ever carries a stack trace.
"""

from __future__ import annotations

from typing import Any, Mapping

from starlette.requests import Request
from starlette.responses import JSONResponse, Response

from guider_viz.errors import GuiderVizError
from guider_viz.web.templating import templates


class WebError(GuiderVizError):
    """A request the app refuses, with the HTTP status that says why."""

    status = 400


class NotFound(WebError):
    status = 404


class Conflict(WebError):
    """The resource exists but is not in a state to answer (an evaluation still running, a broken recording)."""

    status = 409


class Invalid(WebError):
    """A request that is well-formed but names something that cannot be used."""

    status = 422


class TooBusy(WebError):
    status = 429


def is_api(path: str) -> bool:
    return path == "/api" or path.startswith("/api/")


def error_response(
    request: Request, status: int, message: str, detail: Any = None, headers: Mapping[str, str] | None = None
) -> Response:
    """The error as JSON for API paths, else as the HTML error page."""
    if is_api(request.url.path):
        return JSONResponse({"error": message, "detail": detail}, status, headers=dict(headers or {}))
    return templates.TemplateResponse(
        request, "error.html", {"status": status, "message": message}, status_code=status, headers=dict(headers or {})
    )
