"""Keyboard shortcuts, clicks in the belief plot and deep links: a small script in the page, relayed by the guard.

viser has no key events, so :class:`PageScript` adds a script to viser's page
(the guard inserts a ``<script src>`` into its ``index.html``; the Content
Security Policy stays as it is: the script comes from this very origin). The
script listens for the keys of :data:`BINDINGS` (never while the focus is in a
text field), for clicks and drags in the p_k(t) plots and for
``?recording=&step=`` in the address, and sends each as ``GET
/__guider_viz__/action?tab=ID&...`` with an ``X-Guider-Viz`` header, one at a
time and in order. The guard admits these requests like every other (Host,
Origin, token); a cross-site page cannot add the header without a CORS
preflight, which the guard never answers, and it does not know the tab's id.

Each tab shows its id in the page (a hidden element that :meth:`KeyChannel.register`
returns the markup of): that is how a request addresses the right tab. Once a tab's
annotator is chosen (and validated) the element names them too (:func:`tab_marker`),
and the script keeps the name in the annotator cookie
(:mod:`guider_viz.web.annotator_cookie`): the browser's next tab starts with it.
"""

from __future__ import annotations

import html
import json
import math
import secrets
import threading
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol

from guider_viz.dashboard.guard import ExtensionAnswer
from guider_viz.dashboard.keyboard_js import SCRIPT_TEMPLATE
from guider_viz.web.annotator_cookie import ANNOTATOR_COOKIE

PREFIX = "/__guider_viz__/"
SCRIPT_PATH = PREFIX + "keyboard.js"
ACTION_PATH = PREFIX + "action"
HEADER = "X-Guider-Viz"  # a custom header: a foreign page cannot send it without a preflight
TAB_ATTRIBUTE = "data-guider-tab"
ANNOTATOR_ATTRIBUTE = "data-guider-annotator"


@dataclass(frozen=True)
class Binding:
    """One shortcut: the key names the script sends, how the help overlay shows them, what they do."""

    keys: tuple[str, ...]
    shown: str
    help: str


BINDINGS = (
    Binding(("space",), "space", "play / pause"),
    Binding(("left", "right"), "← / →", "one frame back / forward"),
    Binding(("shift+left", "shift+right"), "shift + ← / →", "one second back / forward"),
    Binding(("[", "]"), "[ / ]", "previous / next event (trigger, t_s, TCP, first grasp, the step's suggestions)"),
    Binding(("t",), "t", "trigger here"),
    Binding(("g",), "g", "first grasp here"),
    Binding(tuple(str(k) for k in range(1, 10)), "1 – 9", "true target: the N-th candidate of the list"),
    Binding(("a",), "a", "accept the suggested label"),
    Binding(("z",), "z", "undo the step's last change"),
    Binding(("?",), "?", "show / hide this help"),
)
KEYS = frozenset(k for b in BINDINGS for k in b.keys if k != "?")
#: Keys that move the playhead: presses queued while the previous request runs travel as one, with a count.
MOVES = ("left", "right", "shift+left", "shift+right", "[", "]")
MAX_COUNT = 1000


def tab_marker(tab: str, annotator: str | None = None) -> str:
    """The hidden element that shows a tab's id, and the annotator chosen in it (kept in the cookie) if any."""
    chosen = "" if annotator is None else f' {ANNOTATOR_ATTRIBUTE}="{html.escape(annotator, quote=True)}"'
    return f'<span {TAB_ATTRIBUTE}="{tab}"{chosen} hidden></span>'


def _text(status: int, message: str) -> ExtensionAnswer:
    return ExtensionAnswer(status, "text/plain; charset=utf-8", (message + "\n").encode())


class KeyChannel:
    """The tabs that take keys, clicks and deep links, by their random ids; the guard's page extension."""

    prefix = PREFIX

    def __init__(self) -> None:
        self._handlers: dict[str, Callable[[Mapping[str, str]], str]] = {}
        self._lock = threading.Lock()
        help_rows = [{"keys": b.shown, "help": b.help} for b in BINDINGS]
        self._script = (
            SCRIPT_TEMPLATE.replace("__KEYS__", json.dumps(sorted(KEYS)))
            .replace("__MOVES__", json.dumps(MOVES))
            .replace("__HELP__", json.dumps(help_rows))
            .replace("__ACTION__", json.dumps(ACTION_PATH))
            .replace("__HEADER__", json.dumps(HEADER))
            .replace("__ATTRIBUTE__", json.dumps(TAB_ATTRIBUTE))
            .replace("__ANNOTATOR_ATTRIBUTE__", json.dumps(ANNOTATOR_ATTRIBUTE))
            .replace("__COOKIE__", json.dumps(ANNOTATOR_COOKIE))
            .encode()
        )
        self.head = f'<script src="{SCRIPT_PATH}" defer></script>'.encode()

    def register(self, handler: Callable[[Mapping[str, str]], str]) -> tuple[str, str]:
        """A new tab id for ``handler`` (called with a request's parameters) and the markup that shows it."""
        tab = secrets.token_urlsafe(18)
        with self._lock:
            self._handlers[tab] = handler
        return tab, tab_marker(tab)

    def unregister(self, tab: str) -> None:
        with self._lock:
            self._handlers.pop(tab, None)

    def answer(self, path: str, params: Mapping[str, str], headers: Mapping[str, str]) -> ExtensionAnswer:
        """The answer to ``GET path?params`` (the guard has checked Host, Origin and token already)."""
        if path == SCRIPT_PATH:
            return ExtensionAnswer(200, "text/javascript; charset=utf-8", self._script)
        if path != ACTION_PATH:
            return _text(404, f"no such page: {path}")
        if headers.get(HEADER) != "1":
            return _text(403, f"a dashboard action needs the {HEADER} header (the dashboard's own page sends it)")
        with self._lock:
            handler = self._handlers.get(params.get("tab", ""))
        if handler is None:
            return _text(404, "no such tab: reload the dashboard page")
        return _text(200, handler(params))


