"""Which robot model replays a recording.

Precedence: a URDF path the user gives; else the recording's own
``robot_description`` (its meshes are looked up beside the bundled Panda, where
franka and pybullet descriptions find theirs); else the bundled Panda.
"""

from __future__ import annotations

from pathlib import Path

from guider_viz.robot.model import RobotModel, panda_urdf_path


def robot_for_recording(
    description: str | None,
    urdf_path: Path | None = None,
    *,
    load_meshes: bool = True,
    source: str = "<robot_description>",
) -> RobotModel:
    """The robot model for a recording with ``description`` (its robot_description text or None)."""
    if urdf_path is not None:
        return RobotModel.from_urdf_path(urdf_path, load_meshes=load_meshes)
    if description:
        return RobotModel.from_urdf_string(
            description, panda_urdf_path().parent, load_meshes=load_meshes, source=source
        )
    return RobotModel.panda(load_meshes=load_meshes)
