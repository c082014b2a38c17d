"""RGB-D rendering of a :class:`Scene` by ray casting, with D405-like sensor noise.

The camera frame is the optical frame (z forward, x right, y down) with the pinhole model
of :class:`CameraIntrinsics`; depth is the z coordinate of the hit point in that frame.
Colour is Lambertian shading (fixed light, ambient term, soft shadows cast at half
resolution) of per-part base colours with procedural textures evaluated in each object's
own frame, a wood-plank table texture, slight blur, vignetting and Gaussian noise.

Depth noise model: the standard deviation of depth is ``0.0005 + 0.002 * z**2`` metres
(0.9 mm at 0.45 m, 2.5 mm at 1 m), roughly the D405's RMS error in its 7-50 cm sweet spot
growing quadratically like any stereo camera. Depth is zero (no data) where nothing is
hit, nearer than 0.07 m or farther than 1.5 m, on the pixel next to a jump of more than
2 cm on the far side of the edge (and at random on half of the second pixel), and at
0.2 % of pixels at random. Values are rounded to uint16 millimetres.

Other sensors (a D435 seen from 1-1.6 m) are a :class:`SensorModel`: its noise, range and
*flying pixels* (a share of the far-side edge pixels gets a depth between the two surfaces
instead of none). Objects with a ``dark`` finish lose depth in blotches (a 1 cm surface cell
at a time, 60 % of them), ``shiny`` ones where the light's mirror direction meets the camera;
both are holes that stay from frame to frame, as on a real sensor. The robot (posed meshes
given to the renderer) is drawn in light grey and labelled ``ROBOT_ID``.

Per-frame noise is a random window of a fixed bank of Gaussian samples (drawing fresh
Gaussians costs as much as the ray cast); the window start comes from the caller's
generator, so frames are reproducible from its seed. The hot path avoids BLAS calls,
whose spinning threads compete with the ray caster's on small machines.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import open3d as o3d

from guider_viz.sim.scene import Box, Mesh, Scene, Table, Vec3, vertex_normals
from guider_viz.types import CameraIntrinsics

MIN_RANGE_M = 0.07
MAX_RANGE_M = 1.5
EDGE_JUMP_M = 0.02
SPARSE_DROPOUT = 0.002
SECOND_BAND_DROPOUT = 0.5
RGB_NOISE_LEVELS = 2.5
LIGHT_DIR = (np.array([-0.35, 0.3, 1.0]) / np.linalg.norm([-0.35, 0.3, 1.0])).astype(np.float32)
AMBIENT = 0.42
DIFFUSE = 0.58
SHADOW_KEEP = 0.3
VIGNETTE = 0.22
BACKGROUND = np.array([0.16, 0.16, 0.17], np.float32)
GRAIN = 0.03
MOTTLE = {"plain": 0.0, "mottled": 0.08, "stripes": 0.0}
STRIPE_PERIOD_M = 0.03
STRIPE_DUTY = 0.35
PLANK_WIDTH_M = 0.16
TABLE_TEXEL_M = 0.001
_BANK_SEED = 0x5EED
_BLUR_SIGMA = 0.6
ROBOT_ID = -2
ROBOT_COLOR = (0.86, 0.86, 0.87)
DARK_HOLE_SHARE = 0.6
DARK_CELL_M = 0.01
SHINY_COS = 0.93


@dataclass(frozen=True)
class SensorModel:
    """Depth sensor: noise sigma(z) = noise_base_m + noise_per_m2 * z^2, range and flying pixels."""

    noise_base_m: float = 0.0005  # D405 defaults (the wrist camera)
    noise_per_m2: float = 0.002
    max_range_m: float = MAX_RANGE_M
    flying_share: float = 0.0  # share of the far-side edge pixels given an in-between depth instead of none


#: A D435 at 1-2 m (a static camera over the table): about 2.5x the D405's noise, flying pixels at edges.
D435 = SensorModel(noise_base_m=0.001, noise_per_m2=0.0025, max_range_m=3.0, flying_share=0.5)


def depth_noise_std(depth_m: np.ndarray) -> np.ndarray:
    """Standard deviation (metres) of the simulated depth noise at true depth ``depth_m``."""
    return 0.0005 + 0.002 * np.square(depth_m)


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One rendered RGB-D frame: rgb HxWx3 uint8, depth_mm HxW uint16 (0 = no data), object_ids HxW int16.

    ``object_ids`` is 0 for the table and -1 where nothing is hit; it is read-only and
    shared between frames rendered from the same pose.
    """

    rgb: np.ndarray
    depth_mm: np.ndarray
    object_ids: np.ndarray
    T_base_camera: np.ndarray
    intrinsics: CameraIntrinsics


