"""Calibration of the estimators on labelled goal-set steps, and the simulated operator styles it learns from."""

from __future__ import annotations

import re
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from guider_viz.cli import main
from guider_viz.goals import load_goal_set
from guider_viz.intent import IntentConfig, load_intent_config
from guider_viz.intent.calibrate import (
    SPACES,
    calibrate_estimator,
    calibrated_intent,
    edge_parameters,
    local_vectors,
    objective_values,
    parameter_vectors,
    summary_rows,
    toml_fragment,
    with_parameters,
)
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
        for v in local_vectors(name, vectors[0], 4, 0.1, (0, 0)):  # around the defaults (a 0 on a log scale too)
            assert all(p.low * 0.999 <= v[p.name] <= p.high * 1.001 for p in space)
            with_parameters(base, name, v)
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


def test_a_calibration_says_when_no_parameter_matters(fast_steps):
    """dragan's TCP and stability with a uniform prior do not depend on beta (the argmax of its belief is the goal
    with the most progress): the calibration keeps the defaults and says so instead of reporting a fit."""
    _, steps = fast_steps
    groups = [s.trial for s in steps]
    tcp = calibrate_estimator(steps, groups, "dragan", IntentConfig(), objective="tcp", count=9)
    assert tcp.insensitive and tcp.chosen == 0 and (tcp.picks == 0).all()
    note = "every vector gave every step the same TCP and stability"
    assert note in toml_fragment([tcp]) and note in summary_rows([tcp])[0]["parameters"]
    for sensitive in (
        calibrate_estimator(steps, groups, "dragan", IntentConfig(), count=9),  # its log-probability does depend
        calibrate_estimator(steps, groups, "guider", IntentConfig(), objective="tcp", count=9),
    ):
        assert not sensitive.insensitive and "no parameter matters" not in toml_fragment([sensitive])


