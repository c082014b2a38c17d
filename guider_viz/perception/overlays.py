"""Pictures of a PerceptionResult: each product drawn over the colour frame (RGB uint8 images).

Pure drawing: nothing here computes perception, and nothing writes files (the CLI does).
"""

from __future__ import annotations

import cv2
import numpy as np

from guider_viz.perception.config import PerceptionMode
from guider_viz.perception.products import PerceptionResult

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _palette(n: int) -> np.ndarray:
    """``n + 1`` distinct RGB colours (index 0 black), the same for the same ``n``."""
    if n == 0:
        return np.zeros((1, 3), np.uint8)
    hues = (np.arange(n) * 0.618034 % 1.0 * 180).astype(np.uint8)
    hsv = np.stack([hues, np.full(n, 200, np.uint8), np.full(n, 255, np.uint8)], axis=1)[None]
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]
    return np.vstack([[0, 0, 0], rgb]).astype(np.uint8)


def _dimmed(result: PerceptionResult, keep: float = 0.45) -> np.ndarray:
    return (result.input.rgb.astype(np.float32) * keep).astype(np.uint8)


def _heat(values: np.ndarray, base: np.ndarray) -> np.ndarray:
    """``values`` in [0, 1] as a colour map blended over ``base``, strongest where values are high."""
    heat = cv2.applyColorMap((np.clip(values, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1]
    alpha = np.clip(values, 0, 1)[..., None] * 0.85
    return (base * (1 - alpha) + heat * alpha).astype(np.uint8)


def _labelled(labels: np.ndarray, base: np.ndarray, alpha: float = 0.6) -> np.ndarray:
    colours = _palette(int(labels.max()))
    out = base.copy()
    on = labels > 0
    out[on] = (base[on] * (1 - alpha) + colours[labels[on]] * alpha).astype(np.uint8)
    return out


def _text(image: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45) -> None:
    cv2.putText(image, text, org, _FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, org, _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    _text(image, text, (8, 20), 0.55)
    return image


def saliency_overlay(result: PerceptionResult) -> np.ndarray:
    """S (left) and S' = S * M (right)."""
    base = _dimmed(result)
    left = _caption(_heat(result.saliency.saliency, base), f"S ({result.saliency.backend})")
    right = _caption(_heat(result.saliency.cleared, base), "S' = S * M")
    return np.hstack([left, right])


def plane_overlay(result: PerceptionResult) -> np.ndarray:
    """Support-plane inliers in green, the clearance mask M in orange, pixels without kept depth darkened."""
    out = result.input.rgb.copy()
    fit = result.plane
    out[~result.cloud.kept] = (out[~result.cloud.kept] * 0.25).astype(np.uint8)
    out[fit.inliers] = (out[fit.inliers] * 0.5 + np.array([0, 200, 0]) * 0.5).astype(np.uint8)
    out[fit.clearance_mask] = (out[fit.clearance_mask] * 0.4 + np.array([255, 140, 0]) * 0.6).astype(np.uint8)
    if fit.plane is None:
        return _caption(out, "no support plane")
    n = fit.plane.normal
    more = f" + {len(fit.supports) - 1} more supports" if len(fit.supports) > 1 else ""
    return _caption(
        out,
        f"plane n=({n[0]:+.2f},{n[1]:+.2f},{n[2]:+.2f}) d={fit.plane.offset_m:.3f} m "
        f"inliers {fit.plane.inlier_share:.0%}{more}, tau={fit.clearance_m:g} m",
    )


def masks_overlay(result: PerceptionResult) -> np.ndarray:
    """Raw instance masks F (left) and the kept parts F' coloured by object (right)."""
    base = _dimmed(result, 0.6)
    raw = np.zeros(result.cloud.kept.shape, np.int32)
    for k, m in enumerate(result.objects.raw.masks, start=1):
        raw[m] = k
    left = _caption(_labelled(raw, base), f"F: {len(result.objects.raw)} masks")
    right = _labelled(result.objects.labels, base)
    for object_id in result.objects.object_ids:
        v, u = np.nonzero(result.objects.labels == object_id)
        if len(u):
            _text(right, str(object_id), (int(u.mean()), int(v.mean())))
    return np.hstack(
        [left, _caption(right, f"F' = F * M: {len(result.objects.parts)} parts, {result.objects.count} objects")]
    )


def clusters_overlay(result: PerceptionResult) -> np.ndarray:
    """HDBSCAN clusters on the pixels."""
    return _caption(
        _labelled(result.clusters.labels, _dimmed(result, 0.6)),
        f"{result.clusters.count} clusters (voxel {result.clusters.voxel_m * 1000:.0f} mm)",
    )


def fused_overlay(result: PerceptionResult) -> np.ndarray:
    """The fused map P (left) and the refined map the candidates come from (right)."""
    base = _dimmed(result)
    refined = result.refined.probability
    peak = float(refined.max()) or 1.0
    left = _caption(_heat(result.fused.probability, base), "P")
    right = _caption(
        _heat(refined / peak, base), "P * G" if result.mode is PerceptionMode.GRASP else "P by graspability"
    )
    return np.hstack([left, right])


def grasp_overlay(result: PerceptionResult) -> np.ndarray:
    """Morphological graspability (blue), G = closing(A_rect) (green) and the grasp rectangles."""
    out = _dimmed(result, 0.6)
    morph, grasp = result.morphological.mask, result.refined.grasp_mask
    out[morph] = (out[morph] * 0.5 + np.array([40, 90, 255]) * 0.5).astype(np.uint8)
    out[grasp] = (out[grasp] * 0.4 + np.array([40, 230, 60]) * 0.6).astype(np.uint8)
    for r in result.advanced.rectangles:
        corners = np.round(r.corners_uv()).astype(np.int32)
        cv2.polylines(out, [corners], True, (255, 255, 0), 1, cv2.LINE_AA)
    return _caption(out, f"G = closing(A_rect), {len(result.advanced.rectangles)} rectangles")


def candidates_overlay(result: PerceptionResult) -> np.ndarray:
    """Candidate regions with their id, object and probability."""
    out = _labelled(result.candidate_set.region_labels, _dimmed(result, 0.7), 0.65)
    for c in result.candidates:
        v, u = np.nonzero(result.candidate_set.region_labels == c.candidate_id)
        _text(out, f"{c.candidate_id}:{c.probability:.2f}", (int(u.mean()) - 12, int(v.mean())))
    title = (
        f"{result.mode.value} mode: {len(result.candidates)} candidates"
        if result.candidates
        else f"no candidates: {result.reason}"
    )
    return _caption(out, title)


def robot_overlay(result: PerceptionResult) -> np.ndarray:
    """The robot self-filter: pixels removed as the robot in magenta, outside the workspace darkened."""
    out = result.input.rgb.copy()
    cloud = result.cloud
    outside = ~cloud.kept & ~cloud.robot & (result.input.depth_m > 0)
    out[outside] = (out[outside] * 0.3).astype(np.uint8)
    out[cloud.robot] = (out[cloud.robot] * 0.35 + np.array([255, 0, 200]) * 0.65).astype(np.uint8)
    share = float(cloud.robot.mean())
    return _caption(
        out,
        f"robot: {share:.1%} of the pixels removed; kept {cloud.workspace}"
        if cloud.robot.any()
        else f"robot: none in view (or no joint state); kept {cloud.workspace}",
    )


#: Overlay name -> drawing function, in pipeline order.
OVERLAYS = {
    "robot": robot_overlay,
    "plane": plane_overlay,
    "clusters": clusters_overlay,
    "saliency": saliency_overlay,
    "masks": masks_overlay,
    "fused": fused_overlay,
    "grasp": grasp_overlay,
    "candidates": candidates_overlay,
}


def all_overlays(result: PerceptionResult, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The overlays ``names`` (default: every one) by file stem."""
    return {name: OVERLAYS[name](result) for name in (OVERLAYS if names is None else names)}
