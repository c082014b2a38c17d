"""Static-pipeline benchmark: per-stage median over the 20 sample trigger frames (640x480), beside Table I,
and over 1280x720 lab frames (a static D435-like camera, the arm in view; guider_viz.sim.lab).

Ratios are ours / the paper's median (their hardware and neural models; ours: the default
weight-free backends on this machine). Also prints the target's initial-probability rank
distribution in both modes (ownership as in the tests: most of a candidate's points inside the
target's ground-truth box grown by 1 cm). Never asserts on time.

    python benchmarks/bench_perception.py [--repeats 3] [--threads N]

The machine is shared (2 cores, other jobs running): medians, never assertions.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the ground-truth helpers the tests use

from guider_viz.perception import STAGE_NAMES, PerceptionMode, Pipeline  # noqa: E402
from guider_viz.report.tables import PAPER_STAGE_SECONDS as PAPER, PAPER_TOTAL_SECONDS as PAPER_TOTAL  # noqa: E402
from guider_viz.sim.sample import generate_sample_data  # noqa: E402
from test_perception_truth import load_steps, sample_config, target_rank  # noqa: E402

TARGET_TOTAL_S = 0.5
TARGET_1280x720_S = 0.3


def _limit_threads(n: int) -> None:
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(n)
    threadpool_limits(n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs of every frame (the median is over all of them)")
    parser.add_argument("--threads", type=int, default=0, help="limit OpenCV and BLAS threads (0: leave the defaults)")
    args = parser.parse_args()
    if args.threads:
        _limit_threads(args.threads)
    sample_dir = ROOT / "sample_data" / "generated"
    generate_sample_data(ROOT / "sample_data" / "trials.toml", sample_dir)
    steps = load_steps(sample_dir)
    config = sample_config()
    pipelines = {name: Pipeline(config.for_scenario(name)) for name in config.scenarios}
    default = Pipeline(config)
    default.run(steps[0].inp)  # warm-up: imports, caches

    per_stage: dict[str, list[float]] = {name: [] for name in STAGE_NAMES}
    totals: list[float] = []
    ranks: dict[PerceptionMode, list[int | None]] = {m: [] for m in PerceptionMode}
    counts: dict[PerceptionMode, list[int]] = {m: [] for m in PerceptionMode}
    wall = time.perf_counter()
    for step in steps:
        pipeline = pipelines.get(step.scenario, default)
        for mode in PerceptionMode:
            for _ in range(args.repeats if mode is PerceptionMode.GRASP else 1):
                result = pipeline.run(step.inp, mode)
                if mode is PerceptionMode.GRASP:
                    for t in result.timings:
                        per_stage[t.name].append(t.seconds)
                    totals.append(result.total_seconds)
            ranks[mode].append(target_rank(result.candidates, step.present, step.step.target_name))
            counts[mode].append(len(result.candidates))
    wall = time.perf_counter() - wall

    h, w = steps[0].inp.shape
    print(
        f"F_static, default backends, Grasping Mode: {len(steps)} sample trigger frames ({w}x{h}), "
        f"{args.repeats} runs each ({wall:.1f} s in all)"
    )
    print(f"{'stage':<36} {'ours median s':>14} {'paper mean/median s':>20} {'ours/paper':>11}")
    for name in STAGE_NAMES:
        ours = statistics.median(per_stage[name])
        mean, median = PAPER[name]
        print(f"{name:<36} {ours:>14.4f} {mean:>10.6g} / {median:<8.6g} {ours / median:>10.3f}")
    total = statistics.median(totals)
    print(
        f"{'total (median of per-frame totals)':<36} {total:>14.4f} {PAPER_TOTAL[0]:>10.3f} / {PAPER_TOTAL[1]:<8.3f} "
        f"{total / PAPER_TOTAL[1]:>10.3f}"
    )
    print(
        f"mean total {statistics.mean(totals):.4f} s; target {TARGET_TOTAL_S} s median: "
        f"{'met' if total <= TARGET_TOTAL_S else 'NOT met'} ({total / TARGET_TOTAL_S:.0%} of it)"
    )
    print()
    for mode in PerceptionMode:
        found = [r for r in ranks[mode] if r is not None]
        print(
            f"{mode.value:>6} mode: target within candidates {len(found)}/{len(steps)}; "
            f"target rank distribution {dict(sorted(Counter(found).items()))}; "
            f"candidates per step median {statistics.median(counts[mode]):g} (max {max(counts[mode])})"
        )
    bench_1280x720(args.repeats)


def bench_1280x720(repeats: int) -> None:
    """Median F_static (Grasping Mode) over the 1280x720 lab frames, against the paper's median total;
    then per-object recall per scene and mode (guider_viz.sim.lab's definition)."""
    from guider_viz.sim.lab import LAB_CAMERAS, found_objects, graspable, lab_scenarios, render_lab_frame, robot_share

    keys = [(name, seed, view) for name in lab_scenarios() for seed in (0, 1) for view in range(len(LAB_CAMERAS))]
    frames = [render_lab_frame(name, seed, view) for name, seed, view in tqdm(keys, desc="rendering lab frames")]
    inputs = [f.perception_input() for f in frames]
    pipeline = Pipeline()
    pipeline.run(inputs[0])  # warm-up
    per_stage: dict[str, list[float]] = {name: [] for name in STAGE_NAMES}
    stage_cpu: dict[str, list[float]] = {name: [] for name in STAGE_NAMES}
    totals, cpu = [], []
    found: dict[tuple[str, PerceptionMode], list[bool]] = {}
    worst_robot = 0.0
    for key, frame, inp in tqdm(list(zip(keys, frames, inputs)), desc="F_static on lab frames"):
        for mode in PerceptionMode:
            for _ in range(repeats if mode is PerceptionMode.GRASP else 1):
                start = time.process_time()
                result = pipeline.run(inp, mode)
                if mode is PerceptionMode.GRASP:
                    cpu.append(time.process_time() - start)
                    for t in result.timings:
                        per_stage[t.name].append(t.seconds)
                        stage_cpu[t.name].append(t.cpu_seconds)
                    totals.append(result.total_seconds)
            hits = found_objects(frame, result.candidates)
            found.setdefault((key[0], mode), []).extend(hits.values())
            if mode is PerceptionMode.GRASP:
                fits = {o.name for o in frame.scene.objects if graspable(o)}
                found.setdefault((key[0], "grasp, objects the hand fits"), []).extend(
                    v for k, v in hits.items() if k in fits
                )
            worst_robot = max([worst_robot] + [robot_share(frame, c) for c in result.candidates])
    w, h = result.input.shape[1], result.input.shape[0]
    print(
        f"\nF_static at 1280x720 (working resolution {w}x{h}, robot self-filter on): {len(inputs)} lab frames, "
        f"{repeats} runs each; median seconds per stage, wall and CPU (the process, all threads)"
    )
    print(f"{'stage':<36} {'wall s':>14} {'CPU s':>10}")
    for name in STAGE_NAMES:
        print(f"{name:<36} {statistics.median(per_stage[name]):>14.4f} {statistics.median(stage_cpu[name]):>10.4f}")
    total = statistics.median(totals)
    print(
        f"{'total (median)':<36} {total:>14.4f}   paper median {PAPER_TOTAL[1]:.3f} s, "
        f"ours/paper {total / PAPER_TOTAL[1]:.3f}; "
        f"target {TARGET_1280x720_S} s: {'met' if total <= TARGET_1280x720_S else 'NOT met'}"
    )
    print(
        f"{'CPU seconds per frame (median)':<36} {statistics.median(cpu):>14.4f}   (all threads; wall / CPU "
        f"{total / statistics.median(cpu):.2f}: on a busy machine the wall time is mostly waiting for a core; "
        f"load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )
    print(
        f"\nper-object recall ({len(LAB_CAMERAS)} views x 2 seeds per scene; "
        f"robot pixels in a candidate at most {worst_robot:.1%})"
    )
    columns = [mode.value for mode in PerceptionMode] + ["grasp, objects the hand fits"]
    for scene in [*lab_scenarios(), "all"]:
        cells = []
        for column in columns:
            mode = PerceptionMode(column) if column in PerceptionMode._value2member_map_ else column
            hits = [h for s in (lab_scenarios() if scene == "all" else [scene]) for h in found[s, mode]]
            cells.append(f"{column} {sum(hits)}/{len(hits)} = {sum(hits) / len(hits):.0%}")
        print(f"  {scene:<12} " + "   ".join(cells))


if __name__ == "__main__":
    main()
