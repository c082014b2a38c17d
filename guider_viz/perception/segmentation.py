"""Stage 5: instance masks F from the backend, filtered to object-like parts F' and grouped into objects.

The default backend grows regions over the plane-cleared pixels: neighbours join unless the
depth jumps between them (an occlusion outline) or a strong colour edge coincides with a
small depth step (two touching objects); flat texture (stripes, labels) never splits a
region. Filtering then keeps masks that are object-like — enough surface, mostly above the
plane clearance, neither most of the image nor wider than an object, standing on the 3D
clusters — splits a mask where it spans clusters that are apart in 3D, and groups the kept
parts that share a cluster into one object (an object's surfaces, cut apart in 2D at a
handle's outline, stay one object).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from guider_viz.errors import GuiderVizError
from guider_viz.perception.backends import BackendConfig, ImageEvidence, InstanceMasks, SegmentationBackend
from guider_viz.perception.config import FilterConfig
from guider_viz.perception.products import (
    Box,
    Clusters,
    ObjectMasks,
    PipelineState,
    PlaneFit,
    PointCloud,
    bounding_box,
    footprint_m2,
    make_evidence,
    need,
)
from guider_viz.types import CameraIntrinsics


@dataclass(frozen=True)
class RegionGrowingParams:
    """Fixed parameters of the default segmentation."""

    jump_m: float = 0.01  # depth jump that always separates regions: jump_m + jump_per_m * z
    jump_per_m: float = 0.03
    step_m: float = 0.003  # smaller depth step that separates regions at a strong colour edge: step_m + step_per_m * z
    step_per_m: float = 0.01
    colour_edge: int = 45  # colour edge: summed absolute difference of neighbours' 8-bit CIELAB channels
    hue_edge: int = 36  # a hue change (|da| + |db|, 8-bit CIELAB, across 3 px) separates regions whatever the depth
    min_pixels: int = 30  # regions with fewer pixels are dropped
    grow_iterations: int = 2  # cut pixels are given back to the regions beside them this many times


def _cuts(depth: np.ndarray, lab: np.ndarray, axis: int, p: RegionGrowingParams) -> np.ndarray:
    """Neighbour pairs along ``axis`` that must not join (shape of the image minus one along the axis)."""
    a = [slice(None), slice(None)]
    b = [slice(None), slice(None)]
    a[axis], b[axis] = slice(1, None), slice(None, -1)
    d1, d2 = depth[tuple(a)], depth[tuple(b)]
    z = np.minimum(d1, d2)
    dz = np.abs(d1 - d2)
    step = cv2.absdiff(lab[tuple(a)], lab[tuple(b)])
    colour = step[..., 0].astype(np.uint16) + step[..., 1] + step[..., 2]
    cut = (dz > p.jump_m + p.jump_per_m * z) | ((colour > p.colour_edge) & (dz > p.step_m + p.step_per_m * z))
    return cut & (z > 0)  # a pixel without depth cuts nothing (region growing fills it later)


def _hue_edges(lab: np.ndarray, threshold: int) -> np.ndarray:
    """Pixels where the hue changes by more than ``threshold`` (|da| + |db|, 8-bit CIELAB) across three
    pixels: the outline between two touching objects of different colours (shading changes L, not a, b)."""
    a, b = (lab[..., c].astype(np.float32) for c in (1, 2))
    step = np.zeros(a.shape, np.float32)
    for dx, dy in ((1, 0), (0, 1)):
        step = np.maximum(
            step,
            (np.abs(cv2.Sobel(a, cv2.CV_32F, dx, dy, ksize=3)) + np.abs(cv2.Sobel(b, cv2.CV_32F, dx, dy, ksize=3))) / 4,
        )
    return step * 2 > threshold  # a 3x3 Sobel / 4 is half the difference across its three pixels


class RegionGrowingSegmentation:
    """Default segmentation: region growing on colour + depth inside the plane-cleared area."""

    name = "default"

    def __init__(self, config: BackendConfig, params: RegionGrowingParams = RegionGrowingParams()) -> None:
        self.config = config
        self.params = params

    def segment(self, evidence: ImageEvidence) -> InstanceMasks:
        p = self.params
        area_full = evidence.clearance_mask & (evidence.depth_m > 0)
        h, w = area_full.shape
        rows, cols = np.flatnonzero(area_full.any(axis=1)), np.flatnonzero(area_full.any(axis=0))
        if len(rows) == 0:
            return InstanceMasks(np.zeros((0, h, w), bool), np.zeros(0, np.float32))
        box = (slice(max(0, rows[0] - 3), rows[-1] + 4), slice(max(0, cols[0] - 3), cols[-1] + 4))
        area, depth = area_full[box], evidence.depth_m[box]
        lab = cv2.cvtColor(cv2.GaussianBlur(np.ascontiguousarray(evidence.rgb[box]), (5, 5), 1.0), cv2.COLOR_RGB2LAB)
        boundary = _hue_edges(lab, p.hue_edge)
        for axis in (0, 1):
            cut = _cuts(depth, lab, axis, p)
            lo = [slice(None), slice(None)]
            hi = [slice(None), slice(None)]
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            boundary[tuple(lo)] |= cut
            boundary[tuple(hi)] |= cut
        count, labels = cv2.connectedComponents((area & ~boundary).astype(np.uint8), connectivity=4)
        labels = labels.astype(np.uint16 if count < 65535 else np.float32)
        kernel = np.ones((3, 3), np.uint8)
        for _ in range(p.grow_iterations):
            grown = cv2.dilate(labels, kernel)
            fill = (labels == 0) & area & (grown > 0)
            labels[fill] = grown[fill]
        sizes = np.bincount(labels.astype(np.int64).ravel(), minlength=count)
        ids = np.flatnonzero(sizes >= p.min_pixels)
        ids = ids[ids > 0]
        mask_of = np.full(len(sizes), -1, np.int64)  # region label -> mask index (-1: dropped)
        mask_of[ids] = np.arange(len(ids))
        rows, cols = np.nonzero(labels)
        k = mask_of[labels[rows, cols].astype(np.int64)]
        masks = np.zeros((len(ids), h, w), bool)
        masks[k[k >= 0], rows[k >= 0] + box[0].start, cols[k >= 0] + box[1].start] = True
        return InstanceMasks(masks, np.ones(len(ids), np.float32))


def _extent_m(points: np.ndarray, plane: PlaneFit) -> float:
    """Long side of the minimum-area rectangle of ``points`` projected on the support plane."""
    if plane.plane is None or len(points) < 3:
        return 0.0
    (_, _), (a, b), _ = cv2.minAreaRect(plane.plane.in_plane(points[:: max(1, len(points) // 4000)]).astype(np.float32))
    return float(max(a, b))


def _groups(members: list[int], touching: set[tuple[int, int]]) -> list[list[int]]:
    """``members`` split into groups connected by ``touching`` pairs (each sorted, in order of first member)."""
    groups: list[list[int]] = []
    for c in members:
        linked = [g for g in groups if any((min(c, d), max(c, d)) in touching for d in g)]
        merged = sorted([c] + [d for g in linked for d in g])
        groups = [g for g in groups if g not in linked] + [merged]
    return sorted(groups)


def _pieces(
    cleared: np.ndarray, labels: np.ndarray, hist: np.ndarray, clusters: Clusters, config: FilterConfig
) -> list[tuple[np.ndarray, list[int]]]:
    """A kept mask split where it spans clusters apart in 3D; each piece with its clusters.

    The mask's clusters are grouped by touching voxels (HDBSCAN may cut one surface in two);
    a group holding ``split_share`` of the mask becomes its own piece, and everything else
    (smaller groups, pixels on no cluster) goes with the largest group.
    """
    n = int(np.count_nonzero(cleared))
    groups = _groups((np.flatnonzero(hist[1:]) + 1).tolist(), set(clusters.touching))
    if not groups:  # on no cluster at all (kept only with min_cluster_share = 0)
        return [(cleared, [])]
    sizes = [int(hist[g].sum()) for g in groups]
    largest = int(np.argmax(sizes))
    kept = [i for i, size in enumerate(sizes) if size >= config.split_share * n or i == largest]
    out = []
    for i in kept:
        member = np.isin(labels, groups[i])
        if i == largest:
            member = ~np.isin(labels, [c for j in kept if j != largest for c in groups[j]])
        out.append((cleared & member, groups[i]))
    return out


def _objects_of(
    parts: list[tuple[np.ndarray, list[int], float, Box]], merge: bool, chroma: np.ndarray, max_chroma: float
) -> list[int]:
    """Object id of each part: when ``merge``, parts sharing a cluster form one object, directly or
    through others, unless the colours of two of its parts would differ by more than ``max_chroma``
    (two touching objects are one 3D cluster; a different hue says they are two, even where parts of
    in-between hue at their outline touch both); parts on no cluster are objects alone.
    Objects are numbered by their smallest cluster, then the lone parts in order."""
    parent = list(range(len(parts)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if merge:  # most similar pairs first; two groups join only if no pair of their parts differs in hue
        differ = np.abs(chroma[:, None, :] - chroma[None, :, :]).sum(axis=-1) > max_chroma
        pairs = sorted(
            (float(np.abs(chroma[i] - chroma[j]).sum()), i, j)
            for i in range(len(parts))
            for j in range(i + 1, len(parts))
            if set(parts[i][1]) & set(parts[j][1])
        )
        members = {i: [i] for i in range(len(parts))}
        for _, i, j in pairs:
            a, b = root(i), root(j)
            if a != b and not differ[np.ix_(members[a], members[b])].any():
                parent[b] = a
                members[a] += members.pop(b)
    firsts: dict[int, int] = {}
    for i, (_, group, _, _) in enumerate(parts):
        if merge and group:
            firsts[root(i)] = min(firsts.get(root(i), group[0]), *group)
    order = {r: k for k, r in enumerate(sorted(firsts, key=lambda r: (firsts[r], r)), start=1)}
    out, extra = [], len(order)
    for i, (_, group, _, _) in enumerate(parts):
        if merge and group:
            out.append(order[root(i)])
        else:
            extra += 1
            out.append(extra)
    return out


def _chroma(rgb: np.ndarray, mask: np.ndarray, box: Box) -> np.ndarray:
    """Median CIELAB (a, b) of a part, 8-bit units."""
    lab = cv2.cvtColor(np.ascontiguousarray(rgb[box]), cv2.COLOR_RGB2LAB)
    return np.median(lab[mask[box]][:, 1:].astype(np.float32), axis=0)


def filter_instances(
    raw: InstanceMasks,
    plane: PlaneFit,
    clusters: Clusters,
    cloud: PointCloud,
    intrinsics: CameraIntrinsics,
    config: FilterConfig,
    rgb: np.ndarray,
) -> ObjectMasks:
    """Keep the object-like masks (F' = F * M), split them by cluster and group them into objects."""
    h, w = plane.clearance_mask.shape
    area_m2 = footprint_m2(cloud.depth_m, intrinsics)
    parts: list[tuple[np.ndarray, list[int], float, Box]] = []  # (mask, clusters, score, box)
    for mask, score in zip(raw.masks, raw.scores):
        box = bounding_box(mask)
        if box is None:
            continue
        m = mask[box]
        n_raw = int(np.count_nonzero(m))
        cleared = m & plane.clearance_mask[box]
        n = int(np.count_nonzero(cleared))
        if n == 0 or n_raw > config.max_image_share * h * w or n < config.min_clearance_share * n_raw:
            continue
        if float(area_m2[box][cleared].sum()) < config.min_area_m2:
            continue
        rows, cols = np.nonzero(cleared)  # the points gathered by index: boolean indexing is 5x slower
        points = np.take(cloud.points_camera.reshape(-1, 3), (rows + box[0].start) * w + cols + box[1].start, axis=0)
        if _extent_m(points, plane) > config.max_extent_m:
            continue
        labels = clusters.labels[box]
        hist = np.bincount(labels[cleared], minlength=clusters.count + 1)
        if hist[1:].sum() < config.min_cluster_share * n:
            continue
        for piece, group in _pieces(cleared, labels, hist, clusters, config):
            full = np.zeros((h, w), bool)
            full[box] = piece
            if float(area_m2[box][piece].sum()) >= config.min_area_m2:
                parts.append((full, group, float(score), box))
    chroma = np.array([_chroma(rgb, m, b) for m, _, _, b in parts], np.float32).reshape(len(parts), 2)
    part_objects = _objects_of(parts, config.merge_by_cluster, chroma, config.merge_max_chroma)
    count = max(part_objects, default=0)
    object_clusters = [
        min((c for (_, g, _, _), o in zip(parts, part_objects) if o == k for c in g), default=0)
        for k in range(1, count + 1)
    ]
    object_scores = [max(s for (_, _, s, _), o in zip(parts, part_objects) if o == k) for k in range(1, count + 1)]
    stack = np.array([p[0] for p in parts], bool).reshape(len(parts), h, w)
    part_labels = np.zeros((h, w), np.int32)
    labels = np.zeros((h, w), np.int32)
    for j in np.argsort([-int(np.count_nonzero(m)) for m in stack], kind="stable"):  # larger first: smaller on top
        box = parts[j][3]  # the part lies inside its box
        part_labels[box][stack[j][box]] = j + 1
        labels[box][stack[j][box]] = part_objects[j]
    return ObjectMasks(
        raw,
        stack,
        np.array(part_objects, np.int32),
        part_labels,
        labels,
        np.array(object_clusters, np.int32),
        np.array(object_scores, np.float32),
        tuple(p[3] for p in parts),
    )


class FilteringStage:
    """Stage 5: segmentation by the configured backend, then the object-likeness filter."""

    name = "FastSAM filtering"

    def __init__(self, backend: SegmentationBackend, config: FilterConfig) -> None:
        self.backend = backend
        self.config = config

    def run(self, state: PipelineState) -> PipelineState:
        cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
        clusters = need(state.clusters, "the clusters")
        raw = self.backend.segment(make_evidence(state.input, cloud, plane))
        shape = (len(raw),) + cloud.kept.shape
        if raw.masks.shape != shape or raw.scores.shape != (len(raw),):
            raise GuiderVizError(
                f"segmentation backend {self.backend.name!r} returned masks {raw.masks.shape}, expected {shape}"
            )
        return replace(
            state,
            objects=filter_instances(raw, plane, clusters, cloud, state.input.intrinsics, self.config, state.input.rgb),
        )
