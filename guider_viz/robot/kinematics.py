"""Fast forward kinematics, geometric Jacobian and damped-least-squares IK of a serial chain.

The chain is extracted once from a URDF (see :mod:`guider_viz.robot.model`); each call
is then a handful of batched numpy products, with no scene graph or per-joint Python
objects involved. Frames follow the ``T_target_source`` convention of
:mod:`guider_viz.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from guider_viz.robot.model import RobotModel


_EYE6 = np.eye(6)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class KinematicChain:
    """The actuated joints from a base link to a tip link, with fixed joints folded in.

    ``origins[i]`` is the fixed transform from the child frame of actuated joint
    ``i - 1`` (the base link for ``i = 0``) to the frame of joint ``i`` (the URDF joint
    origin, preceded by every fixed joint in between); ``T_last_tip`` is the fixed
    transform from the child frame of the last actuated joint to the tip link. Revolute
    and prismatic joints move about / along their unit ``axes`` given in the joint frame.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        origins: np.ndarray,
        axes: np.ndarray,
        revolute: Sequence[bool],
        T_last_tip: np.ndarray,
    ) -> None:
        n = len(joint_names)
        self.joint_names = tuple(joint_names)
        self.origins = np.asarray(origins, dtype=float).reshape(n, 4, 4)
        axes = np.asarray(axes, dtype=float).reshape(n, 3)
        self.axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        self.revolute = np.asarray(revolute, dtype=bool).reshape(n)
        self.T_last_tip = np.asarray(T_last_tip, dtype=float).reshape(4, 4)
        # A joint's local transform is origin @ M(q) with M(q) = I + sin(q) K + (1 - cos(q)) K^2
        # + q P: Rodrigues' formula about the axis for a revolute joint (where P = 0), a shift
        # along the axis for a prismatic one (where K = 0). The products with the origin are
        # taken once here, so a call costs three scaled sums over all joints at once.
        K = np.zeros((n, 4, 4))
        P = np.zeros((n, 4, 4))
        for i in range(n):
            if self.revolute[i]:
                K[i, :3, :3] = _skew(self.axes[i])
            else:
                P[i, :3, 3] = self.axes[i]
        self._OK = self.origins @ K
        self._OK2 = self.origins @ K @ K
        self._OP = self.origins @ P if not self.revolute.all() else None

    def _local_transforms(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        local = self.origins + np.sin(q)[:, None, None] * self._OK + (1.0 - np.cos(q))[:, None, None] * self._OK2
        if self._OP is not None:
            local += q[:, None, None] * self._OP
        return local

    def joint_frames(self, q: np.ndarray) -> np.ndarray:
        """``T_base_child`` of the child frame of every actuated joint, shape ``(n, 4, 4)``."""
        local = self._local_transforms(q)
        out = np.empty_like(local)
        T = out[0] = local[0]
        for i in range(1, len(local)):
            T = out[i] = T @ local[i]
        return out

    def tip_pose(self, q: np.ndarray, T_tip_point: np.ndarray | None = None) -> np.ndarray:
        """``T_base_tip`` for joint positions ``q``, or ``T_base_point`` with ``T_tip_point`` appended."""
        local = self._local_transforms(q)
        T = local[0]
        for i in range(1, len(local)):
            T = T @ local[i]
        T = T @ self.T_last_tip
        return T if T_tip_point is None else T @ T_tip_point

    def pose_and_jacobian(self, q: np.ndarray, T_tip_point: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``T_base_point`` and its ``(6, n)`` geometric Jacobian in the base frame.

        The point is the tip, or ``T_tip_point`` relative to it. Rows 0-2 map joint
        velocities to the point's linear velocity, rows 3-5 to the angular velocity,
        both expressed in the base frame.
        """
        frames = self.joint_frames(q)
        T = frames[-1] @ self.T_last_tip
        if T_tip_point is not None:
            T = T @ T_tip_point
        z = (frames[:, :3, :3] @ self.axes[:, :, None])[:, :, 0].T
        d = (T[:3, 3] - frames[:, :3, 3]).T
        J = np.empty((6, len(frames)))
        # Linear rows z x d, written out (np.cross is slow on small arrays); angular rows z.
        J[0] = z[1] * d[2] - z[2] * d[1]
        J[1] = z[2] * d[0] - z[0] * d[2]
        J[2] = z[0] * d[1] - z[1] * d[0]
        J[3:] = z
        if self._OP is not None:
            prismatic = ~self.revolute
            J[:3, prismatic] = z[:, prismatic]
            J[3:, prismatic] = 0.0
        return T, J


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle in ``[0, pi]``) of a 3x3 rotation matrix."""
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sin_angle = math.sqrt(float(v @ v))
    cos_angle = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    angle = math.atan2(sin_angle, cos_angle)
    if cos_angle > -0.99:
        return v * (angle / sin_angle) if sin_angle > 1e-12 else v
    # Near pi the skew part vanishes: take the axis from the symmetric part instead.
    # (R + R^T) / 2 - cos(angle) I = (1 - cos(angle)) axis axis^T.
    S = 0.5 * (R + R.T) - cos_angle * np.eye(3)
    column = S[:, int(np.argmax(np.diag(S)))]
    axis = column / np.linalg.norm(column)
    if axis @ v < 0:
        axis = -axis
    return axis * angle


def pose_error(T_target: np.ndarray, T_current: np.ndarray) -> np.ndarray:
    """6-vector ``(target - current position, rotation vector of R_target R_current^T)`` in the base frame."""
    err = np.empty(6)
    err[:3] = T_target[:3, 3] - T_current[:3, 3]
    err[3:] = rotation_log(T_target[:3, :3] @ T_current[:3, :3].T)
    return err


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`: the joint positions reached and how close the TCP got."""

    q: np.ndarray
    converged: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int


def solve_ik(
    model: RobotModel,
    T_base_tcp_target: np.ndarray,
    q_seed: np.ndarray,
    *,
    max_iterations: int = 50,
    position_tolerance_m: float = 1e-4,
    rotation_tolerance_rad: float = 1e-3,
    orientation_weight: float = 0.3,
    null_space_gain: float = 0.05,
    q_rest: np.ndarray | None = None,
) -> IKResult:
    """Arm joint positions that put the TCP at ``T_base_tcp_target``, starting from ``q_seed``.

    Levenberg-Marquardt damped least squares on the 6-D pose error, with rotation
    errors (radians) weighted by ``orientation_weight`` (metres per radian) against
    position errors. The damping shrinks after a step that lowers the error and grows
    after one that does not (which is then rejected). Joint positions are clipped to
    the model's limits after every step, and a mild pull of ``null_space_gain`` towards
    ``q_rest`` (default: the seed) is projected into the Jacobian's null space so the
    redundant joint does not drift. ``iterations`` counts the steps tried, accepted or
    rejected; it is 0 when the seed already meets the tolerances. An unreachable target
    returns the closest configuration found with ``converged=False``.
    """
    chain = model.chain
    T_hand_tcp = model.T_hand_tcp
    lower, upper = model.arm_lower_limits, model.arm_upper_limits
    q = np.clip(np.asarray(q_seed, dtype=float), lower, upper)
    rest = q.copy() if q_rest is None else np.asarray(q_rest, dtype=float)
    weights = np.array([1.0, 1.0, 1.0, orientation_weight, orientation_weight, orientation_weight])
    weights2 = weights * weights

    err = pose_error(T_base_tcp_target, chain.tip_pose(q, T_hand_tcp))
    cost = float(err @ (weights2 * err))
    J = None  # the Jacobian at q, computed when a step is to be taken from q
    damping = 1e-6
    iterations = 0
    while True:
        pos_err = math.sqrt(float(err[:3] @ err[:3]))
        rot_err = math.sqrt(float(err[3:] @ err[3:]))
        converged = pos_err <= position_tolerance_m and rot_err <= rotation_tolerance_rad
        if converged or iterations >= max_iterations:
            return IKResult(q, converged, pos_err, rot_err, iterations)
        iterations += 1
        if J is None:
            J = weights[:, None] * chain.pose_and_jacobian(q, T_hand_tcp)[1]
        pull = null_space_gain * (rest - q)
        # dq = J# r + (I - J# J) pull, with the damped pseudo-inverse J# = J^T (J J^T + l I)^-1.
        y = np.linalg.solve(J @ J.T + damping * _EYE6, np.column_stack([weights * err, J @ pull]))
        q_new = np.minimum(np.maximum(q + J.T @ (y[:, 0] - y[:, 1]) + pull, lower), upper)
        err_new = pose_error(T_base_tcp_target, chain.tip_pose(q_new, T_hand_tcp))
        cost_new = float(err_new @ (weights2 * err_new))
        if cost_new < cost:
            q, err, cost, J = q_new, err_new, cost_new, None
            damping = max(damping * 0.1, 1e-9)
        else:
            damping = min(damping * 10.0, 1e3)
