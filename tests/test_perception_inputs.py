"""Bad input gives zero candidates with a reason, or a GuiderVizError naming the problem."""

from __future__ import annotations

import numpy as np
import pytest

from guider_viz.errors import GuiderVizError
from guider_viz.perception import PerceptionInput, PerceptionInputError, PerceptionMode, Pipeline
from guider_viz.types import CameraIntrinsics

from test_perception_truth import SYNTHETIC_K, synthetic_scene

K = SYNTHETIC_K


def _run(depth: np.ndarray, rgb: np.ndarray | None = None):
    rgb = np.full(depth.shape + (3,), 128, np.uint8) if rgb is None else rgb
    inp = PerceptionInput(
        rgb,
        depth,
        CameraIntrinsics(depth.shape[1], depth.shape[0], 300.0, 300.0, depth.shape[1] / 2, depth.shape[0] / 2),
    )
    return {mode: Pipeline().run(inp, mode) for mode in PerceptionMode}


@pytest.mark.parametrize("value", [0.0, np.nan, np.inf, -1.0], ids=["zeros", "nan", "inf", "negative"])
def test_depth_without_any_valid_value_gives_no_candidates(value):
    for result in _run(np.full((K.height, K.width), value, np.float32)).values():
        assert result.candidates == () and result.reason == "no valid depth within 1 m of the camera"
        assert len(result.timings) == 11 and result.plane.plane is None and not result.cloud.kept.any()


def test_depth_beyond_the_workspace_counts_as_none():
    result = _run(np.full((K.height, K.width), 1.5, np.float32))[PerceptionMode.GRASP]
    assert result.reason == "no valid depth within 1 m of the camera"


def test_no_plane_in_scattered_depth():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.2, 0.9, (K.height, K.width)).astype(np.float32)
    result = _run(depth)[PerceptionMode.GRASP]
    assert result.candidates == () and result.plane.plane is None
    assert result.reason.startswith("no support plane found")


def test_too_few_points_for_a_plane():
    depth = np.zeros((K.height, K.width), np.float32)
    depth[:10, :10] = 0.4
    assert _run(depth)[PerceptionMode.OBJECT].reason.startswith("no support plane found")


def test_a_bare_table_has_nothing_above_the_plane():
    result = Pipeline().run(synthetic_scene([]))
    assert result.plane.plane is not None and result.plane.plane.inlier_share > 0.95
    assert result.candidates == () and result.reason == "nothing above the support plane (clearance 0.01 m)"


def test_objects_flatter_than_the_clearance_are_ignored():
    result = Pipeline().run(synthetic_scene([(0.0, 0.0, 0.08, 0.05, 0.006)]))  # a 6 mm high booklet (tau is 1 cm)
    assert result.candidates == () and result.reason.startswith(
        ("nothing above the support plane", "no object-like region")
    )
    assert result.plane.clearance_mask.sum() < 50  # at most a few noisy pixels clear tau


def test_an_object_too_big_for_the_hand_has_no_grasp_region_but_is_an_object():
    inp = synthetic_scene([(0.0, 0.0, 0.14, 0.14, 0.06)])
    grasp, obj = Pipeline().run(inp, PerceptionMode.GRASP), Pipeline().run(inp, PerceptionMode.OBJECT)
    assert grasp.candidates == () and grasp.reason == "no region the gripper can grasp"
    assert len(obj.candidates) == 1 and obj.candidates[0].probability == pytest.approx(1.0)


def test_sparse_valid_depth_still_works():
    inp = synthetic_scene([(0.0, 0.0, 0.05, 0.05, 0.03)])
    pipeline, found = Pipeline(), 0
    for seed in range(8):  # 30 % holes, 8 draws of them
        depth = inp.depth_m.copy()
        depth[np.random.default_rng(seed).random(depth.shape) < 0.3] = 0.0
        found += len(pipeline.run(PerceptionInput(inp.rgb, depth, inp.intrinsics, inp.T_base_camera)).candidates) >= 1
    # Not every draw: HDBSCAN may call most voxels of a lone flat top noise (5 of 8 without the hole filling)
    assert found >= 7


@pytest.mark.parametrize(
    "rgb, depth, k, message",
    [
        (
            np.zeros((48, 64, 3), np.uint8),
            np.zeros((40, 64), np.float32),
            CameraIntrinsics(64, 48, 50, 50, 32, 24),
            "sizes differ",
        ),
        (
            np.zeros((48, 64), np.uint8),
            np.zeros((48, 64), np.float32),
            CameraIntrinsics(64, 48, 50, 50, 32, 24),
            "HxWx3 uint8",
        ),
        (
            np.zeros((48, 64, 3), np.float32),
            np.zeros((48, 64), np.float32),
            CameraIntrinsics(64, 48, 50, 50, 32, 24),
            "HxWx3 uint8",
        ),
        (
            np.zeros((48, 64, 3), np.uint8),
            np.zeros((48, 64, 2), np.float32),
            CameraIntrinsics(64, 48, 50, 50, 32, 24),
            "HxW numeric",
        ),
        (
            np.zeros((48, 64, 3), np.uint8),
            np.zeros((48, 64), np.float32),
            CameraIntrinsics(640, 480, 50, 50, 32, 24),
            "intrinsics are for 640x480",
        ),
        (
            np.zeros((48, 64, 3), np.uint8),
            np.zeros((48, 64), np.float32),
            CameraIntrinsics(64, 48, 0, 50, 32, 24),
            "fx, fy > 0",
        ),
        (
            np.zeros((4, 4, 3), np.uint8),
            np.zeros((4, 4), np.float32),
            CameraIntrinsics(4, 4, 50, 50, 2, 2),
            "too small",
        ),
    ],
    ids=[
        "mismatched sizes",
        "grey colour",
        "float colour",
        "multi-channel depth",
        "intrinsics size",
        "zero focal",
        "tiny",
    ],
)
def test_malformed_input_is_a_clear_error(rgb, depth, k, message):
    with pytest.raises(PerceptionInputError, match=message) as info:
        PerceptionInput(rgb, depth, k)
    assert isinstance(info.value, GuiderVizError)


def test_a_transform_that_is_not_rigid_is_refused():
    inp = synthetic_scene([])
    with pytest.raises(PerceptionInputError, match="not a rotation"):
        PerceptionInput(inp.rgb, inp.depth_m, inp.intrinsics, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(PerceptionInputError, match="4x4"):
        PerceptionInput(inp.rgb, inp.depth_m, inp.intrinsics, np.eye(3))


def test_input_depth_is_cleaned_and_copied():
    depth = np.tile(np.array([np.nan, np.nan, -2.0, -2.0, 0.5, 0.5, np.inf, np.inf]), (8, 1))
    inp = PerceptionInput(np.zeros(depth.shape + (3,), np.uint8), depth, CameraIntrinsics(8, 8, 5, 5, 4, 4))
    assert inp.depth_m.dtype == np.float32 and np.isfinite(inp.depth_m).all() and (inp.depth_m >= 0).all()
    assert inp.depth_m[0].tolist() == [0, 0, 0, 0, 0.5, 0.5, 0, 0]
    assert np.isnan(depth[0, 0])  # the caller's array is untouched
