"""Parameters as dataclasses, loaded from ``config/scenarios/<name>.yaml`` and overridable per request.

A scenario bundles an environment preset, a task goal, the fixed phases that frame the searched
ones, the CEM-MD hyperparameters (paper Table I as corrected in the method notes) and the TO settings.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import yaml

from .errors import ErrorCode, PlanningError
from .objectives import validate_objective
from .robot import config_dir, default_robot

PARAMETERIZATIONS = ("tangent", "quaternion")
VARIANCE_UPDATES = ("paper", "elite_std")
WEIGHT_BEARING_PHASES = ("contacts", "all", "off")  # SearchSettings.weight_bearing_phases
MAX_POPULATION = 512
MAX_FREE_PHASES = 40
MAX_SOLVER_ITERATIONS = 10_000
MAX_GOAL_DISTANCE = 20.0  # m: the longest base displacement a goal may ask for


@dataclass(frozen=True)
class StartState:
    """A start other than the reference posture: the last node of a plan the new one continues (a composed
    plan's seam, ``core/composition.py``). ``q`` (nq, Pinocchio order, base quaternion xyzw) at rest, with
    that node's acceleration ``a`` (nv) and contact-point forces ``forces`` (P x 3 flattened, N, world
    frame): the new plan's first node takes all of them, so the controls stay continuous across the seam."""
    q: tuple[float, ...]
    a: tuple[float, ...]
    forces: tuple[float, ...]


@dataclass(frozen=True)
class TaskGoal:
    """Base displacement in the world frame from the start pose; full posture = final joints equal to the
    reference posture's and final orientation equal to the initial one (else only the base position is
    prescribed). Zero final velocity always. ``start`` None: the reference posture placed on the first
    phase's surfaces. ``hand_off``: another plan starts where this one ends (a segment before the last,
    ``core/composition.py``): it ends at rest, its last acceleration zero too, in its initial orientation."""
    base_displacement: tuple[float, float, float] = (0.0, 0.0, 0.0)
    constrain_full_posture: bool = False
    start: StartState | None = None
    hand_off: bool = False


@dataclass(frozen=True)
class SearchSettings:
    population_size: int = 8
    elites: int = 4
    max_iterations: int = 5
    free_phases: int | None = 10  # None: derived from the task (core/sizing.py)
    # Height a limb's swing gains, in leg lengths, when free_phases is derived from a height change
    # (core/sizing.py): stepping up on the feet (stairs) 0.15; climbing with every limb (chimney) more.
    rise_per_swing: float = 0.15
    # Longest base displacement (m) one search plans: a longer task is planned as equal segments, each from
    # the last one's end state (core/composition.py), and its free phases are sized for one segment;
    # 0 = always one search.
    segment_length: float = 0.0
    initial_log_duration: float | None = -0.625  # None: derived from the robot (core/sizing.py)
    log_duration_bounds: tuple[float, float] = (-1.6, -0.35)
    initial_sigma: float = 1.0
    min_prob: float = 0.05
    sigma_min: float = 1e-3
    variance_update: str = "paper"
    # Contact codes a free phase may take (bit i = end-effector i); () = every code but "all in contact"
    # for the robot's end-effector count (see schedule.contact_codes).
    allowed_codes: tuple[int, ...] = ()
    # Which free phases are drawn again from their distribution when their stance cannot carry the robot's
    # weight (core/stances.py): "contacts" those with contacts that cannot (one limb, or limbs on one wall
    # only, of a chimney; on upward surfaces every stance can, so nothing changes there), "all" flight
    # phases too (climbing, where a flight is a fall), "off" none.
    weight_bearing_phases: str = "contacts"
    violation_penalty: float = -10.0
    # A failed solve (crash, timeout, exception) scores the worst fitness seen minus this.
    failure_penalty: float = 10.0
    seed: int | None = None
    time_limit: float = 0.0  # seconds; 0 = none
    workers: int = 0  # 0 = one per CPU core
    executor: str = "process"  # "process", "serial" or "dask"
    scheduler_address: str = ""  # dask scheduler; "" = a LocalCluster on 127.0.0.1
    candidate_timeout_s: float = 300.0  # hard limit: the worker is killed and replaced
    # Re-solve the kept plan to convergence. None: only where that can improve the objective
    # (min_effort; under feasibility and min_time the kept plan's rank depends on its schedule alone, and
    # the polish cost 51-60 s of every feasible handrail plan); true / false: always / never.
    polish: bool | None = None
    objective: str = "feasibility"  # see core/objectives.py
    effort_reference: float = 1e5  # N^2 m^2 s: scale of the min_effort fitness (core/objectives.py)


