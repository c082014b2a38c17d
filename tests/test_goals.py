"""Goal sets: goal files, t,x,y,z CSV trajectories, their labels, and goal-set evaluation from the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from guider_viz.cli import main
from guider_viz.errors import ConfigError, LabelError, RecordingError
from guider_viz.goals import goal_candidates, load_goal_set
from guider_viz.intent import ESTIMATOR_NAMES, IntentConfig
from guider_viz.labelled_steps import evaluate_steps, goal_set_dataset
from guider_viz.metrics import StepStatus
from guider_viz.trajectory_csv import load_trajectory_csv, write_trajectory_csv

GOALS = {
    "units": "cm",
    "goals": [
        {"id": 1, "name": "cup", "position": [50, -10, 3], "prior": 1},
        {"id": 2, "name": "box", "position": [50, 10, 3], "approach": [0, 0, -2], "prior": 3},
    ],
}


def reach(goal: np.ndarray, seconds: float = 2.0, rate_hz: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """A straight reach from above the middle to ``goal``: 0.5 s still, then constant speed."""
    start = np.array([0.4, 0.0, 0.3])
    t = np.arange(0.0, 0.5 + seconds, 1.0 / rate_hz)
    share = np.clip((t - 0.5) / seconds, 0.0, 1.0)[:, None]
    return (t * 1e9).round().astype(np.int64), start + share * (goal - start)


def test_goal_file_json_and_toml(tmp_path):
    (tmp_path / "g.json").write_text(json.dumps(GOALS))
    (tmp_path / "g.toml").write_text('units = "mm"\n[[goals]]\nid = 7\nposition = [500, 0, 30]\n')
    goals = load_goal_set(tmp_path / "g.json")
    assert [g.goal_id for g in goals.goals] == [1, 2] and goals.goals[0].position == pytest.approx((0.5, -0.1, 0.03))
    assert goals.goals[1].approach == pytest.approx((0.0, 0.0, -1.0))  # normalised
    candidates, prior = goal_candidates(goals.for_trajectory("any"))
    np.testing.assert_allclose(prior, [0.25, 0.75])
    assert [c.object_id for c in candidates] == [1, 2] and candidates[1].probability == pytest.approx(0.75)
    toml = load_goal_set(tmp_path / "g.toml")
    assert toml.goals[0].name == "goal 7" and toml.goals[0].position == pytest.approx((0.5, 0.0, 0.03))
    assert goal_candidates(toml.goals)[1] is None  # no priors: uniform


@pytest.mark.parametrize(
    "data, message",
    [
        ({"goals": [{"id": 1}]}, "position"),
        ({"goals": [{"id": 1, "position": [0, 0]}]}, "3 finite numbers"),
        ({"goals": [{"id": "a", "position": [0, 0, 0]}]}, "integer"),
        ({"goals": [{"id": 1, "position": [0, 0, 0]}, {"id": 1, "position": [1, 0, 0]}]}, "unique"),
        ({"goals": [{"id": 1, "position": [0, 0, 0], "colour": "red"}]}, "unknown keys"),
        ({"goals": [{"id": 1, "position": [0, 0, 0], "prior": -1}]}, "prior"),
        ({"units": "inch", "goals": []}, "units"),
        ({}, "no goals"),
    ],
)
def test_bad_goal_files_name_the_file_and_the_problem(tmp_path, data, message):
    path = tmp_path / "goals.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=message) as err:
        load_goal_set(path)
    assert str(path) in str(err.value)


def test_trajectory_csv_units_and_errors(tmp_path):
    path = tmp_path / "reach.csv"
    path.write_text("# a comment\nTime,x,y,z,extra\n0,100,0,300,a\n50,110,0,300,b\n")
    traj = load_trajectory_csv(path, time_unit="ms", length_unit="mm")
    assert traj.name == "reach" and traj.times_ns.tolist() == [0, 50_000_000]
    np.testing.assert_allclose(traj.positions, [[0.1, 0, 0.3], [0.11, 0, 0.3]])
    times, positions = reach(np.array([0.5, 0.1, 0.03]))
    write_trajectory_csv(tmp_path / "round.csv", times, positions)
    back = load_trajectory_csv(tmp_path / "round.csv")
    assert back.times_ns.tolist() == times.tolist()
    np.testing.assert_allclose(back.positions, positions, atol=1e-6)
    for text, message in (
        ("x,y,z\n1,2,3\n", "must name t, x, y, z"),
        ("t,x,y,z\n0,1,2,3\n1,1,x,3\n", "line 3"),
        ("t,x,y,z\n0,1,2,3\n0,1,2,3\n", "strictly increasing"),
        ("t,x,y,z\n0,1,2,nan\n1,1,1,1\n", "finite"),
        ("", "empty"),
    ):
        path.write_text(text)
        with pytest.raises(RecordingError, match=message):
            load_trajectory_csv(path)


def goal_set_folder(tmp_path):
    """Two reaches (one per goal) as CSV files, the goal file and labels."""
    (tmp_path / "goals.json").write_text(json.dumps(GOALS))
    goals = load_goal_set(tmp_path / "goals.json")
    folder = tmp_path / "trajectories"
    folder.mkdir()
    labels = {}
    for goal in goals.goals:
        times, positions = reach(np.array(goal.position))
        write_trajectory_csv(folder / f"reach_{goal.goal_id}.csv", times, positions)
        labels[f"reach_{goal.goal_id}"] = {
            "scenario": "shelf",
            "trial": f"t{goal.goal_id}",
            "steps": [{"name": goal.name, "start_s": 0.5, "grasp_s": 2.5, "target": goal.goal_id}],
        }
    (tmp_path / "labels.json").write_text(json.dumps({"trajectories": labels}))
    return folder, goals


def test_goal_set_steps_are_scored_by_every_estimator(tmp_path):
    folder, goals = goal_set_folder(tmp_path)
    steps = goal_set_dataset(folder, goals, tmp_path / "labels.json")
    assert [s.recording for s in steps] == ["reach_1", "reach_2"] and all(s.labelled for s in steps)
    assert steps[0].start_ns == 500_000_000 and steps[0].grasp_ns == 2_500_000_000 and steps[0].target_object_id == 1
    evaluations = evaluate_steps(steps, ESTIMATOR_NAMES, IntentConfig())
    assert len(evaluations) == 2 * len(ESTIMATOR_NAMES)
    for e in evaluations:
        assert e.metrics.status is StepStatus.OK and e.metrics.correct_at is not None
        assert e.metrics.correct_at[-1], f"{e.estimator} is wrong at 90 % of a straight reach"
    unlabelled = goal_set_dataset(folder, goals, None)
    assert all(not s.labelled for s in unlabelled)


def test_bad_goal_set_labels(tmp_path):
    folder, goals = goal_set_folder(tmp_path)
    for data, message in (
        ({"trajectories": {"reach_1": {"steps": [{"target": 9}]}}}, "not a goal id"),
        ({"trajectories": {"reach_1": {"steps": [{"goals": [1, 5]}]}}}, "unknown goal ids"),
        ({"trajectories": {"reach_1": {"steps": [{"grasp_s": "late"}]}}}, "seconds"),
        ([], "expected"),
    ):
        (tmp_path / "bad.json").write_text(json.dumps(data))
        with pytest.raises(LabelError, match=message):
            goal_set_dataset(folder, goals, tmp_path / "bad.json")


def test_evaluate_with_goals_writes_the_report_and_the_comparison(tmp_path, capsys):
    folder, _ = goal_set_folder(tmp_path)
    out = tmp_path / "report"
    assert (
        main(
            [
                "evaluate",
                str(folder),
                "--goals",
                str(tmp_path / "goals.json"),
                "--labels",
                str(tmp_path / "labels.json"),
                "--estimator",
                "all",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "report.html").is_file() and (out / "steps.csv").read_text().count("\n") == 1 + 2 * len(
        ESTIMATOR_NAMES
    )
    table = (out / "comparison.md").read_text()
    assert all(f"| {name} |" in table for name in ESTIMATOR_NAMES)
    assert main(["evaluate", str(folder), "--goals", str(tmp_path / "missing.json"), "--out", str(out)]) == 2
    assert "missing.json" in capsys.readouterr().err
