"""Report documents and figures of finished evaluations, drawn when the job finishes and kept.

Tables come straight from :mod:`guider_viz.report.tables`; the HTML report is
:func:`guider_viz.report.write_report`'s, written once per job into a folder
of the app's and served as one file with its figures inlined. Figures are
:mod:`guider_viz.report.figures`' (saved by its ``save``, so they are the
report's own SVG), drawn under one lock (pyplot keeps global state) and kept
in memory. :meth:`Reports.prepare` draws all of a job's report (the HTML and
every figure the API serves) on the job's worker thread before the job says
it is done; a request draws only what was never drawn or was evicted (a
belief figure of a subset of the estimators, figures of many old jobs).
"""

from __future__ import annotations

import base64
import functools
import hashlib
import re
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path

from guider_viz.report import figures, tables, write_report
from guider_viz.report.writer import summary_json
from guider_viz.report.agreement import add_to_report
from guider_viz.web.jobs import Job
from guider_viz.workspace import Settings

#: How many rendered figures are kept in memory.
FIGURE_CACHE = 256
_FIGURE_SOURCE = re.compile(r'src="(figures/[A-Za-z0-9._-]+\.svg)"')
_pyplot = threading.Lock()


@dataclass(frozen=True)
class ReportFile:
    """A downloadable report document."""

    content: bytes
    media_type: str
    filename: str


_TABLES: dict[str, tuple[str, str, Callable[..., str]]] = {
    "csv": ("steps.csv", "text/csv; charset=utf-8", tables.steps_csv),
    "md": ("summary.md", "text/markdown; charset=utf-8", tables.markdown),
    "tex": ("tables.tex", "application/x-tex; charset=utf-8", tables.latex),
}


def figure_key(kind: str, job_id: str, *what: object) -> tuple[object, ...]:
    """The cache key of a figure: ``runtime``; ``distance``, estimator; ``belief``, recording id, step index,
    estimators (as the API builds them)."""
    return (kind, job_id, *what)


class Reports:
    """Report documents of jobs (HTML reports written under ``root``) and cached figures."""

    def __init__(self, root: Path, config_file: Path | None = None) -> None:
        """``config_file``: the settings file the jobs' configs were read from, which their reports name."""
        self.root = Path(root)
        self.config_file = config_file
        self._figures: OrderedDict[Hashable, bytes] = OrderedDict()
        self._lock = threading.Lock()
        self._writing: dict[str, threading.Lock] = {}

    def figure(self, key: Hashable, make: Callable[[], figures.plt.Figure]) -> bytes:
        """The SVG of the figure ``make`` draws, drawn the first time ``key`` (a repr-stable tuple) is asked for."""
        with self._lock:
            if key in self._figures:
                self._figures.move_to_end(key)
                return self._figures[key]
        stem = self.root / "figures" / hashlib.sha256(repr(key).encode()).hexdigest()[:24]
        with _pyplot:
            svg = figures.save(make(), stem)[1].read_bytes()
        with self._lock:
            self._figures[key] = svg
            while len(self._figures) > FIGURE_CACHE:
                self._figures.popitem(last=False)
        return svg

    def prepare(self, job: Job) -> None:
        """Draw every figure of ``job`` that the API serves, and write its HTML report."""
        evaluations = job.evaluations
        self.figure(figure_key("runtime", job.id), lambda: figures.runtime_figure(evaluations))
        for estimator in job.config.estimators:
            self.figure(
                figure_key("distance", job.id, estimator),
                functools.partial(figures.distance_figure, evaluations, estimator),
            )
        for entry_id, results in job.results.items():
            for index in dict.fromkeys(e.step_index for e in results):
                step = [e for e in results if e.step_index == index]
                self.figure(
                    figure_key("belief", job.id, entry_id, index, tuple(e.estimator for e in step)),
                    functools.partial(figures.belief_figure, step),
                )
        self._html(job)

    def document(self, job: Job, fmt: str) -> ReportFile:
        """Report ``fmt`` (csv, json, md, tex, html) of a finished job."""
        if fmt == "html":
            return ReportFile(self._html(job), "text/html; charset=utf-8", f"guider-viz-{job.id}-report.html")
        if fmt == "json":
            text = summary_json(job.evaluations, Settings(self.config_file, job.config))
            return ReportFile(text.encode(), "application/json", f"guider-viz-{job.id}-summary.json")
        name, media_type, make = _TABLES[fmt]
        return ReportFile(make(job.evaluations).encode(), media_type, f"guider-viz-{job.id}-{name}")

    def _html(self, job: Job) -> bytes:
        folder = self.root / job.id
        with self._lock:
            lock = self._writing.setdefault(job.id, threading.Lock())
        with lock:
            if not (folder / "report.html").exists():
                with _pyplot:
                    write_report(job.evaluations, folder, Settings(self.config_file, job.config))
                if job.agreement is not None:
                    add_to_report(
                        folder, job.agreement, {e.info.fingerprint: e.name for e in job.entries if e.info is not None}
                    )
        page = (folder / "report.html").read_text()

        def inline(match: re.Match[str]) -> str:
            data = base64.b64encode((folder / match[1]).read_bytes()).decode()
            return f'src="data:image/svg+xml;base64,{data}"'

        return _FIGURE_SOURCE.sub(inline, page).encode()
