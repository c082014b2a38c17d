"""A robot's link meshes of one kind with the link tree that poses them, cached on disk: the self-filter's
robot without parsing its URDF.

Importing yourdfpy (with trimesh, networkx and shapely) and reading the mesh files is about 0.4 s of
CPU in a ``guider-viz perceive``; :func:`urdf_surface` reads a URDF's surface from one .npz under the
cache folder (:func:`guider_viz.cache.default_cache_dir`) instead. The file is written atomically the
first time; it is rebuilt when the URDF, one of its mesh files or the code that reads them changed (their
paths, modification times and sizes are in it), when it was written by another format, and when it
cannot be read (with a one-line warning). :meth:`RobotSurface.posed` gives the same arrays as
:func:`~guider_viz.robot.meshes.posed_meshes` of the model it was built from, bit for bit.
"""

from __future__ import annotations

import hashlib
import os
import sys
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from guider_viz.robot import meshes as mesh_module
from guider_viz.robot import model as model_module
from guider_viz.robot.meshes import MESH_KINDS, LinkMesh, link_meshes, mesh_files
from guider_viz.robot.model import RobotModel, _joint_motion, _TreeJoint

#: Bump when what a surface file holds, or how its meshes are built, changes.
SURFACE_FORMAT = 1
#: A surface file larger than this is not read (the Panda's collision meshes take about 0.4 MB).
MAX_SURFACE_FILE_BYTES = 64 << 20
#: The modules whose code decides what a surface holds: a file is stale once one of them changed.
_CODE = (Path(__file__), *(Path(m.__file__ or "") for m in (mesh_module, model_module)))


@dataclass(frozen=True, eq=False)
class RobotSurface:
    """One kind of a robot's link meshes (in the link frames) and the joint tree that poses them."""

    source: str  # the URDF it was built from
    kind: str  # "collision" or "visual" (see guider_viz.robot.meshes.link_meshes)
    base_link: str
    joints: tuple[_TreeJoint, ...]  # parents before children (RobotModel's walk of the tree)
    default_positions: Mapping[str, float]  # RobotModel.default_positions
    mimic: Mapping[str, tuple[str, float, float]]  # mimic joint -> (the joint it follows, multiplier, offset)
    meshes: tuple[LinkMesh, ...]

    def link_poses(self, joint_positions: Mapping[str, float]) -> dict[str, np.ndarray]:
        """``T_base_link`` of every link: :meth:`RobotModel.link_poses`, the same operations in the same order."""
        values = dict(self.default_positions)
        values.update((k, float(v)) for k, v in joint_positions.items() if k in values)
        for name, (joint, multiplier, offset) in self.mimic.items():
            if name not in joint_positions:
                values[name] = multiplier * values.get(joint, 0.0) + offset
        poses = {self.base_link: np.eye(4)}
        for j in self.joints:
            T = poses[j.parent] @ j.origin
            poses[j.child] = T @ _joint_motion(j.joint_type, j.axis, values[j.name]) if j.moving else T
        return poses

    def posed(self, joint_positions: Mapping[str, float]) -> list[tuple[np.ndarray, np.ndarray]]:
        """(vertices in the base frame, faces) of every mesh at ``joint_positions`` (others: defaults)."""
        poses = self.link_poses(joint_positions)
        return [(m.vertices @ poses[m.link][:3, :3].T + poses[m.link][:3, 3], m.faces) for m in self.meshes]


def surface_of(robot: RobotModel, kind: str = "collision") -> RobotSurface:
    """The ``kind`` surface of a loaded robot model."""
    return RobotSurface(
        robot.source,
        kind,
        robot.base_link,
        robot._tree,
        dict(robot.default_positions),
        {name: (m.joint, float(m.multiplier), float(m.offset)) for name, m in robot._mimic.items()},
        link_meshes(robot, kind),
    )


def surface_file(urdf: Path, kind: str, cache_dir: Path | None = None) -> Path:
    """Where the ``kind`` surface of the URDF file ``urdf`` is cached."""
    from guider_viz.cache import default_cache_dir

    digest = hashlib.sha256(f"{Path(urdf).resolve()}\0{kind}".encode()).hexdigest()[:20]
    return (cache_dir if cache_dir is not None else default_cache_dir()) / "robot-surfaces" / f"{digest}.npz"


