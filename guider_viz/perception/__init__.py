"""GUIDER's static perception pipeline F_static.

Names are loaded on first use (the pipeline pulls in open3d and scikit-learn), so importing a
light submodule such as ``guider_viz.perception.config`` stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "guider_viz.perception.config": (
        "CandidateConfig",
        "ClusterConfig",
        "FilterConfig",
        "FusionConfig",
        "GeometryConfig",
        "GripperConfig",
        "PerceptionConfig",
        "PerceptionMode",
        "ResolutionConfig",
        "RobotFilterConfig",
        "load_perception_config",
        "parse_perception_config",
    ),
    "guider_viz.perception.pipeline": ("Pipeline", "Stage", "build_stages", "run_pipeline"),
    "guider_viz.perception.products": (
        "STAGE_NAMES",
        "AdvancedGraspability",
        "CameraMount",
        "CandidateSet",
        "Clusters",
        "FusedMap",
        "GraspRectangle",
        "GripperCheck",
        "MorphGraspability",
        "ObjectMasks",
        "PerceptionInput",
        "PerceptionInputError",
        "PerceptionResult",
        "PlaneFit",
        "PointCloud",
        "RefinedMap",
        "SaliencyMaps",
        "SupportPlane",
    ),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'guider_viz.perception' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
