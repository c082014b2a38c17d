"""``guider-viz labels ...``: export, import and show labels, import simulated ground truth, and manage steps.

The label database defaults to ``labels.sqlite`` in the folder that holds the
recordings named on the command line (see :func:`default_db_path`). Steps are
numbered from 1 and times given in seconds since the recording's start, as the
dashboard and the pages show them; the label store validates every change.
``--annotator NAME`` reads and writes that annotator's labels (default: the
default annotator); ``labels agreement`` compares the annotators. The recording readers are imported
inside the commands that open recordings, so that every guider-viz command starts fast.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

from guider_viz.annotations.io import GROUND_TRUTH_ACTOR, export_json, ground_truth_labels, import_json
from guider_viz.annotations.agreement import Agreement, agreement
from guider_viz.annotations.store import DEFAULT_ANNOTATOR, LabelStore, StepLabels, annotator_name
from guider_viz.errors import LabelError, RecordingError
from guider_viz.annotations.ground_truth import load_ground_truth
from guider_viz.annotations.policy import first_edit, holds_steps, shown_labels
from guider_viz.annotations.location import DB_NAME, default_db_path

ACTOR = "cli"


def _expand(paths: Sequence[Path]) -> list[Path]:
    """Each path as a recording, or the recordings in it when it is a folder of them."""
    from guider_viz.recording import find_recordings, is_recording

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
    from guider_viz.recording import content_fingerprint, resolve_mcap_path

    recordings = _expand(args.recordings)
    db = _existing_db(args, args.recordings)
    fingerprints = [content_fingerprint(resolve_mcap_path(p)) for p in recordings] if recordings else None
    with LabelStore(db) as store:
        export_json(store, args.out, fingerprints, events=args.events, annotator=args.annotator)
    print(f"labels of {f'{len(recordings)} recordings' if recordings else 'all recordings'} written to {args.out}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    with LabelStore(args.db) as store:
        changed = import_json(store, args.file, annotator=args.annotator)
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
    """A table of steps: number (from 1), name, trigger and first grasp (seconds from the recording's start), target,
    missing labels."""
    header = ("step", "name", "trigger", "first grasp", "target", "missing")
    rows = [header] + [
        (
            str(s.index + 1),
            s.name or "-",
            _seconds(s.trigger_ns, start_ns),
            _seconds(s.first_grasp_ns, start_ns),
            _target(s),
            ", ".join(s.missing) or "-",
        )
        for s in steps
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    return "\n".join("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def cmd_show(args: argparse.Namespace) -> int:
    from guider_viz.recording import open_recording

    with open_recording(args.recording) as rec:
        fingerprint, start_ns = rec.fingerprint, rec.start_ns
    db = _existing_db(args, [args.recording])
    with LabelStore(db) as store:
        labels = store.recording(fingerprint, annotator=args.annotator)
    print(f"recording: {args.recording}\n  fingerprint: {fingerprint}\n  labels: {db} (annotator {args.annotator})")
    if labels is None:
        print("  no labels yet")
        return 0
    print(f"  scenario: {labels.scenario or '-'}   trial: {labels.trial or '-'}   last seen at: {labels.path}")
    print(format_steps(labels.steps, start_ns) if labels.steps else "  no steps yet")
    return 0


def _shown(
    path: Path, fingerprint: str, start_ns: int, end_ns: int, pressed: Sequence[int], store: LabelStore, annotator: str
) -> dict:
    """What the store adopts with ``annotator``'s first change (:func:`guider_viz.annotations.policy.first_edit`)."""
    stored = store.recording(fingerprint, annotator=annotator)
    truth = None if holds_steps(stored) else load_ground_truth(path)  # the sidecar is read only when it counts
    shown = shown_labels(stored, None if truth is None else ground_truth_labels(path, truth))
    return first_edit(shown, fingerprint, path, start_ns, end_ns, pressed, annotator)


def _change(args: argparse.Namespace, change) -> int:
    """Run ``change(store, fingerprint, to_ns, shown)`` on the recording ``args.recording``, then show its steps."""
    from guider_viz.recording import open_recording

    with open_recording(args.recording) as rec:
        fingerprint, start_ns, end_ns = rec.fingerprint, rec.start_ns, rec.end_ns
        pressed = [int(t) for t in rec.trigger_times_ns()]
    db = args.db or default_db_path([args.recording])
    to_ns = lambda seconds: start_ns + round(seconds * 1e9)  # noqa: E731
    with LabelStore(db) as store:
        shown = _shown(args.recording, fingerprint, start_ns, end_ns, pressed, store, args.annotator)
        message = change(store, fingerprint, to_ns, shown)
        print(message)
        print(format_steps(store.steps(fingerprint, annotator=args.annotator), start_ns))
    return 0


def _step_index(number: int) -> int:
    if number < 1:
        raise LabelError(f"steps are numbered from 1, got {number}")
    return number - 1


def cmd_add_step(args: argparse.Namespace) -> int:
    def add(store: LabelStore, fingerprint: str, to_ns, shown: dict) -> str:
        step = store.insert_step(fingerprint, to_ns(args.at), ACTOR, args.name, **shown)
        return f"step {step.index + 1} added, triggered at {args.at:.3f} s"

    return _change(args, add)


def cmd_delete_step(args: argparse.Namespace) -> int:
    def delete(store: LabelStore, fingerprint: str, to_ns, shown: dict) -> str:
        index = _step_index(args.step)
        if not store.remove_step(fingerprint, index, ACTOR, **shown):
            raise LabelError(f"step {args.step} does not exist in {args.recording}")
        return f"step {args.step} deleted (later steps moved down one)"

    return _change(args, delete)


def cmd_set(args: argparse.Namespace) -> int:
    if all(v is None for v in (args.name, args.trigger, args.first_grasp, args.clear)):
        raise LabelError("nothing to set: give --name, --trigger, --first-grasp or --clear")

    def set_step(store: LabelStore, fingerprint: str, to_ns, shown: dict) -> str:
        values: dict = dict.fromkeys(args.clear or ())
        if args.name is not None:
            values["name"] = args.name
        if args.trigger is not None:
            values["trigger"] = to_ns(args.trigger)
        if args.first_grasp is not None:
            values["first_grasp"] = to_ns(args.first_grasp)
        store.set_step(fingerprint, _step_index(args.step), values, ACTOR, **shown)
        return f"step {args.step}: {', '.join(values)} saved"

    return _change(args, set_step)


def format_agreement(result: Agreement, names: dict[str, str]) -> str:
    """Agreement as text: per step each annotator's target and times' differences, the status; then the totals."""
    lines = [
        f"annotators: {', '.join(result.annotators) or '-'}"
        + (f"   reviewer: {result.reviewer}" if result.reviewer else "")
    ]
    for fingerprint, step in result.steps:
        targets = ", ".join(
            f"{who}: {(s.target.object_name or '?') if s.target else '-'}" for who, s in step.labels.items()
        )
        diff = lambda d: "-" if d is None else f"{d:.3f} s"  # noqa: E731
        lines.append(
            f"  {names.get(fingerprint, fingerprint)} step {step.index + 1}: {step.status}; targets {targets};"
            f" trigger differs {diff(step.trigger_diff_s)}, first grasp {diff(step.first_grasp_diff_s)}"
        )
    kappa = "n/a" if result.kappa is None else f"{result.kappa:.3f}"
    share = "n/a" if result.target_agreement is None else f"{result.target_agreement:.0%}"
    lines.append(f"target: same object in {share} of {result.target_steps} steps, {result.kappa_kind} kappa {kappa}")
    for what, t in (("trigger", result.trigger), ("first grasp", result.first_grasp)):
        values = "n/a" if t.mean_s is None else f"mean {t.mean_s:.3f} s, max {t.max_s:.3f} s"
        lines.append(f"{what}: absolute difference over {t.steps} steps: {values}")
    lines.append(f"flagged steps (no adjudicated label): {result.flagged}")
    return "\n".join(lines)


def cmd_agreement(args: argparse.Namespace) -> int:
    from guider_viz.recording import content_fingerprint, resolve_mcap_path

    recordings = _expand(args.recordings)
    db = _existing_db(args, args.recordings)
    names = {content_fingerprint(resolve_mcap_path(p)): p.name for p in recordings}
    with LabelStore(db) as store:
        result = agreement({fp: store.annotations(fp) for fp in names}, args.reviewer)
    print(format_agreement(result, names))
    return 0


def _seconds_arg(text: str) -> float:
    """An argparse type: a finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number of seconds: {text!r}")
    return value


def annotator_arg(text: str) -> str:
    """An argparse type: an annotator's name."""
    try:
        return annotator_name(text)
    except LabelError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_annotator_option(
    parser: argparse.ArgumentParser, default: str | None = DEFAULT_ANNOTATOR, help: str | None = None
) -> None:
    """``--annotator NAME``: whose labels a command reads or writes."""
    parser.add_argument(
        "--annotator",
        type=annotator_arg,
        default=default,
        metavar="NAME",
        help=help or f"whose labels (default: {DEFAULT_ANNOTATOR!r})",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``labels`` command (export, import, import-ground-truth, show, steps, agreement) to a parser's
    subcommands."""
    labels = subparsers.add_parser("labels", help="export, import and show ground-truth labels")
    sub = labels.add_subparsers(dest="labels_command", required=True)
    db_help = f"label database (default: {DB_NAME} in the recordings' folder)"

    export = sub.add_parser("export", help="write labels (of the recordings named, or all) to a JSON file")
    export.add_argument("recordings", nargs="*", type=Path, metavar="RECORDING", help="recordings or folders of them")
    export.add_argument("--db", type=Path, help=db_help + "; required when no recording is named")
    export.add_argument("--out", type=Path, required=True, help="JSON file to write (guider-viz-labels/1)")
    export.add_argument(
        "--events",
        action="store_true",
        help="write the Foxglove Event form instead (guider-viz-label-events/1; import reads both)",
    )
    add_annotator_option(export)
    export.set_defaults(func=cmd_export)

    imp = sub.add_parser("import", help="merge a JSON labels file into the label database")
    imp.add_argument("file", type=Path, help="a guider-viz-labels/1 or guider-viz-label-events/1 JSON file")
    imp.add_argument("--db", type=Path, required=True, help="label database")
    add_annotator_option(
        imp, None, f"the annotator of every label of the file (default: each entry's own, else {DEFAULT_ANNOTATOR!r})"
    )
    imp.set_defaults(func=cmd_import)

    truth = sub.add_parser("import-ground-truth", help="label simulated recordings from their ground_truth.json")
    truth.add_argument("paths", nargs="+", type=Path, metavar="RECORDING_OR_DIR", help="recordings or folders of them")
    truth.add_argument("--db", type=Path, help=db_help)
    truth.set_defaults(func=cmd_import_ground_truth)

    show = sub.add_parser("show", help="a table of a recording's steps, labels and missing labels")
    show.add_argument("recording", type=Path, help="a rosbag2 folder or .mcap file")
    show.add_argument("--db", type=Path, help=db_help)
    add_annotator_option(show)
    show.set_defaults(func=cmd_show)

    add = sub.add_parser("add-step", help="add a step at a trigger time (numbered by time; later steps move up)")
    add.add_argument("recording", type=Path, help="a rosbag2 folder or .mcap file")
    add.add_argument(
        "--at", type=_seconds_arg, required=True, metavar="SECONDS", help="trigger, seconds since the start"
    )
    add.add_argument("--name", help="the step's name")
    add.add_argument("--db", type=Path, help=db_help)
    add_annotator_option(add)
    add.set_defaults(func=cmd_add_step)

    delete = sub.add_parser("delete-step", help="delete a step and its labels (later steps move down)")
    delete.add_argument("recording", type=Path, help="a rosbag2 folder or .mcap file")
    delete.add_argument("step", type=int, help="step number, from 1")
    delete.add_argument("--db", type=Path, help=db_help)
    add_annotator_option(delete)
    delete.set_defaults(func=cmd_delete_step)

    change = sub.add_parser("set", help="set or clear a step's labels (move its trigger or first grasp)")
    change.add_argument("recording", type=Path, help="a rosbag2 folder or .mcap file")
    change.add_argument("step", type=int, help="step number, from 1")
    change.add_argument("--name", help="the step's name")
    change.add_argument("--trigger", type=_seconds_arg, metavar="SECONDS", help="trigger, seconds since the start")
    change.add_argument(
        "--first-grasp", type=_seconds_arg, metavar="SECONDS", help="first grasp, seconds since the start"
    )
    change.add_argument(
        "--clear",
        action="append",
        choices=("name", "trigger", "first_grasp", "target"),
        help="clear a label (repeat for several)",
    )
    change.add_argument("--db", type=Path, help=db_help)
    add_annotator_option(change)
    change.set_defaults(func=cmd_set)

    agree = sub.add_parser("agreement", help="how far the annotators of recordings agree, step by step")
    agree.add_argument("recordings", nargs="+", type=Path, metavar="RECORDING", help="recordings or folders of them")
    agree.add_argument("--db", type=Path, help=db_help)
    agree.add_argument(
        "--reviewer", type=annotator_arg, metavar="NAME", help="the annotator whose label decides a step they labelled"
    )
    agree.set_defaults(func=cmd_agreement)
