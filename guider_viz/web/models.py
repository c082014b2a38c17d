"""The REST API's request and response bodies (pydantic), as its OpenAPI schema documents them.

Times on the recording's clock are integer nanoseconds sent as strings of
decimal digits (``"1772445610800000000"``): nanoseconds since the epoch exceed
2**53, which JavaScript numbers and many JSON parsers cannot hold exactly.
Responses add the same instants as seconds since the recording's start
(``*_s``, read-only) for display. Durations (metrics) are seconds.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from guider_viz.annotations.store import LabelField
from guider_viz.intent import ESTIMATOR_NAMES

#: Largest integer SQLite stores.
INT64_MAX = 2**63 - 1
#: Largest candidate id: the largest INT64 that OpenAPI's (floating-point) ``maximum`` states exactly.
CANDIDATE_ID_MAX = 2**63 - 1024
ESTIMATOR_DOC = f"one of {', '.join(ESTIMATOR_NAMES)}"
RECORDING_ID_PATTERN = r"^[0-9a-f]{16}$"
JOB_ID_PATTERN = r"^[0-9a-f]{16}$"

Estimator = Literal[ESTIMATOR_NAMES]  # type: ignore[valid-type]
Mode = Literal["grasp", "object"]
LabelSource = Literal["store", "ground_truth", "none"]
JobStateName = Literal["queued", "running", "done", "failed"]
ReportFormat = Literal["csv", "json", "md", "tex", "html"]
ThumbnailEvent = Literal["trigger", "first_grasp"]


def _clean_text(value: str) -> str:
    if not value.strip():
        raise ValueError("must not be blank")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError("must be valid Unicode (no lone surrogates)") from None
    return value


def _fits_int64(value: str) -> str:
    if int(value) > INT64_MAX:
        raise ValueError(f"must be at most {INT64_MAX}")
    return value


Text = Annotated[str, Field(min_length=1, max_length=200), AfterValidator(_clean_text)]
NsTime = Annotated[
    str,
    Field(
        pattern=r"^[0-9]{1,19}$",
        examples=["1772445610800000000"],
        description="integer nanoseconds on the recording's clock, as a decimal string",
    ),
    AfterValidator(_fits_int64),
]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
RecordingId = Annotated[
    str, Field(pattern=RECORDING_ID_PATTERN, description="an opaque recording id from /api/recordings")
]


class ErrorOut(BaseModel):
    """Every error: a message for people and, where it helps, structured detail."""

    error: str
    detail: Any = None


class TargetModel(BaseModel):
    """The true target: a point in the robot base frame (m), the candidate it was picked on, an object name."""

    model_config = ConfigDict(extra="forbid", strict=True)

    point_base: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3, description="x, y, z in metres")]
    candidate_id: Annotated[int, Field(ge=0, le=CANDIDATE_ID_MAX)] | None = None
    object_name: Text | None = None


class LabelsIn(BaseModel):
    """A step's labels. PUT replaces all of them (a field left out is cleared); PATCH changes only the fields
    sent (null clears one)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: Text | None = None
    trigger_ns: NsTime | None = Field(None, description="trigger t0, ns on the recording's clock (string)")
    first_grasp_ns: NsTime | None = Field(None, description="first grasp attempt t_g >= t0, ns (string)")
    target: TargetModel | None = None


class StepIn(BaseModel):
    """A step to add: its trigger (the step is numbered by time among the others) and optionally its name."""

    model_config = ConfigDict(extra="forbid", strict=True)

    trigger_ns: NsTime = Field(description="trigger t0 of the new step, ns on the recording's clock (string)")
    name: Text | None = None


class StepDeletedOut(BaseModel):
    """What a deleted step leaves: the recording's step count now (later steps moved down one index)."""

    recording_id: str
    index: int = Field(description="the index deleted (from 0)")
    step_count: int


class LabelsOut(BaseModel):
    """A step's labels as they stand, where they come from, and which are missing."""

    recording_id: str
    index: int = Field(description="step index, from 0; people see it as step index + 1")
    source: LabelSource = Field(description="store: the label database; ground_truth: the simulator's, until edited")
    name: str | None
    trigger_ns: str | None
    trigger_s: float | None = Field(description="trigger, seconds since the recording's start (read-only)")
    first_grasp_ns: str | None
    first_grasp_s: float | None = Field(description="first grasp, seconds since the recording's start (read-only)")
    target: TargetModel | None
    missing: list[LabelField]


