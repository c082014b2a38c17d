"""Median time per 640x480 RGB-D render of a scenario, with a moving and with a still camera.

CPU time (this process, all its threads) beside wall time: on a shared machine the wall time says more about the
other work than about the renderer. The still camera (the last ray cast reused: noise only) is the baseline that
the moving camera's ratio is given against, both measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from guider_viz.geometry import look_at
from guider_viz.sim import SceneRenderer, build_scene, load_scenario
from guider_viz.types import CameraIntrinsics

INTRINSICS = CameraIntrinsics(width=640, height=480, fx=385.0, fy=385.0, cx=320.0, cy=240.0)


def camera_path(centre: np.ndarray, frames: int) -> list[np.ndarray]:
    """Poses descending from 0.5 m to 0.3 m above ``centre`` while circling it."""
    poses = []
    for k in range(frames):
        a = 2 * np.pi * k / frames
        eye = centre + np.array([0.08 * np.cos(a) - 0.05, 0.08 * np.sin(a), 0.5 - 0.2 * k / frames])
        poses.append(look_at(eye, centre, np.array([1.0, 0.0, 0.0])))
    return poses


def median_ms(renderer: SceneRenderer, poses: list[np.ndarray]) -> tuple[float, float]:
    """Median wall and CPU time of rendering each pose in turn, in milliseconds."""
    rng = np.random.default_rng(0)
    wall, cpu = [], []
    for T in poses:
        start, start_cpu = time.perf_counter(), time.process_time()
        renderer.render(T, INTRINSICS, rng)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return 1000.0 * float(np.median(wall)), 1000.0 * float(np.median(cpu))


def main() -> None:
    """Parse arguments, warm up, then time a moving and a still camera."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="finding_belongings")
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    scene = build_scene(load_scenario(args.scenario), seed=0)
    centre = np.mean([o.center_base for o in scene.objects], axis=0) * np.array([1.0, 1.0, 0.0])
    renderer = SceneRenderer(scene)
    poses = camera_path(centre, args.frames)
    renderer.render(poses[-1], INTRINSICS, np.random.default_rng(0))
    moving = median_ms(renderer, poses)
    still = median_ms(renderer, [poses[0]] * args.frames)
    print(f"{args.scenario}: 640x480, median of {args.frames} frames (ratio: to the still camera)")
    for name, (wall, cpu) in (("moving camera", moving), ("still camera ", still)):
        print(f"  {name} {cpu:6.1f} ms CPU/frame ({cpu / still[1]:4.1f}), {wall:6.1f} ms wall ({wall / still[0]:4.1f})")


if __name__ == "__main__":
    main()
