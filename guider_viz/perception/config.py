"""Parameters of the static pipeline: one frozen dataclass per stage family, loaded from TOML.

A config file may hold a ``[perception]`` section with one sub-table per family and
per-scenario overrides (the paper chooses the plane clearance per scenario)::

    [perception.geometry]
    workspace_radius_m = 1.0      # workspace truncation in the robot base frame (the arm's reach)
    camera_range_m = 1.0          # the paper's camera-distance limit (wrist cameras, unposed frames)
    clearance_m = 0.01            # tau

    [perception.resolution]
    working_width_px = 640        # F_static runs at this width; candidates are mapped back

    [perception.saliency]         # a BackendConfig: backend, weights, device
    backend = "u2net"
    weights = "models/u2net.pth"  # relative paths are relative to the TOML file

    [perception.scenarios.finding_belongings.geometry]
    clearance_m = 0.01            # the 1.15 cm cellphone needs the low end of the range

Missing fields keep their defaults; unknown ones are a ConfigError.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from guider_viz.errors import ConfigError
from guider_viz.perception.backends import BackendConfig

#: The Franka hand's largest finger distance, as guider_viz.robot.PANDA_MAX_OPENING_M (not imported
#: here: the robot package loads URDF tooling, and configs must load fast).
PANDA_MAX_OPENING_M = 0.08


class PerceptionMode(Enum):
    """What the candidates stand for: feasible grasp regions (deployment default) or whole objects."""

    GRASP = "grasp"
    OBJECT = "object"


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


@dataclass(frozen=True)
class GeometryConfig:
    """Stages 1-2: back-projection, workspace truncation, RANSAC support planes and clearance mask.

    The workspace is defined in the robot base frame: points within ``workspace_radius_m`` of
    the base origin (the Panda reaches 0.855 m from its base axis; the default adds room for
    the hand). The paper's camera-distance limit ``camera_range_m`` applies on top of it only
    where it is the right notion: a wrist camera, or a frame without a camera pose (then the
    "base" is the camera and the sphere is not used). Points are kept a little beyond the reach
    (``workspace_margin_m``) so that an object at its edge is seen whole; a candidate is kept
    when some of its points are within the reach.
    """

    workspace_radius_m: float = 1.0  # candidates need points within this of the robot base origin (base frame)
    workspace_margin_m: float = 0.1  # points are kept this far beyond the reach (objects at its edge stay whole)
    camera_range_m: float = 1.0  # and, for a wrist or unposed camera, with ||X|| <= this (camera frame)
    plane_distance_m: float = 0.005  # RANSAC inlier distance (raised to the depth noise floor, see noise_sigmas)
    plane_iterations: int = 1000  # RANSAC iterations per plane, at most (it stops early once confident)
    plane_sample_points: int = 20000  # RANSAC runs on an even subsample of this many points
    plane_candidates: int = 5  # planes extracted one after another; the supports are chosen among them
    support_tilt_deg: float = 12.0  # posed camera: planes within this of horizontal (base z up) are supports
    support_min_area_m2: float = 0.05  # ... when their inlier patch covers this much (more than an object's top)
    plane_min_share: float = 0.05  # the main support needs this share of the kept points
    extra_support_min_share: float = 0.02  # posed camera: another support needs this share (and support_min_area_m2)
    support_relative_share: float = 0.3  # a plane nearer the camera than the dominant one, parallel to it and
    #                                      holding this share of its inliers is the support (a desk over a floor)
    parallel_tolerance_deg: float = 10.0  # "parallel" for the rule above
    restrict_to_support: bool = True  # M also needs the point over the support (its inliers' convex hull)
    support_margin_m: float = 0.02  # ... grown by this (objects at the edge of the view or of the table)
    clearance_m: float = 0.01  # tau: evidence must be at least this far above the plane (paper: 0.01-0.03; the low end
    #                           keeps 1.5 cm objects; far, noisy depth raises it per pixel, see noise_sigmas)
    depth_noise_m: float = 0.0005  # sensor noise model sigma(z) = depth_noise_m + depth_noise_per_m2 * z^2
    depth_noise_per_m2: float = 0.002  # (defaults: a RealSense D405; 0.9 mm at 0.45 m, 2.5 mm at 1 m)
    noise_sigmas: float = 2.5  # RANSAC distance and tau are never below this many sigma(z) (far, noisy depth)
    min_points: int = 500  # fewer kept points than this: no plane is fitted
    depth_fill_m: float = 0.01  # depth holes (stereo dropouts on dark, shiny or textureless patches) are filled
    #                           from the farthest valid neighbour up to this far from valid depth (0: off)
    seed: int = 0  # RANSAC random seed (results are deterministic for a given seed)

    def __post_init__(self) -> None:
        _check(self.workspace_radius_m > 0, f"geometry.workspace_radius_m must be > 0, not {self.workspace_radius_m}")
        _check(self.workspace_margin_m >= 0, f"geometry.workspace_margin_m must be >= 0, not {self.workspace_margin_m}")
        _check(self.camera_range_m > 0, f"geometry.camera_range_m must be > 0, not {self.camera_range_m}")
        _check(0 <= self.support_tilt_deg < 90, "geometry.support_tilt_deg must be in [0, 90)")
        _check(self.support_min_area_m2 >= 0, "geometry.support_min_area_m2 must be >= 0")
        _check(self.plane_distance_m > 0, "geometry.plane_distance_m must be > 0")
        _check(
            self.plane_iterations >= 1 and self.plane_sample_points >= 3,
            "geometry.plane_iterations must be >= 1 and plane_sample_points >= 3",
        )
        _check(self.plane_candidates >= 1, "geometry.plane_candidates must be >= 1")
        _check(
            0 < self.plane_min_share < 1 and 0 < self.extra_support_min_share < 1,
            "geometry.plane_min_share and extra_support_min_share must be in (0, 1)",
        )
        _check(0 < self.support_relative_share <= 1, "geometry.support_relative_share must be in (0, 1]")
        _check(0 <= self.parallel_tolerance_deg < 90, "geometry.parallel_tolerance_deg must be in [0, 90)")
        _check(self.support_margin_m >= 0, "geometry.support_margin_m must be >= 0")
        _check(0 < self.clearance_m < 0.5, f"geometry.clearance_m must be in (0, 0.5) m, not {self.clearance_m}")
        _check(
            self.depth_noise_m >= 0 and self.depth_noise_per_m2 >= 0 and self.noise_sigmas >= 0,
            "geometry noise model values must be >= 0",
        )
        _check(self.min_points >= 3, "geometry.min_points must be >= 3")
        _check(0 <= self.depth_fill_m <= 0.05, f"geometry.depth_fill_m must be in [0, 0.05] m, not {self.depth_fill_m}")

    def noise_std_m(self, z_m: Any) -> Any:
        """Depth noise sigma(z) in metres of the sensor model (scalar or array)."""
        return self.depth_noise_m + self.depth_noise_per_m2 * z_m * z_m

    @property
    def parallel_cos(self) -> float:
        return math.cos(math.radians(self.parallel_tolerance_deg))

    @property
    def support_tilt_cos(self) -> float:
        return math.cos(math.radians(self.support_tilt_deg))


@dataclass(frozen=True)
class ResolutionConfig:
    """Any input resolution: F_static runs on a copy this wide and maps its candidates back."""

    working_width_px: int = 640  # frames wider than this are scaled down to it (0: always full resolution)

    def __post_init__(self) -> None:
        _check(
            self.working_width_px == 0 or self.working_width_px >= 64, "resolution.working_width_px must be 0 or >= 64"
        )


@dataclass(frozen=True)
class RobotFilterConfig:
    """Stage 1: pixels showing the robot (its URDF meshes at the frame's joint state) are removed."""

    enabled: bool = True  # needs the frame's joint positions (recordings have them); without them nothing is removed
    mesh_kind: str = "collision"  # "collision" (coarse hulls, a built-in margin) or "visual" meshes
    margin_m: float = 0.02  # depth nearer than the robot's surface by more than this is not the robot
    margin_px: int = 3  # the robot's silhouette is grown by this many working-resolution pixels

    def __post_init__(self) -> None:
        _check(
            self.mesh_kind in ("collision", "visual"),
            f"robot_filter.mesh_kind must be collision or visual, not {self.mesh_kind!r}",
        )
        _check(self.margin_m >= 0 and self.margin_px >= 0, "robot_filter margins must be >= 0")


@dataclass(frozen=True)
class ClusterConfig:
    """Stage 3: HDBSCAN over a voxel-downsampled cloud of the points off the plane."""

    voxel_m: float = 0.008  # voxel edge of the downsampled cloud (HDBSCAN never sees the full cloud)
    max_voxels: int = 3000  # the voxel edge grows until at most this many voxels remain (HDBSCAN's minimum spanning
    #                         tree costs voxels^2: 3000 voxels of 8 mm are 0.19 m^2 of object surface in view)
    min_cluster_size: int = 12  # HDBSCAN min_cluster_size, in voxels
    min_samples: int = 4  # HDBSCAN min_samples (density smoothing), in voxels

    def __post_init__(self) -> None:
        _check(0 < self.voxel_m < 0.5, "clustering.voxel_m must be in (0, 0.5) m")
        _check(self.max_voxels >= 10, "clustering.max_voxels must be >= 10")
        _check(
            self.min_cluster_size >= 2 and self.min_samples >= 1,
            "clustering.min_cluster_size must be >= 2 and min_samples >= 1",
        )


@dataclass(frozen=True)
class FilterConfig:
    """Stage 5 after segmentation: which instance masks are object-like, reconciled with the 3D clusters."""

    min_area_m2: float = 0.0002  # drop masks covering less surface than this, as the camera sees it (2 cm^2:
    #                             the 2 x 2 cm top of the smallest object kept, seen 30 degrees above the table)
    max_image_share: float = 0.6  # drop masks covering more of the image than this (walls, the table)
    max_extent_m: float = 0.5  # drop masks whose points span more than this on the plane (walls, furniture)
    min_clearance_share: float = 0.5  # share of a raw mask that must lie above the plane clearance
    min_cluster_share: float = 0.2  # share of a cleared mask that must lie on 3D clusters
    split_share: float = 0.2  # a mask is split by cluster where a second cluster holds this share of it
    merge_by_cluster: bool = True  # masks on the same 3D cluster form one object (right for region
    #                                growing, which over-segments; set false for FastSAM's instance masks)
    merge_max_chroma: float = 36.0  # ... unless their median hues (|da| + |db|, 8-bit CIELAB) differ by more

    def __post_init__(self) -> None:
        _check(self.min_area_m2 >= 0, "filtering.min_area_m2 must be >= 0")
        _check(self.max_extent_m > 0, "filtering.max_extent_m must be > 0")
        for name in ("max_image_share", "min_clearance_share", "min_cluster_share", "split_share"):
            value = getattr(self, name)
            _check(0 <= value <= 1, f"filtering.{name} must be in [0, 1], not {value}")


@dataclass(frozen=True)
class FusionConfig:
    """Stages 6 and 10: the fused map P = Psi(S', F', clusters) and its combination with graspability."""

    saliency_weight: float = 0.5  # weight of S' in P
    mask_weight: float = 0.3  # weight of the filtered instance masks F' (by their scores)
    cluster_weight: float = 0.2  # weight of the 3D cluster support
    ungraspable_weight: float = 0.25  # Object Mode: P of an object without any feasible grasp is scaled by this

    def __post_init__(self) -> None:
        weights = (self.saliency_weight, self.mask_weight, self.cluster_weight)
        _check(min(weights) >= 0 and sum(weights) > 0, "fusion weights must be >= 0 with a positive sum")
        _check(0 <= self.ungraspable_weight <= 1, "fusion.ungraspable_weight must be in [0, 1]")


@dataclass(frozen=True)
class GripperConfig:
    """Stages 7-9: the hand (Panda defaults) and the grasp-rectangle search."""

    max_opening_m: float = PANDA_MAX_OPENING_M  # largest distance between the fingers
    finger_width_m: float = 0.02  # finger pad width, across the closing direction
    finger_thickness_m: float = 0.012  # finger thickness along the closing direction (the jaw footprint)
    finger_depth_m: float = 0.05  # finger length: the deepest a pinch can reach below a part's top
    opening_margin_m: float = 0.006  # the open fingers must clear the part by this in all (both sides together)
    min_part_width_m: float = 0.004  # thinner parts cannot be pinched reliably (noise, slivers)
    hole_fill_m: float = 0.003  # holes in a part narrower than this are closed before the grasp tests
    depth_smoothing_m: float = 0.01  # a part's depth is averaged over this window (inside the part) before widths
    #                                  and heights are measured (sensor noise along the rays)
    surface_jump_m: float = 0.01  # a depth jump above surface_jump_m + surface_jump_per_m * z splits a part into
    surface_jump_per_m: float = 0.03  # separate surfaces (a handle over the body behind it)
    friction_cone_deg: float = 30.0  # the part's outline at both jaws must face the closing direction within this
    min_pinch_depth_m: float = 0.008  # the jaws must reach this far below the part's edge (or half its height)
    jaw_tolerance_m: float = 0.004  # beside the part, surfaces up to this above its edge are its own (depth noise)
    contact_band_m: float = 0.005  # the part's surface within this of a jaw's contact, horizontally, is the face it
    #                                closes on (its top is the edge height the pinch depth counts from)
    grasp_resolution_m: float = 0.002  # the rectangle search works at this many metres per pixel (or finer)
    min_contact_share: float = 0.5  # share of the finger pad's width along which the pinch must hold
    angles: int = 8  # orientations of the closing direction searched over [0, 180) degrees
    rectangle_spacing_m: float = 0.01  # kept grasp rectangles are at least this far apart (sampling grid)
    max_rectangles_per_object: int = 48  # best rectangles kept per object (the mask A_rect keeps all)

    def __post_init__(self) -> None:
        _check(0 < self.max_opening_m <= 0.5, "gripper.max_opening_m must be in (0, 0.5] m")
        for name in (
            "finger_width_m",
            "finger_thickness_m",
            "finger_depth_m",
            "min_part_width_m",
            "hole_fill_m",
            "rectangle_spacing_m",
        ):
            _check(getattr(self, name) > 0, f"gripper.{name} must be > 0")
        _check(
            0 <= self.opening_margin_m < self.max_opening_m - self.min_part_width_m,
            "gripper.opening_margin_m must leave room for min_part_width_m inside max_opening_m",
        )
        _check(
            self.min_pinch_depth_m >= 0 and self.jaw_tolerance_m >= 0,
            "gripper.min_pinch_depth_m and jaw_tolerance_m must be >= 0",
        )
        _check(self.grasp_resolution_m > 0, "gripper.grasp_resolution_m must be > 0")
        _check(
            self.depth_smoothing_m >= 0 and self.contact_band_m >= 0,
            "gripper.depth_smoothing_m and contact_band_m must be >= 0",
        )
        _check(
            self.surface_jump_m > 0 and self.surface_jump_per_m >= 0,
            "gripper.surface_jump_m must be > 0 and surface_jump_per_m >= 0",
        )
        _check(0 < self.friction_cone_deg < 90, "gripper.friction_cone_deg must be in (0, 90)")
        _check(0 < self.min_contact_share <= 1, "gripper.min_contact_share must be in (0, 1]")
        _check(1 <= self.angles <= 64, "gripper.angles must be in 1..64")
        _check(self.max_rectangles_per_object >= 1, "gripper.max_rectangles_per_object must be >= 1")


@dataclass(frozen=True)
class CandidateConfig:
    """Stage 11: which regions become candidates."""

    min_region_m2: float = 0.0001  # drop regions covering less surface than this (1 cm^2)
    max_regions_per_object: int = 3  # Grasping Mode: the most massive regions kept per object
    min_probability: float = 0.005  # drop candidates whose share of the total mass is below this
    area_exponent: float = 1.0  # a region's mass is its mean P times its surface (m^2) to this power:
    #                             1 = the P mass (large regions dominate), 0 = the mean P alone

    def __post_init__(self) -> None:
        _check(self.min_region_m2 >= 0, "candidates.min_region_m2 must be >= 0")
        _check(self.max_regions_per_object >= 1, "candidates.max_regions_per_object must be >= 1")
        _check(0 <= self.min_probability < 1, "candidates.min_probability must be in [0, 1)")
        _check(0 <= self.area_exponent <= 1, "candidates.area_exponent must be in [0, 1]")


#: The tables of ``[perception]``, one per PerceptionConfig field, in pipeline order (plus ``scenarios``).
SECTIONS = (
    "resolution",
    "robot_filter",
    "geometry",
    "clustering",
    "saliency",
    "segmentation",
    "filtering",
    "fusion",
    "gripper",
    "candidates",
)


@dataclass(frozen=True)
class PerceptionConfig:
    """Everything F_static needs, with per-scenario overrides kept as validated TOML tables."""

    resolution: ResolutionConfig = field(default_factory=ResolutionConfig)
    robot_filter: RobotFilterConfig = field(default_factory=RobotFilterConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    clustering: ClusterConfig = field(default_factory=ClusterConfig)
    saliency: BackendConfig = field(default_factory=BackendConfig)  # stage 4 backend (default: weight-free)
    segmentation: BackendConfig = field(default_factory=BackendConfig)  # stage 5 backend (default: weight-free)
    filtering: FilterConfig = field(default_factory=FilterConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    scenarios: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(default_factory=dict)  # name -> section -> values

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "scenarios", MappingProxyType({k: MappingProxyType(dict(v)) for k, v in self.scenarios.items()})
        )
        if self.scenarios:
            base = replace(self, scenarios={})
            for name, overrides in self.scenarios.items():
                _apply(base, overrides, f"scenario {name!r}")

    def __reduce__(self) -> tuple:
        """Pickled (worker processes, Ray) with the scenarios as plain dicts: a mappingproxy cannot be pickled."""
        plain = {k: dict(v) for k, v in self.scenarios.items()}
        return type(self), tuple(plain if f.name == "scenarios" else getattr(self, f.name) for f in fields(self))

    def for_scenario(self, name: str | None) -> PerceptionConfig:
        """This config with the overrides of scenario ``name`` applied (itself for None)."""
        if name is None:
            return self
        if name not in self.scenarios:
            known = ", ".join(sorted(self.scenarios)) or "none"
            raise ConfigError(f"no perception settings for scenario {name!r} (configured: {known})")
        return _apply(replace(self, scenarios={}), self.scenarios[name], f"scenario {name!r}")


def _build(current: Any, values: Mapping[str, Any], where: str) -> Any:
    cls = type(current)
    names = {f.name for f in fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"{where}: unknown settings {sorted(unknown)}; known: {', '.join(sorted(names))}")
    for key, value in values.items():
        default = getattr(current, key)
        if isinstance(default, bool) or isinstance(value, bool):
            ok = isinstance(default, bool) and isinstance(value, bool)
        elif isinstance(default, (int, float)):
            ok = isinstance(value, (int, float)) and (isinstance(default, float) or isinstance(value, int))
        else:
            ok = not isinstance(default, str) or isinstance(value, str)
        if not ok:
            raise ConfigError(f"{where}.{key}: expected {type(default).__name__}, got {value!r}")
    try:
        return replace(current, **{k: float(v) if type(getattr(current, k)) is float else v for k, v in values.items()})
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _apply(config: PerceptionConfig, sections: Mapping[str, Any], where: str) -> PerceptionConfig:
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        raise ConfigError(f"{where}: unknown sections {sorted(unknown)}; sections are {', '.join(SECTIONS)}")
    changes = {}
    for name, values in sections.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"{where}: [{name}] must be a table")
        changes[name] = _build(getattr(config, name), values, f"{where} [{name}]")
    return replace(config, **changes)


def _backend_paths(sections: dict[str, Any], root: Path) -> dict[str, Any]:
    """Weights paths of backend sections as Paths, relative ones resolved against ``root``."""
    out = dict(sections)
    for name in ("saliency", "segmentation"):
        table = out.get(name)
        if isinstance(table, Mapping) and "weights" in table:
            weights = table["weights"]
            if not isinstance(weights, str):
                raise ConfigError(f"[perception.{name}] weights must be a path string")
            out[name] = {**table, "weights": root / Path(weights).expanduser()}
    return out


def parse_perception_config(data: Mapping[str, Any], where: str = "config", root: Path = Path(".")) -> PerceptionConfig:
    """A PerceptionConfig from the parsed ``[perception]`` table (its sections and ``scenarios``)."""
    sections = dict(data)
    scenarios = sections.pop("scenarios", {})
    if not isinstance(scenarios, Mapping) or not all(isinstance(v, Mapping) for v in scenarios.values()):
        raise ConfigError(f"{where}: [perception.scenarios] must hold one table per scenario")
    base = _apply(PerceptionConfig(), _backend_paths(sections, root), f"{where} [perception]")
    resolved = {name: _backend_paths(dict(v), root) for name, v in scenarios.items()}
    try:
        return replace(base, scenarios=resolved)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_perception_config(path: str | Path | None) -> PerceptionConfig:
    """Read the ``[perception]`` section of a TOML file (defaults when None or absent)."""
    if path is None:
        return PerceptionConfig()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    section = data.get("perception", {})
    if not isinstance(section, Mapping):
        raise ConfigError(f"{path}: [perception] must be a table")
    return parse_perception_config(section, str(path), path.parent)