@dataclass(frozen=True)
class TrajOptSettings:
    parameterization: str = "tangent"
    max_solver_iterations: int = 50
    polish_iterations: int = 200
    # A candidate feasible at the nodes but not between them (a near-solution: the paper's verdict would
    # be feasible) is optimised on for this many iterations beyond what is left of its budget, so the
    # search does not lose it for want of the last few (trajopt.solve_schedule); 0 = only what is left.
    continuation_iterations: int = 50
    # ... and so is a candidate that ends its budget with at most this many violated rows: it is optimised
    # on, stopping at its first feasible iterate. The counts at the budget are bimodal: of 278 candidates
    # of the 2026-12 handrail and chimney rounds, 0 (3), 1, 1, 66, then 1 123 and more.
    near_miss_violations: int = 100
    # A search that ends without a feasible plan optimises its best candidate on from its last iterate
    # when that candidate is a near miss, for up to this many iterations, stopping at its first feasible
    # iterate (planner: the final continuation); 0 = never. Measured: the handrails set's seed 1 (the
    # `make plan` seed) ended its 40 candidates 2 rows short after 100 iterations, feasible 113 later.
    final_continuation_iterations: int = 150
    # The polish only improves a feasible plan; bound what it may cost. 60 s: 20 s was about 25 iterations
    # on one machine and 10 on a 2.3x slower one, where a flat-ground polish then ended infeasible.
    polish_time_limit_s: float = 60.0
    # A candidate whose iterations stall in inertia corrections (seen: 8 s per iteration) is judged on
    # its least-violated iterate after candidate_stall_factor x its budget at the median iteration time
    # of the worker's earlier candidates (trajopt.stall_time_limit), and after this long at most,
    # so one bad sequence cannot hold a plan for minutes. Not a fixed 60 s: that was one machine's
    # 50 iterations, and cut every candidate at 22-47 iterations on a 2.3x slower one.
    candidate_time_limit_s: float = 180.0
    candidate_stall_factor: float = 2.0
    # A candidate's first solve makes no progress when at iterate progress_check_iteration its largest
    # violation is still above 1 (scaled rows) and above progress_ratio x what it was progress_window
    # iterates earlier; it is judged there (trajopt.ProgressCheck; 0 = never). Measured on 48 recorded
    # handrail candidates (2026-12-19, iterates 20 to 30): the 10 that came within 19 rows of feasible and
    # were still in their first solve fell to 0.01-0.43 x (the 5 feasible within 50 iterations: 0.12-0.27 x),
    # 25 of the 37 that stayed 669 rows or more away stayed above 0.5 x and 2.0 (20 iterations saved each).
    progress_check_iteration: int = 30
    progress_window: int = 10
    progress_ratio: float = 0.5
    nodes_per_free_phase: int = 6
    fixed_phase_dt: float = 0.1  # nominal step of the scenario's fixed phases
    violation_tolerance: float = 1e-5
    # Regularisation (dimensionless; forces in body weights, see transcription): small, keeps the
    # NLP well posed where the constraints leave freedom, never needed for feasibility.
    weight_acceleration: float = 1e-3
    weight_force: float = 1e-2
    weight_posture: float = 1e-2
    weight_base_velocity: float = 1e-3
    # Penalises |a_{k+1} - a_k|^2 / h: smooth controls keep the dynamics residual small between nodes.
    weight_control_rate: float = 1e-4
    # Penalises the speed of stance contact points at the nodes (m/s, squared): no sliding in between.
    weight_stance_velocity: float = 1.0
    # Floating-base force norm and each moment component, / (m g), allowed at interval midpoints. A band,
    # not zero: an exact midpoint row is the average of its two node rows up to O(h^2), and that
    # near-dependent Jacobian kept Ipopt at 1e5 regularisation (a feasible handrail gait stayed 1 682
    # violations away after 150 iterations). The force residual peaks near the midpoint, a few per cent
    # above its value there, so 0.09 keeps it under limit_base_force_mg; a candidate whose residual
    # still peaks above that limit is optimised on with a tighter band (trajopt.tightened_band).
    midpoint_wrench_band: float = 0.09
    # A candidate counts as feasible only if its motion also holds between the nodes (integrated at 1 ms,
    # core/continuous.py): stance slip, penetration and node defect (m), base force residual (m g), joint
    # positions past their range (rad; the position_between rows keep them within it up to the row tolerance).
    limit_stance_slip_m: float = 0.01
    limit_penetration_m: float = 0.01
    limit_node_defect_m: float = 0.01
    limit_base_force_mg: float = 0.1
    limit_joint_position_excess_rad: float = 1e-3
    linear_solver: str = "mumps"
    mu_strategy: str = "adaptive"  # Ipopt barrier update: "adaptive" or "monotone"
    mu_init: float = 0.1
    # Largest multiple of the identity Ipopt adds to the Hessian to correct the KKT matrix's inertia; an
    # iterate that needs more goes to the restoration phase (Ipopt's default 1e20 never does). Measured on the
    # chimney's 3 m climb: a second-segment candidate's corrections rose to 10^9.9, each a MUMPS factorisation
    # with many delayed pivots, and its worker grew from 411 to 911 MB (Ipopt doubled MUMPS's workspace) and
    # spent 200 s on 66 iterations, ending 1 288 rows short; capped at 1e8, the same candidate stays at 424
    # MB and ends as short after 58 iterations in 37 s, and recorded candidates that never need as much
    # solve exactly as before (docs/results/README.md, "Worker memory").
    max_hessian_perturbation: float = 1e8
    compile_derivatives: bool = True  # gcc -O1 once per machine (cached); interpreted otherwise
    # Rows a candidate leaves without a finite bound (contact rows of limbs not in contact, clearance
    # pairs that cannot meet) are not given to Ipopt (trajopt.CandidateSolver); false: all rows, unbounded.
    drop_unused_rows: bool = True


