"""The one serialisation of the project's own data: phases, surfaces, environments, trajectories, physics
checks and plan results to and from plain dicts / JSON. No rclpy, no ROS message layouts (``tocsd_ros.ros``).

Dataclasses are written field by field (``dataclasses.fields``), so a field the core adds later is carried
through without touching this module, and a file written before a field existed still loads (the field
takes its default). Arrays become nested lists; numpy scalars plain numbers.
"""
from __future__ import annotations

import dataclasses
import enum
import json
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..core.environment import Environment, Surface, surface_from_dict, surface_to_dict  # noqa: F401 (re-exported)
from ..core.errors import ErrorCode
from ..core.planner import CandidateRecord, PlanResult
from ..core.result import PhysicsCheck, Trajectory
from ..core.schedule import Phase, phase_from_dict as _core_phase_from_dict

RESULT_FORMAT = 1  # version of the plan-result document (``result_to_json``); later fields are additive
TRAJECTORY_ARRAYS = ("times", "q", "v", "a", "forces", "tau", "contact", "surface")
_ARRAY_DTYPES = {"contact": bool, "surface": int}


# ---------------------------------------------------------------------------------------------
# JSON
# ---------------------------------------------------------------------------------------------
def json_default(value: Any) -> Any:
    """``json.dumps(..., default=json_default)`` for numpy values, tuples, paths, enums and dataclasses."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, set, frozenset)):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, enum.Enum):
        return value.name
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return dict(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def dumps(doc: Any, **kwargs: Any) -> str:
    return json.dumps(doc, default=json_default, **kwargs)


def _dataclass_from_dict(cls: type, values: Mapping[str, Any] | None) -> Any:
    """``cls(**values)`` keeping only the fields ``cls`` has (files from other versions load)."""
    if values is None:
        return None
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in names})


# ---------------------------------------------------------------------------------------------
# phases, surfaces, environments
# ---------------------------------------------------------------------------------------------
def phase_to_dict(phase: Phase) -> dict:
    """The file shape of a phase: end-effectors, duration, pinned surfaces, fixed flag, and the
    coarsest step of a fixed phase that has one."""
    return {**phase.as_dict(), "duration": float(phase.duration), "surfaces": dict(phase.surfaces),
            "fixed": bool(phase.fixed)}


def phase_from_dict(spec: Mapping[str, Any], ee_names: Iterable[str] | None = None) -> Phase:
    """Inverse of ``phase_to_dict``; also reads the older recording shape (``contacts`` instead of
    ``end_effectors``). With ``ee_names`` the phase is validated and put in robot order."""
    contacts = spec.get("end_effectors", spec.get("contacts", ()))
    fixed = bool(spec.get("fixed", False))
    max_step = spec.get("max_step")
    if ee_names is not None:
        return _core_phase_from_dict({"end_effectors": list(contacts), "duration": spec.get("duration"),
                                      "surfaces": spec.get("surfaces") or {}, "max_step": max_step},
                                     list(ee_names), fixed=fixed)
    return Phase(tuple(contacts), float(spec["duration"]), dict(spec.get("surfaces") or {}), fixed,
                 None if max_step is None else float(max_step))


def schedule_to_dicts(schedule: Iterable[Phase]) -> list[dict]:
    return [phase_to_dict(p) for p in schedule]


def schedule_from_dicts(specs: Iterable[Mapping[str, Any]], ee_names: Iterable[str] | None = None) -> tuple:
    names = list(ee_names) if ee_names is not None else None
    return tuple(phase_from_dict(p, names) for p in specs)


def environment_to_dict(environment: Environment) -> dict:
    return {"preset": environment.preset, "surfaces": [surface_to_dict(s) for s in environment.surfaces]}


def environment_from_dict(spec: Mapping[str, Any]) -> Environment:
    return Environment(spec.get("preset", ""), tuple(surface_from_dict(s) for s in spec.get("surfaces", ())))



# ---------------------------------------------------------------------------------------------
# trajectories, physics checks, plan results
# ---------------------------------------------------------------------------------------------
def trajectory_to_dict(traj: Trajectory) -> dict:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(traj):
        value = getattr(traj, f.name)
        if f.name == "schedule":
            out[f.name] = schedule_to_dicts(value)
        elif isinstance(value, np.ndarray):
            out[f.name] = value.tolist()
        elif isinstance(value, (list, tuple)):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def trajectory_from_dict(spec: Mapping[str, Any]) -> Trajectory:
    names = {f.name for f in dataclasses.fields(Trajectory)}
    values: dict[str, Any] = {}
    for key, value in spec.items():
        if key not in names:
            continue
        if key in TRAJECTORY_ARRAYS:
            values[key] = np.asarray(value, dtype=_ARRAY_DTYPES.get(key, float))
        elif key == "schedule":
            values[key] = schedule_from_dicts(value)
        else:
            values[key] = value
    return Trajectory(**values)


def physics_to_dict(check: PhysicsCheck | None) -> dict | None:
    return None if check is None else {f.name: getattr(check, f.name) for f in dataclasses.fields(check)}


def physics_from_dict(spec: Mapping[str, Any] | None) -> PhysicsCheck | None:
    return _dataclass_from_dict(PhysicsCheck, spec)





def plan_result_to_dict(result: PlanResult, extra: Mapping[str, Any] | None = None) -> dict:
    """Everything needed to rebuild the result (``plan_result_from_dict``), plus ``extra`` keys."""
    summary = result.summary()
    summary["candidates"] = [{f.name: getattr(c, f.name) for f in dataclasses.fields(c)} for c in result.candidates]
    return {"format": RESULT_FORMAT, "summary": summary,
            "trajectory": trajectory_to_dict(result.trajectory) if result.trajectory is not None else None,
            "physics": physics_to_dict(result.physics), **dict(extra or {})}


def plan_result_from_dict(doc: Mapping[str, Any]) -> PlanResult:
    if doc.get("format") != RESULT_FORMAT:
        raise ValueError(f"unsupported plan_result format {doc.get('format')!r}; this reader knows {RESULT_FORMAT}")
    s = doc["summary"]
    return PlanResult(
        plan_id=s["plan_id"], code=ErrorCode[s["code"]], message=s["message"], feasible=s["feasible"],
        violations=s["violations"],
        trajectory=trajectory_from_dict(doc["trajectory"]) if doc.get("trajectory") is not None else None,
        schedule=s["contact_sequence"], planning_time=s["wall_time_s"], cem_iterations=s["cem_iterations"],
        evaluations=s["evaluations"], best_violations_per_iteration=s["best_violations_per_iteration"],
        candidates=[_dataclass_from_dict(CandidateRecord, c) for c in s["candidates"]],
        physics=physics_from_dict(doc.get("physics")), seed=s["seed"], scenario=s["scenario"],
        polish=s.get("polish"), final_continuation=s.get("final_continuation"),
        objective=s.get("objective", "feasibility"), objective_value=s.get("objective_value"),
        objective_history=[tuple(h) for h in s.get("objective_history", [])],
        compile_time_s=s.get("compile_time_s", 0.0), segment_count=s.get("segment_count", 1),
        segments=s.get("segments", []))


def result_to_json(result: PlanResult, extra: Mapping[str, Any] | None = None) -> str:
    return dumps(plan_result_to_dict(result, extra))


def result_from_json(text: str) -> PlanResult:
    return plan_result_from_dict(json.loads(text))


def environment_from_result_json(text: str) -> Environment | None:
    """The environment recorded next to a result (key ``environment``), None in files without one."""
    spec = json.loads(text).get("environment")
    return environment_from_dict(spec) if spec else None
