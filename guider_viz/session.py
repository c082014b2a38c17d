"""A session: one recording with what every view of it needs, computed once.

Both servers (the viser dashboard and the web app) work on sessions; a session
is cheap to open (the recording's summary) and computes the robot model and
the TCP trajectory the first time they are used.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

from guider_viz.config import RecordingConfig
from guider_viz.kinematics_trace import TcpTrajectory, tcp_trajectory
from guider_viz.recording import Recording, open_recording
from guider_viz.recording.profile import REQUIRED_ROLES
from guider_viz.robot import RobotModel, robot_for_recording
from guider_viz.annotations.ground_truth import GroundTruth, load_ground_truth


class Session:
    """One recording, its robot model (``urdf_path`` > recorded description > Panda) and its TCP trajectory."""

    def __init__(self, path: str | Path, config: RecordingConfig | None = None, urdf_path: Path | None = None) -> None:
        self.path = Path(path)
        self.recording: Recording = open_recording(self.path, config)
        self._urdf_path = urdf_path

    def close(self) -> None:
        self.recording.close()

    @property
    def name(self) -> str:
        return self.path.name

    def _robot(self, load_meshes: bool) -> RobotModel:
        return robot_for_recording(
            self.recording.robot_description,
            self._urdf_path,
            load_meshes=load_meshes,
            source=f"{self.recording.path}:/robot_description",
        )

    @cached_property
    def robot(self) -> RobotModel:
        """The robot model for kinematics (no meshes)."""
        return self._robot(load_meshes=False)

    @cached_property
    def robot_with_meshes(self) -> RobotModel:
        """The same robot with its visual meshes, for display."""
        return self._robot(load_meshes=True)

    @cached_property
    def perception_unavailable(self) -> str | None:
        """Why F_static cannot run on this recording (no colour, depth or camera calibration), or None when it can."""
        motion = REQUIRED_ROLES["joint_states"]
        missing = [text for text in self.recording.profile.missing_for_replay() if not text.startswith(motion)]
        return "; ".join(missing) or None

    @cached_property
    def tcp(self) -> TcpTrajectory:
        return tcp_trajectory(self.recording, self.robot)

    @cached_property
    def ground_truth(self) -> GroundTruth | None:
        return load_ground_truth(self.path)
