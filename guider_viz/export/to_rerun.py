"""A trial as one Rerun recording (.rrd): robot, point clouds, candidates, belief and labels on the ``time`` timeline.

Entities (the 3D ones in the robot's base frame, named by ``CoordinateFrame``)::

    /<robot>/...                              the URDF (Rerun's own loader), joints moved by the recorded states
    /transforms                               the joint transforms over time
    /cloud                                    the coloured point cloud of every RGB-D frame
    /candidates/step_<n>/candidate_<id>       each candidate's points, from its frame to the step's end
    /candidates/step_<n>/candidate_<id>/approach   its approach arrow to the grasp centre
    /overlays/step_<n>/<product>              each F_static product over the trigger frame (PNG)
    /belief/<estimator>/step_<n>/candidate_<id>    p_k(t), a scalar series
    /events/<name>                            labels and metric moments as text logs (span ends logged too)

``rerun-sdk`` is imported on first use (``pip install 'guider-viz[export]'``).
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
from tqdm import tqdm

from guider_viz.dashboard.overlays import Overlay, candidate_colors, overlay_colors
from guider_viz.dashboard.pointcloud import rgbd_to_points
from guider_viz.errors import GuiderVizError, RecordingError
from guider_viz.export.atomic import atomic_output
from guider_viz.export.to_mcap import slug
from guider_viz.export.trial import ExportedStep, ExportedTrial, trial_events
from guider_viz.kinematics_trace import camera_pose
from guider_viz.robot.model import panda_urdf_path, resolve_mesh_path

TIMELINE = "time"
#: Points of the cloud of one frame at most.
CLOUD_POINTS = 20_000
_MESH_REFERENCE = re.compile(r'filename="([^"]+)"')


def rerun_module() -> ModuleType:
    """``rerun``, or a GuiderVizError telling which extra to install."""
    try:
        import rerun
    except ImportError:
        raise GuiderVizError("the Rerun export needs rerun-sdk: pip install 'guider-viz[export]'") from None
    return rerun


def candidate_entity(step_number: int, candidate_id: int) -> str:
    return f"candidates/step_{step_number}/candidate_{candidate_id}"


def belief_entity(estimator: str, step_number: int, candidate_id: int) -> str:
    return f"belief/{slug(estimator)}/step_{step_number}/candidate_{candidate_id}"


def _timestamps(times_ns: np.ndarray) -> np.ndarray:
    return np.asarray(times_ns, dtype=np.int64).astype("datetime64[ns]")


def _urdf_with_absolute_meshes(trial: ExportedTrial, folder: Path) -> Path:
    """The trial's URDF (recorded, else the bundled Panda) with every mesh reference an absolute path."""
    text = trial.session.recording.robot_description or panda_urdf_path().read_text()
    root = panda_urdf_path().parent
    fixed = _MESH_REFERENCE.sub(lambda m: f'filename="{resolve_mesh_path(m.group(1), root)}"', text)
    path = folder / "robot.urdf"
    path.write_text(fixed)
    return path


def _log_robot(rr: ModuleType, rec, trial: ExportedTrial, folder: Path) -> None:
    urdf = _urdf_with_absolute_meshes(trial, folder)
    rec.log_file_from_path(urdf, static=True)
    tree = rr.urdf.UrdfTree.from_file_path(urdf)
    states = trial.session.recording.joint_states
    index = [rr.TimeColumn(TIMELINE, timestamp=_timestamps(states.times_ns))]
    for joint in tree.joints():
        if joint.num_values == 1 and joint.name in states.names:
            values = states.positions[:, states.names.index(joint.name)]
            rec.send_columns("transforms", indexes=index, columns=joint.compute_transform_columns(values, clamp=False))


def _log_clouds(rr: ModuleType, rec, trial: ExportedTrial, progress: bool) -> None:
    rec.log("cloud", rr.CoordinateFrame(trial.session.robot.base_link), static=True)
    recording = trial.session.recording
    for t in tqdm(recording.color.times_ns, desc="point clouds", unit="frame", disable=not progress, leave=False):
        try:
            frame = recording.rgbd_at(int(t))
        except RecordingError:
            continue  # no depth near this colour frame
        if frame.intrinsics is None:
            return
        T_base_camera = camera_pose(recording, trial.session.robot, frame.stamp_ns)
        points, colors = rgbd_to_points(
            frame.color.rgb, frame.depth.depth_m, frame.intrinsics, T_base_camera, CLOUD_POINTS
        )
        rec.set_time(TIMELINE, timestamp=np.datetime64(frame.stamp_ns, "ns"))
        rec.log("cloud", rr.Points3D(points, colors=colors, radii=0.0015))


