"""Write a whole evaluation report into one folder.

steps.csv      one row per step and estimator
summary.json   the settings that produced it (with the guider-viz version), aggregates per scenario, per
               estimator and overall, stage runtimes, the paper's figures
summary.md     the same as Markdown tables
tables.tex     booktabs tables shaped like the paper's Tables I and II
comparison.md  per estimator: accuracy at 25/50/75/90 % of the approach, mean TCP and stability
figures/       belief over time per step (a panel per estimator), distance figure, runtime per stage (PNG + SVG)
report.html    the tables and figures on one page, and the settings
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

from guider_viz import __version__
from guider_viz.engines.base import Engine, LocalEngine
from guider_viz.evaluation import StepEvaluation
from guider_viz.report import comparison, figures, tables

if TYPE_CHECKING:
    from guider_viz.workspace import Settings


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _html_table(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "<p>No steps.</p>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in rows[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in r.values()) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _settings_rows(document: dict[str, Any], prefix: str = "") -> list[dict[str, str]]:
    """The settings document as (dotted name, value) rows, nested tables flattened."""
    rows = []
    for key, value in document.items():
        if isinstance(value, dict) and value:
            rows.extend(_settings_rows(value, f"{prefix}{key}."))
        else:
            rows.append({"setting": f"{prefix}{key}", "value": json.dumps(value)})
    return rows


def settings_document(settings: Settings | None) -> dict[str, Any]:
    """What a report records of the settings that produced it (the guider-viz version only, without them)."""
    return settings.document() if settings is not None else {"guider_viz_version": __version__}


def summary_json(evaluations: Sequence[StepEvaluation], settings: Settings | None) -> str:
    """summary.json: the settings, then the aggregates of :func:`guider_viz.report.tables.summary`."""
    return json.dumps({"settings": settings_document(settings), **tables.summary(evaluations)}, indent=1)


def _belief_figure(evaluations: list[StepEvaluation], stem: Path) -> Path:
    """One step's belief figure saved; returns its SVG (an engine task: at module level, so that it pickles)."""
    return figures.save(figures.belief_figure(evaluations), stem)[1]


def figure_count(evaluations: Sequence[StepEvaluation]) -> int:
    """How many figures :func:`write_report` draws for ``evaluations`` (a belief figure per step, a distance figure
    per estimator, the runtime figure when there are stage timings): the total of its progress."""
    steps = {(e.recording, e.step_index) for e in evaluations}
    estimators = {e.estimator for e in evaluations}
    return len(steps) + len(estimators) + (1 if tables.stage_medians(evaluations) else 0)


def write_report(
    evaluations: Sequence[StepEvaluation],
    out: Path,
    settings: Settings | None = None,
    progress: Callable[[], None] | None = None,
    engine: Engine | None = None,
) -> Path:
    """Write every report file into ``out``; returns the path of report.html.

    ``settings`` (what produced ``evaluations``) go into summary.json and report.html; without them the
    report records the guider-viz version only. ``progress`` is called after each figure (most of the time
    goes there: see :func:`figure_count`); ``engine`` draws the steps' belief figures (default: inline).
    """
    tick = progress or (lambda: None)
    out.mkdir(parents=True, exist_ok=True)
    figure_dir = out / "figures"
    document = settings_document(settings)
    _write(out / "steps.csv", tables.steps_csv(evaluations))
    _write(out / "summary.json", summary_json(evaluations, settings))
    _write(out / "summary.md", tables.markdown(evaluations))
    _write(out / "tables.tex", tables.latex(evaluations))
    accuracy = comparison.comparison_rows([e.metrics for e in evaluations])
    _write(out / "comparison.md", comparison.markdown({"this run": accuracy}))
    estimators = list(dict.fromkeys(e.estimator for e in evaluations))
    steps: dict[tuple[str, int], list[StepEvaluation]] = {}
    for e in evaluations:
        steps.setdefault((e.recording, e.step_index), []).append(e)
    tasks = [
        (mine, figure_dir / f"belief_{_slug(recording)}_step{index + 1}") for (recording, index), mine in steps.items()
    ]
    svgs = (engine or LocalEngine()).map(_belief_figure, tasks, done=lambda _: tick())
    belief_images = [(mine[0], svg.relative_to(out)) for (mine, _), svg in zip(tasks, svgs)]
    distance = []
    for name in estimators:
        distance.append(
            figures.save(figures.distance_figure(evaluations, name), figure_dir / f"distance_{_slug(name)}")[1]
        )
        tick()
    runtime = None
    if tables.stage_medians(evaluations):
        runtime = figures.save(figures.runtime_figure(evaluations), figure_dir / "runtime_per_stage")[1]
        tick()
    sections = [
        f"<p><strong>{html.escape(tables.NO_STEPS)}</strong></p>" if not evaluations else "",
        "<h2>Comparison</h2><p>Cells are mean / median over the scored steps.</p>",
        _html_table(tables.comparison_rows(evaluations)),
        "<h2>Accuracy over normalised time</h2><p>Share of scored steps predicted correctly at 25 / 50 / 75 / 90 % "
        "of the approach [t_s, t_g]; means over the scored steps.</p>",
        _html_table(comparison.formatted_rows(accuracy)),
        "<h2>Steps</h2>",
        _html_table([{k: str(v) for k, v in r.items()} for r in tables.step_rows(evaluations)]),
        "<h2>Runtime per stage</h2>",
        f'<img src="{runtime.relative_to(out)}" alt="runtime per stage">' if runtime else "<p>No stage timings.</p>",
        "<h2>Distance and normalised probability (Fig. 5)</h2>",
        "".join(f'<img src="{p.relative_to(out)}" alt="distance figure">' for p in distance),
        "<h2>Belief over time, per step (one panel per estimator)</h2>",
        "".join(
            f'<figure><img src="{src}" alt="belief"><figcaption>{html.escape(e.recording)} · '
            f"{html.escape(e.step)}</figcaption></figure>"
            for e, src in belief_images
        ),
        "<h2>Settings</h2><p>What produced this report (also in summary.json).</p>",
        f'<div id="settings">{_html_table(_settings_rows(document))}</div>',
    ]
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>guider-viz report</title><style>"
        "body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;font-size:12px}"
        "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}th{background:#f3f3f3}"
        "img{max-width:100%}figure{display:inline-block;margin:4px;width:48%}</style></head><body>"
        "<h1>guider-viz evaluation report</h1>" + "".join(sections) + "</body></html>"
    )
    _write(out / "report.html", page)
    return out / "report.html"
