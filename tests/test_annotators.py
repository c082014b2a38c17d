"""Several annotators in the label store: migration of a schema-2 store (every label kept as "default", in one
transaction), labels, validation, undo and step lists per annotator, agreement (Cohen's and Fleiss' kappa, time
differences) and the adjudication rule, the JSON round trip and the `labels` commands with --annotator."""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
from pathlib import Path

import pytest

from guider_viz.annotations import LabelStore, StepLabels, Target, export_data
from guider_viz.annotations.agreement import (
    AGREED,
    FLAGGED,
    REVIEWED,
    SINGLE,
    adjudicated_labels,
    agreement,
    cohen_kappa,
    fleiss_kappa,
    step_agreement,
)
from guider_viz.annotations.cli import register
from guider_viz.annotations.io import export_json, import_json
from guider_viz.annotations.store import DEFAULT_ANNOTATOR, SCHEMA_VERSION
from guider_viz.errors import LabelError

FIXTURES = Path(__file__).parent / "fixtures"
S = 1_000_000_000
FP = "f" * 16


@pytest.fixture
def old_store(tmp_path: Path) -> Path:
    """A copy of a store written by the schema-2 code (see tests/fixtures/labels_v2.json for what it holds)."""
    db = tmp_path / "labels.sqlite"
    shutil.copy(FIXTURES / "labels_v2.sqlite", db)
    return db


def test_migration_keeps_every_label_step_count_and_history_as_the_default_annotators(old_store):
    expected = json.loads((FIXTURES / "labels_v2.json").read_text())
    with sqlite3.connect(old_store) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == 2
        rows = raw.execute("SELECT COUNT(*) FROM steps").fetchone()[0]
    with LabelStore(old_store) as store:
        assert export_data(store) == expected["labels"]
        assert {r.fingerprint: r.step_count for r in store.recordings()} == expected["step_counts"]
        assert {
            f"{r.fingerprint}/{s.index}": len(store.history(r.fingerprint, s.index))
            for r in store.recordings()
            for s in r.steps
        } == expected["history"]
        assert store.change_token() == expected["change_token"]
        assert store.annotators() == [DEFAULT_ANNOTATOR]
        # undo still walks the migrated history: recording a's steps were added and deleted after its last
        # label change (undo stops there), recording b's step 2 was imported (undo takes it back out)
        a, b = "a" * 16, "b" * 16
        assert all(e.annotator == DEFAULT_ANNOTATOR for e in store.history(a, 1))
        assert not store.undo(a, 1)
        assert store.undo(b, 1) and store.step(b, 1) is None and store.step(b, 0).name == "block"
    with sqlite3.connect(old_store) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3
        assert raw.execute("SELECT COUNT(*) FROM steps WHERE annotator = 'default'").fetchone()[0] == rows - 1  # undone
        columns = [r[1] for r in raw.execute("PRAGMA table_info(recordings)")]
        assert "step_count" not in columns


def test_a_migration_that_fails_leaves_the_old_store_as_it_was(old_store):
    with sqlite3.connect(old_store) as raw:  # something in the way of the migration's new table
        raw.execute("CREATE TABLE step_counts (x)")
        before = raw.execute("SELECT * FROM steps ORDER BY fingerprint, step_index").fetchall()
    with pytest.raises(LabelError, match=r"labels\.sqlite: .*step_counts already exists"):
        LabelStore(old_store)
    with sqlite3.connect(old_store) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == 2
        assert raw.execute("SELECT * FROM steps ORDER BY fingerprint, step_index").fetchall() == before
        assert "annotator" not in [r[1] for r in raw.execute("PRAGMA table_info(steps)")]


@pytest.fixture
def store(tmp_path: Path):
    with LabelStore(tmp_path / "labels.sqlite") as s:
        s.upsert_recording(FP, "/data/t", "tea", "1", start_ns=0, end_ns=100 * S)
        yield s


