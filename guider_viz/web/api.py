"""REST API under /api: recordings, their steps' labels and thumbnails, evaluations as background jobs, reports.

Recordings are named by opaque ids (from ``GET /api/recordings``), never by
paths. Instants are integer nanoseconds on the recording's clock sent as
decimal strings (``"trigger_ns": "1772445610800000000"``), because they exceed
2**53; responses add them as seconds since the recording's start
(``trigger_s``). Steps are named by index from 0 in paths and bodies; pages,
the dashboard, the CLI and error messages number them for people from 1
(index 0 is "step 1"). ``PUT .../labels`` replaces a step's labels, ``PATCH``
changes the fields sent (null clears one), each in one transaction; writing a
step that does not exist is 404 (never adds one). ``POST .../steps`` adds a
step at a trigger time (numbered by time; later steps move up), ``DELETE
.../steps/{index}`` deletes one (later steps move down). The label store
validates every write (422 with the reason, times in seconds since the
recording's start): times inside the recording, steps in time order without
overlap, targets inside the workspace. Labels are one annotator's: the
``X-Annotator`` header names them (default: the ``guider_viz_annotator`` cookie the
dashboard sets, else ``default``) on every labels and steps route; ``GET
.../agreement`` compares the annotators of a recording, and an evaluation
scores the adjudicated labels unless its body names an ``annotator`` (a
``reviewer``'s label decides the steps they labelled).
``POST /api/evaluations`` starts an evaluation and returns its id; poll
``GET /api/evaluations/{id}`` for progress, then download
``GET /api/reports/{id}/{csv|json|md|tex|html}``. Errors are
``{"error": message, "detail": ...}``; a query parameter an operation does not take is one (422), not ignored.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Header, Path, Query, Request
from fastapi.routing import APIRoute
from fastapi.openapi.utils import get_openapi
from starlette.responses import Response

from guider_viz.annotations import Target
from guider_viz.annotations.agreement import agreement
from guider_viz.annotations.store import DEFAULT_ANNOTATOR, annotator_name
from guider_viz.web.annotator_cookie import ANNOTATOR_COOKIE, cookie_annotator
from guider_viz.perception.products import PerceptionMode
from guider_viz.report import agreement as agreement_report
from guider_viz.report import figures
from guider_viz.web.errors import Invalid, NotFound
from guider_viz.web.labels import labels_view, opened, trigger_ns
from guider_viz.web.models import (
    AgreementOut,
    ErrorOut,
    Estimator,
    EvaluationIn,
    JobOut,
    LabelsIn,
    LabelsOut,
    RecordingDetail,
    RecordingSummary,
    ReportFormat,
    StepDeletedOut,
    StepIn,
    ThumbnailEvent,
)
from guider_viz.web.reports import figure_key
from guider_viz.web.views import detail_of, job_out, labels_out, summary_of

if TYPE_CHECKING:
    from guider_viz.web.app import WebState

MAX_STEP_INDEX = 100_000


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: {"model": ErrorOut} for code in codes}


def _known_query_parameters_only(request: Request) -> None:
    """Refuse (422) a query parameter the operation does not take: a misspelt one would otherwise change nothing."""
    route = request.scope.get("route")
    known = {p.alias for p in route.dependant.query_params} if isinstance(route, APIRoute) else set()
    unknown = sorted(set(request.query_params) - known)
    if unknown:
        names = ", ".join(repr(name[:40]) for name in unknown[:5]) + (" ..." if len(unknown) > 5 else "")
        raise Invalid(f"unknown query parameter {names}; this operation takes {sorted(known) or 'none'}")


router = APIRouter(
    prefix="/api",
    tags=["api"],
    responses=_errors(400, 401, 403, 413, 415, 422),
    dependencies=[Depends(_known_query_parameters_only)],
)
RecordingIdPath = Path(description="an opaque recording id from GET /api/recordings", max_length=64)
StepPath = Path(ge=0, le=MAX_STEP_INDEX, description="step index, from 0")
JobIdPath = Path(description="an evaluation id from POST /api/evaluations", max_length=64)
SVG: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/svg+xml": {"schema": {"type": "string"}}}, "description": "an SVG figure"}
}
AnnotatorHeader = Header(
    None,
    alias="X-Annotator",
    max_length=64,
    description=f"whose labels (default: the browser's {ANNOTATOR_COOKIE} cookie, else {DEFAULT_ANNOTATOR!r})",
)


def _annotator(request: Request, value: str | None) -> str:
    """The annotator a request names (422 for a bad name), else its browser's cookie's, else the default one."""
    if value is not None:
        return annotator_name(value)
    return cookie_annotator(request.cookies.get(ANNOTATOR_COOKIE)) or DEFAULT_ANNOTATOR


def _web(request: Request) -> WebState:
    return request.app.state.web


def _step_values(body: LabelsIn, fields: set[str]) -> dict[str, Any]:
    """The step attributes to write from a request body (only ``fields``), in the store's types."""
    values: dict[str, Any] = {}
    for name in fields:
        value = getattr(body, name)
        if name in ("trigger_ns", "first_grasp_ns") and value is not None:
            value = int(value)
        elif name == "target" and value is not None:
            value = Target(tuple(value.point_base), value.candidate_id, value.object_name)
        values[name] = value
    return values


