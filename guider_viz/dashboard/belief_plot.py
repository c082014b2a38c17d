"""The p_k(t) plot of the active step (uPlot in the GUI panel) with a cursor at the playhead.

The plot lives in the step panel's folder at a fixed place (so it goes with its
recording and never moves the widgets around it); its x axis is seconds since
t_s, not clock time. It is a timeline too: the step's events (t0, t_s, TCP,
t_g) are vertical lines on it, its x range is fixed (so a click's place across
the plot, which the page's script sends, maps to a time: :meth:`BeliefPlot.time_at`)
and uPlot's drag-to-zoom is off.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import viser
import viser.uplot as uplot

from guider_viz.types import BeliefTrace

_MAX_POINTS = 400  # samples per series sent to the browser


def _hex(rgb: np.ndarray) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


_Y = uplot.Scale(auto=False, range=(0.0, 1.0))
_ASPECT = 1.6
_TITLE = "p_k(t) of this step"
_NO_DRAG = uplot.Cursor(drag=uplot.Cursor_Drag(x=False, y=False, setScale=False))
#: The vertical lines, in this order after the "now" cursor: the step's events and their colours.
MARKERS = {"t0": "#888888", "t_s": "#222222", "TCP": "#2ca02c", "t_g": "#9467bd"}


def _empty(note: str) -> tuple[tuple[np.ndarray, ...], tuple[uplot.Series, ...], str]:
    """Data, series and title of a plot with nothing to show yet (why: ``note``)."""
    return (np.zeros(1), np.full(1, np.nan)), (uplot.Series(label="t − t_s (s)"), uplot.Series(label="–")), f"{note}"


class BeliefPlot:
    """One uPlot whose series are the candidates' probabilities over time since t_s, inside ``folder``.

    ``title`` names the plot (it starts with "p_k(t)", which is how the page's script knows a belief plot).
    """

    def __init__(
        self, gui: viser.GuiApi, folder: viser.GuiFolderHandle, title: str = _TITLE, order: float | None = None
    ) -> None:
        """Made inside ``folder``'s ``with`` block, where it takes its place; later plots replace it there."""
        self._gui = gui
        self._folder = folder
        self.title = title
        # An empty plot holds the place (and the height) until there is a belief to show.
        self._plot: viser.GuiUplotHandle = self._add(*_empty(f"{title} (computing…)"), None, order)
        self._order = self._plot.order
        self._times_s = np.zeros(0)
        self._rows = np.zeros((0, 0))
        self._markers_s: list[float] = []  # one per MARKERS entry (NaN: not known)
        self._range_s = (0.0, 1.0)
        self._start_ns = 0
        self._key: tuple | None = None

    @property
    def order(self) -> float:
        return self._order

    def show(
        self,
        trace: BeliefTrace | None,
        start_ns: int,
        colors: np.ndarray,
        names: list[str],
        markers: Mapping[str, int | None] | None = None,
    ) -> None:
        """Plot ``trace`` (None: an empty plot while it is computed); series colours and names per candidate.

        ``markers`` maps names of :data:`MARKERS` to times (ns; None or absent: not drawn).
        """
        markers = markers or {}
        marks = tuple(markers.get(name) for name in MARKERS)
        key = None if trace is None else (id(trace), start_ns, marks)
        if key == self._key:
            return
        self._key = key
        if trace is None or trace.probabilities.shape[1] == 0:
            self._replace(*_empty(f"{self.title} ({'computing…' if trace is None else 'no candidates'})"), None)
            self._times_s = np.zeros(0)
            return
        keep = np.unique(np.linspace(0, len(trace.times_ns) - 1, min(_MAX_POINTS, len(trace.times_ns))).astype(int))
        self._times_s = (trace.times_ns[keep] - start_ns) / 1e9
        self._rows = trace.probabilities[keep]
        self._start_ns = start_ns
        self._markers_s = [np.nan if t is None else (t - start_ns) / 1e9 for t in marks]
        known = [m for m in self._markers_s if np.isfinite(m)]
        low, high = min([self._times_s[0], *known]), max([self._times_s[-1], *known])
        self._range_s = (float(low), float(high) if high > low else float(low) + 1.0)
        series = [uplot.Series(label="t − t_s (s)")]
        series += [uplot.Series(label=n, stroke=_hex(c), width=1.5) for n, c in zip(names, colors)]
        series.append(uplot.Series(label="now", stroke="#ff0000", width=1.0))
        series += [
            uplot.Series(label=name, stroke=color, width=1.0, dash=(4.0, 3.0)) for name, color in MARKERS.items()
        ]
        self._replace(self._data(self._times_s[0]), tuple(series), self.title, self._range_s)

    def time_at(self, fraction: float) -> int | None:
        """The time (ns) at ``fraction`` (0 to 1) across the plot's x range, or None while it shows no belief."""
        if not len(self._times_s):
            return None
        low, high = self._range_s
        return self._start_ns + int(round((low + fraction * (high - low)) * 1e9))

    def _add(
        self,
        data: tuple[np.ndarray, ...],
        series: tuple[uplot.Series, ...],
        title: str,
        x_range: tuple[float, float] | None,
        order: float | None,
    ) -> viser.GuiUplotHandle:
        x = uplot.Scale(time=False) if x_range is None else uplot.Scale(time=False, auto=False, range=x_range)
        return self._gui.add_uplot(
            data, series, title=title, scales={"x": x, "y": _Y}, aspect=_ASPECT, cursor=_NO_DRAG, order=order
        )

    def _replace(
        self,
        data: tuple[np.ndarray, ...],
        series: tuple[uplot.Series, ...],
        title: str,
        x_range: tuple[float, float] | None,
    ) -> None:
        """A new plot in the old one's place (series cannot change in place)."""
        self._plot.remove()
        with self._folder:
            self._plot = self._add(data, series, title, x_range, self._order)

    def remove(self) -> None:
        self._plot.remove()

    def _data(self, cursor_s: float) -> tuple[np.ndarray, ...]:
        """x, the candidates' rows, then one vertical line (0 to 1 at its x, NaN elsewhere) per line drawn.

        Each line adds two samples at its x; there the candidates hold their previous value (NaN
        outside the belief's time span).
        """
        lines = [cursor_s, *self._markers_s]
        times, rows = self._times_s, self._rows
        extra_x = np.repeat(np.nan_to_num(np.asarray(lines, float), nan=times[0]), 2)
        before = np.clip(np.searchsorted(times, extra_x, side="right") - 1, 0, len(times) - 1)
        extra_rows = rows[before].astype(float)
        extra_rows[(extra_x < times[0]) | (extra_x > times[-1])] = np.nan
        x = np.concatenate([times, extra_x])
        all_rows = np.concatenate([rows, extra_rows])
        verticals = np.full((len(lines), len(x)), np.nan)
        for k, value in enumerate(lines):
            if np.isfinite(value):
                verticals[k, len(times) + 2 * k : len(times) + 2 * k + 2] = (0.0, 1.0)
        order = np.argsort(x, kind="stable")
        return (x[order], *all_rows[order].T, *verticals[:, order])

    def set_cursor(self, t_ns: int) -> None:
        """Move the red cursor to ``t_ns``."""
        if len(self._times_s):
            low, high = self._range_s
            self._plot.data = self._data(float(np.clip((t_ns - self._start_ns) / 1e9, low, high)))
