"""Estimators by name: ``make_estimator("dragan", config)``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from guider_viz.errors import ConfigError
from guider_viz.intent.base import Estimator
from guider_viz.intent.baselines import DraganEstimator, JavdaniEstimator, VelocityAngleEstimator, VosaEstimator
from guider_viz.intent.config import ESTIMATOR_NAMES, IntentConfig
from guider_viz.intent.guider import GuiderEstimator

_FACTORIES: dict[str, Callable[[IntentConfig], Estimator]] = {
    "guider": lambda c: GuiderEstimator(c.guider),
    "guider-uniform": lambda c: GuiderEstimator(replace(c.guider, use_prior=False)),
    "dragan": lambda c: DraganEstimator(c.dragan),
    "javdani": lambda c: JavdaniEstimator(c.javdani),
    "vosa": lambda c: VosaEstimator(c.vosa),
    "velocity-angle": lambda c: VelocityAngleEstimator(c.velocity_angle),
}


def make_estimator(name: str, config: IntentConfig | None = None) -> Estimator:
    """A fresh estimator called ``name`` (one of :data:`ESTIMATOR_NAMES`) with the parameters in ``config``."""
    factory = _FACTORIES.get(name)
    if factory is None:
        raise ConfigError(f"unknown estimator {name!r}; valid: {', '.join(ESTIMATOR_NAMES)}")
    return factory(config or IntentConfig())
