"""The records F_static consumes and produces: its input, one product per stage, the result.

Image-shaped arrays are ``H x W`` in the input image; 3D points are in the optical camera
frame (z forward, x right, y down) unless a name says ``_base``. Label images use 0 for
"none" and ids from 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from types import MappingProxyType
from typing import TYPE_CHECKING, TypeVar

import cv2
import numpy as np

from guider_viz.errors import GuiderVizError
from guider_viz.perception.backends import ImageEvidence, InstanceMasks
from guider_viz.perception.config import PerceptionMode
from guider_viz.types import CameraIntrinsics, Candidate, StageTiming

if TYPE_CHECKING:
    from guider_viz.robot.model import RobotModel

_Product = TypeVar("_Product")

#: The paper's stage names (Table I), in pipeline order.
STAGE_NAMES = (
    "2D->3D point cloud reconstruction",
    "RANSAC plane fitting",
    "HDBSCAN clustering",
    "U2-Net saliency detection",
    "FastSAM filtering",
    "saliency probability fusion",
    "gripper bounding box check",
    "morphological graspability",
    "advanced graspability",
    "refined saliency combination",
    "probability rescaling",
)


class PerceptionInputError(GuiderVizError):
    """The RGB-D input cannot be used (wrong shapes, sizes that disagree, a bad transform)."""


class CameraMount(Enum):
    """Where the camera is: it decides which workspace limits apply (GeometryConfig)."""

    WRIST = "wrist"  # moves with the hand; T_base_camera from TF or forward kinematics
    STATIC = "static"  # fixed in the robot base frame (an external camera)
    UNPOSED = "unposed"  # no camera pose known: T_base_camera is the identity, "base" is the camera


@dataclass(frozen=True)
class PerceptionInput:
    """The data at the trigger time t0: colour, aligned depth, intrinsics, T_base_camera and the robot's joints.

    Depth is copied to float32 metres with NaN, infinities and negatives set to 0 (no data).
    ``joint_positions`` (radians/metres by joint name, at t0) lets the pipeline mask the robot
    out of the image; without them nothing is masked.
    """

    rgb: np.ndarray = field(repr=False)  # HxWx3 uint8
    depth_m: np.ndarray = field(repr=False)  # HxW metres, 0 = no data
    intrinsics: CameraIntrinsics
    T_base_camera: np.ndarray = field(default_factory=lambda: np.eye(4), repr=False)  # base <- optical camera frame
    stamp_ns: int = 0  # t0: the frame's time on the recording's clock (0 when unknown)
    camera_mount: CameraMount | None = None  # None: UNPOSED for the identity pose, else WRIST (the paper's camera)
    joint_positions: Mapping[str, float] | None = None

    def __post_init__(self) -> None:
        rgb, depth = np.asarray(self.rgb), np.asarray(self.depth_m)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PerceptionInputError(f"colour must be HxWx3 uint8, got shape {rgb.shape} {rgb.dtype}")
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise PerceptionInputError(f"depth must be an HxW numeric image, got shape {depth.shape} {depth.dtype}")
        if rgb.shape[:2] != depth.shape:
            raise PerceptionInputError(
                f"colour {rgb.shape[1]}x{rgb.shape[0]} and depth {depth.shape[1]}x{depth.shape[0]} sizes differ"
            )
        if rgb.shape[0] < 8 or rgb.shape[1] < 8:
            raise PerceptionInputError(f"image {rgb.shape[1]}x{rgb.shape[0]} is too small (at least 8x8)")
        k = self.intrinsics
        if (k.width, k.height) != (rgb.shape[1], rgb.shape[0]):
            raise PerceptionInputError(
                f"intrinsics are for {k.width}x{k.height} but the images are {rgb.shape[1]}x{rgb.shape[0]}"
            )
        if not (np.isfinite([k.fx, k.fy, k.cx, k.cy]).all() and k.fx > 0 and k.fy > 0):
            raise PerceptionInputError(f"intrinsics need finite fx, fy > 0 (got fx={k.fx}, fy={k.fy})")
        T = np.asarray(self.T_base_camera, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1]):
            raise PerceptionInputError("T_base_camera must be a finite 4x4 rigid transform")
        if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4) or np.linalg.det(T[:3, :3]) < 0:
            raise PerceptionInputError("T_base_camera's rotation part is not a rotation (orthonormal, det +1)")
        if not isinstance(self.stamp_ns, (int, np.integer)) or isinstance(self.stamp_ns, bool):
            raise PerceptionInputError(f"stamp_ns must be integer nanoseconds, not {self.stamp_ns!r}")
        if self.camera_mount is None:
            object.__setattr__(
                self, "camera_mount", CameraMount.UNPOSED if np.array_equal(T, np.eye(4)) else CameraMount.WRIST
            )
        elif not isinstance(self.camera_mount, CameraMount):
            raise PerceptionInputError(f"camera_mount must be a CameraMount, not {self.camera_mount!r}")
        if self.joint_positions is not None:
            joints = dict(self.joint_positions)
            if not all(
                isinstance(k, str) and isinstance(v, (int, float, np.number)) and np.isfinite(v)
                for k, v in joints.items()
            ):
                raise PerceptionInputError("joint_positions must map joint names to finite numbers")
            object.__setattr__(self, "joint_positions", MappingProxyType({k: float(v) for k, v in joints.items()}))
        clean = depth.astype(np.float32, copy=True)
        clean[~np.isfinite(clean) | (clean < 0)] = 0.0
        object.__setattr__(self, "rgb", np.ascontiguousarray(rgb))
        object.__setattr__(self, "depth_m", clean)
        object.__setattr__(self, "T_base_camera", T)
        object.__setattr__(self, "stamp_ns", int(self.stamp_ns))

    @property
    def mount(self) -> CameraMount:
        """How the camera is mounted: ``camera_mount`` as given, else as decided from the pose (never None)."""
        if self.camera_mount is None:
            raise AssertionError("camera_mount is set when the input is made")
        return self.camera_mount

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_m.shape

    def resized(self, width: int) -> PerceptionInput:
        """This frame at ``width`` pixels wide (colour by area averaging, depth by nearest sample: no
        depth mixed across an edge), intrinsics scaled to match."""
        h, w = self.shape
        height = max(8, int(round(h * width / w)))
        sx, sy = width / w, height / h
        k = self.intrinsics
        intrinsics = CameraIntrinsics(
            width, height, k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5
        )
        rgb = cv2.resize(self.rgb, (width, height), interpolation=cv2.INTER_AREA)
        depth = cv2.resize(self.depth_m, (width, height), interpolation=cv2.INTER_NEAREST)
        return replace(self, rgb=rgb, depth_m=depth, intrinsics=intrinsics)


@dataclass(frozen=True)
class PointCloud:
    """Stage 1: X(u, v) of every pixel with depth, truncated to the workspace and without the robot (P_kept)."""

    points_camera: np.ndarray = field(repr=False)  # HxWx3 float32; NaN where not kept
    kept: np.ndarray = field(repr=False)  # HxW bool: D > 0, inside the workspace, not the robot
    depth_m: np.ndarray = field(repr=False)  # HxW float32 truncated depth, 0 where not kept
    workspace: str  # the limits applied, in words (for messages)
    robot: np.ndarray = field(repr=False)  # HxW bool: pixels showing the robot (removed from kept)
    pixel_solid_angle: float = 0.0  # 1 / (fx fy): a pixel facing the camera at depth z covers z^2 times this

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.kept))

    def points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) kept points, all of them or those under ``mask`` (row-major pixel order)."""
        return self.points_camera[self.kept if mask is None else (mask & self.kept)]


