"""Helpers the perception tests share (ground-truth ownership, synthetic scenes, the sample frames), and their tests.

A candidate *belongs* to a ground-truth object when most of its 3D points lie inside the
object's box (its extents about its bounding-box centre, in the object's frame) grown by 1 cm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from guider_viz.perception import PerceptionConfig, PerceptionInput, parse_perception_config
from guider_viz.recording import open_recording
from guider_viz.annotations.ground_truth import GroundTruth, GroundTruthObject, GroundTruthStep, load_ground_truth
from guider_viz.types import CameraIntrinsics, Candidate

BOX_MARGIN_M = 0.01
INSIDE_SHARE = 0.5

#: Per-scenario settings, as a user would keep them in a TOML file: the paper picks tau per scenario;
#: Finding Belongings has a 1.15 cm cellphone, so it needs the low end of the 0.01-0.03 m range.
SCENARIO_SETTINGS = {"scenarios": {"finding_belongings": {"geometry": {"clearance_m": 0.01}}}}


def inside_share(points_base: np.ndarray, obj: GroundTruthObject, margin_m: float = BOX_MARGIN_M) -> float:
    """Share of (N, 3) base-frame points inside ``obj``'s box grown by ``margin_m``."""
    if len(points_base) == 0:
        return 0.0
    T = np.asarray(obj.T_base_object, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    local = (np.asarray(points_base, float) - t) @ R
    centre = (np.asarray(obj.center_base, float) - t) @ R
    half = np.asarray(obj.size, float) / 2 + margin_m
    return float(np.mean(np.all(np.abs(local - centre) <= half, axis=1)))


def owner(candidate: Candidate, objects: tuple[GroundTruthObject, ...]) -> str | None:
    """Name of the object most of the candidate's points lie in, or None."""
    shares = {o.name: inside_share(candidate.points_base, o) for o in objects}
    best = max(shares, key=shares.get) if shares else None
    return best if best is not None and shares[best] > INSIDE_SHARE else None


def target_rank(candidates: tuple[Candidate, ...], objects: tuple[GroundTruthObject, ...], target: str) -> int | None:
    """1-based rank by probability of the first candidate belonging to ``target`` (None when none does)."""
    ranked = sorted(candidates, key=lambda c: -c.probability)
    return next((i for i, c in enumerate(ranked, start=1) if owner(c, objects) == target), None)


def sample_config() -> PerceptionConfig:
    return parse_perception_config(SCENARIO_SETTINGS, "test settings")


@dataclass(frozen=True)
class SampleStep:
    """One of the 20 sample steps: its frame at the trigger and what is in view then."""

    scenario: str
    trial: int
    step: GroundTruthStep
    inp: PerceptionInput
    present: tuple[GroundTruthObject, ...]  # objects not yet taken away

    @property
    def label(self) -> str:
        return f"{self.scenario}-t{self.trial}-s{self.step.index + 1}-{self.step.target_name}"


def load_steps(sample_dir: Path) -> list[SampleStep]:
    """Every step of every sample recording, frame and TF at its trigger time."""
    return list(_load_steps(str(sample_dir)))


@lru_cache(maxsize=1)
def _load_steps(sample_dir: str) -> tuple[SampleStep, ...]:
    steps = []
    for folder in sorted(Path(sample_dir).iterdir()):
        truth: GroundTruth | None = load_ground_truth(folder)
        if truth is None:
            continue
        with open_recording(folder) as rec:
            for step in truth.steps:
                frame = rec.rgbd_at(step.trigger_ns)
                T = rec.tf.lookup("panda_link0", "camera_color_optical_frame", step.trigger_ns)
                gone = {s.target_object_id for s in truth.steps if s.removed_ns <= step.trigger_ns}
                present = tuple(o for o in truth.objects if o.object_id not in gone)
                inp = PerceptionInput(frame.color.rgb, frame.depth.depth_m, frame.intrinsics, T, frame.stamp_ns)
                steps.append(SampleStep(truth.scenario, truth.trial, step, inp, present))
    return tuple(steps)


SYNTHETIC_K = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)


def synthetic_scene(
    boxes: list[tuple[float, float, float, float, float]],
    distance_m: float = 0.4,
    intrinsics: CameraIntrinsics = SYNTHETIC_K,
) -> PerceptionInput:
    """A camera looking straight down at a table ``distance_m`` away with axis-aligned boxes on it.

    Each box is (x, y, size_x, size_y, height) in metres, x right and y down in the camera
    frame, centred on the optical axis at (0, 0). T_base_camera puts the table at z = 0 of the base.
    """
    k = intrinsics
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    depth = np.full((k.height, k.width), distance_m, np.float64)
    rng = np.random.default_rng(7)
    rgb = np.empty((k.height, k.width, 3), np.uint8)
    rgb[:] = (150, 110, 80)
    for i, (x, y, sx, sy, height) in enumerate(boxes):
        z = distance_m - height
        inside = (np.abs((u - k.cx) * z / k.fx - x) <= sx / 2) & (np.abs((v - k.cy) * z / k.fy - y) <= sy / 2)
        depth[inside] = np.minimum(depth[inside], z)
        rgb[inside] = ((60 + 70 * i) % 256, 200, (220 - 50 * i) % 256)
    depth += rng.normal(0, 0.0005, depth.shape)
    T_base_camera = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, distance_m], [0, 0, 0, 1]])
    return PerceptionInput(rgb, depth.astype(np.float32), intrinsics, T_base_camera)


def test_inside_share_counts_points_in_the_grown_box():
    obj = GroundTruthObject(
        1, "box", tuple(map(tuple, np.eye(4))), (0.1, 0.04, 0.02), (0.5, 0.0, 0.01), (0.5, 0.0, 0.02)
    )
    pts = np.array([[0.5, 0.0, 0.01], [0.559, 0.0, 0.01], [0.57, 0.0, 0.01], [0.5, 0.029, 0.0]])
    assert inside_share(pts, obj) == 0.75
    assert inside_share(pts, obj, margin_m=0.0) == 0.25
    assert inside_share(np.zeros((0, 3)), obj) == 0.0


def test_inside_share_follows_the_object_rotation():
    c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
    T = ((c, -s, 0.0, 0.3), (s, c, 0.0, 0.1), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    obj = GroundTruthObject(1, "stick", T, (0.2, 0.02, 0.02), (0.3, 0.1, 0.01), (0.3, 0.1, 0.02))
    along_y = np.array([[0.3, 0.19, 0.01]])  # the long side now points along base y
    along_x = np.array([[0.39, 0.1, 0.01]])
    assert inside_share(along_y, obj) == 1.0 and inside_share(along_x, obj) == 0.0


def test_synthetic_scene_puts_box_tops_at_their_height():
    inp = synthetic_scene([(0.0, 0.0, 0.05, 0.05, 0.03)])
    centre = inp.depth_m[inp.intrinsics.height // 2, inp.intrinsics.width // 2]
    assert abs(centre - 0.37) < 0.003 and abs(inp.depth_m[5, 5] - 0.4) < 0.003
