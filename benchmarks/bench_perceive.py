"""One ``guider-viz perceive`` on a 1280x720 image pair, start-up included: wall and CPU seconds per phase.

The frame is a lab frame (guider_viz.sim.lab: a static D435-like camera, the arm in view) written as
PNGs with its camera pose and joint state. Each run is a new process, as a user's command is; the
baseline, measured in the same run, is a process that only imports what the pipeline cannot do
without (numpy, OpenCV, scikit-learn's clustering, open3d): the ratio is what perceive costs beyond
its third-party imports. The target is under 3 s of wall time on an idle machine.

    python benchmarks/bench_perceive.py [--repeats 5]

The machine is shared (2 cores, other jobs running): wall times are mostly waiting for a core there,
so CPU seconds are printed beside them; medians, never assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from guider_viz.sim.lab import render_lab_frame

TARGET_WALL_S = 3.0
GUIDER_VIZ = Path(sys.executable).with_name("guider-viz")
BASELINE = "import numpy, cv2, sklearn.cluster, open3d"
PHASE = re.compile(r"time:\s+([\d.]+) s wall\s+([\d.]+) s CPU  (.+)")


def _write_frame(folder: Path) -> list[str]:
    """The lab frame as perceive's input files; the command-line arguments that read them."""
    frame = render_lab_frame("lab_kitchen", 7, 1)
    cv2.imwrite(str(folder / "C.png"), np.ascontiguousarray(frame.rgb[..., ::-1]))
    cv2.imwrite(str(folder / "D.png"), np.round(frame.depth_m * 1000).astype(np.uint16))
    (folder / "T_base_camera.json").write_text(json.dumps(np.asarray(frame.T_base_camera).tolist()))
    (folder / "joints.json").write_text(json.dumps({k: float(v) for k, v in frame.joint_positions.items()}))
    k = frame.intrinsics
    return [
        *("--color", str(folder / "C.png"), "--depth", str(folder / "D.png")),
        *("--intrinsics", f"{k.fx},{k.fy},{k.cx},{k.cy}", "--camera-pose", str(folder / "T_base_camera.json")),
        *("--joints", str(folder / "joints.json"), "--out", str(folder / "out"), "--profile"),
    ]


def _timed(argv: list[str]) -> tuple[float, float, str]:
    """Wall and CPU seconds (user + system) of one child process, and its output."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="processes of each kind (medians over them)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        perceive = [str(GUIDER_VIZ), "perceive", *_write_frame(Path(tmp))]
        _timed(perceive)  # the first run writes the robot mesh cache
        loads, runs, floor = [], [], []
        for _ in range(args.repeats):  # interleaved, so both see the same load
            loads.append(os.getloadavg()[0])
            floor.append(_timed([sys.executable, "-c", BASELINE])[:2])
            runs.append(_timed(perceive))
    phases: dict[str, list[tuple[float, float]]] = {}
    for _, _, out in runs:
        for m in PHASE.finditer(out):
            if "stage " not in m.group(3):
                phases.setdefault(m.group(3), []).append((float(m.group(1)), float(m.group(2))))
    print(f"{args.repeats} runs each, load average {min(loads):.2f} to {max(loads):.2f} ({os.cpu_count()} cores)")
    print(f"  {'phase':<72} {'wall s':>7} {'CPU s':>7}")
    for name, values in phases.items():
        wall, cpu = (statistics.median(v[i] for v in values) for i in (0, 1))
        print(f"  {name:<72} {wall:7.3f} {cpu:7.3f}")
    wall, cpu = (statistics.median(r[i] for r in runs) for i in (0, 1))
    base_wall, base_cpu = (statistics.median(r[i] for r in floor) for i in (0, 1))
    print(f"  {'perceive, the whole process (exit included)':<72} {wall:7.3f} {cpu:7.3f}")
    print(f"  {'baseline: ' + BASELINE:<72} {base_wall:7.3f} {base_cpu:7.3f}")
    print(f"ratio perceive / baseline: wall {wall / base_wall:.2f}, CPU {cpu / base_cpu:.2f}")
    print(f"target: under {TARGET_WALL_S:g} s wall on an idle machine; median wall here {wall:.2f} s, CPU {cpu:.2f} s")


if __name__ == "__main__":
    main()
