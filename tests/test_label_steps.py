"""The label store keeps a recording's steps valid for every entry point: times inside the recording, steps in
time order without overlap, targets in the workspace, errors in seconds since the start and step numbers from 1;
steps added and deleted explicitly (never by writing one past the last); a step's write is one transaction, so
8 concurrent writers (threads or processes on one SQLite file) only ever leave a state one of them wrote."""

from __future__ import annotations

import multiprocessing
import threading
from pathlib import Path

import pytest

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels, Target
from guider_viz.cli import main
from guider_viz.errors import LabelError
from guider_viz.recording import open_recording

from conftest import write_small_recording

FP = "0123456789abcdef0123456789abcdef"
START = 1_700_000_000_000_000_000
END = START + 60 * 10**9
S = 10**9  # one second in ns
WRITERS = 8
ROUNDS = 25


def _seconds(t: float) -> int:
    return START + int(t * S)


@pytest.fixture
def store(tmp_path: Path):
    """A recording of 60 s whose three steps (triggers at 10, 20, 30 s; grasps at 15, 25 s) the store holds."""
    with LabelStore(tmp_path / "labels.sqlite") as s:
        steps = (
            StepLabels(0, "a", _seconds(10), _seconds(15)),
            StepLabels(1, "b", _seconds(20), _seconds(25)),
            StepLabels(2, "c", _seconds(30)),
        )
        assert s.adopt(RecordingLabels(FP, "/data/trial", "tea", "1", steps, START, END), "dashboard:1")
        yield s


def test_adopt_stores_the_shown_steps_once_and_fixes_the_count(store):
    rec = store.recording(FP)
    assert (rec.start_ns, rec.end_ns, rec.step_count, len(rec.steps)) == (START, END, 3, 3)
    assert not store.adopt(RecordingLabels(FP, "/data/trial", steps=(StepLabels(0),), start_ns=START, end_ns=END), "x")
    assert store.recording(FP).steps == rec.steps


@pytest.mark.parametrize(
    "write, message",
    [
        (
            lambda s: s.set_trigger(FP, 0, START - S, "api"),
            "step 1: trigger at -1.000 s is outside the recording (0 to 60.000 s)",
        ),
        (
            lambda s: s.set_first_grasp(FP, 2, END + S, "api"),
            "step 3: first grasp at 61.000 s is outside the recording",
        ),
        (lambda s: s.set_trigger(FP, 0, _seconds(21), "api"), "before the trigger at 21.000 s"),  # after its own grasp
        (
            lambda s: s.set_first_grasp(FP, 0, _seconds(22), "api"),
            "step 2's trigger at 20.000 s is not after step 1's first grasp at 22.000 s",
        ),
        (
            lambda s: s.set_trigger(FP, 2, _seconds(24), "api"),
            "step 3's trigger at 24.000 s is not after step 2's first grasp",
        ),
        (lambda s: s.set_target(FP, 0, (1000.0, 0.0, 0.0), None, None, "api"), "outside the workspace"),
        (lambda s: s.set_trigger(FP, 3, _seconds(40), "api"), "step 4 does not exist (the recording has 3 steps"),
        (lambda s: s.set_step(FP, 3, {"name": "new"}, "api"), "step 4 does not exist"),
        (
            lambda s: s.insert_step(FP, _seconds(12), "api"),
            "step 2's trigger at 12.000 s is not after step 1's first grasp at 15.000 s",
        ),
        (lambda s: s.insert_step(FP, END + 1, "api"), "outside the recording"),
    ],
)
def test_an_invalid_write_is_refused_in_seconds_and_changes_nothing(store, write, message):
    before, token = store.recording(FP), store.change_token()
    with pytest.raises(LabelError) as err:
        write(store)
    assert message in str(err.value)
    assert store.recording(FP) == before and store.change_token() == token


def test_a_step_added_at_a_time_is_numbered_by_time_and_deleted_steps_close_the_gap(store):
    new = store.insert_step(FP, _seconds(17), "cli", name="inserted")
    assert new == StepLabels(1, "inserted", _seconds(17))
    assert [s.name for s in store.steps(FP)] == ["a", "inserted", "b", "c"] and store.recording(FP).step_count == 4
    assert [e.new for e in store.history(FP, 2) if e.field == "name"] == ["b"]  # step "b" kept its history
    assert store.insert_step(FP, _seconds(50), "cli").index == 4
    assert store.remove_step(FP, 1, "cli")
    assert [s.name for s in store.steps(FP)] == ["a", "b", "c", None] and store.recording(FP).step_count == 4
    assert store.remove_step(FP, 3, "cli") and store.recording(FP).step_count == 3
    assert store.remove_step(FP, 3, "cli") is False
    # Undo never crosses an added or deleted step (it would apply one step's history to another).
    assert store.undo(FP, 1) is False
    store.set_trigger(FP, 1, _seconds(19), "api")
    assert store.undo(FP, 1) and store.step(FP, 1).trigger_ns == _seconds(20)


