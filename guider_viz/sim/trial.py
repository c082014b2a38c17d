"""One simulated trial: scene + operator + Panda IK + wrist-camera rendering -> a ROS 2 recording.

The recording carries what a real GUIDER session records: wrist colour and
aligned depth (with camera info), joint states of the arm and fingers, /tf
(base -> hand from forward kinematics) and /tf_static (hand -> camera), Joy
messages with the trigger and gripper buttons and the joystick axes, and the
robot description. Its ground truth goes into ``ground_truth.json`` beside it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from guider_viz.errors import ConfigError
from guider_viz.geometry import make_transform, rotation_about_axis
from guider_viz.recording import RecordingWriter
from guider_viz.robot import (
    DEFAULT_T_HAND_CAMERA,
    PANDA_MAX_OPENING_M,
    PANDA_READY_POSE,
    RobotModel,
    panda_urdf_path,
    solve_ik,
)
from guider_viz.annotations.ground_truth import GroundTruth, GroundTruthObject, GroundTruthStep
from guider_viz.sim.operator import OperatorParams, OperatorTrace, StepGoal, simulate_operator
from guider_viz.sim.render import SceneRenderer
from guider_viz.sim.scene import Scene, SceneObject, build_scene, load_scenario
from guider_viz.types import CameraIntrinsics, StampedTransform

#: A RealSense D405 colour stream at 640x480 (its factory intrinsics are close to this).
D405_640x480 = CameraIntrinsics(width=640, height=480, fx=385.0, fy=385.0, cx=320.0, cy=240.0)

COLOR_TOPIC = "/camera/camera/color/image_raw"
DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
CAMERA_INFO_TOPIC = "/camera/camera/color/camera_info"
CAMERA_FRAME = "camera_color_optical_frame"
TRIGGER_BUTTON = 0
GRIPPER_BUTTON = 1
_BUTTON_HOLD_NS = 200_000_000
_FIRST_TRIAL_START_NS = 1_772_445_600_000_000_000  # 2026-03-02 10:00 UTC: a fixed, plausible clock


@dataclass(frozen=True)
class StepSpec:
    """A step of a trial: its name and the scenario object that is the true target."""

    name: str
    target: str


@dataclass(frozen=True)
class TrialSpec:
    """A trial to simulate: scenario, trial number, seed and its steps."""

    scenario: str
    trial: int
    seed: int
    steps: tuple[StepSpec, ...]

    @property
    def recording_name(self) -> str:
        return f"{self.scenario}_trial{self.trial}"


@dataclass(frozen=True)
class SimSettings:
    """Rates and encodings of the simulated sensors."""

    camera_rate_hz: float = 5.0  # colour + aligned depth
    joint_rate_hz: float = 50.0  # joint states and /tf
    joy_rate_hz: float = 10.0  # sensor_msgs/Joy
    color_format: str = "jpeg"  # rgb8 | bgr8 | jpeg | png
    depth_format: str = "compressedDepth"  # 16UC1 | 32FC1 | compressedDepth
    intrinsics: CameraIntrinsics = D405_640x480
    start_ns: int = _FIRST_TRIAL_START_NS

    def __post_init__(self) -> None:
        if not 0 < self.camera_rate_hz <= self.joint_rate_hz:
            raise ConfigError("camera_rate_hz must be positive and at most joint_rate_hz")
        if self.joy_rate_hz <= 0:
            raise ConfigError("joy_rate_hz must be positive")


def _vec3(values) -> tuple[float, float, float]:
    """Three numbers (a position or a size) as floats."""
    x, y, z = (float(v) for v in values)
    return x, y, z


def spec_hash(spec: TrialSpec, settings: SimSettings, operator: OperatorParams | None = None) -> str:
    """A hash of everything that determines a trial's recording (to know when to regenerate); ``operator``:
    the operator it was simulated with, when not the default one."""
    parts = [asdict(spec), asdict(settings)] + ([] if operator is None else [asdict(operator)])
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _closing_yaw(obj: SceneObject) -> float:
    """Base-frame angle of the direction the fingers should close along: the object's narrower side."""
    R = obj.T_base_object[:3, :3]
    axis = R[:, 0] if obj.size[0] <= obj.size[1] else R[:, 1]
    return float(np.arctan2(axis[1], axis[0]))


