"""Intent estimators of the evolving phase: GUIDER's filter and published baselines, behind one interface."""

from guider_viz.intent.base import Estimator, GateEvent, GateTape, GateTapes, MotionGate, belief_trace
from guider_viz.intent.baselines import DraganEstimator, JavdaniEstimator, VelocityAngleEstimator, VosaEstimator
from guider_viz.intent.config import (
    ESTIMATOR_NAMES,
    ApproachAxis,
    DraganConfig,
    GuiderConfig,
    IntentConfig,
    JavdaniConfig,
    MotionConfig,
    VelocityAngleConfig,
    VosaConfig,
    intent_config_from_dict,
    load_intent_config,
)
from guider_viz.intent.guider import GuiderEstimator
from guider_viz.intent.registry import make_estimator

__all__ = [
    "ESTIMATOR_NAMES",
    "ApproachAxis",
    "DraganConfig",
    "DraganEstimator",
    "Estimator",
    "GateEvent",
    "GateTape",
    "GateTapes",
    "GuiderConfig",
    "GuiderEstimator",
    "IntentConfig",
    "JavdaniConfig",
    "JavdaniEstimator",
    "MotionConfig",
    "MotionGate",
    "VelocityAngleConfig",
    "VelocityAngleEstimator",
    "VosaConfig",
    "VosaEstimator",
    "belief_trace",
    "intent_config_from_dict",
    "load_intent_config",
    "make_estimator",
]
