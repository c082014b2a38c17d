"""The Foxglove Event form of the label JSON: both directions lose nothing, the events are Foxglove Events,
the `labels` commands read and write it, bad documents are refused with the problem named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from guider_viz.annotations import (
    LabelStore,
    RecordingLabels,
    StepLabels,
    Target,
    export_data,
    export_json,
    import_json,
)
from guider_viz.annotations.events import EVENTS_FORMAT, events_document, parse_label_events
from guider_viz.cli import main
from guider_viz.errors import LabelError

from conftest import T0

FP = "0123456789abcdef0123456789abcdef"
OTHER = "fedcba9876543210fedcba9876543210"
EMPTY = "00000000000000000000000000000000"

#: Every shape a step's labels can take: all set, name only, nothing, target without times, only a grasp ...
RECORDINGS = [
    RecordingLabels(
        FP,
        "/data/trial1",
        "making_tea",
        "1",
        (
            StepLabels(
                0, "tea bag", T0 + 1_800_000_000, T0 + 5_940_000_001, Target((0.51, -0.07, 0.1), 3, "tea_bag_2")
            ),
            StepLabels(1, "water", T0 + 7_000_000_000, None, Target((0.1 + 0.2, 1e-17, -0.3), None, None)),
            StepLabels(2, "name only"),
            StepLabels(3),
            StepLabels(4, None, None, T0 + 9_000_000_000, Target((0.2, 0.3, 0.4), None, "cup")),
            StepLabels(5, "untimed target", None, None, Target((1.0, 2.0, 3.0), 7, None)),
            StepLabels(7, "gap before", T0, T0),
        ),
    ),
    RecordingLabels(OTHER, "/data/ünïcode trial", None, None, (StepLabels(0, 'a "quoted" name', 5, 6),)),
    RecordingLabels(EMPTY, "/data/unlabelled", "stacking", "3", ()),
]


@pytest.fixture
def store(tmp_path: Path):
    with LabelStore(tmp_path / "a.sqlite") as s:
        s.merge(RECORDINGS, "test")
        yield s


def test_store_to_events_to_store_loses_nothing(store: LabelStore, tmp_path: Path) -> None:
    out = export_json(store, tmp_path / "events.json", events=True)
    document = json.loads(out.read_text())
    assert document["format"] == EVENTS_FORMAT
    with LabelStore(tmp_path / "b.sqlite") as fresh:
        assert import_json(fresh, out) > 0
        assert export_data(fresh) == export_data(store)
        assert fresh.recordings() == store.recordings() == sorted(RECORDINGS, key=lambda r: r.fingerprint)
        assert import_json(fresh, out) == 0  # a re-import changes nothing


def test_events_to_labels_to_events_loses_nothing(store: LabelStore, tmp_path: Path) -> None:
    document = events_document(RECORDINGS)
    path = tmp_path / "in.json"
    path.write_text(json.dumps(document))
    with LabelStore(tmp_path / "b.sqlite") as fresh:
        import_json(fresh, path)
        again = events_document(parse_label_events(document))
        assert again == document
        written = json.loads(export_json(fresh, tmp_path / "out.json", events=True).read_text())
    by_fp = {r["fingerprint"]: r for r in written["recordings"]}
    assert by_fp == {r["fingerprint"]: r for r in document["recordings"]}
    key = lambda e: json.dumps(e, sort_keys=True)  # noqa: E731 - the store orders recordings by fingerprint
    assert sorted(written["events"], key=key) == sorted(document["events"], key=key)


def test_events_place_labels_in_time() -> None:
    events = events_document(RECORDINGS[:1])["events"]
    first = [e for e in events if dict((m["key"], m["value"]) for m in e["metadata"])["step"] == "0"]
    assert [e["name"] for e in first] == ["trigger", "first_grasp", "target"]
    trigger, grasp, target = first
    t0, tg = T0 + 1_800_000_000, T0 + 5_940_000_001
    assert trigger["start_time"] == trigger["end_time"] == {"sec": t0 // 10**9, "nsec": t0 % 10**9}
    assert grasp["start_time"] == {"sec": tg // 10**9, "nsec": 940_000_001}
    assert (target["start_time"], target["end_time"]) == (trigger["start_time"], grasp["start_time"])
    meta = {m["key"]: m["value"] for m in target["metadata"]}
    assert meta == {
        "recording": FP,
        "step": "0",
        "step_name": "tea bag",
        "point_base": "[0.51, -0.07, 0.1]",
        "candidate_id": "3",
        "object_name": "tea_bag_2",
    }
    names = [e["name"] for e in events]
    assert names.count("step") == 2  # steps 2 (a name only) and 3 have no label placed in time


def test_events_are_foxglove_events() -> None:
    """Every event, less its name, is a valid foxglove.Event (the SDK builds and encodes it)."""
    from foxglove.messages import Event, KeyValuePair, Timestamp

    for e in events_document(RECORDINGS)["events"]:
        message = Event(
            start_time=Timestamp(**e["start_time"]),
            end_time=Timestamp(**e["end_time"]),
            metadata=[KeyValuePair(**m) for m in e["metadata"]],
        )
        encoded = message.encode()
        assert isinstance(encoded, bytes) and len(encoded) > 0
        assert e["metadata"][0]["value"].encode() in encoded


def test_labels_commands_write_and_read_the_event_form(store: LabelStore, tmp_path: Path, capsys) -> None:
    out = tmp_path / "events.json"
    assert main(["labels", "export", "--db", str(store.path), "--events", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["format"] == EVENTS_FORMAT
    target = tmp_path / "c.sqlite"
    assert main(["labels", "import", str(out), "--db", str(target)]) == 0
    with LabelStore(target) as fresh:
        assert fresh.recordings() == store.recordings()


def _document(**event_changes) -> dict:
    document = events_document(RECORDINGS[:1])
    document["events"][0].update(event_changes)
    return document


@pytest.mark.parametrize(
    ("document", "problem"),
    [
        (_document(name="lunch"), "unknown event name 'lunch'"),
        (_document(start_time={"sec": 1, "nsec": 10**9}), "nsec an integer in [0, 1e9)"),
        (_document(start_time={"sec": -1, "nsec": 0}), "sec must be an integer >= 0"),
        (_document(end_time={"sec": 0, "nsec": 0}), "end_time is before start_time"),
        (_document(metadata=[{"key": "step", "value": 0}]), "key and value must be strings"),
        (_document(metadata=[{"key": "recording", "value": "nobody"}]), "names no recording"),
        (
            _document(metadata=[{"key": "recording", "value": FP}, {"key": "step", "value": "x"}]),
            "must be a step index",
        ),
        (_document(colour="red"), "unknown keys colour"),
        ({"format": EVENTS_FORMAT, "recordings": [], "events": {}}, "events: expected a list"),
    ],
)
def test_bad_event_documents_are_refused(document: dict, problem: str) -> None:
    with pytest.raises(LabelError, match=None) as info:
        parse_label_events(document)
    assert problem in str(info.value)


def test_a_label_set_twice_is_refused(tmp_path: Path) -> None:
    document = events_document(RECORDINGS[:1])
    document["events"].append(document["events"][0])
    path = tmp_path / "twice.json"
    path.write_text(json.dumps(document))
    with LabelStore(tmp_path / "d.sqlite") as fresh, pytest.raises(LabelError, match="second trigger event"):
        import_json(fresh, path)
    with LabelStore(tmp_path / "d.sqlite") as fresh:
        assert fresh.recordings() == []  # nothing half-imported