def test_a_fit_at_an_end_of_a_searched_range_is_flagged(fast_steps):
    """A scale fitted at an end of its search window may be better outside it: the summary and the fragment say so
    (a linear parameter spans its domain, so prior_weight at 0 or 1 is no warning)."""
    _, steps = fast_steps
    groups = [s.trial for s in steps]
    cal = calibrate_estimator(steps, groups, "javdani", IntentConfig(), count=5)  # log-probability: sensitive
    assert not cal.insensitive
    inside = {"huber_delta_m": 0.05, "cost_per_m": 40.0}
    assert edge_parameters(replace(cal, vectors=[inside], chosen=0)) == []
    top = next(p.high for p in SPACES["javdani"] if p.name == "cost_per_m")
    at_top = replace(cal, vectors=[{"huber_delta_m": 0.05, "cost_per_m": top}], chosen=0)
    assert edge_parameters(at_top) == ["cost_per_m"]
    note = "at an end of the searched range, the best value may lie beyond it: cost_per_m"
    assert note in toml_fragment([at_top]) and note in summary_rows([at_top])[0]["parameters"]
    guider = calibrate_estimator(steps, groups, "guider", IntentConfig(), count=3)
    chosen = {**guider.parameters, "prior_weight": 0.0, "beta": 0.5}  # beta at the bottom of 0.5-500
    assert edge_parameters(replace(guider, vectors=[chosen], chosen=0)) == ["beta"]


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
    assert (
        main(
            [
                "calibrate",
                str(folder / "trajectories"),
                *goals,
                "--estimator",
                "guider,dragan",
                "--samples",
                "8",
                "--out",
                str(fragment),
                "--comparison",
                str(tmp_path / "cmp.md"),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "held-out" in printed and "| guider |" in printed and "default / calibrated (held-out)" in printed
    assert "guider at each baseline's held-out stability" in printed and "| dragan |" in printed
    text = fragment.read_text()
    assert "[intent.guider]" in text and "[intent.guider.motion]" in text and "[intent.dragan]" in text
    assert load_intent_config(fragment).estimators == IntentConfig().estimators  # a valid [intent] config
    out = tmp_path / "report"
    assert (
        main(
            [
                "evaluate",
                str(folder / "trajectories"),
                *goals,
                "--estimator",
                "all",
                "--config",
                str(fragment),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "comparison.md").is_file()
    assert (
        main(["calibrate", str(folder / "trajectories"), "--goals", str(folder / "goals.json"), "--out", str(fragment)])
        == 2
    )  # no labels: nothing to fit
    assert "no labelled steps" in capsys.readouterr().err


def test_a_footprint_prior_is_opt_in_target_agnostic_and_leaves_the_trajectories_alone(tmp_path):
    from guider_viz.sim.goalset import footprint_prior
    from guider_viz.sim.scene import build_scene, load_scenario

    plain = simulate_goal_set("hesitant", tmp_path / "plain", trials=2, steps_per_trial=2, seed=5)
    with_prior = simulate_goal_set(
        "hesitant", tmp_path / "prior", trials=2, steps_per_trial=2, seed=5, prior="footprint"
    )
    assert (plain / "labels.json").read_text() == (with_prior / "labels.json").read_text()
    for csv in (plain / "trajectories").iterdir():
        assert csv.read_bytes() == (with_prior / "trajectories" / csv.name).read_bytes()
    assert all(g.prior is None for gs in load_goal_set(plain / "goals.json").by_trajectory.values() for g in gs)
    goals = load_goal_set(with_prior / "goals.json")
    steps = goal_set_dataset(with_prior / "trajectories", goals, with_prior / "labels.json")
    for step in steps:
        scene = build_scene(
            load_scenario(step.scenario),
            1000 * list(OperatorStyle).index(OperatorStyle.HESITANT) + 5 + int(step.recording.rsplit("_", 1)[1]) - 1,
        )
        by_id = dict(zip((o.object_id for o in scene.objects), footprint_prior(scene.objects)))
        expected = np.array([by_id[c.object_id] for c in step.candidates])
        assert step.prior == pytest.approx(expected / expected.sum(), abs=1e-5)  # from the scene alone, not the target
        big = max(scene.objects, key=lambda o: o.size[0] * o.size[1])
        assert by_id[big.object_id] == max(by_id.values())
    with pytest.raises(ValueError, match="unknown goal-set prior"):
        simulate_goal_set("fast", tmp_path / "bad", trials=1, prior="oracle")


def test_calibrate_searches_the_same_number_of_vectors_for_every_estimator(fast_steps, tmp_path, capsys):
    folder, _ = fast_steps
    assert (
        main(
            [
                "calibrate",
                str(folder / "trajectories"),
                "--goals",
                str(folder / "goals.json"),
                "--labels",
                str(folder / "labels.json"),
                "--estimator",
                "guider,vosa",
                "--samples",
                "6",
                "--out",
                str(tmp_path / "intent.toml"),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "calibrating guider" in err and "calibrating vosa" in err
    assert err.count("6/6") >= 2  # both progress bars ran to the same budget


def test_guider_is_compared_with_each_baseline_at_that_baselines_stability(tmp_path):
    from guider_viz.intent.calibrate import (
        at_stability,
        cross_validated_choice,
        equal_stability_markdown,
        equal_stability_rows,
        figures,
    )

    folder = simulate_goal_set("hesitant", tmp_path, trials=3, steps_per_trial=2, seed=7)
    steps = [
        s
        for s in goal_set_dataset(folder / "trajectories", load_goal_set(folder / "goals.json"), folder / "labels.json")
        if s.labelled
    ]
    groups = [s.trial for s in steps]
    guider = calibrate_estimator(steps, groups, "guider", IntentConfig(), objective="tcp", count=12)
    vosa = calibrate_estimator(steps, groups, "vosa", IntentConfig(), objective="tcp", count=12)
    # with no bound every vector is feasible: each fold takes the fastest vector on its training trials
    _, picks = cross_validated_choice(guider.scores, groups, "tcp", 0.0)
    for j, g in enumerate(groups):
        train = [k for k, h in enumerate(groups) if h != g]
        assert picks[j] == int(np.argmin(guider.scores.tcp_s[:, train].mean(axis=1)))
    assert at_stability(guider, 0.0) == figures(guider.scores, picks)
    rows = equal_stability_rows(guider, [guider, vosa])
    assert [r["baseline"] for r in rows] == ["vosa"]  # never compared with itself
    row = rows[0]
    assert row["stability_bound"] == vosa.held_out["stability"] and row["baseline_tcp_s"] == vosa.held_out["tcp_s"]
    assert row == {
        **row,
        **{
            k: at_stability(guider, row["stability_bound"])[v]
            for k, v in (("tcp_s", "tcp_s"), ("stability", "stability"))
        },
    }
    assert row["faster"] == (row["tcp_s"] < row["baseline_tcp_s"] and row["stability"] >= row["stability_bound"] - 1e-9)
    assert "| vosa |" in equal_stability_markdown(guider, rows)


def test_local_refinement_searches_each_fold_on_its_own_training_trials(fast_steps):
    """The search after the grid: each fit may choose only among the grid and the points around its own best,
    so what a fold may choose does not change when its held-out trial does (its held-out figures stay honest)."""
    _, steps = fast_steps
    groups = [s.trial for s in steps]
    base = IntentConfig()
    plain = calibrate_estimator(steps, groups, "dragan", base, objective="tcp", count=5)
    cal = calibrate_estimator(steps, groups, "dragan", base, objective="tcp", count=5, refine=3, rounds=2)
    assert cal.vectors[:5] == plain.vectors and len(cal.vectors) > 5 and cal.allowed.shape == (4, len(cal.vectors))
    assert cal.allowed[:, :5].all() and (cal.allowed.sum(axis=1) == 5 + 2 * 3).all()  # the grid, 3 points a round
    objective = objective_values(cal.scores, np.array([1, 2]), "tcp", 0.9)  # fold 1: trained on steps 1 and 2
    assert cal.picks[0] == np.flatnonzero(cal.allowed[1])[np.argmax(objective[cal.allowed[1]])]
    assert cal.held_out["tcp_s"] <= plain.held_out["tcp_s"] + 5.0  # sane, not a claim of improvement

    moved = replace(steps[0], positions=steps[0].positions + np.array([0.05, -0.03, 0.0]))  # another held-out trial
    other = calibrate_estimator([moved, *steps[1:]], groups, "dragan", base, objective="tcp", count=5, refine=3)

    def choices(c, fold):
        return sorted(tuple(sorted(c.vectors[k].items())) for k in np.flatnonzero(c.allowed[fold]))

    assert choices(other, 1) == choices(cal, 1)  # fold 1 holds out step 0's trial
    assert objective_values(other.scores, np.array([1, 2]), "tcp", 0.9)[other.picks[0]] == objective[cal.picks[0]]


def test_calibrate_command_refines_every_estimator_alike(fast_steps, tmp_path, capsys):
    folder, _ = fast_steps
    args = ["calibrate", str(folder / "trajectories"), "--goals", str(folder / "goals.json")]
    args += ["--labels", str(folder / "labels.json"), "--estimator", "dragan,vosa", "--samples", "4"]
    assert main([*args, "--refine", "2", "--rounds", "1", "--out", str(tmp_path / "intent.toml")]) == 0
    err = capsys.readouterr().err
    for name in ("dragan", "vosa"):  # 4 grid points, then 2 around each distinct best of the 4 fits (3 folds + all)
        counts = [int(c) for c in re.findall(rf"calibrating {name}: (\d+) ?vector", err)]
        assert counts and 6 <= max(counts) <= 4 + 2 * 4
    text = (tmp_path / "intent.toml").read_text()
    assert "[intent.dragan]" in text and "[intent.vosa]" in text
    load_intent_config(tmp_path / "intent.toml")  # a fragment evaluate takes


def test_calibrate_jobs_gives_the_same_fits_as_inline(fast_steps, tmp_path, capsys):
    """--jobs N: an estimator per process, and guider-uniform following guider's fit (wherever it is listed)."""
    folder, _ = fast_steps
    args = ["calibrate", str(folder / "trajectories"), "--goals", str(folder / "goals.json")]
    args += ["--labels", str(folder / "labels.json"), "--estimator", "guider-uniform,dragan,guider", "--samples", "5"]
    printed = {}
    for jobs in ("1", "2"):
        assert main([*args, "--jobs", jobs, "--out", str(tmp_path / f"intent{jobs}.toml")]) == 0
        out, err = capsys.readouterr()
        printed[jobs] = out.replace(str(tmp_path / f"intent{jobs}.toml"), "FRAGMENT")
        assert ("calibrating (local, 2 processes)" in err) == (jobs == "2")
        assert "calibrating guider-uniform (guider's fit)" in err
    assert (tmp_path / "intent1.toml").read_text() == (tmp_path / "intent2.toml").read_text()
    assert printed["1"] == printed["2"] and "guider-uniform" in printed["1"]
    assert main([*args, "--jobs", "0", "--out", str(tmp_path / "intent0.toml")]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err


def test_recordings_are_replayed_alike_in_parallel_processes(sample_dir, tmp_path):
    from guider_viz.cache import ResultCache
    from guider_viz.engines import LocalEngine
    from guider_viz.evaluation_config import EvaluationConfig, Latency, ReplayConfig
    from guider_viz.labelled_steps import recorded_steps

    paths = [sample_dir / "making_tea_trial2", sample_dir / "fetching_medicine_trial1"]
    cache, config = ResultCache(tmp_path / "cache"), EvaluationConfig(replay=ReplayConfig(Latency.FIXED))
    done: list = []
    with LocalEngine(2) as engine:
        parallel = recorded_steps(paths, config, sample_dir / "labels.sqlite", cache, done.append, engine)
    assert sorted(done) == sorted(paths) and any((tmp_path / "cache").rglob("*.pkl.z"))  # the workers' replays
    inline = recorded_steps(paths, config, sample_dir / "labels.sqlite", cache)  # read back from the cache
    assert [(s.recording, s.step_index) for s in parallel] == [(s.recording, s.step_index) for s in inline]
    assert [s.recording for s in parallel][0] == "making_tea_trial2"  # in the order of the paths
    for a, b in zip(parallel, inline):
        assert [c.candidate_id for c in a.candidates] == [c.candidate_id for c in b.candidates] and a.candidates
        assert all(np.array_equal(c.anchor_base, d.anchor_base) for c, d in zip(a.candidates, b.candidates))
        assert a.target_object_id == b.target_object_id and np.array_equal(a.prior, b.prior)
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.times_ns, b.times_ns)


def test_the_trade_off_is_the_estimators_held_out_figures_refitted_at_each_bound(fast_steps, tmp_path, capsys):
    from guider_viz.errors import ConfigError
    from guider_viz.intent.calibrate import TRADE_OFF_BOUNDS, at_stability, trade_off
    from guider_viz.report.figures import trade_off_figure

    _, steps = fast_steps
    groups = [s.trial for s in steps]
    vosa = calibrate_estimator(steps, groups, "vosa", IntentConfig(), objective="tcp", min_stability=0.95, count=8)
    curve = trade_off(vosa)
    assert curve[0] == {"bound": 0.5, **{k: at_stability(vosa, 0.5)[k] for k in ("tcp_s", "stability")}}
    assert all((a["tcp_s"], a["stability"]) != (b["tcp_s"], b["stability"]) for a, b in zip(curve, curve[1:]))
    assert [p["bound"] for p in curve] == sorted(p["bound"] for p in curve) and curve[-1]["bound"] <= 1.0
    assert {(p["tcp_s"], p["stability"]) for p in curve} == {
        (f["tcp_s"], f["stability"]) for f in (at_stability(vosa, b) for b in TRADE_OFF_BOUNDS)
    }
    assert (vosa.held_out["tcp_s"], vosa.held_out["stability"]) in {(p["tcp_s"], p["stability"]) for p in curve}

    guider = calibrate_estimator(steps, groups, "guider", IntentConfig(), objective="tcp", count=4)
    uniform = calibrate_estimator(steps, groups, "guider-uniform", IntentConfig(), objective="tcp", follow=guider)
    assert uniform.follows == "guider" and guider.follows is None
    with pytest.raises(ConfigError, match="takes guider's fit"):
        trade_off(uniform)

    fits = {c.estimator: c.held_out for c in (vosa, guider, uniform)}
    figure = trade_off_figure({"vosa": curve, "guider": trade_off(guider)}, fits, 0.95)
    ax = figure.axes[0]
    assert ax.get_legend_handles_labels()[1] == ["vosa", "guider", "guider-uniform (fit only)"]
    assert len(ax.lines) == 2 * 2 + 1 + 1  # a curve and a star each, the follower's star, the bound
    assert [tuple(x) for x in ax.lines[0].get_xydata()] == [(100 * p["stability"], p["tcp_s"]) for p in curve]


def test_calibrate_draws_the_trade_off_when_asked(fast_steps, tmp_path, capsys):
    folder, _ = fast_steps
    args = ["calibrate", str(folder / "trajectories"), "--goals", str(folder / "goals.json")]
    args += ["--labels", str(folder / "labels.json"), "--estimator", "guider,guider-uniform,dragan", "--samples", "4"]
    assert main([*args, "--out", str(tmp_path / "intent.toml"), "--trade-off", str(tmp_path / "trade_off.png")]) == 0
    assert "trade-off figure ->" in capsys.readouterr().out
    png, svg = tmp_path / "trade_off.png", tmp_path / "trade_off.svg"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and svg.read_text().lstrip().startswith("<?xml")


def test_calibrate_refuses_an_output_it_could_not_write_before_fitting(fast_steps, tmp_path, capsys):
    folder, _ = fast_steps
    args = ["calibrate", str(folder / "trajectories"), "--goals", str(folder / "goals.json")]
    args += ["--labels", str(folder / "labels.json"), "--estimator", "dragan", "--samples", "2"]
    fragment = tmp_path / "new" / "folder" / "intent.toml"
    for bad, message in ((tmp_path, "is a folder"), (tmp_path / "t.pdf", "ends in .png or .svg")):
        assert main([*args, "--out", str(fragment), "--trade-off", str(bad)]) == 2
        err = capsys.readouterr().err
        assert message in err and "calibrating" not in err  # refused before the fit
    assert not fragment.exists()
    assert main([*args, "--out", str(fragment), "--comparison", str(tmp_path / "other" / "cmp.md")]) == 0
    assert fragment.is_file() and (tmp_path / "other" / "cmp.md").is_file()  # their folders made
