"""Labels as events: the Foxglove ``Event`` form of the label JSON (``"format": "guider-viz-label-events/1"``).

Each label of a step becomes one event with a start and end time and string
metadata, shaped like Foxglove's ``foxglove.Event`` message (``start_time`` /
``end_time`` as ``{"sec", "nsec"}``, ``metadata`` as ``[{"key", "value"}]``)
plus its ``name``::

    {"format": "guider-viz-label-events/1",
     "recordings": [{"fingerprint": "3f2a...", "path": "/data/bags/trial1",
                     "scenario": "making_tea", "trial": "1"}],
     "events": [
       {"name": "trigger",                       # trigger | first_grasp | target | step
        "start_time": {"sec": 1772445610, "nsec": 800000000},
        "end_time": {"sec": 1772445610, "nsec": 800000000},
        "metadata": [{"key": "recording", "value": "3f2a..."},
                     {"key": "step", "value": "0"},
                     {"key": "step_name", "value": "tea bag"}]}]}

``trigger`` and ``first_grasp`` are instants; ``target`` spans the trigger to
the first grasp (the known one of them when only one is set) and carries
``point_base`` (a JSON list, metres, base frame), ``candidate_id`` and
``object_name``. A step with none of these labels is a ``step`` event; a
label that cannot be placed in time (a target with neither time) has
``untimed = "true"`` and times 0. Reading the document back gives exactly the
recordings and labels that were written.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from guider_viz.annotations.store import RecordingLabels, StepLabels, Target
from guider_viz.annotations.json_checks import json_list, json_object
from guider_viz.errors import LabelError

EVENTS_FORMAT = "guider-viz-label-events/1"
#: Event names of the labels of a step.
TRIGGER, FIRST_GRASP, TARGET, STEP = "trigger", "first_grasp", "target", "step"
_NAMES = (TRIGGER, FIRST_GRASP, TARGET, STEP)
_EVENT_KEYS = {"name", "start_time", "end_time", "metadata"}
_RECORDING_KEYS = {"fingerprint", "path", "scenario", "trial"}
_NS = 1_000_000_000


@dataclass(frozen=True)
class LabelEvent:
    """One event: a name, a time span in integer ns (``start_ns <= end_ns``) and string metadata."""

    name: str
    start_ns: int
    end_ns: int
    metadata: Mapping[str, str] = field(default_factory=dict)


def step_events(fingerprint: str, step: StepLabels) -> list[LabelEvent]:
    """The events of one step's labels (a ``step`` event when it has none of them)."""
    common = {"recording": fingerprint, "step": str(step.index)}
    if step.name is not None:
        common["step_name"] = step.name
    out = [
        LabelEvent(name, t, t, common)
        for name, t in ((TRIGGER, step.trigger_ns), (FIRST_GRASP, step.first_grasp_ns))
        if t is not None
    ]
    if step.target is not None:
        known = [t for t in (step.trigger_ns, step.first_grasp_ns) if t is not None]
        meta = {**common, "point_base": json.dumps([float(c) for c in step.target.point_base])}
        if step.target.candidate_id is not None:
            meta["candidate_id"] = str(step.target.candidate_id)
        if step.target.object_name is not None:
            meta["object_name"] = step.target.object_name
        if not known:
            meta["untimed"] = "true"
        out.append(LabelEvent(TARGET, known[0] if known else 0, known[-1] if known else 0, meta))
    if not out:
        out.append(LabelEvent(STEP, 0, 0, {**common, "untimed": "true"}))
    return out


def recording_events(labels: RecordingLabels) -> list[LabelEvent]:
    """Every event of a recording's labels, step by step."""
    return [e for step in labels.steps for e in step_events(labels.fingerprint, step)]


def time_json(t_ns: int) -> dict[str, int]:
    """Integer ns as a ROS / Foxglove time ``{"sec", "nsec"}``."""
    return {"sec": t_ns // _NS, "nsec": t_ns % _NS}


def event_json(event: LabelEvent) -> dict[str, Any]:
    """One event in the Foxglove Event JSON shape, with its name."""
    return {
        "name": event.name,
        "start_time": time_json(event.start_ns),
        "end_time": time_json(event.end_ns),
        "metadata": [{"key": k, "value": v} for k, v in event.metadata.items()],
    }


def events_document(recordings: Sequence[RecordingLabels]) -> dict[str, Any]:
    """The ``guider-viz-label-events/1`` document of these recordings."""
    return {
        "format": EVENTS_FORMAT,
        "recordings": [
            {"fingerprint": r.fingerprint, "path": r.path, "scenario": r.scenario, "trial": r.trial} for r in recordings
        ],
        "events": [event_json(e) for r in recordings for e in recording_events(r)],
    }


def is_events_document(document: Any) -> bool:
    return isinstance(document, dict) and document.get("format") == EVENTS_FORMAT


def _time_ns(value: Any, where: str) -> int:
    t = json_object(value, where, {"sec", "nsec"}, {"sec", "nsec"})
    sec, nsec = t["sec"], t["nsec"]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (sec, nsec)) or sec < 0 or not 0 <= nsec < _NS:
        raise LabelError(f"{where}: sec must be an integer >= 0 and nsec an integer in [0, 1e9), got {sec!r}, {nsec!r}")
    return sec * _NS + nsec


