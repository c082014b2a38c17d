"""The label store: ground-truth labels of recordings in one SQLite file, with an audit trail.

Labels belong to a recording's content fingerprint (so a moved file keeps
them) and to its steps: the trigger time t0, the first grasp attempt t_g
(integer nanoseconds on the recording's clock), the true target (a point in
the robot base frame, the perception candidate it was picked on and an object
name) and the step's name. A recording also keeps its span (first and last
instant) and, once its whole list of steps is stored (after the first edit in
the dashboard or the web app, see :meth:`LabelStore.adopt`), its step count.
Every write is validated here, so each entry point gives the same errors:
times inside the recording, a step's first grasp not before its trigger, steps
in time order without overlapping, targets inside the workspace. Messages give
times in seconds since the recording's start and name steps by number from 1
(the step of index 0 is "step 1"). The file is in WAL mode and every change is one
``BEGIN IMMEDIATE`` transaction, so the dashboard, the web app and the CLI can
write at the same time from several threads and processes, and a crash never
leaves half a change behind. Every changed field gets an audit row (who, when,
old and new value as JSON); :meth:`LabelStore.undo` walks a step's changes
back through those rows.

Each step's labels belong to an annotator (a name; :data:`DEFAULT_ANNOTATOR`
when none is given, and the owner of every label of a store older than schema
3). Every annotator has their own list of steps of a recording, validated on
its own (order, times, targets), their own step count, audit rows and undo;
the recording itself (path, scenario, trial, span) is shared. Readers and
writers take ``annotator=`` and default to :data:`DEFAULT_ANNOTATOR`;
:mod:`guider_viz.annotations.agreement` compares annotators and adjudicates.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from numbers import Integral, Real
from pathlib import Path
from typing import Any, Literal, cast

from guider_viz.errors import LabelError

#: The label fields of a step, as ``clear`` and the audit trail name them.
LabelField = Literal["name", "trigger", "first_grasp", "target"]
FIELDS: tuple[LabelField, ...] = ("name", "trigger", "first_grasp", "target")
_ATTRIBUTES = {"name": "name", "trigger": "trigger_ns", "first_grasp": "first_grasp_ns", "target": "target"}
#: Fields of a recording itself (audit rows with no step).
RECORDING_FIELDS = ("path", "scenario", "trial")
_STEP = "step"  # audit field of a step's existence: true when created, null when removed
_STEP_COUNT = "step_count"  # audit field of a recording's number of steps: a step added or deleted (undo stops there)
#: Targets farther than this from the robot base's origin are refused: the arms reach about 1 m, so a point
#: beyond is a mistake (millimetres for metres, a typo), not a target.
WORKSPACE_RADIUS_M = 5.0
#: The annotator of labels written without a name, and of every label a store held before annotators existed.
DEFAULT_ANNOTATOR = "default"
_ANNOTATOR_MAX = 64

# _MIGRATIONS[v] brings a database from schema version v to v + 1; version 2 is one more tuple.
_MIGRATIONS: tuple[tuple[str, ...], ...] = (
    (
        """CREATE TABLE recordings (
            fingerprint TEXT PRIMARY KEY CHECK (length(fingerprint) > 0),
            path TEXT NOT NULL,
            scenario TEXT,
            trial TEXT
        )""",
        """CREATE TABLE steps (
            fingerprint TEXT NOT NULL REFERENCES recordings (fingerprint),
            step_index INTEGER NOT NULL CHECK (typeof(step_index) = 'integer' AND step_index >= 0),
            name TEXT,
            trigger_ns INTEGER CHECK (trigger_ns IS NULL OR (typeof(trigger_ns) = 'integer' AND trigger_ns >= 0)),
            first_grasp_ns INTEGER
                CHECK (first_grasp_ns IS NULL OR (typeof(first_grasp_ns) = 'integer' AND first_grasp_ns >= 0)),
            target_x REAL,
            target_y REAL,
            target_z REAL,
            target_candidate_id INTEGER,
            target_object_name TEXT,
            PRIMARY KEY (fingerprint, step_index),
            CHECK (trigger_ns IS NULL OR first_grasp_ns IS NULL OR first_grasp_ns >= trigger_ns),
            CHECK ((target_x IS NULL) = (target_y IS NULL) AND (target_y IS NULL) = (target_z IS NULL)),
            CHECK (target_x IS NOT NULL OR (target_candidate_id IS NULL AND target_object_name IS NULL))
        )""",
        """CREATE TABLE changes (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            at_ns INTEGER NOT NULL,
            actor TEXT NOT NULL
        )""",
        """CREATE TABLE audit (
            id INTEGER PRIMARY KEY,
            change_id INTEGER NOT NULL REFERENCES changes (id),
            fingerprint TEXT NOT NULL REFERENCES recordings (fingerprint),
            step_index INTEGER,
            field TEXT NOT NULL,
            old_json TEXT NOT NULL,
            new_json TEXT NOT NULL,
            undoes INTEGER REFERENCES audit (id)
        )""",
        "CREATE INDEX audit_by_step ON audit (fingerprint, step_index, change_id)",
        "CREATE INDEX audit_by_recording ON audit (fingerprint, change_id)",
        "CREATE INDEX audit_by_change ON audit (change_id)",
        "CREATE INDEX audit_undoes ON audit (undoes) WHERE undoes IS NOT NULL",
        """CREATE VIEW audit_trail AS
            SELECT a.id, a.change_id, c.at_ns, c.actor, a.fingerprint, a.step_index, a.field,
                   a.old_json, a.new_json, a.undoes
            FROM audit a JOIN changes c ON c.id = a.change_id""",
        "PRAGMA user_version = 1",
    ),
    (
        "ALTER TABLE recordings ADD COLUMN start_ns INTEGER CHECK (start_ns IS NULL OR typeof(start_ns) = 'integer')",
        "ALTER TABLE recordings ADD COLUMN end_ns INTEGER CHECK (end_ns IS NULL OR typeof(end_ns) = 'integer')",
        "ALTER TABLE recordings ADD COLUMN step_count INTEGER"
        " CHECK (step_count IS NULL OR (typeof(step_count) = 'integer' AND step_count >= 0))",
        "PRAGMA user_version = 2",
    ),
    (  # annotators: every label of an older store becomes the default annotator's
        """CREATE TABLE steps_v3 (
            fingerprint TEXT NOT NULL REFERENCES recordings (fingerprint),
            annotator TEXT NOT NULL CHECK (length(annotator) > 0),
            step_index INTEGER NOT NULL CHECK (typeof(step_index) = 'integer' AND step_index >= 0),
            name TEXT,
            trigger_ns INTEGER CHECK (trigger_ns IS NULL OR (typeof(trigger_ns) = 'integer' AND trigger_ns >= 0)),
            first_grasp_ns INTEGER
                CHECK (first_grasp_ns IS NULL OR (typeof(first_grasp_ns) = 'integer' AND first_grasp_ns >= 0)),
            target_x REAL,
            target_y REAL,
            target_z REAL,
            target_candidate_id INTEGER,
            target_object_name TEXT,
            PRIMARY KEY (fingerprint, annotator, step_index),
            CHECK (trigger_ns IS NULL OR first_grasp_ns IS NULL OR first_grasp_ns >= trigger_ns),
            CHECK ((target_x IS NULL) = (target_y IS NULL) AND (target_y IS NULL) = (target_z IS NULL)),
            CHECK (target_x IS NOT NULL OR (target_candidate_id IS NULL AND target_object_name IS NULL))
        )""",
        "INSERT INTO steps_v3 SELECT fingerprint, 'default', step_index, name, trigger_ns, first_grasp_ns, target_x,"
        " target_y, target_z, target_candidate_id, target_object_name FROM steps",
        "DROP TABLE steps",
        "ALTER TABLE steps_v3 RENAME TO steps",
        """CREATE TABLE step_counts (
            fingerprint TEXT NOT NULL REFERENCES recordings (fingerprint),
            annotator TEXT NOT NULL CHECK (length(annotator) > 0),
            step_count INTEGER NOT NULL CHECK (typeof(step_count) = 'integer' AND step_count >= 0),
            PRIMARY KEY (fingerprint, annotator)
        )""",
        "INSERT INTO step_counts SELECT fingerprint, 'default', step_count FROM recordings"
        " WHERE step_count IS NOT NULL",
        "ALTER TABLE recordings DROP COLUMN step_count",
        "ALTER TABLE audit ADD COLUMN annotator TEXT NOT NULL DEFAULT 'default'",
        "DROP INDEX audit_by_step",
        "CREATE INDEX audit_by_step ON audit (fingerprint, annotator, step_index, change_id)",
        "DROP VIEW audit_trail",
        """CREATE VIEW audit_trail AS
            SELECT a.id, a.change_id, c.at_ns, c.actor, a.fingerprint, a.step_index, a.field,
                   a.old_json, a.new_json, a.undoes, a.annotator
            FROM audit a JOIN changes c ON c.id = a.change_id""",
        "PRAGMA user_version = 3",
    ),
)
SCHEMA_VERSION = len(_MIGRATIONS)


@dataclass(frozen=True)
class Target:
    """The true target of a step: a point in the robot base frame (m), the candidate it was picked on, a name."""

    point_base: tuple[float, float, float]
    candidate_id: int | None = None
    object_name: str | None = None


@dataclass(frozen=True)
class StepLabels:
    """The labels of one step; a label nobody set is None and listed in :attr:`missing`."""

    index: int
    name: str | None = None
    trigger_ns: int | None = None
    first_grasp_ns: int | None = None
    target: Target | None = None

    @property
    def missing(self) -> tuple[LabelField, ...]:
        """The fields (of :data:`FIELDS`) that have no label."""
        return tuple(f for f in FIELDS if getattr(self, _ATTRIBUTES[f]) is None)


@dataclass(frozen=True)
class RecordingLabels:
    """A recording (by content fingerprint, with the last path seen, scenario and trial) and one annotator's steps.

    ``start_ns``/``end_ns`` are the recording's span (None: unknown, times are then not checked against it);
    ``step_count`` is None while the steps follow the recording's trigger presses, and the number of steps once
    the store holds the full list (then steps are only added and deleted explicitly).
    """

    fingerprint: str
    path: str
    scenario: str | None = None
    trial: str | None = None
    steps: tuple[StepLabels, ...] = ()
    start_ns: int | None = None
    end_ns: int | None = None
    step_count: int | None = None
    annotator: str = DEFAULT_ANNOTATOR


@dataclass(frozen=True)
class AuditEntry:
    """One changed field: which change (who, when), where, old and new value; ``undoes`` names the entry reverted."""

    id: int
    change_id: int
    at_ns: int
    actor: str
    fingerprint: str
    step_index: int | None
    field: str
    old: Any
    new: Any
    undoes: int | None
    annotator: str = DEFAULT_ANNOTATOR


@dataclass(frozen=True)
class ChangeSet:
    """What :meth:`LabelStore.changed_since` found: the current token and the recordings changed after the given one."""

    token: int
    fingerprints: tuple[str, ...]


# -- validation: every value that reaches SQL passes one of these ------------------------------------------------


def _text(what: str, value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise LabelError(f"{what} must be a non-empty string, got {value!r}")
    return value


def _optional_text(what: str, value: object) -> str | None:
    return None if value is None else _text(what, value)


def annotator_name(value: object) -> str:
    """An annotator's name, checked: printable text of 1 to 64 characters without surrounding blanks."""
    if (
        not isinstance(value, str)
        or not value.strip()
        or value != value.strip()
        or len(value) > _ANNOTATOR_MAX
        or not value.isprintable()
    ):
        raise LabelError(
            f"annotator must be a name of 1 to {_ANNOTATOR_MAX} printable characters without leading or "
            f"trailing blanks, got {value!r}"
        )
    return value


