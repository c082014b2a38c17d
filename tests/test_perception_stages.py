"""Each stage's job on scenes whose answer is known: geometry, clusters, masks, fusion, grasps, candidates."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from guider_viz.perception import GeometryConfig, PerceptionConfig, PerceptionInput, PerceptionMode, Pipeline
from guider_viz.perception.config import ClusterConfig
from guider_viz.perception.geometry import cluster_off_plane, fit_support_plane, reconstruct
from guider_viz.types import CameraIntrinsics, CandidateKind

from test_perception_truth import SYNTHETIC_K, synthetic_scene

K = SYNTHETIC_K


def test_back_projection_and_workspace_truncation():
    depth = np.full((K.height, K.width), 0.5, np.float32)
    depth[0, 0], depth[10, 20], depth[5, 5] = 1.2, 0.0, np.float32(0.8)
    cloud = reconstruct(depth, K, GeometryConfig())
    u, v = 300, 200
    expected = np.array([(u - K.cx) * 0.5 / K.fx, (v - K.cy) * 0.5 / K.fy, 0.5])
    assert np.allclose(cloud.points_camera[v, u], expected, atol=1e-6)
    assert not cloud.kept[0, 0] and not cloud.kept[10, 20] and np.isnan(cloud.points_camera[0, 0]).all()
    corner = np.linalg.norm([(0 - K.cx) * 0.8 / K.fx, (0 - K.cy) * 0.8 / K.fy, 0.8])
    assert cloud.kept[5, 5] == (corner <= 1.0) and cloud.depth_m[0, 0] == 0.0
    assert cloud.count == np.count_nonzero(cloud.kept) == len(cloud.points())


def _tilted_table(angle_deg: float, distance_m: float) -> np.ndarray:
    """Depth of a plane seen by a camera pitched by ``angle_deg`` at ``distance_m`` along its normal."""
    a = math.radians(angle_deg)
    n = np.array([0.0, -math.sin(a), -math.cos(a)])  # unit normal towards the camera
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    rays = np.dstack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)])
    return (distance_m / -(rays @ n)).astype(np.float32), n


def test_the_plane_fit_recovers_a_tilted_table():
    depth, n = _tilted_table(25.0, 0.45)
    depth += np.random.default_rng(1).normal(0, 0.0008, depth.shape).astype(np.float32)
    cloud = reconstruct(depth, K, GeometryConfig())
    fit = fit_support_plane(cloud, GeometryConfig())
    assert fit.plane is not None
    assert np.degrees(np.arccos(min(1.0, fit.plane.normal @ n))) < 1.0
    assert fit.plane.offset_m == pytest.approx(0.45, abs=0.002) and fit.plane.inlier_share > 0.95
    assert np.nanmax(np.abs(fit.distance_m)) < 0.01 and not fit.clearance_mask.any()


def _desk_over_floor(tall_box_beside: bool) -> np.ndarray:
    depth = np.full((K.height, K.width), 1.0, np.float32)  # the floor, 1 m below a camera looking straight down
    depth[60:180, 40:200] = 0.6  # a desk top 0.4 m above it (25 % of the image)
    depth[100:130, 100:130] = 0.55  # a box on the desk
    if tall_box_beside:
        depth[40:70, 250:280] = 0.5  # a cabinet on the floor beside the desk, taller than the desk
    return depth + np.random.default_rng(2).normal(0, 0.0005, depth.shape).astype(np.float32)


def test_a_desk_above_a_larger_floor_is_the_support():
    cloud = reconstruct(_desk_over_floor(False), K, GeometryConfig(camera_range_m=1.5))
    fit = fit_support_plane(cloud, GeometryConfig(camera_range_m=1.5))
    assert fit.plane.offset_m == pytest.approx(0.6, abs=0.01)
    assert fit.clearance_mask[110, 110] and not fit.clearance_mask[10, 10]
    floor = fit_support_plane(cloud, GeometryConfig(camera_range_m=1.5, support_relative_share=0.9))
    assert floor.plane.offset_m == pytest.approx(1.0, abs=0.01)


def test_clearance_is_restricted_to_what_stands_over_the_support():
    cloud = reconstruct(_desk_over_floor(True), K, GeometryConfig(camera_range_m=1.5))
    over = fit_support_plane(cloud, GeometryConfig(camera_range_m=1.5))
    anywhere = fit_support_plane(cloud, GeometryConfig(camera_range_m=1.5, restrict_to_support=False))
    assert over.clearance_mask[110, 110] and anywhere.clearance_mask[110, 110]
    assert anywhere.clearance_mask[50, 260] and not over.clearance_mask[50, 260]


def test_clearance_follows_tau_and_the_noise_floor():
    inp = synthetic_scene([(0.0, 0.0, 0.05, 0.05, 0.02)])
    cloud = reconstruct(inp.depth_m, K, GeometryConfig())
    centre = (K.height // 2, K.width // 2)
    assert fit_support_plane(cloud, GeometryConfig(clearance_m=0.015)).clearance_mask[centre]
    assert not fit_support_plane(cloud, GeometryConfig(clearance_m=0.025)).clearance_mask[centre]
    noisy = GeometryConfig(clearance_m=0.01, depth_noise_m=0.01)  # 2.5 sigma = 2.5 cm > the 2 cm box
    assert not fit_support_plane(cloud, noisy).clearance_mask[centre]


def test_hdbscan_separates_objects_on_a_voxel_grid():
    inp = synthetic_scene([(-0.08, 0.0, 0.04, 0.04, 0.03), (0.06, 0.03, 0.05, 0.03, 0.05)])
    cloud = reconstruct(inp.depth_m, K, GeometryConfig())
    fit = fit_support_plane(cloud, GeometryConfig())
    clusters = cluster_off_plane(cloud, fit, ClusterConfig())
    a, b = (
        clusters.labels[K.height // 2, int(K.cx - 0.08 * K.fx / 0.37)],
        clusters.labels[int(K.cy + 0.03 * K.fy / 0.35), int(K.cx + 0.06 * K.fx / 0.35)],
    )
    assert clusters.count == 2 and {a, b} == {1, 2} and clusters.touching == ()
    assert len(clusters.voxel_centres) == len(clusters.voxel_labels) < np.count_nonzero(fit.clearance_mask)
    coarse = cluster_off_plane(cloud, fit, ClusterConfig(max_voxels=40, min_cluster_size=3, min_samples=2))
    assert coarse.voxel_m > ClusterConfig().voxel_m and len(coarse.voxel_centres) <= 40


def _run(boxes, mode=PerceptionMode.GRASP, config: PerceptionConfig | None = None):
    return Pipeline(config).run(synthetic_scene(boxes), mode)


def test_products_respect_the_clearance_mask():
    result = _run([(0.0, 0.0, 0.05, 0.05, 0.03), (-0.1, 0.05, 0.015, 0.1, 0.04)])
    m = result.plane.clearance_mask
    assert np.array_equal(result.saliency.cleared, result.saliency.saliency * m)
    assert not (result.objects.parts & ~m).any() and not (result.objects.labels[~m]).any()
    assert (result.fused.probability[~m] == 0).all() and result.fused.probability.max() <= 1.0
    assert not (result.refined.probability[~result.refined.grasp_mask] > 0).any()
    assert result.objects.count == 2 and len(result.gripper) == 2


def test_a_small_box_is_graspable_across_both_sides():
    result = _run([(0.0, 0.0, 0.05, 0.04, 0.03)])
    check = result.gripper[0]
    assert (
        check.encloses
        and check.width_m == pytest.approx(0.04, abs=0.004)
        and check.length_m == pytest.approx(0.05, abs=0.004)
    )
    widths = {round(math.degrees(r.angle_rad)) % 180: r.part_width_m for r in result.advanced.rectangles}
    assert widths[0] == pytest.approx(0.05, abs=0.005) and widths[90] == pytest.approx(0.04, abs=0.005)
    assert all(abs(((math.degrees(r.angle_rad) + 30) % 90) - 30) <= 30 for r in result.advanced.rectangles)
    assert result.advanced.rect_mask.sum() > 0.5 * result.objects.parts.sum()


def test_a_box_wider_than_the_opening_is_not():
    result = _run([(0.0, 0.0, 0.1, 0.09, 0.04)])
    assert not result.gripper[0].encloses and result.advanced.rectangles == ()
    assert not result.refined.grasp_mask.any()


def test_a_thin_bar_is_pinched_across():
    result = _run([(0.0, 0.0, 0.015, 0.12, 0.04)])
    assert result.advanced.rectangles
    for r in result.advanced.rectangles:
        assert round(math.degrees(r.angle_rad)) % 180 in (0, 22, 158)  # closing across the bar (along u)
        assert r.part_width_m == pytest.approx(0.015, abs=0.005)


def test_a_jaw_cannot_go_into_a_gap_narrower_than_the_finger():
    # box A (4 cm) with a taller box B 5 mm to its right: closing along u would put a finger in the gap
    result = _run([(0.0, 0.0, 0.04, 0.04, 0.03), (0.045, 0.0, 0.04, 0.04, 0.06)])
    edge_u = K.cx + 0.02 * K.fx / 0.37
    on_a = [r for r in result.advanced.rectangles if r.center_uv[0] < edge_u]
    assert on_a and all(round(math.degrees(r.angle_rad)) % 180 not in (0, 22, 158) for r in on_a)


def test_grasp_candidates_are_regions_of_their_objects():
    config = replace(PerceptionConfig(), candidates=replace(PerceptionConfig().candidates, max_regions_per_object=1))
    boxes = [(0.0, 0.0, 0.05, 0.05, 0.03), (-0.1, 0.05, 0.015, 0.1, 0.04), (0.1, 0.0, 0.12, 0.12, 0.05)]
    for mode, kind in (
        (PerceptionMode.GRASP, CandidateKind.GRASP_REGION),
        (PerceptionMode.OBJECT, CandidateKind.OBJECT),
    ):
        result = _run(boxes, mode, config)
        assert len(result.candidates) == (2 if mode is PerceptionMode.GRASP else 3)  # the 12 cm box has no grasp
        assert sum(c.probability for c in result.candidates) == pytest.approx(1.0)
        assert [c.candidate_id for c in result.candidates] == list(range(1, len(result.candidates) + 1))
        for c in result.candidates:
            assert c.kind is kind and (result.objects.labels[c.mask] == c.object_id).all()
            assert np.array_equal(result.candidate_set.region_labels == c.candidate_id, c.mask)
            assert len(c.points_base) == np.count_nonzero(c.mask & result.cloud.kept)
            assert np.allclose(c.approach_base, [0, 0, -1], atol=0.02)  # the table is z = 0 of this base
            assert 0.0 < c.anchor_base[2] <= 0.055 and c.grasp_width_m > 0
        probabilities = [c.probability for c in result.candidates]
        assert probabilities == sorted(probabilities, reverse=True)


def test_grasp_anchors_sit_on_the_part_and_widths_fit_the_hand():
    result = _run([(0.0, 0.0, 0.05, 0.05, 0.03), (-0.1, 0.05, 0.015, 0.1, 0.04)])
    by_object = {c.object_id: c for c in result.candidates}
    bar = next(c for c in result.candidates if c.grasp_width_m < 0.03)
    assert bar.anchor_base[0] == pytest.approx(-0.1, abs=0.01) and bar.anchor_base[2] == pytest.approx(0.04, abs=0.005)
    assert all(c.grasp_width_m <= 0.08 for c in by_object.values())


def test_the_image_border_counts_as_unknown_for_a_jaw():
    inp = synthetic_scene([(0.0, 0.0, 0.03, 0.03, 0.03)])
    k = inp.intrinsics
    cut = slice(0, k.width // 2 + 8)  # crop so the box touches the right border
    small = CameraIntrinsics(cut.stop, k.height, k.fx, k.fy, k.cx, k.cy)
    cropped = PerceptionInput(
        np.ascontiguousarray(inp.rgb[:, cut]), np.ascontiguousarray(inp.depth_m[:, cut]), small, inp.T_base_camera
    )
    result = Pipeline().run(cropped)
    assert all(round(math.degrees(r.angle_rad)) % 180 in (90, 68, 112) for r in result.advanced.rectangles)


@pytest.mark.parametrize("merge", [True, False])
def test_masks_off_every_cluster_can_be_kept_as_objects(merge):
    filtering = replace(PerceptionConfig().filtering, min_cluster_share=0.0, merge_by_cluster=merge)
    clustering = replace(PerceptionConfig().clustering, min_cluster_size=10_000)  # HDBSCAN finds nothing
    config = replace(PerceptionConfig(), filtering=filtering, clustering=clustering)
    result = _run([(0.0, 0.0, 0.05, 0.05, 0.03), (-0.1, 0.05, 0.015, 0.1, 0.04)], PerceptionMode.OBJECT, config)
    assert result.clusters.count == 0 and result.objects.count == 2
    assert list(result.objects.object_clusters) == [0, 0] and len(result.candidates) == 2
