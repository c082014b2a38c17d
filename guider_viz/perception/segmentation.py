"""Stage 5: instance masks F from the backend, filtered to object-like parts F' and grouped into objects.

The default backend grows regions over the plane-cleared pixels: neighbours join unless the
depth jumps between them (an occlusion outline) or a strong colour edge coincides with a
small depth step (two touching objects); flat texture (stripes, labels) never splits a
region. Filtering then keeps masks that are object-like — enough surface, mostly above the
plane clearance, neither most of the image nor wider than an object, standing on the 3D
clusters — splits a mask where it spans clusters that are apart in 3D, and groups the kept
parts that share a cluster into one object (an object's surfaces, cut apart in 2D at a
handle's outline, stay one object), except parts of other hues and parts that meet in a
concave crease. Two touching objects meet in a valley (the depth across their outline lies
behind the chord between the two surfaces, in inverse depth, which is linear in the pixels on
a plane), one object's faces in a ridge (a box's edge): region growing cuts at valleys too, and
the filter keeps parts that meet in one apart unless one rings the other (a container's inside,
ringed by its wall); parts that meet in a ridge or smoothly are grouped first.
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
class CreaseParams:
    """Fixed parameters of the concave-crease test between parts on one 3D cluster."""

    reach_m: float = 0.015  # the chord's ends: up to this far (at the outline's depth) into each part, 2-15 px
    gap_px: int = 2  # outline pixels of two parts at most this far apart meet in the image
    jump_m: float = 0.01  # ... and in 3D unless their depths differ by more than jump_m + jump_per_m * z
    jump_per_m: float = 0.03  # (RegionGrowingParams' occlusion jump)
    min_pairs: int = 8  # chords across the outline needed for any evidence
    sag_m: float = 0.003  # a median sag behind the chord above sag_m + sag_per_m * z is a concave crease
    sag_per_m: float = 0.002
    ringed_share: float = 0.5  # a part with this share of its outline beside the other is its inside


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
    crease_px: int = 5  # a concave crease is measured on chords this many pixels to either side ...
    crease_smooth_px: int = 2  # ... of the inverse depth averaged over (2 r + 1)^2 pixels (depth noise)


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


def _valleys(depth: np.ndarray, area: np.ndarray, p: RegionGrowingParams, crease: CreaseParams) -> np.ndarray:
    """Pixels on a concave crease: along a row or a column the (smoothed) surface lies behind the chord
    between the pixels ``crease_px`` before and after it by more than the crease sag, all three in ``area``
    with no occlusion jump between them (two touching objects meet in such a valley; a plane has none,
    its inverse depth being linear in the pixel coordinates; one object's faces meet in ridges)."""
    valid = (area & (depth > 0)).astype(np.float32)
    inv = np.where(valid > 0, 1.0 / np.maximum(depth, 1e-6), 0.0).astype(np.float32)
    size = (2 * p.crease_smooth_px + 1,) * 2
    weight = cv2.boxFilter(valid, -1, size, normalize=False)
    smooth = np.where(weight > 0, cv2.boxFilter(inv * valid, -1, size, normalize=False) / np.maximum(weight, 1), 0)
    z = np.where(smooth > 0, 1.0 / np.maximum(smooth, 1e-6), 0.0)
    out = np.zeros(depth.shape, bool)
    k = p.crease_px
    for axis in (0, 1):
        jump = np.abs(np.diff(depth, axis=axis)) > p.jump_m + p.jump_per_m * np.minimum(
            depth[(slice(1, None), slice(None)) if axis == 0 else (slice(None), slice(1, None))],
            depth[(slice(None, -1), slice(None)) if axis == 0 else (slice(None), slice(None, -1))],
        )
        jumps = np.cumsum(np.insert(jump, 0, False, axis=axis), axis=axis, dtype=np.int32)  # jumps before a pixel
        mid = [slice(None), slice(None)]
        lo = [slice(None), slice(None)]
        hi = [slice(None), slice(None)]
        mid[axis], lo[axis], hi[axis] = slice(k, -k), slice(None, -2 * k), slice(2 * k, None)
        m, a, b = tuple(mid), tuple(lo), tuple(hi)
        sag = (0.5 * (smooth[a] + smooth[b]) - smooth[m]) * z[m] * z[m]
        ok = (valid[m] > 0) & (valid[a] > 0) & (valid[b] > 0) & (jumps[b] == jumps[a])
        out[m] |= ok & (sag > crease.sag_m + crease.sag_per_m * z[m])
    return out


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
        boundary = _hue_edges(lab, p.hue_edge) | _valleys(depth, area, p, CreaseParams())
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


def _sags(
    part_labels: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, p: CreaseParams
) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    """Part label pair (a < b) -> the sags (m) and depths of the chords across their common outline.

    A chord joins a pixel ``reach_m`` inside each part, through two outline pixels at most ``gap_px``
    apart whose depths differ by less than an occlusion jump; its sag is how far the outline lies
    behind the chord, in inverse depth (linear in the pixel coordinates on a plane) times z^2."""
    box = bounding_box(part_labels > 0)  # the chords lie in the parts
    if box is None:
        return {}
    part_labels, depth = part_labels[box], depth[box]
    h, w = part_labels.shape
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0).astype(np.float32)
    out: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray]]] = {}
    for axis, focal in ((0, intrinsics.fy), (1, intrinsics.fx)):
        for gap in range(1, p.gap_px + 1):
            lo = [slice(None), slice(None)]
            hi = [slice(None), slice(None)]
            lo[axis], hi[axis] = slice(None, -gap), slice(gap, None)
            la, lb = part_labels[tuple(lo)], part_labels[tuple(hi)]
            r, c = np.nonzero((la > 0) & (lb > 0) & (la != lb))
            if len(r) == 0:
                continue
            step = np.array([1, 0] if axis == 0 else [0, 1])
            zp, zq = depth[r, c], depth[r + gap * step[0], c + gap * step[1]]
            z = 0.5 * (zp + zq)
            ok = (zp > 0) & (zq > 0) & (np.abs(zp - zq) <= p.jump_m + p.jump_per_m * z)
            r, c, z = r[ok], c[ok], z[ok]
            a, b = part_labels[r, c], part_labels[r + gap * step[0], c + gap * step[1]]
            reach = np.clip(np.rint(p.reach_m * focal / np.maximum(z, 1e-6)), 2, 15).astype(np.int64)
            k = np.zeros(len(r), np.int64)  # the longest chord up to the reach whose ends lie in the two parts
            for n in range(int(reach.max(initial=0)), 1, -1):
                ra, ca = r - n * step[0], c - n * step[1]
                rb, cb = r + (gap + n) * step[0], c + (gap + n) * step[1]
                inside = (k == 0) & (n <= reach) & (ra >= 0) & (ca >= 0) & (rb < h) & (cb < w)
                ra, ca, rb, cb = (np.where(inside, x, 0) for x in (ra, ca, rb, cb))
                inside &= (part_labels[ra, ca] == a) & (part_labels[rb, cb] == b)
                inside &= (depth[ra, ca] > 0) & (depth[rb, cb] > 0)
                k[inside] = n
            if not k.any():
                continue
            r, c, z, a, b, k = (x[k > 0] for x in (r, c, z, a, b, k))
            ra, ca = r - k * step[0], c - k * step[1]
            rb, cb = r + (gap + k) * step[0], c + (gap + k) * step[1]
            mid = 0.5 * (inv[r, c] + inv[r + gap * step[0], c + gap * step[1]])
            sag = (0.5 * (inv[ra, ca] + inv[rb, cb]) - mid) * z * z
            key = np.minimum(a, b).astype(np.int64) * (part_labels.max() + 1) + np.maximum(a, b)
            for u in np.unique(key):
                sel = key == u
                out.setdefault(divmod(int(u), int(part_labels.max()) + 1), []).append((sag[sel], z[sel]))
    return {pair: (np.concatenate([s for s, _ in v]), np.concatenate([z for _, z in v])) for pair, v in out.items()}


