"""What keeps static-camera frames (D435 at 1-1.5 m: centimetre-scale noise, objects at the edge of the
reach) measurable: robust gripper extents, part depth averaged before widths, the workspace margin."""

from __future__ import annotations

import cv2
import numpy as np

from guider_viz.perception import GeometryConfig
from guider_viz.perception.geometry import reconstruct
from guider_viz.perception.graspability import _median_around, _robust_extents
from guider_viz.perception.products import CameraMount
from guider_viz.types import CameraIntrinsics


def _box_footprint(
    rng: np.random.Generator, short: float, long: float, angle: float, noise: float, n: int = 1500
) -> np.ndarray:
    """Points filling a short x long rectangle rotated by ``angle``, blurred by ``noise`` across its short side
    (depth noise along the camera's rays, projected on the table: the worst case for the hand)."""
    local = rng.uniform([-long / 2, -short / 2], [long / 2, short / 2], (n, 2))
    local[:, 1] += rng.normal(0, noise, n)
    c, s = np.cos(angle), np.sin(angle)
    return local @ np.array([[c, s], [-s, c]])


def test_extents_ignore_outline_noise_where_a_minimum_area_rectangle_grows():
    rng = np.random.default_rng(3)
    for angle in (0.0, 0.5, 1.2):
        flat = _box_footprint(rng, 0.07, 0.09, angle, 0.004)
        length, width = sorted(_robust_extents(flat), reverse=True)
        (_, _), (a, b), _ = cv2.minAreaRect(flat.astype(np.float32))
        assert abs(width - 0.07) < 0.006 and abs(length - 0.09) < 0.006, (angle, width, length)
        assert min(a, b) > width + 0.004  # the plain rectangle takes the noise in: the hand would not fit


def test_points_are_kept_a_margin_beyond_the_reach():
    K = CameraIntrinsics(width=64, height=48, fx=60.0, fy=60.0, cx=31.5, cy=23.5)
    T = np.eye(4)  # the camera at the base origin, looking along +z
    depth = np.zeros((48, 64), np.float32)
    depth[24, 32], depth[24, 33], depth[24, 34] = 0.95, 1.05, 1.2
    config = GeometryConfig(workspace_radius_m=1.0, workspace_margin_m=0.1)
    cloud = reconstruct(depth, K, config, T, CameraMount.STATIC)
    assert cloud.kept[24, 32] and cloud.kept[24, 33] and not cloud.kept[24, 34]
    tight = reconstruct(depth, K, GeometryConfig(workspace_radius_m=1.0, workspace_margin_m=0.0), T, CameraMount.STATIC)
    assert tight.kept[24, 32] and not tight.kept[24, 33]


def test_a_noise_spike_beside_a_part_is_no_obstacle_for_a_jaw_but_a_step_stays():
    delta = np.zeros((40, 40), np.float32)
    part = np.zeros((40, 40), bool)
    part[10:30, 10:20] = True
    delta[part] = 0.03
    delta[20, 21] = 0.02  # one pixel of depth noise where a jaw goes down
    delta[:, 30:] = 0.05  # a taller neighbour's side 1 cm further
    out = _median_around(delta, part, 12)
    assert out[20, 21] == 0.0 and (out[part] == np.float32(0.03)).all()
    assert (out[5:35, 30:32] == np.float32(0.05)).all() and (out[5:35, 29] == 0.0).all()
