"""ROS message layouts as plain dicts, and their ``ros2msg`` schema texts. No rclpy import here.

The single source of how the project's data maps onto ROS messages: ``conversions`` fills rclpy message
objects from these dicts (node, client), ``recorder`` writes them as exact CDR into MCAP (with the schema
texts), so the recording, the service response and the published topics agree field for field.

Joint trajectories carry positions, velocities and accelerations at every node. For a
``first_order_hold`` trajectory (controls linear over each interval, the joint motion a cubic), point k
gets the node value ``a[k]``, so a quintic spline through (position, velocity, acceleration), as ROS'
joint_trajectory_controller builds when accelerations are given, reproduces the planned motion exactly.
For ``zero_order_hold`` trajectories (K interval rows) interval k goes on point k and the last point
gets zeros.
"""
from __future__ import annotations

import math
import os
import re
import sys
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..core.environment import Environment, Surface
from ..core.errors import ErrorCode
from ..core.planner import PlanRequest, PlanResult, Progress
from ..core.result import Trajectory

WORLD_FRAME = "world"
FORCE_ARROW_M_PER_N = 1e-3  # 1 kN draws as a 1 m arrow
SURFACE_THICKNESS_M = 0.01  # drawn thickness of a half-space surface (a solid is drawn with its own)
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80


# ---------------------------------------------------------------------------------------------
# schemas (ros2msg text from the installed interface definitions)
# ---------------------------------------------------------------------------------------------
def _share_roots() -> list[Path]:
    prefixes = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]
    return [Path(p) / "share" for p in prefixes if p]


def _interface_text(full_name: str) -> str:
    """The .msg text of ``pkg/msg/Type``, or one half of a .srv for ``pkg/srv/Type_Request|_Response``."""
    pkg, kind, name = full_name.split("/")
    part = None
    if kind == "srv":
        name, part = name.rsplit("_", 1)
    for root in _share_roots():
        path = root / pkg / kind / f"{name}.{kind}"
        if path.is_file():
            text = path.read_text()
            if part is None:
                return text
            request, response = re.split(r"^---\s*$", text, maxsplit=1, flags=re.M)
            return request if part == "Request" else response
    raise FileNotFoundError(f"no definition of {full_name} under {[str(r) for r in _share_roots()]}")


def _field_type(line: str) -> tuple[str, str] | None:
    """(type token, base type) of a field line; None for comments, blanks and constants."""
    code = line.split("#", 1)[0].strip()
    if not code:
        return None
    type_token, rest = code.split(None, 1)
    name = rest.split()[0]
    if "=" in name or (name.isupper() and "=" in rest):
        return None  # a constant
    return type_token, re.sub(r"\[.*\]$", "", type_token).split("<=")[0]


def _qualified(text: str, pkg: str) -> str:
    """The text with same-package type names written ``pkg/Type``."""
    lines = []
    for line in text.splitlines():
        parsed = _field_type(line)
        if parsed and parsed[1] not in _PRIMITIVES and "/" not in parsed[1]:
            line = line.replace(parsed[0], f"{pkg}/{parsed[0]}", 1)
        lines.append(line)
    return "\n".join(lines)


def _nested_types(text: str, pkg: str) -> list[str]:
    out: list[str] = []
    for line in text.splitlines():
        parsed = _field_type(line)
        if parsed is None or parsed[1] in _PRIMITIVES:
            continue
        base = parsed[1] if "/" in parsed[1] else f"{pkg}/{parsed[1]}"
        out.append(f"{base.split('/')[0]}/msg/{base.split('/')[-1]}")
    return out


def message_definition(full_name: str) -> str:
    """Full ``ros2msg`` schema text: the type's text, then every nested type once, depth first."""
    seen: list[str] = []

    def visit(name: str) -> None:
        for nested in _nested_types(_interface_text(name), name.split("/")[0]):
            if nested not in seen:
                seen.append(nested)
                visit(nested)

    visit(full_name)
    parts = [_qualified(_interface_text(full_name), full_name.split("/")[0]).rstrip("\n")]
    for name in seen:
        pkg, _, type_name = name.split("/")
        parts += [_SEPARATOR, f"MSG: {pkg}/{type_name}", _qualified(_interface_text(name), pkg).rstrip("\n")]
    return "\n".join(parts) + "\n"