def _enclosed(inner: np.ndarray, outer: np.ndarray, gap_px: int, share: float) -> bool:
    """Whether ``share`` of the outline of the mask ``inner`` lies within ``gap_px`` of the mask ``outer``: a
    container's bottom or contents, ringed by its wall (two touching objects meet along one side)."""
    kernel = np.ones((3, 3), np.uint8)
    outline = inner & ~cv2.erode(inner.astype(np.uint8), kernel).astype(bool)
    near = cv2.dilate(outer.astype(np.uint8), np.ones((2 * gap_px + 1,) * 2, np.uint8)).astype(bool)
    n = int(np.count_nonzero(outline))
    return n > 0 and bool(np.count_nonzero(outline & near) >= share * n)


def _contacts(
    parts: list[tuple[np.ndarray, list[int], float, Box]],
    part_labels: np.ndarray,
    cloud: PointCloud,
    intrinsics: CameraIntrinsics,
    p: CreaseParams = CreaseParams(),
) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
    """Pairs (i < j) of parts on a common cluster whose surfaces meet across their outline: those that meet in
    a concave crease, neither ringed by the other (two touching objects: one object's faces meet in ridges, a
    container's inside is ringed by its wall), and those that meet in a ridge or smoothly (one object's)."""
    apart, joined = set(), set()
    for (a, b), (sag, z) in _sags(part_labels, cloud.depth_m, intrinsics, p).items():
        i, j = a - 1, b - 1
        if len(sag) < p.min_pairs or not set(parts[i][1]) & set(parts[j][1]):
            continue
        if float(np.median(sag)) <= p.sag_m + p.sag_per_m * float(np.median(z)):
            joined.add((i, j))
            continue
        box = _union(parts[i][3], parts[j][3], part_labels.shape, p.gap_px + 1)
        mi, mj = part_labels[box] == a, part_labels[box] == b
        if not _enclosed(mi, mj, p.gap_px, p.ringed_share) and not _enclosed(mj, mi, p.gap_px, p.ringed_share):
            apart.add((i, j))
    return apart, joined


