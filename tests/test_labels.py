"""The label store: labels per field, audit trail and undo, validation, schema versions, JSON and ground truth
import, the `labels` commands, and concurrent writers (threads, processes, a writer killed mid-transaction)."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import signal
import sqlite3
import threading
import time
from pathlib import Path

import pytest

from guider_viz.annotations import (
    SCHEMA_VERSION,
    LabelStore,
    StepLabels,
    Target,
    export_data,
    export_json,
    import_ground_truth,
    import_json,
)
from guider_viz.annotations import store as store_module
from guider_viz.annotations.cli import register
from guider_viz.annotations.location import default_db_path
from guider_viz.errors import GuiderVizError, LabelError
from guider_viz.recording.recording import content_fingerprint, open_recording, resolve_mcap_path
from guider_viz.annotations.ground_truth import GroundTruth, GroundTruthObject, GroundTruthStep

from conftest import SMALL, T0, write_small_recording

FP = "0123456789abcdef0123456789abcdef"
OTHER = "fedcba9876543210fedcba9876543210"
WRITES = 120  # per worker and field: 240 writes per worker


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return tmp_path / "labels" / "labels.sqlite"


@pytest.fixture
def store(db: Path):
    with LabelStore(db) as s:
        s.upsert_recording(FP, "/data/trial1", "making_tea", "1")
        yield s


# -- one field at a time ------------------------------------------------------------------------------------------

FIELD_CASES = {
    "name": ("name", lambda s, v: s.set_step_name(FP, 0, v, "api"), "tea bag", "water container"),
    "trigger": ("trigger_ns", lambda s, v: s.set_trigger(FP, 0, v, "api"), T0, T0 + 5),
    "first_grasp": ("first_grasp_ns", lambda s, v: s.set_first_grasp(FP, 0, v, "api"), T0 + 10, T0 + 20),
    "target": (
        "target",
        lambda s, v: s.set_target(FP, 0, v.point_base, v.candidate_id, v.object_name, "api"),
        Target((0.5, -0.1, 0.02), 7, "tea_bag_2"),
        Target((0.4, 0.2, 0.05)),
    ),
}


@pytest.mark.parametrize("field", FIELD_CASES)
def test_set_get_clear_and_undo_each_field(store, field):
    attr, setter, first, second = FIELD_CASES[field]
    store.add_step(FP, 0, "api")
    assert store.step(FP, 0) == StepLabels(0) and field in store.step(FP, 0).missing
    assert getattr(setter(store, first), attr) == first
    assert getattr(store.step(FP, 0), attr) == first and field not in store.step(FP, 0).missing
    setter(store, second)
    assert getattr(store.steps(FP)[0], attr) == second
    assert store.clear(FP, 0, field, "api") == StepLabels(0)
    assert store.step(FP, 0).missing == ("name", "trigger", "first_grasp", "target")
    assert store.undo(FP, 0) and getattr(store.step(FP, 0), attr) == second
    assert store.undo(FP, 0) and getattr(store.step(FP, 0), attr) == first
    assert store.undo(FP, 0) and store.step(FP, 0) == StepLabels(0)
    assert store.undo(FP, 0) and store.step(FP, 0) is None  # undid add_step
    assert store.undo(FP, 0) is False and store.undo(FP, 0) is False
    assert store.steps(FP) == []


def test_clear_all_remove_step_and_undo_bring_labels_back(store):
    store.set_step_name(FP, 2, "med 1", "api")
    store.set_trigger(FP, 2, 100, "api")
    store.set_target(FP, 2, [0.1, 0.2, 0.3], 3, None, "api")
    full = store.step(FP, 2)
    assert full.missing == ("first_grasp",)
    assert store.clear(FP, 2, None, "api") == StepLabels(2)
    assert store.undo(FP, 2) and store.step(FP, 2) == full
    assert store.remove_step(FP, 2, "api") and store.step(FP, 2) is None and store.steps(FP) == []
    assert store.remove_step(FP, 2, "api") is False
    assert store.undo(FP, 2) and store.step(FP, 2) == full
    assert store.clear(FP, 5, None, "api") is None and store.step(FP, 5) is None  # clearing nothing creates nothing


def test_undo_walks_back_only_its_own_step(store):
    store.set_trigger(FP, 0, 10, "tab-1")
    store.set_trigger(FP, 1, 20, "tab-2")
    store.set_trigger(FP, 0, 11, "tab-1")
    assert store.undo(FP, 0, "tab-1")
    assert store.step(FP, 0).trigger_ns == 10 and store.step(FP, 1).trigger_ns == 20
    assert store.undo(FP, 1) and store.step(FP, 1) is None and store.step(FP, 0).trigger_ns == 10
    store.set_trigger(FP, 0, 12, "tab-3")  # a change after undos is undone first
    assert store.undo(FP, 0) and store.step(FP, 0).trigger_ns == 10


def test_audit_trail_records_who_when_where_and_old_and_new_values(store, db):
    before = time.time_ns()
    store.set_trigger(FP, 1, 100, "dashboard:tab-3")
    store.set_trigger(FP, 1, 150, "cli")
    store.set_target(FP, 1, (0.1, 0.2, 0.3), None, "cup", "api")
    assert store.undo(FP, 1, "dashboard:tab-3")
    after = time.time_ns()
    rows = store.history(FP, 1)
    assert [(r.actor, r.field, r.old, r.new) for r in rows] == [
        ("dashboard:tab-3", "step", None, True),
        ("dashboard:tab-3", "trigger", None, 100),
        ("cli", "trigger", 100, 150),
        ("api", "target", None, Target((0.1, 0.2, 0.3), None, "cup")),
        ("dashboard:tab-3", "target", Target((0.1, 0.2, 0.3), None, "cup"), None),
    ]
    assert all(r.fingerprint == FP and r.step_index == 1 for r in rows)
    assert all(before <= r.at_ns <= after for r in rows)
    assert [r.at_ns for r in rows] == sorted(r.at_ns for r in rows)
    assert rows[0].change_id == rows[1].change_id < rows[2].change_id < rows[3].change_id < rows[4].change_id
    assert [r.undoes for r in rows] == [None, None, None, None, rows[3].id]
    with sqlite3.connect(db) as raw:  # the JSON as stored, for anyone reading the file directly
        stored = raw.execute(
            "SELECT actor, field, old_json, new_json FROM audit_trail WHERE step_index = 1 AND field = 'target'"
        ).fetchall()
        recording_rows = raw.execute("SELECT field, new_json FROM audit_trail WHERE step_index IS NULL").fetchall()
    assert json.loads(stored[0][3]) == {"point_base": [0.1, 0.2, 0.3], "candidate_id": None, "object_name": "cup"}
    assert stored[1][2] == stored[0][3] and stored[1][3] == "null"
    assert sorted(recording_rows) == [("path", '"/data/trial1"'), ("scenario", '"making_tea"'), ("trial", '"1"')]


# -- validation ---------------------------------------------------------------------------------------------------

INVALID = {
    "negative time": lambda s: s.set_trigger(FP, 0, -1, "api"),
    "float time": lambda s: s.set_first_grasp(FP, 0, 1.5, "api"),
    "bool time": lambda s: s.set_trigger(FP, 0, True, "api"),
    "string time": lambda s: s.set_trigger(FP, 0, "10", "api"),
    "grasp before trigger": lambda s: s.set_first_grasp(FP, 0, 99, "api"),
    "trigger after grasp": lambda s: s.set_trigger(FP, 1, 501, "api"),
    "2-vector": lambda s: s.set_target(FP, 0, [1.0, 2.0], None, None, "api"),
    "nan point": lambda s: s.set_target(FP, 0, [1.0, float("nan"), 0.0], None, None, "api"),
    "inf point": lambda s: s.set_target(FP, 0, [1.0, 2.0, float("inf")], None, None, "api"),
    "text point": lambda s: s.set_target(FP, 0, "xyz", None, None, "api"),
    "float candidate": lambda s: s.set_target(FP, 0, [1, 2, 3], 1.5, None, "api"),
    "empty object name": lambda s: s.set_target(FP, 0, [1, 2, 3], 1, "", "api"),
    "negative index": lambda s: s.set_trigger(FP, -1, 10, "api"),
    "float index": lambda s: s.set_trigger(FP, 1.0, 10, "api"),
    "empty name": lambda s: s.set_step_name(FP, 0, " ", "api"),
    "unknown field": lambda s: s.clear(FP, 0, "trigger_ns", "api"),
    "unknown recording": lambda s: s.set_trigger(OTHER, 0, 10, "api"),
    "empty actor": lambda s: s.set_trigger(FP, 0, 10, ""),
    "bad token": lambda s: s.changed_since(-1),
}


@pytest.mark.parametrize("case", INVALID)
def test_invalid_labels_raise_label_error_and_change_nothing(store, case):
    store.set_trigger(FP, 0, 100, "api")
    store.set_trigger(FP, 1, 400, "api")
    store.set_first_grasp(FP, 1, 500, "api")
    token, steps = store.change_token(), store.steps(FP)
    with pytest.raises(LabelError):
        INVALID[case](store)
    assert store.change_token() == token and store.steps(FP) == steps


def test_numpy_numbers_are_accepted_as_plain_values(store):
    np = pytest.importorskip("numpy")
    step = store.set_target(FP, 0, np.array([0.1, 0.2, 0.3]), np.int64(4), "cup", "api")
    store.set_trigger(FP, 0, np.int64(T0), "api")
    assert step.target == Target((0.1, 0.2, 0.3), 4, "cup")
    assert type(store.step(FP, 0).trigger_ns) is int and type(store.step(FP, 0).target.candidate_id) is int


# -- recordings, schema -------------------------------------------------------------------------------------------


def test_a_moved_recording_keeps_its_labels(tmp_path, db):
    write_small_recording(tmp_path / "a" / "bag", n=3)
    with open_recording(tmp_path / "a" / "bag") as rec:
        fingerprint = rec.fingerprint
    with LabelStore(db) as store:
        assert store.upsert_recording(fingerprint, tmp_path / "a" / "bag")
        store.set_trigger(fingerprint, 0, T0, "api")
        assert not store.upsert_recording(fingerprint, tmp_path / "a" / "bag")  # nothing new
    shutil.copytree(tmp_path / "a" / "bag", tmp_path / "b" / "moved")
    shutil.rmtree(tmp_path / "a")
    moved = content_fingerprint(resolve_mcap_path(tmp_path / "b" / "moved"))
    assert moved == fingerprint
    with LabelStore(db) as store:
        assert store.upsert_recording(moved, tmp_path / "b" / "moved")
        assert store.step(moved, 0).trigger_ns == T0
        assert store.recording(moved).path == str(tmp_path / "b" / "moved")


def test_a_newer_schema_is_refused_and_an_empty_database_is_migrated(db, tmp_path):
    LabelStore(db).close()
    with sqlite3.connect(db) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        raw.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(LabelError, match="newer"):
        LabelStore(db)

    old = tmp_path / "old.sqlite"  # version 0: an SQLite file without our tables
    sqlite3.connect(old).close()
    with LabelStore(old) as store:
        store.upsert_recording(FP, "/x")
        assert store.set_trigger(FP, 0, 1, "api").trigger_ns == 1
    with sqlite3.connect(old) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION

    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(LabelError, match="not a label database"):
        LabelStore(junk)


def test_a_closed_store_and_a_store_inherited_by_a_forked_child_refuse_to_work(store):
    ctx = multiprocessing.get_context("fork")
    child = ctx.Process(target=_use_inherited_store, args=(store,))
    child.start()
    child.join(30)
    assert child.exitcode == 0
    assert store.step(FP, 0) is None  # the parent's connection still works
    store.close()
    with pytest.raises(LabelError, match="closed"):
        store.steps(FP)


def _use_inherited_store(store: LabelStore) -> None:
    try:
        store.set_trigger(FP, 0, 1, "child")
    except LabelError:
        os._exit(0)
    os._exit(1)


# -- change counter -----------------------------------------------------------------------------------------------


def test_the_change_counter_advances_on_every_change_and_not_on_reads(store):
    tokens = [store.change_token()]

    def changed() -> bool:
        tokens.append(store.change_token())
        return tokens[-1] > tokens[-2]

    store.set_trigger(FP, 0, 10, "api")
    assert changed()
    assert store.changed_since(tokens[-2]).fingerprints == (FP,)
    assert store.changed_since(tokens[-1]).fingerprints == () and store.changed_since(tokens[-1]).token == tokens[-1]
    store.steps(FP), store.step(FP, 0), store.history(FP, 0), store.recordings(), store.version(FP), export_data(store)
    assert not changed()
    store.set_trigger(FP, 0, 10, "api")  # the same value is no change
    assert not changed()
    store.set_first_grasp(FP, 0, 20, "api")
    assert changed()
    store.set_target(FP, 0, [1, 2, 3], None, None, "api")
    assert changed()
    store.set_step_name(FP, 0, "x", "api")
    assert changed()
    store.clear(FP, 0, "name", "api")
    assert changed()
    assert store.undo(FP, 0)
    assert changed()
    with pytest.raises(LabelError):
        store.set_first_grasp(FP, 0, 5, "api")
    assert not changed()
    version = store.version(FP)
    store.upsert_recording(OTHER, "/data/other")
    assert changed() and store.version(FP) == version and store.version(OTHER) == tokens[-1]
    assert store.changed_since(tokens[-2]).fingerprints == (OTHER,)
    store.remove_step(FP, 0, "api")
    assert changed() and store.version(FP) == tokens[-1]
    while store.undo(FP, 0):
        assert changed()
    assert not changed()


# -- JSON ---------------------------------------------------------------------------------------------------------


def _fill(store: LabelStore) -> None:
    store.upsert_recording(OTHER, "/data/trial2", "fetching_medicine")
    store.set_step_name(FP, 0, "tea bag", "api")
    store.set_trigger(FP, 0, T0, "api")
    store.set_first_grasp(FP, 0, T0 + 40_140_000_000, "api")
    store.set_target(FP, 0, [0.51, -0.07, 0.025], 3, "tea_bag_2", "api")
    store.set_trigger(FP, 1, T0 + 60_000_000_000, "api")  # name, grasp and target missing
    store.set_target(OTHER, 0, [0.1, 0.2, 0.3], None, None, "api")


def test_json_round_trip_and_import_twice_changes_nothing(store, tmp_path):
    _fill(store)
    out = export_json(store, tmp_path / "labels.json")
    assert json.loads(out.read_text())["format"] == "guider-viz-labels/1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels", "labels.json"]  # no temporary file left
    with LabelStore(tmp_path / "copy.sqlite") as copy:
        assert import_json(copy, out) > 0
        assert copy.recordings() == store.recordings()
        token = copy.change_token()
        assert import_json(copy, out) == 0 and copy.change_token() == token
        assert export_json(copy, tmp_path / "again.json").read_text() == out.read_text()
        assert copy.history(FP, 0)[0].actor == "import:labels.json"
    one = export_data(store, [OTHER])
    assert [r["fingerprint"] for r in one["recordings"]] == [OTHER]
    with pytest.raises(LabelError, match="no labels"):
        export_data(store, ["0" * 32])


def test_import_merges_keeping_stored_labels_and_paths(store, tmp_path):
    store.set_trigger(FP, 0, 100, "api")
    store.set_step_name(FP, 3, "kept", "api")
    doc = {
        "format": "guider-viz-labels/1",
        "recordings": [
            {
                "fingerprint": FP,
                "path": "/elsewhere/trial1",
                "scenario": None,
                "trial": None,
                "steps": [
                    {"index": 0, "name": None, "trigger_ns": None, "first_grasp_ns": 200, "target": None},
                    {"index": 1, "name": "new step"},
                ],
            },
        ],
    }
    (tmp_path / "in.json").write_text(json.dumps(doc))
    import_json(store, tmp_path / "in.json", actor="import:lab")
    rec = store.recording(FP)
    assert rec.path == "/data/trial1" and rec.scenario == "making_tea"
    assert rec.steps == (
        StepLabels(0, trigger_ns=100, first_grasp_ns=200),
        StepLabels(1, "new step"),
        StepLabels(3, "kept"),
    )


VALID_RECORDING = {"fingerprint": OTHER, "path": "/data/trial2", "steps": [{"index": 0, "trigger_ns": 5}]}
BAD_FILES = {
    "not json": ("{not json", "not a JSON file"),
    "wrong format": (json.dumps({"format": "guider-viz-labels/9", "recordings": []}), "format"),
    "not an object": (json.dumps([1, 2]), "expected an object"),
    "unknown key": (
        json.dumps(
            {
                "format": "guider-viz-labels/1",
                "recordings": [{**VALID_RECORDING, "steps": [{"index": 0, "trigger": 5}]}],
            }
        ),
        "unknown keys trigger",
    ),
    "bad value after a good recording": (
        json.dumps(
            {
                "format": "guider-viz-labels/1",
                "recordings": [
                    VALID_RECORDING,
                    {"fingerprint": FP, "path": "/p", "steps": [{"index": 0, "trigger_ns": -5}]},
                ],
            }
        ),
        "step 1: trigger time",
    ),
    "grasp before stored trigger": (
        json.dumps(
            {
                "format": "guider-viz-labels/1",
                "recordings": [
                    VALID_RECORDING,
                    {"fingerprint": FP, "path": "/p", "steps": [{"index": 0, "first_grasp_ns": 50}]},
                ],
            }
        ),
        "before the trigger",
    ),
    "step twice": (
        json.dumps(
            {
                "format": "guider-viz-labels/1",
                "recordings": [{**VALID_RECORDING, "steps": [{"index": 0}, {"index": 0}]}],
            }
        ),
        "repeat",
    ),
    "target without point": (
        json.dumps(
            {
                "format": "guider-viz-labels/1",
                "recordings": [{**VALID_RECORDING, "steps": [{"index": 0, "target": {"object_name": "cup"}}]}],
            }
        ),
        "point_base",
    ),
}


@pytest.mark.parametrize("case", BAD_FILES)
def test_an_invalid_labels_file_changes_nothing_and_names_file_and_problem(store, tmp_path, case):
    text, problem = BAD_FILES[case]
    store.set_trigger(FP, 0, 100, "api")
    path = tmp_path / "bad.json"
    path.write_text(text)
    token, before = store.change_token(), store.recordings()
    with pytest.raises(LabelError) as err:
        import_json(store, path)
    assert str(path) in str(err.value) and problem in str(err.value)
    assert store.change_token() == token and store.recordings() == before


# -- ground truth -------------------------------------------------------------------------------------------------


def _truth() -> GroundTruth:
    objects = tuple(
        GroundTruthObject(
            i,
            f"obj_{i}",
            tuple(tuple(float(r == c) for c in range(4)) for r in range(4)),
            (0.05, 0.05, 0.1),
            (0.5, 0.1 * i, 0.05),
            (0.5, 0.1 * i, 0.1),
        )
        for i in (1, 2)
    )
    steps = (
        GroundTruthStep(0, "tea bag", T0 + 100, T0 + 200, T0 + 300, 2, "obj_2"),
        GroundTruthStep(1, "water container", T0 + 400, T0 + 500, T0 + 600, 1, "obj_1"),
    )
    identity = tuple(tuple(float(r == c) for c in range(4)) for r in range(4))
    return GroundTruth("making_tea", 3, 7, "hash", steps, objects, SMALL, identity)


def test_ground_truth_import_writes_every_label(tmp_path, db):
    write_small_recording(tmp_path / "bag", n=3)
    fingerprint = content_fingerprint(resolve_mcap_path(tmp_path / "bag"))
    with LabelStore(db) as store:
        assert import_ground_truth(store, tmp_path / "bag", _truth()) > 0
        rec = store.recording(fingerprint)
        assert (rec.path, rec.scenario, rec.trial) == (str(tmp_path / "bag"), "making_tea", "3")
        assert rec.steps == (
            StepLabels(0, "tea bag", T0 + 100, T0 + 200, Target((0.5, 0.2, 0.1), None, "obj_2")),
            StepLabels(1, "water container", T0 + 400, T0 + 500, Target((0.5, 0.1, 0.1), None, "obj_1")),
        )
        assert {e.actor for e in store.history(fingerprint, 1)} == {"import:ground-truth"}
        token = store.change_token()
        assert import_ground_truth(store, tmp_path / "bag", _truth()) == 0 and store.change_token() == token


# -- the `labels` commands ----------------------------------------------------------------------------------------


def _labels(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="guider-viz")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["labels", *argv])
    return args.func(args)


def test_labels_commands_import_show_export_and_import(tmp_path, capsys):
    bags = tmp_path / "bags"
    write_small_recording(bags / "with_truth", n=3)
    write_small_recording(bags / "without", n=2)
    _truth().save(bags / "with_truth")
    assert _labels(["import-ground-truth", str(bags)]) == 0
    out = capsys.readouterr().out
    assert "without: no ground truth, skipped" in out and "ground truth of 1 recordings" in out
    db = bags / "labels.sqlite"
    fingerprint = content_fingerprint(resolve_mcap_path(bags / "with_truth"))
    with LabelStore(db) as store:
        store.clear(fingerprint, 1, "target", "cli")
        store.add_step(fingerprint, 2, "cli")

    assert _labels(["show", str(bags / "with_truth")]) == 0
    table = capsys.readouterr().out.splitlines()
    assert "trial: 3" in table[3]
    assert table[4].split() == ["step", "name", "trigger", "first", "grasp", "target", "missing"]
    assert table[5].split()[:3] == ["1", "tea", "bag"] and table[5].split()[-1] == "-"  # steps numbered from 1
    assert "0.000 s" in table[5] and "obj_2 (0.500, 0.200, 0.100)" in table[5]
    assert table[6].rstrip().endswith("target") and table[7].split() == [
        "3",
        "-",
        "-",
        "-",
        "-",
        "name,",
        "trigger,",
        "first_grasp,",
        "target",
    ]

    out_file = tmp_path / "export.json"
    assert _labels(["export", str(bags / "with_truth"), "--out", str(out_file)]) == 0
    assert [r["fingerprint"] for r in json.loads(out_file.read_text())["recordings"]] == [fingerprint]
    assert _labels(["import", str(out_file), "--db", str(tmp_path / "other.sqlite")]) == 0
    with LabelStore(db) as a, LabelStore(tmp_path / "other.sqlite") as b:
        assert a.recordings() == b.recordings()

    with pytest.raises(LabelError, match="no label database"):
        _labels(["show", str(bags / "with_truth"), "--db", str(tmp_path / "missing.sqlite")])
    with pytest.raises(LabelError, match="pass --db"):
        _labels(["export", "--out", str(out_file)])
    with pytest.raises(LabelError, match="has ground truth"):
        _labels(["import-ground-truth", str(bags / "without")])
    with pytest.raises(GuiderVizError, match="no such file"):
        _labels(["import-ground-truth", str(tmp_path / "nowhere")])


def test_default_db_path_is_in_the_folder_of_the_recordings(tmp_path):
    write_small_recording(tmp_path / "bags" / "bag", n=1)
    (tmp_path / "loose").mkdir()
    shutil.copy(resolve_mcap_path(tmp_path / "bags" / "bag"), tmp_path / "loose" / "x.mcap")
    expected = tmp_path / "bags" / "labels.sqlite"
    assert default_db_path([tmp_path / "bags" / "bag"]) == expected
    assert default_db_path([resolve_mcap_path(tmp_path / "bags" / "bag")]) == expected
    assert default_db_path([tmp_path / "bags"]) == expected
    assert default_db_path([tmp_path / "loose" / "x.mcap"]) == tmp_path / "loose" / "labels.sqlite"
    with pytest.raises(LabelError, match="different folders"):
        default_db_path([tmp_path / "bags" / "bag", tmp_path / "loose" / "x.mcap"])
    with pytest.raises(LabelError, match="pass --db"):
        default_db_path([])


def test_a_recording_opened_through_symbolic_links_finds_the_labels_beside_it(tmp_path):
    write_small_recording(tmp_path / "real" / "bag", n=1)
    (tmp_path / "linked").symlink_to(tmp_path / "real")
    assert default_db_path([tmp_path / "linked" / "bag"]) == tmp_path / "linked" / "labels.sqlite"
    (tmp_path / "mine" / "bag").mkdir(parents=True)  # a rosbag2 folder of links to someone else's files
    for f in (tmp_path / "real" / "bag").iterdir():
        (tmp_path / "mine" / "bag" / f.name).symlink_to(f)
    mcap = resolve_mcap_path(tmp_path / "mine" / "bag")
    assert (
        default_db_path([mcap]) == default_db_path([tmp_path / "mine" / "bag"]) == tmp_path / "mine" / "labels.sqlite"
    )


# -- concurrent writers -------------------------------------------------------------------------------------------


def _label_many(db: Path, index: int, shared: LabelStore | None = None, barrier=None) -> None:
    """Label one step WRITES times, first grasp then trigger (2 * WRITES changes)."""
    store = shared or LabelStore(db)
    if barrier is not None:
        barrier.wait(30)
    for k in range(WRITES):
        store.set_first_grasp(FP, index, 1000 * k + 500, f"writer-{index}")
        store.set_trigger(FP, index, 1000 * k, f"writer-{index}")
    if shared is None:
        store.close()


def _check_nothing_lost(store: LabelStore, indexes: range) -> None:
    for i in indexes:
        assert store.step(FP, i) == StepLabels(
            i, trigger_ns=1000 * (WRITES - 1), first_grasp_ns=1000 * (WRITES - 1) + 500
        )
        history = store.history(FP, i)
        assert len(history) == 1 + 2 * WRITES  # the step's creation and every write
        assert {e.actor for e in history} == {f"writer-{i}"}
        assert [e.new for e in history if e.field == "trigger"] == [1000 * k for k in range(WRITES)]


@pytest.mark.parametrize("one_store", [True, False], ids=["shared-store", "store-per-thread"])
def test_two_threads_labelling_different_steps_lose_nothing(store, db, one_store):
    barrier = threading.Barrier(2)
    errors: list[BaseException] = []

    def run(index: int) -> None:
        try:
            _label_many(db, index, store if one_store else None, barrier)
        except BaseException as exc:  # reported below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors
    _check_nothing_lost(store, range(2))
    assert store.change_token() == 1 + 4 * WRITES  # the recording, then one change per write


def test_two_processes_labelling_different_steps_lose_nothing(store, db):
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(2)
    workers = [ctx.Process(target=_label_many, args=(db, i, None, barrier)) for i in (0, 1)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(120)
    assert [w.exitcode for w in workers] == [0, 0]
    _check_nothing_lost(store, range(2))
    with sqlite3.connect(db) as raw:
        assert raw.execute("SELECT COUNT(*) FROM audit WHERE step_index IS NOT NULL").fetchone()[0] == 2 * (
            1 + 2 * WRITES
        )


def _die_inside_a_write(db: Path) -> None:
    """Set a trigger, but exit the process right after the step row is updated, inside the open transaction."""
    store = LabelStore(db)
    store_module._dump = lambda value: os._exit(3)  # the audit row is written after the UPDATE of the step
    store.set_trigger(FP, 0, 999, "doomed")
    os._exit(0)


def test_a_process_killed_inside_a_transaction_leaves_the_previous_labels(store, db):
    store.set_trigger(FP, 0, 100, "api")
    history = store.history(FP, 0)
    child = multiprocessing.get_context("spawn").Process(target=_die_inside_a_write, args=(db,))
    child.start()
    child.join(60)
    assert child.exitcode == 3
    assert store.step(FP, 0).trigger_ns == 100 and store.history(FP, 0) == history
    with LabelStore(db) as fresh:
        assert fresh.step(FP, 0).trigger_ns == 100
        start = time.monotonic()
        assert fresh.set_trigger(FP, 0, 200, "api").trigger_ns == 200  # the dead writer's lock is gone
        assert time.monotonic() - start < 5
    with sqlite3.connect(db) as raw:
        assert raw.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def _write_forever(db: Path) -> None:
    store = LabelStore(db)
    k = 0
    while True:
        k += 1
        store.set_target(FP, 0, [k / 1e6, 0.0, 0.0], k, f"object {k}", "looper")  # inside the workspace


def test_a_writer_killed_at_any_moment_leaves_labels_and_audit_consistent(store, db):
    child = multiprocessing.get_context("spawn").Process(target=_write_forever, args=(db,))
    child.start()
    deadline = time.monotonic() + 60
    while store.version(FP) < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(child.pid, signal.SIGKILL)
    child.join(30)
    assert child.exitcode == -signal.SIGKILL
    with LabelStore(db) as fresh:
        target = fresh.step(FP, 0).target
        last = [e for e in fresh.history(FP, 0) if e.field == "target"][-1]
        assert last.new == target and target.candidate_id == round(target.point_base[0] * 1e6) >= 49
        assert len(fresh.history(FP, 0)) == 1 + target.candidate_id
    with sqlite3.connect(db) as raw:
        assert raw.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
