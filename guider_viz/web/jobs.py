"""Evaluations as background jobs: one worker thread runs them in turn and reports progress per recording.

A job evaluates its recordings one by one with
:func:`guider_viz.evaluation.evaluate_recording`; a recording that fails is
recorded with its error and the job goes on. At most ``max_pending`` jobs wait
or run at once (more is refused, so a client cannot queue unbounded work), and
only the latest ``keep`` finished jobs are kept. Before a job with results says
it is done, ``prepare`` (the app's report renderer) runs on the same worker
thread, so figures and HTML reports are drawn there, not inside a request.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

from guider_viz.annotations import LabelStore
from guider_viz.annotations.agreement import Agreement, agreement
from guider_viz.cache import ResultCache
from guider_viz.errors import GuiderVizError
from guider_viz.evaluation import EvaluationConfig, StepEvaluation, evaluate_recording
from guider_viz.web.catalog import CatalogEntry
from guider_viz.web.errors import Conflict, NotFound, TooBusy

log = logging.getLogger(__name__)

MAX_PENDING = 4
KEEP_FINISHED = 20


class JobState(str, Enum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"  # finished; some recordings may have failed (see errors)
    FAILED = "failed"  # finished and no recording could be evaluated


@dataclass(frozen=True)
class JobError:
    """A recording a job could not evaluate, and why."""

    recording_id: str
    recording: str
    error: str


@dataclass(frozen=True)
class Job:
    """A job as it stands: what it evaluates, how far it is, its results per recording id so far."""

    id: str
    entries: tuple[CatalogEntry, ...]
    config: EvaluationConfig
    created_ns: int
    state: JobState = JobState.QUEUED
    current: str | None = None
    errors: tuple[JobError, ...] = ()
    results: dict[str, tuple[StepEvaluation, ...]] = field(default_factory=dict)
    label_versions: dict[str, int] = field(default_factory=dict)  # store version of each recording when evaluated
    finished_ns: int | None = None
    agreement: Agreement | None = None  # of the annotators of its recordings, when it finished

    @property
    def done(self) -> int:
        return len(self.results) + len(self.errors)

    @property
    def finished(self) -> bool:
        return self.state in (JobState.DONE, JobState.FAILED)

    @property
    def evaluations(self) -> list[StepEvaluation]:
        """Every step evaluation, in the order of the job's recordings."""
        return [e for entry in self.entries for e in self.results.get(entry.id, ())]


class JobManager:
    """Runs evaluation jobs over recordings of the catalog with the shared label database and result cache."""

    def __init__(
        self,
        store: LabelStore,
        cache: ResultCache,
        max_pending: int = MAX_PENDING,
        keep: int = KEEP_FINISHED,
        prepare: Callable[[Job], None] | None = None,
    ) -> None:
        self.store = store
        self.cache = cache
        self.prepare = prepare  # runs on the worker with each job that has results, before it is marked done
        self.max_pending = max_pending
        self.keep = keep
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="guider-viz-evaluation")

    def submit(self, entries: list[CatalogEntry], config: EvaluationConfig) -> Job:
        """Queue a job; TooBusy when ``max_pending`` jobs are already waiting or running."""
        with self._lock:
            pending = sum(not j.finished for j in self._jobs.values())
            if pending >= self.max_pending:
                raise TooBusy(f"{pending} evaluations are queued or running; wait for one to finish")
            job = Job(secrets.token_hex(8), tuple(entries), config, time.time_ns())
            self._jobs[job.id] = job
            self._forget_old()
        self._pool.submit(self._run, job.id)
        return job

    def _forget_old(self) -> None:
        finished = sorted((j for j in self._jobs.values() if j.finished), key=lambda j: j.created_ns)
        for job in finished[: max(0, len(finished) - self.keep)]:
            del self._jobs[job.id]

    def _update(self, job_id: str, **changes: Any) -> Job:
        with self._lock:
            job = self._jobs[job_id] = replace(self._jobs[job_id], **changes)
            return job

    def _run(self, job_id: str) -> None:
        job = self._update(job_id, state=JobState.RUNNING)
        for entry in job.entries:
            if self._closing.is_set():
                break
            job = self._update(job_id, current=entry.name)
            if entry.info is None:
                self._update(job_id, errors=job.errors + (JobError(entry.id, entry.name, str(entry.error)),))
                continue
            try:
                version = self.store.version(entry.info.fingerprint)
                result = tuple(evaluate_recording(entry.path, job.config, self.store.path, self.cache))
            except GuiderVizError as exc:
                error = str(exc)
            except Exception:  # a bug must not kill the worker; it is logged in full
                log.exception("evaluating %s failed", entry.path)
                error = "internal error while evaluating (see the server log)"
            else:
                self._update(
                    job_id,
                    results={**job.results, entry.id: result},
                    label_versions={**job.label_versions, entry.id: version},
                )
                continue
            self._update(job_id, errors=job.errors + (JobError(entry.id, entry.name, error),))
        job = self._update(
            job_id,
            agreement=agreement(
                {
                    e.info.fingerprint: self.store.annotations(e.info.fingerprint)
                    for e in job.entries
                    if e.info is not None
                },
                job.config.reviewer,
            ),
        )
        if job.results and self.prepare is not None and not self._closing.is_set():
            job = self._update(job_id, current="report")
            try:
                self.prepare(job)
            except Exception:  # the report is drawn again on request; the evaluation itself is fine
                log.exception("preparing the report of evaluation %s failed", job_id)
        self._update(
            job_id,
            current=None,
            finished_ns=time.time_ns(),
            state=JobState.DONE if job.results or not job.entries else JobState.FAILED,
        )

    def get(self, job_id: str) -> Job:
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFound(f"no evaluation with id {job_id!r}")
        return job

    def finished(self, job_id: str) -> Job:
        """A finished job with results; Conflict while it runs or when it evaluated nothing."""
        job = self.get(job_id)
        if not job.finished:
            raise Conflict(
                f"evaluation {job_id} is still {job.state.value} ({job.done} of {len(job.entries)} recordings)"
            )
        if not job.results:
            raise Conflict(f"evaluation {job_id} evaluated no recording (see its errors)")
        return job

    def jobs(self) -> list[Job]:
        """Every job kept, newest first."""
        with self._lock:
            return sorted(self._jobs.values(), key=lambda j: j.created_ns, reverse=True)

    def latest_finished(self) -> Job | None:
        return next((j for j in self.jobs() if j.finished and j.results), None)

    def latest_for(self, recording_id: str) -> Job | None:
        """The newest job with results for this recording."""
        return next((j for j in self.jobs() if recording_id in j.results), None)

    def close(self) -> None:
        """Stop after the recording being evaluated now; queued jobs are dropped."""
        self._closing.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
