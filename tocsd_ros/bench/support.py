"""``tocsd bench support``: how many times its own weight a robot can hold at rest in a stance.

Each ``--stance`` lists end-effector:surface pairs of one environment (a preset and/or ``--surfaces``);
for each, the best of ``--starts`` local solves of ``core.support`` (posture, contact forces, effort
limits, collision spheres out of the touched surfaces). A value below 1: the stance cannot hold the
robot at all. Last line: JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Sequence

from ..core.environment import make_environment, surfaces_file
from ..core.errors import PlanningError
from ..core.robot import known_robots, load_robot
from ..core.support import support_capacity


def parse_stance(text: str) -> dict[str, str]:
    """``left_foot:left_wall,right_foot:right_wall`` -> {end-effector: surface}."""
    pairs = [item.split(":") for item in text.split(",") if item]
    if not pairs or any(len(pair) != 2 or not all(pair) for pair in pairs):
        raise argparse.ArgumentTypeError(f"a stance is end_effector:surface pairs separated by commas, got {text!r}")
    return dict(pairs)


def bench_support(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench support", description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="talos", help=f"one of {known_robots()}")
    parser.add_argument("--environment", default="chimney",
                        help="environment preset (config/environments); '' for --surfaces alone")
    parser.add_argument("--surfaces", type=Path, default=None,
                        help="YAML file with a list `surfaces:` (as in config/environments) added to the preset")
    parser.add_argument("--stance", type=parse_stance, action="append", required=True,
                        help="end_effector:surface,... (repeat for several stances)")
    parser.add_argument("--starts", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        robot = load_robot(args.robot)
        environment = make_environment(args.environment, surfaces_file(args.surfaces, robot.ee_names),
                                       known_end_effectors=robot.ee_names, surface_kinds=robot.surface_kinds)
        results = [support_capacity(robot, environment, stance, args.starts, args.seed) for stance in args.stance]
    except PlanningError as exc:
        print(f"tocsd bench support: {exc}")
        return 2
    records = []
    for r in results:
        converged = [g for g in r.gammas if g > 0]
        median = statistics.median(converged) if converged else 0.0
        stance = ", ".join(f"{ee} on {surface}" for ee, surface in r.stance.items())
        if converged:
            print(f"{stance}: holds {r.gamma:.2f} x its weight (median {median:.2f} over {len(converged)}/"
                  f"{len(r.gammas)} converged starts); at their limit: {', '.join(r.limiting_joints)}", flush=True)
        else:
            print(f"{stance}: no start found a posture that reaches these surfaces in equilibrium "
                  f"(0/{len(r.gammas)} converged)", flush=True)
        records.append({"stance": r.stance, "gamma": r.gamma, "gammas": r.gammas, "median": median,
                        "limiting_joints": r.limiting_joints, "point_forces_mg": r.point_forces.round(4).tolist(),
                        "q": r.q.round(4).tolist()})
    print(json.dumps({"robot": args.robot, "environment": args.environment, "starts": args.starts,
                      "seed": args.seed, "stances": records}))
    return 0
