"""Scale benchmark: evaluation throughput (steps per second) on the local engine with 1 and 2 processes
and on a local Ray with 2 workers (a task per recording-step, and per recording), for N = 20, 100 and
500 simulated steps.

The trials are the sample's eight (its scenes, seeds and targets: 20 steps), simulated short and
low-rate into a cache folder on first use: a brisk operator (the ``fast`` style) who holds still
about 2 s before each trigger and reaches the target in 2-8 s, a 1 Hz camera at 320x240 and 20 Hz
joints, so a step's window (to the next trigger) is 11-15 s (the sample's: 30-100 s). N steps are those recordings
cycled N / 20 times, every step replayed for real (the replay cache is off; a recording is opened
again for each of its tasks) with the fixed latency, so every engine does the same work and must
give the same steps.csv (checked). Every BLAS/OpenMP pool has one thread, so a process is one core.
Ray's start-up and its workers' first imports are timed apart.

    python benchmarks/bench_scale.py [--sizes 20 100 500] [--repeat 1] [--cache DIR]

Prints the median wall time and steps/s per engine and size, and the ratio to one local process
measured in the same run, with the load average before and after: on a shared, busy machine the
ratios say little about the engines and much about the neighbours.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy loads: one thread per process (inherited by pool and Ray workers)

import argparse  # noqa: E402
import statistics  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

from tqdm import tqdm  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from guider_viz.cache import ResultCache  # noqa: E402
from guider_viz.engines import Engine, LocalEngine, RayEngine  # noqa: E402
from guider_viz.evaluation import EvaluationConfig, evaluate, step_indices  # noqa: E402
from guider_viz.perception.config import load_perception_config  # noqa: E402
from guider_viz.replay import Latency, ReplayConfig  # noqa: E402
from guider_viz.report.tables import step_rows  # noqa: E402
from guider_viz.annotations.ground_truth import load_ground_truth  # noqa: E402
from guider_viz.sim.operator import OperatorStyle, style_params  # noqa: E402
from guider_viz.sim.sample import load_trials  # noqa: E402
from guider_viz.sim.trial import SimSettings, simulate_trial, spec_hash  # noqa: E402
from guider_viz.types import CameraIntrinsics  # noqa: E402

#: Short, low-rate trials: the sensor rates the benchmark simulates.
LOW_RATE = {"camera_rate_hz": 1.0, "joint_rate_hz": 20.0, "joy_rate_hz": 10.0}
WIDTH, HEIGHT = 320, 240
#: Short steps: a brisk operator (direct reaches) with a short hold before each trigger, a quick lift and return.
SHORT_OPERATOR = replace(
    style_params(OperatorStyle.FAST)[0],
    hold_s=(1.5, 2.5),
    human_time_s=(2.0, 8.0),
    lift_m=0.08,
    return_speed_mps=0.2,
)
RAY_OBJECT_STORE_BYTES = 100 * 1024 * 1024


def bench_trials(cache: Path) -> list[Path]:
    """The sample's trials with short steps, low-rate and at a quarter of the pixels, simulated once into ``cache``."""
    specs = load_trials(ROOT / "sample_data" / "trials.toml")[1]
    settings = SimSettings(
        **LOW_RATE, intrinsics=CameraIntrinsics(WIDTH, HEIGHT, 385.0 / 2, 385.0 / 2, WIDTH / 2, HEIGHT / 2)
    )
    paths = [cache / spec.recording_name for spec in specs]
    todo = []
    for spec, path in zip(specs, paths):
        truth = load_ground_truth(path) if path.exists() else None
        if truth is None or truth.spec_hash != spec_hash(spec, settings, SHORT_OPERATOR):
            todo.append((spec, path))
    for _, path in todo:
        shutil.rmtree(path, ignore_errors=True)  # an older version of the trial
    if todo:
        with ProcessPoolExecutor(max_workers=2) as pool:
            futures = [
                pool.submit(simulate_trial, spec, path, settings, operator=SHORT_OPERATOR) for spec, path in todo
            ]
            for future in tqdm(
                as_completed(futures), total=len(futures), desc="simulating benchmark trials", unit="trial"
            ):
                future.result()
    return paths


