"""Replaying a recorded step as GUIDER ran it: F_static at the trigger, then the evolving phase.

For each step: the trigger t0, F_static on the last frame at or before t0, and
the evolving phase from t_s = t0 + the pipeline's measured runtime ("faithful":
the arm keeps moving while perception runs) or + a fixed latency (deterministic),
with every end-effector sample at the recorded rate until the next step's
trigger or the recording's end. Every estimator sees the same candidates.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from functools import cache
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.evaluation_config import Latency, ReplayConfig
from guider_viz.intent import GateTapes, IntentConfig, belief_trace, make_estimator
from guider_viz.kinematics_trace import camera_frame_id, camera_pose
from guider_viz.perception.cli import WRIST_MOTION_M
from guider_viz.perception.pipeline import Pipeline
from guider_viz.perception.products import CameraMount, PerceptionInput, PerceptionMode, PerceptionResult
from guider_viz.session import Session
from guider_viz.types import BeliefTrace, Candidate, StageTiming

if TYPE_CHECKING:
    from guider_viz.retrigger import Reperception


@dataclass(frozen=True)
class StepWindow:
    """Step ``index`` of a recording: its trigger t0 and where its evolving phase must end."""

    index: int
    trigger_ns: int
    end_ns: int


def step_windows(trigger_times_ns: Sequence[int], end_ns: int) -> tuple[StepWindow, ...]:
    """One window per trigger, each ending at the next trigger (the last at ``end_ns``)."""
    triggers = sorted(int(t) for t in trigger_times_ns)
    ends = triggers[1:] + [int(end_ns)]
    return tuple(StepWindow(i, t, e) for i, (t, e) in enumerate(zip(triggers, ends)))


@dataclass(frozen=True)
class PerceptionMaps:
    """The 2D products of F_static that views overlay on the image (compact, cacheable)."""

    saliency: np.ndarray = field(repr=False)  # HxW uint8: S' = S·M scaled to 0..255
    clearance: np.ndarray = field(repr=False)  # HxW bool: M_pi
    instances: np.ndarray = field(repr=False)  # HxW int16: 0 none, else the object id of the kept mask
    fused: np.ndarray = field(repr=False)  # HxW uint8: P scaled to 0..255
    grasp: np.ndarray = field(repr=False)  # HxW bool: G = closing(A_rect)
    robot: np.ndarray = field(repr=False)  # HxW bool: pixels the robot self-filter removed
    regions: np.ndarray = field(repr=False)  # HxW int32: candidate id per pixel, 0 none
    rectangles: np.ndarray = field(repr=False)  # (R, 4, 2) float32 pixel corners of the grasp rectangles
    plane_normal_base: np.ndarray | None = field(repr=False)  # (3,) support plane in the base frame ...
    plane_point_base: np.ndarray | None = field(repr=False)  # ... through this point; None without a plane

    @classmethod
    def from_result(cls, result: PerceptionResult) -> "PerceptionMaps":
        instances = np.zeros(result.input.shape, dtype=np.int16)
        for part, object_id in zip(result.objects.parts, result.objects.part_objects):
            instances[part] = object_id
        corners = [r.corners_uv() for r in result.advanced.rectangles]
        plane = result.plane.plane
        normal = point = None
        if plane is not None:
            T = result.input.T_base_camera
            n_cam = np.asarray(plane.normal, dtype=float) / np.linalg.norm(plane.normal)
            normal = T[:3, :3] @ n_cam
            point = T[:3, :3] @ (-plane.offset_m * n_cam) + T[:3, 3]
        up = result.at_source  # products are at the working resolution; views draw on the source frame
        return cls(
            saliency=up(np.clip(result.saliency.cleared * 255, 0, 255).astype(np.uint8)),
            clearance=up(result.plane.clearance_mask.copy()),
            instances=up(instances),
            fused=up(np.clip(result.fused.probability * 255, 0, 255).astype(np.uint8)),
            grasp=up(result.refined.grasp_mask.copy()),
            robot=up(result.cloud.robot.copy()),
            regions=up(result.candidate_set.region_labels.astype(np.int32)),
            rectangles=np.array(corners, dtype=np.float32).reshape(-1, 4, 2) * np.float32(result.source_scale),
            plane_normal_base=normal,
            plane_point_base=point,
        )


@dataclass(frozen=True)
class StepReplay:
    """One replayed step: what F_static found at the trigger and each estimator's belief trace."""

    window: StepWindow
    mode: PerceptionMode
    frame_ns: int  # stamp of the frame F_static ran on
    start_ns: int  # t_s, the evolving start
    candidates: tuple[Candidate, ...]
    reason: str | None  # why there are no candidates, when there are none
    timings: tuple[StageTiming, ...]
    maps: PerceptionMaps
    traces: Mapping[str, BeliefTrace]
    retriggers: tuple[Reperception, ...] = ()  # F_static re-run in the evolving phase (guider_viz.retrigger)

    @property
    def runtime_s(self) -> float:
        return float(sum(t.seconds for t in self.timings))

    @property
    def scored_candidates(self) -> tuple[Candidate, ...]:
        """The candidates of the traces' columns: the trigger's, then those of each re-run."""
        return self.candidates + tuple(c for r in self.retriggers for c in r.candidates)


