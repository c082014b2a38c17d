"""A trial as one MCAP for Foxglove / Lichtblick: the original topics plus GUIDER's results on topics of their own.

Everything is ROS 2 (CDR with ``ros2msg`` schemas), so ``ros2 bag``, rosbags
and the mcap tools read the file as well as the viewers do::

    /guider/candidates                    visualization_msgs/MarkerArray  at each step's frame: the candidates'
                                          points, approach arrows and names (in the robot base frame)
    /guider/belief_markers/<estimator>    visualization_msgs/MarkerArray  at each belief sample: a sphere per
                                          candidate at its grasp centre, sized and labelled by p_k(t)
    /guider/belief/<estimator>/step_<n>/candidate_<id>
                                          std_msgs/Float64  p_k(t), one series per candidate (Plot panel:
                                          ``/guider/belief/guider/step_1/candidate_3.data``)
    /guider/overlay/<product>             sensor_msgs/CompressedImage  each F_static product over the trigger frame
    /guider/events                        foxglove_msgs/Event  labels (trigger, first grasp, target) and metric
                                          moments (step window, t_s, t_s + TCP), name and values in metadata

The file appears only when complete.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from guider_viz.dashboard.overlays import Overlay, candidate_colors, overlay_colors
from guider_viz.errors import GuiderVizError
from guider_viz.export.atomic import atomic_output
from guider_viz.export import ros_messages as ros
from guider_viz.export.trial import ExportedStep, ExportedTrial, trial_events
from guider_viz.geometry import matrix_to_quaternion
from guider_viz.recording import images, messages
from guider_viz.recording.convert import copy_messages
from guider_viz.recording.writer import RecordingWriter

CANDIDATES_TOPIC = "/guider/candidates"
EVENTS_TOPIC = "/guider/events"
#: Points of one candidate drawn at most (a regular subsample beyond).
MAX_MARKER_POINTS = 2000
#: Belief spheres are redrawn at most this often (the numeric series keep every sample).
MARKER_RATE_HZ = 10.0
_ADD, _DELETEALL = 0, 3
_ARROW, _SPHERE, _POINTS, _TEXT = 0, 2, 8, 9


def slug(text: str) -> str:
    """A topic name part: lower case, ``[a-z0-9_]``."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_") or "x"


def belief_topic(estimator: str, step_number: int, candidate_id: int) -> str:
    return f"/guider/belief/{slug(estimator)}/step_{step_number}/candidate_{candidate_id}"


def belief_markers_topic(estimator: str) -> str:
    return f"/guider/belief_markers/{slug(estimator)}"


def overlay_topic(overlay: Overlay) -> str:
    return f"/guider/overlay/{slug(overlay.name)}"