def _step_goal(scene: Scene, target: SceneObject, present: list[SceneObject]) -> StepGoal:
    grasp = np.array(target.grasp_point_base, dtype=float)
    grasp[2] = max(grasp[2] - 0.012, scene.table.height + 0.012)  # the pads close a little below the top
    return StepGoal(
        target_id=target.object_id,
        grasp_point=grasp,
        yaw=_closing_yaw(target),
        grasp_width_m=float(min(target.size[0], target.size[1], PANDA_MAX_OPENING_M)),
        distractor_points=tuple(np.array(o.grasp_point_base, dtype=float) for o in present if o is not target),
    )


def _hold_position(scene: Scene, rng: np.random.Generator) -> np.ndarray:
    """Where the operator parks the TCP: above the objects, 0.33-0.38 m over the table."""
    centre = np.mean([o.grasp_point_base for o in scene.objects], axis=0)
    offset = rng.uniform(-0.04, 0.04, size=2)
    return np.array([centre[0] - 0.05 + offset[0], centre[1] + offset[1], scene.table.height + rng.uniform(0.33, 0.38)])


def _joint_trajectory(robot: RobotModel, trace: OperatorTrace, source: str) -> np.ndarray:
    """Arm joint positions following the TCP trace (IK seeded with the previous solution)."""
    q = np.array(PANDA_READY_POSE)
    R_ready = robot.T_base_tcp(q)[:3, :3]
    closing_ready = R_ready[:, 1]  # the fingers slide along the hand's y axis
    yaw_ready = float(np.arctan2(closing_ready[1], closing_ready[0]))
    out = np.empty((len(trace.times_ns), 7))
    for k, (p, yaw) in enumerate(zip(trace.positions, trace.yaws)):
        T = make_transform(rotation_about_axis(np.array([0.0, 0.0, 1.0]), yaw - yaw_ready) @ R_ready, p)
        result = solve_ik(robot, T, q, q_rest=np.array(PANDA_READY_POSE))
        if not result.converged and result.position_error_m > 2e-3:
            raise ConfigError(
                f"{source}: the simulated TCP left the Panda's reach at {trace.times_ns[k] / 1e9:.2f} s "
                f"({p.round(3).tolist()})"
            )
        q = result.q
        out[k] = q
    return out


def _start_yaw(robot: RobotModel) -> float:
    closing = robot.T_base_tcp(np.array(PANDA_READY_POSE))[:3, 1]
    return float(np.arctan2(closing[1], closing[0]))


def simulate_trial(
    spec: TrialSpec,
    out_path: Path,
    settings: SimSettings = SimSettings(),
    robot: RobotModel | None = None,
    start_ns: int | None = None,
    operator: OperatorParams | None = None,
) -> GroundTruth:
    """Simulate ``spec`` and write its recording (rosbag2 folder) and ground truth to ``out_path``.

    ``operator``: how the simulated operator moves (default: the sample's careful joystick operator); it
    is driven at the joint-state rate whatever its ``rate_hz``.
    """
    robot = robot or RobotModel.panda(load_meshes=False)
    scene = build_scene(load_scenario(spec.scenario), spec.seed)
    names = {o.name: o for o in scene.objects}
    missing = [s.target for s in spec.steps if s.target not in names]
    if missing:
        raise ConfigError(
            f"trial {spec.recording_name}: no object named {', '.join(missing)} in scenario {spec.scenario}"
        )
    rng = np.random.default_rng(spec.seed)
    present = list(scene.objects)
    goals = []
    for step in spec.steps:
        target = names[step.target]
        goals.append(_step_goal(scene, target, present))
        present.remove(target)
    params = replace(operator or OperatorParams(), rate_hz=settings.joint_rate_hz)
    trace = simulate_operator(rng, _hold_position(scene, rng), _start_yaw(robot), goals, params)
    q_arm = _joint_trajectory(robot, trace, spec.recording_name)
    t0 = settings.start_ns if start_ns is None else start_ns
    _write_recording(out_path, scene, robot, trace, q_arm, settings, t0, rng)
    truth = GroundTruth(
        scenario=spec.scenario,
        trial=spec.trial,
        seed=spec.seed,
        spec_hash=spec_hash(spec, settings, operator),
        steps=tuple(
            GroundTruthStep(
                i,
                s.name,
                t0 + int(st.trigger_ns),
                t0 + int(st.grasp_ns),
                t0 + int(st.removed_ns),
                st.target_id,
                names[s.target].name,
            )
            for i, (s, st) in enumerate(zip(spec.steps, trace.steps))
        ),
        objects=tuple(
            GroundTruthObject(
                o.object_id,
                o.name,
                tuple(map(tuple, o.T_base_object.tolist())),
                _vec3(o.size),
                _vec3(o.center_base),
                _vec3(o.grasp_point_base),
            )
            for o in scene.objects
        ),
        intrinsics=settings.intrinsics,
        T_hand_camera=tuple(map(tuple, DEFAULT_T_HAND_CAMERA.tolist())),
    )
    truth.save(out_path)
    return truth


