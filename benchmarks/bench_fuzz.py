"""Fuzz benchmark: thousands of truncated and bit-flipped recordings, read in full under a time limit.

The samples are a small MCAP of many chunks and ROS 1 bags (uncompressed and
lz4) with every role; each case cuts one at a seeded byte or flips a seeded
bit (a third of them in the first and last 4 KiB), then opens it and reads
all of it. Prints the outcome counts (clean error / partial load / full load)
per sample and overall, and cases per second; exits 1 on any traceback or hang.

Then the decompression bombs of tests/bombs.py (image headers claiming
gigapixels, chunks inflating to hundreds of megabytes, thousands of small
chunks): each guider-viz command that reads a recording (info, import,
perceive, evaluate) runs on each bomb in its own process, and its wall time and
peak memory (its own maximum resident set) are printed beside the same command
on a small valid recording of the same layout (the baseline, measured in the
same run). Exits 1 when a command crashes (a traceback), or exceeds the targets:
1 GB, and 10 s beyond the same command on the baseline (most of a command's
time on a tiny file is starting Python and loading the robot and the models).

    python benchmarks/bench_fuzz.py [--cases 5000] [--seed 0] [--time-limit 10] [--no-bombs]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the mutations and watchdog the CI test uses

from bombs import BOMBS, write_image_bomb  # noqa: E402
from fuzzing import Hang, mutations, run_case  # noqa: E402

from guider_viz.recording import RecordingWriter
from guider_viz.types import CameraIntrinsics, StampedTransform

INTRINSICS = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
PEAK_LIMIT_BYTES = 1 << 30
TIME_LIMIT_S = 10.0
GUIDER_VIZ = [sys.executable, "-m", "guider_viz.cli"]
T0 = 1_700_000_000_000_000_000


def write_sample_mcap(path: Path, n: int = 4) -> None:
    """Colour, depth, camera info, joint states, Joy and TF in 4 KiB chunks."""
    rng = np.random.default_rng(0)
    with RecordingWriter(path, chunk_size=4096) as w:
        for i in range(n):
            t = T0 + i * 100_000_000
            w.write_color("/camera/camera/color/image_raw", t, "cam", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
            w.write_depth(
                "/camera/camera/aligned_depth_to_color/image_raw",
                t,
                "cam",
                0.3 + rng.random((48, 64)).astype(np.float32),
            )
            w.write_camera_info("/camera/camera/color/camera_info", t, "cam", INTRINSICS)
            w.write_joint_state("/joint_states", t, ["j1", "j2"], [0.1 * i, -0.2 * i])
            w.write_joy("/joy", t, [0.0], [int(i == 2)])
            w.write_transforms("/tf", t, [StampedTransform(t, "base", "hand", np.eye(4))])
        w.write_string("/robot_description", T0, "<robot name='r'/>")


def write_sample_bag(path: Path, compression: str, n: int = 4) -> None:
    """A ROS 1 bag (8 KB chunks) with colour, depth, camera info, joint states and /tf."""
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    types = store.types
    rng = np.random.default_rng(0)

    def header(t: int, frame: str):
        return types["std_msgs/msg/Header"](
            seq=0, stamp=types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id=frame
        )

    bag = Bag1Writer(path)
    bag.chunk_threshold = 8_000
    if compression != "none":
        bag.set_compression(Bag1Writer.CompressionFormat[compression.upper()])
    with bag:
        topics = {
            "/camera/color/image_raw": "sensor_msgs/msg/Image",
            "/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
            "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
            "/joint_states": "sensor_msgs/msg/JointState",
            "/tf": "tf2_msgs/msg/TFMessage",
        }
        conns = {topic: bag.add_connection(topic, type_name, typestore=store) for topic, type_name in topics.items()}
        for i in range(n):
            t = T0 + i * 100_000_000
            rgb = rng.integers(0, 255, 48 * 64 * 3, dtype=np.uint8)
            depth = rng.integers(300, 900, 48 * 64, dtype=np.uint16).view(np.uint8)
            msgs = {
                "/camera/color/image_raw": types["sensor_msgs/msg/Image"](
                    header=header(t, "cam"), height=48, width=64, encoding="rgb8", is_bigendian=0, step=192, data=rgb
                ),
                "/camera/aligned_depth_to_color/image_raw": types["sensor_msgs/msg/Image"](
                    header=header(t, "cam"), height=48, width=64, encoding="16UC1", is_bigendian=0, step=128, data=depth
                ),
                "/camera/color/camera_info": types["sensor_msgs/msg/CameraInfo"](
                    header=header(t, "cam"),
                    height=48,
                    width=64,
                    distortion_model="plumb_bob",
                    D=np.zeros(5),
                    K=INTRINSICS.K.reshape(-1),
                    R=np.eye(3).reshape(-1),
                    P=np.zeros(12),
                    binning_x=0,
                    binning_y=0,
                    roi=types["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                ),
                "/joint_states": types["sensor_msgs/msg/JointState"](
                    header=header(t, ""),
                    name=["j1", "j2"],
                    position=np.array([0.1 * i, 0.2]),
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                ),
                "/tf": types["tf2_msgs/msg/TFMessage"](
                    transforms=[
                        types["geometry_msgs/msg/TransformStamped"](
                            header=header(t, "base"),
                            child_frame_id="hand",
                            transform=types["geometry_msgs/msg/Transform"](
                                translation=types["geometry_msgs/msg/Vector3"](x=0.1 * i, y=0.0, z=0.5),
                                rotation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                            ),
                        )
                    ]
                ),
            }
            for topic, msg in msgs.items():
                bag.write(conns[topic], t, store.serialize_ros1(msg, topics[topic]))


def _commands(path: Path, folder: Path) -> dict[str, list[str]]:
    """The commands that read a recording, on ``path`` (outputs under ``folder``)."""
    out = folder / f"out_{path.stem}"
    return {
        "info": [*GUIDER_VIZ, "info", str(path)],
        "import": [*GUIDER_VIZ, "import", str(path), str(out / "imported.mcap"), "--force", "--no-progress"],
        "perceive": [*GUIDER_VIZ, "perceive", str(path), "--step", "1", "--out", str(out / "perceive")],
        "evaluate": [
            *GUIDER_VIZ,
            "evaluate",
            str(path),
            "--out",
            str(out / "report"),
            "--db",
            str(out / "labels.sqlite"),
            "--no-cache",
        ],
    }


def _measure(command: list[str], log: Path, timeout_s: float) -> tuple[float, int, int, str]:
    """Wall seconds, peak resident bytes, exit code and output of ``command`` in its own process."""
    start = time.perf_counter()
    with open(log, "w") as out:
        child = subprocess.Popen(
            command,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, GUIDER_VIZ_CACHE=str(log.with_suffix(".cache"))),
        )
    while True:
        pid, status, usage = os.wait4(child.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() - start > timeout_s:
            child.kill()
        time.sleep(0.02)
    seconds = time.perf_counter() - start
    child.returncode = os.waitstatus_to_exitcode(status)
    return seconds, usage.ru_maxrss * 1024, child.returncode, log.read_text(errors="replace")


def run_bombs(folder: Path) -> list[str]:
    """Every command on every bomb and on the baseline; prints a table; returns the failures."""
    import cv2

    ok, jpeg = cv2.imencode(".jpg", np.full((48, 64, 3), 128, np.uint8))
    baseline = folder / "baseline_valid.mcap"
    write_image_bomb(baseline, jpeg.tobytes())  # the image bombs' layout with an honest 64x48 JPEG
    for name, write in BOMBS.items():
        write(folder / name)
    failures = []
    worst_s, worst_extra, worst_bytes = (0.0, ""), (0.0, ""), (0, "")
    base_s: dict[str, float] = {}
    print(
        f"\n{'recording':<30} {'bytes':>8} {'command':<9} {'seconds':>8} {'ratio':>6} {'peak MB':>8}  exit  last line"
    )
    for name in ["baseline_valid.mcap", *BOMBS]:
        path = folder / name
        for command_name, command in _commands(path, folder).items():
            seconds, peak, code, out = _measure(command, folder / f"{name}.{command_name}.log", 6 * TIME_LIMIT_S)
            base_s.setdefault(command_name, seconds)
            last = next((line for line in reversed(out.strip().splitlines()) if line.strip()), "")
            print(
                f"{name:<30} {path.stat().st_size:>8} {command_name:<9} {seconds:>8.2f} "
                f"{seconds / base_s[command_name]:>6.2f} "
                f"{peak / 1e6:>8.0f}  {code:>4}  {last[:80]}"
            )
            if name != "baseline_valid.mcap":
                what = f"{command_name} {name}"
                worst_s, worst_bytes = max(worst_s, (seconds, what)), max(worst_bytes, (peak, what))
                worst_extra = max(worst_extra, (seconds - base_s[command_name], what))
            if (
                "Traceback" in out
                or code not in (0, 2)
                or peak > PEAK_LIMIT_BYTES
                or seconds - base_s[command_name] > TIME_LIMIT_S
            ):
                failures.append(
                    f"{command_name} {name}: exit {code}, {seconds:.1f} s, {peak / 1e6:.0f} MB\n{out[-2000:]}"
                )
    print(
        f"worst case on a bomb: {worst_s[0]:.2f} s ({worst_s[1]}), {worst_extra[0]:.2f} s beyond the baseline "
        f"({worst_extra[1]}); peak memory {worst_bytes[0] / 1e6:.0f} MB ({worst_bytes[1]}); "
        f"targets {PEAK_LIMIT_BYTES / 1e6:.0f} MB and {TIME_LIMIT_S:.0f} s"
    )
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=5000, help="cases in all, shared among the samples")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per case before it counts as a hang")
    parser.add_argument("--no-bombs", action="store_true", help="only the mutations, not the decompression bombs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_sample_mcap(folder / "many_chunks.mcap")
        write_sample_bag(folder / "plain.bag", "none")
        write_sample_bag(folder / "lz4.bag", "lz4")
        samples = ["many_chunks.mcap", "plain.bag", "lz4.bag"]
        total: Counter[str] = Counter()
        failures: list[str] = []
        start = time.perf_counter()
        for k, name in enumerate(samples):
            data = (folder / name).read_bytes()
            path = folder / f"case_{name}"
            counts: Counter[str] = Counter()
            per_sample = args.cases // len(samples) + (k < args.cases % len(samples))
            for what, mutated in mutations(data, args.seed + k, per_sample):
                path.write_bytes(mutated)
                try:
                    counts[run_case(path, args.time_limit)] += 1
                except Hang as exc:
                    failures.append(f"{name}, {what}: hang ({exc})")
                except Exception:  # noqa: BLE001 - the point: anything but a GuiderVizError is a failure
                    failures.append(f"{name}, {what}:\n{traceback.format_exc()}")
            total.update(counts)
            print(f"{name:<18} {len(data):>7} bytes  {per_sample:>5} cases  {dict(sorted(counts.items()))}")
        elapsed = time.perf_counter() - start
        if not args.no_bombs:
            failures += run_bombs(folder)
    cases = sum(total.values()) + len(failures)
    print(f"all                              {cases:>5} cases  {dict(sorted(total.items()))}")
    print(f"{cases / elapsed:.0f} cases/s ({elapsed:.1f} s); {len(failures)} tracebacks or hangs")
    for failure in failures[:5]:
        print(failure)
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
