"""The p_k(t) plot of the active step (uPlot in the GUI panel) with a cursor at the playhead.

The plot lives in the step panel's folder at a fixed place (so it goes with its
recording and never moves the widgets around it); its x axis is seconds since
t_s, not clock time.
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as uplot

from guider_viz.types import BeliefTrace

_MAX_POINTS = 400  # samples per series sent to the browser


def _hex(rgb: np.ndarray) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


_SCALES = {"x": uplot.Scale(time=False), "y": uplot.Scale(auto=False, range=(0.0, 1.0))}
_ASPECT = 1.6
_TITLE = "p_k(t) of this step"


def _empty(note: str) -> tuple[tuple[np.ndarray, ...], tuple[uplot.Series, ...], str]:
    """Data, series and title of a plot with nothing to show yet (why: ``note``)."""
    return (np.zeros(1), np.full(1, np.nan)), (uplot.Series(label="t − t_s (s)"), uplot.Series(label="–")), f"{_TITLE} ({note})"


class BeliefPlot:
    """One uPlot whose series are the candidates' probabilities over time since t_s, inside ``folder``."""

    def __init__(self, gui: viser.GuiApi, folder: viser.GuiFolderHandle) -> None:
        """Made inside ``folder``'s ``with`` block, where it takes its place; later plots replace it there."""
        self._gui = gui
        self._folder = folder
        # An empty plot holds the place (and the height) until there is a belief to show.
        self._plot: viser.GuiUplotHandle = self._add(*_empty("computing…"), None)
        self._order = self._plot.order
        self._times_s = np.zeros(0)
        self._rows = np.zeros((0, 0))
        self._start_ns = 0
        self._key: tuple | None = None

    def show(self, trace: BeliefTrace | None, start_ns: int, colors: np.ndarray, names: list[str]) -> None:
        """Plot ``trace`` (None: an empty plot while it is computed); series colours and names per candidate."""
        key = None if trace is None else (id(trace), start_ns)
        if key == self._key:
            return
        self._key = key
        if trace is None or trace.probabilities.shape[1] == 0:
            self._replace(*_empty("computing…" if trace is None else "no candidates"))
            self._times_s = np.zeros(0)
            return
        keep = np.unique(np.linspace(0, len(trace.times_ns) - 1, min(_MAX_POINTS, len(trace.times_ns))).astype(int))
        self._times_s = (trace.times_ns[keep] - start_ns) / 1e9
        self._rows = trace.probabilities[keep]
        self._start_ns = start_ns
        series = [uplot.Series(label="t − t_s (s)")]
        series += [uplot.Series(label=n, stroke=_hex(c), width=1.5) for n, c in zip(names, colors)]
        series.append(uplot.Series(label="now", stroke="#ff0000", width=1.0))
        self._replace(self._data(self._times_s[0]), tuple(series), _TITLE)

    def _add(self, data: tuple[np.ndarray, ...], series: tuple[uplot.Series, ...], title: str,
             order: float | None) -> viser.GuiUplotHandle:
        return self._gui.add_uplot(data, series, title=title, scales=_SCALES, aspect=_ASPECT, order=order)

    def _replace(self, data: tuple[np.ndarray, ...], series: tuple[uplot.Series, ...], title: str) -> None:
        """A new plot in the old one's place (series cannot change in place)."""
        self._plot.remove()
        with self._folder:
            self._plot = self._add(data, series, title, self._order)

    def _data(self, cursor_s: float) -> tuple[np.ndarray, ...]:
        at = int(np.searchsorted(self._times_s, cursor_s))
        x = np.insert(self._times_s, at, [cursor_s, cursor_s])
        before = self._rows[max(at - 1, 0)]
        rows = np.insert(self._rows, at, [before, before], axis=0)
        now = np.full(len(x), np.nan)
        now[at], now[at + 1] = 0.0, 1.0
        return (x, *rows.T, now)

    def set_cursor(self, t_ns: int) -> None:
        """Move the red cursor to ``t_ns``."""
        if len(self._times_s):
            self._plot.data = self._data(float(np.clip((t_ns - self._start_ns) / 1e9, self._times_s[0], self._times_s[-1])))
