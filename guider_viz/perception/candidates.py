"""Stage 11: candidates o_k from the refined map, lifted to the robot base frame, with p_k(t0) summing to 1.

Grasping Mode: the connected regions of P_grasp inside each object (the ``max_regions_per_object``
most massive); Object Mode: each object's region of the graspability-weighted P. A region's
mass is the integral of the map over the surface it covers (each pixel weighs its footprint
(z/fx)(z/fy), so near regions do not outweigh far ones), or with ``area_exponent`` < 1 its mean
times a smaller power of that surface; probabilities are the masses' shares.
The anchor c_k is the grasp centre: in Grasping Mode the 3D point at the centre of the grasp
rectangle nearest the region's mass centroid, in Object Mode the median of the object's points.
The approach axis is the support plane's downward normal (a top grasp); the grasp width is the
part width between the jaws (Object Mode without a feasible grasp: the object's short side).
With a camera pose, a region none of whose points is within the arm's reach
(``geometry.workspace_radius_m`` of the base origin) is no candidate: stage 1 keeps points a
margin beyond the reach so that objects at its edge are seen whole.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from guider_viz.perception.config import CandidateConfig, GeometryConfig, PerceptionMode
from guider_viz.perception.products import (
    Box,
    CameraMount,
    CandidateSet,
    GraspRectangle,
    PerceptionInput,
    PipelineState,
    footprint_m2,
    need,
)
from guider_viz.types import Candidate, CandidateKind

_ANCHOR_RADIUS_PX = 2


@dataclass(frozen=True)
class _Region:
    """A candidate region: ``local`` is its mask inside ``box`` of the image."""

    object_id: int
    box: Box
    local: np.ndarray
    mass: float

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        out = np.zeros(shape, bool)
        out[self.box] = self.local
        return out


def _within_reach(state: PipelineState, geometry: GeometryConfig) -> np.ndarray:
    """HxW bool: kept pixels of the objects whose point is within the reach of the base origin (all kept ones
    for an unposed camera)."""
    cloud, objects = need(state.cloud, "the point cloud"), need(state.objects, "the object masks")
    if state.input.camera_mount is CameraMount.UNPOSED:
        return cloud.kept
    T = state.input.T_base_camera
    on = np.flatnonzero(objects.labels)
    offset = np.take(cloud.points_camera.reshape(-1, 3), on, axis=0) + (T[:3, :3].T @ T[:3, 3]).astype(np.float32)
    reach = np.zeros(objects.labels.shape, bool)  # the base origin is at -R^T t
    with np.errstate(invalid="ignore"):
        reach.ravel()[on] = np.einsum("ij,ij->i", offset, offset) <= np.float32(geometry.workspace_radius_m**2)
    return reach


def _regions(state: PipelineState, config: CandidateConfig, geometry: GeometryConfig) -> list[_Region]:
    """The candidate regions within reach with their probability mass, in object order."""
    objects, refined = need(state.objects, "the object masks"), need(state.refined, "the refined map")
    cloud = need(state.cloud, "the point cloud")
    reach = _within_reach(state, geometry)
    out: list[_Region] = []
    for object_id in objects.object_ids:
        box = objects.object_box(object_id)
        support = (objects.labels[box] == object_id) & (refined.probability[box] > 0)
        if state.mode is PerceptionMode.OBJECT:
            pieces = [support] if support.any() else []
        else:
            count, labels = cv2.connectedComponents(support.astype(np.uint8), connectivity=8)
            pieces = [labels == i for i in range(1, count)]
        area, probability = footprint_m2(cloud.depth_m[box], state.input.intrinsics), refined.probability[box]
        regions = []
        for piece in pieces:
            surface = float(area[piece].sum())
            if surface >= config.min_region_m2 and reach[box][piece].any():
                mean = float((probability[piece] * area[piece]).sum()) / surface
                regions.append(_Region(object_id, box, piece, mean * surface**config.area_exponent))
        regions.sort(key=lambda r: -r.mass)
        out.extend(regions[: config.max_regions_per_object] if state.mode is PerceptionMode.GRASP else regions)
    return out


def _to_base(inp: PerceptionInput, points: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points in the base frame (einsum: no BLAS threads for a 3x3 product)."""
    T = inp.T_base_camera
    return np.einsum("ij,kj->ik", points.astype(np.float64), T[:3, :3]) + T[:3, 3]