# -- routes --------------------------------------------------------------------------------------------------------


@router.get("/recordings", response_model=list[RecordingSummary], summary="List the recordings of the folder")
def list_recordings(
    request: Request,
    scenario: list[Annotated[str, Query(min_length=1, max_length=200)]] | None = Query(
        None, max_length=100, description="only recordings of these scenarios (repeat the parameter for several)"
    ),
):
    web = _web(request)
    summaries = [summary_of(web, e) for e in web.catalog.entries()]
    return [s for s in summaries if not scenario or s.scenario in scenario]


@router.get(
    "/recordings/{rid}",
    response_model=RecordingDetail,
    responses=_errors(404),
    summary="A recording: topics, steps with labels, metrics and links",
)
def get_recording(request: Request, rid: str = RecordingIdPath):
    web = _web(request)
    return detail_of(web, web.catalog.get(rid))


@router.get(
    "/recordings/{rid}/steps/{index}/thumbnails/{event}",
    response_class=Response,
    responses={
        **_errors(404, 409),
        200: {"content": {"image/jpeg": {"schema": {"type": "string"}}}, "description": "a JPEG of the colour frame"},
    },
    summary="The colour frame at a step's trigger or first grasp, as a JPEG thumbnail",
)
def get_thumbnail(
    request: Request,
    event: ThumbnailEvent,
    rid: str = RecordingIdPath,
    index: int = StepPath,
    annotator: str | None = AnnotatorHeader,
):
    web = _web(request)
    entry = web.catalog.get(rid)
    view = labels_view(entry, web.store, _annotator(request, annotator))
    t_ns = trigger_ns(opened(entry), view, index) if event == "trigger" else view.step(index).first_grasp_ns
    if t_ns is None:
        raise NotFound(f"step {index} has no {event.replace('_', ' ')} time")
    return Response(web.catalog.thumbnail(entry, t_ns), media_type="image/jpeg")


@router.get(
    "/recordings/{rid}/steps/{index}/belief.svg",
    response_class=Response,
    responses={**_errors(404, 409), **SVG},
    summary="Belief over time of a step, a panel per estimator, from its latest evaluation",
)
def get_belief_figure(
    request: Request,
    rid: str = RecordingIdPath,
    index: int = StepPath,
    estimator: list[Estimator] | None = Query(None, description="only these estimators' panels"),
):
    web = _web(request)
    entry = web.catalog.get(rid)
    job = web.jobs.latest_for(entry.id)
    found = [
        e
        for e in (job.results[entry.id] if job else ())
        if e.step_index == index and (not estimator or e.estimator in estimator)
    ]
    if not found or job is None:
        wanted = f" of {', '.join(estimator)}" if estimator else ""
        raise NotFound(f"step {index} of {entry.name} has no evaluation{wanted}; start one with POST /api/evaluations")
    key = figure_key("belief", job.id, entry.id, index, tuple(e.estimator for e in found))
    return Response(web.reports.figure(key, lambda: figures.belief_figure(found)), media_type="image/svg+xml")