def _union(a: Box, b: Box, shape: tuple[int, ...], pad: int) -> Box:
    """The box holding boxes ``a`` and ``b``, grown by ``pad`` pixels within ``shape``."""
    return (
        slice(max(0, min(a[0].start, b[0].start) - pad), min(shape[0], max(a[0].stop, b[0].stop) + pad)),
        slice(max(0, min(a[1].start, b[1].start) - pad), min(shape[1], max(a[1].stop, b[1].stop) + pad)),
    )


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
    parts: list[tuple[np.ndarray, list[int], float, Box]],
    merge: bool,
    chroma: np.ndarray,
    max_chroma: float,
    apart: set[tuple[int, int]],
    joined: set[tuple[int, int]],
) -> list[int]:
    """Object id of each part: when ``merge``, parts sharing a cluster form one object, directly or
    through others, unless the colours of two of its parts would differ by more than ``max_chroma``
    or two of its parts are ``apart`` (two touching objects are one 3D cluster; a different hue or a
    concave crease says they are two, even where parts of in-between hue at their outline touch both);
    parts on no cluster are objects alone. Parts whose surfaces are ``joined`` across their outline are
    tried first, then the others, most similar in colour first.
    Objects are numbered by their smallest cluster, then the lone parts in order."""
    parent = list(range(len(parts)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if merge:  # most similar pairs first; two groups join only if no pair of their parts differs in hue
        differ = np.abs(chroma[:, None, :] - chroma[None, :, :]).sum(axis=-1) > max_chroma
        for i, j in apart:
            differ[i, j] = differ[j, i] = True
        pairs = sorted(
            ((i, j) not in joined, float(np.abs(chroma[i] - chroma[j]).sum()), i, j)
            for i in range(len(parts))
            for j in range(i + 1, len(parts))
            if set(parts[i][1]) & set(parts[j][1])
        )
        members = {i: [i] for i in range(len(parts))}
        for _, _, i, j in pairs:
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
    stack = np.array([p[0] for p in parts], bool).reshape(len(parts), h, w)
    part_labels = np.zeros((h, w), np.int32)
    for j in np.argsort([-int(np.count_nonzero(m)) for m in stack], kind="stable"):  # larger first: smaller on top
        box = parts[j][3]  # the part lies inside its box
        part_labels[box][stack[j][box]] = j + 1
    chroma = np.array([_chroma(rgb, m, b) for m, _, _, b in parts], np.float32).reshape(len(parts), 2)
    apart, joined = _contacts(parts, part_labels, cloud, intrinsics) if config.merge_by_cluster else (set(), set())
    part_objects = _objects_of(parts, config.merge_by_cluster, chroma, config.merge_max_chroma, apart, joined)
    count = max(part_objects, default=0)
    object_clusters = [
        min((c for (_, g, _, _), o in zip(parts, part_objects) if o == k for c in g), default=0)
        for k in range(1, count + 1)
    ]
    object_scores = [max(s for (_, _, s, _), o in zip(parts, part_objects) if o == k) for k in range(1, count + 1)]
    labels = np.zeros((h, w), np.int32)
    labels[part_labels > 0] = np.array(part_objects, np.int32)[part_labels[part_labels > 0] - 1]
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
