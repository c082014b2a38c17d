"""Synthetic tabletop scenes: scenario specs (TOML), object geometry and seeded placement.

Frames: the robot base frame has the Panda base at the origin, x forward and z up;
the table top is the plane ``z = table.height``. Each object has its own frame with
the origin on the table under the object, z up; its parts (boxes, cylinders, rings)
are given in that frame. Meshes keep separate vertices on either side of sharp
edges, so area-weighted vertex normals give flat faces and smooth curved walls.

Scenario TOML: ``name``, optional ``description``, ``[table]`` (``size`` [x, y], ``center``
[x, y], ``height``, ``color``), optional ``[[side_tables]]`` (more tables, same keys: a second
table at another height) and ``[[objects]]`` with ``id`` (1..32767), ``name``, ``color``,
optional ``accent`` and ``texture`` (plain | mottled | stripes), ``finish`` (matte | dark |
shiny: how depth sensors see it), ``pose`` [x, y, yaw], optional ``jitter`` [dx, dy, dyaw]
(uniform half-widths), ``table`` (0: the main table, k: the k-th side table), ``on`` (the name
of an earlier object: the pose is then in that object's frame, ``lift`` metres up, and the
two may touch or nest: a cup in a bowl, a box against it) and ``[[objects.parts]]``: ``shape``
box (``size``) | cylinder (``radius``, ``height``, ``axis``) | ring (also ``inner_radius``),
optional ``center`` (default: resting on the table), ``color`` and ``grip`` (the handle).
Metres, radians, RGB in 0..1.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d

from guider_viz.errors import ConfigError
from guider_viz.geometry import make_transform, rotation_about_axis

SCENARIO_DIR = Path(__file__).with_name("scenarios")
TEXTURES = ("plain", "mottled", "stripes")
FINISHES = ("matte", "dark", "shiny")
_SEGMENTS = 48
_CPU = o3d.core.Device("CPU:0")  # where open3d tensors live (its default)
_TABLE_THICKNESS = 0.04
_CLEARANCE = 0.005
_TABLE_MARGIN = 0.02
_MAX_LAYOUT_TRIES = 50
_MAX_OBJECT_TRIES = 100
_DEFAULT_ACCENT = (0.95, 0.95, 0.93)
_AXES = {
    "z": np.eye(3),
    "x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}

Vec3 = tuple[float, float, float]
Mesh = tuple[np.ndarray, np.ndarray]


# ---------------------------------------------------------------- mesh primitives


def _box_mesh(size: np.ndarray) -> Mesh:
    """Box of extents ``size`` centred at the origin, 4 vertices per face, outward winding."""
    h = np.asarray(size, float) / 2
    verts: list[np.ndarray] = []
    faces: list[list[int]] = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            quad = np.zeros((4, 3))
            quad[:, axis] = sign * h[axis]
            quad[:, u] = np.array([-1, 1, 1, -1]) * h[u]
            quad[:, v] = np.array([-1, -1, 1, 1]) * h[v]
            if sign < 0:
                quad = quad[::-1]
            base = 4 * len(verts)
            verts.append(quad)
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.vstack(verts), np.array(faces, dtype=np.int32)


def _circle(radius: float, z: float) -> np.ndarray:
    """``_SEGMENTS`` points of a circle of ``radius`` at height ``z``, counter-clockwise."""
    a = np.linspace(0.0, 2 * np.pi, _SEGMENTS, endpoint=False)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(_SEGMENTS, z)])


def _strip(lower: int, upper: int, outward: bool) -> np.ndarray:
    """Triangles joining two closed vertex rings starting at indices ``lower`` and ``upper``."""
    i = np.arange(_SEGMENTS)
    j = (i + 1) % _SEGMENTS
    tris = np.vstack(
        [np.column_stack([lower + i, lower + j, upper + j]), np.column_stack([lower + i, upper + j, upper + i])]
    )
    return tris if outward else tris[:, ::-1]


def _fan(center: int, ring: int, up: bool) -> np.ndarray:
    """Triangles of a disc from a centre vertex to a closed ring of vertices."""
    i = np.arange(_SEGMENTS)
    tris = np.column_stack([np.full(_SEGMENTS, center), ring + i, ring + (i + 1) % _SEGMENTS])
    return tris if up else tris[:, ::-1]


def _cylinder_mesh(radius: float, height: float) -> Mesh:
    """Closed cylinder along z centred at the origin."""
    h = height / 2
    wall = [_circle(radius, -h), _circle(radius, h)]
    caps = [np.array([[0.0, 0.0, -h]]), _circle(radius, -h), np.array([[0.0, 0.0, h]]), _circle(radius, h)]
    verts = np.vstack(wall + caps)
    n = _SEGMENTS
    faces = np.vstack([_strip(0, n, True), _fan(2 * n, 2 * n + 1, False), _fan(3 * n + 1, 3 * n + 2, True)])
    return verts, faces.astype(np.int32)


def _ring_mesh(radius: float, inner_radius: float, height: float) -> Mesh:
    """Thick-walled tube along z centred at the origin (outer and inner walls, two annuli)."""
    h, n = height / 2, _SEGMENTS
    rings = [(radius, -h), (radius, h), (inner_radius, -h), (inner_radius, h)]
    verts = np.vstack([_circle(r, z) for r, z in rings + rings])
    faces = np.vstack(
        [
            _strip(0, n, True),
            _strip(2 * n, 3 * n, False),
            _strip(7 * n, 5 * n, False),
            _strip(6 * n, 4 * n, True),
        ]
    )
    return verts, faces.astype(np.int32)


def _transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 (or 3x4) transform to Nx3 points."""
    return points @ T[:3, :3].T + T[:3, 3]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh."""
    v = vertices[faces]
    face_n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def _merge(meshes: list[Mesh]) -> Mesh:
    """Concatenate meshes into one vertex and face array."""
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
    return np.vstack([v for v, _ in meshes]), np.vstack([f + o for (_, f), o in zip(meshes, offsets)]).astype(np.int32)


# ---------------------------------------------------------------- parts and objects


@dataclass(frozen=True)
class Box:
    """Box part of extents ``size`` centred at ``center`` in the object frame."""

    size: Vec3
    center: Vec3
    color: Vec3 | None = None
    grip: bool = False

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Local axis-aligned bounds ``(lo, hi)`` in the object frame."""
        c, h = np.array(self.center), np.array(self.size) / 2
        return c - h, c + h

    def mesh(self) -> Mesh:
        """Vertices (object frame) and faces."""
        v, f = _box_mesh(np.array(self.size))
        return v + np.array(self.center), f