def test_each_annotator_has_their_own_labels_validation_undo_and_steps(store):
    store.set_trigger(FP, 0, 10 * S, "api")
    store.set_trigger(FP, 1, 30 * S, "api")
    store.set_trigger(FP, 0, 12 * S, "api", annotator="ann")
    # ann's step 1 may lie where the default annotator's step 2 is: validation is per annotator ...
    store.set_first_grasp(FP, 0, 31 * S, "api", annotator="ann")
    # ... and still applies within one annotator's steps
    with pytest.raises(LabelError, match="not after"):
        store.set_trigger(FP, 1, 20 * S, "api", annotator="ann")
    with pytest.raises(LabelError, match="outside the recording"):
        store.set_trigger(FP, 1, 101 * S, "api", annotator="ann")
    with pytest.raises(LabelError, match="outside the workspace"):
        store.set_target(FP, 0, (9.0, 0.0, 0.0), None, None, "api", annotator="ann")
    assert [s.trigger_ns for s in store.steps(FP)] == [10 * S, 30 * S]
    assert store.step(FP, 0, annotator="ann") == StepLabels(0, None, 12 * S, 31 * S)
    assert store.annotators() == ["ann", DEFAULT_ANNOTATOR]
    assert list(store.annotations(FP)) == ["ann", DEFAULT_ANNOTATOR]
    # undo reverts the annotator's own latest change only
    assert store.undo(FP, 0, annotator="ann")
    assert store.step(FP, 0, annotator="ann").first_grasp_ns is None
    assert store.step(FP, 0).trigger_ns == 10 * S
    # adding a step renumbers only that annotator's steps and sets only their step count
    store.insert_step(FP, 5 * S, "api", "first", annotator="ann")
    assert [s.index for s in store.steps(FP, annotator="ann")] == [0, 1]
    assert store.recording(FP, annotator="ann").step_count == 2
    assert store.recording(FP).step_count is None and [s.index for s in store.steps(FP)] == [0, 1]
    assert [e.annotator for e in store.history(FP, 1, annotator="ann")] == ["ann"] * len(
        store.history(FP, 1, annotator="ann")
    )
    for bad in ("", " ann", "a\nb", "x" * 65, 7):
        with pytest.raises(LabelError, match="annotator must be"):
            store.set_trigger(FP, 0, S, "api", annotator=bad)


def _put(store: LabelStore, index: int, values: dict, annotator: str) -> None:
    store.add_step(FP, index, "api", annotator=annotator)
    store.set_step(FP, index, values, "api", annotator=annotator)


def test_json_export_and_import_keep_the_annotator(store, tmp_path):
    _put(store, 0, {"trigger": 10 * S, "target": Target((0.4, 0.1, 0.0), None, "cup")}, "bo")
    out = export_json(store, tmp_path / "bo.json", annotator="bo")
    document = json.loads(out.read_text())
    assert document["recordings"][0]["annotator"] == "bo"
    assert "annotator" not in export_data(store)["recordings"][0]  # the default's entries stay readable by old code
    with LabelStore(tmp_path / "other.sqlite") as other:
        import_json(other, out)
        assert other.step(FP, 0, annotator="bo").target.object_name == "cup"
        assert other.step(FP, 0) is None
        import_json(other, out, annotator="cy")  # the file's labels as someone else's
        assert other.step(FP, 0, annotator="cy").trigger_ns == 10 * S


def test_cohen_and_fleiss_kappa_on_hand_computed_cases():
    # p_o = 3/4; rater 1: a a b b, rater 2: a b b b; p_e = (2*1 + 2*3) / 16 = 1/2; kappa = 1/2
    assert cohen_kappa([("a", "a"), ("a", "b"), ("b", "b"), ("b", "b")]) == pytest.approx(0.5)
    assert cohen_kappa([("a", "b"), ("b", "a")]) == pytest.approx(-1.0)
    assert cohen_kappa([("a", "a"), ("a", "a")]) is None  # chance agreement 1: undefined
    # P_i = 1, 1/3, 1; P = 7/9; p_a = 5/9, p_b = 4/9; P_e = 41/81; kappa = (63 - 41) / 40
    assert fleiss_kappa([("a", "a", "a"), ("a", "a", "b"), ("b", "b", "b")]) == pytest.approx(22 / 40)
    with pytest.raises(ValueError):
        fleiss_kappa([("a", "b"), ("a",)])


CUP, TEA = Target((0.4, 0.1, 0.0), None, "cup"), Target((0.6, -0.1, 0.0), None, "tea")