@router.get(
    "/recordings/{rid}/steps/{index}/labels",
    response_model=LabelsOut,
    responses=_errors(404, 409),
    summary="A step's labels",
)
def get_labels(
    request: Request, rid: str = RecordingIdPath, index: int = StepPath, annotator: str | None = AnnotatorHeader
):
    web = _web(request)
    entry = web.catalog.get(rid)
    return labels_out(entry, labels_view(entry, web.store, _annotator(request, annotator)), index)


@router.get(
    "/recordings/{rid}/agreement",
    response_model=AgreementOut,
    responses=_errors(404, 409),
    summary="How far the annotators of a recording agree, step by step (kappa, time differences)",
)
def get_agreement(
    request: Request,
    rid: str = RecordingIdPath,
    reviewer: str | None = Query(None, max_length=64, description="whose label decides a step"),
):
    web = _web(request)
    entry = web.catalog.get(rid)
    info = opened(entry)
    result = agreement(
        {info.fingerprint: web.store.annotations(info.fingerprint)},
        None if reviewer is None else annotator_name(reviewer),
    )
    return agreement_report.data(result, {info.fingerprint: entry.name})


def _write(request: Request, rid: str, index: int, values: dict[str, Any], annotator: str | None) -> LabelsOut:
    web = _web(request)
    entry = web.catalog.get(rid)
    who = _annotator(request, annotator)
    web.labels.write(entry, index, values, who)
    return labels_out(entry, labels_view(entry, web.store, who), index)


@router.put(
    "/recordings/{rid}/steps/{index}/labels",
    response_model=LabelsOut,
    responses=_errors(404, 409),
    summary="Replace a step's labels (fields left out are cleared)",
)
def put_labels(
    request: Request,
    body: LabelsIn,
    rid: str = RecordingIdPath,
    index: int = StepPath,
    annotator: str | None = AnnotatorHeader,
):
    return _write(request, rid, index, _step_values(body, set(LabelsIn.model_fields)), annotator)


@router.patch(
    "/recordings/{rid}/steps/{index}/labels",
    response_model=LabelsOut,
    responses=_errors(404, 409),
    summary="Change some of a step's labels (null clears a field)",
)
def patch_labels(
    request: Request,
    body: LabelsIn,
    rid: str = RecordingIdPath,
    index: int = StepPath,
    annotator: str | None = AnnotatorHeader,
):
    return _write(request, rid, index, _step_values(body, body.model_fields_set), annotator)


@router.post(
    "/recordings/{rid}/steps",
    response_model=LabelsOut,
    status_code=201,
    responses=_errors(404, 409),
    summary="Add a step at a trigger time (numbered by time among the others)",
)
def add_step(request: Request, body: StepIn, rid: str = RecordingIdPath, annotator: str | None = AnnotatorHeader):
    web = _web(request)
    entry = web.catalog.get(rid)
    who = _annotator(request, annotator)
    step = web.labels.add(entry, int(body.trigger_ns), body.name, who)
    return labels_out(entry, labels_view(entry, web.store, who), step.index)


@router.delete(
    "/recordings/{rid}/steps/{index}",
    response_model=StepDeletedOut,
    responses=_errors(404, 409),
    summary="Delete a step and its labels (later steps move down one)",
)
def delete_step(
    request: Request, rid: str = RecordingIdPath, index: int = StepPath, annotator: str | None = AnnotatorHeader
):
    web = _web(request)
    entry = web.catalog.get(rid)
    who = _annotator(request, annotator)
    web.labels.delete(entry, index, who)
    return StepDeletedOut(recording_id=entry.id, index=index, step_count=labels_view(entry, web.store, who).step_count)


