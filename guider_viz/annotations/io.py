"""Labels in and out of the store: a versioned JSON format, and the simulator's ground truth.

The JSON format (``"format": "guider-viz-labels/1"``)::

    {"format": "guider-viz-labels/1",
     "recordings": [
       {"fingerprint": "3f2a...",            # content fingerprint of the .mcap (the key)
        "path": "/data/bags/trial1",         # last path seen where the file was exported
        "scenario": "making_tea",            # or null
        "trial": "1",                        # a string, or null
        "steps": [
          {"index": 0,                       # step index, >= 0
           "name": "tea bag",                # or null
           "trigger_ns": 1772445610800000000,        # t0, integer ns on the recording's clock, or null
           "first_grasp_ns": 1772445650940000000,    # t_g >= t0, or null
           "target": {"point_base": [0.51, -0.07, 0.025],  # metres, robot base frame
                      "candidate_id": null,                # perception candidate it was picked on, or null
                      "object_name": "tea_bag_2"}}]}]}     # or null; the whole target may be null

A recording's entry may name its ``"annotator"`` (left out: the default
annotator); the same recording may appear once per annotator. Times are
integers (JavaScript readers need BigInt or a string-preserving parser for
values above 2**53). Importing merges: a label that is null in the
file leaves the stored label alone, steps and recordings not in the file are
kept, and a recording the store already knows keeps its stored path. Unknown
keys are refused, so a misspelt field cannot pass silently.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from guider_viz.annotations.events import events_document, is_events_document, parse_label_events
from guider_viz.annotations.store import DEFAULT_ANNOTATOR, LabelStore, RecordingLabels, StepLabels, Target
from guider_viz.annotations.json_checks import json_list, json_object
from guider_viz.errors import LabelError
from guider_viz.annotations.ground_truth import GroundTruth

FORMAT = "guider-viz-labels/1"
GROUND_TRUTH_ACTOR = "import:ground-truth"
_RECORDING_KEYS = {"fingerprint", "path", "scenario", "trial", "steps", "annotator"}
_STEP_KEYS = {"index", "name", "trigger_ns", "first_grasp_ns", "target"}
_TARGET_KEYS = {"point_base", "candidate_id", "object_name"}


def _target_json(target: Target | None) -> dict[str, Any] | None:
    if target is None:
        return None
    return {
        "point_base": list(target.point_base),
        "candidate_id": target.candidate_id,
        "object_name": target.object_name,
    }


def export_data(
    store: LabelStore, fingerprints: Iterable[str] | None = None, annotator: str = DEFAULT_ANNOTATOR
) -> dict[str, Any]:
    """``annotator``'s labels of all recordings (or of ``fingerprints``) as a ``guider-viz-labels/1`` document."""
    wanted = None if fingerprints is None else list(dict.fromkeys(fingerprints))
    recordings = store.recordings(wanted, annotator=annotator)
    if wanted is not None:
        unknown = sorted(set(wanted) - {r.fingerprint for r in recordings})
        if unknown:
            raise LabelError(f"no labels for recording {', '.join(unknown)} in {store.path}")
    return {
        "format": FORMAT,
        "recordings": [
            {
                "fingerprint": r.fingerprint,
                "path": r.path,
                "scenario": r.scenario,
                "trial": r.trial,
                **({} if annotator == DEFAULT_ANNOTATOR else {"annotator": annotator}),
                "steps": [
                    {
                        "index": s.index,
                        "name": s.name,
                        "trigger_ns": s.trigger_ns,
                        "first_grasp_ns": s.first_grasp_ns,
                        "target": _target_json(s.target),
                    }
                    for s in r.steps
                ],
            }
            for r in recordings
        ],
    }


def export_json(
    store: LabelStore,
    out: str | Path,
    fingerprints: Iterable[str] | None = None,
    events: bool = False,
    annotator: str = DEFAULT_ANNOTATOR,
) -> Path:
    """Write :func:`export_data` to ``out`` atomically (a temporary file beside it, synced, then renamed);
    with ``events``, in the Foxglove Event form of :mod:`guider_viz.annotations.events` (which names no annotator)."""
    out = Path(out)
    document = export_data(store, fingerprints, annotator)
    if events:
        document = events_document(parse_labels(document))
    text = json.dumps(document, indent=1) + "\n"
    tmp = out.with_name(f".{out.name}.{os.getpid()}.{threading.get_ident()}.tmp")  # one per writer
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise LabelError(f"{out}: cannot write labels: {exc.strerror or exc}") from None
    return out