@dataclass(frozen=True)
class SupportPlane:
    """n^T X + d = 0 in the camera frame; n is a unit vector pointing to the camera's side (d > 0)."""

    normal: np.ndarray  # (3,)
    offset_m: float  # d: the camera's distance from the plane
    inlier_count: int  # kept points within the RANSAC distance
    inlier_share: float  # inlier_count / kept points
    inlier_distance_m: float  # the RANSAC distance used

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of (..., 3) points; positive on the camera's side."""
        p, n = points, self.normal
        return p[..., 0] * n[0] + p[..., 1] * n[1] + p[..., 2] * n[2] + self.offset_m

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Two unit vectors spanning the plane (with the normal, a right-handed frame)."""
        n = self.normal
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)

    def in_plane(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) coordinates of (N, 3) points projected on the plane, in the :meth:`basis`."""
        basis = np.stack(self.basis()).astype(points.dtype)
        out = np.empty((len(points), 2), points.dtype)
        for k in range(2):  # elementwise, no BLAS threads: einsum's sums, a third of its time
            out[:, k] = points[:, 0] * basis[k, 0] + points[:, 1] * basis[k, 1] + points[:, 2] * basis[k, 2]
        return out


@dataclass(frozen=True)
class PlaneFit:
    """Stage 2: the support planes, the signed distance delta(u, v) and the clearance mask M.

    ``plane`` is the main support (``supports[0]``); delta is each pixel's height over the
    support it stands on (``support_labels``), or over the main support where it stands on none.
    """

    plane: SupportPlane | None  # None: no plane with enough inliers
    supports: tuple[SupportPlane, ...]  # every support plane, the main one first
    distance_m: np.ndarray = field(repr=False)  # HxW float32 signed delta; NaN where not kept or no plane
    clearance_mask: np.ndarray = field(repr=False)  # M: HxW bool, delta >= tau (and the noise floor) over a support
    inliers: np.ndarray = field(repr=False)  # HxW bool, |delta| within the RANSAC distance of some support
    support_labels: np.ndarray = field(repr=False)  # HxW int8: support index + 1 each pixel stands over, 0 none
    clearance_m: float  # tau


