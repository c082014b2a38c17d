"""Records -> the API's response models: what the REST routes return and the pages render.

Instants become decimal strings of nanoseconds plus seconds since the recording's start; metrics become
seconds; steps carry the links to their thumbnails, belief figures and the 3D dashboard.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import TYPE_CHECKING, get_args
from urllib.parse import urlencode

from guider_viz.evaluation import StepEvaluation
from guider_viz.web.catalog import CatalogEntry, RecordingInfo
from guider_viz.web.jobs import Job
from guider_viz.web.labels import LabelsView, labels_view, opened, trigger_ns
from guider_viz.web.models import (
    CompletenessOut,
    EvaluationRef,
    JobErrorOut,
    JobOut,
    LabelsOut,
    MetricsOut,
    ProgressOut,
    RecordingDetail,
    RecordingSummary,
    ReportFormat,
    StepOut,
    TargetModel,
    ThumbnailEvent,
    TopicOut,
)

if TYPE_CHECKING:
    from guider_viz.web.app import WebState

REPORT_FORMATS: tuple[ReportFormat, ...] = get_args(ReportFormat)


def _ns(t_ns: int | None) -> str | None:
    return None if t_ns is None else str(t_ns)


def _relative_s(info: RecordingInfo, t_ns: int | None) -> float | None:
    return None if t_ns is None else (t_ns - info.start_ns) / 1e9


def _seconds(ns: int | None) -> float | None:
    return None if ns is None else ns / 1e9


def labels_out(entry: CatalogEntry, view: LabelsView, index: int) -> LabelsOut:
    """Step ``index``'s labels as the API returns them."""
    info, step = opened(entry), view.step(index)
    target = step.target
    return LabelsOut(
        recording_id=entry.id,
        index=index,
        source=view.source,
        name=step.name,
        trigger_ns=_ns(step.trigger_ns),
        trigger_s=_relative_s(info, step.trigger_ns),
        first_grasp_ns=_ns(step.first_grasp_ns),
        first_grasp_s=_relative_s(info, step.first_grasp_ns),
        target=None
        if target is None
        else TargetModel(
            point_base=list(target.point_base), candidate_id=target.candidate_id, object_name=target.object_name
        ),
        missing=list(step.missing),
    )


def metrics_out(e: StepEvaluation) -> MetricsOut:
    """One step's metrics for one estimator, in seconds."""
    m = e.metrics
    return MetricsOut(
        estimator=e.estimator,
        mode=e.mode.value,
        status=m.status.value,
        missing=[label.value for label in m.missing],
        target_within=m.target_within,
        tcp_s=_seconds(m.tcp_ns),
        rtcp_s=_seconds(m.rtcp_ns),
        stability=m.stability,
        human_time_s=_seconds(m.human_time_ns),
        runtime_s=m.runtime_s,
    )


def summary_of(web: WebState, entry: CatalogEntry, view: LabelsView | None = None) -> RecordingSummary:
    """A recording in the list: scenario, trial, duration, steps, label completeness (or its error)."""
    if entry.info is None:
        return RecordingSummary(
            id=entry.id,
            name=entry.name,
            scenario=None,
            trial=None,
            duration_s=None,
            step_count=0,
            labels=None,
            error=entry.error,
        )
    view = view or labels_view(entry, web.store)
    completeness = CompletenessOut(
        source=view.source,
        fields_set=view.fields_set,
        fields_total=4 * view.step_count,
        complete_steps=view.complete_steps,
        steps=view.step_count,
    )
    return RecordingSummary(
        id=entry.id,
        name=entry.name,
        scenario=view.scenario,
        trial=view.trial,
        duration_s=entry.info.duration_s,
        step_count=view.step_count,
        labels=completeness,
        error=None,
    )


def dashboard_link(web: WebState, entry: CatalogEntry, step: int | None = None) -> str | None:
    """The 3D dashboard's address showing this recording (and 0-based ``step``; the link numbers steps from 1)."""
    if web.dashboard_url is None:
        return None
    query = {"recording": entry.name} | ({} if step is None else {"step": step + 1})
    return f"{web.dashboard_url}/?{urlencode(query)}"


def detail_of(web: WebState, entry: CatalogEntry) -> RecordingDetail:
    """A recording with its topics and steps, each with labels, links and the latest evaluation's metrics."""
    info = entry.info
    if info is None:
        return RecordingDetail(
            **summary_of(web, entry).model_dump(),
            fingerprint=None,
            start_ns=None,
            end_ns=None,
            topics=[],
            steps=[],
            evaluation=None,
            dashboard_url=None,
        )
    view = labels_view(entry, web.store)
    summary = summary_of(web, entry, view)
    job = web.jobs.latest_for(entry.id)
    evaluated: dict[int, list[StepEvaluation]] = {}
    for e in job.results[entry.id] if job else ():
        evaluated.setdefault(e.step_index, []).append(e)
    base = f"/api/recordings/{entry.id}/steps"
    steps = []
    for i in range(view.step_count):
        labels = labels_out(entry, view, i)
        thumbnails: dict[ThumbnailEvent, str] = {}
        if trigger_ns(info, view, i) is not None:
            thumbnails["trigger"] = f"{base}/{i}/thumbnails/trigger"
        if labels.first_grasp_ns is not None:
            thumbnails["first_grasp"] = f"{base}/{i}/thumbnails/first_grasp"
        mine = evaluated.get(i, [])
        steps.append(
            StepOut(
                index=i,
                labels=labels,
                thumbnails=thumbnails,
                metrics=[metrics_out(e) for e in mine],
                belief_svg=f"{base}/{i}/belief.svg" if mine else None,
                dashboard_url=dashboard_link(web, entry, i),
            )
        )
    reference = None
    if job is not None:
        changed = web.store.version(info.fingerprint) > job.label_versions[entry.id]
        reference = EvaluationRef(job_id=job.id, labels_changed=changed)
    return RecordingDetail(
        **summary.model_dump(),
        fingerprint=info.fingerprint,
        start_ns=_ns(info.start_ns),
        end_ns=_ns(info.end_ns),
        topics=[TopicOut(topic=t.topic, type=t.type_name, count=t.count, rate_hz=t.rate_hz) for t in info.topics],
        steps=steps,
        evaluation=reference,
        dashboard_url=dashboard_link(web, entry),
    )


def job_out(job: Job) -> JobOut:
    """An evaluation job's state, progress, errors and (once it has results) its report links."""
    total = len(job.entries)
    reports = {f: f"/api/reports/{job.id}/{f}" for f in REPORT_FORMATS} if job.finished and job.results else {}
    return JobOut(
        id=job.id,
        state=job.state.value,
        recordings=[e.id for e in job.entries],
        estimators=list(job.config.estimators),
        mode=job.config.mode.value,
        progress=ProgressOut(
            done=job.done, total=total, fraction=job.done / total if total else 1.0, current=job.current
        ),
        errors=[JobErrorOut(recording_id=e.recording_id, recording=e.recording, error=e.error) for e in job.errors],
        created_at=_iso(job.created_ns),
        finished_at=None if job.finished_ns is None else _iso(job.finished_ns),
        reports=reports,
    )


def _iso(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat(timespec="seconds")
