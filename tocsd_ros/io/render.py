"""``tocsd render``: figures + HTML animation of a recorded plan, and the ``.npz`` + ``.json`` trajectory files.

A plan recorded as MCAP is read through ``tocsd_ros.io.recording``; a bare trajectory (``X.npz`` with the
arrays of ``Trajectory.to_arrays()`` next to ``X.json`` with names, schedule and surfaces) is read here,
which is what the test fixture uses and what works without a recording.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.environment import Environment
from ..core.errors import PlanningError
from ..core.planner import PlanResult, request_for_scenario
from ..core.result import Trajectory
from ..core.params import load_scenario
from ..core.robot import RobotModel, default_robot, load_robot
from .serialization import TRAJECTORY_ARRAYS as ARRAY_FIELDS
from .serialization import environment_from_dict, environment_to_dict, schedule_from_dicts, schedule_to_dicts


def save_trajectory_files(trajectory: Trajectory, environment: Environment, npz_path: Path,
                          robot: str = "") -> tuple[Path, Path]:
    """Write ``X.npz`` (arrays, float32 to keep files small) and ``X.json`` (robot, names, schedule,
    surfaces)."""
    npz_path = Path(npz_path)
    arrays = {k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in trajectory.to_arrays().items()}
    arrays["times"] = trajectory.times.astype(np.float64)  # node times are compared exactly
    np.savez_compressed(npz_path, **arrays)
    meta = {"robot": robot, "joint_names": list(trajectory.joint_names), "end_effectors": list(trajectory.end_effectors),
            "surface_names": list(trajectory.surface_names),
            "schedule": schedule_to_dicts(trajectory.schedule),
            "control_interpolation": trajectory.control_interpolation,
            "force_frames": list(trajectory.force_frames), "force_owner": list(trajectory.force_owner),
            "environment": environment_to_dict(environment)}
    json_path = npz_path.with_suffix(".json")
    json_path.write_text(json.dumps(meta, indent=1))
    return npz_path, json_path


def load_trajectory_files(npz_path: Path) -> tuple[Trajectory, Environment]:
    """Inverse of ``save_trajectory_files``."""
    npz_path = Path(npz_path)
    meta = json.loads(npz_path.with_suffix(".json").read_text())
    with np.load(npz_path) as data:
        arrays = {k: np.asarray(data[k], dtype=np.float64 if data[k].dtype.kind == "f" else data[k].dtype)
                  for k in ARRAY_FIELDS}
    ee = meta["end_effectors"]
    schedule = schedule_from_dicts(meta["schedule"], ee)
    environment = environment_from_dict(meta["environment"])
    trajectory = Trajectory(**arrays, joint_names=meta["joint_names"], end_effectors=ee,
                            surface_names=meta["surface_names"], schedule=schedule,
                            control_interpolation=meta.get("control_interpolation", "zero_order_hold"),
                            force_frames=meta.get("force_frames", []), force_owner=meta.get("force_owner", []))
    return trajectory, environment


def robot_of(path: Path, result: PlanResult | None = None) -> str:
    """The robot a trajectory file or recording was planned for: as saved or requested ("" = the default
    robot), else (recordings without a request) the robot of the recorded scenario."""
    if path.suffix == ".npz":
        return json.loads(path.with_suffix(".json").read_text()).get("robot") or default_robot()
    from .recording import load_plan_robot

    requested = load_plan_robot(path)
    if requested is None and result is not None:
        return load_scenario(result.scenario).robot
    return requested or default_robot()


def render_plan(result: PlanResult, environment: Environment, robot: RobotModel, out_dir: Path) -> list[Path]:
    """Figures (with the CEM history) and the HTML animation of a plan; [] when it has no trajectory."""
    from .animation import write_html_animation
    from .figures import render_figures

    if result.trajectory is None:
        return []
    out_dir = Path(out_dir)
    paths = render_figures(result.trajectory, environment, robot, out_dir, plan=result)
    paths.append(write_html_animation(result.trajectory, environment, robot, out_dir / "animation.html"))
    return paths


def _environment_for_recording(path: Path, result: PlanResult) -> Environment:
    """The recorded environment; without one (older recordings), the environment of the named scenario."""
    from .recording import load_plan_environment

    recorded = load_plan_environment(path)
    if recorded is not None:
        return recorded
    print(f"tocsd render: {path} records no environment; drawing the {result.scenario!r} scenario's preset",
          file=sys.stderr)
    return request_for_scenario(result.scenario).environment


def render_main(argv: list[str] | None = None) -> int:
    """``tocsd render FILE.mcap|FILE.npz --out DIR``; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="tocsd render",
                                     description="Render figures and an HTML animation of a recorded plan.")
    parser.add_argument("file", type=Path, help="a plan recording (.mcap) or a trajectory (.npz + .json beside it)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--robot", default=None,
                        help="robot description name (default: the robot the file was planned for)")
    args = parser.parse_args(argv)
    if not args.file.is_file():
        print(f"tocsd render: {args.file} does not exist", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        if args.file.suffix == ".npz":
            from .animation import write_html_animation
            from .figures import render_figures

            robot = load_robot(args.robot or robot_of(args.file))
            trajectory, environment = load_trajectory_files(args.file)
            paths = render_figures(trajectory, environment, robot, args.out)
            paths.append(write_html_animation(trajectory, environment, robot, args.out / "animation.html"))
        else:
            from .recording import load_plan

            result = load_plan(args.file)
            if result.trajectory is None:
                print(f"tocsd render: {args.file} holds no trajectory ({result.code.name}: {result.message})",
                      file=sys.stderr)
                return 1
            robot = load_robot(args.robot or robot_of(args.file, result))
            paths = render_plan(result, _environment_for_recording(args.file, result), robot, args.out)
    except (PlanningError, OSError, KeyError, ValueError) as exc:
        print(f"tocsd render: cannot render {args.file}: {exc}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    print(f"rendered {len(paths)} files in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return 0
