"""The goal-set dashboard (``view --goals``, issue 11 item 3): a real viser server driven over its WebSocket as a
browser drives it (see test_dashboard_labels), on simulated goal-set trials (a goal file, CSV trajectories, labels):
the trail and the end-effector marker follow the playhead, the goals are spheres sized by p_k(t) of the chosen
estimator, every estimator has its belief plot, and the server is reached only through the guard.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from guider_viz.cli import main
from guider_viz.dashboard.goalset_trials import GoalSetPool
from guider_viz.dashboard.goalset_view import GoalSetDashboard, GoalSetViewOptions, belief_at
from guider_viz.goals import load_goal_set
from guider_viz.intent import ESTIMATOR_NAMES, IntentConfig
from guider_viz.labelled_steps import find_trajectories, load_goal_labels
from guider_viz.sim.goalset import simulate_goal_set

from browser import free_port
from conftest import wait_for
from test_dashboard_labels import Browser


@pytest.fixture(scope="module")
def goal_set(tmp_path_factory) -> Path:
    folder = simulate_goal_set("joystick", tmp_path_factory.mktemp("goalsets"), trials=2, steps_per_trial=2)
    (folder / "trajectories" / "zz_broken.csv").write_text("t,x,y,z\n0,0,0,0\n1,nan,0,0\n")
    return folder


@pytest.fixture
def dashboard(goal_set: Path):
    goals, labels = load_goal_set(goal_set / "goals.json"), load_goal_labels(goal_set / "labels.json")
    pool = GoalSetPool(
        find_trajectories(goal_set / "trajectories"), goals, labels, "labels.json", ESTIMATOR_NAMES, IntentConfig()
    )
    d = GoalSetDashboard(pool, GoalSetViewOptions(port=free_port()))
    yield d
    d.stop()


@pytest.fixture
def browser(dashboard):
    b = Browser(dashboard)
    yield b
    b.close()


def radius(p: float) -> float:
    return 0.007 + 0.02 * p  # CandidateLayer's sphere size for probability p


def test_trajectory_goals_and_belief_follow_the_playhead(dashboard, browser) -> None:
    tab = browser.tab
    trial = wait_for(lambda: tab.trial, what="the first trajectory")
    assert tab.status.content.startswith(f"**{trial.name}**") and len(trial.steps) == 2
    assert sorted(tab.plots) == sorted(ESTIMATOR_NAMES)
    step = trial.steps[0]
    wait_for(lambda: tab.step_index == 0 and len(tab.layer._candidates) == len(step.candidates), what="step 1's goals")
    for name, plot in tab.plots.items():  # every estimator's plot shows its own trace of this step
        wait_for(lambda plot=plot: plot._key is not None, what=f"{name}'s belief plot")
        assert plot._key[0] == id(trial.evaluations[0][name].trace)

    # Half way through the approach: the marker at the interpolated position, the trail up to it, spheres sized by
    # guider's belief there, the prediction on its top goal and the labelled target marked.
    t = step.start_ns + (step.grasp_ns - step.start_ns) // 2
    browser.set(tab.timeline.slider, (t - trial.start_ns) / 1e9)
    wait_for(lambda: abs(tab.timeline.t_ns - t) < 10_000_000, what="the slider")
    t = tab.timeline.t_ns
    wait_for(
        lambda: np.allclose(tab.marker.position, trial.position_at(t), atol=1e-5), what="the marker at the playhead"
    )
    assert np.allclose(tab.trail.points[-1], trial.position_at(t), atol=1e-5)
    p = belief_at(trial.evaluations[0]["guider"].trace, t)
    assert p is not None and not np.allclose(p, p[0])  # moving: the belief is not uniform any more
    assert [h.radius for h in tab.layer._handles] == pytest.approx([radius(v) for v in p])
    assert np.allclose(tab.layer._prediction.position, step.candidates[int(np.argmax(p))].anchor_base)
    assert np.allclose(tab.layer._target.position, step.target_point) and tab.layer._target.visible
    assert "**guider**" in tab.metrics.content and "**dragan**" in tab.metrics.content

    # Sized by another estimator: the spheres follow its belief at the same playhead.
    browser.set(tab.sized_by, "dragan")
    q = belief_at(trial.evaluations[0]["dragan"].trace, t)
    wait_for(
        lambda: [h.radius for h in tab.layer._handles] == pytest.approx([radius(v) for v in q]), what="dragan's sizes"
    )
    browser.set(tab.sized_by, "no-such-estimator")
    wait_for(lambda: "no such estimator" in tab.message.content, what="a refused estimator")

    # The event buttons reach the second step: its goals replace the first's (its target was taken away).
    second = trial.steps[1]
    while tab.timeline.t_ns < second.trigger_ns:
        before = tab.timeline.t_ns
        browser.set(tab.timeline.steps, "event ▶")
        wait_for(lambda before=before: tab.timeline.t_ns > before, what="the next event")
    wait_for(
        lambda: tab.step_index == 1 and len(tab.layer._candidates) == len(second.candidates), what="step 2's goals"
    )
    assert len(second.candidates) == len(step.candidates) - 1
    wait_for(lambda: tab.plots["guider"]._key[0] == id(trial.evaluations[1]["guider"].trace), what="step 2's plot")

    # A trajectory that cannot be read says why; the other ones still open.
    browser.set(tab.picker, "zz_broken.csv")
    wait_for(
        lambda: "Cannot open zz_broken.csv" in tab.status.content and "line" in tab.status.content, what="the error"
    )
    other = next(p.name for p in dashboard.pool.paths if p.name not in ("zz_broken.csv", f"{trial.name}.csv"))
    browser.set(tab.picker, other)
    wait_for(
        lambda: (
            tab.trial is not None
            and f"{tab.trial.name}.csv" == other
            and tab.step_index == 0
            and tab.plots["guider"]._key is not None
        ),
        what="the other trajectory drawn",
    )
    with tab._lock:  # show() holds it until the whole view is drawn: nothing is sent after the browser leaves
        assert all(plot._key is not None for plot in tab.plots.values())


def test_the_server_is_reached_through_the_guard_on_loopback(dashboard) -> None:
    assert dashboard.url == f"http://127.0.0.1:{dashboard.options.port}"
    with urllib.request.urlopen(dashboard.url, timeout=30) as response:
        assert response.status == 200
    request = urllib.request.Request(dashboard.url, headers={"Host": "evil.example"})
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(request, timeout=30)
    assert refused.value.code == 403
    with pytest.raises(Exception, match="loopback"):
        GoalSetDashboard(dashboard.pool, GoalSetViewOptions(host="0.0.0.0", port=free_port()))


def test_view_goals_refuses_bad_input_clearly(goal_set: Path, tmp_path: Path, capsys) -> None:
    missing = tmp_path / "missing.json"
    assert main(["view", str(goal_set / "trajectories"), "--goals", str(missing)]) != 0
    assert f"{missing}: cannot read goal file" in capsys.readouterr().err
    bad_labels = tmp_path / "labels.json"
    bad_labels.write_text(json.dumps({"steps": []}))
    assert (
        main(
            [
                "view",
                str(goal_set / "trajectories"),
                "--goals",
                str(goal_set / "goals.json"),
                "--labels",
                str(bad_labels),
            ]
        )
        != 0
    )
    assert f"{bad_labels}: expected" in capsys.readouterr().err
    assert (
        main(["view", str(goal_set / "trajectories"), "--goals", str(goal_set / "goals.json"), "--host", "0.0.0.0"])
        != 0
    )
    assert "loopback only" in capsys.readouterr().err
