"""Time per end-effector update of every intent estimator, for 5, 20 and 100 candidates.

Two workloads per estimator: every sample a scored step (1 cm apart: the worst case,
the full belief update each call) and a realistic 50 Hz stream (a 3 cm/s approach
with 0.5 mm noise and pauses, where most samples only pass the motion gate). Each
figure is the median over ``REPEAT`` rounds of the mean time per call, and is shown
as a ratio to the paper's 145 µs per motion-probability step (Table I). Target: guider
at most 10 µs per scored step for 20 candidates. Last, ``belief_trace`` (what evaluate and
calibrate run over a whole step, gating it or replaying a gate tape) against ``update`` per
sample, on the 50 Hz stream.

Run with ``python benchmarks/bench_intent.py``.
"""

from __future__ import annotations

import statistics
import timeit

import numpy as np

from guider_viz.intent import ESTIMATOR_NAMES, GateTapes, GuiderConfig, IntentConfig, belief_trace, make_estimator
from guider_viz.types import Candidate, CandidateKind

PAPER_STEP_US = 145.0
REPEAT = 21
SAMPLES = 2000
PERIOD_NS = 20_000_000


def candidates(n: int, rng: np.random.Generator) -> list[Candidate]:
    """``n`` candidates on a 40 x 40 cm table patch, with a Dirichlet prior."""
    prior = rng.dirichlet(np.ones(n))
    return [
        Candidate(
            k,
            CandidateKind.GRASP_REGION,
            k // 2,
            np.zeros((1, 1), bool),
            np.zeros((1, 3)),
            np.array([0.3 + 0.4 * rng.random(), -0.2 + 0.4 * rng.random(), 0.03]),
            np.array([0.0, 0.0, -1.0]),
            0.04,
            float(prior[k]),
        )
        for k in range(n)
    ]


