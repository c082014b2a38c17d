"""The ``guider-viz`` command line: thin wiring over the library.

Every user-facing error is a GuiderVizError: printed as one line, exit code 2. Heavy modules
(perception, reports, servers) are imported inside the commands that need them, so `info` starts fast.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from guider_viz.annotations.cli import add_annotator_option, annotator_arg
from guider_viz.annotations.cli import register as register_labels
from guider_viz.annotations.location import default_db_path
from guider_viz.cache import default_cache_dir
from guider_viz.config import find_config, load_recording_config
from guider_viz.perception.cli import register as register_perceive
from guider_viz.recording.cli import register as register_import
from guider_viz.web.cli import register as register_serve
from guider_viz.intent.cli import add_goal_set_options, register as register_intent
from guider_viz.dashboard.compare_cli import register as register_compare
from guider_viz.errors import ConfigError, GuiderVizError, RecordingError
from guider_viz.annotations.ground_truth import load_ground_truth

if TYPE_CHECKING:
    from guider_viz.recording import Recording
    from guider_viz.evaluation import EvaluationConfig
    from guider_viz.workspace import Settings, Workspace

DEFAULT_SAMPLE_DIR = Path("sample_data") / "generated"


def _seconds(rec: Recording, t_ns: int) -> str:
    return f"{(t_ns - rec.start_ns) / 1e9:.1f} s"


def _format_info(rec: Recording) -> str:
    roles = {a.topic: a.role for a in rec.profile.assignments if a.topic}
    topics = rec.topics()
    width = max([len("topic")] + [len(t.topic) for t in topics])
    type_width = max([len("type")] + [len(t.type_name) for t in topics])
    start = datetime.fromtimestamp(rec.start_ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")
    lines = [
        f"recording: {rec.path}",
        f"  file:     {rec.mcap_path.name} ({rec.index.file_size / 1e6:.1f} MB)",
        f"  start:    {start}   duration: {rec.duration_s:.2f} s",
        "",
        f"  {'topic':<{width}} {'type':<{type_width}} {'count':>7} {'rate Hz':>8}  role",
    ]
    for t in topics:
        lines.append(
            f"  {t.topic:<{width}} {t.type_name:<{type_width}} {t.count:>7} {t.rate_hz:>8.2f}  "
            f"{roles.get(t.topic, '-')}"
        )
    lines += ["", "  roles:"]
    for a in rec.profile.assignments:
        lines.append(f"    {a.role:<18} {a.topic or '(none)':<{width}} {a.reason}")
    missing = rec.profile.missing_for_replay()
    lines.append("  replay:   " + ("ready" if not missing else "missing " + "; ".join(missing)))
    if rec.profile.topic("joy"):
        triggers = ", ".join(_seconds(rec, t) for t in rec.trigger_times_ns()) or "none"
        lines.append(f"  triggers: {triggers} (Joy button {rec.config.trigger_button})")
    truth = load_ground_truth(rec.path)
    if truth is not None:
        lines.append(f"  ground truth: {truth.scenario} trial {truth.trial}, {len(truth.steps)} steps")
        for step in truth.steps:
            lines.append(
                f"    step {step.index + 1} {step.name!r}: target {step.target_name} (id {step.target_object_id}), "
                f"trigger {_seconds(rec, step.trigger_ns)}, first grasp {_seconds(rec, step.grasp_ns)}, "
                f"human time {(step.grasp_ns - step.trigger_ns) / 1e9:.1f} s"
            )
    lines += [f"  warning:  {w}" for w in rec.warnings]
    return "\n".join(lines)


def cmd_info(args: argparse.Namespace) -> int:
    from guider_viz.recording import find_recordings, is_recording, open_recording

    config = load_recording_config(args.config)
    if not args.path.exists() and not is_recording(args.path):
        raise RecordingError(args.path, "no such file or folder")
    paths = [args.path] if is_recording(args.path) else find_recordings(args.path)
    if not paths:
        raise GuiderVizError(f"{args.path}: no recordings found (rosbag2 folders or .mcap files)")
    failures = 0
    for i, path in enumerate(paths):
        if i:
            print()
        try:
            with open_recording(path, config) as rec:
                print(_format_info(rec))
        except GuiderVizError as exc:
            failures += 1
            print(f"recording: {path}\n  error:    {exc}")
    return 2 if failures == len(paths) else 0


def cmd_sample(args: argparse.Namespace) -> int:
    from guider_viz.sim.sample import generate_sample_data

    written = generate_sample_data(Path(args.spec), Path(args.out), force=args.force, jobs=args.jobs)
    print(f"{len(written)} recordings in {args.out}")
    return 0


def _recording_paths(paths: list[Path]) -> list[Path]:
    from guider_viz.recording import find_recordings, is_recording

    out: list[Path] = []
    for path in paths:
        if not path.exists() and not is_recording(path):  # a LeRobot episode names no file
            raise RecordingError(path, "no such file or folder")
        out.extend([path] if is_recording(path) else find_recordings(path))
    if not out:
        raise GuiderVizError(f"no recordings found in {', '.join(map(str, paths))}")
    return out


def _settings(args: argparse.Namespace, paths: list[Path]) -> Settings:
    """The Settings of the replay options (see _add_replay_options) and the config file (one read)."""
    from guider_viz.intent import ESTIMATOR_NAMES
    from guider_viz.perception.products import PerceptionMode
    from guider_viz.replay import Latency, ReplayConfig
    from guider_viz.workspace import Settings

    names: tuple[str, ...] | None = None  # None: the config's [intent] estimators
    if args.estimator is not None:
        names = (
            ESTIMATOR_NAMES
            if args.estimator == "all"
            else tuple(n.strip() for n in args.estimator.split(",") if n.strip())
        )
        unknown = [n for n in names if n not in ESTIMATOR_NAMES]
        if unknown:
            raise ConfigError(
                f"unknown estimators {', '.join(unknown)}; choose from {', '.join(ESTIMATOR_NAMES)} or all"
            )
    return Settings.load(
        args.config or find_config(paths),
        names,
        PerceptionMode(args.mode),
        ReplayConfig(Latency(args.latency), args.fixed_latency, getattr(args, "retrigger_every", None)),
    )


def _evaluation_config(args: argparse.Namespace, paths: list[Path]) -> EvaluationConfig:
    """The EvaluationConfig of the evaluation options (see _add_evaluation_options) and the config file."""
    return _settings(args, paths).evaluation


def _workspace(args: argparse.Namespace, paths: list[Path]) -> Workspace:
    """The Workspace of ``paths`` with the replay options: settings, label store (--db) and cache (--no-cache)."""
    from guider_viz.cache import ResultCache
    from guider_viz.workspace import Workspace

    db = args.db if args.db is not None else default_db_path(paths)
    return Workspace(
        tuple(paths), _settings(args, paths), db, ResultCache(default_cache_dir(), enabled=not args.no_cache)
    )


def _output_folder(path: Path) -> None:
    """Make the ``--out`` folder, or refuse a path that cannot be one: before the work, not after it."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {path} is a file; give a folder")
    path.mkdir(parents=True, exist_ok=True)