# -- what a tab does with them -----------------------------------------------------------------


def plot_fraction(value: str | None) -> float | None:
    """A click's place across a plot, ``0`` (left) to ``1`` (right), or None when it is not such a number."""
    try:
        f = float(value) if value is not None else math.nan
    except ValueError:
        return None
    return f if 0.0 <= f <= 1.0 else None


def press_count(value: str | None) -> int | None:
    """How many presses a request stands for (1 when absent), or None when not an integer in 1..MAX_COUNT."""
    if value is None:
        return 1
    return int(value) if value.isdigit() and 1 <= int(value) <= MAX_COUNT else None


def step_number(value: str | None) -> int | None:
    """A 1-based step number from a deep link, or None when absent or not a positive integer."""
    return int(value) if value is not None and value.isdigit() and int(value) >= 1 else None


class KeyTimeline(Protocol):
    """What the keys move: a playhead (the dashboard's :class:`~guider_viz.dashboard.timeline.Timeline`)."""

    @property
    def t_ns(self) -> int: ...

    def toggle(self) -> None: ...

    def step(self, which: str, count: int = 1) -> None: ...

    def seek(self, t_ns: int) -> None: ...


class KeyPanel(Protocol):
    """What the keys label and the plots map (the dashboard's :class:`~guider_viz.dashboard.step_panel.StepPanel`)."""

    def label(self, action: str) -> None: ...

    def choose_target(self, rank: int) -> None: ...

    def time_in_plot(self, title: str, fraction: float) -> int | None: ...


class TabKeys:
    """Runs a tab's requests: a key (``key=``, ``count=`` presses of a move), a click in a belief plot
    (``plot=TITLE&x=F``), a deep link (``open=1``).

    The parts are looked up at each request (the tab replaces them when it shows another recording):
    ``timeline()`` and ``panel()`` return the current ones or None; ``open_(name, step)`` shows recording
    ``name`` at 1-based ``step`` and returns a message.
    """

    def __init__(
        self,
        timeline: Callable[[], KeyTimeline | None],
        panel: Callable[[], KeyPanel | None],
        open_: Callable[[str, int | None], str],
    ) -> None:
        self._timeline = timeline
        self._panel = panel
        self._open = open_
        self._lock = threading.Lock()  # one request at a time per tab, in the order they come

    def __call__(self, params: Mapping[str, str]) -> str:
        with self._lock:
            if "key" in params:
                count = press_count(params.get("count"))
                return self.key(params["key"], count) if count is not None else f"count must be 1 to {MAX_COUNT}"
            if "plot" in params:
                return self.plot(params["plot"], plot_fraction(params.get("x")))
            if params.get("open") == "1":
                name = params.get("recording")
                if not name:
                    return "the link names no recording"
                return self._open(name, step_number(params.get("step")))
            return "nothing asked"

    def key(self, key: str, count: int = 1) -> str:
        """Do what ``key`` (a name of :data:`KEYS`) stands for; a move ``count`` times (with one seek)."""
        timeline, panel = self._timeline(), self._panel()
        if key not in KEYS:
            return f"no shortcut for {key!r}"
        if timeline is None or panel is None:
            return "no recording shown"
        moves = {"left": "◀ frame", "right": "frame ▶", "[": "◀ event", "]": "event ▶"}
        if key == "space":
            timeline.toggle()
        elif key in moves:
            timeline.step(moves[key], count)
        elif key in ("shift+left", "shift+right"):
            timeline.seek(timeline.t_ns + (1 if key == "shift+right" else -1) * count * 1_000_000_000)
        elif key == "t":
            panel.label("trigger here")
        elif key == "g":
            panel.label("first grasp here")
        elif key == "z":
            panel.label("undo")
        elif key == "a":
            suggested = getattr(panel, "suggested", None)  # the step panel's suggested labels (none in compare)
            if suggested is None:
                return "no suggestions here"
            suggested.accept()
        else:
            panel.choose_target(int(key))
        return "ok"

    def plot(self, title: str, fraction: float | None) -> str:
        """Move the playhead to the time under a click at ``fraction`` across the plot titled ``title``."""
        timeline, panel = self._timeline(), self._panel()
        if timeline is None or panel is None:
            return "no recording shown"
        if fraction is None:
            return "a click in the plot needs x between 0 and 1"
        t_ns = panel.time_in_plot(title, fraction)
        if t_ns is None:
            return f"no plot {title!r} with a belief to click in"
        timeline.seek(t_ns)
        return "ok"