@dataclass(frozen=True)
class Scenario:
    name: str
    robot: str
    environment: str
    goal: TaskGoal
    leading_phases: tuple[dict, ...]
    trailing_phases: tuple[dict, ...]
    search: SearchSettings
    trajopt: TrajOptSettings


def known_scenarios() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def scenario_for(preset: str, robot: str) -> str:
    """The scenario of an environment preset ("" = custom surfaces) for a robot: ``<robot>_<preset>`` when
    the robot has its own for that preset (its fixed phases name its end-effectors), else the preset's."""
    base = preset or "custom"
    own = config_dir() / "scenarios" / f"{robot}_{base}.yaml"
    if own.is_file() and (yaml.safe_load(own.read_text()).get("environment") or "") == preset:
        return own.stem
    return base


def _replace_checked(obj: Any, updates: Mapping[str, Any], where: str) -> Any:
    """``dataclasses.replace`` that names unknown keys and coerces tuples from YAML lists."""
    names = {f.name: f for f in dataclasses.fields(obj)}
    unknown = sorted(set(updates) - set(names))
    if unknown:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where}: unknown keys {unknown}; allowed: {sorted(names)}")
    coerced = {k: tuple(v) if isinstance(v, list) else v for k, v in updates.items()}
    return dataclasses.replace(obj, **coerced)


def _finite(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"{what} must be a finite number, got {value!r}")
    return float(value)


def validate_weight_bearing_phases(mode: object, where: str = "weight_bearing_phases", also: str = "") -> None:
    """INVALID_REQUEST unless ``mode`` is one of WEIGHT_BEARING_PHASES; ``also`` names what else ``where``
    accepts (a request's "" = the scenario's)."""
    if mode not in WEIGHT_BEARING_PHASES:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where} = {mode!r}; allowed {list(WEIGHT_BEARING_PHASES)}{also}")