def _step(raw: Any, where: str) -> StepLabels:
    s = json_object(raw, where, _STEP_KEYS, {"index"})
    target = s.get("target")
    if target is not None:
        t = json_object(target, f"{where}.target", _TARGET_KEYS, {"point_base"})
        target = Target(t["point_base"], t.get("candidate_id"), t.get("object_name"))
    return StepLabels(s["index"], s.get("name"), s.get("trigger_ns"), s.get("first_grasp_ns"), target)


def parse_labels(document: Any) -> list[RecordingLabels]:
    """The recordings of a decoded ``guider-viz-labels/1`` document; LabelError names the first problem.

    Only the structure is checked here; values are validated by :meth:`LabelStore.merge`.
    """
    doc = json_object(document, "document", {"format", "recordings"}, {"format", "recordings"})
    if doc["format"] != FORMAT:
        raise LabelError(f"format is {doc['format']!r}, expected {FORMAT!r}")
    recordings = []
    for i, raw in enumerate(json_list(doc["recordings"], "recordings")):
        where = f"recordings[{i}]"
        r = json_object(raw, where, _RECORDING_KEYS, {"fingerprint", "path"})
        steps = tuple(
            _step(s, f"{where}.steps[{j}]") for j, s in enumerate(json_list(r.get("steps", []), f"{where}.steps"))
        )
        recordings.append(
            RecordingLabels(
                r["fingerprint"],
                r["path"],
                r.get("scenario"),
                r.get("trial"),
                steps,
                annotator=r.get("annotator", DEFAULT_ANNOTATOR),
            )
        )
    return recordings


def import_json(store: LabelStore, path: str | Path, actor: str | None = None, annotator: str | None = None) -> int:
    """Merge a labels file (either form) into the store in one transaction; returns the audit rows written (0 on a
    re-import).

    The actor defaults to ``import:<file name>``; ``annotator`` (when given) owns every label of the file, else
    each entry's own annotator does. An invalid file changes nothing and raises LabelError naming the file and
    the problem.
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LabelError(f"{path}: cannot read labels: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LabelError(f"{path}: not a JSON file: {exc}") from None
    parse = parse_label_events if is_events_document(document) else parse_labels
    try:
        recordings = parse(document)
        if annotator is not None:
            recordings = [replace(r, annotator=annotator) for r in recordings]
        return store.merge(recordings, actor or f"import:{path.name}")
    except LabelError as exc:
        raise LabelError(f"{path}: {exc}") from None


def ground_truth_labels(recording_path: str | Path, truth: GroundTruth) -> RecordingLabels:
    """The labels a simulated trial's ground truth gives: names, triggers, first grasps, targets' grasp points."""
    steps = []
    for step in truth.steps:
        try:
            target = truth.object(step.target_object_id)
        except StopIteration:
            raise LabelError(
                f"{recording_path}: ground truth step {step.index} names object {step.target_object_id}, "
                "which is not among its objects"
            ) from None
        steps.append(
            StepLabels(
                step.index,
                step.name,
                step.trigger_ns,
                step.grasp_ns,
                Target(target.grasp_point_base, None, step.target_name),
            )
        )
    from guider_viz.recording.recording import content_fingerprint, resolve_mcap_path  # the readers, when needed

    fingerprint = content_fingerprint(resolve_mcap_path(recording_path))
    return RecordingLabels(fingerprint, os.path.abspath(recording_path), truth.scenario, str(truth.trial), tuple(steps))


def shown_steps(
    fingerprint: str,
    path: str | Path,
    start_ns: int,
    end_ns: int,
    labels: RecordingLabels | None,
    pressed: Sequence[int],
) -> RecordingLabels:
    """A recording's steps as shown before anyone edits them, for :meth:`LabelStore.adopt`.

    ``labels`` are the ones shown (the store's, else the ground truth's); as many steps as they or the trigger
    presses ``pressed`` reach, a step without a labelled trigger taking its press's time.
    """
    by_index = {s.index: s for s in labels.steps} if labels else {}
    steps = []
    for i in range(max(len(pressed), max(by_index, default=-1) + 1)):
        step = by_index.get(i) or StepLabels(i)
        if step.trigger_ns is None and i < len(pressed):
            step = replace(step, trigger_ns=int(pressed[i]))
        steps.append(step)
    return RecordingLabels(
        fingerprint,
        os.path.abspath(path),
        labels.scenario if labels else None,
        labels.trial if labels else None,
        tuple(steps),
        int(start_ns),
        int(end_ns),
    )


def import_ground_truth(
    store: LabelStore, recording_path: str | Path, truth: GroundTruth, actor: str = GROUND_TRUTH_ACTOR
) -> int:
    """Write a recording's ground truth into the store (one transaction, path updated); returns audit rows written."""
    return store.merge([ground_truth_labels(recording_path, truth)], actor, update_paths=True)
