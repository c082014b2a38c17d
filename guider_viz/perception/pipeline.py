"""F_static: the eleven stages of the paper's Table I run in order, each timed under its name.

``Pipeline(config)`` builds the stages once (loading any neural backend's weights) and runs
any number of frames; :func:`run_pipeline` is the one-frame shorthand.
"""

from __future__ import annotations

import time
from typing import Protocol

from guider_viz.perception.backends import make_saliency_backend, make_segmentation_backend
from guider_viz.perception.candidates import RescalingStage
from guider_viz.perception.config import PerceptionConfig, PerceptionMode
from guider_viz.perception.fusion import FusionStage, RefinedCombinationStage
from guider_viz.perception.geometry import ClusteringStage, PlaneFittingStage, ReconstructionStage
from guider_viz.perception.graspability import AdvancedGraspabilityStage, GripperBoxStage, MorphologicalStage
from guider_viz.perception.products import PerceptionInput, PerceptionResult, PipelineState
from guider_viz.perception.saliency import SaliencyStage
from guider_viz.perception.segmentation import FilteringStage
from guider_viz.types import StageTiming


class Stage(Protocol):
    """One stage: its constructor only stores parameters; ``run`` adds its product to the state."""

    name: str

    def run(self, state: PipelineState) -> PipelineState: ...


def build_stages(config: PerceptionConfig) -> tuple[Stage, ...]:
    """The eleven stages for ``config``, in the paper's order."""
    return (
        ReconstructionStage(config.geometry),
        PlaneFittingStage(config.geometry),
        ClusteringStage(config.clustering),
        SaliencyStage(make_saliency_backend(config.saliency)),
        FilteringStage(make_segmentation_backend(config.segmentation), config.filtering),
        FusionStage(config.fusion),
        GripperBoxStage(config.gripper),
        MorphologicalStage(config.gripper),
        AdvancedGraspabilityStage(config.gripper),
        RefinedCombinationStage(config.fusion, config.gripper),
        RescalingStage(config.candidates),
    )


class Pipeline:
    """The static pipeline for one config, reusable across frames."""

    def __init__(self, config: PerceptionConfig | None = None) -> None:
        self.config = config if config is not None else PerceptionConfig()
        self.stages = build_stages(self.config)

    def run(self, inp: PerceptionInput, mode: PerceptionMode = PerceptionMode.GRASP) -> PerceptionResult:
        """Run every stage on one frame; the result holds every product and a StageTiming per stage."""
        state = PipelineState(inp, mode)
        timings = []
        for stage in self.stages:
            start = time.perf_counter()
            state = stage.run(state)
            timings.append(StageTiming(stage.name, time.perf_counter() - start))
        return PerceptionResult.from_state(state, tuple(timings))


def run_pipeline(inp: PerceptionInput, config: PerceptionConfig | None = None,
                 mode: PerceptionMode = PerceptionMode.GRASP) -> PerceptionResult:
    """F_static on one frame (builds the stages each call; keep a :class:`Pipeline` for many frames)."""
    return Pipeline(config).run(inp, mode)