def test_set_step_writes_the_fields_sent_or_replaces_all_in_one_change(store):
    target = Target((0.5, 0.1, 0.02), 4, "cup")
    token = store.change_token()
    assert store.set_step(FP, 1, {"first_grasp": _seconds(26), "target": target}, "api") == StepLabels(
        1, "b", _seconds(20), _seconds(26), target
    )
    assert store.change_token() == token + 1  # one change for both fields
    assert store.set_step(FP, 1, {"trigger": _seconds(21)}, "api", replace_all=True) == StepLabels(
        1, trigger_ns=_seconds(21)
    )
    assert store.undo(FP, 1) and store.step(FP, 1) == StepLabels(1, "b", _seconds(20), _seconds(26), target)
    with pytest.raises(LabelError, match="unknown label fields trigger_ns"):
        store.set_step(FP, 1, {"trigger_ns": 1}, "api")


# -- 8 concurrent writers: every read is a state some writer wrote ------------------------------------------------


def _state(writer: int, round_: int) -> dict:
    """What writer ``writer`` PUTs in round ``round_``: every field depends on both, so a mixed state is visible."""
    k = writer * 1000 + round_
    return {
        "name": f"w{k}",
        "trigger": _seconds(20 + k / 1e5),
        "first_grasp": _seconds(25 + k / 1e5),
        "target": Target((0.1 + k / 1e6, 0.0, 0.0), k, f"object {k}"),
    }


def _as_step(values: dict) -> StepLabels:
    return StepLabels(1, values["name"], values["trigger"], values["first_grasp"], values["target"])


def _write_rounds(db: Path, writer: int, reads: list | None = None) -> list[StepLabels]:
    seen = []
    with LabelStore(db) as s:
        for r in range(ROUNDS):
            s.set_step(FP, 1, _state(writer, r), f"writer {writer}", replace_all=True)
            seen.append(s.step(FP, 1))
    if reads is not None:
        reads.extend(seen)
    return seen


def _check(reads: list[StepLabels], final: StepLabels) -> None:
    written = {_as_step(_state(w, r)) for w in range(WRITERS) for r in range(ROUNDS)}
    torn = [s for s in reads + [final] if s not in written]
    assert not torn, f"{len(torn)} reads mix fields of different writes, e.g. {torn[0]}"
    assert len(reads) == WRITERS * ROUNDS


def test_eight_threads_putting_one_step_leave_only_states_they_wrote(store):
    reads: list[StepLabels] = []
    threads = [threading.Thread(target=_write_rounds, args=(store.path, w, reads)) for w in range(WRITERS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    _check(reads, store.step(FP, 1))


def test_eight_processes_putting_one_step_leave_only_states_they_wrote(store):
    with multiprocessing.get_context("spawn").Pool(WRITERS) as pool:
        results = pool.starmap(_write_rounds, [(store.path, w) for w in range(WRITERS)])
    _check([s for seen in results for s in seen], store.step(FP, 1))


# -- the same from the command line (steps numbered from 1, times in seconds since the start) ------------------------


def test_labels_commands_add_move_and_delete_steps_with_the_stores_validation(tmp_path, capsys):
    bag = tmp_path / "bags" / "bag"
    write_small_recording(bag, n=10)  # 0.9 s; one trigger press at 0.3 s
    with open_recording(bag) as rec:
        fingerprint, start = rec.fingerprint, rec.start_ns
    assert main(["labels", "add-step", str(bag), "--at", "0.6", "--name", "late"]) == 0
    assert "step 2 added, triggered at 0.600 s" in capsys.readouterr().out
    assert main(["labels", "set", str(bag), "2", "--first-grasp", "0.8"]) == 0
    with LabelStore(tmp_path / "bags" / "labels.sqlite") as store:
        assert [(s.index, s.trigger_ns, s.first_grasp_ns) for s in store.steps(fingerprint)] == [
            (0, start + 300_000_000, None),
            (1, start + 600_000_000, start + 800_000_000),
        ]
    for argv, problem in (
        [
            ["set", str(bag), "1", "--first-grasp", "0.7"],
            "step 2's trigger at 0.600 s is not after step 1's first grasp at 0.700 s",
        ],
        [["add-step", str(bag), "--at", "5"], "outside the recording (0 to 0.900 s)"],
        [["set", str(bag), "3", "--name", "x"], "step 3 does not exist"],
        [["delete-step", str(bag), "3"], "step 3 does not exist"],
    ):
        assert main(["labels", *argv]) != 0
        assert problem in capsys.readouterr().err
    assert main(["labels", "delete-step", str(bag), "1"]) == 0
    out = capsys.readouterr().out
    assert "step 1 deleted" in out and out.splitlines()[-1].split()[:2] == ["1", "late"]