def every_sample_a_step(rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    """Samples 1 cm apart along a wandering path that bounces inside the workspace: each one is scored."""
    low, high = np.array([0.2, -0.3, 0.05]), np.array([0.7, 0.3, 0.45])
    x, d, out = np.array([0.45, 0.0, 0.3]), np.array([1.0, 0.0, 0.0]), []
    for i in range(SAMPLES):
        d = d + 0.2 * rng.normal(size=3)
        d /= np.linalg.norm(d)
        d = np.where((x + 0.01 * d < low) | (x + 0.01 * d > high), -d, d)
        x = x + 0.01 * d
        out.append(((i + 1) * PERIOD_NS, x.copy()))
    return out


def scored_fraction(samples: list[tuple[int, np.ndarray]], cands: list[Candidate]) -> float:
    """Fraction of calls after the first that score a step (guider returns a new array exactly then)."""
    estimator = make_estimator("guider", IntentConfig())
    estimator.reset(cands, None, 0)
    previous, scored = estimator.update(*samples[0]), 0
    for t, x in samples[1:]:
        p = estimator.update(t, x)
        scored += p is not previous
        previous = p
    return scored / (len(samples) - 1)


def realistic_stream(rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    """A 50 Hz straight approach at 3 cm/s with 0.5 mm noise; the operator pauses 1 s in every 4."""
    start, goal = np.array([0.4, 0.1, 0.35]), np.array([0.55, -0.1, 0.05])
    step = (goal - start) / np.linalg.norm(goal - start) * 0.03 * PERIOD_NS * 1e-9
    x, out = start.copy(), []
    for i in range(SAMPLES):
        if (i // 50) % 4 != 3 and np.dot(goal - x, step) > 0:
            x = x + step
        out.append(((i + 1) * PERIOD_NS, x + rng.normal(0, 0.0005, 3)))
    return out


def per_call_us(
    name: str,
    cands: list[Candidate],
    prior: np.ndarray,
    samples: list[tuple[int, np.ndarray]],
    intent: IntentConfig = IntentConfig(),
) -> float:
    """Median over REPEAT rounds of the mean µs per ``update`` over ``samples`` (reset outside the timing)."""
    estimator = make_estimator(name, intent)
    update = estimator.update

    def run() -> None:
        for t, x in samples:
            update(t, x)

    rounds = []
    for _ in range(REPEAT):
        estimator.reset(cands, prior, 0)
        rounds.append(timeit.timeit(run, number=1) / len(samples) * 1e6)
    return statistics.median(rounds)


def trace_us_per_sample(
    name: str, cands: list[Candidate], samples: list[tuple[int, np.ndarray]]
) -> tuple[float, float, float]:
    """Median over REPEAT rounds of the µs per sample of a step's belief trace three ways: ``update`` per sample, a row
    each (the baseline: how belief_trace ran before gate tapes), ``belief_trace`` cutting its own tape, and
    ``belief_trace`` replaying a tape another estimator or parameter vector cut."""
    estimator = make_estimator(name, IntentConfig())
    times = np.array([t for t, _ in samples])
    points = np.array([x for _, x in samples])
    rows = np.empty((len(samples), len(cands)))
    tapes: GateTapes = {}
    belief_trace(estimator, cands, None, 0, times, points, tapes)

    def per_sample() -> None:
        estimator.reset(cands, None, 0)
        for i, (t, x) in enumerate(samples):
            rows[i] = estimator.update(t, x)

    def own_tape() -> None:
        belief_trace(estimator, cands, None, 0, times, points)

    def shared_tape() -> None:
        belief_trace(estimator, cands, None, 0, times, points, tapes)

    baseline, own, shared = (
        statistics.median(timeit.timeit(run, number=1) / len(samples) * 1e6 for _ in range(REPEAT))
        for run in (per_sample, own_tape, shared_tape)
    )
    return baseline, own, shared


def main() -> None:
    rng = np.random.default_rng(0)
    steps, stream = every_sample_a_step(rng), realistic_stream(rng)
    c20 = candidates(20, rng)
    print(
        f"scored steps: {scored_fraction(steps, c20):.0%} of the worst-case calls, "
        f"{scored_fraction(stream, c20):.0%} of the stream's"
    )
    print(
        f"µs per update call (median of {REPEAT} rounds of {SAMPLES} calls); "
        f"x = speed-up over the paper's {PAPER_STEP_US:.0f} µs/step"
    )
    print(f"{'estimator':16s} {'N':>4s} {'scored step':>12s} {'x':>6s} {'50 Hz stream':>13s} {'x':>6s}")
    for name in ESTIMATOR_NAMES:
        for n in (5, 20, 100):
            cands = candidates(n, rng)
            prior = np.array([c.probability for c in cands])
            worst = per_call_us(name, cands, prior, steps)
            typical = per_call_us(name, cands, prior, stream)
            print(
                f"{name:16s} {n:4d} {worst:12.2f} {PAPER_STEP_US / worst:6.1f} "
                f"{typical:13.2f} {PAPER_STEP_US / typical:6.1f}"
            )
    guider = per_call_us("guider", c20, np.full(20, 1 / 20), steps)
    verdict = "meets" if guider <= 10.0 else "MISSES"
    print(f"guider, 20 candidates, scored step: {guider:.2f} µs ({verdict} the 10 µs target)")
    heading = IntentConfig(guider=GuiderConfig(heading_gain_per_m=30.0, heading_memory_m=0.05))
    with_heading = per_call_us("guider", c20, np.full(20, 1 / 20), steps, heading)
    print(f"guider with heading evidence, 20 candidates, scored step: {with_heading:.2f} µs")
    proximity = IntentConfig(guider=GuiderConfig(proximity_per_m=30.0))
    with_proximity = per_call_us("guider", c20, np.full(20, 1 / 20), steps, proximity)
    print(f"guider with the proximity term, 20 candidates, scored step: {with_proximity:.2f} µs")
    print("a step's belief trace over the 50 Hz stream, 20 candidates, µs per sample (x: speed-up over update())")
    print(f"{'estimator':16s} {'update()':>9s} {'own tape':>9s} {'x':>5s} {'shared tape':>12s} {'x':>5s}")
    for name in ESTIMATOR_NAMES:
        baseline, own, shared = trace_us_per_sample(name, c20, stream)
        print(f"{name:16s} {baseline:9.2f} {own:9.2f} {baseline / own:5.2f} {shared:12.2f} {baseline / shared:5.2f}")


if __name__ == "__main__":
    main()
