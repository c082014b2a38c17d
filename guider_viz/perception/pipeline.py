"""F_static: the eleven stages of the paper's Table I run in order, each timed under its name.

``Pipeline(config)`` builds the stages once (loading any neural backend's weights) and runs
any number of frames; :func:`run_pipeline` is the one-frame shorthand. A frame wider than
``resolution.working_width_px`` is scaled down first; every product is at that working
resolution, and the candidates are mapped back to the input's (masks upsampled, points
taken from the full-resolution depth under them).
"""

from __future__ import annotations

import time
from dataclasses import replace
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from guider_viz.perception.backends import make_saliency_backend, make_segmentation_backend
from guider_viz.perception.candidates import RescalingStage
from guider_viz.perception.config import GeometryConfig, PerceptionConfig, PerceptionMode
from guider_viz.perception.fusion import FusionStage, RefinedCombinationStage
from guider_viz.perception.geometry import ClusteringStage, PlaneFittingStage, ReconstructionStage, workspace_limits
from guider_viz.perception.graspability import AdvancedGraspabilityStage, GripperBoxStage, MorphologicalStage
from guider_viz.perception.products import PerceptionInput, PerceptionResult, PipelineState
from guider_viz.perception.saliency import SaliencyStage
from guider_viz.perception.segmentation import FilteringStage
from guider_viz.types import Candidate, StageTiming

if TYPE_CHECKING:
    from guider_viz.robot.model import RobotModel
    from guider_viz.robot.surface import RobotSurface


class Stage(Protocol):
    """One stage: its constructor only stores parameters; ``run`` adds its product to the state."""

    name: str

    def run(self, state: PipelineState) -> PipelineState: ...


def build_stages(
    config: PerceptionConfig, robot: Callable[[], RobotModel | RobotSurface | None] = lambda: None
) -> tuple[Stage, ...]:
    """The eleven stages for ``config``, in the paper's order (``robot``: the model for the self-filter)."""
    return (
        ReconstructionStage(config.geometry, config.robot_filter, robot),
        PlaneFittingStage(config.geometry),
        ClusteringStage(config.clustering),
        SaliencyStage(make_saliency_backend(config.saliency)),
        FilteringStage(make_segmentation_backend(config.segmentation), config.filtering),
        FusionStage(config.fusion),
        GripperBoxStage(config.gripper),
        MorphologicalStage(config.gripper),
        AdvancedGraspabilityStage(config.gripper),
        RefinedCombinationStage(config.fusion, config.gripper),
        RescalingStage(config.candidates, config.geometry),
    )


class Pipeline:
    """The static pipeline for one config, reusable across frames.

    ``robot`` is the model whose meshes the self-filter masks out, for frames that carry
    joint positions; without one the Panda is loaded the first time such a frame comes.
    """

    def __init__(self, config: PerceptionConfig | None = None, robot: RobotModel | None = None) -> None:
        self.config = config if config is not None else PerceptionConfig()
        self._robot: RobotModel | RobotSurface | None = robot
        self.stages = build_stages(self.config, self.robot)

    def robot(self) -> RobotModel | RobotSurface:
        """The robot of the self-filter (the bundled Panda's surface, from the mesh cache, unless a model was
        given), with its ray caster (open3d) imported: both load only for the first frame that needs them,
        before its timing starts."""
        if self._robot is None:
            from guider_viz.robot.model import panda_urdf_path
            from guider_viz.robot.surface import urdf_surface

            self._robot = urdf_surface(panda_urdf_path(), self.config.robot_filter.mesh_kind)
        import guider_viz.perception.robot_mask  # noqa: F401  (open3d)

        return self._robot

    def run(
        self, inp: PerceptionInput, mode: PerceptionMode = PerceptionMode.GRASP, robot: RobotModel | None = None
    ) -> PerceptionResult:
        """Run every stage on one frame; the result holds every product and a StageTiming per stage.

        ``robot``: the model whose joint positions the frame carries (a recording's own robot) for
        the self-filter; None: the pipeline's (see :meth:`robot`).
        """
        width = self.config.resolution.working_width_px
        working = inp.resized(width) if 0 < width < inp.shape[1] else inp
        state = PipelineState(working, mode, robot=robot)
        timings = []
        for stage in self.stages:
            start, cpu = time.perf_counter(), time.process_time()
            state = stage.run(state)
            timings.append(StageTiming(stage.name, time.perf_counter() - start, time.process_time() - cpu))
        result = PerceptionResult.from_state(state, tuple(timings))
        if working is inp:
            return result
        start, cpu = time.perf_counter(), time.process_time()
        mapped = replace(
            result.candidate_set, candidates=_full_resolution(result.candidates, inp, self.config.geometry)
        )
        *stages, last = result.timings  # mapping back is part of the candidates' stage
        return replace(
            result,
            source=inp,
            candidate_set=mapped,
            timings=(
                *stages,
                StageTiming(
                    last.name,
                    last.seconds + time.perf_counter() - start,
                    last.cpu_seconds + time.process_time() - cpu,
                ),
            ),
        )


