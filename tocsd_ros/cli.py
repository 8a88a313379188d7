"""``tocsd``: offline use of the planner — plan, bench, replay, render."""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path

from tocsd_ros.core.errors import PlanningError
from tocsd_ros.core.schedule import log_from_duration


def _plan_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="plan a scenario and write summary.json, trajectory.npz, plan.mcap, figures")
    p.add_argument("--scenario", default="handrails",
                   help="a scenario of config/scenarios (handrails, chimney, flat, vault, stairs, custom, g1_step, "
                   "go2_flat, ...)")
    p.add_argument("--surfaces", type=Path, default=None,
                   help="YAML file with a list `surfaces:` (as in config/environments) added to the scenario's "
                        "environment; with --scenario custom they are the whole environment")
    p.add_argument("--goal", type=float, nargs=3, metavar=("DX", "DY", "DZ"), default=None,
                   help="base displacement (m), replaces the scenario's goal")
    p.add_argument("--full-posture", action=argparse.BooleanOptionalAction, default=None,
                   help="end in the initial posture (default: the scenario's choice)")
    p.add_argument("--distance", type=float, help="forward base displacement (m), replaces the scenario's x")
    p.add_argument("--dz", type=float, help="base height change (m), replaces the scenario's z")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--executor", choices=["process", "serial", "dask"], default=None)
    p.add_argument("--scheduler", default=None, help="dask scheduler address (default: local cluster)")
    p.add_argument("--population", type=int, default=None)
    p.add_argument("--elites", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None, help="CEM iterations (K)")
    p.add_argument("--free-phases", type=int, default=None)
    p.add_argument("--phase-duration", type=float, default=None, help="initial duration guess of a free phase (s)")
    p.add_argument("--segment-length", type=float, default=None, help="longest base displacement one search plans "
                   "(m): a longer task is planned in equal segments, each from the last one's end (0 = one search; "
                   "default: the scenario's, chimney 1 m)")
    p.add_argument("--objective", default=None, help="feasibility (stop at the first feasible plan), min_time or "
                   "min_effort (run all CEM iterations, keep the best feasible plan)")
    p.add_argument("--solver-iterations", type=int, default=None, help="Ipopt budget per candidate")
    p.add_argument("--parameterization", choices=["tangent", "quaternion"], default=None)
    p.add_argument("--time-limit", type=float, default=None, help="seconds (0 = none)")
    p.add_argument("--out", default="out/plan", help="output directory")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no live progress display")


def plan_overrides(args: argparse.Namespace, scenario_goal: tuple[float, float, float]) -> dict:
    search = {k: v for k, v in {
        "seed": args.seed, "workers": args.workers, "executor": args.executor,
        "scheduler_address": args.scheduler, "population_size": args.population, "elites": args.elites,
        "max_iterations": args.iterations, "free_phases": args.free_phases, "time_limit": args.time_limit,
        "objective": args.objective, "segment_length": args.segment_length,
        "initial_log_duration": None if args.phase_duration is None else log_from_duration(args.phase_duration),
    }.items() if v is not None}
    trajopt = {k: v for k, v in {"max_solver_iterations": args.solver_iterations,
                                 "parameterization": args.parameterization}.items() if v is not None}
    goal: dict = {}
    x, y, z = args.goal if args.goal is not None else scenario_goal
    if args.goal is not None or args.distance is not None or args.dz is not None:
        goal["base_displacement"] = (x if args.distance is None else args.distance, y,
                                     z if args.dz is None else args.dz)
    if args.full_posture is not None:
        goal["constrain_full_posture"] = args.full_posture
    return {"search": search, "trajopt": trajopt, "goal": goal}


