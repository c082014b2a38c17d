"""Stages 7-9: can the Panda hand enclose an object, which parts can its fingers pinch, and where exactly.

Scale: every structuring element and rectangle is sized from the pixel footprint of the
part it looks at, pixels per metre = fx / z at the part's median depth.

* Gripper bounding box check: the object's points projected on the support plane, their
  minimum-area rectangle (robust: a few per cent of outline noise left outside); the object is
  enclosable when its short side fits between the open fingers with the margin.
* Morphological graspability: a part of an enclosable object is pinchable everywhere, and so is a
  part that fits between the fingers on its own (of an object segmentation joined from two touching
  ones); otherwise the pinchable pixels are those a disc as wide as the usable opening cannot reach
  (mask minus its opening: handles, rims, walls, thin ends), and those of a feature rising above the
  rest of the part by the pinch depth and narrower than the opening, seen from above (a lid's knob: a white
  top-hat of the part's heights on a grid over the support). An opening with a disc of the
  minimum part width removes slivers. A raised feature is searched for grasps on its own, the
  jaws going down beside it onto the part.
* Advanced graspability: for each closing direction (``angles`` over 180 degrees) the part is
  rotated so the fingers close along image rows. At a pinchable pixel the part's run along the
  row is the span between the jaws: its width measured in 3D must fit the usable opening, and
  each jaw's footprint (finger thickness beside the run, inside the image, with some depth)
  must lie below the part's edge there by the pinch depth (the edge: the top of the face the jaw
  closes on, the part's surface near the contact along the closing direction) — depth consistency across the jaws,
  on heights beside the part taken as 3 x 3 medians among themselves (no single noisy pixel stops a finger);
  the outline must face the jaws (friction cone) and the part may rise no more than the finger
  length above the tips (the palm). The pinch must hold along ``min_contact_share`` of the pad's
  width. A_rect is the union of those runs over the pad's width; rectangles (opening x finger
  width) are kept on a spacing grid.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import cv2
import numpy as np

from guider_viz.perception.config import GripperConfig
from guider_viz.perception.products import (
    AdvancedGraspability,
    Box,
    GraspRectangle,
    GripperCheck,
    MorphGraspability,
    ObjectMasks,
    PipelineState,
    PlaneFit,
    PointCloud,
    SupportPlane,
    grow_box,
    need,
)

_RECT_POINTS = 1500  # points used for an object's minimum-area rectangle
_RECT_TRIM = 0.02  # share of the points left outside each side of that rectangle (outline noise)
_RECT_STEP_DEG = 3.0  # orientations tried for it
_FAR_BAND_PX = 3  # width of the band dropped on the far side of an occlusion outline (sensor pixels)


def _robust_extents(flat: np.ndarray) -> tuple[float, float]:
    """Sides of the smallest rectangle holding all but ``_RECT_TRIM`` of the points at each of its sides
    (orientations every ``_RECT_STEP_DEG``): flying pixels and depth noise at the outline, spread along
    the camera's rays, do not widen an object."""
    angles = np.radians(np.arange(0.0, 90.0, _RECT_STEP_DEG))
    axes = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (A, 2); the second side is perpendicular
    centred = flat - flat.mean(axis=0)
    lo, hi = _RECT_TRIM, 1.0 - _RECT_TRIM
    u = np.quantile(centred @ axes.T, [lo, hi], axis=0)
    v = np.quantile(centred @ np.stack([-axes[:, 1], axes[:, 0]], axis=1).T, [lo, hi], axis=0)
    sides = np.stack([u[1] - u[0], v[1] - v[0]], axis=1)  # (A, 2)
    best = int(np.argmin(sides[:, 0] * sides[:, 1]))
    return float(sides[best, 0]), float(sides[best, 1])


