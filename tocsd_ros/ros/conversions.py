"""tocsd_msgs <-> core conversions and request validation (no planning logic here).

Request semantics (also in the README):

* ``robot`` "" = the node's ``default_robot``; an unknown name -> UNKNOWN_ROBOT.
* ``environment.preset`` names both the surface preset and the scenario of the same name in
  ``config/scenarios`` (fixed phases, search settings), ``<robot>_<preset>`` when the robot has its
  own; "" = custom surfaces only, with the (robot's) ``custom`` scenario. ``environment.surfaces`` are
  added to the preset's. Unknown preset -> UNKNOWN_ENVIRONMENT.
* ``goal``: always used, except when entirely default (zero displacement and
  ``constrain_full_posture`` false): then the scenario's goal is used.
* ``options``: a zero (or false) field = the node's default option (parameter), whose zero means the
  scenario's value. When ``elites`` is defaulted it is capped at the population size; an explicit
  ``elites`` above it is INVALID_REQUEST. ``objective`` "" = the scenario's; ``phase_duration`` 0 = the
  scenario's initial duration guess; ``weight_bearing_phases`` "" = the scenario's; ``segment_length``
  0 = the scenario's, < 0 = one search (``core/composition.py``). The custom scenario derives the free
  phase count and that guess from the task when they are left 0 (``core/sizing.py``), for one segment.
"""
from __future__ import annotations

import array
import dataclasses
import importlib
import math
import re
from typing import Any, Mapping

import numpy as np

from ..core.environment import Environment, known_presets, make_environment, make_surface
from ..core.errors import ErrorCode, PlanningError
from ..core.objectives import validate_objective
from ..core.params import (MAX_GOAL_DISTANCE, Scenario, SearchSettings, TaskGoal, known_scenarios, load_scenario,
                           scenario_for, validate_goal, validate_weight_bearing_phases)
from ..core.planner import PlanRequest, PlanResult, Progress
from ..core.result import Trajectory
from ..core.robot import default_robot, load_robot, robot_description
from ..core.sizing import sized_for_task
from . import messages

MAX_WORKERS = 256
# PlannerOptions field -> (scenario section, key); `workers`/`seed`/`time_limit` are handled apart.
OPTION_FIELDS = {"population_size": ("search", "population_size"), "elites": ("search", "elites"),
                 "max_iterations": ("search", "max_iterations"), "free_phases": ("search", "free_phases"),
                 "max_solver_iterations": ("trajopt", "max_solver_iterations")}