def _anchor_rectangle(region: _Region, rectangles: list[GraspRectangle], weights: np.ndarray) -> GraspRectangle | None:
    """The rectangle centred in the region nearest its mass centroid (``weights``: the map inside the region's box)."""
    rows, cols = region.box
    h, w = region.local.shape

    def inside(r: GraspRectangle) -> bool:
        v, u = int(round(r.center_uv[1])) - rows.start, int(round(r.center_uv[0])) - cols.start
        return 0 <= v < h and 0 <= u < w and bool(region.local[v, u])

    held = [r for r in rectangles if inside(r)]
    if not held:
        return None
    v, u = np.nonzero(region.local)
    m = weights[v, u]
    u, v = u + cols.start, v + rows.start
    centroid = (
        (float((u * m).sum() / m.sum()), float((v * m).sum() / m.sum()))
        if m.sum() > 0
        else (float(u.mean()), float(v.mean()))
    )
    return min(
        held, key=lambda r: ((r.center_uv[0] - centroid[0]) ** 2 + (r.center_uv[1] - centroid[1]) ** 2, -r.score)
    )


def _point_near(points_camera: np.ndarray, mask: np.ndarray, uv: tuple[float, float]) -> np.ndarray | None:
    """Median 3D point of the region pixels within a few pixels of ``uv``."""
    u, v = int(round(uv[0])), int(round(uv[1]))
    r = _ANCHOR_RADIUS_PX
    window = (slice(max(0, v - r), v + r + 1), slice(max(0, u - r), u + r + 1))
    p = points_camera[window][mask[window]]
    p = p[~np.isnan(p[:, 0])]
    return np.median(p, axis=0) if len(p) else None


def _zero_reason(state: PipelineState) -> str:
    cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
    objects, advanced = need(state.objects, "the object masks"), need(state.advanced, "the grasp rectangles")
    if cloud.count == 0:
        return f"no valid depth {cloud.workspace}"
    if plane.plane is None:
        return "no support plane found (too few points on one plane)"
    if not plane.clearance_mask.any():
        return f"nothing above the support plane (clearance {plane.clearance_m:g} m)"
    if objects.count == 0:
        return "no object-like region above the support plane"
    if state.mode is PerceptionMode.GRASP and not advanced.rectangles:
        return "no region the gripper can grasp"
    return "no candidate region large enough"


def extract_candidates(
    state: PipelineState, config: CandidateConfig, geometry: GeometryConfig = GeometryConfig()
) -> CandidateSet:
    """Stage 11: the candidate set of the frame."""
    cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
    refined, advanced = need(state.refined, "the refined map"), need(state.advanced, "the grasp rectangles")
    checks = {c.object_id: c for c in need(state.gripper, "the gripper checks")}
    regions = _regions(state, config, geometry)
    total = sum(r.mass for r in regions)
    regions = [r for r in regions if total > 0 and r.mass / total >= config.min_probability]
    total = sum(r.mass for r in regions)
    labels = np.zeros(cloud.kept.shape, np.int32)
    if not regions or total <= 0 or plane.plane is None:
        return CandidateSet((), labels, _zero_reason(state))
    approach = state.input.T_base_camera[:3, :3] @ -plane.plane.normal
    by_object: dict[int, list[GraspRectangle]] = {}
    for r in advanced.rectangles:
        by_object.setdefault(r.object_id, []).append(r)
    order = sorted(range(len(regions)), key=lambda i: (-regions[i].mass, i))
    candidates = []
    for cid, i in enumerate(order, start=1):
        region = regions[i]
        mask = region.mask(cloud.kept.shape)
        points = cloud.points_camera[region.box][region.local & cloud.kept[region.box]]
        rectangles = by_object.get(region.object_id, [])
        anchor, width = np.median(points, axis=0), checks[region.object_id].width_m
        if state.mode is PerceptionMode.GRASP:
            best = _anchor_rectangle(region, rectangles, refined.probability[region.box])
            near = _point_near(cloud.points_camera, mask, best.center_uv) if best else None
            if best is not None and near is not None:
                anchor, width = near, best.part_width_m
        elif rectangles:
            width = max(rectangles, key=lambda r: r.score).part_width_m
        labels[region.box][region.local] = cid
        candidates.append(
            Candidate(
                candidate_id=cid,
                kind=CandidateKind.GRASP_REGION if state.mode is PerceptionMode.GRASP else CandidateKind.OBJECT,
                object_id=region.object_id,
                mask=mask,
                points_base=_to_base(state.input, points),
                anchor_base=_to_base(state.input, anchor[None, :])[0],
                approach_base=approach / np.linalg.norm(approach),
                grasp_width_m=float(width),
                probability=region.mass / total,
            )
        )
    return CandidateSet(tuple(candidates), labels, None)


class RescalingStage:
    """Stage 11: probability rescaling (candidate extraction and p_k(t0))."""

    name = "probability rescaling"

    def __init__(self, config: CandidateConfig, geometry: GeometryConfig = GeometryConfig()) -> None:
        self.config = config
        self.geometry = geometry

    def run(self, state: PipelineState) -> PipelineState:
        return replace(state, candidates=extract_candidates(state, self.config, self.geometry))
