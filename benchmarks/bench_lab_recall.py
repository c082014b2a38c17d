"""Per-object recall of F_static on the 1280x720 lab frames (guider_viz.sim.lab), per scene and overall, in
Grasping and Object Mode and in Grasping Mode over the objects the open Panda hand fits (``graspable``);
then the same over the objects at least 1.5 cm tall (``tall_enough``: issue 10's floor).

Any seeds and views (views 0-2: LAB_CAMERAS, the tests' views; 3 on: MORE_LAB_VIEWS), so that a method
developed on some seeds is checked on seeds it never saw. Prints the objects missed in each frame, the largest
share of robot pixels in a candidate, and the CPU seconds per F_static run (process time: the machine is shared,
wall time is mostly waiting for a core). Never asserts.

    python benchmarks/bench_lab_recall.py [--seeds 7,8,9] [--views 0,1,2,3,4] [--quiet]
"""

from __future__ import annotations

import argparse
import statistics
import time

from tqdm import tqdm

from guider_viz.perception import PerceptionMode, Pipeline
from guider_viz.sim.lab import found_objects, graspable, lab_scenarios, render_lab_frame, robot_share, tall_enough

FIT = "grasp, hand fits"
TALL = " (>= 1.5 cm)"
COLUMNS = (PerceptionMode.GRASP.value, PerceptionMode.OBJECT.value, FIT)
TALL_COLUMNS = (PerceptionMode.OBJECT.value + TALL, FIT + TALL)


def _ints(text: str) -> list[int]:
    return [int(s) for s in text.split(",") if s]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=_ints, default=[7, 8, 9], help="scene placement seeds, comma-separated")
    parser.add_argument("--views", type=_ints, default=[0, 1, 2, 3, 4], help="camera views, comma-separated")
    parser.add_argument("--quiet", action="store_true", help="no per-frame miss list")
    args = parser.parse_args()
    keys = [(name, seed, view) for name in lab_scenarios() for seed in args.seeds for view in args.views]
    pipeline = Pipeline()
    found: dict[tuple[str, str], list[bool]] = {}
    misses: list[str] = []
    cpu: list[float] = []
    worst_robot = 0.0
    render_cpu: list[float] = []
    for name, seed, view in tqdm(keys, desc="lab frames"):
        start = time.process_time()
        frame = render_lab_frame(name, seed, view)
        render_cpu.append(time.process_time() - start)
        inp = frame.perception_input()
        fits = {o.name for o in frame.scene.objects if graspable(o)}
        tall = {o.name for o in frame.scene.objects if tall_enough(o)}
        missed: dict[str, list[str]] = {}
        for mode in PerceptionMode:
            start = time.process_time()
            result = pipeline.run(inp, mode)
            cpu.append(time.process_time() - start)
            hits = found_objects(frame, result.candidates)
            found.setdefault((name, mode.value), []).extend(hits.values())
            found.setdefault((name, mode.value + TALL), []).extend(v for k, v in hits.items() if k in tall)
            if mode is PerceptionMode.GRASP:
                found.setdefault((name, FIT), []).extend(v for k, v in hits.items() if k in fits)
                found.setdefault((name, FIT + TALL), []).extend(v for k, v in hits.items() if k in fits & tall)
            for k, v in hits.items():
                if not v:
                    missed.setdefault(k, []).append(mode.value[0].upper())
            worst_robot = max([worst_robot] + [robot_share(frame, c) for c in result.candidates])
        if missed:
            misses.append(
                f"  {name} seed {seed} view {view}: "
                + ", ".join(f"{k} ({''.join(m)}{'' if k in fits else ', no fit'})" for k, m in missed.items())
            )
    if not args.quiet:
        print("missed objects (G: Grasping, O: Object Mode; no fit: no part fits the open hand)")
        print("\n".join(misses) or "  none")
    print(
        f"\nper-object recall, seeds {args.seeds} x views {args.views} ({len(keys)} frames); "
        f"robot pixels in a candidate at most {worst_robot:.1%}; "
        f"CPU s per F_static run median {statistics.median(cpu):.3f} "
        f"(rendering {statistics.median(render_cpu):.1f} s per frame)"
    )
    for columns in (COLUMNS, TALL_COLUMNS):
        for scene in [*lab_scenarios(), "all"]:
            cells = []
            for column in columns:
                hits = [h for s in (lab_scenarios() if scene == "all" else [scene]) for h in found.get((s, column), [])]
                cells.append(f"{column} {sum(hits)}/{len(hits)} = {sum(hits) / max(1, len(hits)):.1%}")
            print(f"  {scene:<12} " + "   ".join(cells))


if __name__ == "__main__":
    main()