def _smoothed(
    cloud: PointCloud, plane: PlaneFit, mask: np.ndarray, box: Box, ppm: float, config: GripperConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The points and heights over the support inside ``box``, with the depth of ``mask``'s pixels averaged
    over ``depth_smoothing_m`` among ``mask``'s pixels (each point stays on its pixel's ray; others unchanged).

    Sensor noise (several mm at 1-1.5 m, along the rays) would otherwise widen every outline
    and every span between the jaws by about as much as the hand's margin.
    """
    points, delta = cloud.points_camera[box], plane.distance_m[box]
    size = int(round(config.depth_smoothing_m * ppm)) | 1
    z = cloud.depth_m[box]
    take = mask & (z > 0)
    if size < 3 or not take.any():
        return points, delta
    valid = take.astype(np.float32)
    mean = cv2.blur(z * valid, (size, size)) / np.maximum(cv2.blur(valid, (size, size)), np.float32(1e-6))
    points, delta = points.copy(), delta.copy()
    smooth = points[take] * (mean[take] / z[take])[:, None]
    points[take] = smooth
    heights = np.full(len(smooth), np.nan, np.float32)
    labels = plane.support_labels[box][take]
    for k, support in enumerate(plane.supports, start=1):
        on = labels == k
        heights[on] = support.distance(smooth[on])
    delta[take] = heights
    return points, delta


def check_gripper(
    cloud: PointCloud, plane: PlaneFit, objects: ObjectMasks, fx: float, config: GripperConfig
) -> tuple[GripperCheck, ...]:
    """Stage 7: extents of each object on the plane and whether the open hand encloses it."""
    if plane.plane is None:
        return ()
    checks = []
    for object_id in objects.object_ids:
        box = objects.object_box(object_id)
        mask = (objects.labels[box] == object_id) & cloud.kept[box]
        depth = cloud.depth_m[box][mask]
        points = (
            _smoothed(cloud, plane, mask, box, fx / float(np.median(depth)), config)[0][mask] if len(depth) else depth
        )
        if len(points) < 3:
            checks.append(GripperCheck(object_id, 0.0, 0.0, 0.0, False))
            continue
        a, b = _robust_extents(plane.plane.in_plane(points[:: max(1, len(points) // _RECT_POINTS)]))
        height = float(np.percentile(plane.distance_m[box][mask], 95))
        width = float(min(a, b))
        checks.append(
            GripperCheck(
                object_id, float(max(a, b)), width, height, width <= config.max_opening_m - config.opening_margin_m
            )
        )
    return tuple(checks)


class GripperBoxStage:
    """Stage 7: gripper bounding box check."""

    name = "gripper bounding box check"

    def __init__(self, config: GripperConfig) -> None:
        self.config = config

    def run(self, state: PipelineState) -> PipelineState:
        cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
        objects = need(state.objects, "the object masks")
        return replace(state, gripper=check_gripper(cloud, plane, objects, state.input.intrinsics.fx, self.config))


def _disc(diameter_px: float) -> np.ndarray:
    size = max(1, int(round(diameter_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _part_views(
    cloud: PointCloud, objects: ObjectMasks, fx: float, pad_m: float
) -> Iterator[tuple[int, int, Box, float]]:
    """Each part's index, object, box grown by ``pad_m`` (and the far band) and pixels per metre (fx / median z)."""
    for j, (box, object_id) in enumerate(zip(objects.part_boxes, objects.part_objects)):
        depth = cloud.depth_m[box][objects.parts[j][box] & cloud.kept[box]]
        if len(depth) == 0:
            continue
        ppm = fx / float(np.median(depth))
        yield j, int(object_id), grow_box(box, int(pad_m * ppm) + _FAR_BAND_PX + 2, cloud.kept.shape), ppm


