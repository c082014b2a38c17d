"""Parameter sweeps: dotted names into the frozen configs, grid and random points, ranking, outputs."""

from __future__ import annotations

import csv
import io
import tomllib
from pathlib import Path

import pytest

from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.engines import LocalEngine
from guider_viz.errors import ConfigError
from guider_viz.evaluation import EvaluationConfig, evaluate
from guider_viz.intent import load_intent_config
from guider_viz.intent.config import ApproachAxis
from guider_viz.perception.config import load_perception_config
from guider_viz.replay import Latency, ReplayConfig
from guider_viz.sweep import (
    Axis,
    PointResult,
    best_toml,
    is_setting,
    overridden,
    parse_axis,
    points,
    ranked,
    run_sweep,
    setting_value,
    summarise,
    with_setting,
    write_sweep,
)

BASE = EvaluationConfig()
FIXED = ReplayConfig(Latency.FIXED, 0.5)


def test_dotted_names_reach_nested_settings():
    assert setting_value(BASE, "intent.guider.beta") == BASE.intent.guider.beta
    changed = with_setting(BASE, "intent.guider.motion.smoothing_s", 0.25)
    assert changed.intent.guider.motion.smoothing_s == 0.25
    assert changed.intent.dragan == BASE.intent.dragan and changed.perception == BASE.perception  # nothing else moves
    assert with_setting(BASE, "perception.geometry.clearance_m", 0.01).perception.geometry.clearance_m == 0.01