# ---------------------------------------------------------------------------------------------
# small pieces
# ---------------------------------------------------------------------------------------------
def time_dict(seconds: float) -> dict:
    """builtin_interfaces Time/Duration of a non-negative number of seconds."""
    ns = int(round(seconds * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def stamp_dict(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def header_dict(stamp_ns: int, frame_id: str = WORLD_FRAME) -> dict:
    return {"stamp": stamp_dict(stamp_ns), "frame_id": frame_id}


def xyz(values: Sequence[float]) -> dict:
    return {"x": float(values[0]), "y": float(values[1]), "z": float(values[2])}


def quat(xyzw: Sequence[float]) -> dict:
    return {"x": float(xyzw[0]), "y": float(xyzw[1]), "z": float(xyzw[2]), "w": float(xyzw[3])}


def control_row(traj: Trajectory, values: np.ndarray, k: int, columns: slice) -> list[float]:
    """Row k of a control quantity (a, forces, tau) for point k.

    first_order_hold: one row per node, so point k gets row k. zero_order_hold: K interval rows,
    interval k on point k and zeros on the final node."""
    if k < values.shape[0]:
        return [float(x) for x in values[k, columns]]
    return [0.0] * len(range(*columns.indices(values.shape[1])))


# ---------------------------------------------------------------------------------------------
# trajectories, schedules, progress, results
# ---------------------------------------------------------------------------------------------
def joint_trajectory_dict(traj: Trajectory, stamp_ns: int = 0) -> dict:
    """trajectory_msgs/JointTrajectory: joints in robot order, one point per TO node, with positions,
    velocities, accelerations and efforts at every point (see the module docstring)."""
    joints, rates = slice(7, None), slice(6, None)
    points = [{"positions": [float(x) for x in traj.q[k, joints]],
               "velocities": [float(x) for x in traj.v[k, rates]],
               "accelerations": control_row(traj, traj.a, k, rates),
               "effort": control_row(traj, traj.tau, k, rates),
               "time_from_start": time_dict(float(traj.times[k]))} for k in range(len(traj.times))]
    return {"header": header_dict(stamp_ns), "joint_names": list(traj.joint_names), "points": points}


def base_trajectory_dict(traj: Trajectory, stamp_ns: int = 0) -> dict:
    """trajectory_msgs/MultiDOFJointTrajectory of the floating base (joint 'base', pose in the world).

    Velocities/accelerations are the base's body-frame twist and its rate (Pinocchio convention)."""
    points = []
    for k in range(len(traj.times)):
        acc = control_row(traj, traj.a, k, slice(0, 6))
        points.append({
            "transforms": [{"translation": xyz(traj.q[k, 0:3]), "rotation": quat(traj.q[k, 3:7])}],
            "velocities": [{"linear": xyz(traj.v[k, 0:3]), "angular": xyz(traj.v[k, 3:6])}],
            "accelerations": [{"linear": xyz(acc[0:3]), "angular": xyz(acc[3:6])}],
            "time_from_start": time_dict(float(traj.times[k]))})
    return {"header": header_dict(stamp_ns), "joint_names": ["base"], "points": points}


def contact_phase_dicts(schedule: Iterable[dict]) -> list[dict]:
    """tocsd_msgs/ContactPhase[] from schedule dicts (``Phase.as_dict``)."""
    return [{"end_effectors": list(p["end_effectors"]), "duration": float(p["duration"])} for p in schedule]


def contact_sequence_dict(plan_id: str, schedule: Iterable[dict], stamp_ns: int = 0) -> dict:
    return {"header": header_dict(stamp_ns), "plan_id": plan_id, "phases": contact_phase_dicts(schedule)}


def progress_dict(progress: Progress) -> dict:
    """tocsd_msgs/PlanProgress."""
    return {"plan_id": progress.plan_id, "iteration": int(progress.iteration), "evaluated": int(progress.evaluated),
            "best_violations": int(progress.best_violations), "best_fitness": float(progress.best_fitness),
            "feasible_found": bool(progress.feasible_found), "elapsed": float(progress.elapsed),
            "best_contact_sequence": contact_phase_dicts(progress.best_schedule), "objective": progress.objective,
            "best_objective": -1.0 if progress.best_objective is None else float(progress.best_objective),
            "stage": progress.stage, "segment": int(progress.segment), "segments": int(progress.segments)}


def response_dict(result: PlanResult | None, code: ErrorCode, message: str, plan_id: str = "",
                  recording_path: str = "", stamp_ns: int = 0) -> dict:
    """tocsd_msgs/msg/PlanResult = PlanMotion response = action result: empty trajectories without a result."""
    out: dict[str, Any] = {"error_code": int(code), "message": message, "plan_id": plan_id,
                           "recording_path": recording_path, "feasible": False, "violations": -1,
                           "joint_trajectory": {"header": header_dict(stamp_ns), "joint_names": [], "points": []},
                           "base_trajectory": {"header": header_dict(stamp_ns), "joint_names": [], "points": []},
                           "contact_sequence": [], "planning_time": 0.0, "cem_iterations": 0}
    if result is not None:
        out.update(feasible=bool(result.feasible), violations=int(result.violations),
                   contact_sequence=contact_phase_dicts(result.schedule),
                   planning_time=float(result.planning_time), cem_iterations=int(result.cem_iterations))
        if result.trajectory is not None:
            out["joint_trajectory"] = joint_trajectory_dict(result.trajectory, stamp_ns)
            out["base_trajectory"] = base_trajectory_dict(result.trajectory, stamp_ns)
    return out


def surface_msg_dict(s: Surface) -> dict:
    """tocsd_msgs/Surface."""
    return {"name": s.name, "origin": xyz(s.origin), "normal": xyz(s.normal), "axis_u": xyz(s.axis_u),
            "half_length_u": float(s.half_length_u), "half_length_v": float(s.half_length_v),
            "friction": float(s.friction), "thickness": float(getattr(s, "thickness", 0.0)),
            "allowed_end_effectors": list(s.allowed_end_effectors), "kind": s.kind}


def request_fields_dict(request: PlanRequest) -> dict:
    """The PlanMotion request fields (robot, environment, goal, options) of a core request (CLI plans)."""
    s, t = request.scenario.search, request.scenario.trajopt
    env = request.environment
    return {"robot": request.scenario.robot,
            "environment": {"preset": env.preset,
                            "surfaces": [] if env.preset else [surface_msg_dict(x) for x in env.surfaces]},
            "goal": {"base_displacement": xyz(request.goal.base_displacement),
                     "constrain_full_posture": bool(request.goal.constrain_full_posture)},
            "options": {"population_size": s.population_size, "elites": s.elites,
                        "max_iterations": s.max_iterations, "free_phases": s.free_phases,
                        "max_solver_iterations": t.max_solver_iterations, "workers": s.workers or 0,
                        "use_seed": s.seed is not None, "seed": s.seed or 0, "time_limit": float(s.time_limit),
                        "objective": s.objective, "phase_duration": math.exp(s.initial_log_duration),
                        "weight_bearing_phases": s.weight_bearing_phases}}


def plan_request_dict(plan_id: str, fields: dict) -> dict:
    """tocsd_msgs/msg/PlanRequest from the request fields (``msg_to_dict`` of a request / goal)."""
    return {"plan_id": plan_id, **{k: fields[k] for k in ("robot", "environment", "goal", "options")}}


# ---------------------------------------------------------------------------------------------
# visualisation (joint states, tf, markers, URDF)
# ---------------------------------------------------------------------------------------------
def rotation_to_quaternion(r: np.ndarray) -> list[float]:
    """xyzw of a rotation matrix (Shepperd's method, numerically safe branch)."""
    tr = float(np.trace(r))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    q[3] = (r[k, j] - r[j, k]) / s
    return q


def _marker(ns: str, marker_id: int, marker_type: int, stamp_ns: int, **fields: Any) -> dict:
    base = {"header": header_dict(stamp_ns), "ns": ns, "id": marker_id, "type": marker_type, "action": 0,
            "pose": {"position": xyz((0, 0, 0)), "orientation": quat((0, 0, 0, 1))},
            "scale": xyz((1, 1, 1)), "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
            "lifetime": time_dict(0.0), "frame_locked": False, "points": []}
    base.update(fields)
    return base


def surface_markers(environment: Environment, stamp_ns: int) -> dict:
    """visualization_msgs/MarkerArray: one cube per surface (lifetime 0 = forever); a solid surface is drawn
    with its thickness, a half-space one as a thin slab below its plane."""
    markers = []
    for i, s in enumerate(environment.surfaces):
        depth = float(getattr(s, "thickness", 0.0)) or SURFACE_THICKNESS_M
        frame = np.column_stack([s.axis_u, s.axis_v, s.normal])
        centre = s.origin - 0.5 * depth * s.normal  # top face in the contact plane
        markers.append(_marker("surfaces", i, 1, stamp_ns,
                               pose={"position": xyz(centre), "orientation": quat(rotation_to_quaternion(frame))},
                               scale=xyz((2 * s.half_length_u, 2 * s.half_length_v, depth)),
                               color={"r": 0.55, "g": 0.6, "b": 0.65, "a": 0.6}, text=s.name))
    return {"markers": markers}


def force_markers(traj: Trajectory, ee_forces: np.ndarray, k: int, ee_positions: np.ndarray, stamp_ns: int,
                  lifetime: float) -> dict:
    """Arrows from each end-effector along its total contact force at point k (``ee_forces``:
    ``traj.ee_forces()``, taken once per trajectory); deletes for free ones."""
    markers = []
    for i in range(len(traj.end_effectors)):
        if k < ee_forces.shape[0] and k < traj.contact.shape[0] and bool(traj.contact[k, i]):
            start = ee_positions[i]
            end = start + FORCE_ARROW_M_PER_N * ee_forces[k, i]
            markers.append(_marker("forces", i, 0, stamp_ns, points=[xyz(start), xyz(end)],
                                   scale=xyz((0.02, 0.04, 0.06)), color={"r": 0.9, "g": 0.2, "b": 0.1, "a": 1.0},
                                   lifetime=time_dict(lifetime)))
        else:
            markers.append(_marker("forces", i, 0, stamp_ns, action=2))
    return {"markers": markers}


def joint_state_dict(traj: Trajectory, k: int, stamp_ns: int) -> dict:
    return {"header": header_dict(stamp_ns, ""), "name": list(traj.joint_names),
            "position": [float(x) for x in traj.q[k, 7:]], "velocity": [float(x) for x in traj.v[k, 6:]],
            "effort": control_row(traj, traj.tau, k, slice(6, None))}


def tf_dict(traj: Trajectory, k: int, stamp_ns: int, child_frame: str) -> dict:
    """tf2_msgs/TFMessage with world -> base link at node k."""
    return {"transforms": [{"header": header_dict(stamp_ns), "child_frame_id": child_frame,
                            "transform": {"translation": xyz(traj.q[k, 0:3]), "rotation": quat(traj.q[k, 3:7])}}]}


def urdf_with_file_uris(urdf_path: Path) -> str:
    """The URDF text with ``package://pkg/...`` mesh URIs made absolute ``file://`` paths (for Foxglove)."""
    text = Path(urdf_path).read_text()

    def resolve(match: re.Match) -> str:
        pkg, rest = match.group(1), match.group(2)
        for parent in Path(urdf_path).resolve().parents:
            for candidate in (parent, parent / pkg):
                if candidate.name == pkg and (candidate / rest).exists():
                    return f"file://{candidate / rest}"
        return match.group(0)

    return re.sub(r"package://([^/\"']+)/([^\"'<>\s]+)", resolve, text)


def root_link(robot: Any) -> str:
    """Name of the link carried by the free-flyer (joint 1), e.g. ``base_link``."""
    model = robot.model
    for frame in model.frames:
        if frame.parentJoint == 1 and frame.name != model.names[1]:
            return frame.name
    return "base_link"
