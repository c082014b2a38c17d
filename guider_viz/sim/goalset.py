"""Simulated goal-set datasets: the operator styles of :mod:`guider_viz.sim.operator` without rendering.

For each style, trials over the paper's scenarios (seeded, deterministic): the scene's
objects are the goals, the operator's TCP (as its tracker reports it) is a ``t, x, y, z``
CSV, and labels give t_s (the trigger + a fixed latency), t_g and the target of each
step. The layout is what ``guider-viz evaluate --goals`` and ``guider-viz calibrate`` read::

    OUT/<style>/goals.json  OUT/<style>/labels.json  OUT/<style>/trajectories/<trial>.csv

By default the goals carry no prior (there is no perception here): the comparison is of the
motion models alone, as in issue 11's real-data table. ``prior="footprint"`` gives each goal
a perception-like prior instead: its share of the objects' top-view footprint area, what
F_static's candidate masses are proportional to when the fused map is even over the objects
(the mass is the map integrated over the surface, ``candidates.area_exponent = 1``). It is
computed from the scene alone, without knowledge of the target (targets are drawn uniformly),
so it informs a step no more than F_static's target-agnostic saliency does.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from guider_viz.sim.operator import OperatorStyle, StepGoal, observe, simulate_operator, style_params
from guider_viz.sim.scene import build_scene, load_scenario
from guider_viz.sim.trial import _hold_position, _step_goal
from guider_viz.trajectory_csv import write_trajectory_csv

#: The paper's scenarios, cycled over the trials.
SCENARIOS = ("making_tea", "fetching_medicine", "finding_belongings")
#: t_s - trigger: a fixed F_static latency, as ``--latency fixed`` replays use.
LATENCY_S = 0.5


#: Priors a simulated goal set can carry (see the module docstring).
PRIORS = ("none", "footprint")


def footprint_prior(objects) -> np.ndarray:
    """Each object's share of the objects' summed top-view footprint (``size`` x times y): target-agnostic."""
    area = np.array([float(o.size[0]) * float(o.size[1]) for o in objects])
    return area / area.sum()


def _objects_goals(objects, prior: str) -> list[dict]:
    goals = [
        {"id": o.object_id, "name": o.name, "position": [round(float(v), 6) for v in o.grasp_point_base]}
        for o in objects
    ]
    if prior == "footprint":
        for goal, p in zip(goals, footprint_prior(objects)):
            goal["prior"] = round(float(p), 6)
    return goals


def simulate_goal_set(
    style: OperatorStyle | str, out: Path, trials: int = 6, steps_per_trial: int = 2, seed: int = 0, prior: str = "none"
) -> Path:
    """Write one style's dataset into ``out/<style>`` (goals with the ``prior`` of :data:`PRIORS`); returns that
    folder."""
    if prior not in PRIORS:
        raise ValueError(f"unknown goal-set prior {prior!r}; valid: {', '.join(PRIORS)}")
    style = OperatorStyle(style)
    params, tracking = style_params(style)
    folder = Path(out) / style.value
    (folder / "trajectories").mkdir(parents=True, exist_ok=True)
    goals: dict[str, list[dict]] = {}
    labels: dict[str, dict] = {}
    for i in range(trials):
        scenario = SCENARIOS[i % len(SCENARIOS)]
        trial_seed = seed + 1000 * list(OperatorStyle).index(style) + i
        scene = build_scene(load_scenario(scenario), trial_seed)
        rng = np.random.default_rng(trial_seed)
        present = list(scene.objects)
        order = rng.permutation(len(present))[:steps_per_trial]
        targets = [present[k] for k in order]
        step_goals: list[StepGoal] = []
        step_present: list[list[int]] = []
        for target in targets:
            step_goals.append(_step_goal(scene, target, present))
            step_present.append([o.object_id for o in present])
            present.remove(target)
        trace = simulate_operator(rng, _hold_position(scene, rng), 0.0, step_goals, params)
        times_ns, positions = observe(trace, tracking, rng)
        name = f"{style.value}_{scenario}_{i + 1}"
        write_trajectory_csv(folder / "trajectories" / f"{name}.csv", times_ns, positions)
        goals[name] = _objects_goals(scene.objects, prior)
        labels[name] = {
            "scenario": scenario,
            "trial": name,
            "steps": [
                {
                    "name": t.name,
                    "trigger_s": s.trigger_ns / 1e9,
                    "start_s": s.trigger_ns / 1e9 + LATENCY_S,
                    "grasp_s": s.grasp_ns / 1e9,
                    "target": t.object_id,
                    "goals": ids,
                }
                for t, s, ids in zip(targets, trace.steps, step_present)
            ],
        }
    (folder / "goals.json").write_text(json.dumps({"units": "m", "trajectories": goals}, indent=1))
    (folder / "labels.json").write_text(json.dumps({"trajectories": labels}, indent=1))
    return folder


def simulate_goal_sets(
    styles: Sequence[OperatorStyle | str],
    out: Path,
    trials: int = 6,
    steps_per_trial: int = 2,
    seed: int = 0,
    prior: str = "none",
) -> list[Path]:
    """:func:`simulate_goal_set` for every style in ``styles``."""
    return [simulate_goal_set(s, out, trials, steps_per_trial, seed, prior) for s in styles]
