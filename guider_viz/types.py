"""Typed records that flow between the stages. Times are integer nanoseconds."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels (no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(u, v)`` of Nx3 points in the optical camera frame."""
        p = np.asarray(points_camera, dtype=float)
        z = p[:, 2]
        return np.column_stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy])


@dataclass(frozen=True)
class ColorImage:
    """An RGB image (HxWx3 uint8) stamped in nanoseconds."""

    stamp_ns: int
    rgb: np.ndarray
    frame_id: str = ""


@dataclass(frozen=True)
class DepthImage:
    """A depth image in metres (HxW float32, 0 where invalid) stamped in nanoseconds."""

    stamp_ns: int
    depth_m: np.ndarray
    frame_id: str = ""


@dataclass(frozen=True)
class RGBDFrame:
    """A colour image paired with the aligned depth image nearest in time."""

    color: ColorImage
    depth: DepthImage
    intrinsics: CameraIntrinsics | None

    @property
    def stamp_ns(self) -> int:
        return self.color.stamp_ns


@dataclass(frozen=True)
class JointState:
    """Joint positions (radians or metres) by name at one time."""

    stamp_ns: int
    names: tuple[str, ...]
    positions: np.ndarray

    def as_dict(self) -> dict[str, float]:
        return {n: float(p) for n, p in zip(self.names, self.positions)}


@dataclass(frozen=True)
class StampedTransform:
    """``T_parent_child`` (4x4) at ``stamp_ns``, as carried by one TF entry."""

    stamp_ns: int
    parent: str
    child: str
    T_parent_child: np.ndarray = field(repr=False)


class CandidateKind(str, Enum):
    """What a candidate stands for: a whole object (Object Mode) or one feasible grasp region (Grasping Mode)."""

    OBJECT = "object"
    GRASP_REGION = "grasp_region"


@dataclass(frozen=True)
class Candidate:
    """One retained candidate o_k of a step, fixed for the whole evolving phase.

    ``object_id`` names the object hypothesis the candidate belongs to (a grasp
    region knows its object; an object candidate is its own object). Points are
    in the robot base frame at the trigger time.
    """

    candidate_id: int
    kind: CandidateKind
    object_id: int
    mask: np.ndarray = field(repr=False)  # HxW bool, in the trigger frame's image
    points_base: np.ndarray = field(repr=False)  # (M, 3) metres
    anchor_base: np.ndarray = field(repr=False)  # (3,) grasp centre c_k
    approach_base: np.ndarray = field(repr=False)  # (3,) unit approach axis
    grasp_width_m: float
    probability: float  # p_k(t0); the candidates of a step sum to 1


@dataclass(frozen=True)
class StageTiming:
    """Wall time of one pipeline stage, under the paper's stage name (and the process's CPU time in it, all threads)."""

    name: str
    seconds: float
    cpu_seconds: float = 0.0


@dataclass(frozen=True)
class BeliefTrace:
    """Probabilities of a step's candidates over time: ``probabilities[i, k]`` = p_k(times_ns[i])."""

    candidate_ids: tuple[int, ...]
    times_ns: np.ndarray = field(repr=False)  # (T,) int64
    probabilities: np.ndarray = field(repr=False)  # (T, N) float64, rows sum to 1

    @property
    def predictions(self) -> np.ndarray:
        """Index (into ``candidate_ids``) of the most probable candidate at each time."""
        return np.argmax(self.probabilities, axis=1)
