"""End-effector (or hand) trajectories from a plain CSV file: a header with ``t, x, y, z``, one sample a row.

Times are seconds and positions metres unless other units are given (``time_unit`` one of
s, ms, us, ns; ``length_unit`` one of m, cm, mm). Extra columns are ignored; blank lines
and lines starting with ``#`` are skipped. Rows must be in time order; a row with a
non-finite value is an error (name the line), not a silent gap.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.goals import LENGTH_UNITS

#: Time units, in nanoseconds.
TIME_UNITS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0}
#: A trajectory CSV larger than this is refused before reading it.
MAX_CSV_BYTES = 512 * 1024 * 1024
_COLUMNS = ("t", "x", "y", "z")
_TIME_ALIASES = ("t", "time", "timestamp", "stamp")


@dataclass(frozen=True)
class Trajectory:
    """A named trajectory: sample times (ns, strictly increasing) and positions (N, 3) in metres."""

    name: str
    times_ns: np.ndarray
    positions: np.ndarray


def load_trajectory_csv(path: str | Path, time_unit: str = "s", length_unit: str = "m") -> Trajectory:
    """Read a ``t, x, y, z`` CSV (see the module docstring); the trajectory is named after the file's stem."""
    path = Path(path)
    if time_unit not in TIME_UNITS:
        raise RecordingError(path, f"time unit {time_unit!r} is not one of {', '.join(TIME_UNITS)}")
    if length_unit not in LENGTH_UNITS:
        raise RecordingError(path, f"length unit {length_unit!r} is not one of {', '.join(LENGTH_UNITS)}")
    try:
        size = path.stat().st_size
        if size > MAX_CSV_BYTES:
            raise RecordingError(path, f"{size} bytes is too large for a trajectory CSV (at most {MAX_CSV_BYTES})")
        with path.open(newline="", encoding="utf-8") as f:
            rows = [(i, r) for i, r in enumerate(csv.reader(f), start=1) if r and not r[0].lstrip().startswith("#")]
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise RecordingError(path, f"not a CSV text file: {exc}") from None
    if not rows:
        raise RecordingError(path, "empty CSV: expected a header with t, x, y, z")
    header = [h.strip().lower() for h in rows[0][1]]
    time_column = next((header.index(a) for a in _TIME_ALIASES if a in header), None)
    missing = [c for c in _COLUMNS[1:] if c not in header]
    if time_column is None or missing:
        raise RecordingError(path, f"the header must name t, x, y, z; got {rows[0][1]}")
    columns = [time_column] + [header.index(c) for c in _COLUMNS[1:]]
    values = np.empty((len(rows) - 1, 4))
    for k, (line, row) in enumerate(rows[1:]):
        try:
            values[k] = [float(row[c]) for c in columns]
        except (IndexError, ValueError):
            raise RecordingError(path, f"line {line}: expected numbers in columns t, x, y, z, got {row}") from None
        if not all(math.isfinite(v) for v in values[k]):
            raise RecordingError(path, f"line {line}: values must be finite, got {row}")
    if len(values) < 2:
        raise RecordingError(path, "a trajectory needs at least 2 samples")
    times_ns = np.round(values[:, 0] * TIME_UNITS[time_unit]).astype(np.int64)
    if np.any(np.diff(times_ns) <= 0):
        line = rows[1 + int(np.argmax(np.diff(times_ns) <= 0)) + 1][0]
        raise RecordingError(path, f"line {line}: times must be strictly increasing")
    return Trajectory(path.stem, times_ns, values[:, 1:] * LENGTH_UNITS[length_unit])


def write_trajectory_csv(path: str | Path, times_ns: np.ndarray, positions: np.ndarray) -> None:
    """Write ``t, x, y, z`` in seconds and metres (what :func:`load_trajectory_csv` reads by default)."""
    rows = np.column_stack([np.asarray(times_ns, dtype=np.int64) / 1e9, np.asarray(positions, dtype=float)])
    np.savetxt(path, rows, delimiter=",", header="t,x,y,z", comments="", fmt=("%.9f", "%.6f", "%.6f", "%.6f"))
