"""The robot self-filter: the arm seen by a static camera and the fingers seen by the wrist camera
disappear from the kept cloud (rendered with the visual meshes, masked with the collision meshes)."""

from __future__ import annotations

import numpy as np
import pytest

from guider_viz.perception import PerceptionInput, Pipeline
from guider_viz.perception.config import RobotFilterConfig
from guider_viz.perception.products import CameraMount
from guider_viz.perception.robot_mask import robot_pixels
from guider_viz.robot import DEFAULT_T_HAND_CAMERA, RobotModel
from guider_viz.robot.meshes import link_meshes, posed_meshes
from guider_viz.sim.lab import arm_joints, render_lab_frame
from guider_viz.sim.render import ROBOT_ID, SceneRenderer
from guider_viz.sim.scene import build_scene, load_scenario
from guider_viz.sim.trial import D405_640x480


@pytest.fixture(scope="module")
def panda():
    return RobotModel.panda(load_meshes=False)


def test_link_meshes_cover_the_arm(panda):
    links = {m.link for m in link_meshes(panda)}
    assert {"panda_link0", "panda_link4", "panda_hand", "panda_leftfinger"} <= links
    hand = np.vstack([v for v, _ in posed_meshes(panda, {}) if len(v)])
    assert hand[:, 2].max() > 0.5  # the ready pose: the arm rises above the base


def test_a_static_camera_loses_the_arm_and_keeps_the_table():
    frame = render_lab_frame("lab_kitchen", 0, 1)
    inp = frame.perception_input()
    mask = robot_pixels(
        RobotModel.panda(load_meshes=False),
        inp.joint_positions,
        inp.T_base_camera,
        inp.intrinsics,
        inp.depth_m,
        RobotFilterConfig(),
    )
    arm = (frame.object_ids == ROBOT_ID) & (frame.depth_m > 0)
    assert arm.sum() > 5000
    assert mask[arm].mean() > 0.97  # the arm is gone
    assert mask[frame.object_ids >= 0].mean() < 0.02  # and little else
    without = Pipeline().run(
        PerceptionInput(inp.rgb, inp.depth_m, inp.intrinsics, inp.T_base_camera, camera_mount=CameraMount.STATIC)
    )
    assert without.cloud.robot.sum() == 0  # no joint state: nothing masked


def test_the_wrist_camera_loses_its_fingers(panda):
    joints = arm_joints((0.5, 0.0, 0.2))
    joints.update(dict.fromkeys(panda.finger_joint_names, 0.04))
    q = np.array([joints[n] for n in panda.arm_joint_names])
    T = panda.T_base_camera(q, DEFAULT_T_HAND_CAMERA)
    scene = build_scene(load_scenario("making_tea"), 1)
    frame = SceneRenderer(scene, tuple(posed_meshes(panda, joints, "visual"))).render(
        T, D405_640x480, np.random.default_rng(0)
    )
    fingers = frame.object_ids == ROBOT_ID
    assert fingers.sum() > 200  # the fingertips are at the bottom of the wrist image
    depth = frame.depth_mm.astype(np.float32) / 1000
    inp = PerceptionInput(frame.rgb, depth, D405_640x480, T, camera_mount=CameraMount.WRIST, joint_positions=joints)
    result = Pipeline(robot=panda).run(inp)
    assert result.cloud.robot[fingers].mean() > 0.97
    assert not (result.cloud.kept & fingers).any()
    for c in result.candidates:
        assert not (c.mask & fingers).any()
