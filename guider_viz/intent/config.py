"""Parameters of every intent estimator, as frozen dataclasses with defaults, loadable from TOML.

Example::

    [intent]
    estimators = ["guider", "dragan"]   # run side by side; names from ESTIMATOR_NAMES

    [intent.guider]
    beta = 4.0
    approach_axis = "vertical"

    [intent.dragan]
    beta_per_m = 40.0

Every estimator conditions the end-effector samples the same way (exponential
smoothing, then a minimum travel before a step is scored, see
:class:`guider_viz.intent.base.MotionGate`), so a comparison isolates the inference rules.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any

from guider_viz.errors import ConfigError

#: Registry names, in the order a comparison lists them.
ESTIMATOR_NAMES = ("guider", "guider-uniform", "dragan", "javdani", "vosa", "velocity-angle")


class ApproachAxis(str, Enum):
    """Which axis guider treats as the final approach direction of a candidate."""

    VERTICAL = "vertical"  # the base frame's z axis: top-down grasps, as teleoperated in GUIDER
    CANDIDATE = "candidate"  # each candidate's approach_base (base z where that is not a unit vector)


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


@dataclass(frozen=True)
class MotionConfig:
    """How end-effector samples become scored steps (shared by every estimator)."""

    smoothing_s: float = 0.1  # time constant of the exponential smoothing of x_eef (0: none)
    min_step_m: float = 0.005  # travel of the smoothed position before a step is scored (noise gate)
    min_speed_mps: float = 0.001  # a step slower than this on average is drift: re-anchored, no evidence

    def __post_init__(self) -> None:
        _check(math.isfinite(self.smoothing_s) and self.smoothing_s >= 0, "smoothing_s must be >= 0")
        _check(math.isfinite(self.min_step_m) and self.min_step_m > 0, "min_step_m must be > 0")
        _check(math.isfinite(self.min_speed_mps) and self.min_speed_mps >= 0, "min_speed_mps must be >= 0")


@dataclass(frozen=True)
class GuiderConfig:
    """The default GUIDER operator U: a recursive Bayesian filter (see guider_viz.intent.guider).

    Every rate is per metre travelled or per second, never per sample or per scored step,
    so the belief at a point of a path does not depend on the sample rate.
    """

    use_prior: bool = True  # start from the perception prior p(t0); False: uniform (the ablation)
    beta: float = 4.0  # rationality: nats of evidence per unit of log-distance progress
    transition_rate_per_s: float = 0.1  # sticky transition: rate (1/s) at which mass spreads uniformly while moving
    max_transition_gap_s: float = 0.5  # one scored step spreads mass for at most this long (a pause is no re-targeting)
    min_probability: float = 1e-4  # floor: no candidate falls below this, so belief can recover after a detour
    distance_offset_m: float = 0.01  # epsilon of the potential ln(epsilon + d): path length within, log beyond
    lateral_scale: float = 3.0  # an offset across the approach axis costs this many times one along it
    approach_axis: ApproachAxis = ApproachAxis.VERTICAL  # the axis lateral_scale is measured from
    max_evidence_per_m: float = 300.0  # saturation: |evidence| of a step <= this many nats per metre of its length
    heading_gain_per_m: float = 0.0  # kappa: nats per metre of heading evidence, kappa (cos theta - 1) ds (0: none)
    heading_memory_m: float = 0.1  # the heading evidence is forgotten over this many metres travelled
    grasp_depth_m: float = 0.045  # the grasp reaches this far past c_k along the approach: the goal (see guider.py)
    effort_prior: float = 0.0  # share of beta: p(t0) times exp(-effort_prior beta V_k(x_s)), nearer goals likelier
    proximity_per_m: float = 0.0  # lambda: the output belief times exp(-lambda d_k(x)) at the present x (0: none)
    prior_weight: float = 1.0  # alpha: p(t0) proportional to the perception prior ** alpha (0: uniform, 1: as given)
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        _check(math.isfinite(self.beta) and self.beta > 0, "guider beta must be > 0")
        _check(
            math.isfinite(self.transition_rate_per_s) and self.transition_rate_per_s >= 0,
            "guider transition_rate_per_s must be >= 0",
        )
        _check(
            math.isfinite(self.max_transition_gap_s) and self.max_transition_gap_s > 0,
            "guider max_transition_gap_s must be > 0",
        )
        _check(0 <= self.min_probability < 0.5, "guider min_probability must be in [0, 0.5)")
        # >= 0.1 mm keeps epsilon^2 far above the rounding error of the quadratic-form distance
        _check(
            math.isfinite(self.distance_offset_m) and self.distance_offset_m >= 1e-4,
            "guider distance_offset_m must be >= 0.0001",
        )
        _check(math.isfinite(self.lateral_scale) and self.lateral_scale >= 1, "guider lateral_scale must be >= 1")
        _check(
            math.isfinite(self.max_evidence_per_m) and self.max_evidence_per_m > 0,
            "guider max_evidence_per_m must be > 0",
        )
        _check(
            math.isfinite(self.heading_gain_per_m) and self.heading_gain_per_m >= 0,
            "guider heading_gain_per_m must be >= 0",
        )
        _check(self.heading_memory_m > 0, "guider heading_memory_m must be > 0 (inf: never forgotten)")
        _check(0 <= self.effort_prior <= 1, "guider effort_prior must be in [0, 1]")
        _check(math.isfinite(self.proximity_per_m) and self.proximity_per_m >= 0, "guider proximity_per_m must be >= 0")
        _check(math.isfinite(self.grasp_depth_m) and self.grasp_depth_m >= 0, "guider grasp_depth_m must be >= 0")
        _check(0 <= self.prior_weight <= 1, "guider prior_weight must be in [0, 1]")


@dataclass(frozen=True)
class DraganConfig:
    """Dragan & Srinivasa 2013 MaxEnt goal inference with path length as cost."""

    use_prior: bool = False  # published rule: uniform prior P(g)
    beta_per_m: float = 40.0  # rationality, per metre of path-length suboptimality
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        _check(math.isfinite(self.beta_per_m) and self.beta_per_m > 0, "dragan beta_per_m must be > 0")


@dataclass(frozen=True)
class JavdaniConfig:
    """Javdani et al. 2015/2018 hindsight-optimisation goal predictor with a Huber distance cost."""

    use_prior: bool = False  # published rule: uniform initial belief
    huber_delta_m: float = 0.07  # cost is quadratic in the distance within this, linear beyond
    cost_per_m: float = 40.0  # slope of the linear part (the cost of a metre of travel far from the goal)
    max_probability: float = 0.99  # no goal's probability exceeds this (the excess is spread evenly)
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        _check(math.isfinite(self.huber_delta_m) and self.huber_delta_m > 0, "javdani huber_delta_m must be > 0")
        _check(math.isfinite(self.cost_per_m) and self.cost_per_m > 0, "javdani cost_per_m must be > 0")
        _check(0 < self.max_probability <= 1, "javdani max_probability must be in (0, 1]")


@dataclass(frozen=True)
class VosaConfig:
    """Belsare et al. 2025: memoryless direction/proximity confidence, softmax over goals."""

    direction_weight: float = 0.3  # weight of u_h . unit(g - x)
    proximity_weight: float = 0.7  # weight of exp(-||x - g|| / proximity_scale_m)
    proximity_scale_m: float = 1.0  # published: distance in metres, no scale
    temperature: float = 1.0  # softmax temperature over the confidences
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        _check(self.direction_weight >= 0 and self.proximity_weight >= 0, "vosa weights must be >= 0")
        _check(
            math.isfinite(self.proximity_scale_m) and self.proximity_scale_m > 0, "vosa proximity_scale_m must be > 0"
        )
        _check(math.isfinite(self.temperature) and self.temperature > 0, "vosa temperature must be > 0")


@dataclass(frozen=True)
class VelocityAngleConfig:
    """Sticky Markov filter with a velocity-angle likelihood."""

    use_prior: bool = False  # published rule: uniform initial belief
    max_angle_deg: float = 45.0  # likelihood (cos theta + 1) / 2 within this angle, 0 beyond
    switch_probability: float = 0.05  # p per scored step: stay 1 - p, switch p / (N - 1)
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        _check(0 < self.max_angle_deg < 180, "velocity-angle max_angle_deg must be in (0, 180)")
        _check(0 <= self.switch_probability < 1, "velocity-angle switch_probability must be in [0, 1)")


@dataclass(frozen=True)
class IntentConfig:
    """The ``[intent]`` section: which estimators to run and each one's parameters."""

    estimators: tuple[str, ...] = ("guider",)
    guider: GuiderConfig = field(default_factory=GuiderConfig)
    dragan: DraganConfig = field(default_factory=DraganConfig)
    javdani: JavdaniConfig = field(default_factory=JavdaniConfig)
    vosa: VosaConfig = field(default_factory=VosaConfig)
    velocity_angle: VelocityAngleConfig = field(default_factory=VelocityAngleConfig)

    def __post_init__(self) -> None:
        unknown = [n for n in self.estimators if n not in ESTIMATOR_NAMES]
        _check(not unknown, f"unknown estimators {unknown}; valid: {', '.join(ESTIMATOR_NAMES)}")
        _check(len(self.estimators) > 0, "[intent] estimators must name at least one estimator")