def _axial_bounds(radius: float, height: float, center: Vec3, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)`` of a round part of ``radius`` and ``height`` along ``axis``, centred at ``center``."""
    h = np.abs(_AXES[axis] @ np.array([radius, radius, height / 2]))
    return np.array(center) - h, np.array(center) + h


@dataclass(frozen=True)
class Cylinder:
    """Closed cylinder part along ``axis`` (x, y or z) centred at ``center``."""

    radius: float
    height: float
    center: Vec3
    axis: str = "z"
    color: Vec3 | None = None
    grip: bool = False

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Local axis-aligned bounds ``(lo, hi)`` in the object frame."""
        return _axial_bounds(self.radius, self.height, self.center, self.axis)

    def mesh(self) -> Mesh:
        """Vertices (object frame) and faces."""
        v, f = _cylinder_mesh(self.radius, self.height)
        return v @ _AXES[self.axis].T + np.array(self.center), f


@dataclass(frozen=True)
class Ring:
    """Tube part (outer ``radius``, ``inner_radius``) along ``axis`` centred at ``center``."""

    radius: float
    inner_radius: float
    height: float
    center: Vec3
    axis: str = "z"
    color: Vec3 | None = None
    grip: bool = False

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Local axis-aligned bounds ``(lo, hi)`` in the object frame."""
        return _axial_bounds(self.radius, self.height, self.center, self.axis)

    def mesh(self) -> Mesh:
        """Vertices (object frame) and faces."""
        v, f = _ring_mesh(self.radius, self.inner_radius, self.height)
        return v @ _AXES[self.axis].T + np.array(self.center), f


Part = Box | Cylinder | Ring


def _parts_bounds(parts: tuple[Part, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Union of the local bounds of ``parts``."""
    los, his = zip(*(p.bounds() for p in parts))
    return np.min(los, axis=0), np.max(his, axis=0)