def frame_at_or_before(session: Session, t_ns: int) -> int:
    """Index of the last colour frame stamped at or before ``t_ns`` (the first frame if none is)."""
    times = session.recording.color.times_ns
    return max(int(np.searchsorted(times, t_ns, side="right")) - 1, 0)


@cache
def _say_filter_off(path: str, why: str) -> None:
    """Print, once per recording, why the robot self-filter is off in its replays."""
    print(f"guider-viz: warning: {path}: {why}; the robot self-filter is off in its replays", file=sys.stderr)


def joints_at(session: Session, t_ns: int, pipeline: Pipeline) -> dict[str, float] | None:
    """The joint state at ``t_ns`` for the robot self-filter (the recording's robot); None (said once
    per recording) when the recording has no joint states or they lack an arm joint of that robot."""
    if not pipeline.config.robot_filter.enabled:
        return None
    rec = session.recording
    try:
        state = rec.joint_states.at(t_ns).as_dict()
    except RecordingError as exc:
        _say_filter_off(str(rec.path), exc.problem)
        return None
    missing = [n for n in session.robot.arm_joint_names if n not in state]
    if missing:
        _say_filter_off(str(rec.path), f"its joint states lack {', '.join(missing)} of the self-filter's robot")
        return None
    return {n: float(v) for n, v in state.items() if np.isfinite(v)}


def camera_mount(session: Session) -> CameraMount:
    """WRIST for a camera posed by forward kinematics or one that moves in the base frame during the
    recording (as ``perceive`` decides), else STATIC: it picks the workspace limits."""
    rec, robot = session.recording, session.robot
    frame = camera_frame_id(rec)
    if not (frame and rec.tf.can_transform(robot.base_link, frame)):
        return CameraMount.WRIST
    times = np.linspace(rec.start_ns, rec.end_ns, 9).astype(np.int64)
    positions = np.array([camera_pose(rec, robot, int(t))[:3, 3] for t in times])
    return CameraMount.WRIST if float(np.ptp(positions, axis=0).max()) > WRIST_MOTION_M else CameraMount.STATIC


def perception_input_at(session: Session, t_ns: int, pipeline: Pipeline) -> PerceptionInput:
    """The frame the system had at ``t_ns`` with its pose in the base frame of that moment, the
    camera's mount and the joint state at its stamp (the robot self-filter's input)."""
    rec = session.recording
    i = frame_at_or_before(session, t_ns)
    frame = rec.rgbd_at(int(rec.color.times_ns[i]))
    if frame.intrinsics is None:
        raise RecordingError(rec.path, "no camera info: intrinsics are needed for perception")
    T_base_camera = camera_pose(rec, session.robot, frame.stamp_ns)
    return PerceptionInput(
        frame.color.rgb,
        frame.depth.depth_m,
        frame.intrinsics,
        T_base_camera,
        frame.stamp_ns,
        camera_mount(session),
        joints_at(session, frame.stamp_ns, pipeline),
    )


def perceive_at(session: Session, t_ns: int, pipeline: Pipeline, mode: PerceptionMode) -> tuple[int, PerceptionResult]:
    """F_static on the frame the system had at ``t_ns`` (its stamp, the result), the recording's robot
    (``--urdf``, its robot_description or the bundled Panda: ``session.robot``) filtered out."""
    inp = perception_input_at(session, t_ns, pipeline)
    return inp.stamp_ns, pipeline.run(inp, mode, robot=session.robot)


def replay_step(
    session: Session,
    window: StepWindow,
    pipeline: Pipeline,
    mode: PerceptionMode,
    estimators: Sequence[str],
    intent: IntentConfig,
    config: ReplayConfig,
) -> StepReplay:
    """F_static at the trigger, then every estimator over the end-effector samples from t_s to the window's end."""
    frame_ns, result = perceive_at(session, window.trigger_ns, pipeline, mode)
    latency_s = result.total_seconds if config.latency is Latency.FAITHFUL else config.fixed_latency_s
    start_ns = window.trigger_ns + int(round(latency_s * 1e9))
    candidates = result.candidates
    prior = np.array([c.probability for c in candidates]) if candidates else None
    eef = session.tcp.between(start_ns, window.end_ns)
    traces = {}
    tapes: GateTapes = {}  # estimators with the same motion setting gate the samples once
    for name in estimators:
        if candidates:
            traces[name] = belief_trace(
                make_estimator(name, intent), candidates, prior, start_ns, eef.times_ns, eef.positions, tapes
            )
        else:
            traces[name] = BeliefTrace((), np.array([start_ns], dtype=np.int64), np.zeros((1, 0)))
    return StepReplay(
        window=window,
        mode=mode,
        frame_ns=frame_ns,
        start_ns=start_ns,
        candidates=candidates,
        reason=result.reason,
        timings=result.timings,
        maps=PerceptionMaps.from_result(result),
        traces=traces,
    )