def run_plan(args: argparse.Namespace) -> int:
    from tocsd_ros.core.composition import segment_count
    from tocsd_ros.core.environment import surfaces_file
    from tocsd_ros.core.params import load_scenario
    from tocsd_ros.core.planner import Planner, request_for_scenario
    from tocsd_ros.core.robot import load_robot
    from tocsd_ros.core.result import process_peak_rss_mb
    from tocsd_ros.io.render import render_plan, save_trajectory_files
    from tocsd_ros.io.serialization import json_default
    from tocsd_ros.ros.recorder import write_plan
    from tocsd_ros.progress import ProgressDisplay

    base = load_scenario(args.scenario)
    request = request_for_scenario(args.scenario, plan_overrides(args, base.goal.base_displacement),
                                   extra_surfaces=surfaces_file(args.surfaces, load_robot(base.robot).ee_names))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    planner = Planner()
    try:
        segments = segment_count(request.goal, request.scenario.search)
        with ProgressDisplay(request.scenario.search, enabled=not args.quiet, segments=segments) as display:
            result = planner.plan(request, on_progress=display.update)
    finally:
        planner.close()
    summary = result.summary()
    summary.update(scenario=args.scenario, goal=list(request.goal.base_displacement),
                   machine={"cores": os.cpu_count()})
    if result.trajectory is not None:
        save_trajectory_files(result.trajectory, request.environment, out / "trajectory.npz", request.scenario.robot)
        summary["trajectory_file"] = "trajectory.npz"
    summary["recording"] = str(write_plan(result, request, out))
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=json_default))
    if not args.no_figures and result.trajectory is not None:
        figures = render_plan(result, request.environment, load_robot(request.scenario.robot), out)
        print(f"figures: {', '.join(p.name for p in figures)}")
    print(f"{result.code.name}: {result.message}")
    for part in result.segments:
        print(f"segment {part['segment']}: {part['code']}, {part['violations']} violations, "
              f"{part['wall_time_s']:.1f} s, {part['evaluations']} evaluations, seed {part['seed']}")
    final = result.final_continuation
    if final and "failure" not in final:
        print(f"final continuation of the best candidate: {final['violations_before']} -> {final['violations_after']} "
              f"violations in {final['iterations']} iterations ({final['solve_time_s']:.1f} s)"
              + ("" if final["kept"] else ", not kept"))
    elif final:
        print(f"final continuation of the best candidate failed: {final['failure']}")
    compiled = f" (of which {result.compile_time_s:.1f}s compiling)" if result.compile_time_s else ""
    print(f"feasible={result.feasible} violations={result.violations} wall_time={result.planning_time:.1f}s{compiled} "
          f"cem_iterations={result.cem_iterations} evaluations={result.evaluations} objective={result.objective}"
          f" value={result.objective_value} -> {out / 'summary.json'}")
    worker_peak = result.worker_peak_rss_mb
    print(f"memory: peak resident set of a solving worker {'-' if worker_peak is None else f'{worker_peak:.0f} MB'}, "
          f"of this process {process_peak_rss_mb():.0f} MB")
    return 0 if result.feasible else 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # SIGTERM unwinds like Ctrl-C, so worker pools and recordings are closed on the way out.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    parser = argparse.ArgumentParser(prog="tocsd", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _plan_parser(sub)
    for name, text in (("bench", "benchmarks: trajopt, stage-ocp, pool, experiments, report, load, shutdown, support"),
                       ("replay", "republish a recorded plan (.mcap) on ROS 2 topics"),
                       ("render", "figures and HTML animation from a recorded plan (.mcap)"),
                       ("recover", "rewrite a .mcap.partial left by a killed run as a valid, indexed .mcap"),
                       ("call", "send a YAML task to the running planner node (PlanClient)")):
        sub.add_parser(name, help=text, add_help=False)
    if argv and argv[0] in ("bench", "replay", "render", "recover", "call"):
        return _delegate(argv[0], argv[1:])
    args = parser.parse_args(argv)
    try:
        return run_plan(args)
    except PlanningError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _delegate(command: str, rest: list[str]) -> int:
    if command == "bench":
        from tocsd_ros.bench import bench_main

        return bench_main(rest)
    if command == "replay":
        from tocsd_ros.ros.replay_node import replay_main

        return replay_main(rest)
    if command == "recover":
        return recover_main(rest)
    if command == "call":
        from tocsd_ros.client import call_main

        return call_main(rest)
    from tocsd_ros.io.render import render_main

    return render_main(rest)


def recover_main(argv: list[str]) -> int:
    """``tocsd recover FILE.mcap.partial [--out FILE.mcap]``."""
    from tocsd_ros.io.recording import recover

    parser = argparse.ArgumentParser(prog="tocsd recover", description="Rewrite a partial recording (left by a "
                                     "killed planner) as a valid MCAP with summary and index.")
    parser.add_argument("file", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="output (default: the name without .partial)")
    args = parser.parse_args(argv)
    if not args.file.is_file():
        print(f"tocsd recover: no such file: {args.file}", file=sys.stderr)
        return 2
    try:
        out, count = recover(args.file, args.out)
    except Exception as exc:
        print(f"tocsd recover: cannot recover {args.file}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(f"{out} ({count} messages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
