"""GUI callbacks that run only for what a person did in the browser, never for the program's own updates.

viser calls a handle's update callbacks both when a browser changes a widget
and when the program assigns ``handle.value`` (or ``options``, which may reset
the value); the latter events carry no client. :func:`on_user_update` drops
those, so redrawing a widget can never be taken for a user's edit.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import viser


def on_user_update(handle: Any, callback: Callable[[], None]) -> None:
    """Call ``callback()`` when a browser (not this program) changes ``handle``."""

    def run(event: viser.GuiEvent) -> None:
        if event.client_id is not None:
            callback()

    handle.on_update(run)


_HANDOFF_S = 0.01  # time for viser's sender thread to take what is queued as a window of its own


def send_now(client: viser.ClientHandle) -> None:
    """Send what is queued for ``client`` now, as a batch of its own, before whatever is queued next.

    viser's browser client applies a batch of GUI-only messages as soon as it
    arrives, but a batch that touches the 3D scene waits for the next rendered
    frame (hundreds of milliseconds with software WebGL), and so does everything
    queued behind it. A confirmation sent this way never waits behind a redraw.
    """
    client.flush()
    time.sleep(_HANDOFF_S)


def set_value(handle: Any, value: object) -> None:
    """Set a widget's value from the program (its :func:`on_user_update` callback does not run).

    ``handle`` is typed ``Any``: viser declares a method between the ``value`` getter and its
    setter, which type checkers read as a read-only property.
    """
    handle.value = value


def chosen(handle: Any) -> str | None:
    """A dropdown's value when it is one of its options (a client can send anything), else None."""
    value = handle.value
    return value if isinstance(value, str) and value in handle.options else None


def finite_in(value: object, low: float, high: float) -> float | None:
    """``value`` as a float when it is a finite number in ``[low, high]``, else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) and low <= value <= high else None
