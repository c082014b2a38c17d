"""The ``import`` subcommand: any readable recording -> a guider-viz MCAP recording with its topic profile."""

from __future__ import annotations

import argparse
from pathlib import Path

from guider_viz.config import load_recording_config


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``import SRC DST`` to a parser's subcommands."""
    parser = subparsers.add_parser(
        "import",
        help="convert a recording (ROS 1 bag, rosbag2 mcap/sqlite3, .mcap) into a guider-viz recording",
        description="Re-encode every message as CDR with standard schemas, keeping its timestamps, and write "
        "the chosen topic roles as a profile (TOML, usable as --config) beside the recording.",
    )
    parser.add_argument("source", type=Path, metavar="SRC", help="a .bag, .db3 or .mcap file, or a rosbag2 folder")
    parser.add_argument("dest", type=Path, metavar="DST", help="a new rosbag2 folder, or a path ending in .mcap")
    parser.add_argument("--config", type=Path, help="TOML config with [topics] and [recording] sections")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="MCAP chunk compression")
    parser.add_argument("--force", action="store_true", help="replace DST when it is an existing recording")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=cmd_import)


def cmd_import(args: argparse.Namespace) -> int:
    from guider_viz.recording.convert import import_recording  # the readers and writers, only for this command

    config = load_recording_config(args.config)
    result = import_recording(
        args.source,
        args.dest,
        config,
        compression=args.compression,
        overwrite=args.force,
        progress=not args.no_progress,
    )
    print(f"imported {result.source} ({result.format_name}) -> {result.output}: {result.messages_written} messages")
    for topic, count in sorted(result.skipped.items()):
        print(f"  skipped:  {count} messages of {topic}")
    print(f"  profile:  {result.profile_path} (layout {result.profile.layout})")
    for a in result.profile.assignments:
        print(f"    {a.role:<18} {a.topic or '(none)'}  {a.reason}")
    missing = result.profile.missing_for_replay()
    print("  replay:   " + ("ready" if not missing else "missing " + "; ".join(missing)))
    if any(a.topic is None and a.reason.startswith("ambiguous") for a in result.profile.assignments):
        print(f"  roles are ambiguous: name them under [topics] in {result.profile_path} and pass it as --config")
    for warning in result.warnings:
        print(f"  warning:  {warning}")
    return 0