@dataclass(frozen=True)
class Table:
    """The table: top of ``size`` (x, y) metres centred at ``center`` (x, y), top face at ``height``."""

    size: tuple[float, float]
    center: tuple[float, float]
    height: float
    color: Vec3

    def mesh(self) -> Mesh:
        """Table slab vertices (base frame) and faces."""
        v, f = _box_mesh(np.array([*self.size, _TABLE_THICKNESS]))
        return v + np.array([*self.center, self.height - _TABLE_THICKNESS / 2]), f

    def contains(self, xy: np.ndarray, margin: float) -> bool:
        """Whether all points ``xy`` (Nx2) lie on the table top at least ``margin`` from its edges."""
        half = np.array(self.size) / 2 - margin
        return bool(np.all(np.abs(xy - np.array(self.center)) <= half))


@dataclass(frozen=True)
class ObjectSpec:
    """One object of a scenario: parts in its own frame, look, nominal pose ``(x, y, yaw)`` and jitter."""

    object_id: int
    name: str
    parts: tuple[Part, ...]
    color: Vec3
    accent: Vec3
    texture: str
    pose: Vec3
    jitter: Vec3
    finish: str = "matte"
    table: int = 0  # 0: the main table, k: side table k
    on: str | None = None  # the host object's name: pose in its frame, ``lift`` up, allowed to touch it
    lift: float = 0.0


@dataclass(frozen=True)
class ScenarioSpec:
    """A parsed scenario file: the tables and the objects to place on them."""

    name: str
    description: str
    path: Path
    table: Table
    objects: tuple[ObjectSpec, ...]
    side_tables: tuple[Table, ...] = ()

    @property
    def tables(self) -> tuple[Table, ...]:
        return (self.table, *self.side_tables)


@dataclass(frozen=True, eq=False)
class SceneObject:
    """An object placed in a scene: ``T_base_object`` (4x4, read-only), parts, look and local extents ``size``.

    Grasp convention (``grasp_point_base``): the centre of the grip parts if the object has
    a handle; else, for a flat object (height below half its longest horizontal extent),
    the centre of the top of its bounding box; else the centre of its bounding box. All
    computed in the object frame, so they follow the object's yaw.
    """

    object_id: int
    name: str
    parts: tuple[Part, ...]
    T_base_object: np.ndarray
    color: Vec3
    accent: Vec3
    texture: str
    size: Vec3
    finish: str = "matte"

    def part_color(self, part: Part) -> Vec3:
        """Base colour of ``part`` (its own, else the object's)."""
        return part.color if part.color is not None else self.color

    def part_meshes(self) -> tuple[Mesh, ...]:
        """One (vertices in the base frame, faces) pair per part, in part order."""
        return tuple((_transform_points(self.T_base_object, v), f) for v, f in (p.mesh() for p in self.parts))

    def mesh(self) -> Mesh:
        """All parts as one mesh in the base frame."""
        return _merge(list(self.part_meshes()))

    def open3d_mesh(self) -> o3d.t.geometry.TriangleMesh:
        """The object as a tensor TriangleMesh in the base frame (float32 vertices, int32 faces)."""
        v, f = self.mesh()
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(v.astype(np.float32), o3d.core.float32, _CPU)
        mesh.triangle.indices = o3d.core.Tensor(f.astype(np.int32), o3d.core.int32, _CPU)
        return mesh

    @property
    def local_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo, hi)`` of the parts in the object frame."""
        return _parts_bounds(self.parts)

    @property
    def aabb_base(self) -> tuple[np.ndarray, np.ndarray]:
        """World-space axis-aligned bounding box ``(lo, hi)`` of the object's mesh."""
        v, _ = self.mesh()
        return v.min(axis=0), v.max(axis=0)

    @property
    def center_base(self) -> np.ndarray:
        """Centre of the world-space bounding box."""
        lo, hi = self.aabb_base
        return (lo + hi) / 2

    @property
    def grasp_point_base(self) -> np.ndarray:
        """Grasp centre in the base frame (see the class docstring for the convention)."""
        grips = tuple(p for p in self.parts if p.grip)
        lo, hi = _parts_bounds(grips or self.parts)
        point = (lo + hi) / 2
        extent = hi - lo
        if not grips and extent[2] < 0.5 * max(extent[0], extent[1]):
            point[2] = hi[2]
        return _transform_points(self.T_base_object, point[None])[0]