def urdf_surface(urdf: Path, kind: str = "collision", cache_dir: Path | None = None) -> RobotSurface:
    """The ``kind`` surface of the URDF file ``urdf`` (meshes resolved around its folder): from the cache
    (``cache_dir``, default :func:`~guider_viz.cache.default_cache_dir`) while it is current, else loaded
    with :class:`RobotModel` and cached (a folder that cannot be written is skipped)."""
    if kind not in MESH_KINDS:
        raise ValueError(f"kind must be one of {MESH_KINDS}, not {kind!r}")
    path = surface_file(urdf, kind, cache_dir)
    try:
        surface = _read(path, Path(urdf), kind)
    except (OSError, ValueError, KeyError, IndexError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        print(f"guider-viz: warning: {path}: unreadable robot mesh cache ({exc}); rebuilt", file=sys.stderr)
        surface = None
    if surface is not None:
        return surface
    robot = RobotModel.from_urdf_path(urdf, load_meshes=False)
    surface = surface_of(robot, kind)
    try:
        _write(path, surface, (Path(urdf), *_CODE, *mesh_files(robot, kind)))
    except OSError:
        pass  # a read-only cache folder: the next run loads the URDF again
    return surface


def _stamps(files: tuple[Path, ...]) -> np.ndarray:
    """(modification time in ns, size) of each file."""
    return np.array([(st.st_mtime_ns, st.st_size) for st in (f.stat() for f in files)], np.int64).reshape(-1, 2)


def _write(path: Path, surface: RobotSurface, files: tuple[Path, ...]) -> None:
    joints, meshes = surface.joints, surface.meshes
    arrays: dict[str, Any] = {
        "format": np.array(SURFACE_FORMAT),
        "kind": np.array(surface.kind),
        "source": np.array(surface.source),
        "files": np.array([str(f.resolve()) for f in files]),
        "stamps": _stamps(files),
        "base_link": np.array(surface.base_link),
        "joint_names": np.array([[j.name, j.parent, j.child, j.joint_type] for j in joints]).reshape(-1, 4),
        "joint_origins": np.array([j.origin for j in joints], np.float64).reshape(-1, 4, 4),
        "joint_axes": np.array([j.axis for j in joints], np.float64).reshape(-1, 3),
        "joint_moving": np.array([j.moving for j in joints], bool),
        "default_names": np.array(list(surface.default_positions), dtype=str),
        "default_values": np.array(list(surface.default_positions.values()), np.float64),
        "mimic_names": np.array([[name, m[0]] for name, m in surface.mimic.items()], dtype=str).reshape(-1, 2),
        "mimic_factors": np.array([m[1:] for m in surface.mimic.values()], np.float64).reshape(-1, 2),
        "mesh_links": np.array([m.link for m in meshes], dtype=str),
        "mesh_sizes": np.array([(len(m.vertices), len(m.faces)) for m in meshes], np.int64).reshape(-1, 2),
        "vertices": np.concatenate([m.vertices for m in meshes]).astype(np.float64),
        "faces": np.concatenate([m.faces for m in meshes]).astype(np.int32),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _read(path: Path, urdf: Path, kind: str) -> RobotSurface | None:
    """The surface cached in ``path``; None when there is none or it is stale (ValueError and the like when
    the file is damaged)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None
    if size > MAX_SURFACE_FILE_BYTES:
        raise ValueError(f"{size} bytes, more than {MAX_SURFACE_FILE_BYTES}")
    with np.load(path, allow_pickle=False) as data:
        if int(data["format"]) != SURFACE_FORMAT or str(data["kind"]) != kind:
            return None
        files = tuple(Path(f) for f in data["files"])
        if not files or files[0] != urdf.resolve():
            return None
        try:
            current = _stamps(files)
        except OSError:  # a mesh file went away: stale
            return None
        if not np.array_equal(current, data["stamps"]):
            return None
        names, origins, axes, moving = (data[k] for k in ("joint_names", "joint_origins", "joint_axes", "joint_moving"))
        mesh_links, sizes, vertices, faces = (data[k] for k in ("mesh_links", "mesh_sizes", "vertices", "faces"))
        mimic_names, mimic_factors = data["mimic_names"], data["mimic_factors"]
        defaults = dict(zip(data["default_names"].tolist(), data["default_values"].tolist()))
        source, base_link = str(data["source"]), str(data["base_link"])
    _check(names.shape == (len(origins), 4) and origins.shape[1:] == (4, 4), "joint arrays")
    _check(axes.shape == (len(names), 3) and moving.shape == (len(names),), "joint arrays")
    _check(mimic_names.shape == (len(mimic_factors), 2) and mimic_factors.shape[1:] == (2,), "mimic arrays")
    _check(sizes.shape == (len(mesh_links), 2) and (sizes >= 0).all(), "mesh sizes")
    _check(vertices.shape == (int(sizes[:, 0].sum()), 3) and faces.shape == (int(sizes[:, 1].sum()), 3), "meshes")
    _check(vertices.dtype == np.float64 and faces.dtype == np.int32, "mesh types")
    joints = tuple(
        _TreeJoint(str(n), str(p), str(c), origins[i], bool(moving[i]), str(t), axes[i])
        for i, (n, p, c, t) in enumerate(names)
    )
    links = {base_link} | {j.child for j in joints}
    _check(all(j.parent in links for j in joints) and all(j.name in defaults for j in joints if j.moving), "joints")
    meshes = []
    v_at = f_at = 0
    for link, (nv, nf) in zip(mesh_links.tolist(), sizes.tolist()):
        v, f = vertices[v_at : v_at + nv].copy(), faces[f_at : f_at + nf].copy()  # one array each, as read
        _check(link in links and (f.size == 0 or (0 <= f.min() and f.max() < nv)), "mesh faces")
        v.flags.writeable = f.flags.writeable = False
        meshes.append(LinkMesh(link, v, f))
        v_at, f_at = v_at + nv, f_at + nf
    _check(bool(meshes), "no meshes")
    mimic = {str(n): (str(j), float(m), float(o)) for (n, j), (m, o) in zip(mimic_names, mimic_factors)}
    return RobotSurface(source, kind, base_link, joints, defaults, mimic, tuple(meshes))


def _check(ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(f"inconsistent {what}")
