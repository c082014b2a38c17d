"""Calibration of the estimators on labelled goal-set steps, and the simulated operator styles it learns from."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest

from guider_viz.cli import main
from guider_viz.goals import load_goal_set
from guider_viz.intent import IntentConfig, load_intent_config
from guider_viz.intent.calibrate import (SPACES, calibrate_estimator, calibrated_intent, parameter_vectors,
                                         toml_fragment, with_parameters)
from guider_viz.intent.config import intent_config_from_dict
from guider_viz.labelled_steps import goal_set_dataset
from guider_viz.sim.goalset import simulate_goal_set
from guider_viz.sim.operator import OperatorParams, OperatorStyle, Tracking, style_params


@pytest.fixture(scope="module")
def fast_steps(tmp_path_factory):
    folder = simulate_goal_set("fast", tmp_path_factory.mktemp("goalsets"), trials=3, steps_per_trial=1, seed=3)
    steps = goal_set_dataset(folder / "trajectories", load_goal_set(folder / "goals.json"), folder / "labels.json")
    assert len(steps) == 3 and all(s.labelled for s in steps)
    return folder, steps


def test_the_default_style_is_the_sample_operator():
    params, tracking = style_params("joystick")
    assert params == OperatorParams() and tracking == Tracking((50.0, 50.0), 0.0)


@pytest.mark.parametrize("style", list(OperatorStyle))
def test_every_style_reaches_its_targets(tmp_path, style):
    folder = simulate_goal_set(style, tmp_path, trials=1, steps_per_trial=2, seed=11)
    steps = goal_set_dataset(folder / "trajectories", load_goal_set(folder / "goals.json"), folder / "labels.json")
    _, tracking = style_params(style)
    assert len(steps) == 2
    for step in steps:
        at_grasp = step.positions[np.searchsorted(step.times_ns, step.grasp_ns) - 1]
        assert np.linalg.norm(at_grasp - step.target_point) < 0.02 + 4 * tracking.noise_m
        assert len(step.candidates) >= 2 and step.target_object_id in [c.object_id for c in step.candidates]
        rate = 1e9 / np.median(np.diff(step.times_ns))
        assert tracking.rate_hz[0] - 0.5 <= rate <= tracking.rate_hz[1] + 0.5
    assert steps[0].target_object_id not in [c.object_id for c in steps[1].candidates]  # grasped: gone


def test_parameter_vectors_start_with_the_defaults_and_stay_in_range():
    base = IntentConfig()
    for name, space in SPACES.items():
        vectors = parameter_vectors(name, base, 9, seed=1)
        assert len(vectors) == 9
        cfg = with_parameters(base, name, vectors[0])
        assert cfg == base  # the defaults, unchanged
        for v in vectors[1:]:
            for p in space:
                assert p.low * 0.999 <= v[p.name] <= p.high * 1.001
            with_parameters(base, name, v)  # every vector is a valid config
    motion = with_parameters(base, "guider", {"motion.smoothing_s": 0.02, "beta": 9.0})
    assert motion.guider.motion.smoothing_s == 0.02 and motion.guider.beta == 9.0 and motion.dragan == base.dragan


def test_calibration_improves_on_bad_defaults_and_cross_validates(fast_steps):
    _, steps = fast_steps
    base = replace(IntentConfig(), dragan=replace(IntentConfig().dragan, beta_per_m=2.0))  # far too irrational
    groups = [s.trial for s in steps]
    cal = calibrate_estimator(steps, groups, "dragan", base, count=9)
    assert cal.vectors[0] == {"beta_per_m": 2.0}
    assert cal.parameters["beta_per_m"] > 2.0 and cal.train["logprob"] > cal.default["logprob"] + 0.1
    assert len(cal.picks) == 3 and len(cal.cross_validated) == 3
    assert all(m.estimator == "dragan" for m in cal.cross_validated)
    tcp = calibrate_estimator(steps, groups, "dragan", base, objective="tcp", min_stability=0.5, count=9)
    assert tcp.train["tcp_s"] <= tcp.default["tcp_s"] and tcp.train["stability"] >= 0.5
    guider = calibrate_estimator(steps, groups, "guider", base, count=9)
    uniform = calibrate_estimator(steps, groups, "guider-uniform", base, count=9, follow=guider)  # one config section
    assert uniform.chosen == guider.chosen and np.array_equal(uniform.picks, guider.picks)
    assert all(m.estimator == "guider-uniform" for m in uniform.cross_validated)


def test_toml_fragment_round_trips(fast_steps):
    _, steps = fast_steps
    groups = [s.trial for s in steps]
    cals = [calibrate_estimator(steps, groups, name, IntentConfig(), count=5) for name in ("guider", "velocity-angle")]
    parsed = intent_config_from_dict(tomllib.loads(toml_fragment(cals, "test"))["intent"])
    assert parsed == calibrated_intent(IntentConfig(), cals)
    assert parsed.guider.beta == pytest.approx(cals[0].parameters["beta"])
    assert parsed.velocity_angle.max_angle_deg == pytest.approx(cals[1].parameters["max_angle_deg"])


def test_calibrate_command_writes_a_fragment_that_evaluate_takes(fast_steps, tmp_path, capsys):
    folder, _ = fast_steps
    goals = ["--goals", str(folder / "goals.json"), "--labels", str(folder / "labels.json")]
    fragment = tmp_path / "intent.toml"
    assert main(["calibrate", str(folder / "trajectories"), *goals, "--estimator", "guider,dragan", "--samples", "8",
                 "--out", str(fragment), "--comparison", str(tmp_path / "cmp.md")]) == 0
    printed = capsys.readouterr().out
    assert "held-out" in printed and "| guider |" in printed and "default / calibrated (held-out)" in printed
    text = fragment.read_text()
    assert "[intent.guider]" in text and "[intent.guider.motion]" in text and "[intent.dragan]" in text
    assert load_intent_config(fragment).estimators == IntentConfig().estimators  # a valid [intent] config
    out = tmp_path / "report"
    assert main(["evaluate", str(folder / "trajectories"), *goals, "--estimator", "all", "--config", str(fragment),
                 "--out", str(out)]) == 0
    assert (out / "comparison.md").is_file()
    assert main(["calibrate", str(folder / "trajectories"), "--goals", str(folder / "goals.json"), "--out",
                 str(fragment)]) == 2  # no labels: nothing to fit
    assert "no labelled steps" in capsys.readouterr().err
