"""The robot self-filter in trial replays: the recording's joint state at the perceived frame goes
into F_static, the wrist camera's fingers disappear, and the `robot` mask is in the cached maps
and among the dashboard's overlays. A recording without joint states replays with the filter off;
one replayed with another URDF is filtered with that robot."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from guider_viz.cache import ResultCache
from guider_viz.dashboard.overlays import Overlay, overlay_colors
from guider_viz.evaluation import EvaluationConfig
from guider_viz.perception.pipeline import Pipeline
from guider_viz.perception.products import CameraMount, PerceptionMode
from guider_viz.recording import RecordingWriter
from guider_viz.replay import Latency, ReplayConfig, perceive_at, perception_input_at, replay_step, step_windows
from guider_viz.robot import DEFAULT_T_HAND_CAMERA, RobotModel
from guider_viz.robot.model import panda_urdf_path
from guider_viz.robot.meshes import posed_meshes
from guider_viz.session import Session
from guider_viz.sim.lab import arm_joints
from guider_viz.sim.render import ROBOT_ID, SceneRenderer
from guider_viz.sim.scene import build_scene, load_scenario
from guider_viz.sim.trial import D405_640x480
from guider_viz.types import StampedTransform

T0 = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000
FRAME = "camera_color_optical_frame"


def _write_frames(
    path: Path,
    rgb: np.ndarray,
    depth_mm: np.ndarray,
    joints: dict[str, float] | None,
    T_base_camera: np.ndarray,
    n: int = 3,
) -> None:
    """``n`` copies of one wrist frame with a trigger press; joint states, or else TF for the camera pose."""
    with RecordingWriter(path) as w:
        for i in range(n):
            t = T0 + i * PERIOD_NS
            w.write_color("/camera/camera/color/image_raw", t, FRAME, rgb)
            w.write_depth("/camera/camera/aligned_depth_to_color/image_raw", t, FRAME, depth_mm)
            w.write_camera_info("/camera/camera/color/camera_info", t, FRAME, D405_640x480)
            w.write_joy("/joy", t, [0.0, 0.0], [1 if i == 1 else 0, 0])
            if joints is not None:
                w.write_joint_state("/joint_states", t, list(joints), np.array(list(joints.values())))
        if joints is None:
            w.write_transforms("/tf_static", T0, [StampedTransform(T0, "panda_link0", FRAME, T_base_camera)])


@pytest.fixture(scope="module")
def wrist_scene(tmp_path_factory) -> dict:
    """A making-tea table seen by the wrist D405 with the open fingers in view (rendered from the Panda's meshes)."""
    panda = RobotModel.panda(load_meshes=False)
    joints = arm_joints((0.5, 0.0, 0.2))
    joints.update(dict.fromkeys(panda.finger_joint_names, 0.04))
    T = panda.T_base_camera(np.array([joints[n] for n in panda.arm_joint_names]), DEFAULT_T_HAND_CAMERA)
    scene = build_scene(load_scenario("making_tea"), 1)
    frame = SceneRenderer(scene, tuple(posed_meshes(panda, joints, "visual"))).render(
        T, D405_640x480, np.random.default_rng(0)
    )
    root = tmp_path_factory.mktemp("replay_robot")
    with_joints, without_joints = root / "with_joints", root / "without_joints"
    _write_frames(with_joints, frame.rgb, frame.depth_mm, joints, T)
    _write_frames(without_joints, frame.rgb, frame.depth_mm, None, T)
    return {
        "joints": joints,
        "T": T,
        "fingers": frame.object_ids == ROBOT_ID,
        "with_joints": with_joints,
        "without_joints": without_joints,
    }


def test_the_replay_input_carries_the_recorded_joints(wrist_scene):
    session = Session(wrist_scene["with_joints"])
    t = T0 + PERIOD_NS + PERIOD_NS // 2  # between two frames: the earlier one is perceived
    inp = perception_input_at(session, t, Pipeline())
    assert inp.stamp_ns == T0 + PERIOD_NS
    assert inp.joint_positions is not None
    for name, value in wrist_scene["joints"].items():
        assert inp.joint_positions[name] == pytest.approx(value, abs=1e-9)
    np.testing.assert_allclose(inp.T_base_camera, wrist_scene["T"], atol=1e-6)
    assert inp.camera_mount is CameraMount.WRIST  # posed by forward kinematics: on the hand


def test_a_replayed_step_loses_the_fingers_and_shows_them_as_an_overlay(wrist_scene, tmp_path):
    session = Session(wrist_scene["with_joints"])
    fingers = wrist_scene["fingers"]
    assert fingers.sum() > 200  # the fingertips are at the bottom of the wrist image
    window = step_windows(session.recording.trigger_times_ns(), session.recording.end_ns)[0]
    replay = replay_step(
        session,
        window,
        Pipeline(),
        PerceptionMode.GRASP,
        ("guider",),
        EvaluationConfig().intent,
        ReplayConfig(Latency.FIXED, 0.0),
    )
    robot = replay.maps.robot
    assert robot.shape == fingers.shape and robot.dtype == bool
    assert robot[fingers].mean() > 0.97  # the fingers are removed ...
    assert robot[~fingers].mean() < 0.05  # ... and little else
    assert replay.candidates
    for c in replay.candidates:
        assert not (c.mask & fingers).any()
    cache = ResultCache(tmp_path / "cache")  # the mask survives the cache
    cache.put("fp", "cfg", "step", replay)
    np.testing.assert_array_equal(cache.get("fp", "cfg", "step").maps.robot, robot)
    rgb = session.recording.rgbd_at(replay.frame_ns).color.rgb
    drawn = overlay_colors(rgb, replay.maps, Overlay.ROBOT)
    dimmed = (rgb * 0.45).astype(np.uint8)
    changed = (drawn != dimmed).any(axis=2)
    assert changed[~robot].sum() == 0 and changed[robot].mean() > 0.9  # only the robot pixels are tinted
    assert (drawn[robot][:, 0].astype(int) > drawn[robot][:, 1]).all()  # magenta


def test_without_joint_states_the_filter_is_off_and_said_once(wrist_scene, capsys):
    session = Session(wrist_scene["without_joints"])
    pipeline = Pipeline()
    for t in (T0, T0 + PERIOD_NS, T0 + 2 * PERIOD_NS):
        stamp, result = perceive_at(session, t, pipeline, PerceptionMode.GRASP)
        assert stamp == t
        assert result.input.joint_positions is None
        assert not result.cloud.robot.any()
    np.testing.assert_allclose(result.input.T_base_camera, wrist_scene["T"], atol=1e-6)  # posed from TF ...
    assert result.input.camera_mount is CameraMount.STATIC  # ... that never moves
    err = capsys.readouterr().err
    assert err.count("robot self-filter is off") == 1
    assert str(wrist_scene["without_joints"]) in err


def test_the_filter_masks_the_robot_the_recording_is_replayed_with(wrist_scene, tmp_path):
    """``--urdf`` (Session's urdf_path) picks the self-filter's robot too: a Panda whose collision meshes
    are a third larger masks more of the frame than the bundled one."""
    urdf = panda_urdf_path()
    meshes = str(urdf.parent / "meshes")
    text = urdf.read_text().replace("package://meshes", meshes)
    big = re.sub(r'(<collision>.*?<mesh filename="[^"]+")', r'\1 scale="1.35 1.35 1.35"', text, flags=re.S)
    assert big.count('scale="1.35') >= 8
    (tmp_path / "big_panda.urdf").write_text(big)
    pipeline = Pipeline()
    t = T0 + PERIOD_NS
    _, bundled = perceive_at(Session(wrist_scene["with_joints"]), t, pipeline, PerceptionMode.GRASP)
    _, bigger = perceive_at(
        Session(wrist_scene["with_joints"], urdf_path=tmp_path / "big_panda.urdf"), t, pipeline, PerceptionMode.GRASP
    )
    assert bundled.cloud.robot.sum() > 200
    assert bigger.cloud.robot.sum() > 1.2 * bundled.cloud.robot.sum()
    assert (bigger.cloud.robot | ~bundled.cloud.robot).mean() > 0.99  # it covers what the bundled one masks
