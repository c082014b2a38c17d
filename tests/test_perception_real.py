"""F_static on a real Kinect frame (TUM RGB-D: an office desk seen from 1.5-3 m), truncation at 3 m.

Checks geometry, not counts: the support is a plane the camera looks down on with a lower
surface (the floor) beneath it, and every candidate stands above it on the desk.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from guider_viz.perception import GeometryConfig, PerceptionConfig, PerceptionInput, PerceptionMode, Pipeline
from guider_viz.perception.cli import read_color, read_depth
from guider_viz.types import CameraIntrinsics

from conftest import real_data

TUM_K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
UP_IN_CAMERA = np.array([0.0, -1.0, 0.0])  # image up; the camera is upright, pitched down at the desk


@pytest.fixture(scope="module")
def tum():
    folder = real_data("tum_rgbd")
    rgb = read_color(folder / "TUM_color.png")
    depth = read_depth(folder / "TUM_depth.png", depth_scale=1 / 5000)
    config = PerceptionConfig()
    pipeline = Pipeline(replace(config, geometry=replace(config.geometry, camera_range_m=3.0)))
    inp = PerceptionInput(rgb, depth, TUM_K)  # no robot: T_base_camera is the identity
    return {mode: pipeline.run(inp, mode) for mode in PerceptionMode}


def test_the_support_plane_is_the_desk_seen_from_above(tum, capsys):
    result = tum[PerceptionMode.GRASP]
    plane = result.plane.plane
    assert plane is not None
    tilt = np.degrees(np.arccos(plane.normal @ UP_IN_CAMERA))
    with capsys.disabled():
        print(
            f"\nTUM: plane inlier share {plane.inlier_share:.1%} ({plane.inlier_count} points), "
            f"normal {np.round(plane.normal, 3)}, "
            f"{tilt:.0f} deg from image-up, {plane.offset_m:.2f} m from the camera; "
            f"{len(result.candidates)} grasp regions, {len(tum[PerceptionMode.OBJECT].candidates)} objects"
        )
    assert tilt < 45.0  # a horizontal surface below a camera looking down at it
    assert 0.05 < plane.inlier_share < 0.9
    below = result.plane.distance_m[result.cloud.kept] < -0.1
    assert below.mean() > 0.05  # a lower surface (the floor) lies under it: the desk, not the floor, was chosen
    assert result.plane.inliers.sum() == pytest.approx(plane.inlier_count, rel=0.01)


@pytest.mark.parametrize("mode", list(PerceptionMode), ids=[m.value for m in PerceptionMode])
def test_candidates_stand_above_the_desk(tum, mode):
    result = tum[mode]
    plane = result.plane.plane
    assert result.candidates, result.reason
    assert sum(c.probability for c in result.candidates) == pytest.approx(1.0)
    support = plane.in_plane(result.cloud.points_camera[result.plane.inliers])
    low, high = support.min(axis=0), support.max(axis=0)
    for c in result.candidates:  # T_base_camera is the identity: "base" is the camera frame here
        heights = plane.distance(c.points_base)
        assert np.median(heights) >= result.plane.clearance_m
        assert 0.0 < plane.distance(c.anchor_base) < 1.0
        foot = plane.in_plane(c.anchor_base[None, :])[0]
        assert np.all(foot >= low - 0.05) and np.all(foot <= high + 0.05)  # over the desk, not beside it
        assert c.approach_base @ plane.normal == pytest.approx(-1.0)


def test_the_desk_is_found_whatever_the_ransac_seed(tum):
    from guider_viz.perception.geometry import fit_support_plane

    reference = tum[PerceptionMode.GRASP].plane.plane
    for seed in (1, 2, 3):
        plane = fit_support_plane(tum[PerceptionMode.GRASP].cloud, GeometryConfig(camera_range_m=3.0, seed=seed)).plane
        assert np.degrees(np.arccos(min(1.0, plane.normal @ reference.normal))) < 3.0
        assert plane.offset_m == pytest.approx(reference.offset_m, abs=0.03)
