"""Synthetic scenes and their RGB-D rendering: layout, ground truth against pixels, noise, specs."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from guider_viz.errors import ConfigError
from guider_viz.geometry import invert_transform, look_at
from guider_viz.sim import SceneRenderer, build_scene, depth_noise_std, list_scenarios, load_scenario
from guider_viz.sim.scene import Scene
from guider_viz.types import CameraIntrinsics

INTRINSICS = CameraIntrinsics(width=640, height=480, fx=385.0, fy=385.0, cx=320.0, cy=240.0)
SCENARIOS = ("making_tea", "fetching_medicine", "finding_belongings")
SEED = 3


def overhead_pose(scene: Scene, height: float, back: float = 0.0) -> np.ndarray:
    """Camera ``height`` above the table over the objects' centroid, ``back`` metres towards the robot."""
    c = np.mean([o.center_base for o in scene.objects], axis=0)
    z = scene.table.height
    return look_at(np.array([c[0] - back, c[1], z + height]), np.array([c[0], c[1], z]), np.array([1.0, 0.0, 0.0]))


def to_frame(T_base_frame: np.ndarray, points_base: np.ndarray) -> np.ndarray:
    """Nx3 base-frame points expressed in the frame whose pose is ``T_base_frame``."""
    T = invert_transform(T_base_frame)
    return points_base @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(scope="module", params=SCENARIOS)
def rendered(request):
    """One scenario rendered from a camera 0.45 m above the table, slightly tilted."""
    scene = build_scene(load_scenario(request.param), SEED)
    T = overhead_pose(scene, 0.45, back=0.05)
    frame = SceneRenderer(scene).render(T, INTRINSICS, np.random.default_rng(0))
    return scene, frame


def test_packaged_scenarios_are_listed():
    assert set(SCENARIOS) <= set(list_scenarios())


def test_frame_types_and_shapes(rendered):
    _, frame = rendered
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_mm.shape == (480, 640) and frame.depth_mm.dtype == np.uint16
    assert frame.object_ids.shape == (480, 640) and frame.object_ids.dtype == np.int16
    assert (frame.object_ids == 0).mean() > 0.5  # mostly table
    assert 0.5 < (frame.depth_mm > 0).mean() < 0.999  # holes, but mostly valid


def test_every_object_in_view_has_pixels(rendered):
    scene, frame = rendered
    centres = to_frame(frame.T_base_camera, np.array([o.center_base for o in scene.objects]))
    uv = INTRINSICS.project(centres)
    for obj, (u, v) in zip(scene.objects, uv):
        assert 0 <= u < 640 and 0 <= v < 480, f"{obj.name} is out of view"
        assert (frame.object_ids == obj.object_id).sum() > 200, obj.name


def test_projected_centre_lies_on_object_pixels(rendered):
    scene, frame = rendered
    for obj in scene.objects:
        ((u, v),) = INTRINSICS.project(to_frame(frame.T_base_camera, obj.center_base[None]))
        rows, cols = np.nonzero(frame.object_ids == obj.object_id)
        hull = cv2.convexHull(np.column_stack([cols, rows]).astype(np.float32))
        distance = cv2.pointPolygonTest(hull, (float(u), float(v)), True)
        assert distance > -3.0, f"{obj.name}: centre {distance:.1f} px outside its pixels"


def test_depth_matches_object_pose(rendered):
    scene, frame = rendered
    depth_m = frame.depth_mm / 1000.0
    for obj in scene.objects:
        lo, hi = obj.aabb_base
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        z_cam = to_frame(frame.T_base_camera, corners)[:, 2]
        measured = depth_m[(frame.object_ids == obj.object_id) & (frame.depth_mm > 0)]
        tol = 5 * depth_noise_std(z_cam.max()) + 0.001
        assert measured.size > 100, obj.name
        assert z_cam.min() - tol <= measured.min() and measured.max() <= z_cam.max() + tol, obj.name