def _index(value: object) -> int:
    if not isinstance(value, Integral) or isinstance(value, bool) or value < 0:
        raise LabelError(f"step index must be an integer >= 0, got {value!r}")
    return int(value)


def _time(what: str, value: object) -> int:
    if not isinstance(value, Integral) or isinstance(value, bool) or value < 0:
        raise LabelError(f"{what} must be an integer number of nanoseconds >= 0, got {value!r}")
    return int(value)


def step_name(index: int) -> str:
    """How people are told which step: by number, from 1."""
    return f"step {index + 1}"


def _at(t_ns: int, start_ns: int | None) -> str:
    """An instant for a message: seconds since the recording's start (ns on its clock when the start is unknown)."""
    if start_ns is None:
        return f"{t_ns} ns"
    offset = t_ns - start_ns
    return f"{offset / 1e9:.3f} s" if offset % 1_000_000 == 0 else f"{offset / 1e9:.9f} s"  # to the ns when it matters


def _target(point_base: object, candidate_id: object, object_name: object) -> Target:
    try:
        coords = tuple(cast(Iterable[Any], point_base))
    except TypeError:
        coords = ()
    if len(coords) != 3 or not all(
        isinstance(c, Real) and not isinstance(c, bool) and math.isfinite(c) for c in coords
    ):
        raise LabelError(f"target point must be 3 finite numbers (x, y, z in the base frame), got {point_base!r}")
    if math.dist(coords, (0.0, 0.0, 0.0)) > WORKSPACE_RADIUS_M:
        raise LabelError(
            f"target point {[round(float(c), 3) for c in coords]} m is outside the workspace "
            f"(more than {WORKSPACE_RADIUS_M} m from the robot base)"
        )
    if candidate_id is not None and (not isinstance(candidate_id, Integral) or isinstance(candidate_id, bool)):
        raise LabelError(f"target candidate id must be an integer or None, got {candidate_id!r}")
    return Target(
        (float(coords[0]), float(coords[1]), float(coords[2])),
        None if candidate_id is None else int(candidate_id),
        _optional_text("target object name", object_name),
    )