@dataclass(frozen=True, eq=False)
class Scene:
    """A built scene: scenario name, seed, table and placed objects."""

    scenario: str
    seed: int
    table: Table
    objects: tuple[SceneObject, ...]
    side_tables: tuple[Table, ...] = ()

    def object(self, object_id: int) -> SceneObject:
        """The object with ``object_id``; KeyError if there is none."""
        for obj in self.objects:
            if obj.object_id == object_id:
                return obj
        raise KeyError(f"scene {self.scenario!r} has no object id {object_id}")

    def object_mesh(self, object_id: int) -> Mesh:
        """Vertices (Nx3, base frame) and faces (Mx3) of one object."""
        return self.object(object_id).mesh()

    def open3d_mesh(self, object_id: int) -> o3d.t.geometry.TriangleMesh:
        """One object as an open3d tensor TriangleMesh in the base frame."""
        return self.object(object_id).open3d_mesh()

    def table_mesh(self) -> Mesh:
        """Vertices and faces of the table slab."""
        return self.table.mesh()


# ---------------------------------------------------------------- scenario files


class _SpecProblem(Exception):
    """A problem in a scenario file, reported with the file name by ``load_scenario``."""


def _is_kind(value: Any, kind: type) -> bool:
    """Type check where ints count as floats and booleans count only as booleans."""
    if isinstance(value, bool):
        return kind is bool
    return isinstance(value, (int, float)) if kind is float else isinstance(value, kind)


def _take(table: dict[str, Any], key: str, where: str, kind: type, default: Any = ...) -> Any:
    """Pop ``key`` of type ``kind`` from ``table`` (``default`` when absent, required when ``...``)."""
    if key not in table:
        if default is ...:
            raise _SpecProblem(f"{where}: missing {key!r}")
        return default
    value = table.pop(key)
    if not _is_kind(value, kind):
        raise _SpecProblem(f"{where}: {key!r} must be {kind.__name__}, got {value!r}")
    return float(value) if kind is float else value


def _vector(table: dict[str, Any], key: str, where: str, n: int, default: Any = ...) -> Any:
    """Pop a list of ``n`` numbers as a tuple of floats (``default`` when absent)."""
    if key not in table and default is not ...:
        return default
    value = _take(table, key, where, list)
    if len(value) != n or not all(_is_kind(x, float) for x in value):
        raise _SpecProblem(f"{where}: {key!r} must be a list of {n} numbers, got {value!r}")
    return tuple(float(x) for x in value)


def _positive(values: tuple[float, ...], key: str, where: str) -> None:
    """Require every value to be > 0."""
    if min(values) <= 0:
        raise _SpecProblem(f"{where}: {key!r} must be positive, got {values}")


def _color(table: dict[str, Any], key: str, where: str, default: Vec3 | Any = ...) -> Vec3:
    """Pop an RGB colour with components in 0..1 (``default`` when absent; required without one)."""
    if key not in table and default is not ...:
        return default
    rgb = _vector(table, key, where, 3)
    if not all(0.0 <= c <= 1.0 for c in rgb):
        raise _SpecProblem(f"{where}: {key!r} components must be in 0..1, got {rgb}")
    return rgb


def _optional_color(table: dict[str, Any], key: str, where: str) -> Vec3 | None:
    """Pop an RGB colour with components in 0..1 (None when absent)."""
    return _color(table, key, where) if key in table else None


def _no_extra(table: dict[str, Any], where: str) -> None:
    """Reject keys nobody consumed (typos)."""
    if table:
        raise _SpecProblem(f"{where}: unknown key(s) {sorted(table)}")


def _parse_part(raw: dict[str, Any], where: str) -> Part:
    """One ``[[objects.parts]]`` table."""
    shape = _take(raw, "shape", where, str)
    color = _optional_color(raw, "color", where)
    grip = _take(raw, "grip", where, bool, False)
    if shape == "box":
        size = _vector(raw, "size", where, 3)
        _positive(size, "size", where)
        center = _vector(raw, "center", where, 3, (0.0, 0.0, size[2] / 2))
        part: Part = Box(size, center, color, grip)
    elif shape in ("cylinder", "ring"):
        radius = _take(raw, "radius", where, float)
        inner = _take(raw, "inner_radius", where, float) if shape == "ring" else 0.0
        height = _take(raw, "height", where, float)
        axis = _take(raw, "axis", where, str, "z")
        if axis not in _AXES:
            raise _SpecProblem(f"{where}: 'axis' must be one of x, y, z, got {axis!r}")
        _positive((radius, height), "radius/height", where)
        if shape == "ring" and not 0 < inner < radius:
            raise _SpecProblem(f"{where}: 'inner_radius' must be in (0, radius), got {inner}")
        lift = height / 2 if axis == "z" else radius
        center = _vector(raw, "center", where, 3, (0.0, 0.0, lift))
        if shape == "cylinder":
            part = Cylinder(radius, height, center, axis, color, grip)
        else:
            part = Ring(radius, inner, height, center, axis, color, grip)
    else:
        raise _SpecProblem(f"{where}: 'shape' must be box, cylinder or ring, got {shape!r}")
    _no_extra(raw, where)
    return part


