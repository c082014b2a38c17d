"""Typed records that flow between the stages. Times are integer nanoseconds."""

from __future__ import annotations

from dataclasses import dataclass, field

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
class JoyEvent:
    """One sensor_msgs/Joy sample: axes and button states."""

    stamp_ns: int
    axes: tuple[float, ...]
    buttons: tuple[int, ...]


@dataclass(frozen=True)
class StampedTransform:
    """``T_parent_child`` (4x4) at ``stamp_ns``, as carried by one TF entry."""

    stamp_ns: int
    parent: str
    child: str
    T_parent_child: np.ndarray = field(repr=False)
