"""HTML pages (server-rendered Jinja2 templates in ``web/``): the trial list, a trial, the report.

The pages show what the API returns (the same response models), colour-coded
against the paper's thresholds; sorting, filtering, starting evaluations and
editing labels are vanilla JavaScript in ``static/app.js`` calling the API.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, Query, Request
from starlette.responses import Response

from guider_viz.intent import ESTIMATOR_NAMES
from guider_viz.metrics import TCP_WITHIN_NS
from guider_viz.report import tables
from guider_viz.web.models import MetricsOut, RecordingDetail
from guider_viz.web.templating import templates
from guider_viz.web.views import detail_of, job_out

router = APIRouter(include_in_schema=False)

#: Colour thresholds: TCP within the paper's 8 s is good; stability from 90 % good, below 50 % bad.
TCP_GOOD_S = TCP_WITHIN_NS / 1e9
STABILITY_GOOD = 0.9
STABILITY_BAD = 0.5
DEFAULT_ESTIMATOR = "guider"


def tcp_grade(m: MetricsOut) -> str:
    """The colour class of a TCP: good within 8 s, warn beyond, bad when never confident, na when unscored."""
    if m.status != "ok":
        return "na"
    if m.tcp_s is None:
        return "bad"  # never confident
    return "good" if m.tcp_s <= TCP_GOOD_S else "warn"


def stability_grade(m: MetricsOut) -> str:
    """The colour class of a prediction stability (good, warn, bad; na when unscored)."""
    if m.stability is None:
        return "na" if m.status != "ok" else "bad"
    return "good" if m.stability >= STABILITY_GOOD else "warn" if m.stability >= STABILITY_BAD else "bad"


def within_grade(m: MetricsOut) -> str:
    """Good when the target is among the candidates, bad when not, na when unknown."""
    return "na" if m.target_within is None else "good" if m.target_within else "bad"


def since_start(t_ns: str | None, start_ns: str | None) -> str:
    """Exact seconds from the recording's start to ``t_ns`` (ns strings), as the label form shows them."""
    if t_ns is None or start_ns is None:
        return ""
    delta = int(t_ns) - int(start_ns)
    whole, fraction = divmod(abs(delta), 10**9)
    return ("-" if delta < 0 else "") + f"{whole}.{fraction:09d}".rstrip("0").rstrip(".")


templates.env.filters["since"] = since_start
templates.env.globals.update(
    tcp_grade=tcp_grade,
    stability_grade=stability_grade,
    within_grade=within_grade,
    tcp_good_s=TCP_GOOD_S,
    stability_good=STABILITY_GOOD,
    stability_bad=STABILITY_BAD,
)


@dataclass(frozen=True)
class StepRow:
    """One step in the trial list: its name and its metrics for the chosen estimator (None: not evaluated)."""

    index: int
    name: str
    metrics: MetricsOut | None


@dataclass(frozen=True)
class TrialRow:
    """One trial in the list, with its steps and the sort keys of its metric columns."""

    detail: RecordingDetail
    steps: tuple[StepRow, ...]

    @property
    def mean_tcp(self) -> float | None:
        return _mean([s.metrics.tcp_s for s in self.steps if s.metrics])

    @property
    def mean_stability(self) -> float | None:
        return _mean([s.metrics.stability for s in self.steps if s.metrics])

    @property
    def within(self) -> int:
        return sum(bool(s.metrics and s.metrics.target_within) for s in self.steps)


def _mean(values: list[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return sum(present) / len(present) if present else None


def _evaluated(details: list[RecordingDetail]) -> list[str]:
    """The estimators with metrics on these recordings, in the order they were run."""
    return list(dict.fromkeys(m.estimator for d in details for s in d.steps for m in s.metrics))


def _choose(names: list[str], wanted: str | None) -> str | None:
    """The estimator to show: the one asked for, else GUIDER, else the first evaluated (None: nothing is)."""
    if wanted in names:
        return wanted
    return DEFAULT_ESTIMATOR if DEFAULT_ESTIMATOR in names else (names[0] if names else None)


def _page(request: Request, template: str, context: dict[str, Any]) -> Response:
    return templates.TemplateResponse(request, template, context)


@router.get("/")
def trial_list(
    request: Request,
    scenario: str | None = Query(None, max_length=200),
    estimator: str | None = Query(None, max_length=64),
) -> Response:
    """The trial list: every recording with its labels and, once evaluated, its metrics per step."""
    web = request.app.state.web
    scenario, estimator = scenario or None, estimator or None  # an empty choice of a form means "all" / default
    details = [detail_of(web, e) for e in web.catalog.entries()]
    scenarios = sorted({d.scenario for d in details if d.scenario})
    shown = [d for d in details if scenario is None or d.scenario == scenario]
    evaluated = _evaluated(details)
    chosen = _choose(evaluated, estimator)
    rows = [
        TrialRow(
            d,
            tuple(
                StepRow(
                    s.index,
                    s.labels.name or f"step {s.index + 1}",
                    next((m for m in s.metrics if m.estimator == chosen), None),
                )
                for s in d.steps
            ),
        )
        for d in shown
    ]
    return _page(
        request,
        "trials.html",
        {
            "rows": rows,
            "scenarios": scenarios,
            "scenario": scenario,
            "estimator": chosen,
            "evaluated": evaluated,
            "estimators": ESTIMATOR_NAMES,
            "openable": [d.id for d in shown if d.error is None],
        },
    )


@router.get("/recordings/{rid}")
def trial_page(request: Request, rid: str) -> Response:
    """One trial: per step its thumbnails, labels (with a form), metrics and belief figure."""
    web = request.app.state.web
    return _page(request, "trial.html", {"d": detail_of(web, web.catalog.get(rid)), "estimators": ESTIMATOR_NAMES})


@router.get("/report")
def report_page(request: Request, job: str | None = Query(None, max_length=64)) -> Response:
    """The comparison tables and figures of an evaluation (the latest by default), with downloads."""
    web = request.app.state.web
    chosen = web.jobs.finished(job) if job else web.jobs.latest_finished()
    context: dict[str, Any] = {
        "job": None,
        "jobs": [job_out(j) for j in web.jobs.jobs()],
        "estimators": ESTIMATOR_NAMES,
        "openable": [e.id for e in web.catalog.entries() if e.error is None],
    }
    if chosen is not None:
        context.update(
            job=job_out(chosen),
            comparison=tables.comparison_rows(chosen.evaluations),
            steps=tables.step_rows(chosen.evaluations),
            evaluated=list(chosen.config.estimators),
        )
    return _page(request, "report.html", context)
