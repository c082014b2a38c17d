"""Median time per call of the fast Panda FK / Jacobian / IK, against yourdfpy's own FK.

Run with ``python benchmarks/bench_robot.py``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from guider_viz.geometry import make_transform, rotation_about_axis
from guider_viz.robot import RobotModel, solve_ik


def median_us(calls: list[Callable[[], object]], repeat: int = 5) -> float:
    """Median over ``repeat`` rounds of the mean time (µs) of one call in ``calls``."""
    rounds = []
    for _ in range(repeat):
        start = time.perf_counter()
        for call in calls:
            call()
        rounds.append((time.perf_counter() - start) / len(calls) * 1e6)
    return statistics.median(rounds)


def main() -> None:
    model = RobotModel.panda(load_meshes=False)
    rng = np.random.default_rng(0)
    qs = [rng.uniform(model.arm_lower_limits, model.arm_upper_limits) for _ in range(2000)]
    urdf = model.urdf
    names = model.arm_joint_names

    def yourdfpy_fk(q: np.ndarray) -> np.ndarray:
        urdf.update_cfg({n: float(v) for n, v in zip(names, q)})
        return urdf.get_transform(model.hand_link, model.base_link) @ model.T_hand_tcp

    fast = median_us([lambda q=q: model.T_base_tcp(q) for q in qs])
    jac = median_us([lambda q=q: model.chain.pose_and_jacobian(q, model.T_hand_tcp) for q in qs])
    links = median_us([lambda q=q: model.link_poses(dict(zip(names, q))) for q in qs[:500]])
    slow = median_us([lambda q=q: yourdfpy_fk(q) for q in qs[:500]])

    # IK warm-started along a smooth 0.24 m path (2.4 mm / 0.17 degree steps), as the simulator calls it.
    start = model.T_base_tcp(model.ready_pose)
    path = []
    for k in range(1, 101):
        target = make_transform(
            rotation_about_axis(np.array([0.0, 1.0, 0.0]), 0.003 * k) @ start[:3, :3],
            start[:3, 3] + np.array([0.002, 0.001, -0.001]) * k,
        )
        path.append(target)
    seeds = [model.ready_pose]
    for target in path:
        seeds.append(solve_ik(model, target, seeds[-1]).q)
    warm = median_us([lambda t=t, s=s: solve_ik(model, t, s) for t, s in zip(path, seeds[:-1])])
    warm_iterations = statistics.mean(solve_ik(model, t, s).iterations for t, s in zip(path, seeds[:-1]))

    # IK from the ready pose to targets 20-30 cm away with up to 0.4 rad of tilt (a few are out of reach).
    far = []
    for _ in range(100):
        d = rng.normal(size=3)
        tilt = rotation_about_axis(rng.normal(size=3), rng.uniform(0.0, 0.4))
        far.append(make_transform(tilt @ start[:3, :3], start[:3, 3] + d / np.linalg.norm(d) * rng.uniform(0.2, 0.3)))
    cold = median_us([lambda t=t: solve_ik(model, t, model.ready_pose) for t in far], repeat=3)
    cold_results = [solve_ik(model, t, model.ready_pose) for t in far]
    cold_iterations = statistics.mean(r.iterations for r in cold_results)
    cold_converged = sum(r.converged for r in cold_results)

    print(f"fast FK T_base_tcp:         {fast:8.1f} µs")
    print(f"fast FK + Jacobian:         {jac:8.1f} µs")
    print(f"link_poses (all 13 links):  {links:8.1f} µs")
    print(f"yourdfpy update_cfg + get:  {slow:8.1f} µs   ({slow / fast:.0f}x the fast FK)")
    print(f"IK warm seed (path step):   {warm:8.1f} µs   mean {warm_iterations:.2f} iterations")
    print(
        f"IK from ready, 20-30 cm:    {cold:8.1f} µs   mean {cold_iterations:.2f} iterations, "
        f"{cold_converged}/{len(far)} converged"
    )


if __name__ == "__main__":
    main()