def _open(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    return (
        cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        > 0
    )


@dataclass(frozen=True)
class _Scale:
    """A part's grasp geometry in working pixels (its ROI resampled to ``grasp_resolution_m``)."""

    ppm: float  # working pixels per metre
    zoom: float  # working pixels per image pixel (at most 1)
    jaw_px: int  # finger thickness: the jaw footprint beside the run
    pad_px: int  # finger pad width, in rows: min_contact_share of them must find the pinch
    spacing_px: int  # rectangle sampling grid

    @classmethod
    def of(cls, image_ppm: float, config: GripperConfig) -> _Scale:
        zoom = min(1.0, 1.0 / (config.grasp_resolution_m * image_ppm))
        ppm = image_ppm * zoom
        return cls(
            ppm,
            zoom,
            max(1, round(config.finger_thickness_m * ppm)),
            max(1, round(config.finger_width_m * ppm)),
            max(1, round(config.rectangle_spacing_m * ppm)),
        )


def _close(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    return (
        cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        > 0
    )


def _surface(part: np.ndarray, depth: np.ndarray, ppm: float, config: GripperConfig) -> np.ndarray:
    """The part split into depth-continuous surfaces, with small holes closed.

    A pixel within a few pixels of a much nearer one (the far side of an occlusion outline, as
    behind a handle over a bag) is dropped, so a handle and the surface behind it touch only
    where they really join; holes narrower than ``hole_fill_m`` (depth noise near tau) are closed.
    """
    z = np.where(depth > 0, depth, np.float32(np.inf))
    nearest = cv2.erode(
        z, np.ones((2 * _FAR_BAND_PX + 1, 2 * _FAR_BAND_PX + 1), np.uint8), borderType=cv2.BORDER_REPLICATE
    )
    with np.errstate(invalid="ignore"):
        far = depth - nearest > np.float32(config.surface_jump_m) + np.float32(config.surface_jump_per_m) * depth
    surface = part & ~far
    return (_close(surface, _disc(config.hole_fill_m * ppm)) | surface) & ~far


def _median_around(delta: np.ndarray, part: np.ndarray, reach_px: int) -> np.ndarray:
    """``delta`` with the heights beside ``part`` (within ``reach_px``, where the jaws go) replaced by their
    median over 3 x 3 pixels among themselves: a finger is 1-2 cm wide, so a single pixel of sensor noise
    beside a part (several mm at 1-1.5 m) does not stop it, while a step (a neighbour's side) stays."""
    size = 2 * reach_px + 1
    v, u = np.nonzero(~part & (cv2.dilate(part.astype(np.uint8), np.ones((size, size), np.uint8)) > 0))
    padded = np.pad(np.where(part, np.float32(np.nan), delta), 1, constant_values=np.nan)
    around = np.stack([padded[v + i, u + j] for i in range(3) for j in range(3)])  # (9, N)
    around.sort(axis=0)  # NaN last
    count = np.count_nonzero(~np.isnan(around), axis=0)
    columns = np.arange(len(v))
    median = 0.5 * (around[np.maximum(count - 1, 0) // 2, columns] + around[count // 2, columns])
    out = delta.copy()
    keep = count > 0
    out[v[keep], u[keep]] = median[keep]
    return out


def _raised(
    part: np.ndarray, points: np.ndarray, delta: np.ndarray, plane: SupportPlane, ppm: float, config: GripperConfig
) -> np.ndarray:
    """The pixels of ``part`` on a feature that rises above the rest of it and is narrower than the usable
    opening (a lid's knob, a handle standing up, a small box on a large one): seen from above (the part's
    points on a grid over the support plane, the highest per cell), its heights minus their opening with a
    disc as wide as the opening (a white top-hat) reach the pinch depth there, so the open fingers straddle
    the feature and go down beside it. Cells the camera did not see are left out of the opening."""
    take = part & ~np.isnan(delta)
    if not take.any():
        return np.zeros(part.shape, bool)
    cell = max(config.grasp_resolution_m, 2.0 / ppm)  # about a pixel's footprint on a slanted top
    flat = plane.in_plane(points[take])
    ij = np.floor((flat - flat.min(axis=0)) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    flat_index = np.ravel_multi_index((ij[:, 0], ij[:, 1]), shape)
    big = np.float32(1e3)
    top = np.full(int(np.prod(shape)), -big, np.float32)
    np.maximum.at(top, flat_index, delta[take].astype(np.float32))
    top = top.reshape(shape)
    seen = top > -big
    disc = _disc((config.max_opening_m - config.opening_margin_m) / cell)
    low = cv2.erode(np.where(seen, top, big), disc, borderType=cv2.BORDER_CONSTANT, borderValue=float(big))
    opened = cv2.dilate(np.where(low < big, low, -big), disc, borderType=cv2.BORDER_CONSTANT, borderValue=float(-big))
    raised = seen & (top - opened >= np.float32(config.min_pinch_depth_m))
    raised = _open(raised, _disc(max(2.0, config.min_part_width_m / cell)))
    out = np.zeros(part.shape, bool)
    out[take] = raised.ravel()[flat_index]
    return out


def _part_fits(points: np.ndarray, plane: SupportPlane, usable_m: float) -> bool:
    """Stage 7's test on one part: whether its points on the plane fit between the open fingers (robust extents).

    Segmentation may join two touching objects into one (one 3D cluster, hues alike: a green box against a
    white mug) that no hand encloses; a part of it that fits on its own is pinchable everywhere, and the jaw
    tests of stage 9 decide whether the neighbour leaves the fingers room. Raised features are only sought
    on parts that do not fit: on a narrower one the top-hat would take its top for a feature above its own
    side faces (seen obliquely, their points lie on the outline of its footprint).
    """
    if len(points) < 3:
        return False
    return min(_robust_extents(plane.in_plane(points[:: max(1, len(points) // _RECT_POINTS)]))) <= usable_m


def morphological_graspability(
    cloud: PointCloud,
    plane: PlaneFit,
    objects: ObjectMasks,
    checks: tuple[GripperCheck, ...],
    fx: float,
    config: GripperConfig,
) -> MorphGraspability:
    """Stage 8: the pinchable pixels of every part at the fingers' scale, and those of raised features."""
    out = np.zeros(cloud.kept.shape, bool)
    raised = np.zeros(cloud.kept.shape, bool)
    usable = config.max_opening_m - config.opening_margin_m
    if plane.plane is None:  # no support: no object, no check
        return MorphGraspability(out, raised)
    for j, object_id, box, ppm in _part_views(cloud, objects, fx, config.hole_fill_m):  # outside a part is empty anyway
        solid = _surface(objects.parts[j][box], cloud.depth_m[box], ppm, config)
        if checks[object_id - 1].encloses:
            g = solid
        else:
            points, delta = _smoothed(cloud, plane, solid, box, ppm, config)
            if _part_fits(points[solid & ~np.isnan(delta)], plane.plane, usable):
                g = solid
            else:  # the wide core, found at the working resolution (the disc is as wide as the opening)
                zoom = _Scale.of(ppm, config).zoom
                small = cv2.resize(solid.astype(np.float32), None, fx=zoom, fy=zoom, interpolation=cv2.INTER_AREA) > 0.5
                wide = _open(small, _disc(usable * ppm * zoom)).astype(np.uint8)
                top = _raised(solid, points, delta, plane.plane, ppm, config)
                raised[box] |= top
                g = solid & ~(cv2.resize(wide, solid.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0) | top
        out[box] |= _open(g, _disc(max(2.0, config.min_part_width_m * ppm)))
    return MorphGraspability(out, raised)


def _rotation(shape: tuple[int, int], angle_rad: float, zoom: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Affine map turning direction ``angle_rad`` (image u towards v) onto +u and scaling by ``zoom``; output size."""
    h, w = shape
    c, s = abs(math.cos(angle_rad)), abs(math.sin(angle_rad))
    out_w, out_h = int(math.ceil((w * c + h * s) * zoom)) + 2, int(math.ceil((w * s + h * c) * zoom)) + 2
    A = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), math.degrees(angle_rad), zoom)
    A[0, 2] += (out_w - 1) / 2 - (w - 1) / 2
    A[1, 2] += (out_h - 1) / 2 - (h - 1) / 2
    return A, (out_w, out_h)


def _warp(image: np.ndarray, A: np.ndarray, size: tuple[int, int], fill: float = 0, linear: bool = False) -> np.ndarray:
    """``image`` under the affine map ``A``: nearest samples (depth, points) or bilinear ones (0/255 masks)."""
    flags = cv2.INTER_LINEAR if linear else cv2.INTER_NEAREST
    return cv2.warpAffine(image, A, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=(fill,) * 4)


def _row_runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The row runs of ``mask`` in row-major order: the row, first and last column of each."""
    steps = np.diff(mask.view(np.int8), axis=1, prepend=np.int8(0), append=np.int8(0))
    rows, cols = np.nonzero(steps)  # in each row a run's start (+1), then its end (-1), and so on
    return rows[::2], cols[::2], cols[1::2] - 1


def _runs_through(start: np.ndarray, end: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """The whole row runs (first and last column ``start``, ``end`` at each of ``pixels``) that contain any of
    ``pixels``."""
    h, w = pixels.shape
    rows, cols = np.nonzero(pixels)
    _, at = np.unique(rows * w + start[rows, cols], return_index=True)
    rows, cols = rows[at], cols[at]
    steps = np.zeros((h, w + 1), np.int8)
    steps[rows, start[rows, cols]] = 1
    steps[rows, end[rows, cols] + 1] = -1
    return np.cumsum(steps, axis=1, dtype=np.int8)[:, :w] > 0


def _run_maxima(values: np.ndarray, rows: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """The largest of ``values`` over each row run (``rows``, ``first`` to ``last`` column; NaN ignored, -inf if
    all NaN)."""
    if len(rows) == 0:
        return np.zeros(0, np.float32)
    lengths = last - first + 1
    offsets = np.cumsum(lengths) - lengths
    cols = np.arange(int(lengths.sum())) - np.repeat(offsets - first, lengths)
    run_values = values[np.repeat(rows, lengths), cols]
    return np.maximum.reduceat(np.where(np.isnan(run_values), -np.inf, run_values), offsets)


def _edge(
    delta: np.ndarray,
    points: np.ndarray,
    rows: np.ndarray,
    ends: np.ndarray,
    others: np.ndarray,
    step: int,
    scale: _Scale,
    config: GripperConfig,
    closing: np.ndarray,
) -> np.ndarray:
    """The part's height at each run end (``ends``; the run's other end ``others``, outward ``step``): the
    highest of the end pixel, the one inward of it and the run's surface within ``contact_band_m`` of the
    end's point along the closing direction (``closing``: unit horizontal vectors, one per run) — a side
    face seen at a slant (a box's near side from an oblique camera) spans many pixels of the run, and all
    of it is the one face the jaw closes on. Along the closing direction only: the finger is a plate across
    it, so a run that crosses the face at a slant, moving along the face as it climbs, stays on that face."""
    w = delta.shape[1]
    inward = np.arange(max(2, int(math.ceil(config.finger_depth_m * scale.ppm))))
    cols = ends[:, None] - step * inward[None, :]
    in_run = (cols - others[:, None]) * step >= 0
    cols = np.clip(cols, 0, w - 1)
    offset = points[rows[:, None], cols] - points[rows, ends][:, None, :]
    with np.errstate(invalid="ignore"):
        near = np.abs(np.einsum("klc,kc->kl", offset, closing)) <= np.float32(config.contact_band_m)
    near[:, :2] = True
    values = np.where(in_run & near, delta[rows[:, None], cols], np.float32(np.nan))
    values[:, 0] = delta[rows, ends]
    return np.fmax.reduce(values, axis=1)


def _tip(edge: np.ndarray, config: GripperConfig) -> np.ndarray:
    """Height a finger tip goes down to beside an edge: the pinch depth below it (half a low part's height)."""
    return edge - np.minimum(np.float32(config.min_pinch_depth_m), 0.5 * edge)


def _jaws_clear(
    delta: np.ndarray,
    inside: np.ndarray,
    rows: np.ndarray,
    ends: np.ndarray,
    edge: np.ndarray,
    step: int,
    scale: _Scale,
    config: GripperConfig,
) -> np.ndarray:
    """Whether the jaw beside each run end (``rows``, ``ends``; outward by ``step`` = -1 or +1) reaches down.

    Walking outward over the finger thickness, the surface may first fall (the part's own side
    face, seen obliquely) but must drop to the finger tip's height, and nothing may rise above
    the tip after that or above the part's ``edge`` before it; the whole footprint must lie in
    the image.
    """
    w = delta.shape[1]
    cols = ends[:, None] + step * np.arange(1, scale.jaw_px + 1)[None, :]
    in_row = (cols >= 0) & (cols < w)
    cols = np.clip(cols, 0, w - 1)
    values = delta[rows[:, None], cols]
    tip = _tip(edge, config)[:, None]
    high = (edge + np.float32(config.jaw_tolerance_m))[:, None]
    dipped = np.logical_or.accumulate(values <= tip, axis=1)
    before = np.zeros_like(dipped)
    before[:, 1:] = dipped[:, :-1]
    blocked = ((before & (values > tip)) | (values > high)).any(axis=1)
    return (in_row & inside[rows[:, None], cols]).all(axis=1) & dipped[:, -1] & ~blocked


def _grasps_along_rows(
    part: np.ndarray,
    pinchable: np.ndarray,
    delta: np.ndarray,
    points: np.ndarray,
    inside: np.ndarray,
    outline: np.ndarray,
    normal: np.ndarray,
    scale: _Scale,
    config: GripperConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """In a rotated frame: feasible centre pixels, and at the pinchable pixels their run's first and last
    column and the part width (m).

    The run through a pinchable pixel must be between the minimum part width and the usable
    opening wide (horizontally, in 3D), face the jaws at both ends (the outline's normal within
    the friction cone of the closing direction), leave both jaws clear, and rise no higher than
    the finger length above the finger tips (else the palm hits it); enough of the pad's width
    (the neighbouring rows) must find the same. ``outline``: the part's :func:`_outline_gradient`.
    """
    h, w = part.shape
    run_rows, run_first, run_last = _row_runs(part)
    pixel_rows, pixel_cols = np.nonzero(pinchable & part)
    # everything below depends on the run alone: tested once per run, then given to its pixels
    pixel_runs = np.searchsorted(run_rows * (w + 1) + run_first, pixel_rows * (w + 1) + pixel_cols, side="right") - 1
    runs, back = np.unique(pixel_runs, return_inverse=True)
    rows, first, last = run_rows[runs], run_first[runs], run_last[runs]
    span = points[rows, last] - points[rows, first]
    n = normal.astype(np.float32)
    span -= np.einsum("ij,j->i", span, n)[:, None] * n[None, :]
    width = np.sqrt(np.einsum("ij,ij->i", span, span)) + np.float32(1.0 / scale.ppm)
    width = np.where(np.isnan(width), (last - first + 1) / np.float32(scale.ppm), width)
    usable = config.max_opening_m - config.opening_margin_m
    cone = np.float32(math.cos(math.radians(config.friction_cone_deg)))

    def facing(at: np.ndarray) -> np.ndarray:
        x, y = outline[rows, at, 0], outline[rows, at, 1]
        return np.abs(x) >= cone * np.sqrt(x * x + y * y) + 1e-6

    ok = (width <= usable) & (width >= config.min_part_width_m) & facing(first) & facing(last)
    rows, first, last = rows[ok], first[ok], last[ok]  # the costlier tests only where the cheap ones pass
    closing = span[ok] / np.maximum(np.sqrt(np.einsum("ij,ij->i", span[ok], span[ok])), np.float32(1e-9))[:, None]
    edge_first = _edge(delta, points, rows, first, last, -1, scale, config, closing)
    edge_last = _edge(delta, points, rows, last, first, 1, scale, config, closing)
    top = _run_maxima(delta, rows, first, last)
    good = top <= np.fmin(_tip(edge_first, config), _tip(edge_last, config)) + np.float32(config.finger_depth_m)
    good[good] = _jaws_clear(delta, inside, rows[good], first[good], edge_first[good], -1, scale, config)
    good[good] = _jaws_clear(delta, inside, rows[good], last[good], edge_last[good], 1, scale, config)
    ok[ok] = good
    feasible = np.zeros((h, w), bool)
    feasible[pixel_rows[ok[back]], pixel_cols[ok[back]]] = True
    if scale.pad_px > 1:  # enough of the finger pad's width (the rows around) must find the pinch too
        share = cv2.boxFilter(
            feasible.astype(np.float32), -1, (1, scale.pad_px), normalize=True, borderType=cv2.BORDER_CONSTANT
        )
        feasible &= share >= np.float32(config.min_contact_share)
    start, end, widths = np.zeros((h, w), np.int64), np.zeros((h, w), np.int64), np.zeros((h, w), np.float32)
    start[pixel_rows, pixel_cols], end[pixel_rows, pixel_cols] = run_first[pixel_runs], run_last[pixel_runs]
    widths[pixel_rows, pixel_cols] = width[back]
    return feasible, start, end, widths


def _outline_gradient(part: np.ndarray) -> np.ndarray:
    """HxWx2 float32: the gradient (Sobel, along and across rows) of the part's 3 x 3 blur, normal to its outline."""
    smooth = cv2.blur(part.astype(np.float32), (3, 3))
    return np.dstack([cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)])


def _part_grasps(
    object_id: int,
    part: np.ndarray,
    pinchable: np.ndarray,
    delta: np.ndarray,
    points: np.ndarray,
    origin: tuple[int, int],
    normal: np.ndarray,
    image_ppm: float,
    config: GripperConfig,
) -> tuple[np.ndarray, list[GraspRectangle]]:
    """A_rect of one part (ROI-sized) and its rectangles at every closing direction.

    The part turned to every direction is stacked into one image, each turn below the last with ``pad_px``
    empty rows between them, so that the tests along rows run once per part: a run never leaves its row, and
    the filters over the pad's width (across rows) reach less far than the gap.
    """
    scale = _Scale.of(image_ppm, config)
    h, w = part.shape
    rect = np.zeros(part.shape, bool)
    rectangles: list[GraspRectangle] = []
    layers = np.dstack([part, pinchable, np.ones(part.shape, bool)]).astype(np.uint8) * np.uint8(255)  # warped together
    heights_points = np.dstack([delta, points]).astype(np.float32)
    turns = []  # (angle, A, masks, geometry) of the directions with pinchable pixels
    for i in range(config.angles):
        angle = math.pi * i / config.angles
        A, size = _rotation(part.shape, angle, scale.zoom)
        masks = _warp(layers, A, size, linear=True) > 127  # a majority vote: shrinking keeps thin parts, drops specks
        if masks[..., 1].any():
            turns.append((angle, A, masks, _warp(heights_points, A, size, math.nan)))
    if not turns:
        return rect, rectangles
    tops = np.cumsum([0] + [m.shape[0] + scale.pad_px for _, _, m, _ in turns]).tolist()
    stacked_w = max(m.shape[1] for _, _, m, _ in turns)
    masks = np.zeros((tops[-1], stacked_w, 3), bool)
    geometry = np.full((tops[-1], stacked_w, 4), np.nan, np.float32)
    outline = np.zeros((tops[-1], stacked_w, 2), np.float32)
    for top, (_, _, m, g) in zip(tops, turns):
        masks[top : top + m.shape[0], : m.shape[1]] = m
        geometry[top : top + m.shape[0], : m.shape[1]] = g
        outline[top : top + m.shape[0], : m.shape[1]] = _outline_gradient(m[..., 0])
    part_r = masks[..., 0]
    feasible_all, start_all, end_all, width_all = _grasps_along_rows(
        part_r, masks[..., 1], geometry[..., 0], geometry[..., 1:], masks[..., 2], outline, normal, scale, config
    )
    band_all = _runs_through(start_all, end_all, feasible_all)  # the spans between the jaws, over the pad's width
    band_all = (cv2.dilate(band_all.astype(np.uint8), np.ones((scale.pad_px, 1), np.uint8)) > 0) & part_r
    for top, (angle, A, m, _) in zip(tops, turns):
        turn = (slice(top, top + m.shape[0]), slice(0, m.shape[1]))
        feasible, start, end, width = feasible_all[turn], start_all[turn], end_all[turn], width_all[turn]
        if not feasible.any():
            continue
        inverse = cv2.invertAffineTransform(A)
        rect |= _warp(band_all[turn].astype(np.uint8), inverse, (w, h)) > 0
        rows, cols = np.nonzero(feasible)
        cell_rows, cell_cols = rows // scale.spacing_px, (start[rows, cols] + end[rows, cols]) // 2 // scale.spacing_px
        cells = cell_rows * (int(cell_cols.max()) + 1) + cell_cols  # row-major
        _, first = np.unique(cells, return_index=True)  # one rectangle per grid cell of jaw midpoints
        for row, col in zip(rows[first], cols[first]):
            u, v = inverse @ np.array([(start[row, col] + end[row, col]) / 2.0, float(row), 1.0])
            part_width = float(width[row, col])
            rectangles.append(
                GraspRectangle(
                    object_id,
                    (float(u + origin[1]), float(v + origin[0])),
                    angle,
                    config.max_opening_m * image_ppm,
                    config.finger_width_m * image_ppm,
                    part_width,
                    float(1.0 - part_width / config.max_opening_m),
                )
            )
    return rect & part, rectangles


def _spaced(rectangles: list[GraspRectangle], spacing_px: float, limit: int) -> list[GraspRectangle]:
    """Best-scoring rectangles, centres at least ``spacing_px`` apart per closing direction, at most ``limit``."""
    kept: list[GraspRectangle] = []
    for r in sorted(rectangles, key=lambda r: (-r.score, r.angle_rad, r.center_uv)):
        if all(k.angle_rad != r.angle_rad or math.dist(r.center_uv, k.center_uv) >= spacing_px for k in kept):
            kept.append(r)
            if len(kept) == limit:
                break
    return kept


def advanced_graspability(
    cloud: PointCloud, plane: PlaneFit, objects: ObjectMasks, morph: MorphGraspability, fx: float, config: GripperConfig
) -> AdvancedGraspability:
    """Stage 9: the rectangle mask A_rect and the kept grasp rectangles."""
    rect_mask = np.zeros(cloud.kept.shape, bool)
    by_object: dict[int, list[GraspRectangle]] = {}
    spacing: dict[int, float] = {}
    if plane.plane is None:
        return AdvancedGraspability(rect_mask, ())
    for j, object_id, box, ppm in _part_views(cloud, objects, fx, config.finger_thickness_m + config.hole_fill_m):
        part = objects.parts[j][box]
        pinchable = (cv2.dilate(part.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0) & morph.mask[box]
        if not pinchable.any():
            continue
        surface = _surface(part, cloud.depth_m[box], ppm, config)
        points, delta = _smoothed(cloud, plane, surface, box, ppm, config)
        delta = _median_around(delta, surface, int(math.ceil(config.finger_thickness_m * ppm)) + 2)
        origin = (box[0].start, box[1].start)
        rect, rectangles = _part_grasps(
            object_id, surface, pinchable, delta, points, origin, plane.plane.normal, ppm, config
        )
        raised = surface & morph.raised[box]
        if raised.any():  # a raised feature is pinched on its own, the jaws going down beside it onto the part
            top, more = _part_grasps(object_id, raised, raised, delta, points, origin, plane.plane.normal, ppm, config)
            rect |= top
            rectangles += more
        rect_mask[box] |= rect
        by_object.setdefault(object_id, []).extend(rectangles)
        spacing[object_id] = max(spacing.get(object_id, 0.0), config.rectangle_spacing_m * ppm)
    kept = [r for k in sorted(by_object) for r in _spaced(by_object[k], spacing[k], config.max_rectangles_per_object)]
    return AdvancedGraspability(rect_mask, tuple(kept))


class MorphologicalStage:
    """Stage 8: morphological graspability."""

    name = "morphological graspability"

    def __init__(self, config: GripperConfig) -> None:
        self.config = config

    def run(self, state: PipelineState) -> PipelineState:
        cloud, objects = need(state.cloud, "the point cloud"), need(state.objects, "the object masks")
        checks = need(state.gripper, "the gripper checks")
        plane = need(state.plane, "the plane fit")
        morph = morphological_graspability(cloud, plane, objects, checks, state.input.intrinsics.fx, self.config)
        return replace(state, morphological=morph)


class AdvancedGraspabilityStage:
    """Stage 9: advanced graspability (oriented grasp rectangles)."""

    name = "advanced graspability"

    def __init__(self, config: GripperConfig) -> None:
        self.config = config

    def run(self, state: PipelineState) -> PipelineState:
        cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
        objects, morph = need(state.objects, "the object masks"), need(state.morphological, "the morphological mask")
        advanced = advanced_graspability(cloud, plane, objects, morph, state.input.intrinsics.fx, self.config)
        return replace(state, advanced=advanced)