def _parse_object(raw: Any, index: int) -> ObjectSpec:
    """One ``[[objects]]`` table."""
    where = f"objects[{index}]"
    if not isinstance(raw, dict):
        raise _SpecProblem(f"{where}: must be a table")
    object_id = _take(raw, "id", where, int)
    if not 1 <= object_id <= 32767:
        raise _SpecProblem(f"{where}: 'id' must be in 1..32767, got {object_id}")
    name = _take(raw, "name", where, str)
    where = f"objects[{index}] ({name})"
    color = _color(raw, "color", where)
    accent = _color(raw, "accent", where, _DEFAULT_ACCENT)
    texture = _take(raw, "texture", where, str, "plain")
    if texture not in TEXTURES:
        raise _SpecProblem(f"{where}: 'texture' must be one of {TEXTURES}, got {texture!r}")
    finish = _take(raw, "finish", where, str, "matte")
    if finish not in FINISHES:
        raise _SpecProblem(f"{where}: 'finish' must be one of {FINISHES}, got {finish!r}")
    pose = _vector(raw, "pose", where, 3)
    jitter = _vector(raw, "jitter", where, 3, (0.0, 0.0, 0.0))
    if min(jitter) < 0:
        raise _SpecProblem(f"{where}: 'jitter' must be non-negative, got {jitter}")
    table = _take(raw, "table", where, int, 0)
    on = _take(raw, "on", where, str, None)
    lift = _take(raw, "lift", where, float, 0.0)
    raw_parts = _take(raw, "parts", where, list)
    if not raw_parts or not all(isinstance(p, dict) for p in raw_parts):
        raise _SpecProblem(f"{where}: 'parts' must be a non-empty list of tables")
    parts = tuple(_parse_part(p, f"{where}.parts[{k}]") for k, p in enumerate(raw_parts))
    _no_extra(raw, where)
    return ObjectSpec(object_id, name, parts, color, accent, texture, pose, jitter, finish, table, on, lift)


def _parse_table(raw: Any, where: str = "table") -> Table:
    """The ``[table]`` table (or one of ``[[side_tables]]``)."""
    if not isinstance(raw, dict):
        raise _SpecProblem(f"{where}: must be a table")
    size = _vector(raw, "size", where, 2)
    _positive(size, "size", where)
    center = _vector(raw, "center", where, 2)
    table = Table(size, center, _take(raw, "height", where, float), _color(raw, "color", where))
    _no_extra(raw, where)
    return table


def _parse_scenario(raw: dict[str, Any], path: Path) -> ScenarioSpec:
    """A whole scenario document."""
    name = _take(raw, "name", "scenario", str)
    description = _take(raw, "description", "scenario", str, "")
    table = _parse_table(_take(raw, "table", "scenario", dict))
    side_tables = tuple(
        _parse_table(t, f"side_tables[{k}]") for k, t in enumerate(_take(raw, "side_tables", "scenario", list, []))
    )
    raw_objects = _take(raw, "objects", "scenario", list)
    if not raw_objects:
        raise _SpecProblem("scenario: 'objects' must not be empty")
    objects = tuple(_parse_object(o, k) for k, o in enumerate(raw_objects))
    _no_extra(raw, "scenario")
    for k, o in enumerate(objects):
        if not 0 <= o.table <= len(side_tables):
            raise _SpecProblem(f"objects[{k}] ({o.name}): 'table' must be 0..{len(side_tables)}, got {o.table}")
        if o.on is not None and o.on not in [p.name for p in objects[:k]]:
            raise _SpecProblem(f"objects[{k}] ({o.name}): 'on' must name an earlier object, got {o.on!r}")
    for key in ("object_id", "name"):
        values = [getattr(o, key) for o in objects]
        duplicates = sorted({v for v in values if values.count(v) > 1}, key=str)
        if duplicates:
            raise _SpecProblem(f"duplicate object {key}(s) {duplicates}")
    return ScenarioSpec(name, description, path, table, objects, side_tables)


