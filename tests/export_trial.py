"""A small simulated trial for the export tests (one step, 320x240 at 1 Hz), and its report."""

from __future__ import annotations

import csv
from pathlib import Path

from guider_viz.cli import main
from guider_viz.sim.trial import SimSettings, StepSpec, TrialSpec, simulate_trial
from guider_viz.types import CameraIntrinsics

SETTINGS = SimSettings(
    camera_rate_hz=1.0,
    joint_rate_hz=25.0,
    joy_rate_hz=12.5,
    intrinsics=CameraIntrinsics(320, 240, 190.0, 190.0, 159.5, 119.5),
)
SPEC = TrialSpec("fetching_medicine", 9, 4242, (StepSpec("med 1", "medicine_pack_2"),))
#: Replay options shared by export and evaluate: fixed latency makes t_s the same in both runs.
REPLAY = ["--estimator", "all", "--latency", "fixed", "--fixed-latency", "0.4", "--no-cache"]


def make_trial(folder: Path) -> Path:
    """The simulated recording (a rosbag2 folder with ground truth) under ``folder``."""
    path = folder / SPEC.recording_name
    simulate_trial(SPEC, path, SETTINGS)
    return path


def report_rows(recording: Path, out: Path, db: Path) -> list[dict[str, str]]:
    """steps.csv of ``guider-viz evaluate`` with the export's replay options."""
    assert main(["evaluate", str(recording), "--out", str(out), "--db", str(db), *REPLAY]) == 0
    with open(out / "steps.csv", newline="") as f:
        return list(csv.DictReader(f))
