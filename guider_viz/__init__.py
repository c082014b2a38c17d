"""guider-viz: GUIDER manipulation-phase intent inference on ROS 2 recordings.

The public names below are imported on first use (PEP 562), so ``import guider_viz`` stays light.
"""

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "open_recording": "guider_viz.recording",
    "RecordingWriter": "guider_viz.recording",
    "RobotModel": "guider_viz.robot",
    "run_pipeline": "guider_viz.perception",
    "Pipeline": "guider_viz.perception",
    "make_estimator": "guider_viz.intent",
    "replay_step": "guider_viz.replay",
    "step_metrics": "guider_viz.metrics",
    "evaluate": "guider_viz.evaluation",
    "write_report": "guider_viz.report",
    "LabelStore": "guider_viz.annotations",
    "Session": "guider_viz.session",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