# ---------------------------------------------------------------------------------------------
# generic message <-> dict
# ---------------------------------------------------------------------------------------------
def msg_to_dict(msg: Any) -> Any:
    """A ROS message as plain Python values (dicts, lists, bool/int/float/str), recursively."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: msg_to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (np.ndarray, array.array)):
        return msg.tolist()
    if isinstance(msg, np.generic):
        return msg.item()
    if isinstance(msg, (list, tuple)):
        return [msg_to_dict(x) for x in msg]
    return msg


def _message_class(type_name: str) -> type | None:
    """The Python class of a field type like ``sequence<trajectory_msgs/JointTrajectoryPoint, 4>``."""
    base = re.sub(r"^sequence<(.*?)(,\s*\d+)?>$", r"\1", type_name)
    base = re.sub(r"\[\d*\]$", "", base)
    if "/" not in base:
        return None
    pkg, name = base.split("/")[0], base.split("/")[-1]
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def dict_to_msg(cls: type, values: Mapping[str, Any]) -> Any:
    """Fill an instance of ``cls`` from a (possibly partial) dict; unknown keys are an error."""
    msg = cls()
    types = cls.get_fields_and_field_types()
    for name, value in values.items():
        if name not in types:
            raise KeyError(f"{cls.__name__} has no field {name!r}; fields: {list(types)}")
        nested = _message_class(types[name])
        if nested is None:
            setattr(msg, name, value)
        elif isinstance(value, Mapping):
            setattr(msg, name, dict_to_msg(nested, value))
        else:
            setattr(msg, name, [dict_to_msg(nested, v) for v in value])
    return msg


# ---------------------------------------------------------------------------------------------
# core -> messages
# ---------------------------------------------------------------------------------------------
def joint_trajectory_msg(traj: Trajectory, stamp_ns: int = 0) -> Any:
    from trajectory_msgs.msg import JointTrajectory

    return dict_to_msg(JointTrajectory, messages.joint_trajectory_dict(traj, stamp_ns))


def base_trajectory_msg(traj: Trajectory, stamp_ns: int = 0) -> Any:
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    return dict_to_msg(MultiDOFJointTrajectory, messages.base_trajectory_dict(traj, stamp_ns))


def contact_phases_msg(schedule: list[dict]) -> list:
    from tocsd_msgs.msg import ContactPhase

    return [dict_to_msg(ContactPhase, d) for d in messages.contact_phase_dicts(schedule)]


def contact_sequence_msg(plan_id: str, schedule: list[dict], stamp_ns: int = 0) -> Any:
    from tocsd_msgs.msg import ContactSequence

    return dict_to_msg(ContactSequence, messages.contact_sequence_dict(plan_id, schedule, stamp_ns))


def progress_msg(progress: Progress) -> Any:
    from tocsd_msgs.msg import PlanProgress

    return dict_to_msg(PlanProgress, messages.progress_dict(progress))


def fill_response(response: Any, result: PlanResult | None, code: ErrorCode, message: str, plan_id: str = "",
                  recording_path: str = "", stamp_ns: int = 0) -> Any:
    """Set the PlanMotion response (or action result) fields in place; returns it."""
    filled = dict_to_msg(type(response), messages.response_dict(result, code, message, plan_id, recording_path,
                                                                 stamp_ns))
    for name in type(response).get_fields_and_field_types():
        setattr(response, name, getattr(filled, name))
    return response


# ---------------------------------------------------------------------------------------------
# request -> core (validation before any work)
# ---------------------------------------------------------------------------------------------
def _invalid(message: str) -> PlanningError:
    return PlanningError(ErrorCode.INVALID_REQUEST, message)


def _check_finite(values: Any, path: str) -> None:
    """Every float anywhere in the request must be finite; the message names the field."""
    if isinstance(values, dict):
        for key, value in values.items():
            _check_finite(value, f"{path}.{key}" if path else key)
    elif isinstance(values, list):
        for i, value in enumerate(values):
            _check_finite(value, f"{path}[{i}]")
    elif isinstance(values, float) and not math.isfinite(values):
        raise _invalid(f"{path} = {values}; every number must be finite (no NaN or infinity)")


def _vec(v: Mapping[str, float]) -> tuple[float, float, float]:
    return (float(v["x"]), float(v["y"]), float(v["z"]))


def _goal(goal: Mapping[str, Any], default: TaskGoal) -> TaskGoal:
    displacement = _vec(goal["base_displacement"])
    if displacement == (0.0, 0.0, 0.0) and not goal["constrain_full_posture"]:
        return default  # an entirely default goal means "the scenario's goal"
    result = TaskGoal(displacement, bool(goal["constrain_full_posture"]))
    validate_goal(result, MAX_GOAL_DISTANCE)
    return result


def _overrides(options: Mapping[str, Any], defaults: Mapping[str, Any], base: SearchSettings) -> dict:
    """Scenario overrides: request option, else the node default, else (0) the scenario's value."""
    overrides: dict[str, dict] = {"search": {}, "trajopt": {}}
    explicit_elites = bool(options["elites"])
    for name, (section, key) in OPTION_FIELDS.items():
        value = options[name] or defaults.get(name, 0)
        if value:
            overrides[section][key] = int(value)
    time_limit = float(options["time_limit"])
    if time_limit < 0:
        raise _invalid(f"options.time_limit = {time_limit}; it must be >= 0 s (0 = the default)")
    time_limit = time_limit or float(defaults.get("time_limit", 0.0))
    if time_limit:
        overrides["search"]["time_limit"] = time_limit
    if options["workers"] > MAX_WORKERS:
        raise _invalid(f"options.workers = {options['workers']}; allowed 0 (= the node's pool)..{MAX_WORKERS}")
    if options["use_seed"]:
        overrides["search"]["seed"] = int(options["seed"])
    if options["objective"]:
        validate_objective(options["objective"], "options.objective")
        overrides["search"]["objective"] = options["objective"]
    if options["weight_bearing_phases"]:
        validate_weight_bearing_phases(options["weight_bearing_phases"], "options.weight_bearing_phases",
                                       " or '' (the scenario's)")
        overrides["search"]["weight_bearing_phases"] = options["weight_bearing_phases"]
    phase_duration = float(options["phase_duration"])
    if phase_duration < 0:
        raise _invalid(f"options.phase_duration = {phase_duration}; it must be >= 0 s (0 = the scenario's)")
    if phase_duration:
        lo, hi = (math.exp(b) for b in base.log_duration_bounds)
        if not lo <= phase_duration <= hi:
            raise _invalid(f"options.phase_duration = {phase_duration} s; allowed {lo:.3g}..{hi:.3g} s (the "
                           "scenario's phase duration bounds) or 0 (the scenario's guess)")
        overrides["search"]["initial_log_duration"] = math.log(phase_duration)
    segment_length = float(options["segment_length"])
    if segment_length > MAX_GOAL_DISTANCE:
        raise _invalid(f"options.segment_length = {segment_length} m; allowed up to {MAX_GOAL_DISTANCE} m, "
                       "0 (the scenario's) or < 0 (one search)")
    if segment_length:
        overrides["search"]["segment_length"] = max(segment_length, 0.0)  # the scenario's 0: one search
    if not explicit_elites:
        population = overrides["search"].get("population_size") or base.population_size
        elites = overrides["search"].get("elites") or base.elites
        overrides["search"]["elites"] = min(elites, population)
    return overrides


