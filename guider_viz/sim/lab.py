"""Lab frames: a static, oblique D435-like camera 1-1.6 m from a table, the Panda in view, and recall.

These frames are built to be hard the way real lab frames are (issue 10): an external camera
looking down at 30-50 degrees, the robot arm between camera and objects, 8-12 objects with
touching and nested pairs, a second table at another height, 1280x720 depth with stereo
noise, flying pixels at edges and holes on dark and shiny surfaces. ``lab_*`` scenarios
describe the objects; :data:`LAB_CAMERAS` and :data:`LAB_ARM_TARGETS` the views and arm poses, and
:data:`MORE_LAB_VIEWS` further views for benchmarks and held-out checks.

Per-object recall: an object is *found* when some candidate's mask covers at least
``COVER_SHARE`` of the object's visible pixels, or a candidate's anchor lies on it (inside its
box grown by 1 cm); an object is counted when at least ``MIN_VISIBLE_PX`` of it is visible and
its grasp point is within the arm's reach (``REACH_M`` from the base, the default workspace).
In Grasping Mode an object can only be found where the open Panda hand fits a part of it
(:func:`graspable`); recall is reported over all objects and over those, and over the objects at
least ``MIN_HEIGHT_M`` tall (:func:`tall_enough`: issue 10 asks to keep objects from about 1.5 cm tall;
a phone lying flat is 9 mm, below the paper's lowest plane clearance of 1 cm).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from guider_viz.geometry import look_at
from guider_viz.perception.products import CameraMount, PerceptionInput
from guider_viz.robot import PANDA_READY_POSE, RobotModel, solve_ik
from guider_viz.robot.meshes import posed_meshes
from guider_viz.sim.render import D435, ROBOT_ID, SceneRenderer
from guider_viz.robot import PANDA_MAX_OPENING_M
from guider_viz.sim.scene import Part, Ring, Scene, SceneObject, build_scene, list_scenarios, load_scenario
from guider_viz.types import Candidate, CameraIntrinsics

#: A RealSense D435 colour stream at 1280x720 (69 x 42 degrees).
D435_1280x720 = CameraIntrinsics(width=1280, height=720, fx=910.0, fy=910.0, cx=639.5, cy=359.5)

#: Static cameras (eye, look-at point) in the base frame: across and beside the table, 1.0-1.6 m away.
LAB_CAMERAS = (
    ((1.45, -0.55, 0.80), (0.55, 0.05, 0.02)),
    ((1.30, 0.75, 0.95), (0.50, -0.05, 0.02)),
    ((0.95, -1.05, 0.85), (0.55, 0.10, 0.02)),
)
#: Where the operator holds the TCP (base frame) in each view's frame: over the objects, in the way.
LAB_ARM_TARGETS = ((0.45, 0.0, 0.25), (0.55, -0.12, 0.20), (0.40, 0.15, 0.30))
#: More views (3, 4, ...) for benchmarks and held-out checks, each a camera and an arm target: from above the base's
#: side, from behind the far table, low across the table, and from the other side.
MORE_LAB_VIEWS = (
    (((1.25, 0.15, 1.05), (0.50, 0.0, 0.02)), (0.50, 0.08, 0.22)),
    (((0.55, 1.20, 0.80), (0.55, -0.05, 0.02)), (0.45, -0.10, 0.28)),
    (((1.50, 0.35, 0.70), (0.55, 0.0, 0.02)), (0.42, 0.05, 0.26)),
    (((0.25, -1.05, 0.95), (0.55, 0.05, 0.02)), (0.50, 0.12, 0.24)),
)

COVER_SHARE = 0.3
MIN_VISIBLE_PX = 150
ANCHOR_MARGIN_M = 0.01
REACH_M = 1.0  # GeometryConfig.workspace_radius_m's default
FIT_MARGIN_M = 0.006  # GripperConfig.opening_margin_m's default
FINGER_THICKNESS_M = 0.012  # a Panda finger along the closing direction (GripperConfig.finger_thickness_m)
MIN_HEIGHT_M = 0.015  # issue 10: objects from about 1.5 cm tall are kept


def _inside_ring(part: Part, ring: Ring) -> bool:
    """Whether ``part`` lies within an upright ring's inner wall and below its rim (a cup's bottom)."""
    lo, hi = part.bounds()
    centre, r = np.array(ring.center[:2]), ring.inner_radius
    return bool(np.all(lo[:2] >= centre - r) and np.all(hi[:2] <= centre + r) and hi[2] <= ring.bounds()[1][2])


def graspable(obj: SceneObject) -> bool:
    """Whether a top grasp of the Panda hand holds some part: an upright ring's wall with room inside it for a
    finger, or a part the fingers can reach (not inside an upright ring of the object) whose narrower horizontal
    side is at most the opening less the margin (a ring lying on its side: its outer width)."""
    usable = PANDA_MAX_OPENING_M - FIT_MARGIN_M
    rings = [p for p in obj.parts if isinstance(p, Ring) and p.axis == "z"]
    return any(
        2 * p.inner_radius >= FINGER_THICKNESS_M + FIT_MARGIN_M and p.radius - p.inner_radius <= usable for p in rings
    ) or any(
        min(np.subtract(*p.bounds()[::-1])[:2]) <= usable and not any(_inside_ring(p, r) for r in rings)
        for p in obj.parts
        if p not in rings
    )


def tall_enough(obj: SceneObject) -> bool:
    """Whether the object stands at least MIN_HEIGHT_M tall (1 mm of rounding allowed)."""
    return float(obj.local_bounds[1][2]) >= MIN_HEIGHT_M - 0.001


def lab_scenarios() -> tuple[str, ...]:
    """The packaged lab scenarios."""
    return tuple(n for n in list_scenarios() if n.startswith("lab_"))


@lru_cache(maxsize=1)
def _robot() -> RobotModel:
    return RobotModel.panda(load_meshes=False)


def arm_joints(target: tuple[float, float, float]) -> dict[str, float]:
    """Panda joint positions with the TCP at ``target`` pointing down (IK from the ready pose), fingers half open."""
    robot = _robot()
    q0 = np.array(PANDA_READY_POSE)
    T = robot.T_base_tcp(q0).copy()
    T[:3, 3] = target
    q = solve_ik(robot, T, q0, q_rest=q0).q
    joints = dict(zip(robot.arm_joint_names, map(float, q)))
    joints.update(dict.fromkeys(robot.finger_joint_names, 0.02))
    return joints


@dataclass(frozen=True, eq=False)
class LabFrame:
    """One rendered lab frame with what perception needs and the truth to score it."""

    scene: Scene
    rgb: np.ndarray
    depth_m: np.ndarray
    object_ids: np.ndarray  # HxW int16: object id, 0 tables, -1 nothing, ROBOT_ID the robot
    intrinsics: CameraIntrinsics
    T_base_camera: np.ndarray
    joint_positions: dict[str, float]

    def perception_input(self) -> PerceptionInput:
        """The frame as F_static takes it: a static camera with the robot's joint state (to mask it out)."""
        return PerceptionInput(
            self.rgb,
            self.depth_m,
            self.intrinsics,
            self.T_base_camera,
            camera_mount=CameraMount.STATIC,
            joint_positions=self.joint_positions,
        )

    def visible_objects(self) -> tuple[SceneObject, ...]:
        """The objects within reach with at least MIN_VISIBLE_PX pixels in view."""
        counts = np.bincount(np.clip(self.object_ids, 0, None).ravel().astype(np.int64))
        return tuple(
            o
            for o in self.scene.objects
            if o.object_id < len(counts)
            and counts[o.object_id] >= MIN_VISIBLE_PX
            and np.linalg.norm(o.grasp_point_base) <= REACH_M
        )