def _full_resolution(
    candidates: tuple[Candidate, ...], inp: PerceptionInput, geometry: GeometryConfig
) -> tuple[Candidate, ...]:
    """The working-resolution candidates on the input's pixels: each mask upsampled, its points the
    input's points with depth under it inside the workspace (the anchor, a 3D point, stays)."""
    h, w = inp.shape
    k = inp.intrinsics
    R, t = inp.T_base_camera[:3, :3], inp.T_base_camera[:3, 3]
    origin, camera_range, _ = workspace_limits(geometry, inp.T_base_camera, inp.mount)
    out = []
    small_h, small_w = candidates[0].mask.shape if candidates else (h, w)
    sx, sy = w / small_w, h / small_h
    for c in candidates:
        rows, cols = np.flatnonzero(c.mask.any(axis=1)), np.flatnonzero(c.mask.any(axis=0))
        # the mask's box at full resolution, filled as cv2.INTER_NEAREST would (source pixel floor(x / scale))
        v0, v1 = max(0, int(rows[0] * sy) - 1), min(h, int(np.ceil((rows[-1] + 1) * sy)) + 1)
        u0, u1 = max(0, int(cols[0] * sx) - 1), min(w, int(np.ceil((cols[-1] + 1) * sx)) + 1)
        mask = np.zeros((h, w), bool)
        src_v = np.minimum((np.arange(v0, v1) / sy).astype(np.int64), small_h - 1)
        src_u = np.minimum((np.arange(u0, u1) / sx).astype(np.int64), small_w - 1)
        mask[v0:v1, u0:u1] = c.mask[np.ix_(src_v, src_u)]
        v, u = np.nonzero(mask[v0:v1, u0:u1] & (inp.depth_m[v0:v1, u0:u1] > 0))
        v, u = v + v0, u + u0
        z = inp.depth_m[v, u].astype(np.float64)
        points = np.column_stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z])
        if origin is not None:
            points = points[
                np.einsum("ij,ij->i", points - origin, points - origin)
                <= (geometry.workspace_radius_m + geometry.workspace_margin_m) ** 2
            ]
        if camera_range is not None:
            points = points[np.einsum("ij,ij->i", points, points) <= camera_range**2]
        points_base = np.einsum("ij,kj->ik", points, R) + t if len(points) else c.points_base
        out.append(replace(c, mask=mask, points_base=points_base))
    return tuple(out)


def run_pipeline(
    inp: PerceptionInput,
    config: PerceptionConfig | None = None,
    mode: PerceptionMode = PerceptionMode.GRASP,
    robot: RobotModel | None = None,
) -> PerceptionResult:
    """F_static on one frame (builds the stages each call; keep a :class:`Pipeline` for many frames)."""
    return Pipeline(config, robot).run(inp, mode)