def list_scenarios() -> tuple[str, ...]:
    """Names of the packaged scenarios."""
    return tuple(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))


def load_scenario(name_or_path: str) -> ScenarioSpec:
    """Parse a packaged scenario by name, or a scenario TOML file by path; ConfigError on a bad spec."""
    path = SCENARIO_DIR / f"{name_or_path}.toml" if name_or_path in list_scenarios() else Path(name_or_path)
    if not path.is_file():
        raise ConfigError(f"{name_or_path}: not a scenario file nor one of {', '.join(list_scenarios())}")
    try:
        with path.open("rb") as f:
            raw = tomllib.load(f)
        return _parse_scenario(raw, path)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except _SpecProblem as exc:
        raise ConfigError(f"{path}: {exc}") from None


# ---------------------------------------------------------------- placement


def _pose_transform(pose: np.ndarray, table: Table) -> np.ndarray:
    """Object pose ``(x, y, yaw)`` on the table top as a 4x4 transform."""
    rotation = rotation_about_axis(np.array([0.0, 0.0, 1.0]), pose[2])
    return make_transform(rotation, np.array([pose[0], pose[1], table.height]))


def _footprint(spec: ObjectSpec, T: np.ndarray) -> np.ndarray:
    """Corners (4x2, base frame) of the object's local x-y bounds grown by half the clearance."""
    lo, hi = _parts_bounds(spec.parts)
    lo, hi = lo[:2] - _CLEARANCE / 2, hi[:2] + _CLEARANCE / 2
    corners = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
    return _transform_points(T, corners)[:, :2]


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals (4x2 corners in order)."""
    for quad in (a, b):
        for k in range(2):
            edge = quad[k + 1] - quad[k]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _place(spec: ScenarioSpec, rng: np.random.Generator) -> list[np.ndarray] | None:
    """One layout attempt: a pose per object, or None when an object found no free spot.

    An object ``on`` another is posed in its host's frame and may touch the host and the
    host's other guests, but nothing else."""
    poses: list[np.ndarray] = []
    footprints: list[np.ndarray] = []
    hosts: list[int | None] = []
    index = {o.name: k for k, o in enumerate(spec.objects)}
    for obj in spec.objects:
        host = index.get(obj.on) if obj.on is not None else None
        group = {host, *(k for k, h in enumerate(hosts) if h is not None and h == host)} if host is not None else set()
        table = spec.tables[obj.table]
        for _ in range(_MAX_OBJECT_TRIES):
            pose = np.array(obj.pose) + rng.uniform(-1.0, 1.0, 3) * np.array(obj.jitter)
            if host is None:
                T = _pose_transform(pose, table)
            else:
                T = poses[host] @ make_transform(
                    rotation_about_axis(np.array([0.0, 0.0, 1.0]), pose[2]), np.array([pose[0], pose[1], obj.lift])
                )
            fp = _footprint(obj, T)
            free = not any(_overlap(fp, other) for k, other in enumerate(footprints) if k not in group)
            if (host is not None or table.contains(fp, _TABLE_MARGIN)) and free:
                poses.append(T)
                footprints.append(fp)
                hosts.append(host)
                break
        else:
            return None
    return poses


def build_scene(spec: ScenarioSpec, seed: int) -> Scene:
    """Place the objects of ``spec`` with jitter from ``default_rng(seed)``, redrawing overlaps; else ConfigError."""
    rng = np.random.default_rng(seed)
    for _ in range(_MAX_LAYOUT_TRIES):
        poses = _place(spec, rng)
        if poses is not None:
            break
    else:
        raise ConfigError(f"{spec.path}: cannot place the objects on the table without overlap (seed {seed})")
    objects = []
    for obj, T in zip(spec.objects, poses):
        T.setflags(write=False)
        lo, hi = _parts_bounds(obj.parts)
        sx, sy, sz = (round(float(x), 9) for x in hi - lo)
        size = (sx, sy, sz)
        objects.append(
            SceneObject(obj.object_id, obj.name, obj.parts, T, obj.color, obj.accent, obj.texture, size, obj.finish)
        )
    return Scene(spec.name, seed, spec.table, tuple(objects), spec.side_tables)
