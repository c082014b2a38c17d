"""The p_k(t) plot of the active step (uPlot in the GUI panel) with a cursor at the playhead."""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as uplot

from guider_viz.types import BeliefTrace

_MAX_POINTS = 400  # samples per series sent to the browser


def _hex(rgb: np.ndarray) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


class BeliefPlot:
    """One uPlot whose series are the candidates' probabilities over time since t_s."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self._gui = gui
        self._plot: viser.GuiUplotHandle | None = None
        self._times_s = np.zeros(0)
        self._rows = np.zeros((0, 0))
        self._start_ns = 0
        self._key: tuple | None = None

    def show(self, trace: BeliefTrace | None, start_ns: int, colors: np.ndarray, names: list[str]) -> None:
        """Plot ``trace`` (None: remove the plot); series colours and names per candidate."""
        key = None if trace is None else (id(trace), start_ns)
        if key == self._key:
            return
        self._key = key
        if self._plot is not None:
            self._plot.remove()
            self._plot = None
        if trace is None or trace.probabilities.shape[1] == 0:
            return
        keep = np.unique(np.linspace(0, len(trace.times_ns) - 1, min(_MAX_POINTS, len(trace.times_ns))).astype(int))
        self._times_s = (trace.times_ns[keep] - start_ns) / 1e9
        self._rows = trace.probabilities[keep]
        self._start_ns = start_ns
        series = [uplot.Series(label="t − t_s (s)")]
        series += [uplot.Series(label=n, stroke=_hex(c), width=1.5) for n, c in zip(names, colors)]
        series.append(uplot.Series(label="now", stroke="#ff0000", width=1.0))
        self._plot = self._gui.add_uplot(self._data(self._times_s[0]), tuple(series), title="p_k(t) of this step",
                                         scales={"y": uplot.Scale(auto=False, range=(0.0, 1.0))}, aspect=1.6)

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
        if self._plot is not None and len(self._times_s):
            self._plot.data = self._data(float(np.clip((t_ns - self._start_ns) / 1e9, self._times_s[0], self._times_s[-1])))