@router.post(
    "/evaluations",
    response_model=JobOut,
    status_code=202,
    responses=_errors(429),
    summary="Start evaluating recordings in the background",
)
def start_evaluation(request: Request, body: EvaluationIn):
    web = _web(request)
    if body.recordings is None:
        entries = web.catalog.entries()
    else:
        known = {e.id: e for e in web.catalog.entries()}
        unknown = [r for r in body.recordings if r not in known]
        if unknown:
            raise Invalid(f"unknown recording ids: {', '.join(unknown[:10])}")
        entries = [known[r] for r in dict.fromkeys(body.recordings)]
    if not entries:
        raise Invalid("there are no recordings to evaluate")
    config = replace(
        web.settings.evaluation, estimators=tuple(dict.fromkeys(body.estimators)), mode=PerceptionMode(body.mode)
    )
    config = replace(
        config,
        annotator=None if body.annotator is None else annotator_name(body.annotator),
        reviewer=None if body.reviewer is None else annotator_name(body.reviewer),
    )
    return job_out(web.jobs.submit(entries, config))


@router.get("/evaluations", response_model=list[JobOut], summary="Evaluations kept, newest first")
def list_evaluations(request: Request):
    return [job_out(j) for j in _web(request).jobs.jobs()]


@router.get(
    "/evaluations/{job_id}",
    response_model=JobOut,
    responses=_errors(404),
    summary="An evaluation's state, progress and errors",
)
def get_evaluation(request: Request, job_id: str = JobIdPath):
    return job_out(_web(request).jobs.get(job_id))


@router.get(
    "/reports/{job_id}/{fmt}",
    response_class=Response,
    summary="Download a finished evaluation's report",
    responses={
        **_errors(404, 409),
        200: {
            "description": "the report file",
            "content": {
                "text/csv": {"schema": {"type": "string"}},
                "application/json": {"schema": {"type": "object"}},
                "text/markdown": {"schema": {"type": "string"}},
                "application/x-tex": {"schema": {"type": "string"}},
                "text/html": {"schema": {"type": "string"}},
            },
        },
    },
)
def get_report(request: Request, fmt: ReportFormat, job_id: str = JobIdPath):
    web = _web(request)
    document = web.reports.document(web.jobs.finished(job_id), fmt)
    disposition = "inline" if fmt == "html" else "attachment"  # the HTML report opens in the browser
    return Response(
        document.content,
        media_type=document.media_type,
        headers={"Content-Disposition": f'{disposition}; filename="{document.filename}"'},
    )


@router.get(
    "/reports/{job_id}/figures/runtime.svg",
    response_class=Response,
    responses={**_errors(404, 409), **SVG},
    summary="Static pipeline runtime per stage beside the paper's",
)
def get_runtime_figure(request: Request, job_id: str = JobIdPath):
    web = _web(request)
    job = web.jobs.finished(job_id)
    return Response(
        web.reports.figure(figure_key("runtime", job.id), lambda: figures.runtime_figure(job.evaluations)),
        media_type="image/svg+xml",
    )


@router.get(
    "/reports/{job_id}/figures/distance/{estimator}.svg",
    response_class=Response,
    responses={**_errors(404, 409), **SVG},
    summary="Distance and normalised probability (the paper's Fig. 5)",
)
def get_distance_figure(request: Request, estimator: Estimator, job_id: str = JobIdPath):
    web = _web(request)
    job = web.jobs.finished(job_id)
    if estimator not in job.config.estimators:
        raise NotFound(f"evaluation {job.id} did not run {estimator}")
    svg = web.reports.figure(
        figure_key("distance", job.id, estimator), lambda: figures.distance_figure(job.evaluations, estimator)
    )
    return Response(svg, media_type="image/svg+xml")


def document_token(app: FastAPI) -> None:
    """Declare the bearer token in the app's OpenAPI schema (every operation needs it)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            schema.setdefault("components", {})["securitySchemes"] = {"token": {"type": "http", "scheme": "bearer"}}
            schema["security"] = [{"token": []}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