def render_lab_frame(scenario: str, seed: int, view: int, intrinsics: CameraIntrinsics = D435_1280x720) -> LabFrame:
    """Scenario ``scenario`` placed with ``seed``, seen from LAB_CAMERAS[view] with the arm at LAB_ARM_TARGETS[view]
    (views from ``len(LAB_CAMERAS)`` on: MORE_LAB_VIEWS)."""
    scene = build_scene(load_scenario(scenario), seed)
    views = tuple(zip(LAB_CAMERAS, LAB_ARM_TARGETS)) + MORE_LAB_VIEWS
    (eye, target), arm_target = views[view]
    joints = arm_joints(arm_target)
    meshes = tuple(posed_meshes(_robot(), joints, "visual"))
    T = look_at(np.array(eye), np.array(target), np.array([0.0, 0.0, 1.0]))  # upright
    frame = SceneRenderer(scene, meshes, D435).render(T, intrinsics, np.random.default_rng(seed * 7919 + view))
    return LabFrame(
        scene,
        frame.rgb,
        frame.depth_mm.astype(np.float32) / 1000.0,
        np.asarray(frame.object_ids),
        intrinsics,
        T,
        joints,
    )


def _on_object(point_base: np.ndarray, obj: SceneObject) -> bool:
    lo, hi = obj.local_bounds
    local = np.linalg.inv(obj.T_base_object) @ np.append(point_base, 1.0)
    return bool(np.all(local[:3] >= lo - ANCHOR_MARGIN_M) and np.all(local[:3] <= hi + ANCHOR_MARGIN_M))


def found_objects(frame: LabFrame, candidates: tuple[Candidate, ...]) -> dict[str, bool]:
    """Visible object name -> whether a candidate covers COVER_SHARE of it or has its anchor on it."""
    out = {}
    for obj in frame.visible_objects():
        pixels = frame.object_ids == obj.object_id
        n = int(np.count_nonzero(pixels))
        out[obj.name] = any(
            np.count_nonzero(c.mask & pixels) >= COVER_SHARE * n or _on_object(c.anchor_base, obj) for c in candidates
        )
    return out


def robot_share(frame: LabFrame, candidate: Candidate) -> float:
    """Share of a candidate's pixels that show the robot."""
    n = int(np.count_nonzero(candidate.mask))
    return float(np.count_nonzero(candidate.mask & (frame.object_ids == ROBOT_ID))) / n if n else 0.0