_SECTIONS: dict[str, type] = {
    "guider": GuiderConfig,
    "dragan": DraganConfig,
    "javdani": JavdaniConfig,
    "vosa": VosaConfig,
    "velocity_angle": VelocityAngleConfig,
}
_FLOATS = (int, float)


def _coerce(cls: type, values: dict[str, Any], where: str) -> Any:
    """Build ``cls`` from TOML values, checking names and types (ints are accepted for floats)."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where} must be a table")
    by_name = {f.name: f for f in fields(cls)}
    unknown = sorted(set(values) - set(by_name))
    if unknown:
        raise ConfigError(f"{where}: unknown settings {unknown}; valid: {', '.join(by_name)}")
    out: dict[str, Any] = {}
    for name, value in values.items():
        default = getattr(cls(), name)
        if name == "motion":
            out[name] = _coerce(MotionConfig, value, f"{where}.motion")
        elif isinstance(default, Enum):
            try:
                out[name] = type(default)(value)
            except ValueError:
                raise ConfigError(
                    f"{where}.{name}: {value!r} is not one of {[e.value for e in type(default)]}"
                ) from None
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"{where}.{name} must be true or false")
            out[name] = value
        else:  # every other setting is a float
            if isinstance(value, bool) or not isinstance(value, _FLOATS):
                raise ConfigError(f"{where}.{name} must be a number")
            out[name] = float(value)
    return cls(**out)


def intent_config_from_dict(section: dict[str, Any], where: str = "[intent]") -> IntentConfig:
    """An :class:`IntentConfig` from the parsed ``[intent]`` table (missing fields keep their defaults)."""
    if not isinstance(section, dict):
        raise ConfigError(f"{where} must be a table")
    values = dict(section)
    out: dict[str, Any] = {}
    if "estimators" in values:
        estimators = values.pop("estimators")
        if not isinstance(estimators, list) or not all(isinstance(v, str) for v in estimators):
            raise ConfigError(f"{where}.estimators must be a list of names")
        out["estimators"] = tuple(estimators)
    unknown = sorted(set(values) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"{where}: unknown settings {unknown}; valid: estimators, {', '.join(_SECTIONS)}")
    for name, value in values.items():
        out[name] = _coerce(_SECTIONS[name], value, f"{where}.{name}")
    return IntentConfig(**out)


def load_intent_config(path: str | Path | None) -> IntentConfig:
    """Read the ``[intent]`` section of a TOML file (defaults when ``path`` is None or the section is absent)."""
    if path is None:
        return IntentConfig()
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    return intent_config_from_dict(data.get("intent", {}), f"{path}: [intent]")