def _point(p: np.ndarray) -> Any:
    return ros.make("geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _color(rgb: np.ndarray, alpha: float = 1.0) -> Any:
    r, g, b = (float(c) / 255 for c in rgb[:3])
    return ros.make("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=float(alpha))


def _pose(position: np.ndarray, R: np.ndarray | None = None) -> Any:
    q = matrix_to_quaternion(np.eye(3) if R is None else R)
    return ros.make(
        "geometry_msgs/msg/Pose",
        position=_point(position),
        orientation=ros.make("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _scale(x: float, y: float, z: float) -> Any:
    return ros.make("geometry_msgs/msg/Vector3", x=float(x), y=float(y), z=float(z))


def _marker(t_ns: int, frame: str, ns: str, marker_id: int, kind: int, **fields: Any) -> Any:
    return ros.make(
        ros.MARKER, header=messages.make_header(t_ns, frame), ns=ns, id=int(marker_id), type=kind, action=_ADD, **fields
    )


def _rotation_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +x onto ``direction`` (the way Marker arrows point)."""
    x = direction / max(float(np.linalg.norm(direction)), 1e-12)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def _delete_all(t_ns: int, frame: str) -> Any:
    return ros.make(ros.MARKER, header=messages.make_header(t_ns, frame), action=_DELETEALL)


def candidate_markers(step: ExportedStep, frame: str) -> Any:
    """The step's candidates at its frame time: points, approach arrow and name of each (after clearing the last
    step's)."""
    replay = step.replay
    t = replay.frame_ns
    colors = candidate_colors(len(replay.candidates))
    markers = [_delete_all(t, frame)]
    for k, c in enumerate(replay.candidates):
        points = c.points_base[:: max(1, -(-len(c.points_base) // MAX_MARKER_POINTS))]
        markers.append(
            _marker(
                t,
                frame,
                "points",
                c.candidate_id,
                _POINTS,
                pose=_pose(np.zeros(3)),
                scale=_scale(0.004, 0.004, 0),
                color=_color(colors[k], 0.9),
                points=[_point(p) for p in points],
            )
        )
        markers.append(
            _marker(
                t,
                frame,
                "approach",
                c.candidate_id,
                _ARROW,
                pose=_pose(c.anchor_base - 0.08 * c.approach_base, _rotation_to(c.approach_base)),
                scale=_scale(0.08, 0.006, 0.006),
                color=_color(colors[k]),
            )
        )
        markers.append(
            _marker(
                t,
                frame,
                "name",
                c.candidate_id,
                _TEXT,
                pose=_pose(c.anchor_base + [0, 0, 0.04]),
                scale=_scale(0, 0, 0.02),
                color=_color(colors[k]),
                text=f"c{c.candidate_id} (object {c.object_id}) p0={c.probability:.2f}",
            )
        )
    return ros.make(ros.MARKER_ARRAY, markers=markers)


def _paced(times_ns: np.ndarray, period_ns: int) -> list[int]:
    """Indices of samples at least ``period_ns`` apart, from the first, and the last one."""
    keep, next_ns = [], None
    for i, t in enumerate(times_ns):
        if next_ns is None or t >= next_ns:
            keep.append(i)
            next_ns = int(t) + period_ns
    if len(times_ns) and keep[-1] != len(times_ns) - 1:
        keep.append(len(times_ns) - 1)
    return keep


def _belief_marker_arrays(step: ExportedStep, estimator: str, frame: str) -> Iterator[tuple[int, Any]]:
    """Per belief sample of one estimator: a sphere per candidate at its grasp centre, diameter and text by p_k(t)."""
    replay = step.replay
    trace = replay.traces[estimator]
    colors = candidate_colors(len(replay.candidates))
    by_id = {c.candidate_id: (k, c) for k, c in enumerate(replay.candidates)}
    for i in _paced(trace.times_ns, int(1e9 / MARKER_RATE_HZ)):
        t = int(trace.times_ns[i])
        markers = [_delete_all(t, frame)] if i == 0 else []
        for j, candidate_id in enumerate(trace.candidate_ids):
            k, c = by_id[candidate_id]
            p = float(trace.probabilities[i, j])
            size = 0.01 + 0.06 * p
            markers.append(
                _marker(
                    t,
                    frame,
                    "p",
                    candidate_id,
                    _SPHERE,
                    pose=_pose(c.anchor_base),
                    scale=_scale(size, size, size),
                    color=_color(colors[k], 0.35 + 0.6 * p),
                )
            )
            markers.append(
                _marker(
                    t,
                    frame,
                    "p_text",
                    candidate_id,
                    _TEXT,
                    pose=_pose(c.anchor_base + [0, 0, 0.07]),
                    scale=_scale(0, 0, 0.018),
                    color=_color(colors[k]),
                    text=f"{p:.2f}",
                )
            )
        yield t, ros.make(ros.MARKER_ARRAY, markers=markers)
    yield replay.window.end_ns, ros.make(ros.MARKER_ARRAY, markers=[_delete_all(replay.window.end_ns, frame)])


def step_messages(trial: ExportedTrial, step: ExportedStep) -> Iterator[tuple[str, str, int, Any]]:
    """``(topic, type, log time, message)`` of everything one step adds (a std_msgs/Float64 as its float)."""
    session = trial.session
    frame = session.robot.base_link
    replay = step.replay
    yield CANDIDATES_TOPIC, ros.MARKER_ARRAY, replay.frame_ns, candidate_markers(step, frame)
    for estimator, trace in replay.traces.items():
        for j, candidate_id in enumerate(trace.candidate_ids):
            topic = belief_topic(estimator, step.number, candidate_id)
            for t, p in zip(trace.times_ns, trace.probabilities[:, j]):
                yield topic, ros.FLOAT64, int(t), float(p)
        if replay.candidates:
            for t, array in _belief_marker_arrays(step, estimator, frame):
                yield belief_markers_topic(estimator), ros.MARKER_ARRAY, t, array
    stream = session.recording.color
    color = stream.color_frame(stream.nearest(replay.frame_ns))
    for overlay in Overlay:
        if overlay is Overlay.NONE or replay.maps.saliency.shape != color.rgb.shape[:2]:
            continue
        picture = overlay_colors(color.rgb, replay.maps, overlay)
        yield (
            overlay_topic(overlay),
            messages.COMPRESSED_IMAGE,
            replay.frame_ns,
            images.encode_compressed_color(replay.frame_ns, color.frame_id, picture, "png"),
        )


def write_mcap(trial: ExportedTrial, out: str | Path, *, progress: bool = False) -> Path:
    """Write the trial's recording and results to ``out`` (.mcap), atomically; returns ``out``."""
    out = Path(out)
    rec = trial.session.recording
    if out.resolve() == rec.source_path.resolve():
        raise GuiderVizError(f"{out}: the export would overwrite its own recording")
    with atomic_output(out) as tmp:
        with RecordingWriter(tmp) as writer:
            copy_messages(rec, writer, progress)
            for step in trial.steps:
                for topic, type_name, t_ns, message in step_messages(trial, step):
                    data = ros.float64_cdr(message) if type_name == ros.FLOAT64 else ros.serialize(message, type_name)
                    writer.write_serialized(topic, type_name, data, t_ns, schema=ros.schema_text(type_name))
            for event in trial_events(trial):
                if event.metadata.get("untimed"):  # a label with no time has no place on a timeline
                    continue
                writer.write_serialized(
                    EVENTS_TOPIC,
                    ros.EVENT,
                    ros.serialize(ros.event_message(event), ros.EVENT),
                    event.start_ns,
                    schema=ros.schema_text(ros.EVENT),
                )
    return out
