"""``tocsd bench pool``: parallel efficiency of the worker pool on the same candidates.

The candidates are the planner's first CEM population for a scenario and seed. Each pool size is
warmed up first (every worker builds its solver once, as in a plan), then the same candidates are
evaluated and timed; efficiency = T(1 worker) / (n x T(n workers)). Last line: JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from typing import Sequence

from ..core.planner import (CandidatePayload, evaluate_candidate, fixed_phases, make_search, request_for_scenario,
                            usable_codes)
from ..core.result import TrajOptResult
from ..core.robot import load_robot
from ..core.schedule import decode_member
from ..core.workers import make_executor


def first_population(scenario_name: str, seed: int, n: int) -> list[CandidatePayload]:
    """The planner's first ``n`` candidates for this scenario and seed."""
    request = request_for_scenario(scenario_name, {"search": {"population_size": n, "elites": 1, "seed": seed}})
    s, t = request.scenario.search, request.scenario.trajopt
    robot = load_robot(request.scenario.robot)
    ee = robot.ee_names
    population = make_search(s, len(ee), usable_codes(s.allowed_codes, ee, request.environment), seed).ask()
    leading, trailing = fixed_phases(request.scenario, ee)
    return [CandidatePayload(robot.name, request.environment, request.goal,
                             decode_member(population.discrete[m], population.continuous[m], ee, leading, trailing),
                             t, t.max_solver_iterations, s.violation_penalty) for m in range(n)]


def time_pool(payloads: list[CandidatePayload], workers: int, repeats: int) -> dict:
    with make_executor("process", workers) as executor:
        executor.evaluate(evaluate_candidate, [payloads[0]] * workers)  # every worker builds its solver
        walls, results = [], []
        for _ in range(repeats):
            start = time.perf_counter()
            results = executor.evaluate(evaluate_candidate, payloads)
            walls.append(time.perf_counter() - start)
    solved = [r for r in results if isinstance(r, TrajOptResult)]
    return {"workers": workers, "wall_s": statistics.median(walls), "walls_s": walls,
            "candidate_solve_s": [r.stats.solve_time_s for r in solved],
            "violations": [r.violations for r in solved], "failures": len(results) - len(solved)}


def bench_pool(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench pool", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="handrails")
    parser.add_argument("--candidates", type=int, default=8)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    payloads = first_population(args.scenario, args.seed, args.candidates)
    serial = time_pool(payloads, 1, args.repeats)
    parallel = time_pool(payloads, args.workers, args.repeats)
    efficiency = serial["wall_s"] / (args.workers * parallel["wall_s"])
    for r in (serial, parallel):
        print(f"{r['workers']} worker(s): {r['wall_s']:.1f} s for {len(payloads)} candidates "
              f"(median candidate {statistics.median(r['candidate_solve_s'] or [0]):.2f} s)", flush=True)
    print(f"parallel efficiency {args.workers} vs 1 workers: {100 * efficiency:.0f} %")
    print(json.dumps({"scenario": args.scenario, "seed": args.seed, "candidates": len(payloads),
                      "serial": serial, "parallel": parallel, "efficiency": efficiency, "cores": os.cpu_count()}))
    return 0
