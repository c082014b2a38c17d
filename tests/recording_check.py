"""Read all of a recording and say how far it loads: fully, partially, or not at all.

"All" is what a replay touches: the topic list, every colour and depth frame,
camera intrinsics, joint states, end-effector poses, Joy, TF, the robot
description and an RGB-D pair. A load is partial when something was skipped
(a warning of the source) or one of those could not be read (a GuiderVizError after the
file opened); it is an error when the file does not open. Anything other than
a GuiderVizError is a bug and propagates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from guider_viz.config import RecordingConfig
from guider_viz.errors import GuiderVizError
from guider_viz.recording.recording import Recording, open_recording

FULL, PARTIAL, ERROR = "full load", "partial load", "clean error"
_SERIES = ("intrinsics", "joint_states", "end_effector", "joy", "tf", "robot_description")


@dataclass(frozen=True)
class ReadReport:
    """How far a recording loads, and the error and warnings that say why not fully."""

    outcome: str
    problems: tuple[str, ...]


def _read_all(rec: Recording) -> list[str]:
    """Read every part of an open recording; the errors of the parts that could not be read."""
    errors = []
    try:
        rec.topics()
    except GuiderVizError as exc:
        errors.append(str(exc))
    for role in ("color", "depth"):
        if rec.profile.topic(role) is None:
            continue
        try:
            stream = getattr(rec, role)
        except GuiderVizError as exc:
            errors.append(str(exc))
            continue
        for i in range(len(stream)):
            try:
                stream.frame(i)
            except GuiderVizError as exc:
                errors.append(str(exc))
    for name in _SERIES:
        role = "camera_info" if name == "intrinsics" else name
        if rec.profile.topic(role) is not None:
            try:
                getattr(rec, name)
            except GuiderVizError as exc:
                errors.append(str(exc))
    if rec.profile.topic("color") and rec.profile.topic("depth"):
        try:
            if len(rec.color):
                rec.rgbd_at(int(rec.color.times_ns[len(rec.color) // 2]))
        except GuiderVizError as exc:
            errors.append(str(exc))
    return errors


def read_everything(path: str | Path, config: RecordingConfig | None = None) -> ReadReport:
    """Open the recording at ``path`` and read all of it."""
    try:
        rec = open_recording(path, config)
    except GuiderVizError as exc:
        return ReadReport(ERROR, (str(exc),))
    with rec:
        errors = _read_all(rec)
        problems = tuple(errors + rec.index.warnings)
    return ReadReport(PARTIAL if problems else FULL, problems)
