"""Robot motion of a recording in the base frame: the TCP trajectory and the wrist camera pose.

The TCP (grasp centre) comes from forward kinematics of the recorded joint
states; the camera pose from TF when the recording connects the base to the
camera frame, else from FK and the default hand -> camera extrinsic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.recording import Recording, TfLookupError
from guider_viz.robot import DEFAULT_T_HAND_CAMERA, RobotModel


@dataclass(frozen=True)
class TcpTrajectory:
    """TCP positions (N, 3) in the base frame at the joint-state times (N,) in ns."""

    times_ns: np.ndarray
    positions: np.ndarray

    def at(self, t_ns: int) -> np.ndarray:
        """The TCP position linearly interpolated at ``t_ns`` (held outside the recorded span)."""
        return np.array([np.interp(t_ns, self.times_ns, self.positions[:, k]) for k in range(3)])

    def between(self, start_ns: int, end_ns: int) -> "TcpTrajectory":
        """The samples with ``start_ns <= t < end_ns``."""
        keep = (self.times_ns >= start_ns) & (self.times_ns < end_ns)
        return TcpTrajectory(self.times_ns[keep], self.positions[keep])


def tcp_trajectory(recording: Recording, robot: RobotModel) -> TcpTrajectory:
    """FK of every joint-state sample of the recording."""
    series = recording.joint_states
    try:
        q = series.columns(robot.arm_joint_names)
    except KeyError as exc:
        raise RecordingError(
            recording.path, f"joint states lack the arm joints {exc.args[0]} of {robot.source}"
        ) from None
    positions = np.array([robot.T_base_tcp(row)[:3, 3] for row in q])
    return TcpTrajectory(series.times_ns.copy(), positions)


def camera_frame_id(recording: Recording) -> str:
    """The optical frame the colour images are stamped in."""
    return recording.color.frame(0).frame_id if len(recording.color) else ""


def camera_pose(recording: Recording, robot: RobotModel, t_ns: int) -> np.ndarray:
    """``T_base_camera`` at ``t_ns``: TF when it connects the frames, else FK + the default extrinsic."""
    frame = camera_frame_id(recording)
    if frame and recording.tf.can_transform(robot.base_link, frame):
        try:
            return recording.tf.lookup(robot.base_link, frame, t_ns)
        except TfLookupError:
            pass
    state = recording.joint_states.at(t_ns).as_dict()
    q = np.array([state[name] for name in robot.arm_joint_names])
    return robot.T_base_camera(q, DEFAULT_T_HAND_CAMERA)
