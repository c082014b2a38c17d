"""Robot self-filter: the pixels that show the robot, from its URDF meshes at the frame's joint state.

The collision meshes are posed by forward kinematics and ray cast into the camera (open3d);
a pixel is the robot where a ray hits them and the measured depth is not clearly in front of
them (an object between the camera and the arm stays; a pixel without depth on the arm's
silhouette goes). The silhouette is grown by ``margin_px`` first, each grown pixel taking the
nearest robot depth around it (flying pixels at the arm's outline, calibration error). Stage 1
drops these pixels, so plane fitting, saliency and segmentation never see the arm or the fingers.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np
import open3d as o3d

from guider_viz.perception.config import RobotFilterConfig
from guider_viz.robot.meshes import posed_meshes
from guider_viz.robot.model import RobotModel
from guider_viz.robot.surface import RobotSurface
from guider_viz.types import CameraIntrinsics

_NEAR_M = 1e-3  # a mesh vertex this close to the camera plane, or behind it: rays are cast over the whole image


def robot_depth(
    robot: RobotModel | RobotSurface,
    joint_positions: Mapping[str, float],
    T_base_camera: np.ndarray,
    intrinsics: CameraIntrinsics,
    mesh_kind: str = "collision",
) -> np.ndarray:
    """HxW float32 depth (camera z) of the robot's meshes as the camera sees them; inf where none.

    ``robot``: a model (its ``mesh_kind`` meshes), or a surface of that kind."""
    if isinstance(robot, RobotSurface):
        if robot.kind != mesh_kind:
            raise ValueError(f"a {robot.kind} surface cannot give the {mesh_kind} meshes")
        posed = robot.posed(joint_positions)
    else:
        posed = posed_meshes(robot, joint_positions, mesh_kind)
    scene = o3d.t.geometry.RaycastingScene()
    T_camera_base = np.linalg.inv(T_base_camera)
    w, h = intrinsics.width, intrinsics.height
    u0, v0, u1, v1 = w, h, 0, 0  # the pixels the meshes can cover: the box of their projected vertices
    for vertices, faces in posed:
        camera_vertices = vertices @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
        cpu = o3d.core.Device("CPU:0")
        scene.add_triangles(
            o3d.core.Tensor(camera_vertices.astype(np.float32), o3d.core.float32, cpu),
            o3d.core.Tensor(faces.astype(np.uint32), o3d.core.uint32, cpu),
        )
        z = camera_vertices[:, 2]
        if (z <= _NEAR_M).any():  # a triangle crossing the image plane can cover any pixel
            u0, v0, u1, v1 = 0, 0, w, h
        elif (u1, v1) != (w, h) or (u0, v0) != (0, 0):
            u = camera_vertices[:, 0] / z * intrinsics.fx + intrinsics.cx
            v = camera_vertices[:, 1] / z * intrinsics.fy + intrinsics.cy
            u0, v0 = min(u0, max(0, int(np.floor(u.min())))), min(v0, max(0, int(np.floor(v.min()))))
            u1, v1 = max(u1, min(w, int(np.ceil(u.max())) + 1)), max(v1, min(h, int(np.ceil(v.max())) + 1))
    depth = np.full((h, w), np.inf, np.float32)
    if u1 <= u0 or v1 <= v0:
        return depth
    rays = np.zeros((v1 - v0, u1 - u0, 6), np.float32)
    rays[..., 3] = ((np.arange(u0, u1, dtype=np.float32) - intrinsics.cx) / intrinsics.fx)[None, :]
    rays[..., 4] = ((np.arange(v0, v1, dtype=np.float32) - intrinsics.cy) / intrinsics.fy)[:, None]
    rays[..., 5] = 1.0  # direction (x, y, 1): the hit distance is the depth z
    depth[v0:v1, u0:u1] = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
    return depth


def robot_pixels(
    robot: RobotModel | RobotSurface,
    joint_positions: Mapping[str, float],
    T_base_camera: np.ndarray,
    intrinsics: CameraIntrinsics,
    depth_m: np.ndarray,
    config: RobotFilterConfig,
) -> np.ndarray:
    """HxW bool: the pixels showing the robot (see the module docstring)."""
    z_robot = robot_depth(robot, joint_positions, T_base_camera, intrinsics, config.mesh_kind)
    if config.margin_px > 0:  # grow the silhouette, each grown pixel taking its nearest robot depth
        size = 2 * config.margin_px + 1
        z_robot = cv2.erode(
            z_robot, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)), borderType=cv2.BORDER_REPLICATE
        )
    in_front = (depth_m > 0) & (depth_m < z_robot - np.float32(config.margin_m))
    return np.isfinite(z_robot) & ~in_front
