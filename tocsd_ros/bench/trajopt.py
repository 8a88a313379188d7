"""Benchmarks: ``tocsd bench trajopt`` times the whole-body TO on fixed, known-good candidates.

Per (scenario, parameterisation) the solver is built once (first solve), then the same candidate is
solved again ``--repeats`` times on the reused solver, cold-started, with the scenario's iteration
budget; the record holds the build time and the medians of the reused solves. One human-readable line
per record, then the records as a JSON list on the last line (for scripts).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
from typing import Callable, Sequence

from ..core import trajopt
from ..core.environment import make_environment
from ..core.errors import PlanningError
from ..core.params import PARAMETERIZATIONS, load_scenario
from ..core.robot import load_robot
from ..core.schedule import ContactSchedule, make_phase, phase_from_dict

LF, RF, LH, RH = "left_foot", "right_foot", "left_hand", "right_hand"


def _handrails_free() -> list[tuple[list[str], float]]:
    """The free phases of the feasible plan found by ``tocsd plan --scenario handrails --seed 1``."""
    return [([LF, RF], 0.705), ([LF, RF, RH], 0.705), ([LF, RF], 0.705), ([LH, RH], 0.202), ([], 0.705),
            ([LH, RH], 0.705), ([RF], 0.313), ([LF, LH], 0.705), ([LH], 0.705), ([RF, RH], 0.705)]


def _chimney_free() -> list[tuple[list[str], float]]:
    """The free phases of a feasible chimney plan (dz = 1 m, ``tocsd bench experiments`` seed 3)."""
    return [([LF, RF], 0.502), ([LH, RH], 0.202), ([RF], 0.502), ([RF, LH, RH], 0.202), ([LF, RH], 0.212),
            ([LF, RH], 0.268), ([RF, LH, RH], 0.202), ([LF, RF, RH], 0.264)]


FREE_PHASES: dict[str, Callable[[], list[tuple[list[str], float]]]] = {
    "handrails": _handrails_free, "chimney": _chimney_free}


def bench_schedule(scenario_name: str, ee_names: Sequence[str]) -> ContactSchedule:
    """The scenario's fixed phases around the benchmark's free phases."""
    scenario = load_scenario(scenario_name)
    return (tuple(phase_from_dict(p, ee_names, fixed=True) for p in scenario.leading_phases)
            + tuple(make_phase(c, d, ee_names) for c, d in FREE_PHASES[scenario_name]())
            + tuple(phase_from_dict(p, ee_names, fixed=True) for p in scenario.trailing_phases))


def bench_record(scenario_name: str, parameterization: str, repeats: int) -> dict:
    scenario = load_scenario(scenario_name)
    robot = load_robot(scenario.robot)
    environment = make_environment(scenario.environment, known_end_effectors=robot.ee_names)
    settings = dataclasses.replace(scenario.trajopt, parameterization=parameterization)
    schedule = bench_schedule(scenario_name, robot.ee_names)
    # Full solves (no stop at the first feasible iterate): the cost of a candidate that uses its budget.
    first = trajopt.solve_schedule(environment, scenario.goal, schedule, settings, robot_name=scenario.robot,
                                   stop_when_feasible=False)
    reused = [trajopt.solve_schedule(environment, scenario.goal, schedule, settings, robot_name=scenario.robot,
                                     stop_when_feasible=False) for _ in range(repeats)]
    setup = statistics.median(r.stats.setup_time_s for r in reused)
    solve = statistics.median(r.stats.solve_time_s for r in reused)
    iterations = statistics.median(r.stats.iterations for r in reused)
    evals = statistics.median(r.stats.function_eval_time_s / r.stats.solve_time_s for r in reused)
    last = reused[-1]
    return {"scenario": scenario_name, "parameterization": parameterization, "nodes": last.stats.nodes,
            "variables": last.stats.variables, "constraints": last.stats.constraints,
            "build_time_s": first.stats.build_time_s, "setup_time_s": setup, "solve_time_s": solve,
            "iterations": iterations, "ms_per_iteration": 1e3 * solve / max(iterations, 1),
            "violations": last.violations, "violated_groups": last.violated_groups, "status": last.stats.status,
            "function_eval_fraction": evals, "repeats": repeats,
            "max_solver_iterations": settings.max_solver_iterations}


def _format(r: dict) -> str:
    return (f"{r['scenario']:<10} {r['parameterization']:<10} nodes {r['nodes']:>4} vars {r['variables']:>6} "
            f"build {r['build_time_s']:6.1f} s  setup {1e3 * r['setup_time_s']:6.1f} ms  "
            f"solve {r['solve_time_s']:6.2f} s  it {r['iterations']:>4g}  {r['ms_per_iteration']:6.1f} ms/it  "
            f"eval {100 * r['function_eval_fraction']:4.1f} %  violations {r['violations']} ({r['status']})")


def _list(text: str, allowed: Sequence[str], what: str) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in items if s not in allowed]
    if not items or unknown:
        raise argparse.ArgumentTypeError(f"{what}: unknown {unknown or 'empty list'}; allowed {list(allowed)}")
    return items


def bench_trajopt(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench trajopt", description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="handrails,chimney",
                        type=lambda s: _list(s, sorted(FREE_PHASES), "--scenarios"))
    parser.add_argument("--parameterizations", default=",".join(PARAMETERIZATIONS),
                        type=lambda s: _list(s, PARAMETERIZATIONS, "--parameterizations"))
    parser.add_argument("--repeats", type=int, default=1, help="reused-solver solves per record (median)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    records = []
    try:
        for name in args.scenarios:
            for par in args.parameterizations:
                record = bench_record(name, par, args.repeats)
                print(_format(record), flush=True)
                records.append(record)
    except PlanningError as exc:
        print(f"bench trajopt: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(records))
    return 0