def _log_step(rr: ModuleType, rec, trial: ExportedTrial, step: ExportedStep) -> None:
    replay = step.replay
    base = trial.session.robot.base_link
    colors = candidate_colors(len(replay.candidates))
    rec.set_time(TIMELINE, timestamp=np.datetime64(replay.frame_ns, "ns"))
    group = f"candidates/step_{step.number}"
    rec.log(group, rr.CoordinateFrame(base), static=True)
    for k, c in enumerate(replay.candidates):
        entity = candidate_entity(step.number, c.candidate_id)
        rec.log(entity, rr.Points3D(c.points_base, colors=colors[k], radii=0.002))
        rec.log(entity, rr.AnyValues(object_id=c.object_id, kind=c.kind.value, prior=c.probability))
        rec.log(
            f"{entity}/approach",
            rr.Arrows3D(
                origins=[c.anchor_base - 0.08 * c.approach_base],
                vectors=[0.08 * c.approach_base],
                colors=colors[k],
                labels=[f"c{c.candidate_id}"],
            ),
        )
    stream = trial.session.recording.color
    color = stream.color_frame(stream.nearest(replay.frame_ns))
    if replay.maps.saliency.shape == color.rgb.shape[:2]:
        for overlay in Overlay:
            if overlay is not Overlay.NONE:
                picture = cv2.cvtColor(overlay_colors(color.rgb, replay.maps, overlay), cv2.COLOR_RGB2BGR)
                png = cv2.imencode(".png", picture)[1].tobytes()
                rec.log(
                    f"overlays/step_{step.number}/{slug(overlay.name)}",
                    rr.EncodedImage(contents=png, media_type="image/png"),
                )
    for estimator, trace in replay.traces.items():
        index = [rr.TimeColumn(TIMELINE, timestamp=_timestamps(trace.times_ns))]
        for j, candidate_id in enumerate(trace.candidate_ids):
            rec.send_columns(
                belief_entity(estimator, step.number, candidate_id),
                indexes=index,
                columns=rr.Scalars.columns(scalars=trace.probabilities[:, j]),
            )
    rec.set_time(TIMELINE, timestamp=np.datetime64(replay.window.end_ns, "ns"))
    for c in replay.candidates:
        entity = candidate_entity(step.number, c.candidate_id)
        rec.log(entity, rr.Clear(recursive=False))
        rec.log(f"{entity}/approach", rr.Clear(recursive=False))


def _log_events(rr: ModuleType, rec, trial: ExportedTrial) -> None:
    for event in trial_events(trial):
        if event.metadata.get("untimed"):
            continue
        entity = f"events/{event.name}"
        text = f"{event.name}: " + ", ".join(f"{k}={v}" for k, v in event.metadata.items())
        rec.set_time(TIMELINE, timestamp=np.datetime64(event.start_ns, "ns"))
        rec.log(entity, rr.TextLog(text, level="INFO"), rr.AnyValues(**event.metadata, end_ns=str(event.end_ns)))
        if event.end_ns != event.start_ns:
            rec.set_time(TIMELINE, timestamp=np.datetime64(event.end_ns, "ns"))
            rec.log(entity, rr.TextLog(f"{event.name} ends", level="DEBUG"))


def write_rrd(trial: ExportedTrial, out: str | Path, *, progress: bool = False) -> Path:
    """Write the trial to ``out`` (.rrd), atomically; returns ``out``."""
    rr = rerun_module()
    out = Path(out)
    with atomic_output(out) as tmp:
        rec = rr.RecordingStream("guider-viz", recording_id=trial.session.recording.fingerprint, send_properties=False)
        rec.save(tmp)
        with tempfile.TemporaryDirectory(prefix="guider-viz-rrd-") as folder:
            _log_robot(rr, rec, trial, Path(folder))
            _log_clouds(rr, rec, trial, progress)
            for step in trial.steps:
                _log_step(rr, rec, trial, step)
            _log_events(rr, rec, trial)
            rec.flush()
        rec.disconnect()
    return out