@dataclass(frozen=True)
class Clusters:
    """Stage 3: HDBSCAN clusters of the voxelised off-plane points, mapped back to pixels."""

    labels: np.ndarray = field(repr=False)  # HxW int32: 0 none/noise, k = cluster k
    count: int
    voxel_m: float  # the voxel edge actually used
    voxel_centres: np.ndarray = field(repr=False)  # (V, 3) camera frame
    voxel_labels: np.ndarray = field(repr=False)  # (V,) int32, 0 = noise
    touching: tuple[tuple[int, int], ...]  # cluster pairs (a < b) whose voxels are neighbours: one surface, or touching


@dataclass(frozen=True)
class SaliencyMaps:
    """Stage 4: S(u, v) in [0, 1] and S' = S * M."""

    saliency: np.ndarray = field(repr=False)  # HxW float32
    cleared: np.ndarray = field(repr=False)  # HxW float32
    backend: str


Box = tuple[slice, slice]  # rows, columns of an image region


def footprint_m2(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Surface each pixel covers, facing the camera at its depth: (z / fx) * (z / fy) square metres."""
    return depth_m * depth_m / np.float32(intrinsics.fx * intrinsics.fy)


def bounding_box(mask: np.ndarray) -> Box | None:
    """The smallest box holding every set pixel of ``mask`` (None when it is empty)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def grow_box(box: Box, pad: int, shape: tuple[int, ...]) -> Box:
    """``box`` grown by ``pad`` pixels on every side, clipped to an image of ``shape``."""
    return (
        slice(max(0, box[0].start - pad), min(shape[0], box[0].stop + pad)),
        slice(max(0, box[1].start - pad), min(shape[1], box[1].stop + pad)),
    )


@dataclass(frozen=True)
class ObjectMasks:
    """Stage 5: raw instance masks F, the kept parts F' = F * M and the objects they form.

    A *part* is one kept (possibly split) mask; an *object* groups parts on one 3D cluster
    (or is a single part when masks are not merged).
    """

    raw: InstanceMasks  # F, as the backend returned it
    parts: np.ndarray = field(repr=False)  # (J, H, W) bool: F' of the kept masks
    part_objects: np.ndarray = field(repr=False)  # (J,) int32: object id of each part
    part_labels: np.ndarray = field(repr=False)  # HxW int32: part index + 1 (smaller parts on top)
    labels: np.ndarray = field(repr=False)  # HxW int32: object id
    object_clusters: np.ndarray = field(repr=False)  # (K,) int32: 3D cluster of object k + 1 (0: none)
    object_scores: np.ndarray = field(repr=False)  # (K,) float32
    part_boxes: tuple[Box, ...]  # a box holding each part

    @property
    def count(self) -> int:
        return len(self.object_clusters)

    @property
    def object_ids(self) -> tuple[int, ...]:
        return tuple(range(1, self.count + 1))

    def object_box(self, object_id: int) -> Box:
        """A box holding every part of object ``object_id``."""
        boxes = [b for b, o in zip(self.part_boxes, self.part_objects) if o == object_id]
        return (
            slice(min(b[0].start for b in boxes), max(b[0].stop for b in boxes)),
            slice(min(b[1].start for b in boxes), max(b[1].stop for b in boxes)),
        )


@dataclass(frozen=True)
class FusedMap:
    """Stage 6: P = Psi(S', F', clusters), hard-gated by M."""

    probability: np.ndarray = field(repr=False)  # HxW float32 in [0, 1]


@dataclass(frozen=True)
class GripperCheck:
    """Stage 7, one object: its extents on the plane and whether the open hand can enclose it."""

    object_id: int
    length_m: float  # long side of the minimum-area rectangle of its points on the plane
    width_m: float  # short side
    height_m: float  # 95th percentile of its height above the plane
    encloses: bool  # width fits between the open fingers (with the margin)


@dataclass(frozen=True)
class MorphGraspability:
    """Stage 8: the pixels of each part that the fingers can pinch, at the fingers' scale."""

    mask: np.ndarray = field(repr=False)  # HxW bool
    raised: np.ndarray = field(repr=False)  # HxW bool: of those, features rising above a part too wide to enclose


@dataclass(frozen=True)
class GraspRectangle:
    """One feasible pinch: an oriented rectangle (opening x finger width) centred on a part."""

    object_id: int
    center_uv: tuple[float, float]  # pixel centre of the jaws' midpoint
    angle_rad: float  # closing direction in the image, from +u towards +v
    opening_px: float  # rectangle length: the open hand, along the closing direction
    finger_px: float  # rectangle width: the finger pad
    part_width_m: float  # width of the part between the jaws
    score: float  # in (0, 1]: larger with more clearance left between part and fingers

    def corners_uv(self) -> np.ndarray:
        """(4, 2) pixel corners, in order around the rectangle."""
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        along, across = np.array([c, s]) * self.opening_px / 2, np.array([-s, c]) * self.finger_px / 2
        centre = np.asarray(self.center_uv)
        return np.array(
            [centre - along - across, centre + along - across, centre + along + across, centre - along + across]
        )


@dataclass(frozen=True)
class AdvancedGraspability:
    """Stage 9: the advanced rectangle mask A_rect and the kept grasp rectangles."""

    rect_mask: np.ndarray = field(repr=False)  # HxW bool: part pixels inside some feasible rectangle
    rectangles: tuple[GraspRectangle, ...]


@dataclass(frozen=True)
class RefinedMap:
    """Stage 10: G = closing(A_rect) and the map candidates come from (P * G, or P by graspability)."""

    grasp_mask: np.ndarray = field(repr=False)  # G: HxW bool
    probability: np.ndarray = field(repr=False)  # P_grasp (Grasping Mode) or graspability-weighted P (Object Mode)


@dataclass(frozen=True)
class CandidateSet:
    """Stage 11: the candidates with p_k(t0) summing to 1, their regions, or why there are none."""

    candidates: tuple[Candidate, ...]
    region_labels: np.ndarray = field(repr=False)  # HxW int32: candidate_id per pixel
    reason: str | None  # why there are no candidates (None when there are)


def make_evidence(inp: PerceptionInput, cloud: PointCloud, plane: PlaneFit) -> ImageEvidence:
    """What the 2D backends see: the frame, truncated depth and the plane geometry."""
    return ImageEvidence(inp.rgb, cloud.depth_m, plane.distance_m, plane.clearance_mask)


@dataclass(frozen=True)
class PipelineState:
    """The products so far while the stages run; each stage fills in its own field."""

    input: PerceptionInput
    mode: PerceptionMode
    cloud: PointCloud | None = None
    plane: PlaneFit | None = None
    clusters: Clusters | None = None
    saliency: SaliencyMaps | None = None
    objects: ObjectMasks | None = None
    fused: FusedMap | None = None
    gripper: tuple[GripperCheck, ...] | None = None
    morphological: MorphGraspability | None = None
    advanced: AdvancedGraspability | None = None
    refined: RefinedMap | None = None
    candidates: CandidateSet | None = None
    robot: RobotModel | None = None  # the self-filter's robot for this frame (None: the pipeline's own)


def need(value: _Product | None, name: str) -> _Product:
    """``value`` when an earlier stage produced it; a clear error when stages run out of order."""
    if value is None:
        raise RuntimeError(f"stage needs {name}, which an earlier stage produces")
    return value


@dataclass(frozen=True)
class PerceptionResult:
    """Everything F_static produced for one frame, with the time each stage took.

    ``input`` and every product are at the working resolution; ``source`` is the frame as given
    (the same as ``input`` when it was not scaled) and the candidates are on its pixels.
    """

    input: PerceptionInput
    mode: PerceptionMode
    cloud: PointCloud
    plane: PlaneFit
    clusters: Clusters
    saliency: SaliencyMaps
    objects: ObjectMasks
    fused: FusedMap
    gripper: tuple[GripperCheck, ...]
    morphological: MorphGraspability
    advanced: AdvancedGraspability
    refined: RefinedMap
    candidate_set: CandidateSet
    timings: tuple[StageTiming, ...]
    source: PerceptionInput | None = None  # None: the same as ``input``

    def __post_init__(self) -> None:
        if self.source is None:
            object.__setattr__(self, "source", self.input)

    @classmethod
    def from_state(cls, state: PipelineState, timings: tuple[StageTiming, ...]) -> PerceptionResult:
        values = {f.name: getattr(state, f.name) for f in fields(PipelineState) if f.name != "robot"}
        values["candidate_set"] = values.pop("candidates")
        missing = [name for name, value in values.items() if value is None]
        if missing:
            raise RuntimeError(f"pipeline finished without {', '.join(missing)}")
        return cls(**values, timings=timings)

    @property
    def candidates(self) -> tuple[Candidate, ...]:
        return self.candidate_set.candidates

    @property
    def source_scale(self) -> float:
        """Source pixels per working-resolution pixel (1.0 when the frame was not scaled)."""
        return (self.source or self.input).shape[1] / self.input.shape[1]

    def at_source(self, image: np.ndarray) -> np.ndarray:
        """A working-resolution HxW(xC) product on the source frame's pixels (nearest neighbour, any dtype)."""
        (h, w), (ih, iw) = (self.source or self.input).shape, self.input.shape
        if (h, w) == (ih, iw):
            return image
        rows = np.minimum(((np.arange(h) + 0.5) * ih / h).astype(np.int64), ih - 1)
        cols = np.minimum(((np.arange(w) + 0.5) * iw / w).astype(np.int64), iw - 1)
        return image[rows][:, cols]

    @property
    def reason(self) -> str | None:
        return self.candidate_set.reason

    @property
    def total_seconds(self) -> float:
        return sum(t.seconds for t in self.timings)