def test_depth_at_top_of_flat_objects_matches_pose():
    scene = build_scene(load_scenario("fetching_medicine"), SEED)
    T = overhead_pose(scene, 0.45)
    frame = SceneRenderer(scene).render(T, INTRINSICS, np.random.default_rng(1))
    for obj in scene.objects[:2]:
        top = to_frame(T, obj.grasp_point_base[None])
        ((u, v),) = np.rint(INTRINSICS.project(top)).astype(int)
        window = frame.depth_mm[v - 3 : v + 4, u - 3 : u + 4]
        assert np.all(frame.object_ids[v - 3 : v + 4, u - 3 : u + 4] == obj.object_id)
        measured = np.median(window[window > 0]) / 1000.0
        assert measured == pytest.approx(top[0, 2], abs=0.0015), obj.name
        assert top[0, 2] == pytest.approx(0.45 - 0.03, abs=1e-6)


def test_same_seed_gives_identical_scene_and_frames():
    spec = load_scenario("finding_belongings")
    a, b = build_scene(spec, 7), build_scene(spec, 7)
    for oa, ob in zip(a.objects, b.objects):
        assert oa.T_base_object.tobytes() == ob.T_base_object.tobytes()
    T = overhead_pose(a, 0.45, back=0.05)
    first = SceneRenderer(a).render(T, INTRINSICS, np.random.default_rng(5))
    other = SceneRenderer(b)
    other.render(overhead_pose(b, 0.3), INTRINSICS, np.random.default_rng(9))
    second = other.render(T, INTRINSICS, np.random.default_rng(5))
    for name in ("rgb", "depth_mm", "object_ids"):
        assert getattr(first, name).tobytes() == getattr(second, name).tobytes(), name


def test_different_seed_gives_different_placement():
    spec = load_scenario("making_tea")
    a, b = build_scene(spec, 1), build_scene(spec, 2)
    shifts = [np.linalg.norm(oa.T_base_object[:3, 3] - ob.T_base_object[:3, 3]) for oa, ob in zip(a.objects, b.objects)]
    assert max(shifts) > 0.002


def test_still_camera_reuses_geometry_and_redraws_noise():
    scene = build_scene(load_scenario("making_tea"), SEED)
    renderer = SceneRenderer(scene)
    T = overhead_pose(scene, 0.45)
    rng = np.random.default_rng(0)
    first, second = renderer.render(T, INTRINSICS, rng), renderer.render(T.copy(), INTRINSICS, rng)
    assert second.object_ids is first.object_ids
    assert not np.array_equal(first.rgb, second.rgb)
    assert not np.array_equal(first.depth_mm, second.depth_mm)
    assert np.abs(first.rgb.astype(int) - second.rgb.astype(int)).mean() < 5


def test_texture_stays_on_the_object_surface():
    scene = build_scene(load_scenario("fetching_medicine"), SEED)
    pack = scene.object(1)
    renderer = SceneRenderer(scene)
    offsets = np.linspace(-0.036, 0.036, 7)  # across the printed stripes, along the pack's own x axis
    top_points = np.array([pack.T_base_object @ [dx, 0.0, 0.03, 1.0] for dx in offsets])[:, :3]
    colours = []
    for shift in (0.0, 0.03):
        T = overhead_pose(scene, 0.45)
        T[1, 3] += shift
        frame = renderer.render(T, INTRINSICS, np.random.default_rng(4))
        uv = np.rint(INTRINSICS.project(to_frame(T, top_points))).astype(int)
        colours.append(np.array([frame.rgb[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).mean(axis=0) for u, v in uv]))
    assert np.ptp(colours[0].sum(axis=1)) > 100  # the samples really cross stripes
    assert np.abs(colours[0] - colours[1]).max() < 15


def table_residuals(scene: Scene, height: float) -> np.ndarray:
    """Depth minus truth (metres) on valid table pixels seen straight down from ``height``."""
    T = overhead_pose(scene, height)
    frame = SceneRenderer(scene).render(T, INTRINSICS, np.random.default_rng(2))
    table = (frame.object_ids == 0) & (frame.depth_mm > 0)
    return frame.depth_mm[table] / 1000.0 - height


