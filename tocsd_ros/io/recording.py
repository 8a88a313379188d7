"""Record plans to MCAP (ROS 2 profile, exact CDR) and load them back. No rclpy here: the CLI uses it too.

One plan = one file ``<UTC time>_<plan_id>.mcap`` in the recording directory. It is written as
``<name>.mcap.partial`` and renamed atomically when closed, so a process killed mid-plan leaves a
clearly named ``.partial`` file and never a truncated ``.mcap``.

Topics (schemas ``ros2msg`` built from the installed .msg texts):

===========================  ====================================  ==================================
topic                        type                                  content
===========================  ====================================  ==================================
/tocsd/request               tocsd_msgs/srv/PlanMotion_Request     the request as received
/tocsd/progress              tocsd_msgs/msg/PlanProgress           after every evaluated candidate
/tocsd/joint_trajectory      trajectory_msgs/msg/JointTrajectory   the planned joints
/tocsd/base_trajectory       trajectory_msgs/msg/MultiDOFJoint...  the floating base ('base')
/tocsd/contact_sequence      tocsd_msgs/msg/ContactSequence        the contact schedule
/tocsd/response              tocsd_msgs/srv/PlanMotion_Response    what the client got
/tocsd/plan_result           std_msgs/msg/String                   JSON, everything ``load_plan`` needs
/robot_description           std_msgs/msg/String                   URDF, mesh URIs made file://
/joint_states, /tf           sensor_msgs/JointState, tf2_msgs/TFM  one sample per trajectory node
/tocsd/markers               visualization_msgs/msg/MarkerArray    surfaces (cubes), forces (arrows)
===========================  ====================================  ==================================

The motion samples (/joint_states, /tf, force arrows) are stamped ``t_result + t`` where ``t_result``
is the time the result was recorded and ``t`` the trajectory time, so a viewer plays the motion right
after the planning phase.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

from ..core.environment import Environment, Surface, surface_to_dict
from ..core.errors import ErrorCode
from ..core.planner import CandidateRecord, PlanRequest, PlanResult, Progress
from ..core.result import PhysicsCheck, Trajectory
from ..core.schedule import Phase

TOPICS = {
    "request": ("/tocsd/request", "tocsd_msgs/srv/PlanMotion_Request"),
    "progress": ("/tocsd/progress", "tocsd_msgs/msg/PlanProgress"),
    "joint_trajectory": ("/tocsd/joint_trajectory", "trajectory_msgs/msg/JointTrajectory"),
    "base_trajectory": ("/tocsd/base_trajectory", "trajectory_msgs/msg/MultiDOFJointTrajectory"),
    "contact_sequence": ("/tocsd/contact_sequence", "tocsd_msgs/msg/ContactSequence"),
    "response": ("/tocsd/response", "tocsd_msgs/srv/PlanMotion_Response"),
    "plan_result": ("/tocsd/plan_result", "std_msgs/msg/String"),
    "robot_description": ("/robot_description", "std_msgs/msg/String"),
    "joint_states": ("/joint_states", "sensor_msgs/msg/JointState"),
    "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
    "markers": ("/tocsd/markers", "visualization_msgs/msg/MarkerArray"),
}
WORLD_FRAME = "world"
PARTIAL_SUFFIX = ".partial"
FORCE_ARROW_M_PER_N = 1e-3  # 1 kN draws as a 1 m arrow
SURFACE_THICKNESS_M = 0.01
RESULT_FORMAT = 1  # version of the /tocsd/plan_result JSON

# tf2_msgs is not among the installed interface packages; its definition is tiny and stable.
_EMBEDDED_MSGS = {
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80


# ---------------------------------------------------------------------------------------------
# schemas
# ---------------------------------------------------------------------------------------------
def _share_roots() -> list[Path]:
    prefixes = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]
    return [Path(p) / "share" for p in prefixes if p]


def _interface_text(full_name: str) -> str:
    """The .msg text of ``pkg/msg/Type``, or one half of a .srv for ``pkg/srv/Type_Request|_Response``."""
    if full_name in _EMBEDDED_MSGS:
        return _EMBEDDED_MSGS[full_name]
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
    """The text with same-package type names written ``pkg/Type`` (readers such as rosbags resolve a
    bare name against the schema's own namespace, which for ``pkg/srv/X_Request`` is not ``pkg/msg``)."""
    lines = []
    for line in text.splitlines():
        parsed = _field_type(line)
        if parsed and parsed[1] not in _PRIMITIVES and "/" not in parsed[1]:
            line = line.replace(parsed[0], f"{pkg}/{parsed[0]}", 1)
        lines.append(line)
    return "\n".join(lines)


def _nested_types(text: str, pkg: str) -> list[str]:
    """``pkg/msg/Type`` of every non-primitive field, in order of appearance."""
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
# plain-dict messages (the single source of the message layout; conversions.py fills ROS types)
# ---------------------------------------------------------------------------------------------
def time_dict(seconds: float) -> dict:
    """builtin_interfaces Time/Duration of a non-negative number of seconds."""
    ns = int(round(seconds * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(stamp_ns: int, frame_id: str = WORLD_FRAME) -> dict:
    return {"stamp": _stamp(stamp_ns), "frame_id": frame_id}


def _xyz(values: Sequence[float]) -> dict:
    return {"x": float(values[0]), "y": float(values[1]), "z": float(values[2])}


def _quat(xyzw: Sequence[float]) -> dict:
    return {"x": float(xyzw[0]), "y": float(xyzw[1]), "z": float(xyzw[2]), "w": float(xyzw[3])}


def _interval_row(values: np.ndarray, k: int, columns: slice) -> list[float]:
    """Row k of an interval quantity (K rows); the final node (k == K) has none: zeros."""
    if k < values.shape[0]:
        return [float(x) for x in values[k, columns]]
    return [0.0] * len(range(*columns.indices(values.shape[1])))


def joint_trajectory_dict(traj: Trajectory, stamp_ns: int = 0) -> dict:
    """trajectory_msgs/JointTrajectory: joints in robot order, one point per TO node.

    Accelerations and efforts are interval values (interval k on point k); the last point gets zeros."""
    joints = slice(7, None)
    rates = slice(6, None)
    points = [{"positions": [float(x) for x in traj.q[k, joints]],
               "velocities": [float(x) for x in traj.v[k, rates]],
               "accelerations": _interval_row(traj.a, k, rates),
               "effort": _interval_row(traj.tau, k, rates),
               "time_from_start": time_dict(float(traj.times[k]))} for k in range(len(traj.times))]
    return {"header": _header(stamp_ns), "joint_names": list(traj.joint_names), "points": points}


def base_trajectory_dict(traj: Trajectory, stamp_ns: int = 0) -> dict:
    """trajectory_msgs/MultiDOFJointTrajectory of the floating base (joint 'base', pose in the world).

    Velocities/accelerations are the base's body-frame twist and its rate (Pinocchio convention)."""
    points = []
    for k in range(len(traj.times)):
        acc = _interval_row(traj.a, k, slice(0, 6))
        points.append({
            "transforms": [{"translation": _xyz(traj.q[k, 0:3]), "rotation": _quat(traj.q[k, 3:7])}],
            "velocities": [{"linear": _xyz(traj.v[k, 0:3]), "angular": _xyz(traj.v[k, 3:6])}],
            "accelerations": [{"linear": _xyz(acc[0:3]), "angular": _xyz(acc[3:6])}],
            "time_from_start": time_dict(float(traj.times[k]))})
    return {"header": _header(stamp_ns), "joint_names": ["base"], "points": points}


def contact_phase_dicts(schedule: Iterable[dict]) -> list[dict]:
    """tocsd_msgs/ContactPhase[] from schedule dicts (``Phase.as_dict``)."""
    return [{"end_effectors": list(p["end_effectors"]), "duration": float(p["duration"])} for p in schedule]


def contact_sequence_dict(plan_id: str, schedule: Iterable[dict], stamp_ns: int = 0) -> dict:
    return {"header": _header(stamp_ns), "plan_id": plan_id, "phases": contact_phase_dicts(schedule)}


def progress_dict(progress: Progress) -> dict:
    """tocsd_msgs/PlanProgress."""
    return {"plan_id": progress.plan_id, "iteration": int(progress.iteration), "evaluated": int(progress.evaluated),
            "best_violations": int(progress.best_violations), "best_fitness": float(progress.best_fitness),
            "feasible_found": bool(progress.feasible_found), "elapsed": float(progress.elapsed),
            "best_contact_sequence": contact_phase_dicts(progress.best_schedule)}


def response_dict(result: PlanResult | None, code: ErrorCode, message: str, plan_id: str = "",
                  recording_path: str = "", stamp_ns: int = 0) -> dict:
    """tocsd_msgs/srv/PlanMotion_Response (also the action result): empty trajectories without a result."""
    out: dict[str, Any] = {"error_code": int(code), "message": message, "plan_id": plan_id,
                           "recording_path": recording_path, "feasible": False, "violations": -1,
                           "joint_trajectory": {"header": _header(stamp_ns), "joint_names": [], "points": []},
                           "base_trajectory": {"header": _header(stamp_ns), "joint_names": [], "points": []},
                           "contact_sequence": [], "planning_time": 0.0, "cem_iterations": 0}
    if result is not None:
        out.update(feasible=bool(result.feasible), violations=int(result.violations),
                   contact_sequence=contact_phase_dicts(result.schedule),
                   planning_time=float(result.planning_time), cem_iterations=int(result.cem_iterations))
        if result.trajectory is not None:
            out["joint_trajectory"] = joint_trajectory_dict(result.trajectory, stamp_ns)
            out["base_trajectory"] = base_trajectory_dict(result.trajectory, stamp_ns)
    return out


def _surface_msg_dict(s: Surface) -> dict:
    return {"name": s.name, "origin": _xyz(s.origin), "normal": _xyz(s.normal), "axis_u": _xyz(s.axis_u),
            "half_length_u": s.half_length_u, "half_length_v": s.half_length_v, "friction": s.friction,
            "allowed_end_effectors": list(s.allowed_end_effectors)}


def request_dict(request: PlanRequest) -> dict:
    """tocsd_msgs/srv/PlanMotion_Request equivalent of a core request (CLI plans)."""
    s, t = request.scenario.search, request.scenario.trajopt
    env = request.environment
    return {"robot": request.scenario.robot,
            "environment": {"preset": env.preset,
                            "surfaces": [] if env.preset else [_surface_msg_dict(x) for x in env.surfaces]},
            "goal": {"base_displacement": _xyz(request.goal.base_displacement),
                     "constrain_full_posture": bool(request.goal.constrain_full_posture)},
            "options": {"population_size": s.population_size, "elites": s.elites,
                        "max_iterations": s.max_iterations, "free_phases": s.free_phases,
                        "max_solver_iterations": t.max_solver_iterations, "workers": s.workers,
                        "use_seed": s.seed is not None, "seed": s.seed or 0, "time_limit": float(s.time_limit)}}


# ---------------------------------------------------------------------------------------------
# visualisation (joint states, tf, markers, URDF)
# ---------------------------------------------------------------------------------------------
def _rotation_to_quaternion(r: np.ndarray) -> list[float]:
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
    base = {"header": _header(stamp_ns), "ns": ns, "id": marker_id, "type": marker_type, "action": 0,
            "pose": {"position": _xyz((0, 0, 0)), "orientation": _quat((0, 0, 0, 1))},
            "scale": _xyz((1, 1, 1)), "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
            "lifetime": time_dict(0.0), "frame_locked": False, "points": []}
    base.update(fields)
    return base


def surface_markers(environment: Environment, stamp_ns: int) -> dict:
    """visualization_msgs/MarkerArray: one thin cube per surface (lifetime 0 = forever)."""
    markers = []
    for i, s in enumerate(environment.surfaces):
        frame = np.column_stack([s.axis_u, s.axis_v, s.normal])
        centre = s.origin - 0.5 * SURFACE_THICKNESS_M * s.normal  # top face in the contact plane
        markers.append(_marker("surfaces", i, 1, stamp_ns,
                               pose={"position": _xyz(centre), "orientation": _quat(_rotation_to_quaternion(frame))},
                               scale=_xyz((2 * s.half_length_u, 2 * s.half_length_v, SURFACE_THICKNESS_M)),
                               color={"r": 0.55, "g": 0.6, "b": 0.65, "a": 0.6}, text=s.name))
    return {"markers": markers}


def force_markers(traj: Trajectory, k: int, ee_positions: np.ndarray, stamp_ns: int, lifetime: float) -> dict:
    """Arrows from each end-effector along its contact force on interval k; deletes for free ones."""
    markers = []
    for i in range(len(traj.end_effectors)):
        if k < traj.forces.shape[0] and bool(traj.contact[k, i]):
            start = ee_positions[i]
            end = start + FORCE_ARROW_M_PER_N * traj.forces[k, i]
            markers.append(_marker("forces", i, 0, stamp_ns, points=[_xyz(start), _xyz(end)],
                                   scale=_xyz((0.02, 0.04, 0.06)), color={"r": 0.9, "g": 0.2, "b": 0.1, "a": 1.0},
                                   lifetime=time_dict(lifetime)))
        else:
            markers.append(_marker("forces", i, 0, stamp_ns, action=2))
    return {"markers": markers}


def urdf_with_file_uris(urdf_path: Path) -> str:
    """The URDF text with ``package://pkg/...`` mesh URIs made absolute ``file://`` paths (for Foxglove)."""
    text = urdf_path.read_text()

    def resolve(match: re.Match) -> str:
        pkg, rest = match.group(1), match.group(2)
        for parent in urdf_path.resolve().parents:
            for candidate in (parent, parent / pkg):
                if candidate.name == pkg and (candidate / rest).exists():
                    return f"file://{candidate / rest}"
        return match.group(0)  # unresolvable: leave it for a viewer that knows the package

    return re.sub(r"package://([^/\"']+)/([^\"'<>\s]+)", resolve, text)


# ---------------------------------------------------------------------------------------------
# plan_result JSON (exact round trip of PlanResult)
# ---------------------------------------------------------------------------------------------
def _phase_dict(p: Phase) -> dict:
    return {"contacts": list(p.contacts), "duration": p.duration, "surfaces": dict(p.surfaces), "fixed": p.fixed}


def result_to_json(result: PlanResult, extra: dict | None = None) -> str:
    traj = result.trajectory
    trajectory = None
    if traj is not None:
        trajectory = {name: value.tolist() for name, value in traj.to_arrays().items()}
        trajectory.update(joint_names=list(traj.joint_names), end_effectors=list(traj.end_effectors),
                          surface_names=list(traj.surface_names), schedule=[_phase_dict(p) for p in traj.schedule])
    doc = {"format": RESULT_FORMAT, "summary": result.summary(), "trajectory": trajectory,
           "physics": result.physics.as_dict() if result.physics else None, **(extra or {})}
    return json.dumps(doc, default=_json_default)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def result_from_json(text: str) -> PlanResult:
    doc = json.loads(text)
    if doc.get("format") != RESULT_FORMAT:
        raise ValueError(f"unsupported plan_result format {doc.get('format')!r}; this reader knows {RESULT_FORMAT}")
    s = doc["summary"]
    trajectory = None
    if doc["trajectory"] is not None:
        t = doc["trajectory"]
        trajectory = Trajectory(
            times=np.asarray(t["times"], float), q=np.asarray(t["q"], float), v=np.asarray(t["v"], float),
            a=np.asarray(t["a"], float), forces=np.asarray(t["forces"], float), tau=np.asarray(t["tau"], float),
            contact=np.asarray(t["contact"], bool), surface=np.asarray(t["surface"], int),
            joint_names=t["joint_names"], end_effectors=t["end_effectors"], surface_names=t["surface_names"],
            schedule=tuple(Phase(tuple(p["contacts"]), p["duration"], p["surfaces"], p["fixed"])
                           for p in t["schedule"]))
    fields = {f.name for f in dataclasses.fields(CandidateRecord)}
    return PlanResult(
        plan_id=s["plan_id"], code=ErrorCode[s["code"]], message=s["message"], feasible=s["feasible"],
        violations=s["violations"], trajectory=trajectory, schedule=s["contact_sequence"],
        planning_time=s["wall_time_s"], cem_iterations=s["cem_iterations"], evaluations=s["evaluations"],
        best_violations_per_iteration=s["best_violations_per_iteration"],
        candidates=[CandidateRecord(**{k: v for k, v in c.items() if k in fields}) for c in s["candidates"]],
        physics=PhysicsCheck(**doc["physics"]) if doc["physics"] else None, seed=s["seed"], scenario=s["scenario"],
        polish=s["polish"])


# ---------------------------------------------------------------------------------------------
# recorder
# ---------------------------------------------------------------------------------------------
def recording_name(plan_id: str, when: datetime | None = None) -> str:
    when = when or datetime.now(timezone.utc)
    return f"{when.strftime('%Y%m%dT%H%M%S.%fZ')}_{plan_id}.mcap"


class PlanRecorder:
    """Streams one plan into ``<directory>/<UTC time>_<plan_id>.mcap.partial``; ``close()`` renames it.

    ``robot`` (a RobotModel) enables /robot_description, /joint_states, /tf and force arrows;
    ``environment`` the surface markers. Both are optional so that any result can be recorded.
    """

    def __init__(self, directory: str | os.PathLike, plan_id: str, robot: Any = None,
                 environment: Environment | None = None) -> None:
        self.directory = Path(directory).expanduser()
        self.directory.mkdir(parents=True, exist_ok=True)
        self.plan_id = plan_id
        self.path = self.directory / recording_name(plan_id)
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self._robot = robot
        self._environment = environment
        self._file = open(self.partial_path, "wb")
        self._writer = Writer(self._file)
        self._schemas: dict[str, Any] = {}
        self._closed = False
        now = time.time_ns()
        if robot is not None:
            self._write("robot_description", {"data": urdf_with_file_uris(Path(robot.urdf_path))}, now)
        if environment is not None:
            self._write("markers", surface_markers(environment, now), now)

    def _write(self, key: str, message: dict, log_time_ns: int | None = None) -> None:
        topic, type_name = TOPICS[key]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_msgdef(type_name, message_definition(type_name))
        stamp = time.time_ns() if log_time_ns is None else log_time_ns
        self._writer.write_message(topic, self._schemas[type_name], message, log_time=stamp, publish_time=stamp)

    def request(self, message: dict) -> None:
        """The PlanMotion request as a plain dict (``conversions.msg_to_dict`` or ``request_dict``)."""
        self._write("request", message)

    def progress(self, progress: Progress | dict) -> None:
        self._write("progress", progress if isinstance(progress, dict) else progress_dict(progress))

    def result(self, result: PlanResult | None, code: ErrorCode, message: str, extra: dict | None = None) -> None:
        """Final trajectories, contact sequence, motion samples, response and the JSON result."""
        now = time.time_ns()
        if result is not None and result.trajectory is not None:
            traj = result.trajectory
            self._write("joint_trajectory", joint_trajectory_dict(traj, now), now)
            self._write("base_trajectory", base_trajectory_dict(traj, now), now)
            self._write("contact_sequence", contact_sequence_dict(self.plan_id, result.schedule, now), now)
            if self._robot is not None:
                self._motion_samples(traj, now)
        self._write("response", response_dict(result, code, message, self.plan_id, str(self.path), now), now)
        if result is not None:
            self._write("plan_result", {"data": result_to_json(result, extra)}, now)

    def _motion_samples(self, traj: Trajectory, start_ns: int) -> None:
        robot = self._robot
        base_frame = _root_link(robot)
        for k, t in enumerate(traj.times):
            stamp = start_ns + int(round(float(t) * 1e9))
            self._write("joint_states", {"header": _header(stamp, ""), "name": list(traj.joint_names),
                                         "position": [float(x) for x in traj.q[k, 7:]],
                                         "velocity": [float(x) for x in traj.v[k, 6:]],
                                         "effort": _interval_row(traj.tau, k, slice(6, None))}, stamp)
            self._write("tf", {"transforms": [{"header": _header(stamp), "child_frame_id": base_frame,
                                               "transform": {"translation": _xyz(traj.q[k, 0:3]),
                                                             "rotation": _quat(traj.q[k, 3:7])}}]}, stamp)
            dt = float(traj.times[k + 1] - t) if k + 1 < len(traj.times) else 0.0
            positions = np.array([p.translation for p in robot.frame_placements(traj.q[k])])
            self._write("markers", force_markers(traj, k, positions, stamp, dt), stamp)

    def close(self) -> Path:
        """Finish the file and rename ``.partial`` to ``.mcap`` atomically; returns the final path."""
        if not self._closed:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self.partial_path, self.path)
            self._closed = True
        return self.path


def _root_link(robot: Any) -> str:
    """Name of the link carried by the free-flyer (joint 1), e.g. ``base_link``."""
    model = robot.model
    for frame in model.frames:
        if frame.parentJoint == 1 and frame.name != model.names[1]:
            return frame.name
    return "base_link"


def write_plan(result: PlanResult, request: PlanRequest, directory: str | os.PathLike,
               progress: Iterable[Progress] = ()) -> Path:
    """Record a finished plan (CLI ``tocsd plan``) with the same topics as the node; returns the .mcap path.

    ``progress``: the reports collected from ``Planner.plan(on_progress=...)``, if any."""
    from ..core.robot import load_robot

    recorder = PlanRecorder(directory, result.plan_id, load_robot(request.scenario.robot), request.environment)
    recorder.request(request_dict(request))
    for report in progress:
        recorder.progress(report)
    recorder.result(result, result.code, result.message, {"environment": environment_json(request.environment)})
    return recorder.close()


def environment_json(environment: Environment) -> dict:
    return {"preset": environment.preset, "surfaces": [surface_to_dict(s) for s in environment.surfaces]}


def load_plan(path: str | os.PathLike) -> PlanResult:
    """The PlanResult recorded in a .mcap (from its /tocsd/plan_result topic)."""
    topic = TOPICS["plan_result"][0]
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(topics=[topic]):
            return result_from_json(decoded.data)
    raise ValueError(f"{path}: no {topic} message (the plan produced no result, or the file is not a tocsd plan)")
