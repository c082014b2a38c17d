"""Synthetic tabletop scenes of the GUIDER scenarios and their RGB-D rendering."""

from guider_viz.sim.render import RenderedFrame, SceneRenderer, depth_noise_std
from guider_viz.sim.scene import (
    Box,
    Cylinder,
    ObjectSpec,
    Part,
    Ring,
    ScenarioSpec,
    Scene,
    SceneObject,
    Table,
    build_scene,
    list_scenarios,
    load_scenario,
)

__all__ = [
    "Box",
    "Cylinder",
    "ObjectSpec",
    "Part",
    "RenderedFrame",
    "Ring",
    "ScenarioSpec",
    "Scene",
    "SceneObject",
    "SceneRenderer",
    "Table",
    "build_scene",
    "depth_noise_std",
    "list_scenarios",
    "load_scenario",
]
