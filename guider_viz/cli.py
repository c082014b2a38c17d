"""The ``guider-viz`` command line: thin wiring over the library.

Every user-facing error is a GuiderVizError: printed as one line, exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime, timezone
from pathlib import Path

from guider_viz.annotations.cli import register as register_labels
from guider_viz.config import load_recording_config
from guider_viz.errors import GuiderVizError, RecordingError
from guider_viz.recording import Recording, find_recordings, is_recording, open_recording
from guider_viz.sim.ground_truth import load_ground_truth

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
        f"  file:     {rec.mcap_path.name} ({rec.mcap_path.stat().st_size / 1e6:.1f} MB)",
        f"  start:    {start}   duration: {rec.duration_s:.2f} s",
        "",
        f"  {'topic':<{width}} {'type':<{type_width}} {'count':>7} {'rate Hz':>8}  role",
    ]
    for t in topics:
        lines.append(f"  {t.topic:<{width}} {t.type_name:<{type_width}} {t.count:>7} {t.rate_hz:>8.2f}  {roles.get(t.topic, '-')}")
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
    config = load_recording_config(args.config)
    if not args.path.exists():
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
    register_labels(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except GuiderVizError as exc:
        print(f"guider-viz: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `guider-viz info DIR | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
