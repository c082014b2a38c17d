"""A robot arm loaded from URDF: joints, limits, link poses and the hand / TCP / camera frames.

yourdfpy parses the URDF (and loads the meshes for display); kinematics never touches
its scene graph but runs on a :class:`~guider_viz.robot.kinematics.KinematicChain`
extracted once at load time. The constants describe the Franka Panda with its
standard hand and a wrist-mounted Intel RealSense D405.
"""

from __future__ import annotations

import io
import math
import os
import xml.etree.ElementTree as ElementTree
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pybullet_data

from guider_viz.errors import RobotModelError
from guider_viz.geometry import make_transform
from guider_viz.robot.kinematics import KinematicChain

if TYPE_CHECKING:
    import yourdfpy

# The grasp centre (between the fingertip pads) of the Franka hand lies 0.1034 m along
# the hand's +z axis from the hand frame `panda_hand`; T_hand_tcp = translate(0, 0, 0.1034)
# as in franka_description's `panda_hand_tcp`. In the pybullet Panda URDF `panda_hand` sits
# where it does in franka_description: at the flange `panda_link8` (0.107 m beyond
# panda_link7), rotated -45 degrees about z, z pointing along the fingers and the fingers
# sliding along +-y; the finger frames are 0.0584 m out along z and the finger meshes reach
# 0.112 m, so 0.1034 is on the pads. (That URDF's own `panda_grasptarget` link is at 0.105.)
PANDA_TCP_OFFSET_M = 0.1034

# franka_ros / MoveIt "ready" configuration of panda_joint1..7 (radians): hand pointing
# straight down about 0.59 m above the base, 0.31 m in front of it.
PANDA_READY_POSE = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)

# Largest distance between the Franka hand's fingers (each finger travels 0.04 m).
PANDA_MAX_OPENING_M = 0.08

# Where the wrist D405 sits: optical frame (z forward, x right, y down) 0.06 m off the hand
# axis on the hand's -x side and 0.035 m along the hand's +z, i.e. beside the hand body
# (which spans x = +-0.0315, z = -0.026..0.066 in the hand frame; the fingers open along y,
# so they never sweep across the lens). On the Panda at the ready pose hand -x points back
# towards the robot base. The lens looks along the hand's +z (where the fingers point),
# tilted 12 degrees towards the hand axis about the camera x axis, so the optical axis
# crosses the hand axis 0.21 m beyond the TCP: the grasp region 0.1-0.4 m in front of the
# fingers is near the image centre and the fingertips appear at the bottom edge of a
# D405's 58 degree vertical field of view (image down = hand +x, towards the axis; image
# right = hand -y).
_CAMERA_TILT_RAD = math.radians(12.0)
DEFAULT_T_HAND_CAMERA = make_transform(
    np.column_stack(
        [
            [0.0, -1.0, 0.0],
            [math.cos(_CAMERA_TILT_RAD), 0.0, -math.sin(_CAMERA_TILT_RAD)],
            [math.sin(_CAMERA_TILT_RAD), 0.0, math.cos(_CAMERA_TILT_RAD)],
        ]
    ),
    np.array([-0.06, 0.0, 0.035]),
)
DEFAULT_T_HAND_CAMERA.setflags(write=False)

_T_HAND_TCP = make_transform(np.eye(3), np.array([0.0, 0.0, PANDA_TCP_OFFSET_M]))
_T_HAND_TCP.setflags(write=False)

_MOVING_JOINT_TYPES = ("revolute", "continuous", "prismatic")


def panda_urdf_path() -> Path:
    """Path of the Franka Panda URDF (with meshes) that ships in the pybullet wheel."""
    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def resolve_mesh_path(filename: str, root: Path) -> Path:
    """File a URDF mesh reference points to, looking for ``package://`` packages around ``root``.

    ``package://pkg/rest`` is looked up as ``A/rest`` for a folder ``A`` named ``pkg``
    and as ``A/pkg/rest`` and ``A/rest``, for ``A`` = ``root`` and its three nearest
    parents, in that order (pybullet writes ``package://meshes/...`` meaning the folder
    ``meshes`` next to the URDF; ROS writes ``package://franka_description/meshes/...``).
    ``file://`` and absolute paths are taken as they are, other relative paths against
    ``root``. When nothing exists the first candidate is returned.
    """
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://") :].partition("/")
        candidates: list[Path] = []
        for folder in [root, *list(root.parents)[:3]]:
            if folder.name == package:
                candidates.append(folder / rest)
            candidates += [folder / package / rest, folder / rest]
        return next((c for c in candidates if c.is_file()), candidates[0])
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    path = Path(filename)
    return path if path.is_absolute() else root / path