def _check_phases_fit(scenario: Scenario, ee_names: list[str]) -> None:
    """A preset's scenario written for other end-effector names cannot frame this robot's search."""
    named = {e for p in scenario.leading_phases + scenario.trailing_phases for e in p.get("end_effectors", ())}
    foreign = sorted(named - set(ee_names))
    if foreign:
        own = [n for n in known_scenarios() if n.startswith(f"{scenario.robot}_")]
        raise _invalid(f"scenario {scenario.name!r} has fixed phases for end-effectors {foreign}, which robot "
                       f"{scenario.robot!r} does not have (its end-effectors: {ee_names}); scenarios of "
                       f"{scenario.robot!r}: {own}")


def plan_request_from_msg(request: Any, robot_if_unnamed: str | None = None,
                          default_options: Mapping[str, Any] | None = None) -> PlanRequest:
    """Validate a PlanMotion request (service request or action goal) and build the core request.

    Raises PlanningError (UNKNOWN_ROBOT, UNKNOWN_ENVIRONMENT or INVALID_REQUEST) before any work."""
    fields = msg_to_dict(request)
    robot_name = fields["robot"] or robot_if_unnamed or default_robot()
    robot_description(robot_name)  # UNKNOWN_ROBOT, naming the known ones
    preset = fields["environment"]["preset"]
    if preset and preset not in known_presets():
        raise PlanningError(ErrorCode.UNKNOWN_ENVIRONMENT, f"unknown environment preset {preset!r}; known presets: "
                            f"{known_presets()} (or '' for custom surfaces only)")
    _check_finite(fields, "")
    options = fields["options"]
    if options["elites"] and options["population_size"] and options["elites"] > options["population_size"]:
        raise _invalid(f"options.elites = {options['elites']} exceeds options.population_size = "
                       f"{options['population_size']}; allowed 1..population_size")
    scenario_name = scenario_for(preset, robot_name)
    base = load_scenario(scenario_name).search
    scenario = load_scenario(scenario_name, _overrides(options, default_options or {}, base))
    scenario = dataclasses.replace(scenario, robot=robot_name)
    robot = load_robot(robot_name)
    _check_phases_fit(scenario, robot.ee_names)
    surfaces = [make_surface(s["name"], _vec(s["origin"]), _vec(s["normal"]), _vec(s["axis_u"]), s["half_length_u"],
                             s["half_length_v"], s["friction"], s["allowed_end_effectors"], robot.ee_names,
                             thickness=s.get("thickness", 0.0), kind=s.get("kind", ""))
                for s in fields["environment"]["surfaces"]]
    environment: Environment = make_environment(preset, surfaces, robot.ee_names, robot.surface_kinds)
    goal = _goal(fields["goal"], scenario.goal)
    return PlanRequest(sized_for_task(scenario, goal, robot), environment, goal)