def cmd_evaluate(args: argparse.Namespace) -> int:
    if args.goals is not None:  # goal sets: candidates from a goal file, trajectories from CSV (guider_viz.intent.cli)
        from guider_viz.intent.cli import evaluate_goal_set

        return evaluate_goal_set(
            args if args.estimator is not None else argparse.Namespace(**{**vars(args), "estimator": "guider"})
        )
    from guider_viz.engines import make_engine
    from guider_viz.evaluation import evaluate
    from guider_viz.report import figure_count, write_report
    from guider_viz.report.agreement import add_to_report, recording_names, recordings_agreement

    paths = _recording_paths(args.paths)
    workspace = _workspace(args, paths)
    config = workspace.config
    if args.annotator is not None or args.reviewer is not None:  # whose labels are scored (default: adjudicated)
        config = dataclasses.replace(config, annotator=args.annotator, reviewer=args.reviewer)
    _output_folder(Path(args.out))
    with make_engine(args.engine, args.jobs, args.address, args.ray_cpus, args.ray_tasks) as engine:
        with tqdm(total=len(paths), desc=f"evaluating ({engine.describe()})", unit="recording") as bar:
            evaluations = evaluate(
                paths,
                config,
                workspace.db_path,
                workspace.cache,
                engine=engine,
                progress=lambda p: (bar.set_postfix_str(p.name), bar.update()),
            )
        with tqdm(
            total=figure_count(evaluations), desc=f"writing the report ({engine.describe()})", unit="figure"
        ) as bar:
            report = write_report(evaluations, args.out, workspace.settings, progress=bar.update, engine=engine)
    agreement = recordings_agreement(workspace.db_path, paths, args.reviewer)
    if agreement is not None:
        add_to_report(args.out, agreement, recording_names(paths))
    if not evaluations:
        print(
            f"guider-viz: warning: no steps in {', '.join(p.name for p in paths)} (no trigger presses, or no "
            "readable Joy topic): the report says so",
            file=sys.stderr,
        )
    print(f"{len(evaluations)} step evaluations ({len(config.estimators)} estimators) -> {report}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from guider_viz.export.cli import export_recording
    from guider_viz.recording import is_recording

    path = args.path
    if not path.exists() and not is_recording(path):
        raise RecordingError(path, "no such file or folder")
    if not is_recording(path):
        raise GuiderVizError(f"{path}: export takes one recording, not a folder of them")
    workspace = _workspace(args, [path])
    out = export_recording(path, args.out, args.format, workspace.config, workspace.db_path, workspace.cache)
    print(f"{path} -> {out}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from guider_viz.engines import make_engine
    from guider_viz.sweep import check_ranking, is_setting, overridden, parse_axis, points, run_sweep, write_sweep

    paths = _recording_paths([Path(w) for w in args.items if not is_setting(w)])
    workspace = _workspace(args, paths)
    base, db, cache = workspace.config, workspace.db_path, workspace.cache
    settings = points([parse_axis(w, base) for w in args.items if is_setting(w)], args.search, args.samples, args.seed)
    estimator = args.best_for or base.estimators[0]
    check_ranking(args.objective, estimator, base)
    notes = overridden(base, list(settings[0]))
    _output_folder(Path(args.out))
    with (
        make_engine(args.engine, args.jobs, args.address, args.ray_cpus, args.ray_tasks) as engine,
        tqdm(
            total=len(settings) * len(paths),
            desc=f"sweeping {len(settings)} points ({engine.describe()})",
            unit="recording",
        ) as bar,
    ):
        results = run_sweep(
            paths, base, settings, db, cache, engine, lambda _point, p: (bar.set_postfix_str(p.name), bar.update())
        )
    best = write_sweep(results, args.out, args.objective, estimator, notes)
    for note in notes:
        print(f"note: {note}")
    print(
        f"{len(settings)} points x {len(paths)} recordings -> {args.out / 'sweep.md'}; "
        f"best for {estimator} by {args.objective}: "
        + ", ".join(f"{k}={v}" for k, v in best.settings.items())
        + f" ({args.out / 'best.toml'})"
    )
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    if args.goals is not None:  # goal sets: trajectories and a goal file, no camera (guider_viz.intent.cli)
        from guider_viz.intent.cli import view_goal_set

        return view_goal_set(args)
    from guider_viz.dashboard.app import Dashboard, check_loopback, workspace_options
    from guider_viz.intent import ESTIMATOR_NAMES
    from guider_viz.workspace import Workspace

    check_loopback(args.host)  # before anything is loaded
    paths = _recording_paths([args.path])
    workspace = Workspace.open(paths, args.config, args.db, use_cache=not args.no_cache, estimators=ESTIMATOR_NAMES)
    dashboard = Dashboard(paths, workspace_options(workspace, args.host, args.port))
    print(
        f"guider-viz dashboard on {dashboard.url} ({len(paths)} recordings, labels in {dashboard.store.path}); "
        "Ctrl+C stops it"
    )
    dashboard.serve_until_interrupted()


def _add_replay_options(parser: argparse.ArgumentParser) -> None:
    """Options of every command that replays steps: what to run, with which settings."""
    parser.add_argument(
        "--estimator",
        help="comma-separated estimator names, or all (default: the config's [intent] estimators, else guider)",
    )
    parser.add_argument(
        "--mode", choices=("grasp", "object"), default="grasp", help="Grasping Mode (default) or Object Mode"
    )
    parser.add_argument("--db", type=Path, help="label database (default: labels.sqlite beside the recordings)")
    parser.add_argument(
        "--config",
        type=Path,
        help="TOML with [perception], [intent], [recording] sections (default: guider-viz.toml beside the recordings)",
    )
    parser.add_argument(
        "--latency",
        choices=("faithful", "fixed"),
        default="faithful",
        help="evolving start t_s = trigger + measured F_static runtime (faithful) or + --fixed-latency",
    )
    parser.add_argument("--fixed-latency", type=float, default=0.5, help="seconds, with --latency fixed")
    parser.add_argument("--no-cache", action="store_true", help="recompute every step instead of using cached replays")


def _add_evaluation_options(parser: argparse.ArgumentParser) -> None:
    """Options of every command that evaluates: the replay options, and on which engine."""
    _add_replay_options(parser)
    parser.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local processes (default) or Ray: one task per recording-step (pip install 'guider-viz[ray]')",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="local engine: recordings evaluated (and report figures drawn) in parallel processes",
    )
    parser.add_argument("--address", help="Ray engine: join the cluster at this address (default: start a local Ray)")
    parser.add_argument(
        "--ray-cpus", type=int, help="Ray engine without --address: CPUs of the local Ray (default: all)"
    )
    parser.add_argument(
        "--retrigger-every",
        type=float,
        metavar="S",
        help="re-run F_static every S seconds of the evolving phase, the belief carried over by object "
        "(beyond the paper; see guider_viz/retrigger.py)",
    )
    parser.add_argument(
        "--ray-tasks",
        choices=("step", "recording"),
        help="Ray engine: a task per recording-step (default) or per recording (reads each recording once)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="guider-viz", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="topics, types, counts, rates, duration and roles of recordings")
    info.add_argument("path", type=Path, help="a rosbag2 folder, a .mcap file, or a folder of recordings")
    info.add_argument("--config", type=Path, help="TOML config with [topics] and [recording] sections")
    info.set_defaults(func=cmd_info)

    sample = sub.add_parser("sample", help="generate the simulated sample trials (seeded, deterministic)")
    sample.add_argument("--spec", default=str(Path("sample_data") / "trials.toml"), help="trial list (TOML)")
    sample.add_argument("--out", default=str(DEFAULT_SAMPLE_DIR), help="output folder")
    sample.add_argument("--force", action="store_true", help="regenerate recordings that already exist")
    sample.add_argument("--jobs", type=int, default=0, help="worker processes (0: one per core)")
    sample.set_defaults(func=cmd_sample)
    evaluate = sub.add_parser(
        "evaluate", help="replay recordings, run estimators, score them with the paper's metrics, write a report"
    )
    evaluate.add_argument("paths", type=Path, nargs="+", help="recordings or folders of recordings")
    evaluate.add_argument("--out", type=Path, required=True, help="report folder")
    _add_evaluation_options(evaluate)
    add_annotator_option(evaluate, None, "score this annotator's labels (default: each step's adjudicated label)")
    evaluate.add_argument(
        "--reviewer",
        type=annotator_arg,
        metavar="NAME",
        help="the annotator whose label decides a step they labelled (default: none)",
    )
    add_goal_set_options(evaluate)
    evaluate.set_defaults(func=cmd_evaluate)

    view = sub.add_parser("view", help="the 3D dashboard: replay, overlays, belief, labelling (viser, in the browser)")
    view.add_argument("path", type=Path, help="a recording or a folder of recordings")
    view.add_argument("--host", default="127.0.0.1", help="listen address (loopback only)")
    view.add_argument("--port", type=int, default=8080)
    view.add_argument("--db", type=Path, help="label database (default: labels.sqlite beside the recordings)")
    view.add_argument(
        "--config",
        type=Path,
        help="TOML with [perception], [intent], [recording] sections (default: guider-viz.toml beside the recordings)",
    )
    view.add_argument("--no-cache", action="store_true", help="recompute replays instead of using the cache")
    add_goal_set_options(view)  # --goals: the path is a trajectory CSV or a folder of them
    view.set_defaults(func=cmd_view)

    export = sub.add_parser(
        "export",
        help="a recording with its replayed steps, belief and labels as MCAP (Foxglove, Lichtblick) or RRD (Rerun)",
    )
    export.add_argument("path", type=Path, help="one recording")
    export.add_argument("--out", type=Path, required=True, help="file to write (.mcap or .rrd)")
    export.add_argument("--format", choices=("mcap", "rerun"), help="default: from the --out suffix (.rrd: rerun)")
    _add_replay_options(export)
    export.set_defaults(func=cmd_export)

    sweep = sub.add_parser(
        "sweep",
        help="evaluate a grid or random sample of settings over recordings; summary table, "
        "figure and the best setting as TOML",
    )
    sweep.add_argument(
        "items",
        nargs="+",
        metavar="PATH|NAME=VALUES",
        help="recordings or folders, and swept settings such as intent.guider.beta=1,2,4,8 or "
        "perception.geometry.clearance_m=0.01,0.015",
    )
    sweep.add_argument(
        "--out", type=Path, required=True, help="sweep folder (sweep.csv, sweep.md, sweep.png/.svg, best.toml)"
    )
    sweep.add_argument(
        "--search",
        choices=("grid", "random"),
        default="grid",
        help="every combination (default) or --samples drawn at random",
    )
    sweep.add_argument("--samples", type=int, help="with --search random: how many distinct combinations")
    sweep.add_argument("--seed", type=int, default=0, help="with --search random: the draw's seed")
    sweep.add_argument(
        "--objective",
        default="tcp_within_8s",
        help="what ranks the points: tcp_within_8s (default), tcp_mean, tcp_median, rtcp_mean, stability_mean, "
        "full_stability or target_within (ties: lower mean TCP)",
    )
    sweep.add_argument(
        "--best-for", help="the estimator whose results rank the points (default: the first of --estimator)"
    )
    _add_evaluation_options(sweep)
    sweep.set_defaults(func=cmd_sweep)

    register_labels(sub)
    register_import(sub)
    register_perceive(sub)
    register_serve(sub)
    register_intent(sub)
    register_compare(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except GuiderVizError as exc:
        print(f"guider-viz: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path given that cannot be written or read (an unwritable --out, a full disk)
        if exc.filename is None:
            raise
        print(f"guider-viz: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `guider-viz info DIR | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