def make_filename_handler(root: Path) -> Callable[[str], str]:
    """A yourdfpy ``filename_handler`` resolving mesh references with :func:`resolve_mesh_path`."""

    def handler(fname: str) -> str:
        return str(resolve_mesh_path(fname, root))

    return handler


def _joint_motion(joint_type: str, axis: np.ndarray, q: float) -> np.ndarray:
    """4x4 motion of a moving joint at position ``q`` (rotation about / shift along ``axis``)."""
    M = np.eye(4)
    if joint_type == "prismatic":
        M[:3, 3] = q * axis
    else:
        K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        M[:3, :3] += math.sin(q) * K + (1.0 - math.cos(q)) * (K @ K)
    return M


def _root_link(robot: yourdfpy.Robot, source: str) -> str:
    """The one root link of a parsed URDF, after checking that its joints form a tree."""
    links = {link.name for link in robot.links}
    for j in robot.joints:
        for end in (j.parent, j.child):
            if end not in links:
                raise RobotModelError(f"{source}: joint {j.name!r} refers to unknown link {end!r}")
    children = [j.child for j in robot.joints]
    twice = sorted({c for c in children if children.count(c) > 1})
    if twice:
        raise RobotModelError(f"{source}: links with more than one parent joint: {twice}")
    roots = [link.name for link in robot.links if link.name not in children]
    if len(roots) != 1:
        raise RobotModelError(f"{source}: URDF must have exactly one root link, found {roots}")
    return roots[0]


@dataclass(frozen=True)
class _TreeJoint:
    """A URDF joint as :meth:`RobotModel.link_poses` walks it (parents before children)."""

    name: str
    parent: str
    child: str
    origin: np.ndarray
    moving: bool
    joint_type: str
    axis: np.ndarray