def test_values_take_the_settings_type():
    assert parse_axis("intent.guider.beta=1,2,4", BASE) == Axis("intent.guider.beta", (1.0, 2.0, 4.0))
    assert parse_axis("intent.guider.use_prior=true,false", BASE).values == (True, False)
    assert parse_axis("intent.guider.approach_axis=candidate", BASE).values == (ApproachAxis.CANDIDATE,)
    assert parse_axis("perception.clustering.min_samples=2,4,4", BASE).values == (2, 4)  # ints; repeats once


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("intent.guider.betta=1", r"unknown setting 'intent.guider.betta': intent.guider has .*beta"),
        ("intent.nope.beta=1", r"intent has .*guider"),
        ("intent.guider=1", r"is a section; name one of its settings: .*beta"),
        ("replay.fixed_latency_s=1", r"starts with one of intent, perception"),
        ("intent.guider.beta=-1", r"intent.guider.beta=-1.0: guider beta must be > 0"),
        ("intent.guider.beta=fast", r"expected a number"),
        ("intent.guider.use_prior=yes", r"expected true or false"),
        ("intent.guider.approach_axis=sideways", r"expected one of vertical, candidate"),
        ("perception.clustering.min_samples=2.5", r"expected an integer"),
        ("intent.guider.beta", r"NAME=VALUE"),
    ],
)
def test_bad_settings_are_clear_errors(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_axis(text, BASE)


def test_grid_and_random_points():
    axes = [Axis("intent.guider.beta", (1.0, 2.0, 4.0)), Axis("perception.geometry.clearance_m", (0.01, 0.015))]
    grid = points(axes)
    assert len(grid) == 6 and grid[0] == {"intent.guider.beta": 1.0, "perception.geometry.clearance_m": 0.01}
    drawn = points(axes, "random", samples=4, seed=3)
    assert len(drawn) == 4 and all(p in grid for p in drawn) and len({tuple(p.values()) for p in drawn}) == 4
    assert drawn == points(axes, "random", samples=4, seed=3)  # seeded
    assert points(axes, "random", samples=99) == grid  # more samples than points: all of them
    with pytest.raises(ConfigError, match="--samples"):
        points(axes, "random")
    with pytest.raises(ConfigError, match="swept twice"):
        points(axes + axes[:1])


def test_is_setting_tells_settings_from_paths(tmp_path):
    assert is_setting("intent.guider.beta=1,2")
    assert not is_setting(str(tmp_path))
    odd = tmp_path / "intent.x=1"
    odd.mkdir()
    assert not is_setting(str(odd))  # an existing path stays a path


def _row(estimator: str, within: int, tcp: float | None) -> dict:
    return {
        "estimator": estimator,
        "steps": 2,
        "scored": 2,
        "target_within": 2,
        "tcp_within_8s": within,
        "full_stability": 0,
        "never_confident": 0,
        "tcp_mean_s": tcp,
        "tcp_median_s": tcp,
        "rtcp_mean_s": None,
        "stability_mean": 0.5,
        "stability_median": 0.5,
    }


def test_ranking_and_the_best_toml_round_trip(tmp_path):
    results = [
        PointResult({"intent.guider.beta": 1.0, "perception.geometry.clearance_m": 0.01}, (_row("guider", 1, 2.0),)),
        PointResult({"intent.guider.beta": 4.0, "perception.geometry.clearance_m": 0.01}, (_row("guider", 2, 5.0),)),
        PointResult({"intent.guider.beta": 8.0, "perception.geometry.clearance_m": 0.015}, (_row("guider", 2, 3.0),)),
    ]
    assert [r.settings["intent.guider.beta"] for r, _ in ranked(results, "tcp_within_8s", "guider")] == [8.0, 4.0, 1.0]
    assert [r.settings["intent.guider.beta"] for r, _ in ranked(results, "tcp_mean", "guider")] == [1.0, 8.0, 4.0]
    best = write_sweep(results, tmp_path, "tcp_within_8s", "guider", ["a note"])
    assert best is results[2]
    text = (tmp_path / "best.toml").read_text()
    assert tomllib.loads(text) == {
        "intent": {"guider": {"beta": 8.0}},
        "perception": {"geometry": {"clearance_m": 0.015}},
    }
    assert load_intent_config(tmp_path / "best.toml").guider.beta == 8.0
    assert load_perception_config(tmp_path / "best.toml").geometry.clearance_m == 0.015
    assert "a note" in (tmp_path / "sweep.md").read_text()
    assert (tmp_path / "sweep.png").stat().st_size > 0 and (tmp_path / "sweep.svg").exists()
    enum_best = PointResult(
        {"intent.guider.approach_axis": ApproachAxis.CANDIDATE, "intent.guider.use_prior": False}, ()
    )
    assert tomllib.loads(best_toml(enum_best, "tcp_mean", "guider")) == {
        "intent": {"guider": {"approach_axis": "candidate", "use_prior": False}}
    }


def test_scenario_overrides_of_a_swept_setting_are_noted(sample_dir):
    base = EvaluationConfig(perception=load_perception_config(sample_dir / "guider-viz.toml"))
    notes = overridden(base, ["perception.geometry.clearance_m", "intent.guider.beta"])
    assert len(notes) == 1 and "finding_belongings" in notes[0]


@pytest.fixture(scope="module")
def recording(sample_dir: Path) -> Path:
    return sample_dir / "fetching_medicine_trial1"


def test_a_sweep_is_each_point_evaluated_on_its_own(recording, tmp_path):
    base = EvaluationConfig(estimators=("guider", "dragan"), replay=FIXED)
    settings = points([parse_axis("intent.guider.beta=1,16", base)])
    cache = ResultCache(tmp_path, enabled=False)
    results = run_sweep([recording], base, settings, None, cache, LocalEngine(1))
    for point, result in zip(settings, results):
        alone = evaluate(
            [recording], with_setting(base, "intent.guider.beta", point["intent.guider.beta"]), None, cache
        )
        assert result == summarise(point, alone)
    assert [row["estimator"] for row in results[0].rows] == ["guider", "dragan"]
    assert results[0].rows[1] == results[1].rows[1]  # beta is guider's: dragan does not change
    assert results[0].rows[0]["steps"] == 2


def test_cli_sweep_writes_the_table_figure_and_best(recording, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GUIDER_VIZ_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "sweep"
    assert (
        main(
            [
                "sweep",
                str(recording),
                "intent.guider.beta=1,16",
                "--latency",
                "fixed",
                "--out",
                str(out),
                "--objective",
                "stability_mean",
            ]
        )
        == 0
    )
    rows = list(csv.DictReader(io.StringIO((out / "sweep.csv").read_text())))
    assert [r["intent.guider.beta"] for r in rows] == ["1", "16"] and {r["estimator"] for r in rows} == {"guider"}
    best = max(rows, key=lambda r: (float(r["stability_mean"]), -float(r["tcp_mean_s"] or "inf")))
    assert tomllib.loads((out / "best.toml").read_text())["intent"]["guider"]["beta"] == float(
        best["intent.guider.beta"]
    )
    assert "best for guider by stability_mean" in capsys.readouterr().out
    assert (out / "sweep.md").exists() and (out / "sweep.svg").exists()


def test_cli_sweep_rejects_bad_input_before_running(recording, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(recording), "intent.guider.betta=1", "--out", str(out)]) == 2
    assert "unknown setting 'intent.guider.betta'" in capsys.readouterr().err
    assert main(["sweep", str(recording), "intent.guider.beta=1", "--objective", "speed", "--out", str(out)]) == 2
    assert "unknown objective 'speed'" in capsys.readouterr().err
    assert main(["sweep", str(recording), "intent.guider.beta=1", "--best-for", "dragan", "--out", str(out)]) == 2
    assert "not among the evaluated estimators" in capsys.readouterr().err
    assert not out.exists()
