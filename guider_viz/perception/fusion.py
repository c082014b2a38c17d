"""Stages 6 and 10: the fused map P = Psi(S', F', clusters) and its refinement by graspability.

Psi is a weighted mean of the cleared saliency S', the filtered instance masks F' (each
pixel of an object counts with the object's score) and the 3D cluster support, hard-gated
by the clearance mask M again. Refinement: in Grasping Mode P_grasp = P * G with
G = closing(A_rect) (a disc of the finger-pad width at the objects' depth); in Object Mode each
object keeps P where some grasp fits it and is scaled by ``ungraspable_weight`` otherwise.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from guider_viz.perception.config import FusionConfig, GripperConfig, PerceptionMode
from guider_viz.perception.products import (
    AdvancedGraspability,
    FusedMap,
    ObjectMasks,
    PipelineState,
    PointCloud,
    RefinedMap,
    SaliencyMaps,
    need,
)


def fuse(
    saliency: SaliencyMaps,
    objects: ObjectMasks,
    clusters_labels: np.ndarray,
    clearance: np.ndarray,
    config: FusionConfig,
) -> FusedMap:
    """P = M * (w_s S' + w_f F' + w_c [on a cluster]) / (w_s + w_f + w_c)."""
    scores = np.concatenate([[0.0], objects.object_scores]).astype(np.float32)
    mask_term = scores[objects.labels]
    cluster_term = (clusters_labels > 0).astype(np.float32)
    total = (
        config.saliency_weight * saliency.cleared
        + config.mask_weight * mask_term
        + config.cluster_weight * cluster_term
    )
    total /= config.saliency_weight + config.mask_weight + config.cluster_weight
    return FusedMap(np.clip(total * clearance, 0.0, 1.0).astype(np.float32))


class FusionStage:
    """Stage 6: saliency probability fusion."""

    name = "saliency probability fusion"

    def __init__(self, config: FusionConfig) -> None:
        self.config = config

    def run(self, state: PipelineState) -> PipelineState:
        plane, clusters = need(state.plane, "the plane fit"), need(state.clusters, "the clusters")
        saliency, objects = need(state.saliency, "the saliency maps"), need(state.objects, "the object masks")
        return replace(state, fused=fuse(saliency, objects, clusters.labels, plane.clearance_mask, self.config))


def _closing_px(cloud: PointCloud, objects: ObjectMasks, fx: float, size_m: float) -> int:
    """Odd closing-disc diameter in pixels: ``size_m`` at the median depth of the objects."""
    depth = cloud.depth_m[(objects.labels > 0) & cloud.kept]
    z = float(np.median(depth)) if len(depth) else 1.0
    return max(3, int(round(size_m * fx / z)) | 1)


def refine(
    fused: FusedMap,
    objects: ObjectMasks,
    advanced: AdvancedGraspability,
    cloud: PointCloud,
    fx: float,
    mode: PerceptionMode,
    fusion: FusionConfig,
    gripper: GripperConfig,
) -> RefinedMap:
    """G = closing(A_rect); P_grasp = P * G (Grasping Mode) or P weighted by graspability (Object Mode)."""
    size = _closing_px(cloud, objects, fx, gripper.finger_width_m)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    grasp = cv2.morphologyEx(advanced.rect_mask.astype(np.uint8), cv2.MORPH_CLOSE, kernel) > 0
    on_objects = np.where(objects.labels > 0, fused.probability, np.float32(0))
    if mode is PerceptionMode.GRASP:
        return RefinedMap(grasp, on_objects * grasp)
    graspable = np.zeros(objects.count + 1, bool)
    graspable[[r.object_id for r in advanced.rectangles]] = True
    weight = np.where(graspable, np.float32(1.0), np.float32(fusion.ungraspable_weight))
    weight[0] = 0.0
    return RefinedMap(grasp, on_objects * weight[objects.labels])


class RefinedCombinationStage:
    """Stage 10: refined saliency combination."""

    name = "refined saliency combination"

    def __init__(self, fusion: FusionConfig, gripper: GripperConfig) -> None:
        self.fusion = fusion
        self.gripper = gripper

    def run(self, state: PipelineState) -> PipelineState:
        fused, objects = need(state.fused, "the fused map"), need(state.objects, "the object masks")
        advanced, cloud = need(state.advanced, "the grasp rectangles"), need(state.cloud, "the point cloud")
        refined = refine(
            fused, objects, advanced, cloud, state.input.intrinsics.fx, state.mode, self.fusion, self.gripper
        )
        return replace(state, refined=refined)