@dataclass(frozen=True, eq=False)
class _Surface:
    """One ray-cast geometry: a part's mesh (base frame) with its object and look."""

    mesh: Mesh
    object_id: int
    color: Vec3
    accent: Vec3
    texture: str
    smooth: bool
    plain: bool = False  # one colour with grain (side tables, the robot) instead of the table texture
    finish: str = "matte"


@dataclass(frozen=True, eq=False)
class _PixelGrid:
    """Per-intrinsics constants: camera-frame ray directions (z = 1, Nx1x3), vignetting (x255) and the noise bank."""

    directions: np.ndarray
    vignette255: np.ndarray
    noise_bank: np.ndarray


@dataclass(frozen=True, eq=False)
class _Trace:
    """Noise-free result of one ray cast: radiance (0..255, +0.5 for rounding), depth, its noise std, edge band, ids."""

    radiance: np.ndarray
    depth_m: np.ndarray
    depth_std: np.ndarray
    second_band: np.ndarray
    object_ids: np.ndarray


@lru_cache(maxsize=4)
def _pixel_grid(intrinsics: CameraIntrinsics) -> _PixelGrid:
    """Ray directions, vignetting factor and a Gaussian bank (read-only, shared) for one image geometry."""
    w, h = intrinsics.width, intrinsics.height
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    r2 = (u - intrinsics.cx) ** 2 + (v - intrinsics.cy) ** 2
    vignette = 255.0 * (1.0 - VIGNETTE * r2 / r2.max())
    bank = np.random.default_rng(_BANK_SEED).standard_normal(9 * w * h, dtype=np.float32)
    x, y = (u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy
    directions = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 1, 3)
    grid = _PixelGrid(directions, vignette[..., None].astype(np.float32), bank)
    for array in (grid.directions, grid.vignette255, grid.noise_bank):
        array.setflags(write=False)
    return grid


