"""Ground truth of a simulated trial, stored as JSON beside (inside) its recording.

Written by the simulator; read by tests, by the label store's import and by
anyone checking an estimator against what the simulated operator really did.
Times are integer nanoseconds on the recording's clock; points are in the
robot base frame (metres).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.types import CameraIntrinsics

FORMAT = "guider-viz-ground-truth/1"
FILE_NAME = "ground_truth.json"


@dataclass(frozen=True)
class GroundTruthObject:
    """An object of the scene: id, name, pose, extents, bounding-box centre and grasp point."""

    object_id: int
    name: str
    T_base_object: tuple[tuple[float, ...], ...]
    size: tuple[float, float, float]
    center_base: tuple[float, float, float]
    grasp_point_base: tuple[float, float, float]


@dataclass(frozen=True)
class GroundTruthStep:
    """One step: its trigger, the first grasp attempt and the true target."""

    index: int
    name: str
    trigger_ns: int
    grasp_ns: int
    removed_ns: int  # from here on the grasped object is out of the scene
    target_object_id: int
    target_name: str


@dataclass(frozen=True)
class GroundTruth:
    """Everything the simulator knows about one trial."""

    scenario: str
    trial: int
    seed: int
    spec_hash: str
    steps: tuple[GroundTruthStep, ...]
    objects: tuple[GroundTruthObject, ...]
    intrinsics: CameraIntrinsics
    T_hand_camera: tuple[tuple[float, ...], ...]

    def object(self, object_id: int) -> GroundTruthObject:
        return next(o for o in self.objects if o.object_id == object_id)

    def save(self, folder: Path) -> Path:
        """Write ``ground_truth.json`` into ``folder`` atomically."""
        path = Path(folder) / FILE_NAME
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"format": FORMAT, **asdict(self)}, indent=1))
        tmp.replace(path)
        return path


def _matrix(rows) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(rows))


def ground_truth_path(recording_path: Path) -> Path:
    """Where the ground truth of a recording lives (inside a rosbag2 folder, beside a bare .mcap)."""
    recording_path = Path(recording_path)
    if recording_path.is_dir():
        return recording_path / FILE_NAME
    return recording_path.with_name(recording_path.stem + "." + FILE_NAME)


def load_ground_truth(recording_path: Path) -> GroundTruth | None:
    """The ground truth of a recording, or None when it has none; RecordingError if it is malformed."""
    path = ground_truth_path(recording_path)
    if not path.exists():
        return None
    try:
        raw = json.loads(path.read_text())
        if raw.get("format") != FORMAT:
            raise ValueError(f"format is {raw.get('format')!r}, expected {FORMAT!r}")
        return GroundTruth(
            scenario=raw["scenario"],
            trial=int(raw["trial"]),
            seed=int(raw["seed"]),
            spec_hash=raw["spec_hash"],
            steps=tuple(GroundTruthStep(**s) for s in raw["steps"]),
            objects=tuple(
                GroundTruthObject(
                    object_id=o["object_id"],
                    name=o["name"],
                    T_base_object=_matrix(o["T_base_object"]),
                    size=tuple(o["size"]),
                    center_base=tuple(o["center_base"]),
                    grasp_point_base=tuple(o["grasp_point_base"]),
                )
                for o in raw["objects"]
            ),
            intrinsics=CameraIntrinsics(**raw["intrinsics"]),
            T_hand_camera=_matrix(raw["T_hand_camera"]),
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise RecordingError(path, f"malformed ground truth: {exc}") from None
