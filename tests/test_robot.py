"""Robot model: URDF loading, fast FK against yourdfpy, Jacobian, IK and the wrist camera."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from guider_viz.errors import RobotModelError
from guider_viz.geometry import invert_transform, make_transform, rotation_about_axis
from guider_viz.robot import (
    DEFAULT_T_HAND_CAMERA,
    PANDA_MAX_OPENING_M,
    PANDA_READY_POSE,
    PANDA_TCP_OFFSET_M,
    RobotModel,
    panda_urdf_path,
    resolve_mesh_path,
    rotation_log,
    solve_ik,
)

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.panda()


def random_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(model.arm_lower_limits, model.arm_upper_limits)


def yourdfpy_pose(model: RobotModel, q: np.ndarray, finger: float, link: str) -> np.ndarray:
    cfg = {name: float(v) for name, v in zip(model.arm_joint_names, q)}
    cfg["panda_finger_joint1"] = float(finger)
    model.urdf.update_cfg(cfg)
    return model.urdf.get_transform(link, model.base_link)


# -- loading ----------------------------------------------------------------------------


def test_panda_loads_with_meshes_and_joints(panda: RobotModel) -> None:
    assert panda.base_link == "panda_link0"
    assert panda.hand_link == "panda_hand"
    assert panda.arm_joint_names == ARM_JOINTS
    assert panda.finger_joint_names == ("panda_finger_joint1", "panda_finger_joint2")
    assert panda.missing_meshes == ()
    graph = panda.urdf.scene.graph
    with_mesh = {graph.transforms.parents[node] for node in graph.nodes_geometry}
    expected = {f"panda_link{i}" for i in range(8)} | {"panda_hand", "panda_leftfinger", "panda_rightfinger"}
    assert with_mesh == expected
    assert panda.arm_lower_limits.shape == panda.arm_upper_limits.shape == (7,)
    assert np.all(panda.arm_lower_limits < panda.arm_upper_limits)
    assert np.allclose(panda.finger_upper_limits, [0.04, 0.04])
    assert math.isclose(panda.finger_upper_limits.sum(), PANDA_MAX_OPENING_M)
    assert np.allclose(panda.ready_pose, PANDA_READY_POSE)


def test_from_urdf_string_without_meshes_does_kinematics(panda: RobotModel) -> None:
    text = panda_urdf_path().read_text()
    bare = RobotModel.from_urdf_string(text)
    assert len(bare.urdf.scene.geometry) == 0
    assert bare.arm_joint_names == ARM_JOINTS
    q = random_q(bare, np.random.default_rng(1))
    assert np.allclose(bare.T_base_tcp(q), panda.T_base_tcp(q), atol=1e-12)


def test_from_urdf_string_with_mesh_root_loads_meshes() -> None:
    text = panda_urdf_path().read_text()
    model = RobotModel.from_urdf_string(text, mesh_root=panda_urdf_path().parent)
    assert model.missing_meshes == ()
    assert len(model.urdf.scene.geometry) > 10


def test_missing_urdf_file_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "nowhere" / "robot.urdf"
    with pytest.raises(RobotModelError, match="no such URDF file") as info:
        RobotModel.from_urdf_path(path)
    assert str(path) in str(info.value)


def test_broken_xml_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "broken.urdf"
    path.write_text('<robot name="x"><link name="a"></robot')
    with pytest.raises(RobotModelError, match="invalid URDF XML") as info:
        RobotModel.from_urdf_path(path)
    assert str(path) in str(info.value)


def test_broken_string_names_the_source() -> None:
    with pytest.raises(RobotModelError, match="rec.mcap:/robot_description"):
        RobotModel.from_urdf_string("<robot><link", source="rec.mcap:/robot_description")
    with pytest.raises(RobotModelError, match="not a URDF"):
        RobotModel.from_urdf_string("<sdf/>")


def test_urdf_without_hand_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(
        '<robot name="arm"><link name="a"/><link name="b"/>'
        '<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>'
    )
    with pytest.raises(RobotModelError, match="hand") as info:
        RobotModel.from_urdf_path(path)
    assert str(path) in str(info.value)
    model = RobotModel.from_urdf_path(path, hand_link="b")
    assert model.arm_joint_names == ("j",)
    assert model.finger_joint_names == ()


def test_ros_package_paths_resolve(tmp_path: Path) -> None:
    pkg = tmp_path / "franka_description"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "meshes" / "visual").mkdir(parents=True)
    mesh = pkg / "meshes" / "visual" / "link0.dae"
    mesh.write_text("")
    reference = "package://franka_description/meshes/visual/link0.dae"
    assert resolve_mesh_path(reference, pkg / "urdf") == mesh
    assert resolve_mesh_path(reference, tmp_path) == mesh
    assert resolve_mesh_path("../meshes/visual/link0.dae", pkg / "urdf").resolve() == mesh
    assert resolve_mesh_path("package://meshes/collision/hand.obj", panda_urdf_path().parent).is_file()


# -- forward kinematics ---------------------------------------------------------------


def test_fast_fk_matches_yourdfpy(panda: RobotModel) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = random_q(panda, rng)
        finger = rng.uniform(0.0, 0.04)
        hand = yourdfpy_pose(panda, q, finger, "panda_hand")
        assert np.allclose(panda.T_base_hand(q), hand, atol=1e-9, rtol=0)
        assert np.allclose(panda.T_base_tcp(q), hand @ panda.T_hand_tcp, atol=1e-9, rtol=0)
        poses = panda.link_poses({**dict(zip(panda.arm_joint_names, q)), "panda_finger_joint1": finger})
        for link in ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_link4", "panda_grasptarget"):
            expected = yourdfpy_pose(panda, q, finger, link)
            assert np.allclose(poses[link], expected, atol=1e-9, rtol=0), link


def test_link_poses_covers_every_link_and_defaults(panda: RobotModel) -> None:
    poses = panda.link_poses({"some_other_joint": 1.0})
    assert set(poses) == {link.name for link in panda.urdf.robot.links}
    assert np.allclose(poses["panda_hand"], panda.T_base_hand(panda.ready_pose), atol=1e-12)
    opened = panda.link_poses({"panda_finger_joint1": 0.03})
    gap = opened["panda_leftfinger"][:3, 3] - opened["panda_rightfinger"][:3, 3]
    assert math.isclose(np.linalg.norm(gap), 0.06, abs_tol=1e-12)
    uneven = panda.link_poses({"panda_finger_joint1": 0.03, "panda_finger_joint2": 0.01})
    gap = uneven["panda_leftfinger"][:3, 3] - uneven["panda_rightfinger"][:3, 3]
    assert math.isclose(np.linalg.norm(gap), 0.04, abs_tol=1e-12)


def test_tcp_is_between_the_fingertips(panda: RobotModel) -> None:
    q = panda.ready_pose
    T_hand = panda.T_base_hand(q)
    tcp = panda.T_base_tcp(q)
    assert np.allclose(tcp[:3, 3], T_hand[:3, 3] + PANDA_TCP_OFFSET_M * T_hand[:3, 2])
    assert np.allclose(tcp[:3, :3], T_hand[:3, :3])
    # At the ready pose the hand points straight down.
    assert T_hand[2, 2] < -0.999
    finger = panda.link_poses({})["panda_leftfinger"]
    along = (invert_transform(T_hand) @ finger)[2, 3]
    assert along < PANDA_TCP_OFFSET_M < along + 0.0539  # the finger mesh is 0.0539 m long


def test_jacobian_matches_finite_differences(panda: RobotModel) -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(10):
        q = random_q(panda, rng)
        J = panda.jacobian_tcp(q)
        assert J.shape == (6, 7)
        numeric = np.empty((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            Tp, Tm = panda.T_base_tcp(q + dq), panda.T_base_tcp(q - dq)
            numeric[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            numeric[3:, i] = rotation_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
        assert np.allclose(J, numeric, atol=1e-7, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.5, 2.0, math.pi - 1e-3, math.pi - 1e-7])
def test_rotation_log_inverts_rodrigues(angle: float) -> None:
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    assert np.allclose(rotation_log(rotation_about_axis(axis, angle)), axis * angle, atol=1e-9)


# -- wrist camera -----------------------------------------------------------------------


def test_camera_looks_along_the_fingers_at_the_grasp_region(panda: RobotModel) -> None:
    rng = np.random.default_rng(5)
    for q in [panda.ready_pose, random_q(panda, rng), random_q(panda, rng)]:
        T_hand = panda.T_base_hand(q)
        T_cam = panda.T_base_camera(q)
        assert np.allclose(T_cam, T_hand @ DEFAULT_T_HAND_CAMERA)
        angle = math.degrees(math.acos(float(T_cam[:3, 2] @ T_hand[:3, 2])))
        assert 5.0 < angle < 25.0
        target = panda.T_base_tcp(q)[:3, 3] + 0.25 * T_hand[:3, 2]
        p = (invert_transform(T_cam) @ np.append(target, 1.0))[:3]
        assert p[2] > 0
        u, v = 385 * p[0] / p[2] + 320, 385 * p[1] / p[2] + 240
        assert 640 / 3 < u < 2 * 640 / 3 and 480 / 3 < v < 2 * 480 / 3
    rotation = DEFAULT_T_HAND_CAMERA[:3, :3]
    assert np.allclose(rotation.T @ rotation, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1.0)
    assert 0.05 < np.linalg.norm(DEFAULT_T_HAND_CAMERA[:2, 3]) < 0.07


# -- inverse kinematics -----------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    offset=st.lists(st.floats(-0.6, 0.6), min_size=7, max_size=7),
    perturbation=st.lists(st.floats(-0.1, 0.1), min_size=7, max_size=7),
)
def test_ik_round_trip(panda: RobotModel, offset: list[float], perturbation: list[float]) -> None:
    q_true = np.clip(panda.ready_pose + np.array(offset), panda.arm_lower_limits, panda.arm_upper_limits)
    target = panda.T_base_tcp(q_true)
    result = solve_ik(panda, target, q_true + np.array(perturbation))
    assert result.converged
    assert result.position_error_m <= 1e-4 and result.rotation_error_rad <= 1e-3
    assert np.all(result.q >= panda.arm_lower_limits) and np.all(result.q <= panda.arm_upper_limits)
    reached = panda.T_base_tcp(result.q)
    assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) <= 1e-4
    assert np.linalg.norm(rotation_log(target[:3, :3] @ reached[:3, :3].T)) <= 1e-3


def test_ik_from_ready_pose_to_targets_20_to_30_cm_away(panda: RobotModel) -> None:
    rng = np.random.default_rng(11)
    start = panda.T_base_tcp(panda.ready_pose)
    for _ in range(12):
        direction = rng.normal(size=3)
        shift = direction / np.linalg.norm(direction) * rng.uniform(0.2, 0.3)
        tilt = rotation_about_axis(rng.normal(size=3), rng.uniform(0.0, 0.4))
        target = make_transform(tilt @ start[:3, :3], start[:3, 3] + shift)
        result = solve_ik(panda, target, panda.ready_pose)
        assert result.converged, (shift, result)
        assert result.iterations <= 20
        assert np.all(result.q >= panda.arm_lower_limits) and np.all(result.q <= panda.arm_upper_limits)


def test_ik_tracks_a_smooth_trajectory_in_few_iterations(panda: RobotModel) -> None:
    q = panda.ready_pose.copy()
    start = panda.T_base_tcp(q)
    for k in range(1, 101):
        target = start.copy()
        target[:3, 3] += [0.002 * k, 0.001 * k, -0.001 * k]  # 2.4 mm per step
        target[:3, :3] = rotation_about_axis(np.array([0.0, 1.0, 0.0]), 0.003 * k) @ start[:3, :3]
        result = solve_ik(panda, target, q)
        assert result.converged and result.iterations <= 3
        assert np.linalg.norm(result.q - q) < 0.05  # no jump to another branch
        q = result.q


def test_ik_seed_already_at_target_and_unreachable_target(panda: RobotModel) -> None:
    q = panda.ready_pose
    result = solve_ik(panda, panda.T_base_tcp(q), q)
    assert result.converged and result.iterations == 0 and np.array_equal(result.q, q)
    far = panda.T_base_tcp(q)
    far[:3, 3] = [2.0, 0.0, 0.5]
    result = solve_ik(panda, far, q, max_iterations=30)
    assert not result.converged and result.iterations == 30
    assert result.position_error_m > 1.0
    assert np.all(result.q >= panda.arm_lower_limits) and np.all(result.q <= panda.arm_upper_limits)
