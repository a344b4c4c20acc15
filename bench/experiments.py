"""Benchmark: a seeded experiment batch on the default scenario family (spec 10).

Prints the classification, the goal rates and the wall-clock split (summed over the runs):
``ik_wall_s`` is :func:`core.ik.solve_branch` including the compiled obstacle sectors,
``sectors_wall_s`` only the per-step choice of the obstacles near the arm,
``dynamics_wall_s`` the heading, alpha, acceptance, contact guard and heading adaptation,
``collision_wall_s`` the clearance metrics, ``inverse_dynamics_wall_s`` the torques.
Runs are split over worker processes by index; the results are
bit-identical whatever the split.

    .venv/bin/python bench/experiments.py --runs 1000 --workers 2 [--variant elbow]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

from core.attractor import AttractorParams
from core.experiments import RunResult, ScenarioSpec, run_experiments, summarize
from core.presets import mrobot9


def _work(args: tuple[int, int, list[int], str, dict[str, float]]) -> list[RunResult]:
    seed, total, idx, variant, params = args
    return run_experiments(
        mrobot9(),
        ScenarioSpec(variant=variant),
        AttractorParams.from_dict(params),
        seed=seed,
        total=total,
        indices=idx,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variant", default="none", choices=["none", "elbow"])
    ap.add_argument("--param", action="append", default=[], help="name=value override")
    ap.add_argument("--show", type=int, default=5, help="failed runs to list")
    a = ap.parse_args()
    params = {k: float(v) for k, v in (p.split("=", 1) for p in a.param)}
    t0 = time.perf_counter()
    parts = [list(range(w, a.runs, a.workers)) for w in range(a.workers)]
    jobs = [(a.seed, a.runs, p, a.variant, params) for p in parts]
    if a.workers == 1:
        res = _work(jobs[0])
    else:
        with ProcessPoolExecutor(a.workers) as ex:
            res = [r for part in ex.map(_work, jobs) for r in part]
    wall = time.perf_counter() - t0
    res.sort(key=lambda r: r.index)
    s = summarize(res)
    print(json.dumps(s, indent=1, default=float))
    steps = sum(int(r.metrics["steps"]) for r in res)
    print(
        f"{a.runs} runs, {steps} steps in {wall:.1f} s wall on {a.workers} workers: "
        f"{a.runs / wall:.1f} experiments/s, {steps / wall:.0f} run-steps/s"
    )
    bad = [r for r in res if r.classification != "clean_success"]
    for r in bad[: a.show]:
        m = r.metrics
        print(
            r.index,
            r.classification,
            r.status,
            {
                k: m[k]
                for k in (
                    "min_clearance_tool",
                    "min_clearance_arm",
                    "joint_limit_violation_steps",
                    "configuration_jumps",
                    "held_steps",
                    "no_feasible_alpha_steps",
                    "final_distance",
                    "unavoidable_collision_steps",
                )
            },
        )


if __name__ == "__main__":
    main()
