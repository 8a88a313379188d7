"""Benchmarks: ``tocsd bench trajopt`` times the whole-body TO on fixed candidates: a handrail gait that is
feasible and physical between the nodes, and a chimney schedule that was feasible under the first
transcription and is not at today's effort limits (1 306 violated rows after 60 iterations, 2026-12-20;
README *Known limitations*), kept as the chimney's load of the same size.

Per (scenario, parameterisation, linear solver, rows Ipopt gets: those the candidate bounds or all) the
solver is built once (first solve), then the same
candidate is solved again ``--repeats`` times on the reused solver, cold-started, with the scenario's
iteration budget; the record holds the build time, the medians of the reused solves, the plan's
continuous-time check, the process's resident memory after the solves and its high-water mark.
Records of one run are side by side on the same machine state. One human-readable line per record,
then the records as a JSON list on the last line.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
from typing import Callable, Sequence

from ..core import trajopt
from ..core.environment import make_environment
from ..core.errors import PlanningError
from ..core.params import PARAMETERIZATIONS, load_scenario
from ..core.result import current_rss_mb, process_peak_rss_mb
from ..core.robot import load_robot
from ..core.schedule import ContactSchedule, make_phase, phase_from_dict
from ..core.verify import physics_check

LINEAR_SOLVERS = ("mumps", "spral")
# Which rows of g Ipopt gets: those the candidate bounds, or all of them (the others unbounded).
ROW_SETS = ("used", "all")

LF, RF, LH, RH = "left_foot", "right_foot", "left_hand", "right_hand"


def _handrails_free() -> list[tuple[list[str], float]]:
    """A diagonal gait along the rails (each foot swings with the opposite hand), 0.5 s a phase: feasible,
    and physical between the nodes, with the first-order-hold transcription."""
    return [([RF, LH] if j % 2 == 0 else [LF, RH], 0.5) for j in range(10)]


def _chimney_free() -> list[tuple[list[str], float]]:
    """The free phases of the chimney plan (dz = 1 m) that ``tocsd bench experiments`` seed 3 found feasible
    under the first transcription (only at its nodes); not feasible now."""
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


def bench_record(scenario_name: str, parameterization: str, repeats: int, linear_solver: str = "mumps",
                 rows: str = "used") -> dict:
    scenario = load_scenario(scenario_name)
    robot = load_robot(scenario.robot)
    environment = make_environment(scenario.environment, known_end_effectors=robot.ee_names)
    settings = dataclasses.replace(scenario.trajopt, parameterization=parameterization, linear_solver=linear_solver,
                                   drop_unused_rows=rows == "used")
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
    check = physics_check(robot, environment, last.trajectory)
    return {"scenario": scenario_name, "parameterization": parameterization, "linear_solver": linear_solver,
            "rows": rows, "solver_rows": last.stats.solver_rows, "nodes": last.stats.nodes,
            "variables": last.stats.variables, "constraints": last.stats.constraints,
            "build_time_s": first.stats.build_time_s, "setup_time_s": setup, "solve_time_s": solve,
            "iterations": iterations, "ms_per_iteration": 1e3 * solve / max(iterations, 1),
            "violations": last.violations, "violated_groups": last.violated_groups, "status": last.stats.status,
            "function_eval_fraction": evals, "repeats": repeats,
            "max_solver_iterations": settings.max_solver_iterations,
            "ct_max_stance_slip": check.ct_max_stance_slip, "ct_max_penetration": check.ct_max_penetration,
            "ct_base_force_residual_max": check.ct_base_force_residual_max,
            "ct_max_node_defect": check.ct_max_node_defect,
            "rss_after_solves_mb": current_rss_mb(),
            "peak_rss_mb": process_peak_rss_mb()}


def _format(r: dict) -> str:
    return (f"{r['scenario']:<10} {r['parameterization']:<10} {r['linear_solver']:<6} nodes {r['nodes']:>4} "
            f"vars {r['variables']:>6} rows {r['solver_rows']:>6}/{r['constraints']:<6} "
            f"build {r['build_time_s']:6.1f} s  setup {1e3 * r['setup_time_s']:6.1f} ms  "
            f"solve {r['solve_time_s']:6.2f} s  it {r['iterations']:>4g}  {r['ms_per_iteration']:6.1f} ms/it  "
            f"eval {100 * r['function_eval_fraction']:4.1f} %  violations {r['violations']} ({r['status']})  "
            f"slip {100 * r['ct_max_stance_slip']:.2f} cm  base force {r['ct_base_force_residual_max']:.3f} m g  "
            f"RSS {r['rss_after_solves_mb']:.0f} MB (peak {r['peak_rss_mb']:.0f} MB)")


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
    parser.add_argument("--linear-solvers", default="mumps", dest="linear_solvers",
                        type=lambda s: _list(s, LINEAR_SOLVERS, "--linear-solvers"))
    parser.add_argument("--rows", default="used", type=lambda s: _list(s, ROW_SETS, "--rows"),
                        help="rows of g Ipopt gets: used (those the candidate bounds), all")
    parser.add_argument("--repeats", type=int, default=1, help="reused-solver solves per record (median)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if "spral" in args.linear_solvers:
        # SPRAL refuses to run unless OpenMP is set up this way before it first starts.
        os.environ.setdefault("OMP_CANCELLATION", "TRUE")
        os.environ.setdefault("OMP_PROC_BIND", "TRUE")
    records = []
    try:
        for name in args.scenarios:
            for par in args.parameterizations:
                for solver in args.linear_solvers:
                    for rows in args.rows:
                        record = bench_record(name, par, args.repeats, solver, rows)
                        print(_format(record), flush=True)
                        records.append(record)
    except PlanningError as exc:
        print(f"bench trajopt: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(records))
    return 0
