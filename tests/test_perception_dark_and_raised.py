"""Depth holes filled before measuring (stereo dropouts on dark and shiny surfaces), and a feature that
rises above a part too wide for the hand (a lid's knob) grasped on its own."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from guider_viz.perception import PerceptionMode, Pipeline
from guider_viz.perception.geometry import fill_holes

from test_perception_truth import SYNTHETIC_K, synthetic_scene


def test_depth_holes_are_filled_from_the_farthest_neighbour_up_to_the_radius():
    fx = 300.0
    depth = np.full((60, 80), 1.0, np.float32)
    depth[:, :40] = 0.8  # a surface nearer the camera on the left
    depth[20:23, 10:13] = 0.0  # a dropout inside it (3 px: 8 mm at 0.8 m)
    depth[5:55, 40] = 0.0  # a hole along the occlusion outline
    depth[30:56, 50:76] = 0.0  # a large hole (26 px: 8.7 cm at 1 m)
    depth[:8, 60:] = 0.0  # open space: a hole that reaches the image border
    out = fill_holes(depth, fx, 0.01)
    assert (out[20:23, 10:13] == np.float32(0.8)).all()
    assert (out[5:55, 40] == np.float32(1.0)).all()  # the background's depth: the near surface does not grow
    assert (out[30, 50:76] == np.float32(1.0)).all() and (out[30:56, 50] == np.float32(1.0)).all()
    assert (out[34:52, 54:72] == 0.0).all()  # more than 1 cm (3 px at 1 m) from valid depth: still a hole
    assert (out[:8, 60:] == 0.0).all()
    assert (depth[20:23, 10:13] == 0.0).all()  # the input is not changed
    assert fill_holes(depth, fx, 0.0) is depth


def _lid(knob_height_m: float):
    """A 14 cm lid, 2 cm tall, with a 3 cm knob reaching ``knob_height_m`` (one colour: one part)."""
    inp = synthetic_scene([(0.0, 0.0, 0.14, 0.14, 0.02), (0.0, 0.0, 0.03, 0.03, knob_height_m)])
    rgb = inp.rgb.copy()
    rgb[inp.depth_m < 0.39] = (40, 40, 46)
    return replace(inp, rgb=rgb)


def test_a_knob_on_a_lid_wider_than_the_hand_is_its_grasp():
    result = Pipeline().run(_lid(0.038), PerceptionMode.GRASP)  # 1.8 cm above the lid: one depth-continuous part
    assert result.objects.count == 1 and not result.gripper[0].encloses
    assert result.morphological.raised.any() and result.advanced.rectangles
    z = 0.4 - 0.038
    for r in result.advanced.rectangles:  # every grasp closes on the knob
        x, y = (
            (r.center_uv[0] - SYNTHETIC_K.cx) * z / SYNTHETIC_K.fx,
            (r.center_uv[1] - SYNTHETIC_K.cy) * z / SYNTHETIC_K.fy,
        )
        assert max(abs(x), abs(y)) <= 0.02 and r.part_width_m == pytest.approx(0.03, abs=0.008)
    assert result.candidates
    for c in result.candidates:
        assert np.abs(c.anchor_base[:2]).max() <= 0.02 and c.anchor_base[2] == pytest.approx(0.038, abs=0.006)


def test_a_bump_lower_than_the_pinch_depth_is_no_grasp():
    result = Pipeline().run(_lid(0.025), PerceptionMode.GRASP)  # 5 mm above the lid: the fingers find no hold
    assert result.objects.count == 1 and not result.gripper[0].encloses
    assert not result.morphological.raised.any() and result.advanced.rectangles == () and not result.candidates
