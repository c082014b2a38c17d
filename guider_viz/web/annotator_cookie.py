"""The annotator a browser chose, kept in a cookie that the dashboard's page sets and both servers read.

The dashboard's page script sets ``guider_viz_annotator`` (the name URL-encoded; ``SameSite=Strict``,
``Path=/``, ``Secure`` over TLS) when a tab's annotator is chosen, so the browser's next tab starts with it.
Cookies do not depend on the port: the web app on the same host reads it too, as its default annotator when a
request has no ``X-Annotator`` header. A value that is not a valid annotator name (the label store's rules,
:func:`~guider_viz.annotations.store.annotator_name`) counts as no cookie.
"""

from __future__ import annotations

from collections.abc import Iterable
from urllib.parse import quote, unquote

from guider_viz.annotations.store import annotator_name
from guider_viz.errors import LabelError

ANNOTATOR_COOKIE = "guider_viz_annotator"


def encoded(name: str) -> str:
    """``name`` as the cookie (and the guard's header to viser) carries it: URL-encoded, plain ASCII."""
    return quote(name, safe="")


def cookie_annotator(value: str | None) -> str | None:
    """The annotator an (URL-encoded) cookie value names, or None when absent or not a valid name."""
    if value is None:
        return None
    try:
        return annotator_name(unquote(value.strip().strip('"'), errors="strict"))
    except (LabelError, UnicodeDecodeError):
        return None


def annotator_in(cookie_headers: Iterable[str]) -> str | None:
    """The annotator of the first annotator cookie in ``Cookie`` request headers, or None.

    Parsed by hand: one malformed cookie of another site on the same host must not hide this one.
    """
    for header in cookie_headers:
        for part in header.split(";"):
            name, sep, value = part.strip().partition("=")
            if sep and name == ANNOTATOR_COOKIE:
                return cookie_annotator(value)
    return None
