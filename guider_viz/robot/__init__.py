"""Robot model (URDF), fast forward kinematics and inverse kinematics of the arm."""

from guider_viz.robot.choice import robot_for_recording
from guider_viz.robot.kinematics import IKResult, KinematicChain, pose_error, rotation_log, solve_ik
from guider_viz.robot.model import (
    DEFAULT_T_HAND_CAMERA,
    PANDA_MAX_OPENING_M,
    PANDA_READY_POSE,
    PANDA_TCP_OFFSET_M,
    RobotModel,
    make_filename_handler,
    panda_urdf_path,
    resolve_mesh_path,
)

__all__ = [
    "DEFAULT_T_HAND_CAMERA",
    "PANDA_MAX_OPENING_M",
    "PANDA_READY_POSE",
    "PANDA_TCP_OFFSET_M",
    "IKResult",
    "KinematicChain",
    "RobotModel",
    "make_filename_handler",
    "panda_urdf_path",
    "pose_error",
    "resolve_mesh_path",
    "robot_for_recording",
    "rotation_log",
    "solve_ik",
]
