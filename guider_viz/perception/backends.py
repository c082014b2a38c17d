"""Pluggable backends of the two learned stages: saliency (U²-Net in the paper) and
instance segmentation (FastSAM in the paper).

Every backend sees the same :class:`ImageEvidence` and is chosen by name in the
config. ``default`` backends are weight-free and always available; neural ones
load their weights from a file the user names and raise
:class:`BackendUnavailable` saying exactly what is missing (the extra, the file).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from guider_viz.errors import ConfigError


class BackendUnavailable(ConfigError):
    """A backend was asked for whose package extra or weights file is missing."""


@dataclass(frozen=True)
class ImageEvidence:
    """What a 2D backend may look at: the RGB-D frame and the plane geometry of stages 1-2."""

    rgb: np.ndarray = field(repr=False)  # HxWx3 uint8
    depth_m: np.ndarray = field(repr=False)  # HxW float32, 0 = no data (already truncated to the workspace)
    plane_distance_m: np.ndarray = field(
        repr=False
    )  # HxW float32 signed distance to the support plane, NaN without depth
    clearance_mask: np.ndarray = field(repr=False)  # HxW bool, M_pi: at least tau above the plane


@dataclass(frozen=True)
class InstanceMasks:
    """Instance masks of one image: ``masks[k]`` (HxW bool) with confidence ``scores[k]``."""

    masks: np.ndarray = field(repr=False)  # (K, H, W) bool
    scores: np.ndarray = field(repr=False)  # (K,) float32

    def __len__(self) -> int:
        return len(self.scores)


class SaliencyBackend(Protocol):
    """Stage 4: a saliency map in [0, 1] (HxW float32)."""

    name: str

    def saliency(self, evidence: ImageEvidence) -> np.ndarray: ...


class SegmentationBackend(Protocol):
    """Stage 5 (before filtering): instance masks of the image."""

    name: str

    def segment(self, evidence: ImageEvidence) -> InstanceMasks: ...


@dataclass(frozen=True)
class BackendConfig:
    """Which backend runs a stage, and its weights file (neural backends only)."""

    backend: str = "default"  # a key of SALIENCY_BACKENDS / SEGMENTATION_BACKENDS
    weights: Path | None = None  # U²-Net state dict (.pth) or FastSAM ONNX export (.onnx)
    device: str = "cpu"  # torch device for U²-Net ("cpu", "cuda"); onnxruntime picks its providers


#: Backend name -> "module:class"; the class is constructed with a BackendConfig.
SALIENCY_BACKENDS = {
    "default": "guider_viz.perception.saliency:ColorGeometrySaliency",
    "u2net": "guider_viz.perception.neural.u2net:U2NetSaliency",
    "u2netp": "guider_viz.perception.neural.u2net:U2NetPSaliency",
}
SEGMENTATION_BACKENDS = {
    "default": "guider_viz.perception.segmentation:RegionGrowingSegmentation",
    "fastsam": "guider_viz.perception.neural.fastsam:FastSAMSegmentation",
}


def _construct(table: dict[str, str], stage: str, config: BackendConfig):
    target = table.get(config.backend)
    if target is None:
        raise ConfigError(f"unknown {stage} backend {config.backend!r}; choose one of {', '.join(table)}")
    module_name, _, class_name = target.partition(":")
    return getattr(importlib.import_module(module_name), class_name)(config)


def make_saliency_backend(config: BackendConfig) -> SaliencyBackend:
    """The saliency backend named in ``config`` (BackendUnavailable if it cannot run here)."""
    return _construct(SALIENCY_BACKENDS, "saliency", config)


def make_segmentation_backend(config: BackendConfig) -> SegmentationBackend:
    """The segmentation backend named in ``config`` (BackendUnavailable if it cannot run here)."""
    return _construct(SEGMENTATION_BACKENDS, "segmentation", config)