class RobotModel:
    """A URDF robot arm with a hand: joint names and limits, fast FK / Jacobian, link poses.

    ``base_link`` is the URDF root; the arm joints are the moving joints from there to
    ``hand_link`` and the finger joints the prismatic joints below the hand. Arm joint
    positions ``q`` are arrays in ``arm_joint_names`` order. Poses ``T_base_*`` are in the
    base link frame. Joint limits are the URDF ``<limit>`` values (the pybullet Panda's are
    slightly wider than the real arm's, which that URDF gives as ``safety_controller``
    soft limits); continuous joints get infinite limits.
    """

    def __init__(
        self,
        urdf: yourdfpy.URDF,
        *,
        source: str,
        hand_link: str | None = None,
        missing_meshes: tuple[str, ...] = (),
    ) -> None:
        self.urdf = urdf
        self.source = source
        self.missing_meshes = missing_meshes
        robot = urdf.robot
        self.link_names = tuple(link.name for link in robot.links)
        self.base_link = _root_link(robot, source)
        self.hand_link = self._find_hand_link(hand_link)
        self.T_hand_tcp = _T_HAND_TCP
        self._tree = self._walk_tree()
        self._joints = {j.name: j for j in robot.joints}

        self.chain = self._extract_chain()
        self.arm_joint_names = self.chain.joint_names
        self.arm_lower_limits, self.arm_upper_limits = self._limits(self.arm_joint_names)
        below_hand = self._links_below(self.hand_link)
        self.finger_joint_names = tuple(
            j.name for j in robot.joints if j.type == "prismatic" and j.parent in below_hand
        )
        self.finger_lower_limits, self.finger_upper_limits = self._limits(self.finger_joint_names)

        ready = PANDA_READY_POSE if len(self.arm_joint_names) == 7 else (0.0,) * len(self.arm_joint_names)
        self.ready_pose = np.clip(np.array(ready, dtype=float), self.arm_lower_limits, self.arm_upper_limits)
        self.ready_pose.setflags(write=False)
        self.default_positions: dict[str, float] = {}
        for j in robot.joints:
            if j.type in _MOVING_JOINT_TYPES:
                lo, hi = self._limits((j.name,))
                self.default_positions[j.name] = float(np.clip(0.0, lo[0], hi[0]))
        self.default_positions.update(zip(self.arm_joint_names, map(float, self.ready_pose)))
        self._mimic = {j.name: j.mimic for j in robot.joints if j.mimic is not None}

    # -- construction ---------------------------------------------------------------

    @classmethod
    def panda(cls, *, load_meshes: bool = True) -> RobotModel:
        """The Franka Panda with hand from the pybullet wheel."""
        return cls.from_urdf_path(panda_urdf_path(), load_meshes=load_meshes)

    @classmethod
    def from_urdf_path(cls, path: str | Path, *, load_meshes: bool = True, hand_link: str | None = None) -> RobotModel:
        """Load a URDF file; meshes are resolved around the file's folder."""
        path = Path(path)
        if not path.is_file():
            raise RobotModelError(f"{path}: no such URDF file")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise RobotModelError(f"{path}: cannot read URDF: {exc.strerror or exc}") from exc
        return cls._load(data, str(path), path.parent, load_meshes, hand_link)

    @classmethod
    def from_urdf_string(
        cls,
        xml_text: str,
        mesh_root: Path | None = None,
        *,
        load_meshes: bool = True,
        hand_link: str | None = None,
        source: str = "<robot_description>",
    ) -> RobotModel:
        """Load a URDF text (e.g. a recorded ``robot_description``); meshes only if ``mesh_root`` is given.

        ``source`` names the text in error messages (e.g. the recording and topic).
        """
        root = None if mesh_root is None else Path(mesh_root)
        return cls._load(xml_text.encode("utf-8"), source, root, load_meshes and root is not None, hand_link)

    @classmethod
    def _load(
        cls, data: bytes, source: str, mesh_root: Path | None, load_meshes: bool, hand_link: str | None
    ) -> RobotModel:
        try:
            tag = ElementTree.fromstring(data).tag.rpartition("}")[2]
        except ElementTree.ParseError as exc:
            raise RobotModelError(f"{source}: invalid URDF XML: {exc}") from exc
        if tag != "robot":
            raise RobotModelError(f"{source}: not a URDF: root element is <{tag}>, not <robot>")
        # Without a mesh root, mesh references are kept as written (nothing is loaded from them).
        import yourdfpy  # with trimesh about 0.7 s: only when a URDF is parsed

        handler = yourdfpy.filename_handler_null if mesh_root is None else make_filename_handler(mesh_root)
        try:
            robot = yourdfpy.URDF.load(io.BytesIO(data), build_scene_graph=False, load_meshes=False).robot
            _root_link(robot, source)  # before yourdfpy builds its scene graph, which fails obscurely
            urdf = yourdfpy.URDF(robot=robot, load_meshes=load_meshes, filename_handler=handler)
        except RobotModelError:
            raise
        except Exception as exc:  # yourdfpy raises anything from KeyError to TypeError on bad input
            raise RobotModelError(f"{source}: cannot load URDF: {type(exc).__name__}: {exc}") from exc
        missing: tuple[str, ...] = ()
        if load_meshes:
            missing = tuple(
                v.geometry.mesh.filename
                for link in urdf.robot.links
                for v in link.visuals
                if v.geometry is not None
                and v.geometry.mesh is not None
                and not os.path.isfile(handler(v.geometry.mesh.filename))
            )
        return cls(urdf, source=source, hand_link=hand_link, missing_meshes=missing)

    def _find_hand_link(self, hand_link: str | None) -> str:
        if hand_link is not None:
            if hand_link not in self.link_names:
                raise RobotModelError(f"{self.source}: no link named {hand_link!r}")
            return hand_link
        if "panda_hand" in self.link_names:
            return "panda_hand"
        hands = [name for name in self.link_names if name.endswith("hand")]
        if len(hands) != 1:
            raise RobotModelError(
                f"{self.source}: cannot tell the hand link (links ending in 'hand': {hands}); pass hand_link"
            )
        return hands[0]

    def _walk_tree(self) -> tuple[_TreeJoint, ...]:
        by_parent: dict[str, list] = {}
        for j in self.urdf.robot.joints:
            by_parent.setdefault(j.parent, []).append(j)
        order: list[_TreeJoint] = []
        stack = [self.base_link]
        while stack:
            for j in by_parent.get(stack.pop(), []):
                origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
                axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
                moving = j.type in _MOVING_JOINT_TYPES
                if moving:
                    axis = axis / np.linalg.norm(axis)
                order.append(_TreeJoint(j.name, j.parent, j.child, origin, moving, j.type, axis))
                stack.append(j.child)
        unreached = sorted(set(self.link_names) - {self.base_link} - {j.child for j in order})
        if unreached:
            raise RobotModelError(f"{self.source}: links not connected to {self.base_link!r}: {unreached}")
        return tuple(order)

    def _links_below(self, link: str) -> set[str]:
        below = {link}
        for j in self._tree:
            if j.parent in below:
                below.add(j.child)
        return below

    def _extract_chain(self) -> KinematicChain:
        by_child = {j.child: j for j in self._tree}
        path: list[_TreeJoint] = []
        link = self.hand_link
        while link != self.base_link:
            path.append(by_child[link])
            link = by_child[link].parent
        mimics = {j.name for j in self.urdf.robot.joints if j.mimic is not None}
        names, origins, axes, revolute = [], [], [], []
        pending = np.eye(4)
        for j in reversed(path):
            if j.moving and j.name not in mimics:
                names.append(j.name)
                origins.append(pending @ j.origin)
                axes.append(j.axis)
                revolute.append(j.joint_type != "prismatic")
                pending = np.eye(4)
            elif j.joint_type == "fixed":
                pending = pending @ j.origin
            else:
                raise RobotModelError(
                    f"{self.source}: joint {j.name!r} ({j.joint_type}{', mimic' if j.name in mimics else ''}) "
                    f"between {self.base_link!r} and {self.hand_link!r} is not supported"
                )
        if not names:
            raise RobotModelError(f"{self.source}: no moving joints between {self.base_link!r} and {self.hand_link!r}")
        return KinematicChain(names, np.array(origins), np.array(axes), revolute, pending)

    def _limits(self, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        lower = np.full(len(names), -np.inf)
        upper = np.full(len(names), np.inf)
        for i, name in enumerate(names):
            joint = self._joints[name]
            if joint.type != "continuous" and joint.limit is not None:
                if joint.limit.lower is not None:
                    lower[i] = joint.limit.lower
                if joint.limit.upper is not None:
                    upper[i] = joint.limit.upper
        lower.setflags(write=False)
        upper.setflags(write=False)
        return lower, upper

    # -- kinematics ------------------------------------------------------------------

    def link_poses(self, joint_positions: Mapping[str, float]) -> dict[str, np.ndarray]:
        """``T_base_link`` for every link of the URDF, fingers included.

        Joints missing from ``joint_positions`` take ``default_positions`` (the ready pose
        for the arm, 0 clipped to the limits otherwise); a mimic joint that is missing
        follows the joint it mimics. Names that are not joints of the model are ignored.
        """
        values = dict(self.default_positions)
        values.update((k, float(v)) for k, v in joint_positions.items() if k in values)
        for name, mimic in self._mimic.items():
            if name not in joint_positions:
                values[name] = mimic.multiplier * values.get(mimic.joint, 0.0) + mimic.offset
        poses = {self.base_link: np.eye(4)}
        for j in self._tree:
            T = poses[j.parent] @ j.origin
            poses[j.child] = T @ _joint_motion(j.joint_type, j.axis, values[j.name]) if j.moving else T
        return poses

    def T_base_hand(self, q: np.ndarray) -> np.ndarray:
        """Pose of the hand link for arm joint positions ``q``."""
        return self.chain.tip_pose(q)

    def T_base_tcp(self, q: np.ndarray) -> np.ndarray:
        """Pose of the TCP (grasp centre, ``T_hand_tcp`` beyond the hand) for ``q``."""
        return self.chain.tip_pose(q, self.T_hand_tcp)

    def T_base_camera(self, q: np.ndarray, T_hand_camera: np.ndarray = DEFAULT_T_HAND_CAMERA) -> np.ndarray:
        """Pose of the wrist camera's optical frame for ``q``."""
        return self.chain.tip_pose(q, T_hand_camera)

    def jacobian_tcp(self, q: np.ndarray) -> np.ndarray:
        """``(6, n)`` geometric Jacobian of the TCP in the base frame: linear rows, then angular."""
        return self.chain.pose_and_jacobian(q, self.T_hand_tcp)[1]