def without_runtime(evaluations) -> list[dict]:
    """steps.csv's rows without the runtime column (the only one that may differ between engines)."""
    return [{k: v for k, v in row.items() if k != "runtime_s"} for row in step_rows(evaluations)]


def sameness(rows: list[dict], baseline: list[dict]) -> str:
    """ "yes" when ``rows`` are ``baseline``'s, else how many differ and the first difference."""
    if len(rows) != len(baseline):
        return f"NO: {len(rows)} rows, not {len(baseline)}"
    differ = [(a, b) for a, b in zip(rows, baseline) if a != b]
    if not differ:
        return "yes"
    a, b = differ[0]
    where = f"{b['scenario']} {b['trial']} {b['step']}"
    first = ", ".join(f"{k} {a.get(k)!r} not {v!r}" for k, v in b.items() if a.get(k) != v)
    return f"NO: {len(differ)} of {len(rows)} rows differ (first: {where}: {first})"


def timed(engine: Engine, paths: list[Path], config: EvaluationConfig, repeat: int) -> tuple[float, list]:
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = evaluate(paths, config, None, ResultCache(Path(tempfile.gettempdir()), enabled=False), engine=engine)
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 100, 500], help="steps per run (multiples of 20)")
    parser.add_argument("--repeat", type=int, default=1, help="runs per engine and size (the median is shown)")
    parser.add_argument(
        "--cache",
        type=Path,
        default=Path(tempfile.gettempdir()) / "guider-viz-bench-scale",
        help="where the benchmark trials are simulated once",
    )
    args = parser.parse_args()
    paths = bench_trials(args.cache)
    config = EvaluationConfig(
        estimators=("guider",),
        replay=ReplayConfig(Latency.FIXED, 0.5),
        perception=load_perception_config(ROOT / "sample_data" / "guider-viz.toml"),
    )
    steps = sum(len(step_indices(p, config.recording, None)) for p in paths)
    evaluate(paths[:1], config, None, ResultCache(args.cache, enabled=False))  # warm-up: imports and first reads
    cpus = os.cpu_count() or 1
    print(
        f"{len(paths)} recordings, {steps} steps at {WIDTH}x{HEIGHT}, {LOW_RATE['camera_rate_hz']} Hz camera; "
        f"{cpus} cores, load average before: {os.getloadavg()[0]:.1f}"
    )
    t = time.perf_counter()
    ray_engine = RayEngine(num_cpus=2, object_store_bytes=RAY_OBJECT_STORE_BYTES)
    evaluate(
        paths[:2], config, None, ResultCache(args.cache, enabled=False), engine=ray_engine
    )  # its workers import guider-viz
    print(f"local Ray with 2 workers started and warmed up in {time.perf_counter() - t:.1f} s (not counted below)")
    engines = {
        "local, 1 process": LocalEngine(1),
        "local, 2 processes": LocalEngine(2),
        "Ray, 2 workers": ray_engine,
        "Ray, per recording": RayEngine(per_step=False),
    }  # the same Ray, a task per recording
    print(f"\n{'N steps':>8} {'engine':<20} {'wall s':>8} {'steps/s':>8} {'ratio':>6}  same results")
    try:
        for n in args.sizes:
            if n % steps:
                raise SystemExit(f"--sizes must be multiples of {steps} (the trials' steps), not {n}")
            run = paths * (n // steps)
            baseline_s, baseline = None, None
            for name, engine in engines.items():
                wall, result = timed(engine, run, config, args.repeat)
                if baseline is None:
                    baseline_s, baseline = wall, without_runtime(result)
                same = sameness(without_runtime(result), baseline)
                print(
                    f"{n:>8} {name:<20} {wall:>8.1f} {n / wall:>8.2f} {baseline_s / wall:>6.2f}  {same}",
                    flush=True,
                )
    finally:
        ray_engine.close()
    load = os.getloadavg()[0]
    print(
        f"\nload average after: {load:.1f} on {cpus} cores: "
        + (
            "the machine was busy (other jobs), so the ratios understate what the engines give on idle cores"
            if load > 0.5 * cpus
            else "the machine was about idle"
        )
    )


if __name__ == "__main__":
    main()
