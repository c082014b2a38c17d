"""Suggested labels from the recording itself: a step's trigger and first grasp, for a person to accept or not.

Nothing here writes a label; the dashboard shows the suggestions and writes one only when its user accepts it.

Trigger: the trigger button's press (Joy, ``RecordingConfig.trigger_button``) nearest the step's trigger.

First grasp, the first of these sources that finds one after the step's trigger and before its end:

1. ``fingers``: the gripper's finger joints start closing: the first instant the opening (the finger joints'
   sum) has dropped :data:`CLOSING_M` below the widest it was since the trigger, stepped back to where it
   last stood within :data:`CLOSING_ONSET_M` of that widest opening;
2. ``gripper button``: the gripper button's first press (Joy, ``RecordingConfig.gripper_button``);
3. ``at rest``: the end effector (TCP) comes to rest: after moving :data:`MOVED_M` away from where it was at
   the trigger, its speed stays below :data:`REST_SPEED_M_S` for :data:`REST_S`; with candidates, only
   where the TCP is within :data:`NEAR_CANDIDATE_M` of one of their points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from guider_viz.kinematics_trace import TcpTrajectory
from guider_viz.recording import Recording
from guider_viz.types import Candidate

TRIGGER, FIRST_GRASP = "trigger", "first_grasp"
FINGERS, GRIPPER_BUTTON, AT_REST, TRIGGER_BUTTON = "fingers", "gripper button", "at rest", "trigger button"
#: The fingers close once the opening dropped this far below its widest since the trigger (m) ...
CLOSING_M = 0.002
#: ... and started closing where it last was this close to that widest opening (m).
CLOSING_ONSET_M = 0.0002
#: The end effector rests once it moved this far from its place at the trigger (m) ...
MOVED_M = 0.05
#: ... and then moves slower than this (m/s) ...
REST_SPEED_M_S = 0.02
#: ... for this long (s), ...
REST_S = 0.5
#: ... within this distance of a candidate's points, when candidates are given (m).
NEAR_CANDIDATE_M = 0.10


@dataclass(frozen=True)
class Suggestion:
    """A suggested label: which field (``trigger`` or ``first_grasp``), when (ns on the recording's clock), from
    what."""

    field: str
    t_ns: int
    source: str


def suggest_trigger(recording: Recording, trigger_ns: int, start_ns: int, end_ns: int) -> Suggestion | None:
    """The trigger press nearest ``trigger_ns`` within [``start_ns``, ``end_ns``), or None."""
    presses = np.asarray(recording.trigger_times_ns(), dtype=np.int64)
    presses = presses[(presses >= start_ns) & (presses < end_ns)]
    if len(presses) == 0:
        return None
    return Suggestion(TRIGGER, int(presses[np.argmin(np.abs(presses - trigger_ns))]), TRIGGER_BUTTON)


def fingers_closing(recording: Recording, trigger_ns: int, end_ns: int) -> int | None:
    """When the finger joints start closing after ``trigger_ns`` (before ``end_ns``); None without finger joints."""
    joints = recording.joint_states
    fingers = [j for j, name in enumerate(joints.names) if "finger" in name]
    if not fingers:
        return None
    keep = (joints.times_ns >= trigger_ns) & (joints.times_ns < end_ns)
    times, opening = joints.times_ns[keep], joints.positions[keep][:, fingers].sum(axis=1)
    if len(times) < 2:
        return None
    widest = np.maximum.accumulate(opening)
    closed = np.flatnonzero(opening < widest - CLOSING_M)
    if len(closed) == 0:
        return None
    first = int(closed[0])
    still_open = np.flatnonzero(opening[:first] >= widest[first] - CLOSING_ONSET_M)
    return int(times[still_open[-1] if len(still_open) else first])


def gripper_press(recording: Recording, trigger_ns: int, end_ns: int) -> int | None:
    """The gripper button's first press after ``trigger_ns`` (before ``end_ns``), or None."""
    presses = np.asarray(recording.gripper_times_ns(), dtype=np.int64)
    presses = presses[(presses > trigger_ns) & (presses < end_ns)]
    return int(presses[0]) if len(presses) else None


def _near(point: np.ndarray, candidates: tuple[Candidate, ...]) -> bool:
    return any(
        len(c.points_base) and float(np.min(np.linalg.norm(c.points_base - point, axis=1))) <= NEAR_CANDIDATE_M
        for c in candidates
    )


def comes_to_rest(
    tcp: TcpTrajectory, trigger_ns: int, end_ns: int, candidates: tuple[Candidate, ...] | None = None
) -> int | None:
    """When the TCP comes to rest after moving away from its place at ``trigger_ns`` (near a candidate, when given)."""
    path = tcp.between(trigger_ns, end_ns)
    keep = path.times_ns >= trigger_ns
    times, positions = path.times_ns[keep], path.positions[keep]
    if len(times) < 3:
        return None
    seconds = (times - times[0]) / 1e9
    speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / np.maximum(np.diff(seconds), 1e-9)
    moved = np.linalg.norm(positions - positions[0], axis=1) >= MOVED_M
    slow = speed < REST_SPEED_M_S
    start = None
    for i in range(len(speed)):
        if not (slow[i] and moved[i]):
            start = None
            continue
        if start is None:
            start = i
        if seconds[i + 1] - seconds[start] >= REST_S and (candidates is None or _near(positions[start], candidates)):
            return int(times[start])
    return None


def suggest_first_grasp(
    recording: Recording,
    tcp: TcpTrajectory | None,
    trigger_ns: int,
    end_ns: int,
    candidates: tuple[Candidate, ...] | None = None,
) -> Suggestion | None:
    """The first grasp suggested by the first source (in the module's order) that finds one, or None."""
    for source, find in (
        (FINGERS, lambda: fingers_closing(recording, trigger_ns, end_ns)),
        (GRIPPER_BUTTON, lambda: gripper_press(recording, trigger_ns, end_ns)),
        (AT_REST, lambda: None if tcp is None else comes_to_rest(tcp, trigger_ns, end_ns, candidates)),
    ):
        t_ns = find()
        if t_ns is not None:
            return Suggestion(FIRST_GRASP, t_ns, source)
    return None