def _metadata(value: Any, where: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for i, raw in enumerate(json_list(value, where)):
        pair = json_object(raw, f"{where}[{i}]", {"key", "value"}, {"key", "value"})
        if not isinstance(pair["key"], str) or not isinstance(pair["value"], str):
            raise LabelError(f"{where}[{i}]: key and value must be strings")
        if pair["key"] in out:
            raise LabelError(f"{where}[{i}]: key {pair['key']!r} appears twice")
        out[pair["key"]] = pair["value"]
    return out


def parse_event(raw: Any, where: str) -> LabelEvent:
    """One event of a document; LabelError names the problem."""
    e = json_object(raw, where, _EVENT_KEYS, _EVENT_KEYS)
    if e["name"] not in _NAMES:
        raise LabelError(f"{where}: unknown event name {e['name']!r} (known: {', '.join(_NAMES)})")
    start, end = _time_ns(e["start_time"], f"{where}.start_time"), _time_ns(e["end_time"], f"{where}.end_time")
    if end < start:
        raise LabelError(f"{where}: end_time is before start_time")
    return LabelEvent(e["name"], start, end, _metadata(e["metadata"], f"{where}.metadata"))


def _step_index(event: LabelEvent, where: str) -> int:
    text = event.metadata.get("step")
    if text is None or not text.isdigit():
        raise LabelError(f"{where}: metadata 'step' must be a step index (digits), got {text!r}")
    return int(text)


def _target(event: LabelEvent, where: str) -> Target:
    try:
        point = json.loads(event.metadata["point_base"])
        candidate = event.metadata.get("candidate_id")
        return Target(tuple(point), None if candidate is None else int(candidate), event.metadata.get("object_name"))
    except KeyError:
        raise LabelError(f"{where}: a target event needs metadata 'point_base'") from None
    except (ValueError, TypeError) as exc:
        raise LabelError(f"{where}: bad target metadata: {exc}") from None


def _apply(step: StepLabels, event: LabelEvent, where: str) -> StepLabels:
    """``step`` with the label of ``event`` added; LabelError when the event sets a label twice."""
    name = event.metadata.get("step_name")
    if name is not None and step.name not in (None, name):
        raise LabelError(f"{where}: step {step.index} is named both {step.name!r} and {name!r}")
    attribute = {TRIGGER: "trigger_ns", FIRST_GRASP: "first_grasp_ns", TARGET: "target"}.get(event.name)
    value: Any = None
    if attribute is not None:
        if getattr(step, attribute) is not None:
            raise LabelError(f"{where}: step {step.index} has a second {event.name} event")
        value = _target(event, where) if event.name == TARGET else event.start_ns
    fields: dict[str, Any] = {
        "index": step.index,
        "name": step.name if name is None else name,
        "trigger_ns": step.trigger_ns,
        "first_grasp_ns": step.first_grasp_ns,
        "target": step.target,
    }
    if attribute is not None:
        fields[attribute] = value
    return StepLabels(**fields)


def parse_label_events(document: Any) -> list[RecordingLabels]:
    """The recordings of a decoded ``guider-viz-label-events/1`` document; LabelError names the first problem.

    As for :func:`~guider_viz.annotations.io.parse_labels`, values are validated by the store's merge.
    """
    doc = json_object(document, "document", {"format", "recordings", "events"}, {"format", "recordings", "events"})
    if doc["format"] != EVENTS_FORMAT:
        raise LabelError(f"format is {doc['format']!r}, expected {EVENTS_FORMAT!r}")
    headers: dict[str, Mapping[str, Any]] = {}
    for i, raw in enumerate(json_list(doc["recordings"], "recordings")):
        r = json_object(raw, f"recordings[{i}]", _RECORDING_KEYS, {"fingerprint", "path"})
        if r["fingerprint"] in headers:
            raise LabelError(f"recordings[{i}]: recording {r['fingerprint']} appears twice")
        headers[r["fingerprint"]] = r
    steps: dict[str, dict[int, StepLabels]] = {fp: {} for fp in headers}
    for i, raw in enumerate(json_list(doc["events"], "events")):
        where = f"events[{i}]"
        event = parse_event(raw, where)
        fingerprint = event.metadata.get("recording")
        if fingerprint not in headers:
            raise LabelError(f"{where}: metadata 'recording' {fingerprint!r} names no recording of the document")
        index = _step_index(event, where)
        mine = steps[fingerprint]
        mine[index] = _apply(mine.get(index, StepLabels(index)), event, where)
    return [
        RecordingLabels(
            fp, h["path"], h.get("scenario"), h.get("trial"), tuple(steps[fp][k] for k in sorted(steps[fp]))
        )
        for fp, h in headers.items()
    ]