def _scene_at(scene: Scene, removed: list[tuple[int, int]], t_rel_ns: int) -> Scene:
    """The scene with the objects already lifted away by ``t_rel_ns``."""
    gone = {object_id for when, object_id in removed if when <= t_rel_ns}
    return replace(scene, objects=tuple(o for o in scene.objects if o.object_id not in gone))


def _write_recording(
    out_path: Path,
    scene: Scene,
    robot: RobotModel,
    trace: OperatorTrace,
    q_arm: np.ndarray,
    settings: SimSettings,
    t0: int,
    rng: np.random.Generator,
) -> None:
    arm_names = robot.arm_joint_names
    finger_names = robot.finger_joint_names
    removed = [(int(s.removed_ns), s.target_id) for s in trace.steps]
    renderers: dict[frozenset[int], SceneRenderer] = {}
    camera_every = max(int(round(settings.joint_rate_hz / settings.camera_rate_hz)), 1)
    joy_every = max(int(round(settings.joint_rate_hz / settings.joy_rate_hz)), 1)
    presses = [(int(s.trigger_ns), TRIGGER_BUTTON) for s in trace.steps] + [
        (int(s.grasp_ns), GRIPPER_BUTTON) for s in trace.steps
    ]
    velocities = np.gradient(trace.positions, axis=0) * settings.joint_rate_hz
    T_hand_camera = DEFAULT_T_HAND_CAMERA
    with RecordingWriter(out_path) as w:
        w.write_string("/robot_description", t0, panda_urdf_path().read_text())
        w.write_transforms("/tf_static", t0, [StampedTransform(t0, robot.hand_link, CAMERA_FRAME, T_hand_camera)])
        for k, t_rel in enumerate(trace.times_ns):
            t = t0 + int(t_rel)
            fingers = np.full(len(finger_names), trace.openings[k] / 2)
            w.write_joint_state("/joint_states", t, (*arm_names, *finger_names), np.concatenate([q_arm[k], fingers]))
            T_base_hand = robot.T_base_hand(q_arm[k])
            w.write_transforms("/tf", t, [StampedTransform(t, robot.base_link, robot.hand_link, T_base_hand)])
            if k % joy_every == 0:
                buttons = [0, 0]
                for when, button in presses:
                    if when <= t_rel < when + _BUTTON_HOLD_NS:
                        buttons[button] = 1
                axes = np.clip(velocities[k] / 0.06, -1, 1)
                w.write_joy("/joy", t, [float(axes[0]), float(axes[1]), float(axes[2])], buttons)
            if k % camera_every == 0:
                current = _scene_at(scene, removed, int(t_rel))
                key = frozenset(o.object_id for o in current.objects)
                renderer = renderers.get(key)
                if renderer is None:
                    renderer = renderers[key] = SceneRenderer(current)
                frame = renderer.render(T_base_hand @ T_hand_camera, settings.intrinsics, rng)
                w.write_camera_info(CAMERA_INFO_TOPIC, t, CAMERA_FRAME, settings.intrinsics)
                compressed_color = settings.color_format in ("jpeg", "png")
                w.write_color(
                    COLOR_TOPIC + ("/compressed" if compressed_color else ""),
                    t,
                    CAMERA_FRAME,
                    frame.rgb,
                    settings.color_format,
                )
                compressed_depth = settings.depth_format == "compressedDepth"
                w.write_depth(
                    DEPTH_TOPIC + ("/compressedDepth" if compressed_depth else ""),
                    t,
                    CAMERA_FRAME,
                    frame.depth_mm,
                    settings.depth_format,
                )
