"""F_static on the 20 sample steps: the true target is among the candidates in both modes.

Frames are taken at each step's trigger, T_base_camera from the recording's TF; ownership is
geometric (most of a candidate's points inside the target's ground-truth box grown by 1 cm).
"""

from __future__ import annotations

import tomllib
from collections import Counter
from functools import lru_cache

import numpy as np
import pytest

from guider_viz.perception import PerceptionMode, PerceptionResult, Pipeline
from guider_viz.types import CandidateKind

from conftest import PROJECT_ROOT
from test_perception_truth import SampleStep, load_steps, owner, sample_config, target_rank

SCENARIO_STEPS = {"making_tea": 6, "fetching_medicine": 8, "finding_belongings": 6}
MAX_PER_OBJECT = 3


@lru_cache(maxsize=None)
def _pipeline(scenario: str) -> Pipeline:
    config = sample_config()
    return Pipeline(config.for_scenario(scenario) if scenario in config.scenarios else config)


_results: dict[tuple[str, PerceptionMode], PerceptionResult] = {}


def _result(step: SampleStep, mode: PerceptionMode) -> PerceptionResult:
    key = (step.label, mode)
    if key not in _results:
        _results[key] = _pipeline(step.scenario).run(step.inp, mode)
    return _results[key]


@pytest.fixture(scope="module")
def steps(sample_dir):
    loaded = load_steps(sample_dir)
    assert Counter(s.scenario for s in loaded) == SCENARIO_STEPS
    return {s.label: s for s in loaded}


def _step_ids(scenario: str) -> list[str]:
    """Test ids of a scenario's steps, in trial and step order, from the sample trial list."""
    trials = tomllib.loads((PROJECT_ROOT / "sample_data" / "trials.toml").read_text())["trial"]
    return [f"t{t['trial']}-{s['target']}" for t in trials if t["scenario"] == scenario for s in t["steps"]]


def _step(steps: dict[str, SampleStep], scenario: str, index: int) -> SampleStep:
    return [s for s in steps.values() if s.scenario == scenario][index]


def _check_step(step: SampleStep) -> None:
    for mode, kind in (
        (PerceptionMode.GRASP, CandidateKind.GRASP_REGION),
        (PerceptionMode.OBJECT, CandidateKind.OBJECT),
    ):
        result = _result(step, mode)
        candidates = result.candidates
        assert candidates, f"{mode.value} mode: no candidates ({result.reason})"
        assert all(c.kind is kind for c in candidates)
        assert sum(c.probability for c in candidates) == pytest.approx(1.0)
        owners = [owner(c, step.present) for c in candidates]
        assert step.step.target_name in owners, f"{mode.value} mode: target {step.step.target_name} not among {owners}"
        per_object = Counter(o for o in owners if o is not None)
        assert max(per_object.values()) <= MAX_PER_OBJECT, f"{mode.value} mode: {per_object}"
        for c in candidates:  # every candidate stands on the table (z = 0), under the camera
            assert 0.0 < c.anchor_base[2] < step.inp.T_base_camera[2, 3]
            assert c.approach_base[2] < -0.99  # a top grasp: straight down
            assert 0 < c.grasp_width_m <= 0.15


@pytest.mark.parametrize("index", range(SCENARIO_STEPS["making_tea"]), ids=_step_ids("making_tea"))
def test_making_tea(steps, index):
    _check_step(_step(steps, "making_tea", index))


@pytest.mark.parametrize("index", range(SCENARIO_STEPS["fetching_medicine"]), ids=_step_ids("fetching_medicine"))
def test_fetching_medicine(steps, index):
    _check_step(_step(steps, "fetching_medicine", index))


@pytest.mark.parametrize("index", range(SCENARIO_STEPS["finding_belongings"]), ids=_step_ids("finding_belongings"))
def test_finding_belongings(steps, index):
    _check_step(_step(steps, "finding_belongings", index))


def test_summary_of_target_ranks(steps, capsys):
    """Prints the target's initial-probability rank per step and mode (reported, not asserted)."""
    lines, ranks = [], {m: [] for m in PerceptionMode}
    for label, step in steps.items():
        row = [f"{label:<48}"]
        for mode in PerceptionMode:
            result = _result(step, mode)
            rank = target_rank(result.candidates, step.present, step.step.target_name)
            ranks[mode].append(rank)
            row.append(f"{mode.value} {rank}/{len(result.candidates)}")
        lines.append("  ".join(row))
    for mode, values in ranks.items():
        found = [r for r in values if r is not None]
        lines.append(
            f"{mode.value}: target within candidates {len(found)}/{len(values)}, "
            f"rank distribution {dict(sorted(Counter(found).items()))}, top-1 {found.count(1)}"
        )
    with capsys.disabled():
        print("\n" + "\n".join(lines))
    assert all(len(v) == 20 for v in ranks.values())
    assert np.isfinite([r for v in ranks.values() for r in v if r is not None]).all()