def test_depth_noise_grows_with_depth():
    scene = build_scene(load_scenario("fetching_medicine"), SEED)
    near, far = table_residuals(scene, 0.25), table_residuals(scene, 0.9)
    for residuals, height in ((near, 0.25), (far, 0.9)):
        expected = np.hypot(depth_noise_std(height), 0.001 / np.sqrt(12))  # noise plus 1 mm quantisation
        assert abs(residuals.mean()) < 0.0003  # depth is z, not the range along the ray
        assert residuals.std() == pytest.approx(expected, rel=0.2)
    assert far.std() > 2 * near.std()


@pytest.mark.parametrize("seed", range(5))
def test_tea_bags_are_flat_and_close_together(seed):
    scene = build_scene(load_scenario("making_tea"), seed)
    bags = [o for o in scene.objects if o.name.startswith("tea_bag")]
    assert len(bags) == 3
    for bag in bags:
        assert 0.02 <= bag.size[2] <= 0.03
        gaps = []
        for other in bags:
            if other is not bag:
                (alo, ahi), (blo, bhi) = bag.aabb_base, other.aabb_base
                gaps.append(np.linalg.norm(np.maximum(0.0, np.maximum(blo - ahi, alo - bhi))[:2]))
        assert min(gaps) < 0.05


@pytest.mark.parametrize("name", SCENARIOS)
def test_objects_do_not_overlap(name):
    for seed in range(5):
        scene = build_scene(load_scenario(name), seed)
        for a in scene.objects:
            lo, hi = a.local_bounds
            for b in scene.objects:
                if b is not a:
                    v = to_frame(a.T_base_object, b.mesh()[0])
                    assert not np.any(np.all((v > lo + 0.001) & (v < hi - 0.001), axis=1)), (name, seed, a.name, b.name)


def test_grasp_point_convention():
    scene = build_scene(load_scenario("making_tea"), SEED)
    tea, container, cup = scene.object(1), scene.object(4), scene.object(5)
    assert tea.grasp_point_base[2] == pytest.approx(0.025)
    assert np.allclose(tea.grasp_point_base[:2], tea.T_base_object[:2, 3])
    assert np.linalg.norm(container.grasp_point_base[:2] - container.T_base_object[:2, 3]) > 0.07
    assert container.grasp_point_base[2] == pytest.approx(0.095)
    assert np.allclose(cup.grasp_point_base, cup.center_base)


def test_object_mesh_arrays():
    scene = build_scene(load_scenario("finding_belongings"), SEED)
    for obj in scene.objects:
        vertices, faces = scene.object_mesh(obj.object_id)
        assert vertices.ndim == 2 and vertices.shape[1] == 3 and faces.shape[1] == 3
        assert faces.min() >= 0 and faces.max() < len(vertices)
        assert len(scene.open3d_mesh(obj.object_id).triangle.indices) == len(faces)
    with pytest.raises(KeyError):
        scene.object(99)


