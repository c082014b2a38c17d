"""The 3D scene of one browser tab, in the robot base frame: robot, point cloud, camera, trail.

Every update happens inside ``client.atomic()`` so a tab never shows a robot
from one time and a point cloud from another. A recording on which perception
is unavailable (no depth or camera calibration, e.g. a LeRobot episode) shows
no camera and no cloud; one without joint states shows no robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from guider_viz.dashboard.pointcloud import rgbd_to_points
from guider_viz.dashboard.robot_meshes import CachedUrdf
from guider_viz.geometry import matrix_to_quaternion
from guider_viz.kinematics_trace import camera_pose
from guider_viz.session import Session


def wxyz(T: np.ndarray) -> np.ndarray:
    """viser's (w, x, y, z) quaternion of a transform's rotation."""
    x, y, z, w = matrix_to_quaternion(T[:3, :3])
    return np.array([w, x, y, z])


@dataclass(frozen=True)
class SceneOptions:
    """What the 3D view shows and how much of it."""

    max_points: int = 60_000  # point-cloud budget per frame
    max_range_m: float = 1.5  # points farther from the camera are dropped
    point_size_m: float = 0.003
    trail_s: float = 20.0  # length of the end-effector trail behind the playhead
    frustum_scale_m: float = 0.06


class SceneView:
    """Scene nodes of one tab and their update from a time on the recording's clock.

    ``root`` (e.g. ``/a``) puts every node under that scene node, so two recordings can share a scene.
    """

    def __init__(self, client: viser.ClientHandle, session: Session, options: SceneOptions, root: str = "") -> None:
        self.client = client
        self.session = session
        self.options = options
        self._frame_index: int | None = None
        self._projection: tuple[np.ndarray, int] | None = None
        self.points = np.zeros((0, 3), np.float32)  # the cloud on show, base frame (for picking points)
        scene = client.scene
        scene.set_up_direction("+z")
        # viser's default sun casts cascaded shadows: three more passes over the robot and the clouds every frame,
        # which software WebGL (a headless or GPU-less browser) pays with seconds per frame.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        client.camera.position = (1.25, -0.85, 0.85)
        client.camera.look_at = (0.45, 0.0, 0.1)
        scene.add_grid(f"{root}/grid", width=2.0, height=2.0, cell_size=0.1, position=(0.5, 0.0, 0.0))
        self.robot_frame = scene.add_frame(f"{root}/robot", show_axes=False)
        robot = session.robot_with_meshes
        has_joints = session.recording.profile.topic("joint_states") is not None
        self._urdf = (
            CachedUrdf(client, robot.urdf, root_node_name=f"{root}/robot")
            if has_joints and robot.urdf.scene is not None
            else None
        )
        self._actuated = self._urdf.get_actuated_joint_names() if self._urdf else ()
        self._frustum = None
        if session.perception_unavailable is None:
            intr = session.recording.intrinsics
            fov = 2 * np.arctan2(intr.height / 2, intr.fy)
            self._frustum = scene.add_camera_frustum(
                f"{root}/camera",
                fov=float(fov),
                aspect=intr.width / intr.height,
                scale=options.frustum_scale_m,
                color=(40, 120, 255),
            )
        self._cloud = scene.add_point_cloud(
            f"{root}/cloud",
            np.zeros((1, 3), np.float32),
            np.zeros((1, 3), np.uint8),
            point_size=options.point_size_m,
            point_shape="square",
            point_shading="flat",
        )
        self._trail = scene.add_spline_catmull_rom(
            f"{root}/trail", np.zeros((2, 3)), color=(255, 140, 0), thickness=0.003
        )
        self._tcp = scene.add_icosphere(f"{root}/tcp", radius=0.008, color=(255, 140, 0))

    def project(self, colors: np.ndarray | None, frame_ns: int | None, t_ns: int) -> None:
        """Show the cloud of the frame at ``frame_ns`` coloured by ``colors`` (HxWx3) whatever the playhead; None:
        normal."""
        self._projection = None if colors is None or frame_ns is None else (colors, frame_ns)
        self._frame_index = None
        self.update(t_ns)

    def update(self, t_ns: int) -> None:
        """Show the recording at ``t_ns``: joints, camera pose and image, point cloud (when perception is available),
        trail."""
        session = self.session
        rec = session.recording
        state = rec.joint_states.at(t_ns).as_dict() if self._urdf is not None else {}
        frame_index = rec.color.nearest(self._projection[1] if self._projection else t_ns) if self._frustum else None
        cloud = None
        frustum = self._frustum
        if frustum is not None and frame_index != self._frame_index:
            frame = rec.rgbd_at(int(rec.color.times_ns[frame_index]))
            T_base_camera = camera_pose(rec, session.robot, frame.stamp_ns)
            rgb = self._projection[0] if self._projection else frame.color.rgb
            points, colors = rgbd_to_points(
                rgb,
                frame.depth.depth_m,
                rec.intrinsics,
                T_base_camera,
                self.options.max_points,
                self.options.max_range_m,
            )
            cloud = (points, colors, frame.color.rgb, T_base_camera)
        trail = session.tcp.between(t_ns - int(self.options.trail_s * 1e9), t_ns + 1)
        with self.client.atomic():
            if self._urdf is not None:
                self._urdf.update_cfg(np.array([state.get(name, 0.0) for name in self._actuated]))
            if cloud is not None and frustum is not None:
                points, colors, image, T_base_camera = cloud
                if len(points):
                    self._cloud.points = points
                    self._cloud.colors = colors
                self.points = points
                frustum.image = image[::4, ::4]
                frustum.position = T_base_camera[:3, 3]
                frustum.wxyz = wxyz(T_base_camera)
                self._frame_index = frame_index
            if len(trail.positions) >= 2:
                self._trail.points = trail.positions[:: max(len(trail.positions) // 200, 1)].astype(np.float32)
            self._tcp.position = session.tcp.at(t_ns)


def nearest_to_ray(
    points: np.ndarray, origin: np.ndarray, direction: np.ndarray, max_distance_m: float
) -> np.ndarray | None:
    """The point (in front of the origin) closest to a ray, if it lies within ``max_distance_m`` of it."""
    if len(points) == 0:
        return None
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    rel = points - np.asarray(origin, dtype=float)
    along = rel @ d
    off = np.linalg.norm(rel - along[:, None] * d, axis=1)
    off[along <= 0] = np.inf
    best = int(np.argmin(off))
    return points[best].astype(float) if off[best] <= max_distance_m else None
