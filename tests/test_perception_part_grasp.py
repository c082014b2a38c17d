"""Stages 8-9 on an object that segmentation made of two touching ones, seen by an oblique static camera.

A part that fits between the open fingers on its own is pinchable everywhere, though the object as a
whole is wider than the hand: in the image a box shows its top and two side faces and looks wider than
it is, so its wide core is only taken out where the part itself does not fit. Its grasps close on its
side faces: the near one, seen at a slant, is one face up to the box's top edge, however tall the box.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from guider_viz.geometry import look_at
from guider_viz.perception import PerceptionInput, PerceptionMode
from guider_viz.perception.backends import InstanceMasks
from guider_viz.perception.config import PerceptionConfig
from guider_viz.perception.pipeline import build_stages
from guider_viz.perception.products import CameraMount, ObjectMasks, PipelineState, bounding_box
from guider_viz.sim.render import D435, SceneRenderer
from guider_viz.sim.scene import build_scene, load_scenario
from guider_viz.types import CameraIntrinsics

K = CameraIntrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=319.5, cy=239.5)

SCENE = """
name = "box_against_tray"
description = "A 6 cm box (yawed 45 degrees to the camera) flush against a 16 cm tray."
[table]
size = [0.8, 0.8]
center = [0.5, 0.0]
height = 0.0
color = [0.78, 0.74, 0.66]
[[objects]]
id = 1
name = "tray"
color = [0.30, 0.40, 0.75]
pose = [0.50, 0.0, 0.0]
[[objects.parts]]
shape = "box"
size = [0.16, 0.16, 0.03]
[[objects]]
id = 2
name = "box"
color = [0.85, 0.85, 0.85]
on = "tray"
pose = [0.11, 0.0, 0.0]
[[objects.parts]]
shape = "box"
size = [0.06, 0.06, %(height)s]
"""


def _frame(tmp_path, height: float):
    path = tmp_path / "box_against_tray.toml"
    path.write_text(SCENE % {"height": height})
    scene = build_scene(load_scenario(str(path)), 0)
    eye = np.array([0.5 + 0.12 + 0.55, 0.55, 0.75])  # diagonal to the box's faces, 40 degrees down, about 1 m
    T = look_at(eye, np.array([0.58, 0.0, 0.03]), np.array([0.0, 0.0, 1.0]))
    frame = SceneRenderer(scene, (), D435).render(T, K, np.random.default_rng(3))
    inp = PerceptionInput(frame.rgb, frame.depth_mm.astype(np.float32) / 1000.0, K, T, camera_mount=CameraMount.STATIC)
    return inp, np.asarray(frame.object_ids)


def _one_object(state: PipelineState, ids: np.ndarray) -> PipelineState:
    """The state with the tray and the box as two parts of one object (as one 3D cluster of like hue gives)."""
    cleared = state.plane.clearance_mask
    parts = np.array([(ids == k) & cleared for k in (1, 2)])
    labels = np.zeros(ids.shape, np.int32)
    part_labels = np.zeros(ids.shape, np.int32)
    for j, p in enumerate(parts):
        labels[p] = 1
        part_labels[p] = j + 1
    objects = ObjectMasks(
        InstanceMasks(parts.copy(), np.ones(2, np.float32)),
        parts,
        np.array([1, 1], np.int32),
        part_labels,
        labels,
        np.array([1], np.int32),
        np.array([1.0], np.float32),
        tuple(bounding_box(p) for p in parts),
    )
    return replace(state, objects=objects)


@pytest.mark.parametrize("height", [0.05, 0.07, 0.10])
def test_a_box_narrower_than_the_hand_is_grasped_where_its_object_is_wider(tmp_path, height):
    inp, ids = _frame(tmp_path, height)
    stages = build_stages(PerceptionConfig())
    state = PipelineState(inp, PerceptionMode.GRASP)
    for stage in stages[:5]:
        state = stage.run(state)
    state = _one_object(state, ids)
    for stage in stages[6:9]:
        state = stage.run(state)
    (check,) = state.gripper
    assert not check.encloses and check.width_m > 0.1  # the tray and the box together: wider than the hand
    box = state.objects.parts[1]
    assert state.morphological.mask[box].mean() > 0.8  # the box is pinchable (its image footprint is wider)
    on_box = [r for r in state.advanced.rectangles if box[int(round(r.center_uv[1])), int(round(r.center_uv[0]))]]
    assert len(on_box) >= 3 and all(r.part_width_m == pytest.approx(0.06, abs=0.012) for r in on_box)
    assert state.advanced.rect_mask[box].mean() > 0.5
    tray = state.objects.parts[0]
    assert not state.morphological.mask[tray].mean() > 0.5  # the tray's wide core stays out
