"""Short simulated trials (the scale benchmark's) and robot meshes read once per process."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from guider_viz.annotations.ground_truth import load_ground_truth
from guider_viz.robot import RobotModel
from guider_viz.robot.meshes import link_meshes
from guider_viz.sim.operator import OperatorStyle, style_params
from guider_viz.sim.trial import SimSettings, StepSpec, TrialSpec, simulate_trial, spec_hash
from guider_viz.types import CameraIntrinsics

LOW_RATE = SimSettings(
    camera_rate_hz=0.5, joint_rate_hz=10.0, joy_rate_hz=10.0, intrinsics=CameraIntrinsics(80, 60, 48.0, 48.0, 40, 30)
)
SPEC = TrialSpec("fetching_medicine", 9, 4242, (StepSpec("med 1", "medicine_pack_2"),))
BRISK = replace(style_params(OperatorStyle.FAST)[0], hold_s=(1.5, 2.5), human_time_s=(2.0, 8.0))


def test_a_trial_follows_the_operator_it_is_given_and_its_hash_says_so(tmp_path):
    truth = simulate_trial(SPEC, tmp_path / SPEC.recording_name, LOW_RATE, operator=BRISK)
    step = truth.steps[0]
    assert 2.0 <= (step.grasp_ns - step.trigger_ns) / 1e9 <= 8.0  # the default operator takes 20-95 s
    assert (step.trigger_ns - LOW_RATE.start_ns) / 1e9 <= 2.5  # the hold before the trigger
    assert load_ground_truth(tmp_path / SPEC.recording_name).spec_hash == spec_hash(SPEC, LOW_RATE, BRISK)
    assert spec_hash(SPEC, LOW_RATE, BRISK) != spec_hash(SPEC, LOW_RATE)  # so a cache of either regenerates
    assert spec_hash(SPEC, LOW_RATE, None) == spec_hash(SPEC, LOW_RATE)  # the sample's hashes are unchanged


def test_models_of_the_same_robot_share_its_mesh_files_read_only():
    first, second = RobotModel.panda(load_meshes=False), RobotModel.panda(load_meshes=False)
    a, b = link_meshes(first), link_meshes(second)
    assert [m.link for m in a] == [m.link for m in b]
    assert all(np.shares_memory(m.faces, n.faces) for m, n in zip(a, b))  # read once, not per model
    assert not any(m.faces.flags.writeable for m in a)
