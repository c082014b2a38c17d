"""``guider-viz calibrate``, ``guider-viz simulate-goals``, goal-set ``evaluate --goals`` and ``view --goals``: thin
wiring.

Examples::

    guider-viz simulate-goals out/goalsets --trials 6             # every operator style, see guider_viz.sim.goalset
    guider-viz evaluate out/goalsets/fast/trajectories --goals out/goalsets/fast/goals.json \\
        --labels out/goalsets/fast/labels.json --estimator all --out out/report_fast
    guider-viz calibrate out/goalsets/fast/trajectories --goals out/goalsets/fast/goals.json \\
        --labels out/goalsets/fast/labels.json --estimator all --out fast_intent.toml \\
        --jobs 2 --trade-off out/fast_trade_off.png              # two processes; the speed-stability figure
    guider-viz calibrate sample_data/generated --estimator all --latency fixed --out sample_intent.toml
    guider-viz view out/goalsets/fast/trajectories --goals out/goalsets/fast/goals.json \\
        --labels out/goalsets/fast/labels.json                     # the goal-set dashboard
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from guider_viz.errors import ConfigError

if TYPE_CHECKING:
    from guider_viz.intent.calibrate import Calibration
    from guider_viz.intent.config import IntentConfig


def estimator_names(text: str) -> tuple[str, ...]:
    """``all`` or comma-separated registry names."""
    from guider_viz.intent import ESTIMATOR_NAMES

    names = ESTIMATOR_NAMES if text == "all" else tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in ESTIMATOR_NAMES]
    if unknown or not names:
        raise ConfigError(f"unknown estimators {', '.join(unknown)}; choose from {', '.join(ESTIMATOR_NAMES)} or all")
    return names


def add_goal_set_options(parser: argparse.ArgumentParser) -> None:
    """--goals, --labels and the CSV units: the paths are then trajectory folders instead of recordings."""
    parser.add_argument(
        "--goals",
        type=Path,
        help="goal file (JSON/TOML): candidates from known goals instead of F_static; "
        "the paths are then folders of t,x,y,z CSV files (or recordings)",
    )
    parser.add_argument(
        "--labels", type=Path, help="with --goals: the steps' labels (JSON, see guider_viz.labelled_steps)"
    )
    parser.add_argument("--time-unit", choices=("s", "ms", "us", "ns"), default="s", help="with --goals: CSV time unit")
    parser.add_argument("--length-unit", choices=("m", "cm", "mm"), default="m", help="with --goals: CSV length unit")


def _goal_set_steps(args: argparse.Namespace) -> list:
    from guider_viz.goals import load_goal_set
    from guider_viz.labelled_steps import goal_set_dataset

    goals = load_goal_set(args.goals)
    steps = []
    for folder in args.paths:
        steps.extend(goal_set_dataset(folder, goals, args.labels, args.time_unit, args.length_unit))
    return steps


def _intent_config(args: argparse.Namespace):
    from guider_viz.config import find_config
    from guider_viz.intent import load_intent_config

    return load_intent_config(args.config or find_config(list(args.paths)))


def evaluate_goal_set(args: argparse.Namespace) -> int:
    """``evaluate --goals``: every step of the trajectories scored for every estimator, the usual report."""
    from guider_viz.cli import _output_folder
    from guider_viz.engines import make_engine
    from guider_viz.labelled_steps import evaluate_steps
    from guider_viz.report import figure_count, write_report

    names = estimator_names(args.estimator)
    steps = _goal_set_steps(args)
    _output_folder(Path(args.out))
    with tqdm(total=len(steps), desc="evaluating goal set", unit="step") as bar:
        evaluations = evaluate_steps(steps, names, _intent_config(args), progress=bar.update)
    with (
        make_engine(args.engine, args.jobs, args.address, args.ray_cpus, args.ray_tasks) as engine,
        tqdm(total=figure_count(evaluations), desc=f"writing the report ({engine.describe()})", unit="figure") as bar,
    ):
        report = write_report(evaluations, args.out, progress=bar.update, engine=engine)
    print((Path(args.out) / "comparison.md").read_text())
    print(f"{len(evaluations)} step evaluations ({len(names)} estimators) -> {report}")
    return 0


def view_goal_set(args: argparse.Namespace) -> int:
    """``view --goals``: the goal-set dashboard (trajectory, goals, belief per estimator) until Ctrl+C."""
    from guider_viz.dashboard.app import check_loopback
    from guider_viz.dashboard.goalset_trials import GoalSetPool
    from guider_viz.dashboard.goalset_view import GoalSetDashboard, GoalSetViewOptions
    from guider_viz.goals import load_goal_set
    from guider_viz.intent import ESTIMATOR_NAMES
    from guider_viz.labelled_steps import find_trajectories, load_goal_labels

    check_loopback(args.host)  # before anything is loaded
    args.paths = [args.path]
    goals, labels = load_goal_set(args.goals), load_goal_labels(args.labels)
    pool = GoalSetPool(
        find_trajectories(args.path),
        goals,
        labels,
        str(args.labels or "labels"),
        ESTIMATOR_NAMES,
        _intent_config(args),
        args.time_unit,
        args.length_unit,
    )
    dashboard = GoalSetDashboard(pool, GoalSetViewOptions(args.host, args.port))
    print(
        f"guider-viz goal-set dashboard on {dashboard.url} ({len(pool.paths)} trajectories, goals from {args.goals}); "
        "Ctrl+C stops it"
    )
    dashboard.serve_until_interrupted()


def _calibrations(
    labelled: list, groups: list[str], names: tuple[str, ...], base: IntentConfig, args: argparse.Namespace
) -> list[Calibration]:
    """Each estimator's fit, in the order of ``names``: inline with a bar per estimator, or with ``--jobs N`` in N
    processes, an estimator each (the same fits: each is deterministic for its seed). guider-uniform follows guider's
    fit when both are asked for (they share a config section), which scores only the vectors guider chose."""
    from guider_viz.engines import LocalEngine
    from guider_viz.intent.calibrate import calibrate_estimator

    follows = "guider" in names and "guider-uniform" in names
    own = [n for n in names if not (follows and n == "guider-uniform")]
    fit = partial(calibrate_estimator, refine=args.refine, rounds=args.rounds)
    settings = (base, args.objective, args.min_stability, args.samples, args.seed)  # one budget for every estimator
    fits: dict[str, Calibration] = {}
    if args.jobs == 1:
        for name in own:
            with tqdm(total=None if args.refine else args.samples, desc=f"calibrating {name}", unit="vector") as bar:
                fits[name] = fit(labelled, groups, name, *settings, progress=bar.update)
    else:
        with (
            LocalEngine(args.jobs) as engine,
            tqdm(total=len(own), desc=f"calibrating ({engine.describe()})", unit="estimator") as bar,
        ):
            results = engine.map(fit, [(labelled, groups, n, *settings) for n in own], done=lambda i: bar.update())
        fits = dict(zip(own, results))
    if follows:
        with tqdm(total=None, desc="calibrating guider-uniform (guider's fit)", unit="vector") as bar:
            fits["guider-uniform"] = fit(
                labelled, groups, "guider-uniform", *settings, progress=bar.update, follow=fits["guider"]
            )
    return [fits[n] for n in names]


def _output_file(path: Path | None, what: str, suffixes: tuple[str, ...] | None = None) -> None:
    """Refuse an output path that cannot take a file (a folder; a name not ending in one of ``suffixes``), and make
    its folder: before the fit, not after it."""
    if path is None:
        return
    if path.is_dir():
        raise ConfigError(f"{what} {path} is a folder; give a file name")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise ConfigError(f"{what} {path}: the file name ends in {' or '.join(s for s in suffixes if s)}")
    path.parent.mkdir(parents=True, exist_ok=True)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from guider_viz.intent.calibrate import (
        equal_stability_markdown,
        equal_stability_rows,
        summary_rows,
        toml_fragment,
        trade_off,
    )
    from guider_viz.report.comparison import comparison_rows, markdown

    names = estimator_names(args.estimator)
    if args.goals is not None:
        steps = _goal_set_steps(args)
        base = _intent_config(args)
    else:
        from guider_viz.annotations.location import default_db_path
        from guider_viz.cache import ResultCache, default_cache_dir
        from guider_viz.cli import _evaluation_config, _recording_paths
        from guider_viz.engines import LocalEngine
        from guider_viz.labelled_steps import recorded_steps

        paths = _recording_paths(args.paths)
        config = _evaluation_config(args, paths)
        cache = ResultCache(default_cache_dir(), enabled=not args.no_cache)
        db = args.db if args.db is not None else default_db_path(paths)
        with (
            LocalEngine(args.jobs) as engine,
            tqdm(total=len(paths), desc=f"replaying ({engine.describe()})", unit="recording") as bar,
        ):
            steps = recorded_steps(paths, config, db, cache, progress=lambda p: bar.update(), engine=engine)
        base = config.intent
    labelled = [s for s in steps if s.labelled]
    if not labelled:
        raise ConfigError(
            f"no labelled steps in {', '.join(map(str, args.paths))} (each needs a first grasp and a target)"
        )
    groups = [f"{s.scenario}/{s.trial}" for s in labelled]
    _output_file(args.out, "--out")
    _output_file(args.comparison, "--comparison")
    _output_file(args.trade_off, "--trade-off", (".png", ".svg", ""))  # a PNG and an SVG beside it either way
    if len(set(groups)) < 2:
        print("guider-viz: warning: one trial only: the held-out figures equal the defaults", file=sys.stderr)
    calibrations = _calibrations(labelled, groups, names, base, args)
    note = f"{len(labelled)} labelled steps in {len(set(groups))} trials from {', '.join(map(str, args.paths))}"
    Path(args.out).write_text(toml_fragment(calibrations, note))
    print(f"objective {args.objective}; figures: mean log P(target) | mean TCP | mean stability ({note})")
    rows = summary_rows(calibrations)
    width = max(len(r["estimator"]) for r in rows)
    print(
        f"{'estimator':<{width}}  {'default':^32}  {'train (fitted on all)':^32}  "
        f"{'held-out (leave-one-trial-out)':^32}"
    )
    for r in rows:
        print(f"{r['estimator']:<{width}}  {r['default']:^32}  {r['train']:^32}  {r['held-out']:^32}")
        print(f"{'':<{width}}  {r['parameters']}")
    table = markdown(
        {
            "default": comparison_rows([m for c in calibrations for m in c.scores.metrics[0]]),
            "calibrated (held-out)": comparison_rows([m for c in calibrations for m in c.cross_validated]),
        }
    )
    guider = next((c for c in calibrations if c.estimator == "guider"), None)
    baselines = [c for c in calibrations if c.estimator not in ("guider", "guider-uniform")]
    if guider is not None and baselines:  # equal stability: guider refitted to each baseline's held-out stability
        table += "\n" + equal_stability_markdown(guider, equal_stability_rows(guider, baselines))
    print(table)
    if args.comparison is not None:
        Path(args.comparison).write_text(table)
    if args.trade_off is not None:
        from guider_viz.report.figures import save, trade_off_figure

        curves = {c.estimator: trade_off(c) for c in calibrations if c.follows is None}
        bound = args.min_stability if args.objective == "tcp" else None
        png, svg = save(
            trade_off_figure(curves, {c.estimator: c.held_out for c in calibrations}, bound), args.trade_off
        )
        print(f"trade-off figure -> {png}, {svg}")
    print(f"-> {args.out} (pass it as --config to evaluate, view or serve)")
    return 0


def cmd_simulate_goals(args: argparse.Namespace) -> int:
    from guider_viz.sim.goalset import simulate_goal_sets
    from guider_viz.sim.operator import OperatorStyle

    styles = list(OperatorStyle) if args.style == "all" else [s.strip() for s in args.style.split(",")]
    valid = [s.value for s in OperatorStyle]
    unknown = [s for s in styles if not isinstance(s, OperatorStyle) and s not in valid]
    if unknown:
        raise ConfigError(f"unknown styles {', '.join(unknown)}; choose from {', '.join(valid)} or all")
    for folder in simulate_goal_sets(styles, args.out, args.trials, args.steps, args.seed, args.prior):
        print(folder)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate`` and ``simulate-goals`` to the ``guider-viz`` subcommands."""
    from guider_viz.cli import _add_replay_options
    from guider_viz.intent.calibrate import OBJECTIVES

    calibrate = sub.add_parser(
        "calibrate",
        help="fit each estimator's parameters on labelled steps (leave-one-trial-out "
        "cross-validated); write an [intent.*] TOML fragment",
    )
    calibrate.add_argument("paths", type=Path, nargs="+", help="recordings, or with --goals folders of trajectories")
    calibrate.add_argument("--out", type=Path, required=True, help="TOML fragment to write")
    calibrate.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default="logprob",
        help="logprob: maximise the log-probability of the target over the approach (default); "
        "tcp: minimise mean TCP subject to mean stability >= --min-stability",
    )
    calibrate.add_argument("--min-stability", type=float, default=0.9, help="with --objective tcp (default 0.9)")
    calibrate.add_argument(
        "--samples", type=int, default=48, help="parameter vectors searched per estimator (the same for every one)"
    )
    calibrate.add_argument(
        "--refine",
        type=int,
        default=0,
        help="after the grid, local search: this many points around each fit's best per round (every estimator "
        "alike; each cross-validation fold searches on its own training trials)",
    )
    calibrate.add_argument("--rounds", type=int, default=2, help="with --refine: rounds of local search (default 2)")
    calibrate.add_argument("--seed", type=int, default=0, help="of the Sobol sample")
    calibrate.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="recordings replayed and estimators calibrated in this many parallel processes (the same fits; default 1: "
        "inline, a bar per estimator)",
    )
    calibrate.add_argument("--comparison", type=Path, help="also write the default-vs-calibrated table (markdown) here")
    calibrate.add_argument(
        "--trade-off",
        type=Path,
        help="also draw each estimator's held-out TCP against held-out stability, refitted at bounds 0.50-1.00, to "
        "this PNG (and an SVG beside it)",
    )
    _add_replay_options(calibrate)
    add_goal_set_options(calibrate)
    calibrate.set_defaults(func=cmd_calibrate, estimator="all")

    simulate = sub.add_parser(
        "simulate-goals", help="goal-set datasets of the simulated operator styles (CSV + goals + labels)"
    )
    simulate.add_argument("out", type=Path, help="folder; one sub-folder per style")
    simulate.add_argument("--style", default="all", help="comma-separated styles or all")
    simulate.add_argument("--trials", type=int, default=6)
    simulate.add_argument("--steps", type=int, default=2, help="steps per trial")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument(
        "--prior",
        choices=("none", "footprint"),
        default="none",
        help="goal priors: none (default) or footprint (each goal's share of the objects' top-view "
        "area, perception-like and target-agnostic)",
    )
    simulate.set_defaults(func=cmd_simulate_goals)