def validate_search(s: SearchSettings) -> None:
    def bad(msg: str) -> PlanningError:
        return PlanningError(ErrorCode.INVALID_REQUEST, msg)

    if not 1 <= s.population_size <= MAX_POPULATION:
        raise bad(f"population_size = {s.population_size}; allowed 1..{MAX_POPULATION}")
    if not 1 <= s.elites <= s.population_size:
        raise bad(f"elites = {s.elites}; allowed 1..population_size ({s.population_size})")
    if not 1 <= s.max_iterations <= 1000:
        raise bad(f"max_iterations = {s.max_iterations}; allowed 1..1000")
    if s.free_phases is not None and not 0 <= s.free_phases <= MAX_FREE_PHASES:
        raise bad(f"free_phases = {s.free_phases}; allowed 0..{MAX_FREE_PHASES} (or null: derived from the task)")
    if not 0 < _finite(s.rise_per_swing, "rise_per_swing") <= 2:
        raise bad(f"rise_per_swing = {s.rise_per_swing}; allowed (0, 2] leg lengths")
    if not 0 <= _finite(s.segment_length, "segment_length") <= MAX_GOAL_DISTANCE:
        raise bad(f"segment_length = {s.segment_length}; allowed [0, {MAX_GOAL_DISTANCE}] m (0 = one segment)")
    lo, hi = (_finite(b, "log_duration_bounds") for b in s.log_duration_bounds)
    if not lo < hi:
        raise bad(f"log_duration_bounds = {list(s.log_duration_bounds)}; the lower bound must be below the upper")
    if s.initial_log_duration is not None and not lo <= _finite(s.initial_log_duration, "initial_log_duration") <= hi:
        raise bad(f"initial_log_duration = {s.initial_log_duration} ({math.exp(s.initial_log_duration):.3g} s); "
                  f"allowed within log_duration_bounds [{lo}, {hi}] ({math.exp(lo):.3g}..{math.exp(hi):.3g} s)")
    validate_objective(s.objective)
    if _finite(s.effort_reference, "effort_reference") <= 0:
        raise bad(f"effort_reference = {s.effort_reference}; it must be > 0 (N^2 m^2 s)")
    if _finite(s.initial_sigma, "initial_sigma") <= 0 or _finite(s.sigma_min, "sigma_min") <= 0:
        raise bad("initial_sigma and sigma_min must be > 0")
    if not 0 <= _finite(s.min_prob, "min_prob") < 1:
        raise bad(f"min_prob = {s.min_prob}; allowed [0, 1)")
    if s.variance_update not in VARIANCE_UPDATES:
        raise bad(f"variance_update = {s.variance_update!r}; allowed {list(VARIANCE_UPDATES)}")
    if any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in s.allowed_codes):
        raise bad(f"allowed_codes = {list(s.allowed_codes)}; contact codes are integers >= 0 "
                  "(bit i = end-effector i in contact; [] = all but all-in-contact)")
    validate_weight_bearing_phases(s.weight_bearing_phases)
    if _finite(s.time_limit, "time_limit") < 0:
        raise bad(f"time_limit = {s.time_limit}; it must be >= 0 s (0 = no limit)")
    if s.workers < 0 or s.workers > 256:
        raise bad(f"workers = {s.workers}; allowed 0 (= one per core)..256")
    if s.executor not in ("process", "serial", "dask"):
        raise bad(f"executor = {s.executor!r}; allowed ['process', 'serial', 'dask']")
    if _finite(s.candidate_timeout_s, "candidate_timeout_s") <= 0:
        raise bad("candidate_timeout_s must be > 0")
    if s.polish is not None and not isinstance(s.polish, bool):
        raise bad(f"polish = {s.polish!r}; allowed true, false or null (= only under min_effort)")


