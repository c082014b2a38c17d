"""Simulated trials: the recording agrees with its ground truth, with FK, and is deterministic."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from guider_viz.recording import open_recording
from guider_viz.robot import RobotModel
from guider_viz.annotations.ground_truth import load_ground_truth
from guider_viz.sim.sample import load_trials
from guider_viz.sim.trial import SimSettings, StepSpec, TrialSpec, simulate_trial

PROJECT = Path(__file__).resolve().parents[1]
FAST = SimSettings(camera_rate_hz=1.0, joint_rate_hz=25.0, joy_rate_hz=12.5)
SPEC = TrialSpec("fetching_medicine", 9, 4242, (StepSpec("med 1", "medicine_pack_2"),))


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.panda(load_meshes=False)


@pytest.fixture(scope="module")
def trial(tmp_path_factory, robot):
    folder = tmp_path_factory.mktemp("sim") / SPEC.recording_name
    truth = simulate_trial(SPEC, folder, FAST, robot=robot)
    return folder, truth


def test_recording_is_complete_and_matches_ground_truth(trial):
    folder, truth = trial
    assert load_ground_truth(folder) == truth
    with open_recording(folder) as rec:
        assert rec.profile.missing_for_replay() == []
        assert rec.robot_description and "panda_link0" in rec.robot_description
        step = truth.steps[0]
        assert step.target_name == "medicine_pack_2"
        assert 20.0 <= (step.grasp_ns - step.trigger_ns) / 1e9 <= 95.0
        joy_period = int(1e9 / FAST.joy_rate_hz)
        assert len(rec.trigger_times_ns()) == 1 and 0 <= rec.trigger_times_ns()[0] - step.trigger_ns < joy_period
        assert len(rec.gripper_times_ns()) == 1 and 0 <= rec.gripper_times_ns()[0] - step.grasp_ns < joy_period
        assert rec.intrinsics == truth.intrinsics


def test_tf_agrees_with_forward_kinematics(trial, robot):
    folder, truth = trial
    with open_recording(folder) as rec:
        js = rec.joint_states
        q = js.columns(robot.arm_joint_names)
        for k in np.linspace(0, len(js) - 1, 7).astype(int):
            t = int(js.times_ns[k])
            T_tf = rec.tf.lookup(robot.base_link, "camera_color_optical_frame", t)
            T_fk = robot.T_base_camera(q[k], np.array(truth.T_hand_camera))
            np.testing.assert_allclose(T_tf, T_fk, atol=1e-9)


def test_grasp_happens_at_the_target(trial, robot):
    folder, truth = trial
    step = truth.steps[0]
    with open_recording(folder) as rec:
        q = rec.joint_states.at(step.grasp_ns)
        arm = np.array([q.as_dict()[n] for n in robot.arm_joint_names])
        tcp = robot.T_base_tcp(arm)[:3, 3]
        target = np.array(truth.object(step.target_object_id).grasp_point_base)
        assert np.linalg.norm(tcp[:2] - target[:2]) < 0.015
        assert abs(tcp[2] - target[2]) < 0.03
        others = [
            np.linalg.norm(tcp[:2] - np.array(o.grasp_point_base)[:2])
            for o in truth.objects
            if o.object_id != step.target_object_id
        ]
        assert min(others) > 0.03


def test_target_pixels_are_where_its_pose_projects(trial):
    folder, truth = trial
    step = truth.steps[0]
    target = truth.object(step.target_object_id)
    with open_recording(folder) as rec:
        frame = rec.rgbd_at(step.trigger_ns)
        T_base_camera = rec.tf.lookup("panda_link0", "camera_color_optical_frame", frame.stamp_ns)
        top = np.array(target.center_base)
        top[2] = top[2] + target.size[2] / 2  # centre of the top face
        p_cam = np.linalg.inv(T_base_camera) @ np.append(top, 1.0)
        u, v = frame.intrinsics.project(p_cam[None, :3])[0]
        assert 0 <= u < frame.intrinsics.width and 0 <= v < frame.intrinsics.height
        patch = frame.depth.depth_m[int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3]
        assert np.median(patch[patch > 0]) == pytest.approx(p_cam[2], abs=0.006)
        table_point = np.linalg.inv(T_base_camera) @ np.array([top[0], top[1] + 0.3, 0.0, 1.0])
        assert p_cam[2] < table_point[2]  # the object stands out of the table toward the camera


def test_generation_is_deterministic(trial, tmp_path, robot):
    folder, truth = trial
    again = simulate_trial(SPEC, tmp_path / SPEC.recording_name, FAST, robot=robot)
    assert again == truth
    first = folder / f"{folder.name}_0.mcap"
    second = tmp_path / SPEC.recording_name / f"{SPEC.recording_name}_0.mcap"
    assert first.read_bytes() == second.read_bytes()
    other = simulate_trial(TrialSpec(SPEC.scenario, 9, 4243, SPEC.steps), tmp_path / "other", FAST, robot=robot)
    assert other.objects[0].T_base_object != truth.objects[0].T_base_object


def test_sample_spec_follows_the_paper_protocol():
    settings, trials = load_trials(PROJECT / "sample_data" / "trials.toml")
    by_scenario: dict[str, list[TrialSpec]] = {}
    for t in trials:
        by_scenario.setdefault(t.scenario, []).append(t)
    assert {k: len(v) for k, v in by_scenario.items()} == {
        "making_tea": 3,
        "fetching_medicine": 4,
        "finding_belongings": 1,
    }
    assert sum(len(t.steps) for t in trials) == 20
    assert [s.name for s in by_scenario["finding_belongings"][0].steps] == [
        "medicine",
        "cellphone",
        "glue stick",
        "tape",
        "lens cleaner",
        "bag handle",
    ]
    assert settings.camera_rate_hz > 0


def test_recorded_robot_description_wins(trial, tmp_path):
    from guider_viz.robot import panda_urdf_path, robot_for_recording

    folder, _ = trial
    with open_recording(folder) as rec:
        recorded = robot_for_recording(rec.robot_description, load_meshes=True, source=f"{folder}:/robot_description")
    assert recorded.source.endswith(":/robot_description") and not recorded.missing_meshes
    q = np.array([0.1, -0.5, 0.2, -2.0, 0.1, 1.6, 0.5])
    np.testing.assert_allclose(recorded.T_base_tcp(q), RobotModel.panda(load_meshes=False).T_base_tcp(q), atol=1e-12)
    # A URDF given by path wins over the recording's; here a Panda with a longer first link.
    longer = tmp_path / "panda_long.urdf"
    text = panda_urdf_path().read_text().replace('xyz="0 0 0.333"', 'xyz="0 0 0.433"', 1)
    assert text != panda_urdf_path().read_text()
    longer.write_text(text)
    chosen = robot_for_recording(rec.robot_description, longer, load_meshes=False)
    assert chosen.T_base_hand(q)[2, 3] != pytest.approx(recorded.T_base_hand(q)[2, 3])
