"""Recording benchmark: open/index time and per-frame decode on a 60 s, 30 Hz, 640x480 recording.

The floor is raw iteration with the mcap library (every chunk decompressed, no
decoding), measured in the same run. Prints medians of several repetitions.

    python benchmarks/bench_recording.py [--seconds 60] [--rate 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from guider_viz.recording import RecordingWriter, open_recording
from guider_viz.types import CameraIntrinsics

INTRINSICS = CameraIntrinsics(640, 480, 385.0, 385.0, 320.0, 240.0)


def write_benchmark_recording(path: Path, seconds: float, rate_hz: float) -> None:
    """Raw rgb8 colour and 16UC1 depth (as realsense-ros records them), plus camera info and joint states."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640]
    base_rgb = np.dstack([(xx * 255 // 640), (yy * 255 // 480), ((xx + yy) % 256)]).astype(np.uint8)
    base_depth = (400 + 0.2 * yy + 30 * np.sin(xx / 40.0)).astype(np.uint16)
    period = int(1e9 / rate_hz)
    with RecordingWriter(path) as w:
        for i in range(int(seconds * rate_hz)):
            t = 1_000_000_000_000 + i * period
            noise = rng.integers(0, 6, size=(480, 640, 1), dtype=np.uint8)
            w.write_color("/camera/camera/color/image_raw", t, "cam", base_rgb + noise)
            w.write_depth(
                "/camera/camera/aligned_depth_to_color/image_raw",
                t,
                "cam",
                base_depth + noise[:, :, 0].astype(np.uint16),
            )
            w.write_camera_info("/camera/camera/color/camera_info", t, "cam", INTRINSICS)
            for k in range(3):
                w.write_joint_state(
                    "/joint_states", t + k * period // 3, [f"j{j}" for j in range(7)], np.full(7, 0.01 * i)
                )


def raw_iteration_s(mcap_path: Path) -> tuple[float, int]:
    start = time.perf_counter()
    count = 0
    with open(mcap_path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages():
            count += len(message.data) > 0
    return time.perf_counter() - start, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_bag"
        t = time.perf_counter()
        write_benchmark_recording(path, args.seconds, args.rate)
        size_mb = sum(f.stat().st_size for f in path.iterdir()) / 1e6
        print(
            f"wrote {args.seconds:.0f} s at {args.rate:.0f} Hz, 640x480 rgb8 + 16UC1: {size_mb:.0f} MB "
            f"in {time.perf_counter() - t:.1f} s"
        )
        mcap_path = path / f"{path.name}_0.mcap"

        floor, opened, indexed, random_frame, sequential_frame = [], [], [], [], []
        for _ in range(args.repeats):
            s, n_messages = raw_iteration_s(mcap_path)
            floor.append(s)
            t = time.perf_counter()
            rec = open_recording(path)
            rec.topics()
            opened.append(time.perf_counter() - t)
            t = time.perf_counter()
            n_frames = len(rec.color) + len(rec.depth)
            indexed.append(time.perf_counter() - t)
            rng = np.random.default_rng(1)
            times = []
            for i in rng.integers(0, len(rec.color), size=30):
                t = time.perf_counter()
                frame = rec.rgbd_at(int(rec.color.times_ns[i]))
                times.append(time.perf_counter() - t)
                assert frame.color.rgb.shape == (480, 640, 3)
            random_frame.append(statistics.median(times))
            times = []
            for i in range(min(90, len(rec.color))):
                t = time.perf_counter()
                rec.rgbd_at(int(rec.color.times_ns[i]))
                times.append(time.perf_counter() - t)
            sequential_frame.append(statistics.median(times))
            rec.close()

        floor_s = statistics.median(floor)
        floor_per_pair = floor_s / (n_frames / 2)  # the whole file's iteration time per colour+depth pair
        print(f"floor: raw mcap iteration of {n_messages} messages: {floor_s:.3f} s median")
        print(
            f"open (summary + topic list):        {statistics.median(opened) * 1e3:8.1f} ms   "
            f"ratio to floor {statistics.median(opened) / floor_s:.3f}"
        )
        print(
            f"time index of {n_frames} frames (stamps):  {statistics.median(indexed) * 1e3:8.1f} ms   "
            f"ratio to floor {statistics.median(indexed) / floor_s:.3f}"
        )
        print(f"RGB-D pair, random access:          {statistics.median(random_frame) * 1e3:8.2f} ms")
        print(
            f"RGB-D pair, sequential playback:    {statistics.median(sequential_frame) * 1e3:8.2f} ms"
            f"   ({1 / statistics.median(sequential_frame):.0f} pairs/s; recorded rate {args.rate:.0f}/s)"
        )
        print(
            f"floor per colour+depth pair (raw iteration share): {floor_per_pair * 1e3:.2f} ms"
            f"   ratio random/floor {statistics.median(random_frame) / floor_per_pair:.2f}"
        )


if __name__ == "__main__":
    main()