def test_adjudication_reviewer_then_agreement_else_flagged():
    a = StepLabels(0, "s", 10 * S, 20 * S, CUP)
    close = StepLabels(0, "s", 10 * S + 300_000_000, 20 * S + 100_000_000, Target((0.41, 0.1, 0.0), 3, "cup"))
    agreed = step_agreement(0, {"a": a, "b": close})
    assert agreed.status == AGREED and agreed.same_target
    assert agreed.adjudicated.trigger_ns == 10 * S + 150_000_000  # the mean of the two
    assert agreed.trigger_diff_s == pytest.approx(0.3)
    other = StepLabels(0, "s", 10 * S, 20 * S, TEA)
    flagged = step_agreement(0, {"a": a, "b": other})
    assert flagged.status == FLAGGED and flagged.adjudicated is None and flagged.same_target is False
    late = StepLabels(0, "s", 10 * S, 21 * S, CUP)
    assert step_agreement(0, {"a": a, "b": late}).status == FLAGGED  # first grasps 1 s apart
    reviewed = step_agreement(0, {"a": a, "b": other}, reviewer="b")
    assert reviewed.status == REVIEWED and reviewed.adjudicated == other
    assert step_agreement(0, {"a": a}).status == SINGLE
    # a target set by one annotator only is not agreement
    assert step_agreement(0, {"a": a, "b": StepLabels(0, "s", 10 * S, 20 * S)}).status == FLAGGED


def test_agreement_over_recordings_and_adjudicated_labels_from_the_store(store):
    for i, (t, target) in enumerate(((10, CUP), (30, TEA), (50, CUP))):
        _put(store, i, {"trigger": t * S, "first_grasp": (t + 5) * S, "target": target}, "ann")
    for i, (t, target) in enumerate(((10.2, CUP), (31, CUP), (50, CUP))):
        _put(store, i, {"trigger": round(t * S), "first_grasp": (int(t) + 5) * S, "target": target}, "bob")
    result = agreement({FP: store.annotations(FP)})
    assert result.annotators == ("ann", "bob") and result.kappa_kind == "Cohen"
    assert result.target_steps == 3 and result.target_agreement == pytest.approx(2 / 3)
    # ann: cup tea cup, bob: cup cup cup; p_o = 2/3, p_e = (2*3 + 1*0) / 9 = 2/3: kappa 0
    assert result.kappa == pytest.approx(0.0)
    assert result.trigger.mean_s == pytest.approx((0.2 + 1.0 + 0.0) / 3) and result.trigger.max_s == pytest.approx(1.0)
    assert [s.status for _, s in result.steps] == [AGREED, FLAGGED, AGREED] and result.flagged == 1
    labels = adjudicated_labels(store, FP)
    assert [s.index for s in labels.steps] == [0, 2]
    assert [s.index for s in adjudicated_labels(store, FP, reviewer="bob").steps] == [0, 1, 2]
    _put(store, 0, {"trigger": 10 * S, "target": TEA}, "cy")
    three = agreement({FP: store.annotations(FP)})
    assert three.kappa_kind == "Fleiss" and three.target_steps == 1


def _labels(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["labels", *argv])
    return args.func(args)


def test_labels_commands_take_an_annotator_and_report_agreement(tmp_path, capsys):
    from conftest import write_small_recording

    folder = tmp_path / "bags"
    bag = folder / "small_bag"
    write_small_recording(bag)
    db = folder / "labels.sqlite"
    assert _labels(["set", str(bag), "1", "--trigger", "0.1", "--first-grasp", "0.25", "--annotator", "ann"]) == 0
    assert _labels(["set", str(bag), "1", "--trigger", "0.2", "--first-grasp", "0.28", "--annotator", "bob"]) == 0
    capsys.readouterr()
    assert _labels(["show", str(bag), "--annotator", "bob"]) == 0
    assert "0.280 s" in capsys.readouterr().out
    assert _labels(["agreement", str(bag), "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "annotators: ann, bob" in out
    assert "small_bag step 1: agreed" in out  # 0.1 s and 0.03 s apart: within the 0.5 s of agreement
    assert "trigger: absolute difference over 1 steps: mean 0.100 s, max 0.100 s" in out
    assert "first grasp: absolute difference over 1 steps: mean 0.030 s, max 0.030 s" in out
    with pytest.raises(SystemExit):
        _labels(["show", str(bag), "--annotator", ""])
