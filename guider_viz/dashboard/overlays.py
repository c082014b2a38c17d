"""2D products of F_static drawn over the trigger frame's colour image (for the GUI panel and the cloud)."""

from __future__ import annotations

from enum import Enum

import cv2
import numpy as np

from guider_viz.replay import PerceptionMaps


class Overlay(str, Enum):
    """Which product to draw over the image."""

    NONE = "none"
    ROBOT = "robot self-filter"
    SALIENCY = "saliency S'"
    INSTANCES = "instance masks F'"
    CLEARANCE = "plane clearance M"
    FUSED = "fused map P"
    GRASP = "grasp mask G + rectangles"
    CANDIDATES = "candidate regions"


def _palette(n: int) -> np.ndarray:
    hues = (np.arange(max(n, 1)) * 47) % 180
    hsv = np.stack([hues, np.full_like(hues, 200), np.full_like(hues, 255)], axis=1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def overlay_colors(rgb: np.ndarray, maps: PerceptionMaps, overlay: Overlay) -> np.ndarray:
    """Per-pixel colours (HxWx3 uint8): ``rgb`` blended with the chosen product."""
    if overlay is Overlay.NONE:
        return rgb
    if overlay in (Overlay.SALIENCY, Overlay.FUSED):
        heat = cv2.applyColorMap(maps.saliency if overlay is Overlay.SALIENCY else maps.fused, cv2.COLORMAP_INFERNO)
        return cv2.addWeighted(rgb, 0.35, cv2.cvtColor(heat, cv2.COLOR_BGR2RGB), 0.65, 0)
    out = (rgb * 0.45).astype(np.uint8)
    if overlay is Overlay.CLEARANCE:
        out[maps.clearance] = (0.5 * rgb[maps.clearance] + [0, 127, 0]).astype(np.uint8)
        return out
    if overlay is Overlay.ROBOT:  # magenta, as in perceive's robot overlay
        out[maps.robot] = (0.35 * rgb[maps.robot] + [166, 0, 130]).astype(np.uint8)
        return out
    labels = {Overlay.INSTANCES: maps.instances, Overlay.CANDIDATES: maps.regions}.get(overlay)
    if labels is not None:
        ids = labels.astype(np.int64)
        colors = _palette(int(ids.max()) + 1)
        hit = ids > 0
        out[hit] = (0.4 * rgb[hit] + 0.6 * colors[ids[hit]]).astype(np.uint8)
        return out
    out[maps.grasp] = (0.4 * rgb[maps.grasp] + [0, 150, 230]).clip(0, 255).astype(np.uint8)
    polygons = np.round(maps.rectangles).astype(np.int32)  # (R, 4, 2)
    cv2.polylines(out, list(polygons), True, (255, 200, 0), 1, cv2.LINE_AA)
    return out


def candidate_colors(count: int) -> np.ndarray:
    """A distinct RGB colour per candidate index (count x 3 uint8)."""
    return _palette(count)