def _checked_step(step: StepLabels, start_ns: int | None = None) -> StepLabels:
    checked = StepLabels(
        _index(step.index),
        _optional_text("step name", step.name),
        None if step.trigger_ns is None else _time("trigger time", step.trigger_ns),
        None if step.first_grasp_ns is None else _time("first grasp time", step.first_grasp_ns),
        None
        if step.target is None
        else _target(step.target.point_base, step.target.candidate_id, step.target.object_name),
    )
    if (
        checked.trigger_ns is not None
        and checked.first_grasp_ns is not None
        and checked.first_grasp_ns < checked.trigger_ns
    ):
        raise LabelError(
            f"first grasp at {_at(checked.first_grasp_ns, start_ns)} is before the trigger at "
            f"{_at(checked.trigger_ns, start_ns)}"
        )
    return checked


def _times(step: StepLabels) -> list[tuple[int, str]]:
    return [
        (t, what) for t, what in ((step.trigger_ns, "trigger"), (step.first_grasp_ns, "first grasp")) if t is not None
    ]


def _check_placed(step: StepLabels, others: Iterable[StepLabels], start_ns: int | None, end_ns: int | None) -> None:
    """``step`` inside the recording's span and in time order with the ``others`` (no overlap); LabelError if not.

    Only for a recording whose span the store knows (every entry point that opens the recording registers it);
    labels imported for a recording never opened are checked field by field only.
    """
    if start_ns is None or end_ns is None:
        return
    name = step_name(step.index)
    for t, what in _times(step):
        if not start_ns <= t <= end_ns:
            raise LabelError(
                f"{name}: {what} at {_at(t, start_ns)} is outside the recording (0 to {_at(end_ns, start_ns)})"
            )
    for other in others:
        if other.index == step.index:
            continue
        earlier, later = (other, step) if other.index < step.index else (step, other)
        for t_a, what_a in _times(earlier):
            for t_b, what_b in _times(later):
                if t_a >= t_b:
                    raise LabelError(
                        f"{step_name(later.index)}'s {what_b} at {_at(t_b, start_ns)} is not after "
                        f"{step_name(earlier.index)}'s {what_a} at {_at(t_a, start_ns)} "
                        "(steps are in time order and do not overlap)"
                    )


def _checked_recording(rec: RecordingLabels) -> RecordingLabels:
    fingerprint = _text("fingerprint", rec.fingerprint)
    try:
        steps = []
        for step in rec.steps:
            try:
                steps.append(_checked_step(step, rec.start_ns))
            except LabelError as exc:
                raise LabelError(f"{_step_label(step.index)}: {exc}") from None
        indexes = [s.index for s in steps]
        if len(set(indexes)) != len(indexes):
            raise LabelError(f"step indexes repeat: {sorted(indexes)}")
        if (rec.start_ns is None) != (rec.end_ns is None) or (
            rec.start_ns is not None and _time("recording start", rec.start_ns) > _time("recording end", rec.end_ns)
        ):
            raise LabelError(f"span {rec.start_ns!r} to {rec.end_ns!r} is not a recording's start and end")
        return RecordingLabels(
            fingerprint,
            _text("recording path", rec.path),
            _optional_text("scenario", rec.scenario),
            _optional_text("trial", rec.trial),
            tuple(steps),
            rec.start_ns,
            rec.end_ns,
            annotator=annotator_name(rec.annotator),
        )
    except LabelError as exc:
        raise LabelError(f"recording {fingerprint}: {exc}") from None


def _checked_shown(labels: RecordingLabels | None) -> RecordingLabels | None:
    """Steps to adopt (see :meth:`LabelStore.adopt`), validated."""
    if labels is None:
        return None
    rec = _checked_recording(labels)
    if [s.index for s in rec.steps] != list(range(len(rec.steps))):
        raise LabelError(f"recording {rec.fingerprint}: steps to adopt must be numbered from 0 without gaps")
    return rec


def _step_label(index: object) -> str:
    if isinstance(index, Integral) and not isinstance(index, bool) and int(index) >= 0:
        return step_name(int(index))
    return f"step index {index!r}"


# -- values in the audit trail -------------------------------------------------------------------------------------


def _dump(value: Any) -> str:
    if isinstance(value, Target):
        value = {
            "point_base": list(value.point_base),
            "candidate_id": value.candidate_id,
            "object_name": value.object_name,
        }
    return json.dumps(value)


def _load(field: str, text: str) -> Any:
    value = json.loads(text)
    if field == "target" and value is not None:
        return Target(tuple(value["point_base"]), value["candidate_id"], value["object_name"])
    return value


def _step_from_row(row: Sequence[Any]) -> StepLabels:
    index, name, trigger_ns, first_grasp_ns, x, y, z, candidate_id, object_name = row
    target = None if x is None else Target((x, y, z), candidate_id, object_name)
    return StepLabels(index, name, trigger_ns, first_grasp_ns, target)


def _step_values(step: StepLabels) -> tuple[Any, ...]:
    t = step.target
    return (
        step.name,
        step.trigger_ns,
        step.first_grasp_ns,
        *(t.point_base if t else (None, None, None)),
        t.candidate_id if t else None,
        t.object_name if t else None,
    )


