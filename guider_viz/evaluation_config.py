"""The records that decide an evaluation's results: how steps are replayed and what is scored.

They live apart from :mod:`guider_viz.evaluation` and :mod:`guider_viz.replay` so that reading the
settings (:class:`guider_viz.workspace.Settings`, e.g. for ``perceive``) does not import the replay
machinery, the recording readers or the label store's adjudication.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from guider_viz.config import RecordingConfig
from guider_viz.errors import ConfigError
from guider_viz.intent import IntentConfig
from guider_viz.perception.config import PerceptionConfig
from guider_viz.perception.products import PerceptionMode

#: A labelled target point belongs to the object of the nearest candidate point within this distance ...
TARGET_RADIUS_M = 0.05


class Latency(str, Enum):
    """How the evolving start t_s follows the trigger."""

    FAITHFUL = "faithful"  # t_s = t0 + the measured F_static runtime
    FIXED = "fixed"  # t_s = t0 + ReplayConfig.fixed_latency_s (deterministic)


@dataclass(frozen=True)
class ReplayConfig:
    """How steps are replayed."""

    latency: Latency = Latency.FAITHFUL
    fixed_latency_s: float = 0.5  # used with Latency.FIXED
    retrigger_every_s: float | None = None  # re-run F_static this often in the evolving phase (guider_viz.retrigger)

    def __post_init__(self) -> None:
        if self.fixed_latency_s < 0:
            raise ConfigError("fixed_latency_s must be >= 0")
        if self.retrigger_every_s is not None and not self.retrigger_every_s > 0:
            raise ConfigError(f"--retrigger-every must be > 0 seconds, not {self.retrigger_every_s}")


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything that decides an evaluation's results (and so its cache key)."""

    estimators: tuple[str, ...] = ("guider",)
    mode: PerceptionMode = PerceptionMode.GRASP
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    intent: IntentConfig = field(default_factory=IntentConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    target_radius_m: float = TARGET_RADIUS_M
    annotator: str | None = None  # score this annotator's labels; None: the adjudicated ones
    reviewer: str | None = None  # whose label decides a step they labelled, in the adjudication
