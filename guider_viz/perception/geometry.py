"""Stages 1-3: back-projection with the workspace limit and robot self-filter, the RANSAC support planes
and HDBSCAN clusters.

Stage 1 first fills depth holes up to ``depth_fill_m`` from valid depth (stereo dropouts on dark
or shiny surfaces, from the farthest valid neighbour: :func:`fill_holes`), then keeps the pixels
with depth inside the workspace (GeometryConfig: the arm's reach around the robot base, and the
camera-distance limit for wrist or unposed cameras) that do not show the robot
(perception.robot_mask).

The support plane is searched the way a tabletop is found: RANSAC (three-point planes scored in
numpy, one thread) extracts up to ``plane_candidates`` planes one after another from an even subsample; the
largest is the dominant plane, and a plane parallel to it, nearer to the camera and holding
a good share of its inliers replaces it (a desk seen above a larger floor). The plane is then
refitted by least squares to the sampled points within the RANSAC distance, which is never
below ``noise_sigmas`` times the sensor's depth noise at the median depth. Clearance is signed:
M = delta >= tau on the camera's side of the plane (what lies under the support cannot rest on
it), with tau raised to the same noise floor per pixel, and only over the support's footprint:
within a margin of the convex hull of its largest connected patch of inliers (a chair back
beside a desk rises above the desk's plane but does not stand on the desk). RANSAC is seeded
(``GeometryConfig.seed``) so a frame always gives the same plane.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np

from guider_viz.perception.config import ClusterConfig, GeometryConfig, RobotFilterConfig
from guider_viz.perception.products import (
    CameraMount,
    Clusters,
    PipelineState,
    PlaneFit,
    PointCloud,
    SupportPlane,
    need,
)
from guider_viz.types import CameraIntrinsics

if TYPE_CHECKING:
    from guider_viz.robot.model import RobotModel
    from guider_viz.robot.surface import RobotSurface

_MAX_VOXEL_ROUNDS = 4
_HULL_POINTS = 5000  # plane inliers used for the support's convex hull
_RANSAC_POINTS = 1500  # RANSAC hypotheses are scored on an even subsample of at most this many points
_RANSAC_BLOCK = 50  # hypotheses scored together
_RANSAC_CONFIDENCE = 0.99999999  # RANSAC stops once it has drawn an all-inlier triple of its best plane this surely
_FOOTPRINT_CELL_M = 0.01  # raster cell of the support footprint
_MAX_FILL_RINGS = 64  # hole filling stops after this many rings of pixels (depth nearer than any sensor's)


@lru_cache(maxsize=8)
def _rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """HxWx2 float32 ((u - cx) / fx, (v - cy) / fy), read-only."""
    u = (np.arange(intrinsics.width, dtype=np.float32) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height, dtype=np.float32) - intrinsics.cy) / intrinsics.fy
    rays = np.empty((intrinsics.height, intrinsics.width, 2), np.float32)
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays.setflags(write=False)
    return rays


def workspace_limits(
    config: GeometryConfig, T_base_camera: np.ndarray, mount: CameraMount
) -> tuple[np.ndarray | None, float | None, str]:
    """The workspace for a camera: (base origin in the camera frame, reach radius) or None for an
    unposed camera, the camera-distance limit or None for a static camera, and the limits in words."""
    use_base = mount is not CameraMount.UNPOSED
    use_camera = mount is not CameraMount.STATIC
    origin = -T_base_camera[:3, :3].T @ T_base_camera[:3, 3] if use_base else None
    words = " and ".join(
        ([f"{config.workspace_radius_m:g} m of the robot base"] if use_base else [])
        + ([f"{config.camera_range_m:g} m of the camera"] if use_camera else [])
    )
    return origin, (config.camera_range_m if use_camera else None), f"within {words}"


def fill_holes(depth_m: np.ndarray, fx: float, radius_m: float) -> np.ndarray:
    """``depth_m`` with its holes (0) filled up to ``radius_m`` from valid depth, each hole pixel from the
    farthest valid pixel around it, one ring of pixels at a time (librealsense's "farthest from around"
    hole filling): a stereo dropout on a dark or shiny surface takes that surface's depth, and a hole at
    an occlusion outline takes the background's, so no object grows over what is behind it. The radius
    is metric: a ring at depth z is z / fx metres from the valid depth it came from. Only holes enclosed
    by valid depth are filled: one that reaches the image border is open space (beyond the range)."""
    if radius_m <= 0 or depth_m.min(initial=1.0) > 0:
        return depth_m
    z_min = float(depth_m[depth_m > 0].min(initial=np.inf))
    if not math.isfinite(z_min):
        return depth_m
    out = depth_m.astype(np.float32, copy=True)
    kernel = np.ones((3, 3), np.uint8)
    count, components = cv2.connectedComponents((out <= 0).astype(np.uint8), connectivity=8)
    edge = np.unique(np.concatenate([components[0], components[-1], components[:, 0], components[:, -1]]))
    enclosed = (components > 0) & ~np.isin(components, edge[edge > 0])  # not the open space around everything
    for ring in range(1, min(_MAX_FILL_RINGS, int(math.ceil(radius_m * fx / z_min))) + 1):
        hole = enclosed & (out <= 0)
        if not hole.any():
            break
        grown = cv2.dilate(out, kernel)  # the farthest valid neighbour (holes are 0)
        fill = hole & (grown > 0) & (grown * np.float32(ring / fx) <= np.float32(radius_m))
        if not fill.any():
            break
        out[fill] = grown[fill]
    return out


def _squared_norm(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """HxW ||X - origin||^2 of HxWx3 points, summed per channel (einsum's sums, a third of its time)."""
    x, y, z = (points[..., c] - origin[c] for c in range(3))
    return x * x + y * y + z * z


def reconstruct(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    config: GeometryConfig,
    T_base_camera: np.ndarray | None = None,
    mount: CameraMount = CameraMount.UNPOSED,
    robot: np.ndarray | None = None,
) -> PointCloud:
    """X(u, v) = ((u - cx) D / fx, (v - cy) D / fy, D) for D > 0, kept inside the workspace (the reach
    grown by its margin) and off ``robot``."""
    rays = _rays(intrinsics)
    points = np.empty(depth_m.shape + (3,), np.float32)
    np.multiply(rays[..., 0], depth_m, out=points[..., 0])
    np.multiply(rays[..., 1], depth_m, out=points[..., 1])
    points[..., 2] = depth_m
    origin, camera_range, words = workspace_limits(config, np.eye(4) if T_base_camera is None else T_base_camera, mount)
    kept = depth_m > 0
    if camera_range is not None:
        kept &= _squared_norm(points, np.zeros(3, np.float32)) <= np.float32(camera_range * camera_range)
    if origin is not None:
        kept &= _squared_norm(points, origin.astype(np.float32)) <= np.float32(
            (config.workspace_radius_m + config.workspace_margin_m) ** 2
        )
    robot = np.zeros(depth_m.shape, bool) if robot is None else robot
    kept &= ~robot
    np.copyto(points, np.float32(np.nan), where=~kept[..., None])
    return PointCloud(
        points, kept, np.where(kept, depth_m, np.float32(0)), words, robot, 1.0 / (intrinsics.fx * intrinsics.fy)
    )


class ReconstructionStage:
    """Stage 1: the kept point cloud P_kept (workspace truncation and the robot self-filter)."""

    name = "2D->3D point cloud reconstruction"

    def __init__(
        self,
        config: GeometryConfig,
        robot_filter: RobotFilterConfig,
        robot: Callable[[], RobotModel | RobotSurface | None],
    ) -> None:
        self.config = config
        self.robot_filter = robot_filter
        self.robot = robot  # called only for frames with joint positions (loading the model takes a while)

    def run(self, state: PipelineState) -> PipelineState:
        inp = state.input
        depth = fill_holes(inp.depth_m, inp.intrinsics.fx, self.config.depth_fill_m)
        mask = None
        if (
            self.robot_filter.enabled
            and inp.joint_positions is not None
            and inp.camera_mount is not CameraMount.UNPOSED
        ):
            model = state.robot if state.robot is not None else self.robot()
            if model is not None:
                from guider_viz.perception.robot_mask import robot_pixels

                mask = robot_pixels(
                    model, inp.joint_positions, inp.T_base_camera, inp.intrinsics, depth, self.robot_filter
                )
        return replace(state, cloud=reconstruct(depth, inp.intrinsics, self.config, inp.T_base_camera, inp.mount, mask))


def _oriented(model: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit normal and offset of a plane (a, b, c, d), flipped so the camera origin is on its positive side."""
    n = np.asarray(model[:3], dtype=float)
    scale = np.linalg.norm(n)
    n, d = n / scale, float(model[3] / scale)
    return (n, d) if d >= 0 else (-n, -d)


def _segment_plane(points: np.ndarray, distance_m: float, iterations: int, seed: int) -> np.ndarray:
    """RANSAC: of up to ``iterations`` planes through three random points (seeded: the same points give
    the same plane), the one (a, b, c, d) with the most points within ``distance_m``. Hypotheses are
    scored on all ``points`` in blocks, on one thread, and the search stops once a triple of inliers of
    the best plane has been drawn with probability ``_RANSAC_CONFIDENCE`` (as open3d's does)."""
    rng = np.random.default_rng(seed)
    points = points.astype(np.float32)
    picks = points[rng.integers(0, len(points), size=(iterations, 3))]
    normals = np.cross(picks[:, 1] - picks[:, 0], picks[:, 2] - picks[:, 0])
    length = np.sqrt(np.einsum("ij,ij->i", normals, normals))
    proper = length > 1e-12  # three distinct, non-collinear points
    if not proper.any():
        return np.array([0.0, 0.0, 1.0, 0.0])
    normals = (normals[proper] / length[proper, None]).astype(np.float32)
    offsets = -np.einsum("ij,ij->i", normals, picks[proper, 0])
    counts = np.zeros(len(normals), np.int64)
    x, y, z = (points[:, i : i + 1] for i in range(3))
    for start in range(0, len(normals), _RANSAC_BLOCK):
        n, d = normals[start : start + _RANSAC_BLOCK], offsets[start : start + _RANSAC_BLOCK]
        counts[start : start + _RANSAC_BLOCK] = np.count_nonzero(
            np.abs(x * n[:, 0] + y * n[:, 1] + z * n[:, 2] + d) <= distance_m, axis=0
        )
        share = min(float(counts.max()) / len(points), 1.0 - 1e-9)
        if share > 0 and start + _RANSAC_BLOCK >= math.log(1.0 - _RANSAC_CONFIDENCE) / math.log(1.0 - share**3):
            break
    best = int(np.argmax(counts))
    return np.append(normals[best], offsets[best])


def _plane_hypothesis(
    remaining: np.ndarray, config: GeometryConfig, distance_m: float, k: int
) -> tuple[np.ndarray, float]:
    """The ``k``-th RANSAC plane (normal towards the camera, offset) of the points not yet taken, scored on at
    most _RANSAC_POINTS of them."""
    return _oriented(
        _segment_plane(
            remaining[:: max(1, len(remaining) // _RANSAC_POINTS)], distance_m, config.plane_iterations, config.seed + k
        )
    )


def _ransac_planes(
    sample: np.ndarray, config: GeometryConfig, distance_m: float
) -> list[tuple[np.ndarray, float, int]]:
    """Planes (normal, offset, inliers in the sample) found one after another, largest first (RANSAC
    scores its hypotheses on at most _RANSAC_POINTS of the remaining points; a plane takes all of them
    within the distance)."""
    planes: list[tuple[np.ndarray, float, int]] = []
    remaining = sample.astype(np.float64)
    min_inliers = max(3, int(math.ceil(min(config.plane_min_share, config.extra_support_min_share) * len(sample))))
    for k in range(config.plane_candidates):
        if len(remaining) < min_inliers:
            break
        n, d = _plane_hypothesis(remaining, config, distance_m, k)
        near = np.abs(remaining @ n + d) <= distance_m
        if np.count_nonzero(near) < min_inliers:
            break
        planes.append((n, d, int(np.count_nonzero(near))))
        remaining = remaining[~near]
    return planes


def _horizontal_planes(
    sample: np.ndarray, config: GeometryConfig, distance_m: float, up: np.ndarray
) -> list[tuple[np.ndarray, float, int]]:
    """Posed camera: the first horizontal plane RANSAC finds (walls and the like are set aside), and every
    plane parallel to it, found as a peak of the sample's heights along its normal (a second table, a
    shelf); largest first. One RANSAC instead of one per plane: tables in a room are level."""
    remaining = sample.astype(np.float64)
    min_inliers = max(3, int(math.ceil(config.extra_support_min_share * len(sample))))
    first = None
    for k in range(config.plane_candidates):
        if len(remaining) < min_inliers:
            break
        n, d = _plane_hypothesis(remaining, config, distance_m, k)
        if float(n @ up) >= config.support_tilt_cos:
            first = (n, d)
            break
        remaining = remaining[np.abs(remaining @ n + d) > distance_m]
    if first is None:
        return []
    n, d = first
    heights = sample.astype(np.float64) @ n + d  # along the normal, towards the camera
    low = float(heights.min())
    counts = np.bincount(((heights - low) / distance_m).astype(np.int64))
    window = np.convolve(counts, np.ones(3), mode="same")  # points within about one distance of a bin
    planes = []
    for b in np.flatnonzero(window >= min_inliers):
        if window[b] < window[max(0, b - 2) : b + 3].max():
            continue  # not the highest bin around: the same plane
        centre = low + (b + 0.5) * distance_m
        near = np.abs(heights - centre) <= distance_m
        offset = d - float(np.median(heights[near]))
        if offset > 0:  # below the camera
            planes.append((n, offset, int(np.count_nonzero(near))))
    return sorted(planes, key=lambda p: -p[2])


def _choose_support(planes: list[tuple[np.ndarray, float, int]], config: GeometryConfig) -> int:
    """Index of the dominant plane, or of the nearest parallel plane with enough of its inliers."""
    n0, d0, count0 = planes[0]
    best = 0
    for k, (n, d, count) in enumerate(planes[1:], start=1):
        if (
            float(n @ n0) >= config.parallel_cos
            and d < planes[best][1]
            and count >= config.support_relative_share * count0
        ):
            best = k
    return best


def _refit(points: np.ndarray, n: np.ndarray, d: float, distance_m: float, rounds: int = 4) -> tuple[np.ndarray, float]:
    """Least-squares plane through the points within ``distance_m`` of (n, d), oriented like n, repeated
    until the inlier set stops changing. Multi-threaded RANSAC returns slightly different planes from
    run to run; refitting to a fixed point makes the result the same for the same frame."""
    previous = None
    for _ in range(rounds):
        dist = points[:, 0] * n[0] + points[:, 1] * n[1] + points[:, 2] * n[2] + d
        selected = np.abs(dist) <= distance_m
        if previous is not None and np.array_equal(selected, previous):
            break
        previous = selected
        inliers = points[selected].astype(np.float64)
        if len(inliers) < 3:
            return n, d
        centre = inliers.mean(axis=0)
        centred = inliers - centre
        _, vectors = np.linalg.eigh(centred.T @ centred)
        normal = vectors[:, 0]
        if normal @ n < 0:
            normal = -normal
        offset = -float(normal @ centre)
        if offset < 0:
            break  # a refit through the camera's side keeps the plane it has
        n, d = normal, offset
    return n, d


def _points_under(cloud: PointCloud, mask: np.ndarray) -> np.ndarray:
    """(N, 3) points under an HxW ``mask``, in pixel order (``points_camera[mask]``, gathered 5x faster)."""
    return np.take(cloud.points_camera.reshape(-1, 3), np.flatnonzero(mask), axis=0)


def _sample(cloud: PointCloud, mask: np.ndarray, count: int) -> np.ndarray:
    """About ``count`` of the points under ``mask``, evenly spread in pixel order."""
    index = np.flatnonzero(mask.ravel())
    return cloud.points_camera.reshape(-1, 3)[index[:: max(1, len(index) // count)]]


def fit_support_plane(cloud: PointCloud, config: GeometryConfig, T_base_camera: np.ndarray | None = None) -> PlaneFit:
    """Stage 2: the support planes, delta(u, v) and the clearance mask M (all False without a plane).

    RANSAC and the least-squares refit run on an even subsample of ``plane_sample_points``;
    the inlier count and delta are then taken over every kept point. Without a camera pose
    the support is one plane (the dominant one, or a desk above a floor). With a pose
    (``T_base_camera``), only planes within ``support_tilt_deg`` of horizontal in the base
    frame count; the one chosen the same way is the main support, and every other one whose
    inlier patch covers ``support_min_area_m2`` is a support too (a second table, a shelf).
    Each pixel's delta is its height over the highest support under it.
    """
    shape = cloud.kept.shape
    empty = PlaneFit(
        None,
        (),
        np.full(shape, np.nan, np.float32),
        np.zeros(shape, bool),
        np.zeros(shape, bool),
        np.zeros(shape, np.int8),
        config.clearance_m,
    )
    kept = cloud.count
    if kept < config.min_points:
        return empty
    sample = _sample(cloud, cloud.kept, config.plane_sample_points)
    distance_m = max(config.plane_distance_m, config.noise_sigmas * float(config.noise_std_m(np.median(sample[:, 2]))))
    if T_base_camera is None:
        planes = _ransac_planes(sample, config, distance_m)
    else:
        planes = _horizontal_planes(sample, config, distance_m, T_base_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0]))
    big = [k for k, p in enumerate(planes) if p[2] >= config.plane_min_share * len(sample)]
    if not big:
        return empty
    main = big[_choose_support([planes[k] for k in big], config)]
    order = [main] + ([k for k in range(len(planes)) if k != main] if T_base_camera is not None else [])
    supports: list[tuple[SupportPlane, np.ndarray, np.ndarray]] = []  # plane, delta, over its footprint
    with np.errstate(invalid="ignore"):
        for k in order:
            n, d = _refit(sample, planes[k][0], planes[k][1], distance_m)
            delta = (
                SupportPlane(n, d, 0, 0.0, distance_m).distance(cloud.points_camera).astype(np.float32)
            )  # NaN where not kept
            inliers = np.abs(delta) <= np.float32(distance_m)
            count = int(np.count_nonzero(inliers))
            plane = SupportPlane(n.astype(np.float64), float(d), count, count / kept, distance_m)
            patch = _largest_patch(inliers)
            if supports and (
                _patch_area_m2(cloud, plane, patch) < config.support_min_area_m2
                or any(float(np.nanmedian(np.abs(other[inliers]))) < config.clearance_m for _, other, _ in supports)
            ):
                continue  # an object's top, or the same surface again
            over = (
                _over_support(cloud, plane, patch, config.support_margin_m)
                if config.restrict_to_support
                else cloud.kept
            )
            supports.append((plane, delta, over))
        height = supports[0][1].copy()
        labels = np.zeros(shape, np.int8)
        best = np.full(shape, np.inf, np.float32)
        for k, (_, delta, over) in enumerate(supports, start=1):
            take = over & (delta >= -np.float32(distance_m)) & (delta < best)
            best[take] = delta[take]
            labels[take] = k
        height[labels > 0] = best[labels > 0]
        floor = np.maximum(
            np.float32(config.clearance_m), np.float32(config.noise_sigmas) * config.noise_std_m(cloud.depth_m)
        )
        smooth = cv2.medianBlur(np.nan_to_num(height, nan=-1.0).astype(np.float32), 5)  # depth noise, not object edges
        clearance = (
            (np.maximum(height, smooth) >= floor) & (labels > 0) & (height >= np.float32(config.clearance_m) / 2)
        )
        inliers = np.zeros(shape, bool)
        for _, delta, _ in supports:
            inliers |= np.abs(delta) <= np.float32(distance_m)
    return PlaneFit(
        supports[0][0], tuple(s[0] for s in supports), height, clearance, inliers, labels, config.clearance_m
    )


def _largest_patch(inliers: np.ndarray) -> np.ndarray:
    """The largest 8-connected patch of ``inliers`` in the image (all False when there is none)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(inliers.astype(np.uint8), connectivity=8)
    if count < 2:
        return np.zeros(inliers.shape, bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _patch_area_m2(cloud: PointCloud, plane: SupportPlane, patch: np.ndarray) -> float:
    """Surface of a patch of the plane in square metres (each pixel's footprint, corrected for the slant)."""
    points = _points_under(cloud, patch)
    slant = np.abs(points @ plane.normal.astype(np.float32)) / np.maximum(np.linalg.norm(points, axis=1), 1e-6)
    return float((points[:, 2] ** 2 / np.maximum(slant, 0.2)).sum()) * cloud.pixel_solid_angle


def _over_support(cloud: PointCloud, plane: SupportPlane, patch: np.ndarray, margin_m: float) -> np.ndarray:
    """Which kept pixels stand over the support: within ``margin_m`` of the convex hull of ``patch``, its
    largest connected patch of inliers in the image (stray coplanar bits elsewhere do not widen it)."""
    if not patch.any():
        return np.zeros(patch.shape, bool)
    support = plane.in_plane(_sample(cloud, patch, _HULL_POINTS))
    hull = cv2.convexHull(support.astype(np.float32)).reshape(-1, 2)
    low = hull.min(axis=0) - margin_m - _FOOTPRINT_CELL_M
    size = np.ceil((hull.max(axis=0) + margin_m + _FOOTPRINT_CELL_M - low) / _FOOTPRINT_CELL_M).astype(int) + 1
    grid = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillConvexPoly(grid, np.round((hull - low) / _FOOTPRINT_CELL_M).astype(np.int32), 1)
    reach = 2 * int(math.ceil(margin_m / _FOOTPRINT_CELL_M)) + 1
    grid = cv2.dilate(grid, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (reach, reach)))
    cells = np.floor((plane.in_plane(_points_under(cloud, cloud.kept)) - low) / _FOOTPRINT_CELL_M)  # integral floats
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < size[0]) & (cells[:, 1] >= 0) & (cells[:, 1] < size[1])
    over = np.zeros(len(cells), bool)
    over[inside] = grid.ravel()[cells[inside, 1].astype(np.int64) * size[0] + cells[inside, 0].astype(np.int64)] > 0
    out = np.zeros(patch.shape, bool)
    out[cloud.kept] = over
    return out


class PlaneFittingStage:
    """Stage 2: RANSAC support plane and plane-clearance mask M."""

    name = "RANSAC plane fitting"

    def __init__(self, config: GeometryConfig) -> None:
        self.config = config

    def run(self, state: PipelineState) -> PipelineState:
        posed = state.input.camera_mount is not CameraMount.UNPOSED
        plane = fit_support_plane(
            need(state.cloud, "the point cloud"), self.config, state.input.T_base_camera if posed else None
        )
        return replace(state, plane=plane)


def _pack(keys: np.ndarray, span: np.ndarray) -> np.ndarray:
    return (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]


def _voxelise(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel centroids (V, 3), each point's voxel index and the voxels' integer grid keys (V, 3)."""
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0) - 1  # a free layer around the grid, for neighbour look-ups
    span = keys.max(axis=0) + 2
    unique, inverse, counts = np.unique(_pack(keys, span), return_inverse=True, return_counts=True)
    centres = np.empty((len(counts), 3))
    for axis in range(3):
        centres[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(counts)) / counts
    grid = np.column_stack([unique // (span[1] * span[2]), unique // span[2] % span[1], unique % span[2]])
    return centres, inverse, grid


def _touching(grid: np.ndarray, voxel_labels: np.ndarray) -> tuple[tuple[int, int], ...]:
    """Pairs of clusters (a < b) with voxels that are 26-neighbours on the grid."""
    span = grid.max(axis=0) + 2
    packed = _pack(grid, span)  # sorted: np.unique returned the keys in order
    pairs: set[tuple[int, int]] = set()
    for offset in np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])[14:]:
        query = _pack(grid + offset, span)
        index = np.minimum(np.searchsorted(packed, query), len(packed) - 1)
        a, b = voxel_labels, voxel_labels[index]
        hit = (packed[index] == query) & (a > 0) & (b > 0) & (a != b)
        pairs.update(zip(np.minimum(a[hit], b[hit]).tolist(), np.maximum(a[hit], b[hit]).tolist()))
    return tuple(sorted(pairs))


@lru_cache(maxsize=1)
def _hdbscan_class() -> type:
    """scikit-learn's HDBSCAN, imported on first use: scikit-learn and SciPy take about a second to import."""
    from sklearn.cluster import HDBSCAN

    return HDBSCAN


def _hdbscan(centres: np.ndarray, config: ClusterConfig, single: bool) -> np.ndarray:
    """HDBSCAN labels of the voxel centres, from 1 (0 = noise)."""
    hdbscan = _hdbscan_class()(
        min_cluster_size=config.min_cluster_size,
        min_samples=config.min_samples,
        allow_single_cluster=single,
        copy=False,
    )
    return (hdbscan.fit_predict(centres) + 1).astype(np.int32)


def cluster_off_plane(cloud: PointCloud, plane: PlaneFit, config: ClusterConfig) -> Clusters:
    """Stage 3: HDBSCAN on the voxelised cloud of the cleared points; labels back on the pixels."""
    labels = np.zeros(cloud.kept.shape, np.int32)
    off = plane.clearance_mask & cloud.kept
    points = _points_under(cloud, off)
    voxel = config.voxel_m
    if len(points) < config.min_cluster_size:
        return Clusters(labels, 0, voxel, np.zeros((0, 3)), np.zeros(0, np.int32), ())
    for _ in range(_MAX_VOXEL_ROUNDS):
        centres, inverse, grid = _voxelise(points, voxel)
        if len(centres) <= config.max_voxels:
            break
        voxel *= 1.05 * math.sqrt(len(centres) / config.max_voxels)  # surfaces: voxel count ~ 1 / edge^2
    if len(centres) < max(config.min_cluster_size, config.min_samples + 1):
        return Clusters(labels, 0, voxel, centres, np.zeros(len(centres), np.int32), ())
    voxel_labels = _hdbscan(centres, config, single=False)
    if voxel_labels.max() == 0:  # HDBSCAN never returns the whole data as one cluster unless told to
        voxel_labels = _hdbscan(centres, config, single=True)
    labels[off] = voxel_labels[inverse]
    return Clusters(labels, int(voxel_labels.max()), voxel, centres, voxel_labels, _touching(grid, voxel_labels))


class ClusteringStage:
    """Stage 3: 3D object hypotheses by density clustering."""

    name = "HDBSCAN clustering"

    def __init__(self, config: ClusterConfig) -> None:
        self.config = config
        _hdbscan_class()  # imported with the pipeline, not in the first frame's timing

    def run(self, state: PipelineState) -> PipelineState:
        cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
        return replace(state, clusters=cluster_off_plane(cloud, plane, self.config))
