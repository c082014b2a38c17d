"""RGB-D frame -> coloured point cloud in the robot base frame, downsampled to a budget."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from guider_viz.types import CameraIntrinsics


@lru_cache(maxsize=8)
def _pixel_rays(intrinsics: CameraIntrinsics, stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised ray (x/z, y/z) per pixel of a strided grid, and the grid's row/column indices."""
    rows = np.arange(0, intrinsics.height, stride)
    cols = np.arange(0, intrinsics.width, stride)
    u, v = np.meshgrid(cols, rows)
    x = ((u - intrinsics.cx) / intrinsics.fx).astype(np.float32)
    y = ((v - intrinsics.cy) / intrinsics.fy).astype(np.float32)
    return x, y, np.stack([v, u])


def rgbd_to_points(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_base_camera: np.ndarray,
    max_points: int,
    max_range_m: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) float32 in the base frame and their colours (M, 3) uint8, M <= ``max_points``.

    Pixels are taken on a regular grid whose stride keeps the count within
    budget, so neighbouring frames sample the same pixels (no shimmer).
    """
    stride = max(int(np.ceil(np.sqrt(depth_m.size / max(max_points, 1)))), 1)
    x, y, (rows, cols) = _pixel_rays(intrinsics, stride)
    z = depth_m[::stride, ::stride][: x.shape[0], : x.shape[1]]
    keep = (z > 0) & (z <= max_range_m)
    z = z[keep]
    points_camera = np.stack([x[keep] * z, y[keep] * z, z], axis=1)
    R = T_base_camera[:3, :3].astype(np.float32)
    t = T_base_camera[:3, 3].astype(np.float32)
    points = points_camera @ R.T + t
    colors = rgb[rows[keep], cols[keep]]
    return points.astype(np.float32), colors