GOOD_OBJECT = """
[[objects]]
id = 1
name = "box"
color = [0.5, 0.5, 0.5]
pose = [0.5, 0.0, 0.0]
[[objects.parts]]
shape = "box"
size = [0.05, 0.05, 0.05]
"""
TABLE = """
name = "bad"
[table]
size = [1.2, 1.4]
center = [0.55, 0.0]
height = 0.0
color = [0.6, 0.5, 0.3]
"""
RING_TOO_THIN = 'shape = "ring"\nradius = 0.02\ninner_radius = 0.03\nheight = 0.01'


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("name = ", "invalid TOML"),
        (TABLE, "missing 'objects'"),
        (TABLE + GOOD_OBJECT + GOOD_OBJECT.replace('"box"\ncolor', '"box2"\ncolor'), "duplicate object object_id"),
        (TABLE + GOOD_OBJECT.replace('shape = "box"', 'shape = "sphere"'), "'shape' must be"),
        (TABLE + GOOD_OBJECT.replace("size = [0.05, 0.05, 0.05]", "size = [0.05, -0.05, 0.05]"), "must be positive"),
        (TABLE + GOOD_OBJECT.replace("color = [0.5, 0.5, 0.5]", "color = [0.5, 1.5]"), "list of 3 numbers"),
        (TABLE + GOOD_OBJECT.replace("id = 1", "id = 1\ncolour = [1, 1, 1]"), "unknown key"),
        (TABLE + GOOD_OBJECT.replace("id = 1", 'id = "one"'), "'id' must be int"),
        (
            TABLE + GOOD_OBJECT.replace('shape = "box"\nsize = [0.05, 0.05, 0.05]', RING_TOO_THIN),
            "inner_radius",
        ),
    ],
)
def test_bad_spec_raises_config_error(tmp_path: Path, text: str, problem: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=problem) as info:
        load_scenario(str(path))
    assert str(path) in str(info.value)


def test_unknown_scenario_and_impossible_layout(tmp_path: Path):
    with pytest.raises(ConfigError, match="making_tea"):
        load_scenario("no_such_scenario")
    path = tmp_path / "crowded.toml"
    second = GOOD_OBJECT.replace("id = 1", "id = 2").replace('"box"\ncolor', '"box2"\ncolor')
    path.write_text(TABLE + GOOD_OBJECT + second)
    with pytest.raises(ConfigError, match="without overlap"):
        build_scene(load_scenario(str(path)), 0)


def test_a_d435_has_flying_pixels_and_dark_and_shiny_holes():
    from guider_viz.sim.render import D435, LIGHT_DIR, SensorModel
    from guider_viz.sim.scene import SceneObject

    scene = build_scene(load_scenario("making_tea"), SEED)
    T = overhead_pose(scene, 0.9, back=0.3)
    plain = SceneRenderer(scene, sensor=SensorModel(max_range_m=3.0)).render(T, INTRINSICS, np.random.default_rng(0))
    d435 = SceneRenderer(scene, sensor=D435).render(T, INTRINSICS, np.random.default_rng(0))
    z_plain, z_fly = plain.depth_mm.astype(float), d435.depth_mm.astype(float)
    filled = (z_plain == 0) & (z_fly > 0)  # edge pixels that a D405 leaves empty and a D435 fills
    assert filled.sum() > 100
    near = cv2.erode(np.where(z_plain > 0, z_plain, 1e9), np.ones((5, 5), np.uint8))
    far = cv2.dilate(z_plain, np.ones((5, 5), np.uint8))
    between = (z_fly[filled] > near[filled] + 5) & (z_fly[filled] < far[filled] - 5)
    assert between.mean() > 0.3  # many are flying pixels: between the two surfaces
    dark = [SceneObject(**{**o.__dict__, "finish": "dark"}) if o.object_id == 5 else o for o in scene.objects]
    shiny = [SceneObject(**{**o.__dict__, "finish": "shiny"}) if o.object_id == 1 else o for o in scene.objects]
    top = scene.object(1).center_base
    glint = look_at(
        top + 0.6 * LIGHT_DIR * np.array([-1.0, -1.0, 1.0]), top, np.array([0.0, 0.0, 1.0])
    )  # the light's mirror view
    for objects, object_id, pose in ((dark, 5, T), (shiny, 1, glint)):
        matte = SceneRenderer(scene).render(pose, INTRINSICS, np.random.default_rng(0))
        frame = SceneRenderer(Scene(scene.scenario, scene.seed, scene.table, tuple(objects))).render(
            pose, INTRINSICS, np.random.default_rng(0)
        )
        on = frame.object_ids == object_id
        assert on.sum() > 200
        assert (frame.depth_mm[on] == 0).mean() > (matte.depth_mm[on] == 0).mean() + 0.2
