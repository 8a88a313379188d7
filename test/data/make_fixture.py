"""Regenerate ``test/data/flat_walk_trajectory.{npz,json}``: two steps on flat ground (about 25 s).

Run from the repository root: ``OMP_NUM_THREADS=1 .venv/bin/python test/data/make_fixture.py``.
The figure tests read this file so that they do not have to solve a trajectory.
"""
from __future__ import annotations

import sys
from pathlib import Path

from tocsd_ros.core import trajopt
from tocsd_ros.core.environment import make_environment
from tocsd_ros.core.params import TaskGoal, TrajOptSettings
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.schedule import make_phase
from tocsd_ros.io.render import save_trajectory_files

OUT = Path(__file__).resolve().parent / "flat_walk_trajectory.npz"


def main() -> int:
    robot = load_robot("talos")
    env = make_environment("flat")
    ee = robot.ee_names
    both, left, right = ["left_foot", "right_foot"], ["left_foot"], ["right_foot"]
    schedule = (make_phase(both, 0.3, ee), make_phase(right, 0.5, ee), make_phase(both, 0.3, ee),
                make_phase(left, 0.5, ee), make_phase(both, 0.3, ee))
    res = trajopt.solve_schedule(env, TaskGoal((0.3, 0, 0), True), schedule, TrajOptSettings(), max_iterations=200)
    print(f"violations={res.violations} status={res.stats.status} nodes={res.stats.nodes}")
    for path in save_trajectory_files(res.trajectory, env, OUT):
        print(path, path.stat().st_size, "bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