def validate_trajopt(t: TrajOptSettings) -> None:
    if t.parameterization not in PARAMETERIZATIONS:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"parameterization = {t.parameterization!r}; allowed {list(PARAMETERIZATIONS)}")
    if not 1 <= t.max_solver_iterations <= MAX_SOLVER_ITERATIONS:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"max_solver_iterations = {t.max_solver_iterations}; "
                            f"allowed 1..{MAX_SOLVER_ITERATIONS}")
    if not 0 <= t.continuation_iterations <= MAX_SOLVER_ITERATIONS:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"continuation_iterations = {t.continuation_iterations}; "
                            f"allowed 0..{MAX_SOLVER_ITERATIONS}")
    if not 0 <= t.final_continuation_iterations <= MAX_SOLVER_ITERATIONS:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"final_continuation_iterations = {t.final_continuation_iterations}; "
                            f"allowed 0..{MAX_SOLVER_ITERATIONS} (0: no final continuation)")
    if t.near_miss_violations < 0:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"near_miss_violations = {t.near_miss_violations}; "
                            "allowed >= 0 (0: no near-miss continuation)")
    if not 1 <= t.nodes_per_free_phase <= 50:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"nodes_per_free_phase = {t.nodes_per_free_phase}; allowed 1..50")
    if t.mu_strategy not in ("adaptive", "monotone"):
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"mu_strategy = {t.mu_strategy!r}; allowed ['adaptive', 'monotone']")
    if not 0 < _finite(t.mu_init, "mu_init") <= 1e3:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"mu_init = {t.mu_init}; allowed (0, 1000]")
    if not 1.0 <= _finite(t.max_hessian_perturbation, "max_hessian_perturbation") <= 1e20:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"max_hessian_perturbation = {t.max_hessian_perturbation}; "
                            "allowed [1, 1e20] (Ipopt's default 1e20: no cap)")
    for name in ("polish_time_limit_s", "candidate_time_limit_s"):
        if _finite(getattr(t, name), name) <= 0:
            raise PlanningError(ErrorCode.INVALID_REQUEST, f"{name} must be > 0 s")
    if _finite(t.candidate_stall_factor, "candidate_stall_factor") < 1:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"candidate_stall_factor = {t.candidate_stall_factor}; "
                            "allowed >= 1 (a candidate gets at least its budget at the typical iteration time)")
    if not 0 <= t.progress_check_iteration <= MAX_SOLVER_ITERATIONS:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"progress_check_iteration = {t.progress_check_iteration}; "
                            f"allowed 0..{MAX_SOLVER_ITERATIONS} (0: no progress check)")
    if t.progress_check_iteration and not 1 <= t.progress_window <= t.progress_check_iteration:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"progress_window = {t.progress_window}; "
                            f"allowed 1..progress_check_iteration ({t.progress_check_iteration})")
    if not 0 < _finite(t.progress_ratio, "progress_ratio") <= 1:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"progress_ratio = {t.progress_ratio}; allowed (0, 1]")
    if not 0 < _finite(t.midpoint_wrench_band, "midpoint_wrench_band") <= 1:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"midpoint_wrench_band = {t.midpoint_wrench_band}; allowed "
                            "(0, 1] (m g; 0 would make the midpoint rows nearly dependent on the node rows)")
    # every limit_* field (those continuous.CONTINUOUS_LIMITS names), so a new one cannot be left unchecked
    for name in (f.name for f in dataclasses.fields(t) if f.name.startswith("limit_")):
        if _finite(getattr(t, name), name) <= 0:
            raise PlanningError(ErrorCode.INVALID_REQUEST, f"{name} must be > 0")
    if _finite(t.fixed_phase_dt, "fixed_phase_dt") <= 0:
        raise PlanningError(ErrorCode.INVALID_REQUEST, "fixed_phase_dt must be > 0")


def validate_goal(goal: TaskGoal, max_distance: float = MAX_GOAL_DISTANCE) -> None:
    if goal.start is not None and not isinstance(goal.start, StartState):
        raise PlanningError(ErrorCode.INVALID_REQUEST, "goal start is not settable here: a plan starts in the "
                            "reference posture placed on its first phase's surfaces")
    disp = np.array([_finite(x, "goal base_displacement") for x in goal.base_displacement])
    if np.linalg.norm(disp) > max_distance:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"goal base_displacement {disp.tolist()} is "
                            f"{np.linalg.norm(disp):.3g} m long; at most {max_distance} m is allowed")


def load_scenario(name: str, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Scenario:
    """Load a scenario; ``overrides`` maps section ("goal", "search", "trajopt") to key/value updates."""
    path = config_dir() / "scenarios" / f"{name}.yaml"
    if not name or not path.is_file():
        raise PlanningError(ErrorCode.UNKNOWN_ENVIRONMENT,
                            f"unknown scenario {name!r}; known scenarios: {known_scenarios()}")
    spec = yaml.safe_load(path.read_text())
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - {"goal", "search", "trajopt"})
    if unknown:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"unknown override sections {unknown}")
    goal = _replace_checked(TaskGoal(), {**spec.get("goal", {}), **overrides.get("goal", {})}, "goal")
    search = _replace_checked(SearchSettings(), {**spec.get("search", {}), **overrides.get("search", {})},
                              "search")
    trajopt = _replace_checked(TrajOptSettings(), {**spec.get("trajopt", {}), **overrides.get("trajopt", {})},
                               "trajopt")
    validate_goal(goal)
    validate_search(search)
    validate_trajopt(trajopt)
    return Scenario(name=name, robot=spec.get("robot") or default_robot(), environment=spec.get("environment", name),
                    goal=goal, leading_phases=tuple(spec.get("leading_phases", ())),
                    trailing_phases=tuple(spec.get("trailing_phases", ())), search=search, trajopt=trajopt)


def scenario_to_dict(s: Scenario) -> dict:
    return {"name": s.name, "robot": s.robot, "environment": s.environment,
            "goal": dataclasses.asdict(s.goal), "leading_phases": list(s.leading_phases),
            "trailing_phases": list(s.trailing_phases), "search": dataclasses.asdict(s.search),
            "trajopt": dataclasses.asdict(s.trajopt)}

