"""``guider-viz labels ...``: export, import and show labels, and import simulated ground truth.

The label database defaults to ``labels.sqlite`` in the folder that holds the
recordings named on the command line (see :func:`default_db_path`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from guider_viz.annotations.io import GROUND_TRUTH_ACTOR, export_json, ground_truth_labels, import_json
from guider_viz.annotations.store import LabelStore, StepLabels
from guider_viz.errors import LabelError, RecordingError
from guider_viz.recording import find_recordings, is_recording, open_recording
from guider_viz.recording.recording import content_fingerprint, resolve_mcap_path
from guider_viz.sim.ground_truth import load_ground_truth

DB_NAME = "labels.sqlite"


def recordings_folder(path: Path) -> Path:
    """The folder holding a recording (a rosbag2 folder, its .mcap, a bare .mcap), or a folder of recordings itself."""
    path = Path(path).resolve()
    if not is_recording(path):
        return path
    if path.is_file():
        return path.parent.parent if (path.parent / "metadata.yaml").exists() else path.parent
    return path.parent


def default_db_path(paths: Sequence[Path]) -> Path:
    """``<folder of the recordings>/labels.sqlite``; LabelError when there are none or they live in different folders."""
    folders = sorted({recordings_folder(p) for p in paths})
    if not folders:
        raise LabelError("no recordings named to find the label database by; pass --db")
    if len(folders) > 1:
        raise LabelError(f"recordings are in different folders ({', '.join(map(str, folders))}); pass --db")
    return folders[0] / DB_NAME


def _expand(paths: Sequence[Path]) -> list[Path]:
    """Each path as a recording, or the recordings in it when it is a folder of them."""
    out = []
    for path in paths:
        if not path.exists() and not is_recording(path):  # a LeRobot episode names no file
            raise RecordingError(path, "no such file or folder")
        found = [path] if is_recording(path) else find_recordings(path)
        if not found:
            raise LabelError(f"{path}: no recordings found (rosbag2 folders or .mcap files)")
        out += found
    return out


def _existing_db(args: argparse.Namespace, paths: Sequence[Path]) -> Path:
    db = args.db or default_db_path(paths)
    if not db.exists():
        raise LabelError(f"{db}: no label database here (import labels first or pass --db)")
    return db


def cmd_export(args: argparse.Namespace) -> int:
    recordings = _expand(args.recordings)
    db = _existing_db(args, args.recordings)
    fingerprints = [content_fingerprint(resolve_mcap_path(p)) for p in recordings] if recordings else None
    with LabelStore(db) as store:
        export_json(store, args.out, fingerprints, events=args.events)
    print(f"labels of {f'{len(recordings)} recordings' if recordings else 'all recordings'} written to {args.out}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    with LabelStore(args.db) as store:
        changed = import_json(store, args.file)
    print(f"{args.file}: {changed} label changes imported into {args.db}")
    return 0


def cmd_import_ground_truth(args: argparse.Namespace) -> int:
    recordings = _expand(args.paths)
    db = args.db or default_db_path(args.paths)
    labels = []
    for path in recordings:
        truth = load_ground_truth(path)
        if truth is None:
            print(f"{path}: no ground truth, skipped")
        else:
            labels.append(ground_truth_labels(path, truth))
            print(f"{path}: {truth.scenario} trial {truth.trial}, {len(truth.steps)} steps")
    if not labels:
        raise LabelError(f"none of the {len(recordings)} recordings has ground truth")
    with LabelStore(db) as store:
        changed = store.merge(labels, GROUND_TRUTH_ACTOR, update_paths=True)
    print(f"ground truth of {len(labels)} recordings in {db} ({changed} label changes)")
    return 0


def _seconds(t_ns: int | None, start_ns: int) -> str:
    return "-" if t_ns is None else f"{(t_ns - start_ns) / 1e9:.3f} s"


def _target(step: StepLabels) -> str:
    t = step.target
    if t is None:
        return "-"
    where = "(" + ", ".join(f"{c:.3f}" for c in t.point_base) + ")"
    candidate = "" if t.candidate_id is None else f" candidate {t.candidate_id}"
    return f"{t.object_name or '?'} {where}{candidate}"


def format_steps(steps: Sequence[StepLabels], start_ns: int) -> str:
    """A table of steps: name, trigger and first grasp (seconds from the recording's start), target, missing labels."""
    header = ("step", "name", "trigger", "first grasp", "target", "missing")
    rows = [header] + [
        (str(s.index), s.name or "-", _seconds(s.trigger_ns, start_ns), _seconds(s.first_grasp_ns, start_ns),
         _target(s), ", ".join(s.missing) or "-")
        for s in steps
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    return "\n".join("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def cmd_show(args: argparse.Namespace) -> int:
    with open_recording(args.recording) as rec:
        fingerprint, start_ns = rec.fingerprint, rec.start_ns
    db = _existing_db(args, [args.recording])
    with LabelStore(db) as store:
        labels = store.recording(fingerprint)
    print(f"recording: {args.recording}\n  fingerprint: {fingerprint}\n  labels: {db}")
    if labels is None:
        print("  no labels yet")
        return 0
    print(f"  scenario: {labels.scenario or '-'}   trial: {labels.trial or '-'}   last seen at: {labels.path}")
    print(format_steps(labels.steps, start_ns) if labels.steps else "  no steps yet")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``labels`` command (export, import, import-ground-truth, show) to a parser's subcommands."""
    labels = subparsers.add_parser("labels", help="export, import and show ground-truth labels")
    sub = labels.add_subparsers(dest="labels_command", required=True)
    db_help = f"label database (default: {DB_NAME} in the recordings' folder)"

    export = sub.add_parser("export", help="write labels (of the recordings named, or all) to a JSON file")
    export.add_argument("recordings", nargs="*", type=Path, metavar="RECORDING", help="recordings or folders of them")
    export.add_argument("--db", type=Path, help=db_help + "; required when no recording is named")
    export.add_argument("--out", type=Path, required=True, help="JSON file to write (guider-viz-labels/1)")
    export.add_argument("--events", action="store_true",
                        help="write the Foxglove Event form instead (guider-viz-label-events/1; import reads both)")
    export.set_defaults(func=cmd_export)

    imp = sub.add_parser("import", help="merge a JSON labels file into the label database")
    imp.add_argument("file", type=Path, help="a guider-viz-labels/1 or guider-viz-label-events/1 JSON file")
    imp.add_argument("--db", type=Path, required=True, help="label database")
    imp.set_defaults(func=cmd_import)

    truth = sub.add_parser("import-ground-truth", help="label simulated recordings from their ground_truth.json")
    truth.add_argument("paths", nargs="+", type=Path, metavar="RECORDING_OR_DIR", help="recordings or folders of them")
    truth.add_argument("--db", type=Path, help=db_help)
    truth.set_defaults(func=cmd_import_ground_truth)

    show = sub.add_parser("show", help="a table of a recording's steps, labels and missing labels")
    show.add_argument("recording", type=Path, help="a rosbag2 folder or .mcap file")
    show.add_argument("--db", type=Path, help=db_help)
    show.set_defaults(func=cmd_show)
