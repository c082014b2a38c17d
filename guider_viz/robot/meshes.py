"""The robot's surface as triangles: URDF collision or visual meshes per link, posed by forward kinematics.

Perception masks the robot out of the camera image with the collision meshes (coarse hulls a
little larger than the arm: a built-in margin); the simulator draws the visual meshes. Mesh
files are read with trimesh (what yourdfpy loads them with) once per process (every recording of
the same robot shares them, while the file is unchanged) and kept in the link frame;
:func:`posed_meshes` moves them to the base frame for a joint state.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from guider_viz.errors import RobotModelError
from guider_viz.robot.model import RobotModel, resolve_mesh_path, panda_urdf_path

MESH_KINDS = ("collision", "visual")
#: Mesh files one process keeps read (a robot has about a dozen per kind).
MESH_FILES_KEPT = 256


@dataclass(frozen=True, eq=False)
class LinkMesh:
    """One mesh of a link: vertices (N, 3) in the link frame and faces (M, 3)."""

    link: str
    vertices: np.ndarray
    faces: np.ndarray


def _mesh_root(robot: RobotModel) -> Path:
    source = Path(robot.source)
    return source.parent if source.is_file() else panda_urdf_path().parent


def _read(path: Path, scale: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (scaled) and faces of a mesh file, read-only: shared by every model that uses the file."""
    st = path.stat()
    factors = None if scale is None else tuple(float(f) for f in np.ravel(scale))
    return _read_file(str(path.resolve()), st.st_mtime_ns, st.st_size, factors)


@lru_cache(maxsize=MESH_FILES_KEPT)
def _read_file(
    path_text: str, mtime_ns: int, size: int, scale: tuple[float, ...] | None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_read` of one version of a file (its modification time and size are part of the key)."""
    import trimesh

    path = Path(path_text)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds on unreadable files
        raise RobotModelError(f"{path}: cannot read robot mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh):  # force="mesh" concatenates a scene; anything else is not a mesh
        raise RobotModelError(f"{path}: cannot read robot mesh: it holds no triangles ({type(mesh).__name__})")
    vertices = np.array(mesh.vertices, dtype=np.float64)
    if scale is not None:
        vertices = vertices * np.asarray(scale, dtype=np.float64)
    faces = np.array(mesh.faces, dtype=np.int32)
    vertices.flags.writeable = faces.flags.writeable = False
    return vertices, faces


def _mesh_elements(robot: RobotModel, kind: str) -> Iterator[tuple[str, Any, Path]]:
    """(link name, URDF visual or collision element, mesh file) of every ``kind`` mesh file that exists."""
    root = _mesh_root(robot)
    for link in robot.urdf.robot.links:
        elements = link.visuals if kind == "visual" and link.visuals else link.collisions
        for element in elements:
            geometry = element.geometry
            if geometry is None or geometry.mesh is None:
                continue
            path = resolve_mesh_path(geometry.mesh.filename, root)
            if path.is_file():
                yield link.name, element, path


def mesh_files(robot: RobotModel, kind: str = "collision") -> tuple[Path, ...]:
    """The files :func:`link_meshes` reads (each once, in order)."""
    return tuple(dict.fromkeys(path for _, _, path in _mesh_elements(robot, kind)))


def link_meshes(robot: RobotModel, kind: str = "collision") -> tuple[LinkMesh, ...]:
    """Every ``kind`` mesh of the robot's links (visual falls back to collision where a link has none).

    Primitive geometries (boxes, cylinders, spheres) are skipped; a URDF without any mesh
    of either kind is a RobotModelError.
    """
    if kind not in MESH_KINDS:
        raise ValueError(f"kind must be one of {MESH_KINDS}, not {kind!r}")
    cache = robot.__dict__.setdefault("_link_meshes", {})
    if kind in cache:
        return cache[kind]
    out = []
    for link, element, path in _mesh_elements(robot, kind):
        vertices, faces = _read(path, element.geometry.mesh.scale)
        if element.origin is not None:
            vertices = vertices @ element.origin[:3, :3].T + element.origin[:3, 3]
        out.append(LinkMesh(link, vertices, faces))
    if not out:
        raise RobotModelError(f"{robot.source}: no {kind} mesh files found for any link")
    cache[kind] = tuple(out)
    return cache[kind]


def posed_meshes(
    robot: RobotModel, joint_positions: Mapping[str, float], kind: str = "collision"
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(vertices in the base frame, faces) of every link mesh at ``joint_positions`` (others: defaults)."""
    poses = robot.link_poses(joint_positions)
    return [(m.vertices @ poses[m.link][:3, :3].T + poses[m.link][:3, 3], m.faces) for m in link_meshes(robot, kind)]