class _Change:
    """The audit side of one transaction: allocates the change id on the first changed field."""

    def __init__(self, conn: sqlite3.Connection, actor: str | None, annotator: str = DEFAULT_ANNOTATOR) -> None:
        self.conn = conn
        self.actor = actor
        self.annotator = annotator
        self.id: int | None = None
        self.rows = 0

    def audit(
        self, fingerprint: str, step_index: int | None, field: str, old: Any, new: Any, undoes: int | None = None
    ) -> None:
        if self.id is None:
            cur = self.conn.execute("INSERT INTO changes (at_ns, actor) VALUES (?, ?)", (time.time_ns(), self.actor))
            self.id = cur.lastrowid
        self.conn.execute(
            "INSERT INTO audit (change_id, fingerprint, step_index, field, old_json, new_json, undoes, annotator)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (self.id, fingerprint, step_index, field, _dump(old), _dump(new), undoes, self.annotator),
        )
        self.rows += 1


class LabelStore:
    """Labels of recordings in one SQLite file (created with its folders); share it between threads, open one per
    process."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._pid = os.getpid()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LabelError(f"label store {self.path}: cannot create its folder: {exc.strerror}") from None
        self._conn: sqlite3.Connection | None = None
        try:
            self._conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._conn.execute("PRAGMA busy_timeout = 10000")  # ms; waits for other writers, see _error
            self._conn.execute("PRAGMA foreign_keys = ON")
            mode = self._conn.execute("PRAGMA journal_mode").fetchone()[0]
            if mode != "wal":
                mode = self._conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode != "wal":
                raise LabelError(f"label store {self.path}: cannot switch to WAL mode (journal mode stays {mode!r})")
            self._conn.execute("PRAGMA synchronous = FULL")
            self._migrate()
        except sqlite3.Error as exc:
            self.close()
            raise self._error(exc) from None
        except LabelError:
            self.close()
            raise

    def _migrate(self) -> None:
        with self._transaction("schema") as change:
            version = change.conn.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise LabelError(
                    f"label store {self.path}: schema version {version} is newer than this guider-viz understands "
                    f"({SCHEMA_VERSION}); upgrade guider-viz"
                )
            for statements in _MIGRATIONS[version:]:
                for sql in statements:
                    change.conn.execute(sql)

    def _error(self, exc: sqlite3.Error) -> LabelError:
        text = str(exc)
        if "locked" in text or "busy" in text:
            text += " (another writer held it for more than the 10 s busy timeout)"
        elif "not a database" in text:
            text = "not a label database (file is not SQLite)"
        return LabelError(f"label store {self.path}: {text}")

    def close(self) -> None:
        """Close the connection; later calls raise LabelError."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def __enter__(self) -> "LabelStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _connection(self) -> sqlite3.Connection:
        if self._conn is None:
            raise LabelError(f"label store {self.path} is closed")
        return self._conn

    def _check_process(self) -> None:
        if os.getpid() != self._pid:
            raise LabelError(
                f"label store {self.path} was opened in another process; open a LabelStore in each process"
            )

    @contextmanager
    def _transaction(self, actor: str | None, annotator: str = DEFAULT_ANNOTATOR) -> Iterator[_Change]:
        """One write transaction (BEGIN IMMEDIATE) on ``annotator``'s labels: committed when the block ends, rolled
        back when it raises."""
        self._check_process()
        with self._lock:
            conn = self._connection()
            try:
                conn.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as exc:
                raise self._error(exc) from None
            try:
                yield _Change(conn, actor, annotator)
                conn.execute("COMMIT")
            except BaseException as exc:
                if conn.in_transaction:
                    conn.rollback()
                if isinstance(exc, sqlite3.Error):
                    raise self._error(exc) from None
                raise

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        """One read transaction: every query in the block sees the same snapshot."""
        self._check_process()
        with self._lock:
            conn = self._connection()
            try:
                conn.execute("BEGIN")
                yield conn
                conn.execute("COMMIT")
            except BaseException as exc:
                if conn.in_transaction:
                    conn.rollback()
                if isinstance(exc, sqlite3.Error):
                    raise self._error(exc) from None
                raise

    # -- reading -----------------------------------------------------------------------------------------------

    @staticmethod
    def _get_step(conn: sqlite3.Connection, fingerprint: str, index: int, annotator: str) -> StepLabels | None:
        row = conn.execute(
            "SELECT step_index, name, trigger_ns, first_grasp_ns, target_x, target_y, target_z, target_candidate_id,"
            " target_object_name FROM steps WHERE fingerprint = ? AND annotator = ? AND step_index = ?",
            (fingerprint, annotator, index),
        ).fetchone()
        return None if row is None else _step_from_row(row)

    @staticmethod
    def _get_steps(conn: sqlite3.Connection, fingerprint: str, annotator: str) -> list[StepLabels]:
        rows = conn.execute(
            "SELECT step_index, name, trigger_ns, first_grasp_ns, target_x, target_y, target_z, target_candidate_id,"
            " target_object_name FROM steps WHERE fingerprint = ? AND annotator = ? ORDER BY step_index",
            (fingerprint, annotator),
        ).fetchall()
        return [_step_from_row(r) for r in rows]

    @staticmethod
    def _get_step_count(conn: sqlite3.Connection, fingerprint: str, annotator: str) -> int | None:
        row = conn.execute(
            "SELECT step_count FROM step_counts WHERE fingerprint = ? AND annotator = ?", (fingerprint, annotator)
        ).fetchone()
        return None if row is None else row[0]

    def _get_recording(self, conn: sqlite3.Connection, fingerprint: str, annotator: str) -> RecordingLabels | None:
        row = conn.execute(
            "SELECT fingerprint, path, scenario, trial, start_ns, end_ns FROM recordings WHERE fingerprint = ?",
            (fingerprint,),
        ).fetchone()
        if row is None:
            return None
        fp, path, scenario, trial, start_ns, end_ns = row
        return RecordingLabels(
            fp,
            path,
            scenario,
            trial,
            tuple(self._get_steps(conn, fingerprint, annotator)),
            start_ns,
            end_ns,
            self._get_step_count(conn, fingerprint, annotator),
            annotator,
        )

    def recording(self, fingerprint: str, *, annotator: str = DEFAULT_ANNOTATOR) -> RecordingLabels | None:
        """A recording with all of ``annotator``'s steps, or None when the store does not know it."""
        fingerprint, annotator = _text("fingerprint", fingerprint), annotator_name(annotator)
        with self._read() as conn:
            return self._get_recording(conn, fingerprint, annotator)

    def recordings(
        self, fingerprints: Iterable[str] | None = None, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> list[RecordingLabels]:
        """All recordings (or those of ``fingerprints`` the store knows), with ``annotator``'s steps, from one
        snapshot."""
        annotator = annotator_name(annotator)
        with self._read() as conn:
            if fingerprints is None:
                fingerprints = [r[0] for r in conn.execute("SELECT fingerprint FROM recordings ORDER BY fingerprint")]
            found = (self._get_recording(conn, _text("fingerprint", fp), annotator) for fp in fingerprints)
            return [r for r in found if r is not None]

    def annotations(self, fingerprint: str) -> dict[str, RecordingLabels]:
        """Every annotator's labels of a recording (from one snapshot), by annotator name in sorted order.

        An annotator counts once they hold a step or a step count of it; empty when the recording is unknown.
        """
        fingerprint = _text("fingerprint", fingerprint)
        with self._read() as conn:
            names = [
                r[0]
                for r in conn.execute(
                    "SELECT annotator FROM steps WHERE fingerprint = ? UNION SELECT annotator FROM step_counts"
                    " WHERE fingerprint = ? ORDER BY 1",
                    (fingerprint, fingerprint),
                )
            ]
            found = {name: self._get_recording(conn, fingerprint, name) for name in names}
        return {name: rec for name, rec in found.items() if rec is not None}

    def annotators(self) -> list[str]:
        """Everyone who holds labels in the store, sorted."""
        with self._read() as conn:
            return [
                r[0]
                for r in conn.execute("SELECT annotator FROM steps UNION SELECT annotator FROM step_counts ORDER BY 1")
            ]

    def steps(self, fingerprint: str, *, annotator: str = DEFAULT_ANNOTATOR) -> list[StepLabels]:
        """``annotator``'s steps of a recording by index (empty when there are none or it is unknown)."""
        fingerprint, annotator = _text("fingerprint", fingerprint), annotator_name(annotator)
        with self._read() as conn:
            return self._get_steps(conn, fingerprint, annotator)

    def step(self, fingerprint: str, index: int, *, annotator: str = DEFAULT_ANNOTATOR) -> StepLabels | None:
        """One step's labels by ``annotator``, or None when the step does not exist."""
        fingerprint, index, annotator = _text("fingerprint", fingerprint), _index(index), annotator_name(annotator)
        with self._read() as conn:
            return self._get_step(conn, fingerprint, index, annotator)

    def history(self, fingerprint: str, index: int, *, annotator: str = DEFAULT_ANNOTATOR) -> list[AuditEntry]:
        """Every audited change of one step of ``annotator``'s, oldest first (undos included)."""
        fingerprint, index, annotator = _text("fingerprint", fingerprint), _index(index), annotator_name(annotator)
        with self._read() as conn:
            rows = conn.execute(
                "SELECT id, change_id, at_ns, actor, fingerprint, step_index, field, old_json, new_json, undoes,"
                " annotator FROM audit_trail WHERE fingerprint = ? AND annotator = ? AND step_index = ? ORDER BY id",
                (fingerprint, annotator, index),
            ).fetchall()
        return [
            AuditEntry(r[0], r[1], r[2], r[3], r[4], r[5], r[6], _load(r[6], r[7]), _load(r[6], r[8]), r[9], r[10])
            for r in rows
        ]

    def change_token(self) -> int:
        """A number that grows with every change anyone makes (0 for an empty store); reads leave it alone."""
        with self._read() as conn:
            return conn.execute("SELECT COALESCE(MAX(id), 0) FROM changes").fetchone()[0]

    def version(self, fingerprint: str) -> int:
        """The token of the latest change to a recording (0 when it never changed): poll it to see edits by others."""
        fingerprint = _text("fingerprint", fingerprint)
        with self._read() as conn:
            return conn.execute(
                "SELECT COALESCE(MAX(change_id), 0) FROM audit WHERE fingerprint = ?", (fingerprint,)
            ).fetchone()[0]

    def changed_since(self, token: int) -> ChangeSet:
        """The current token and the recordings changed after ``token`` (from :meth:`change_token` or a ChangeSet)."""
        if not isinstance(token, Integral) or isinstance(token, bool) or token < 0:
            raise LabelError(f"change token must be an integer >= 0, got {token!r}")
        with self._read() as conn:
            current = conn.execute("SELECT COALESCE(MAX(id), 0) FROM changes").fetchone()[0]
            rows = conn.execute(
                "SELECT DISTINCT fingerprint FROM audit WHERE change_id > ? ORDER BY fingerprint", (int(token),)
            ).fetchall()
        return ChangeSet(current, tuple(r[0] for r in rows))

    # -- writing -----------------------------------------------------------------------------------------------

    def _put_recording(
        self,
        change: _Change,
        fingerprint: str,
        path: str | None,
        scenario: str | None,
        trial: str | None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> None:
        """Create a recording or update the fields given (None leaves a field as it is); the span is not audited."""
        row = change.conn.execute(
            "SELECT path, scenario, trial FROM recordings WHERE fingerprint = ?", (fingerprint,)
        ).fetchone()
        new = {"path": path, "scenario": scenario, "trial": trial}
        if row is None:
            if path is None:
                raise LabelError(f"recording {fingerprint} is not in the label store and has no path")
            change.conn.execute(
                "INSERT INTO recordings (fingerprint, path, scenario, trial) VALUES (?, ?, ?, ?)",
                (fingerprint, path, scenario, trial),
            )
            old = dict.fromkeys(RECORDING_FIELDS)
        else:
            old = dict(zip(RECORDING_FIELDS, row))
        merged = {f: old[f] if new[f] is None else new[f] for f in RECORDING_FIELDS}
        if row is not None and merged != old:
            change.conn.execute(
                "UPDATE recordings SET path = ?, scenario = ?, trial = ? WHERE fingerprint = ?",
                (merged["path"], merged["scenario"], merged["trial"], fingerprint),
            )
        for f in RECORDING_FIELDS:
            if merged[f] != old[f]:
                change.audit(fingerprint, None, f, old[f], merged[f])
        if start_ns is not None and end_ns is not None:
            change.conn.execute(
                "UPDATE recordings SET start_ns = ?, end_ns = ? WHERE fingerprint = ?", (start_ns, end_ns, fingerprint)
            )

    def _put_step(
        self,
        change: _Change,
        fingerprint: str,
        index: int,
        values: Mapping[str, Any],
        undoes: Mapping[str, int] | None = None,
    ) -> StepLabels | None:
        """Set fields of one step, validated together and audited one row per changed field.

        ``values`` maps fields of :data:`FIELDS` to their new value (None clears); ``"step": True`` makes sure the
        step exists, ``"step": None`` clears every field and removes it. A step is created when a value is set.
        Returns the step as it is now (None once removed or when it never existed).
        """
        undoes = undoes or {}
        conn, annotator = change.conn, change.annotator
        old = self._get_step(conn, fingerprint, index, annotator)
        recording = conn.execute(
            "SELECT start_ns, end_ns FROM recordings WHERE fingerprint = ?", (fingerprint,)
        ).fetchone()
        start_ns, end_ns = recording if recording is not None else (None, None)
        step_count = self._get_step_count(conn, fingerprint, annotator)
        if old is None:
            if all(v is None for v in values.values()):
                return None
            if recording is None:
                raise LabelError(f"unknown recording {fingerprint}: register it with upsert_recording first")
            if step_count is not None and index >= step_count:
                raise LabelError(
                    f"{step_name(index)} does not exist (the recording has {step_count} steps; "
                    "add a step at a trigger time to make one)"
                )
            conn.execute(
                "INSERT INTO steps (fingerprint, annotator, step_index) VALUES (?, ?, ?)",
                (fingerprint, annotator, index),
            )
            change.audit(fingerprint, index, _STEP, None, True, undoes.get(_STEP))
            old = StepLabels(index)
        remove = _STEP in values and values[_STEP] is None
        if remove:
            new = StepLabels(index)
        else:
            new = _checked_step(replace(old, **{_ATTRIBUTES[f]: v for f, v in values.items() if f != _STEP}), start_ns)
            if _times(new) != _times(old):
                _check_placed(new, self._get_steps(conn, fingerprint, annotator), start_ns, end_ns)
        if new != old:
            conn.execute(
                "UPDATE steps SET name = ?, trigger_ns = ?, first_grasp_ns = ?, target_x = ?, target_y = ?,"
                " target_z = ?, target_candidate_id = ?, target_object_name = ?"
                " WHERE fingerprint = ? AND annotator = ? AND step_index = ?",
                (*_step_values(new), fingerprint, annotator, index),
            )
            for f in FIELDS:
                before, after = getattr(old, _ATTRIBUTES[f]), getattr(new, _ATTRIBUTES[f])
                if before != after:
                    change.audit(fingerprint, index, f, before, after, undoes.get(f))
        if remove:
            conn.execute(
                "DELETE FROM steps WHERE fingerprint = ? AND annotator = ? AND step_index = ?",
                (fingerprint, annotator, index),
            )
            change.audit(fingerprint, index, _STEP, True, None, undoes.get(_STEP))
            return None
        return new

    def _set(
        self, fingerprint: str, index: int, values: Mapping[str, Any], actor: str, annotator: str
    ) -> StepLabels | None:
        fingerprint, index, actor = _text("fingerprint", fingerprint), _index(index), _text("actor", actor)
        with self._transaction(actor, annotator_name(annotator)) as change:
            return self._put_step(change, fingerprint, index, values)

    def _label(self, fingerprint: str, index: int, values: Mapping[str, Any], actor: str, annotator: str) -> StepLabels:
        # a value that is set (not None) always leaves the step in place
        return cast(StepLabels, self._set(fingerprint, index, values, actor, annotator))

    def upsert_recording(
        self,
        fingerprint: str,
        path: str | Path,
        scenario: str | None = None,
        trial: str | None = None,
        *,
        actor: str = "api",
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> bool:
        """Register a recording or update its last path seen (and scenario, trial, span when given).

        Returns True if a label field changed (the span is a fact of the file, not a label: it is not audited).
        """
        fingerprint, actor = _text("fingerprint", fingerprint), _text("actor", actor)
        if not isinstance(path, (str, Path)) or not str(path):
            raise LabelError(f"recording path must be a path, got {path!r}")
        path = os.path.abspath(path)
        scenario, trial = _optional_text("scenario", scenario), _optional_text("trial", trial)
        span = _checked_recording(RecordingLabels(fingerprint, path, start_ns=start_ns, end_ns=end_ns))
        with self._transaction(actor) as change:
            self._put_recording(change, fingerprint, path, scenario, trial, span.start_ns, span.end_ns)
            return change.rows > 0

    def adopt(self, labels: RecordingLabels, actor: str) -> bool:
        """Store ``labels`` as its annotator's full list of the recording's steps, unless the store holds them already.

        Before the first edit of a recording whose steps are shown from elsewhere (its ground truth, its trigger
        presses; see :func:`guider_viz.annotations.io.shown_steps`) they are adopted, so editing one label never
        hides the others: pass them as ``shown`` to the write (one transaction, nothing stored if the write is
        refused) or call this. The steps must be numbered 0 to n-1; the recording's step count becomes n.
        True when it adopted, False when the store had the steps already (the span is stored either way).
        """
        shown, annotator = _checked_shown(labels), annotator_name(labels.annotator)
        with self._transaction(_text("actor", actor), annotator) as change:
            return self._adopt(change.conn, shown, actor, annotator)

    def _adopt(self, conn: sqlite3.Connection, rec: RecordingLabels | None, actor: str, annotator: str) -> bool:
        """:meth:`adopt` of ``rec``'s steps as ``annotator``'s inside a transaction, as a change of its own (undo of a
        later change stops there)."""
        if rec is None:
            return False
        change = _Change(conn, actor, annotator)
        stored = self._get_recording(conn, rec.fingerprint, annotator)
        new = stored is None
        self._put_recording(
            change,
            rec.fingerprint,
            rec.path if new else None,
            rec.scenario if new else None,
            rec.trial if new else None,
            rec.start_ns,
            rec.end_ns,
        )
        if stored is not None and (stored.steps or stored.step_count is not None):
            return False
        for s in rec.steps:
            values: dict[str, Any] = {
                f: getattr(s, _ATTRIBUTES[f]) for f in FIELDS if getattr(s, _ATTRIBUTES[f]) is not None
            }
            self._put_step(change, rec.fingerprint, s.index, {_STEP: True, **values})
        self._set_step_count(change, rec.fingerprint, None, len(rec.steps))
        return True

    @staticmethod
    def _set_step_count(change: _Change, fingerprint: str, old: int | None, new: int) -> None:
        change.conn.execute(
            "INSERT OR REPLACE INTO step_counts (fingerprint, annotator, step_count) VALUES (?, ?, ?)",
            (fingerprint, change.annotator, new),
        )
        change.audit(fingerprint, None, _STEP_COUNT, old, new)

    def _count(self, change: _Change, fingerprint: str) -> tuple[int | None, int]:
        """The annotator's stored step count (None: it follows the trigger presses) and the count to go on from."""
        row = change.conn.execute("SELECT 1 FROM recordings WHERE fingerprint = ?", (fingerprint,)).fetchone()
        if row is None:
            raise LabelError(f"unknown recording {fingerprint}: register it with upsert_recording first")
        stored = self._get_step_count(change.conn, fingerprint, change.annotator)
        if stored is not None:
            return stored, stored
        (top,) = change.conn.execute(
            "SELECT COALESCE(MAX(step_index), -1) FROM steps WHERE fingerprint = ? AND annotator = ?",
            (fingerprint, change.annotator),
        ).fetchone()
        return None, top + 1

    @staticmethod
    def _renumber(change: _Change, fingerprint: str, first: int, delta: int) -> None:
        """Move steps ``first``.. (and their audit rows, so a step keeps its history) by ``delta`` (+1 or -1)."""
        order = "DESC" if delta > 0 else "ASC"  # one row at a time, so no two steps ever share an index
        who = change.annotator
        indexes = [
            r[0]
            for r in change.conn.execute(
                "SELECT step_index FROM steps WHERE fingerprint = ? AND annotator = ? AND step_index >= ?"
                f" ORDER BY step_index {order}",
                (fingerprint, who, first),
            )
        ]
        for i in indexes:
            change.conn.execute(
                "UPDATE steps SET step_index = ? WHERE fingerprint = ? AND annotator = ? AND step_index = ?",
                (i + delta, fingerprint, who, i),
            )
        change.conn.execute(
            "UPDATE audit SET step_index = step_index + ? WHERE fingerprint = ? AND annotator = ? AND step_index >= ?",
            (delta, fingerprint, who, first),
        )

    def insert_step(
        self,
        fingerprint: str,
        trigger_ns: int,
        actor: str,
        name: str | None = None,
        *,
        shown: RecordingLabels | None = None,
        shown_by: str | None = None,
        annotator: str = DEFAULT_ANNOTATOR,
    ) -> StepLabels:
        """Add a step with its trigger at ``trigger_ns``, numbered by time among the others (later ones move up).

        LabelError when the time is outside the recording or inside another step (between its trigger and its
        first grasp). ``shown``: steps to adopt first (as in :meth:`set_step`). Returns the new step. Undo does not
        go back across an added or deleted step.
        """
        fingerprint, actor = _text("fingerprint", fingerprint), _text("actor", actor)
        trigger_ns = _time("trigger time", trigger_ns)
        name = _optional_text("step name", name)
        shown, annotator = _checked_shown(shown), annotator_name(annotator)
        with self._transaction(actor, annotator) as change:
            self._adopt(change.conn, shown, shown_by or actor, annotator)
            stored, count = self._count(change, fingerprint)
            steps = self._get_steps(change.conn, fingerprint, annotator)
            index = max((s.index + 1 for s in steps if any(t < trigger_ns for t, _ in _times(s))), default=0)
            self._renumber(change, fingerprint, index, +1)
            self._set_step_count(change, fingerprint, stored, count + 1)
            values = {_STEP: True, "trigger": trigger_ns, **({"name": name} if name else {})}
            return cast(StepLabels, self._put_step(change, fingerprint, index, values))

    def add_step(
        self, fingerprint: str, index: int, actor: str, name: str | None = None, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels:
        """Make sure a step exists (optionally naming it) and return it."""
        values: dict[str, Any] = {_STEP: True}
        if name is not None:
            values["name"] = _text("step name", name)
        return self._label(fingerprint, index, values, actor, annotator)

    def remove_step(
        self,
        fingerprint: str,
        index: int,
        actor: str,
        *,
        shown: RecordingLabels | None = None,
        shown_by: str | None = None,
        annotator: str = DEFAULT_ANNOTATOR,
    ) -> bool:
        """Delete a step and its labels; False when there was none.

        Once the store holds the recording's list of steps (its step count is set; ``shown`` adopts it first,
        as in :meth:`set_step`), the later steps move down one number and the count drops (audited; undo does not
        go back across it). Before that, only this step's labels go (audited, so undo brings them back).
        """
        fingerprint, index, actor = _text("fingerprint", fingerprint), _index(index), _text("actor", actor)
        shown, annotator = _checked_shown(shown), annotator_name(annotator)
        with self._transaction(actor, annotator) as change:
            self._adopt(change.conn, shown, shown_by or actor, annotator)
            stored, _ = self._count(change, fingerprint)
            if stored is not None and index >= stored:
                return False
            had_row = self._get_step(change.conn, fingerprint, index, annotator) is not None
            if had_row:
                self._put_step(change, fingerprint, index, {_STEP: None})
            if stored is None:
                return had_row
            self._renumber(change, fingerprint, index + 1, -1)
            self._set_step_count(change, fingerprint, stored, stored - 1)
            return True

    def set_step(
        self,
        fingerprint: str,
        index: int,
        values: Mapping[str, Any],
        actor: str,
        *,
        replace_all: bool = False,
        shown: RecordingLabels | None = None,
        shown_by: str | None = None,
        annotator: str = DEFAULT_ANNOTATOR,
    ) -> StepLabels:
        """Set fields of :data:`FIELDS` of one existing step in one transaction (None clears a field).

        ``replace_all``: fields not in ``values`` are cleared (a PUT). The step must exist (or lie within the
        recording's step count); a step is never added here. ``shown``: steps to adopt first (see :meth:`adopt`),
        audited under ``shown_by`` (default: ``actor``).
        Returns the step as it is now.
        """
        fingerprint, index, actor = _text("fingerprint", fingerprint), _index(index), _text("actor", actor)
        unknown = sorted(set(values) - set(FIELDS))
        if unknown:
            raise LabelError(f"unknown label fields {', '.join(unknown)} (known: {', '.join(FIELDS)})")
        values = {f: values.get(f) for f in FIELDS} if replace_all else dict(values)
        if values.get("target") is not None:
            t = values["target"]
            values["target"] = _target(t.point_base, t.candidate_id, t.object_name)
        shown, annotator = _checked_shown(shown), annotator_name(annotator)
        with self._transaction(actor, annotator) as change:
            self._adopt(change.conn, shown, shown_by or actor, annotator)
            stored, count = self._count(change, fingerprint)
            if self._get_step(change.conn, fingerprint, index, annotator) is None and (
                stored is None or index >= stored
            ):
                raise LabelError(f"{step_name(index)} does not exist (the recording has {count} steps stored)")
            return cast(StepLabels, self._put_step(change, fingerprint, index, {_STEP: True, **values}))

    def set_step_name(
        self, fingerprint: str, index: int, name: str, actor: str, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels:
        """Name a step (e.g. "tea bag"); returns the step."""
        return self._label(fingerprint, index, {"name": _text("step name", name)}, actor, annotator)

    def set_trigger(
        self, fingerprint: str, index: int, t_ns: int, actor: str, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels:
        """Set the trigger time t0 (ns); LabelError if it is after the step's first grasp."""
        return self._label(fingerprint, index, {"trigger": _time("trigger time", t_ns)}, actor, annotator)

    def set_first_grasp(
        self, fingerprint: str, index: int, t_ns: int, actor: str, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels:
        """Set the first grasp attempt time t_g (ns); LabelError if it is before the step's trigger."""
        return self._label(fingerprint, index, {"first_grasp": _time("first grasp time", t_ns)}, actor, annotator)

    def set_target(
        self,
        fingerprint: str,
        index: int,
        point_base: Sequence[float],
        candidate_id: int | None,
        object_name: str | None,
        actor: str,
        *,
        annotator: str = DEFAULT_ANNOTATOR,
    ) -> StepLabels:
        """Set the true target: a base-frame point, the candidate id it was picked on, an object name."""
        target = _target(point_base, candidate_id, object_name)
        return self._label(fingerprint, index, {"target": target}, actor, annotator)

    def clear(
        self, fingerprint: str, index: int, field: str | None, actor: str, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> StepLabels | None:
        """Clear one field of :data:`FIELDS` (None: all of them); the step stays. Returns it (None if it does not
        exist)."""
        if field is not None and field not in FIELDS:
            raise LabelError(f"unknown label field {field!r} (one of {', '.join(FIELDS)})")
        return self._set(fingerprint, index, dict.fromkeys([field] if field else FIELDS), actor, annotator)

    def undo(
        self, fingerprint: str, index: int, actor: str | None = None, *, annotator: str = DEFAULT_ANNOTATOR
    ) -> bool:
        """Revert the latest change to a step that is not undone yet; False when nothing is left to undo.

        Repeated undos walk the step back change by change. The undo is audited under ``actor`` (by default the
        actor of the change it reverts), each row naming the row it reverts in ``undoes``.
        """
        fingerprint, index = _text("fingerprint", fingerprint), _index(index)
        actor, annotator = _optional_text("actor", actor), annotator_name(annotator)
        with self._transaction(actor, annotator) as change:
            conn = change.conn
            (boundary,) = conn.execute(  # the latest step added or deleted: undo stops there
                "SELECT COALESCE(MAX(change_id), 0) FROM audit WHERE fingerprint = ? AND annotator = ?"
                " AND step_index IS NULL AND field = ?",
                (fingerprint, annotator, _STEP_COUNT),
            ).fetchone()
            (change_id,) = conn.execute(
                "SELECT MAX(a.change_id) FROM audit a WHERE a.fingerprint = ? AND a.annotator = ? AND a.step_index = ?"
                " AND a.undoes IS NULL AND a.change_id > ?"
                " AND NOT EXISTS (SELECT 1 FROM audit u WHERE u.undoes = a.id)",
                (fingerprint, annotator, index, boundary),
            ).fetchone()
            if change_id is None:
                return False
            rows = conn.execute(
                "SELECT id, actor, field, old_json FROM audit_trail"
                " WHERE change_id = ? AND fingerprint = ? AND annotator = ? AND step_index = ? ORDER BY id",
                (change_id, fingerprint, annotator, index),
            ).fetchall()
            if change.actor is None:
                change.actor = rows[0][1]
            values = {field: _load(field, old_json) for _, _, field, old_json in rows}
            self._put_step(change, fingerprint, index, values, {field: audit_id for audit_id, _, field, _ in rows})
            return True

    def merge(self, recordings: Iterable[RecordingLabels], actor: str, *, update_paths: bool = False) -> int:
        """Merge recordings and their steps in one transaction; returns the number of audit rows written.

        Each entry's steps are its ``annotator``'s. A label that is None in ``recordings`` leaves the stored one
        alone, steps and recordings not named stay as they are, and a known recording keeps its stored path unless
        ``update_paths``. Everything is validated first; on any LabelError nothing changes.
        """
        actor = _text("actor", actor)
        checked = [_checked_recording(rec) for rec in recordings]
        keys = [(r.fingerprint, r.annotator) for r in checked]
        if len(set(keys)) != len(keys):
            raise LabelError("a recording appears more than once for the same annotator")
        with self._transaction(actor) as change:
            for rec in checked:
                change.annotator = rec.annotator
                known = (
                    change.conn.execute("SELECT 1 FROM recordings WHERE fingerprint = ?", (rec.fingerprint,)).fetchone()
                    is not None
                )
                path = rec.path if update_paths or not known else None
                self._put_recording(change, rec.fingerprint, path, rec.scenario, rec.trial, rec.start_ns, rec.end_ns)
                for s in rec.steps:
                    values: dict[str, Any] = {
                        f: getattr(s, _ATTRIBUTES[f]) for f in FIELDS if getattr(s, _ATTRIBUTES[f]) is not None
                    }
                    try:
                        self._put_step(change, rec.fingerprint, s.index, {_STEP: True, **values})
                    except LabelError as exc:
                        raise LabelError(f"recording {rec.fingerprint}: {step_name(s.index)}: {exc}") from None
            return change.rows
