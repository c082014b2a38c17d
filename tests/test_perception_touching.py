"""Stage 5 on two touching objects of one colour, seen by an oblique static camera (issue 10, item 3).

Two boxes of the same hue stand flush against each other: region growing cuts them apart at the
depth step between the lower box's top and the taller box's face above it, but they are one 3D
cluster and colour cannot tell them apart. They meet in a concave crease (the depth across their
outline lies behind the chord between the two surfaces), where one object's faces meet in ridges,
so they are two objects and two candidates; two boxes of one height show no crease from above.
"""

from __future__ import annotations

import numpy as np
import pytest

from guider_viz.geometry import look_at
from guider_viz.perception import PerceptionInput, PerceptionMode, Pipeline
from guider_viz.perception.products import CameraMount
from guider_viz.sim.render import D435, SceneRenderer
from guider_viz.sim.scene import build_scene, load_scenario
from guider_viz.types import CameraIntrinsics

K = CameraIntrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=319.5, cy=239.5)

SCENE = """
name = "touching_boxes"
description = "Two boxes of one colour flush against each other."
[table]
size = [0.8, 0.8]
center = [0.5, 0.0]
height = 0.0
color = [0.78, 0.74, 0.66]
[[objects]]
id = 1
name = "low"
color = [0.80, 0.50, 0.25]
pose = [0.50, -0.03, %(yaw)s]
[[objects.parts]]
shape = "box"
size = [%(low_side)s, %(low_side)s, %(low)s]
[[objects]]
id = 2
name = "high"
color = [0.80, 0.50, 0.25]
on = "low"
pose = [0.0, %(offset)s, 0.0]
[[objects.parts]]
shape = "box"
size = [%(high_side)s, %(high_side)s, %(high)s]
"""


def _run(tmp_path, sides: tuple[float, float], low: float, high: float, yaw: float, eye: tuple[float, float, float]):
    path = tmp_path / "touching_boxes.toml"
    offset = (sides[0] + sides[1]) / 2
    path.write_text(
        SCENE % {"low_side": sides[0], "high_side": sides[1], "low": low, "high": high, "yaw": yaw, "offset": offset}
    )
    scene = build_scene(load_scenario(str(path)), 0)
    T = look_at(np.array(eye), np.array([0.5, 0.0, 0.04]), np.array([0.0, 0.0, 1.0]))
    frame = SceneRenderer(scene, (), D435).render(T, K, np.random.default_rng(5))
    inp = PerceptionInput(frame.rgb, frame.depth_mm.astype(np.float32) / 1000.0, K, T, camera_mount=CameraMount.STATIC)
    return Pipeline().run(inp, PerceptionMode.OBJECT), np.asarray(frame.object_ids)


def _owners(result, ids: np.ndarray) -> list[int]:
    """The box (1, 2) most of each candidate's pixels show, 0 for none."""
    out = []
    for c in result.candidates:
        on = ids[c.mask]
        share = [np.count_nonzero(on == k) / max(1, len(on)) for k in (1, 2)]
        out.append(1 + int(np.argmax(share)) if max(share) > 0.8 else 0)
    return out


@pytest.mark.parametrize(
    "sides, low, high, yaw, eye",
    [
        ((0.06, 0.06), 0.05, 0.10, 0.0, (0.50, -0.75, 0.75)),  # facing the low box, 45 degrees down, about 1 m
        ((0.08, 0.05), 0.04, 0.09, 0.4, (0.85, -0.60, 0.80)),  # diagonal, yawed, a narrower tall box
        ((0.08, 0.05), 0.06, 0.12, 0.0, (0.20, -0.90, 1.00)),  # farther and steeper
    ],
)
def test_touching_boxes_of_one_colour_with_a_depth_step_are_two_candidates(tmp_path, sides, low, high, yaw, eye):
    result, ids = _run(tmp_path, sides, low, high, yaw, eye)
    assert sorted(o for o in _owners(result, ids) if o) == [1, 2]  # each box is a candidate of its own
    for k in (1, 2):
        cover = max(np.count_nonzero(c.mask & (ids == k)) for c in result.candidates)
        assert cover >= 0.5 * np.count_nonzero(ids == k)


ONE = """
name = "one_object"
description = "One object alone: a box, or a cup with a thick bottom (its inside meets its wall in a crease)."
[table]
size = [0.8, 0.8]
center = [0.5, 0.0]
height = 0.0
color = [0.78, 0.74, 0.66]
[[objects]]
id = 1
name = "object"
color = [0.80, 0.50, 0.25]
pose = [0.50, 0.0, 0.3]
%s
"""
BOX = """[[objects.parts]]
shape = "box"
size = [0.06, 0.06, 0.10]"""
CUP = """[[objects.parts]]
shape = "ring"
radius = 0.045
inner_radius = 0.04
height = 0.10
[[objects.parts]]
shape = "cylinder"
radius = 0.04
height = 0.03"""


@pytest.mark.parametrize("parts", [BOX, CUP], ids=["box", "cup"])
@pytest.mark.parametrize("eye", [(0.50, -0.75, 0.75), (0.20, -0.90, 1.00)])
def test_one_object_is_one_candidate(tmp_path, parts, eye):
    """One object's faces meet in ridges and a cup's inside is ringed by its wall: nothing is cut apart."""
    path = tmp_path / "one_object.toml"
    path.write_text(ONE % parts)
    scene = build_scene(load_scenario(str(path)), 0)
    T = look_at(np.array(eye), np.array([0.5, 0.0, 0.04]), np.array([0.0, 0.0, 1.0]))
    frame = SceneRenderer(scene, (), D435).render(T, K, np.random.default_rng(5))
    inp = PerceptionInput(frame.rgb, frame.depth_mm.astype(np.float32) / 1000.0, K, T, camera_mount=CameraMount.STATIC)
    result = Pipeline().run(inp, PerceptionMode.OBJECT)
    assert result.objects.count == 1 and len(result.candidates) == 1
