"""Synthetic tabletop scenes of the GUIDER scenarios, their RGB-D rendering and simulated trials.

Names are imported on first use (PEP 562), so reading a ground-truth file does not load open3d.
"""

import importlib

_EXPORTS = {
    **dict.fromkeys(("RenderedFrame", "SceneRenderer", "depth_noise_std"), "guider_viz.sim.render"),
    **dict.fromkeys(
        (
            "Box",
            "Cylinder",
            "ObjectSpec",
            "Part",
            "Ring",
            "ScenarioSpec",
            "Scene",
            "SceneObject",
            "Table",
            "build_scene",
            "list_scenarios",
            "load_scenario",
        ),
        "guider_viz.sim.scene",
    ),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