def _hash01(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """A uniform value in [0, 1) per integer cell ``(a, b, c)`` (integer-valued float arrays), stable across calls."""
    h = _as_u32(a) * np.uint32(0x8DA6B343) ^ _as_u32(b) * np.uint32(0xD8163841) ^ _as_u32(c) * np.uint32(0xCB1AB31F)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return (h >> np.uint32(8)).astype(np.float32) / np.float32(1 << 24)


def _as_u32(values: np.ndarray) -> np.ndarray:
    """Integer-valued floats as wrapped uint32 (for hashing)."""
    return np.asarray(values).astype(np.int32).view(np.uint32)


def _grain(points: np.ndarray, cell_m: float) -> np.ndarray:
    """Fine surface grain in [-1, 1): hashed value of the ``cell_m`` voxel holding each point (Nx3)."""
    cells = np.floor(points / cell_m)
    return 2.0 * _hash01(cells[:, 0], cells[:, 1], cells[:, 2]) - 1.0


def _mottle(p: np.ndarray) -> np.ndarray:
    """Smooth blotches in about [-1, 1] (periods of 1-4 cm) of object-frame points."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return (
        0.5 * np.sin(170 * x + 110 * y + 60 * z + 1.3)
        + 0.3 * np.sin(-130 * x + 240 * y + 150 * z + 0.4)
        + 0.2 * np.sin(420 * x - 350 * y + 500 * z + 2.1)
    )


def _wood_tone(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Brightness factor of wood planks along x at table-frame points (``y`` from the table edge)."""
    q = y / PLANK_WIDTH_M
    plank = np.floor(q)
    frac = q - plank
    seed = _hash01(plank, plank, plank)
    warp = 1.2 * np.sin(2.5 * x + 40.0 * seed) + 0.35 * np.sin(11.0 * x + 9.0 * seed) + 0.1 * np.sin(37.0 * x + seed)
    rings = np.sin(2 * np.pi * (frac * PLANK_WIDTH_M * (40.0 + 25.0 * seed) + warp))
    fibres = _hash01(np.floor(y / 0.0008), plank, np.floor(x / 0.03 + seed)) - 0.5
    speckle = _hash01(np.floor(x / TABLE_TEXEL_M), np.floor(y / TABLE_TEXEL_M), plank) - 0.5
    tone = 1.0 + 0.16 * (seed - 0.5) - 0.12 * np.maximum(rings, 0.0) ** 3 + 0.05 * fibres + 0.03 * speckle
    tone += 0.03 * np.sin(3.0 * x + 7.0 * y)
    seam = np.minimum(frac, 1.0 - frac) * PLANK_WIDTH_M < 0.0012
    return np.where(seam, 0.55 * tone, tone)


@lru_cache(maxsize=4)
def _table_texture(table: Table) -> np.ndarray:
    """Albedo image (read-only, shared) of the table top: rows along y, columns along x, ``TABLE_TEXEL_M`` per texel."""
    cols, rows = (int(np.ceil(s / TABLE_TEXEL_M)) for s in table.size)
    texel = np.float32(TABLE_TEXEL_M)
    x, y = np.meshgrid(np.arange(cols, dtype=np.float32) * texel, np.arange(rows, dtype=np.float32) * texel)
    tone = _wood_tone(x.ravel(), y.ravel()).reshape(rows, cols, 1)
    texture = (tone * np.array(table.color)).astype(np.float32)
    texture.setflags(write=False)
    return texture


def _has_nearer_neighbour(z: np.ndarray, step: int, jump: float) -> np.ndarray:
    """Pixels with a 4-neighbour ``step`` pixels away more than ``jump`` nearer (far side of an edge)."""
    far = z - jump
    out = np.zeros(z.shape, bool)
    out[step:] |= z[:-step] < far[step:]
    out[:-step] |= z[step:] < far[:-step]
    out[:, step:] |= z[:, :-step] < far[:, step:]
    out[:, :-step] |= z[:, step:] < far[:, :-step]
    return out


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of Nx3 arrays (or Nx3 with a 3-vector) without BLAS."""
    return a[:, 0] * b[..., 0] + a[:, 1] * b[..., 1] + a[:, 2] * b[..., 2]


def _surfaces(scene: Scene, robot_meshes: tuple[Mesh, ...]) -> list[_Surface]:
    """The table, then one surface per part of every object (curved parts shaded smooth), the side
    tables and the robot's meshes."""
    table = scene.table
    surfaces = [_Surface(table.mesh(), 0, table.color, table.color, "plain", False)]
    for obj in scene.objects:
        for part, mesh in zip(obj.parts, obj.part_meshes()):
            smooth = not isinstance(part, Box)
            surfaces.append(
                _Surface(mesh, obj.object_id, obj.part_color(part), obj.accent, obj.texture, smooth, finish=obj.finish)
            )
    surfaces += [_Surface(t.mesh(), 0, t.color, t.color, "plain", False, plain=True) for t in scene.side_tables]
    surfaces += [_Surface(m, ROBOT_ID, ROBOT_COLOR, ROBOT_COLOR, "plain", True, plain=True) for m in robot_meshes]
    return surfaces


class SceneRenderer:
    """Ray-casting RGB-D renderer of one scene; geometry id -> object id (table 0, nothing -1)."""

    def __init__(self, scene: Scene, robot_meshes: tuple[Mesh, ...] = (), sensor: SensorModel = SensorModel()) -> None:
        """Build the ray-casting scene (the table, every part of every object, side tables, the robot's
        meshes in the base frame) and lookup tables once."""
        self.scene = scene
        self.sensor = sensor
        self._raycaster = o3d.t.geometry.RaycastingScene()
        self._last: tuple[bytes, CameraIntrinsics, _Trace] | None = None
        self._table_texture = _table_texture(scene.table)
        self._table_origin = tuple(float(c - s / 2) for c, s in zip(scene.table.center, scene.table.size))
        self._T_object_base = [np.linalg.inv(o.T_base_object)[:3].astype(np.float32) for o in scene.objects]
        index_of = {o.object_id: k for k, o in enumerate(scene.objects)}
        surfaces = _surfaces(scene, tuple(robot_meshes))
        self._plain = np.array([s.plain for s in surfaces] + [False])
        self._dark = np.array([s.finish == "dark" for s in surfaces] + [False])
        self._shiny = np.array([s.finish == "shiny" for s in surfaces] + [False])
        self._object_of = np.array([s.object_id for s in surfaces] + [-1], np.int16)
        self._owner = np.array([index_of.get(s.object_id, -1) for s in surfaces])
        self._smooth = np.array([s.smooth for s in surfaces] + [False])
        self._color = np.array([s.color for s in surfaces], np.float32)
        self._accent = np.array([s.accent for s in surfaces], np.float32)
        self._mottle = np.array([MOTTLE[s.texture] for s in surfaces], np.float32)
        self._stripes = np.array([s.texture == "stripes" for s in surfaces], np.float32)
        self._tri_offset = np.cumsum([0] + [len(s.mesh[1]) for s in surfaces[:-1]])
        for gid, s in enumerate(surfaces):
            vertices, faces = s.mesh
            added = self._raycaster.add_triangles(
                o3d.core.Tensor(vertices.astype(np.float32), o3d.core.float32, o3d.core.Device("CPU:0")),
                o3d.core.Tensor(faces.astype(np.uint32), o3d.core.uint32, o3d.core.Device("CPU:0")),
            )
            assert added == gid, "open3d numbers geometries in insertion order"
        self._corner_normals = np.concatenate([vertex_normals(*s.mesh)[s.mesh[1]] for s in surfaces]).astype(np.float32)

    def render(
        self, T_base_camera: np.ndarray, intrinsics: CameraIntrinsics, rng: np.random.Generator
    ) -> RenderedFrame:
        """Render from ``T_base_camera`` (optical frame); reuses the last ray cast when the pose is unchanged."""
        T = np.array(T_base_camera, dtype=float)
        T.setflags(write=False)
        grid = _pixel_grid(intrinsics)
        key = T.tobytes()
        if self._last is not None and self._last[0] == key and self._last[1] == intrinsics:
            trace = self._last[2]
        else:
            trace = self._trace(T, intrinsics, grid)
            self._last = (key, intrinsics, trace)
        rgb, depth_mm = _add_noise(trace, grid.noise_bank, rng)
        return RenderedFrame(rgb, depth_mm, trace.object_ids, T, intrinsics)

    def _trace(self, T: np.ndarray, intrinsics: CameraIntrinsics, grid: _PixelGrid) -> _Trace:
        """Cast one ray per pixel and compute the noise-free colour and depth."""
        h, w = intrinsics.height, intrinsics.width
        T32 = T[:3].astype(np.float32)
        rays = np.empty((h * w, 6), np.float32)
        rays[:, :3] = T32[:, 3]
        rays[:, 3:] = cv2.transform(grid.directions, T32[:, :3]).reshape(-1, 3)
        hits = self._raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit = hits["t_hit"].numpy()
        gids = hits["geometry_ids"].numpy()
        valid = np.isfinite(t_hit)
        geometry = np.minimum(gids, len(self._object_of) - 1)
        object_ids = self._object_of[geometry]
        points = cv2.transform(grid.directions * np.where(valid, t_hit, 0.0)[:, None, None], T32).reshape(-1, 3)
        normals = hits["primitive_normals"].numpy()
        smooth = np.flatnonzero(self._smooth[geometry])
        prims, uvs = hits["primitive_ids"].numpy()[smooth], hits["primitive_uvs"].numpy()[smooth]
        normals[smooth] = self._smooth_normals(gids[smooth], prims, uvs)
        albedo = self._table_albedo(points, h, w)
        on_object = np.flatnonzero(object_ids > 0)
        albedo[on_object] = self._object_albedo(np.take(points, on_object, axis=0), gids[on_object])
        plain = np.flatnonzero(self._plain[geometry]) if self._plain.any() else ()
        if len(plain):
            albedo[plain] = (
                np.take(self._color, gids[plain], axis=0)
                * (1.0 + GRAIN * _grain(np.take(points, plain, axis=0), 0.0015))[:, None]
            )
        holes = self._finish_holes(geometry, points, normals, rays[:, 3:]).reshape(h, w)
        radiance = albedo * self._light(points, normals, h, w)[:, None]
        radiance[np.flatnonzero(~valid)] = BACKGROUND
        radiance = cv2.GaussianBlur(radiance.reshape(h, w, 3), (3, 3), _BLUR_SIGMA)
        radiance *= grid.vignette255
        radiance += 0.5
        depth, second_band = _depth_truth(np.where(valid, t_hit, np.inf).reshape(h, w), self.sensor)
        depth[holes] = 0.0
        object_ids = object_ids.reshape(h, w)
        object_ids.setflags(write=False)
        std = (self.sensor.noise_base_m + self.sensor.noise_per_m2 * np.square(depth)).astype(np.float32, copy=False)
        return _Trace(radiance, depth, std, second_band & ~holes, object_ids)

    def _finish_holes(
        self, geometry: np.ndarray, points: np.ndarray, normals: np.ndarray, directions: np.ndarray
    ) -> np.ndarray:
        """Pixels without depth because of the surface: blotches on dark parts, mirror glints on shiny ones."""
        holes = np.zeros(len(geometry), bool)
        dark = np.flatnonzero(self._dark[geometry]) if self._dark.any() else ()
        if len(dark):
            cells = np.floor(np.take(points, dark, axis=0) / DARK_CELL_M)
            holes[dark] = _hash01(cells[:, 0], cells[:, 1], cells[:, 2]) < DARK_HOLE_SHARE
        shiny = np.flatnonzero(self._shiny[geometry]) if self._shiny.any() else ()
        if len(shiny):
            d = np.take(directions, shiny, axis=0)
            d = d / np.sqrt(_dot3(d, d))[:, None]
            n = np.take(normals, shiny, axis=0)
            mirror = d - 2.0 * _dot3(d, n)[:, None] * n
            holes[shiny] = _dot3(mirror, LIGHT_DIR) > SHINY_COS
        return holes

    def _light(self, points: np.ndarray, normals: np.ndarray, h: int, w: int) -> np.ndarray:
        """Ambient plus Lambertian light; direct light is dimmed where a half-resolution shadow ray is blocked."""
        sub_points = points.reshape(h, w, 3)[::2, ::2]
        sub_normals = normals.reshape(h, w, 3)[::2, ::2]
        rays = np.empty(sub_points.shape[:2] + (6,), np.float32)
        np.multiply(sub_normals, 1e-3, out=rays[..., :3])
        rays[..., :3] += sub_points
        rays[..., 3:] = LIGHT_DIR
        blocked = self._raycaster.test_occlusions(o3d.core.Tensor.from_numpy(rays.reshape(-1, 6))).numpy()
        lit = (~blocked).astype(np.float32).reshape(rays.shape[:2])
        lit = cv2.resize(lit, (w, h), interpolation=cv2.INTER_LINEAR).ravel()
        lambert = np.clip(_dot3(normals, LIGHT_DIR), 0.0, 1.0)
        return AMBIENT + DIFFUSE * lambert * (SHADOW_KEEP + (1.0 - SHADOW_KEEP) * lit)

    def _table_albedo(self, points: np.ndarray, h: int, w: int) -> np.ndarray:
        """Table texture looked up (bilinear) at every pixel's hit point; Nx3."""
        map_x = ((points[:, 0] - self._table_origin[0]) / TABLE_TEXEL_M).astype(np.float32).reshape(h, w)
        map_y = ((points[:, 1] - self._table_origin[1]) / TABLE_TEXEL_M).astype(np.float32).reshape(h, w)
        albedo = cv2.remap(self._table_texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return albedo.reshape(-1, 3)

    def _smooth_normals(self, gids: np.ndarray, prims: np.ndarray, uvs: np.ndarray) -> np.ndarray:
        """Vertex normals interpolated at the hit barycentric coordinates."""
        corners = np.take(self._corner_normals, np.take(self._tri_offset, gids) + prims, axis=0)
        u, v = uvs[:, :1], uvs[:, 1:]
        n = (1.0 - u - v) * corners[:, 0] + u * corners[:, 1] + v * corners[:, 2]
        return n / np.maximum(np.sqrt(_dot3(n, n)), 1e-9)[:, None]

    def _object_albedo(self, points: np.ndarray, gids: np.ndarray) -> np.ndarray:
        """Textured albedo of object hit points; the texture is a function of object-frame coordinates."""
        p = np.empty_like(points)
        owners = self._owner[gids]
        for k, T_object_base in enumerate(self._T_object_base):
            sel = np.flatnonzero(owners == k)
            p[sel] = cv2.transform(np.take(points, sel, axis=0)[:, None], T_object_base)[:, 0]
        albedo = np.take(self._color, gids, axis=0)
        striped = np.flatnonzero(self._stripes[gids])
        if len(striped):
            stripe = np.mod(p[striped, 0] / STRIPE_PERIOD_M, 1.0) < STRIPE_DUTY
            base = albedo[striped]
            albedo[striped] = base + (np.take(self._accent, gids[striped], axis=0) - base) * stripe[:, None]
        tone = 1.0 + GRAIN * _grain(p, 0.0015)
        weight = self._mottle[gids]
        mottled = np.flatnonzero(weight)
        if len(mottled):
            tone[mottled] += weight[mottled] * _mottle(p[mottled])
        return albedo * tone[:, None]


def _nearest_neighbour_depth(z: np.ndarray) -> np.ndarray:
    """The smallest depth among each pixel's 4-neighbours."""
    near = np.full(z.shape, np.inf)
    near[1:] = np.minimum(near[1:], z[:-1])
    near[:-1] = np.minimum(near[:-1], z[1:])
    near[:, 1:] = np.minimum(near[:, 1:], z[:, :-1])
    near[:, :-1] = np.minimum(near[:, :-1], z[:, 1:])
    return near


def _depth_truth(z: np.ndarray, sensor: SensorModel = SensorModel()) -> tuple[np.ndarray, np.ndarray]:
    """True depth with range limits and first-band edge holes (or flying pixels) applied (0 = none),
    and the second edge band."""
    first = _has_nearer_neighbour(z, 1, EDGE_JUMP_M)
    second = _has_nearer_neighbour(z, 2, EDGE_JUMP_M) & ~first
    in_range = (z >= MIN_RANGE_M) & (z <= sensor.max_range_m)
    depth = np.where(in_range & ~first, z, 0.0).astype(np.float32)
    if sensor.flying_share > 0:
        v, u = np.nonzero(first & in_range)
        pick = _hash01(v.astype(np.float32), u.astype(np.float32), np.zeros(len(v), np.float32))
        fly = pick < sensor.flying_share
        v, u, mix = v[fly], u[fly], pick[fly] / sensor.flying_share  # uniform in [0, 1) between the two surfaces
        near = _nearest_neighbour_depth(z)[v, u]
        depth[v, u] = (z[v, u] + (near - z[v, u]) * mix).astype(np.float32)
    return depth, second & in_range & ~first


def _add_noise(trace: _Trace, bank: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Noisy uint8 colour and uint16 millimetre depth from a noise-free trace."""
    h, w = trace.depth_m.shape
    n = 3 * h * w
    start = int(rng.integers(0, len(bank) - n + 1))
    rgb = np.multiply(bank[start : start + n].reshape(h, w, 3), RGB_NOISE_LEVELS)
    rgb += trace.radiance
    rgb = np.clip(rgb, 0.0, 255.0, out=rgb).astype(np.uint8)
    start = int(rng.integers(0, len(bank) - h * w + 1))
    depth = trace.depth_std * bank[start : start + h * w].reshape(h, w)
    depth += trace.depth_m
    u = rng.random((h, w), dtype=np.float32)
    drop = (trace.depth_m == 0) | (u < SPARSE_DROPOUT) | (trace.second_band & (u < SECOND_BAND_DROPOUT))
    depth_mm = np.rint(depth * 1000.0)
    depth_mm[drop] = 0
    return rgb, depth_mm.astype(np.uint16)
