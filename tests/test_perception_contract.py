"""The contract every stage keeps: its constructor only stores parameters, and ``run`` is deterministic
and leaves its input state alone. Runs over all eleven stages and the two default backends."""

from __future__ import annotations

import copy
import dataclasses
import inspect
from enum import Enum

import numpy as np
import pytest

from guider_viz.perception import STAGE_NAMES, PerceptionConfig, PerceptionMode, Pipeline, build_stages
from guider_viz.perception.backends import BackendConfig, InstanceMasks
from guider_viz.perception.products import PipelineState
from guider_viz.perception.saliency import ColorGeometrySaliency
from guider_viz.perception.segmentation import RegionGrowingSegmentation

from test_perception_truth import synthetic_scene

SCENE = [(0.0, 0.0, 0.05, 0.05, 0.03), (0.1, 0.02, 0.12, 0.12, 0.05), (-0.1, 0.05, 0.015, 0.1, 0.04)]


def same(a: object, b: object) -> bool:
    """Deep equality of products: dataclasses, sequences, mappings, arrays (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a == b


def _parameters(cls: type) -> list[str]:
    return [name for name in inspect.signature(cls.__init__).parameters if name != "self"]


STAGES = build_stages(PerceptionConfig())
FIELDS = [
    "cloud",
    "plane",
    "clusters",
    "saliency",
    "objects",
    "fused",
    "gripper",
    "morphological",
    "advanced",
    "refined",
    "candidates",
]


@pytest.fixture(scope="module")
def states() -> list[PipelineState]:
    """The state before each stage on a synthetic scene (index i: what stage i receives)."""
    state = PipelineState(synthetic_scene(SCENE), PerceptionMode.GRASP)
    out = []
    for stage in STAGES:
        out.append(state)
        state = stage.run(state)
    return out


def test_the_stages_carry_the_papers_names_in_order():
    assert tuple(s.name for s in STAGES) == STAGE_NAMES
    assert len(set(STAGE_NAMES)) == 11


@pytest.mark.parametrize(
    "stage",
    STAGES + (ColorGeometrySaliency(BackendConfig()), RegionGrowingSegmentation(BackendConfig())),
    ids=list(STAGE_NAMES) + ["default saliency backend", "default segmentation backend"],
)
def test_constructor_only_stores_its_parameters(stage):
    names = _parameters(type(stage))
    assert sorted(vars(stage)) == sorted(names)
    clone = type(stage)(**{name: getattr(stage, name) for name in names})
    assert all(getattr(clone, name) is getattr(stage, name) for name in names)


@pytest.mark.parametrize("index", range(len(STAGES)), ids=STAGE_NAMES)
def test_run_is_deterministic_and_leaves_its_input_alone(states, index):
    stage, state = STAGES[index], states[index]
    before = copy.deepcopy(state)
    first = stage.run(state)
    second = type(stage)(**{name: getattr(stage, name) for name in _parameters(type(stage))}).run(state)
    assert same(state, before)
    produced = getattr(first, FIELDS[index])
    assert produced is not None and same(produced, getattr(second, FIELDS[index]))
    untouched = [f for f in FIELDS if f != FIELDS[index]]
    assert all(getattr(first, f) is getattr(state, f) for f in untouched)


def test_a_stage_run_out_of_order_says_what_it_misses():
    with pytest.raises(RuntimeError, match="point cloud"):
        STAGES[1].run(PipelineState(synthetic_scene(SCENE), PerceptionMode.GRASP))


def test_default_backends_are_deterministic_and_well_formed(states):
    from guider_viz.perception.products import make_evidence

    state = states[3]
    evidence = make_evidence(state.input, state.cloud, state.plane)
    saliency = ColorGeometrySaliency(BackendConfig())
    s1, s2 = saliency.saliency(evidence), saliency.saliency(evidence)
    assert s1.dtype == np.float32 and s1.shape == state.input.shape and np.array_equal(s1, s2)
    assert 0.0 <= s1.min() and s1.max() <= 1.0
    masks = RegionGrowingSegmentation(BackendConfig()).segment(evidence)
    assert isinstance(masks, InstanceMasks) and masks.masks.dtype == bool
    assert same(masks, RegionGrowingSegmentation(BackendConfig()).segment(evidence))
    assert not (masks.masks & ~evidence.clearance_mask).any()  # region growing stays inside M


def test_the_whole_pipeline_is_deterministic():
    pipeline = Pipeline()
    inp = synthetic_scene(SCENE)
    for mode in PerceptionMode:
        a, b = pipeline.run(inp, mode), Pipeline().run(inp, mode)
        assert [t.name for t in a.timings] == list(STAGE_NAMES)
        assert same(a.candidates, b.candidates) and same(a.refined, b.refined)


def test_same_compares_what_it_should():
    assert same(np.array([np.nan, 1.0]), np.array([np.nan, 1.0]))
    assert not same(np.array([1, 2]), np.array([1, 3]))
    assert not same(PerceptionMode.GRASP, PerceptionMode.OBJECT) and isinstance(PerceptionMode.GRASP, Enum)


class _WrongSize:
    name = "wrong"

    def saliency(self, evidence):
        return np.zeros((4, 4), np.float32)

    def segment(self, evidence):
        return InstanceMasks(np.zeros((1, 4, 4), bool), np.ones(1, np.float32))


def test_a_backend_returning_the_wrong_shape_is_a_clear_error(states):
    from guider_viz.errors import GuiderVizError
    from guider_viz.perception.config import FilterConfig
    from guider_viz.perception.saliency import SaliencyStage
    from guider_viz.perception.segmentation import FilteringStage

    with pytest.raises(GuiderVizError, match="saliency backend 'wrong' returned shape"):
        SaliencyStage(_WrongSize()).run(states[3])
    with pytest.raises(GuiderVizError, match="segmentation backend 'wrong' returned masks"):
        FilteringStage(_WrongSize(), FilterConfig()).run(states[4])