class TopicOut(BaseModel):
    topic: str
    type: str
    count: int
    rate_hz: float


class CompletenessOut(BaseModel):
    """How much of a recording is labelled: label fields set of all fields, steps with every label."""

    source: LabelSource
    fields_set: int
    fields_total: int
    complete_steps: int
    steps: int


class RecordingSummary(BaseModel):
    """A recording in the list; ``error`` says why one cannot be opened (the rest is then null)."""

    id: str
    name: str
    scenario: str | None
    trial: str | None
    duration_s: float | None
    step_count: int
    labels: CompletenessOut | None
    error: str | None


class MetricsOut(BaseModel):
    """One step's metrics for one estimator, from the latest evaluation of its recording (seconds)."""

    estimator: str
    mode: Mode
    status: str
    missing: list[str]
    target_within: bool | None
    tcp_s: float | None
    rtcp_s: float | None
    stability: float | None = Field(description="fraction of [t_s + TCP, t_g] with a correct prediction")
    human_time_s: float | None
    runtime_s: float | None


class StepOut(BaseModel):
    """A step: its labels, thumbnail and figure links, metrics and the link into the 3D dashboard."""

    index: int
    labels: LabelsOut
    thumbnails: dict[ThumbnailEvent, str]
    metrics: list[MetricsOut]
    belief_svg: str | None = Field(
        description="URL of the belief-over-time figure, a panel per estimator (null until the step is evaluated)"
    )
    dashboard_url: str | None


class EvaluationRef(BaseModel):
    job_id: str
    labels_changed: bool = Field(description="labels of this recording changed after it was evaluated")


class RecordingDetail(RecordingSummary):
    """A recording with its topics and steps."""

    fingerprint: str | None
    start_ns: str | None
    end_ns: str | None
    topics: list[TopicOut]
    steps: list[StepOut]
    evaluation: EvaluationRef | None
    dashboard_url: str | None


class EvaluationIn(BaseModel):
    """An evaluation to run in the background: recordings (all when null), estimators, perception mode."""

    model_config = ConfigDict(extra="forbid", strict=True)

    recordings: Annotated[list[RecordingId], Field(min_length=1, max_length=1000)] | None = None
    estimators: Annotated[
        list[Estimator], Field(min_length=1, max_length=len(ESTIMATOR_NAMES), description=ESTIMATOR_DOC)
    ] = ["guider"]
    mode: Mode = "grasp"
    annotator: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        None, description="score this annotator's labels (default: each step's adjudicated label)"
    )
    reviewer: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        None, description="the annotator whose label decides a step they labelled"
    )


class AgreementOut(BaseModel):
    """How far a recording's annotators agree (see guider_viz.annotations.agreement): totals and one row per step."""

    annotators: list[str]
    reviewer: str | None
    flagged: int = Field(description="steps without an adjudicated label (scored as unlabelled)")
    target: dict[str, Any] = Field(description="steps compared, share with the same object, kappa and its kind")
    trigger_s: dict[str, Any] = Field(description="steps compared, mean and max absolute difference (s)")
    first_grasp_s: dict[str, Any] = Field(description="steps compared, mean and max absolute difference (s)")
    steps: list[dict[str, Any]] = Field(description="per step: the table's row and every annotator's labels")


class ProgressOut(BaseModel):
    done: int
    total: int
    fraction: float
    current: str | None = Field(description="the recording being evaluated now")


class JobErrorOut(BaseModel):
    recording_id: str
    recording: str
    error: str


class JobOut(BaseModel):
    """A background evaluation: its state, progress, per-recording errors and, once finished, its reports."""

    id: str
    state: JobStateName
    recordings: list[str]
    estimators: list[str]
    mode: Mode
    progress: ProgressOut
    errors: list[JobErrorOut]
    created_at: str
    finished_at: str | None
    reports: dict[ReportFormat, str] = Field(description="format -> download URL (empty until finished)")
