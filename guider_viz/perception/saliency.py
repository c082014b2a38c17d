"""Stage 4: the saliency map S and S' = S * M; the default weight-free backend.

Why this default. U²-Net learned "what stands out as an object"; without its weights we
combine the two cues that carry the same information in a tabletop RGB-D frame, both
cheap and without training: (1) *colour*: the spectral residual of the CIELAB channels
(Hou & Zhang 2007; the log-amplitude spectrum minus its local average keeps what is
unexpected in an image) averaged with the colour contrast to the support surface's median
colour (frequency-tuned global contrast, Achanta et al. 2009, with the table as the
reference rather than the image mean); (2) *geometry*: the height above the support
plane (objects stand up from it) and depth discontinuities (object outlines). Colour
alone fails on objects coloured like the table and on textured tables; geometry alone
fails on thin flat objects; together they hold on the sample scenes and on real frames.
The colour and outline cues run on a ~160 px wide copy (saliency is smooth) and are resized
back; the height cue is exact per pixel, so object outlines stay sharp.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from guider_viz.errors import GuiderVizError
from guider_viz.perception.backends import BackendConfig, ImageEvidence, SaliencyBackend
from guider_viz.perception.products import PipelineState, SaliencyMaps, make_evidence, need


@dataclass(frozen=True)
class ColorGeometryParams:
    """Fixed parameters of the default saliency (the counterpart of a network's weights)."""

    work_width: int = 160  # width of the working copy, pixels
    colour_weight: float = 0.35  # weight of the colour cue
    height_weight: float = 0.45  # weight of the height above the plane
    edge_weight: float = 0.2  # weight of the depth discontinuities
    height_scale_m: float = 0.03  # height cue = 1 - exp(-delta / height_scale_m)
    edge_relative_jump: float = 0.02  # a depth step of this share of the depth is an outline
    blur_sigma_px: float = 2.0  # smoothing of the spectral residual, working-copy pixels
    surface_band_m: float = 0.01  # pixels this close to the plane give the support surface's reference colour


def _normalise(values: np.ndarray, percentile: float = 99.0) -> np.ndarray:
    top = float(np.percentile(values, percentile))
    return np.clip(values / top, 0.0, 1.0) if top > 1e-12 else np.zeros_like(values)


def spectral_residual(channel: np.ndarray, blur_sigma_px: float) -> np.ndarray:
    """Hou & Zhang's spectral residual saliency of one float32 image channel, in [0, 1]."""
    spectrum = np.fft.fft2(channel)
    log_amplitude = np.log(np.abs(spectrum) + 1e-9).astype(np.float32)
    residual = log_amplitude - cv2.blur(log_amplitude, (3, 3), borderType=cv2.BORDER_REPLICATE)
    saliency = np.abs(np.fft.ifft2(np.exp(residual) * np.exp(1j * np.angle(spectrum)))) ** 2
    return _normalise(cv2.GaussianBlur(saliency.astype(np.float32), (0, 0), blur_sigma_px))


class ColorGeometrySaliency:
    """Default saliency: spectral-residual colour and support-surface contrast, plus height and outlines."""

    name = "default"

    def __init__(self, config: BackendConfig, params: ColorGeometryParams = ColorGeometryParams()) -> None:
        self.config = config
        self.params = params

    def saliency(self, evidence: ImageEvidence) -> np.ndarray:
        p = self.params
        h, w = evidence.depth_m.shape
        size = (min(w, p.work_width), max(1, round(h * min(w, p.work_width) / w)))
        small = cv2.resize(evidence.rgb, size, interpolation=cv2.INTER_AREA)
        lab = cv2.cvtColor(small.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)
        colour = sum(spectral_residual(np.ascontiguousarray(lab[..., c]), p.blur_sigma_px) for c in range(3)) / 3.0
        with np.errstate(invalid="ignore"):
            on_surface = np.abs(evidence.plane_distance_m) < np.float32(p.surface_band_m)  # NaN (no depth): not
        surface = (
            cv2.resize((on_surface & ~evidence.clearance_mask).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
            > 0
        )
        delta = np.nan_to_num(evidence.plane_distance_m, nan=0.0)
        if np.count_nonzero(surface) >= 16:
            reference = np.median(lab[surface], axis=0)
            colour = 0.5 * colour + 0.5 * _normalise(np.linalg.norm(lab - reference, axis=2))
        edges = self._outlines(cv2.resize(evidence.depth_m, size, interpolation=cv2.INTER_NEAREST))
        coarse = (p.colour_weight * colour + p.edge_weight * edges).astype(np.float32)
        total = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
        total += np.float32(p.height_weight) * (1.0 - np.exp(-np.maximum(delta, 0.0) / np.float32(p.height_scale_m)))
        return np.clip(total / max(float(total.max()), 1e-6), 0.0, 1.0)

    def _outlines(self, depth: np.ndarray) -> np.ndarray:
        """Depth discontinuities (steps above edge_relative_jump of the depth), slightly spread, in [0, 1]."""
        valid = depth > 0
        filled = np.where(valid, depth, np.float32(depth[valid].max() if valid.any() else 0.0))
        step = (
            np.maximum(
                np.abs(cv2.Sobel(filled, cv2.CV_32F, 1, 0, ksize=3)),
                np.abs(cv2.Sobel(filled, cv2.CV_32F, 0, 1, ksize=3)),
            )
            / 4.0
        )
        edges = (step > self.params.edge_relative_jump * np.maximum(filled, 1e-3)).astype(np.float32)
        return np.clip(cv2.GaussianBlur(edges, (0, 0), 1.0) * 2.0, 0.0, 1.0)


class SaliencyStage:
    """Stage 4: S from the configured backend, then S' = S * M."""

    name = "U2-Net saliency detection"

    def __init__(self, backend: SaliencyBackend) -> None:
        self.backend = backend

    def run(self, state: PipelineState) -> PipelineState:
        cloud, plane = need(state.cloud, "the point cloud"), need(state.plane, "the plane fit")
        s = np.asarray(self.backend.saliency(make_evidence(state.input, cloud, plane)), dtype=np.float32)
        if s.shape != cloud.kept.shape:
            raise GuiderVizError(
                f"saliency backend {self.backend.name!r} returned shape {s.shape}, expected {cloud.kept.shape}"
            )
        s = np.clip(np.nan_to_num(s, nan=0.0), 0.0, 1.0)
        return replace(state, saliency=SaliencyMaps(s, s * plane.clearance_mask, self.backend.name))
