"""The bi-level planner (paper Alg. 2): CEM-MD proposes contact sequences, the TO scores them.

For K iterations: ask CEM-MD for N members, decode each into a schedule (scenario's fixed phases
around the free ones), evaluate them with the TO under a fixed iteration budget in worker processes,
score them by the search objective (``core/objectives.py``; a failed evaluation scores the worst
fitness seen minus a penalty) and tell CEM-MD. Objective ``feasibility`` stops at the first feasible
member; ``min_time`` / ``min_effort`` run all iterations (or to the time limit) and keep the best
feasible plan so far (an anytime planner: every progress report carries its objective value); under
``min_time`` one member of every population after the first feasible plan is that plan retimed (its
schedule with shorter free phases, warm-started from its solution: CEM-MD alone rarely samples a
shorter feasible sequence within its budget); a retimed member that ends a near miss is optimised on
from its own iterate as the next population's member instead of a smaller retiming (after the last
population: alone, once the search is over). A search that ends without a feasible plan optimises its
best candidate on when that one is a near miss (the final continuation). The kept plan is then
re-solved, warm-started from its own solution with a larger budget (kept only if it ranks at least as
well), and re-checked with Pinocchio. A task longer than the scenario's ``segment_length`` is planned
in segments, each from the last one's end, and joined (``core/composition.py``).
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .cem import CemMD, CemParameters, Population
from .composition import joined, segment_count, segment_goal, segment_scenario, start_after
from .environment import Environment, Surface, make_environment
from .errors import ErrorCode, PlanningError
from .objectives import Objective
from .params import Scenario, SearchSettings, TaskGoal, TrajOptSettings, load_scenario
from .result import PhysicsCheck, TrajOptResult, Trajectory
from .robot import RobotModel, load_robot
from .schedule import (ContactSchedule, Phase, contact_codes, decode_member, encode_phases, phase_from_dict,
                       schedule_to_dicts)
from .sizing import sized_for_task
from .stances import weight_bearing_codes_of_member
from .trajopt import (assign_surfaces, clearance_active, ensure_compiled, initial_configuration,
                      interrupt_running_solves, solve_schedule, start_configuration)
from .verify import physics_check
from .workers import CandidateExecutor, EvalFailure, add_interrupt_hook, make_executor

START_TOLERANCE = 0.01  # m: how far below a thin surface a body may start (rounding of the reference posture)
# Retiming the kept plan (min_time): its free phases first 15 % shorter; after a try that does not become
# the kept plan, the square root of the factor; no try that would shorten them by less than 3 %.
RETIME_FIRST_FACTOR = 0.85
RETIME_LAST_FACTOR = 0.97
# The final continuation's own limit stops it between iterations, this share of the workers' hard
# timeout (which kills a worker): the rest is a margin for one slow iteration (inertia corrections).
HARD_TIMEOUT_SHARE = 0.9


@dataclass(frozen=True)
class PlanRequest:
    """What to plan: a scenario's settings (fixed phases, hyperparameters) applied to an environment/goal."""
    scenario: Scenario
    environment: Environment
    goal: TaskGoal
    plan_id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])


@dataclass(frozen=True)
class CandidatePayload:
    """One TO evaluation, sent to a worker process (picklable, no rclpy)."""
    robot: str
    environment: Environment
    goal: TaskGoal
    schedule: ContactSchedule
    settings: TrajOptSettings
    max_iterations: int
    penalty: float
    warm_start: dict | None = None
    stop_when_feasible: bool = True  # the search's verdict; the polish lets Ipopt converge
    time_limit_s: float | None = None


def evaluate_candidate(payload: CandidatePayload) -> TrajOptResult:
    """Worker entry point; the built solver stays cached in the worker between calls."""
    return solve_schedule(payload.environment, payload.goal, payload.schedule, payload.settings,
                          robot_name=payload.robot, max_iterations=payload.max_iterations,
                          warm_start=payload.warm_start, penalty=payload.penalty,
                          stop_when_feasible=payload.stop_when_feasible, time_limit_s=payload.time_limit_s)


add_interrupt_hook(interrupt_running_solves)


@dataclass(frozen=True)
class WarmMember:
    """A population member started from a known solution instead of the TO's guess."""
    warm_start: dict
    origin: str = "retimed"
    max_iterations: int | None = None  # None: the candidates' budget


@dataclass(frozen=True)
class RetimedNearMiss:
    """A retimed member that ended a near miss, shorter than the kept plan: optimised on next."""
    codes: np.ndarray
    log_durations: np.ndarray
    own_iterate: dict  # its outcome's warm start: last iterate and multipliers
    value: float  # its objective value (min_time: duration, s), to compare with the kept plan's


@dataclass
class CandidateRecord:
    iteration: int
    index: int
    schedule: list[dict]
    fitness: float
    violations: int | None  # None when the evaluation failed
    failure: str | None
    solver_status: str | None
    solver_iterations: int | None
    solve_time_s: float | None
    violated_groups: dict[str, int]
    # or "retimed": the kept plan's schedule with shorter free phases (min_time); "retimed_continued": a
    # retimed member that ended a near miss, optimised on from its own iterate
    origin: str = "sampled"
    peak_rss_mb: float | None = None  # the solving worker's resident-memory high-water mark after it
    segment: int = 1  # 1-based segment of a plan in segments (core/composition.py)


# What a run is doing when it reports: building this robot's derivatives (once a machine; minutes of gcc
# for Talos, not counted against the time limit), evaluating candidates, or, the search over without a
# feasible plan, optimising its best near miss on (the final continuation).
STAGE_COMPILING = "compiling"
STAGE_SEARCHING = "searching"
STAGE_CONTINUING = "continuing"


@dataclass
class Progress:
    plan_id: str
    iteration: int  # 1-based CEM iteration in progress
    evaluated: int
    best_violations: int  # -1 until something was scored
    best_fitness: float
    feasible_found: bool
    elapsed: float
    best_schedule: list[dict]
    last_candidate: CandidateRecord | None = None
    objective: str = "feasibility"
    # Objective value of the plan kept so far (feasibility: its violations; min_time: its duration in s;
    # min_effort: its integrated squared torque): for min_time / min_effort only once one is feasible.
    best_objective: float | None = None
    stage: str = STAGE_SEARCHING  # or STAGE_COMPILING, STAGE_CONTINUING
    segment: int = 1  # the segment being planned (1-based) of ``segments`` (core/composition.py)
    segments: int = 1


@dataclass
class PlanResult:
    plan_id: str
    code: ErrorCode
    message: str
    feasible: bool
    violations: int
    trajectory: Trajectory | None
    schedule: list[dict]
    planning_time: float
    cem_iterations: int
    evaluations: int
    best_violations_per_iteration: list[int]
    candidates: list[CandidateRecord]
    physics: PhysicsCheck | None
    seed: int
    scenario: str
    polish: dict | None = None
    final_continuation: dict | None = None  # what the final continuation did (None: it did not run)
    objective: str = "feasibility"
    objective_value: float | None = None  # of the returned plan (see Progress.best_objective)
    # (elapsed s, evaluations, objective value) each time the kept plan's objective value improved
    objective_history: list[tuple[float, int, float]] = field(default_factory=list)
    # s of planning_time spent compiling derivatives this machine had not compiled yet (once per machine
    # and formulation): not counted against the search's time limit
    compile_time_s: float = 0.0
    # a plan in segments: how many the task was cut into, and each planned one's own summary
    # (``segment_summary``; fewer than segment_count when one failed); empty for a plan of one search
    segment_count: int = 1
    segments: list[dict] = field(default_factory=list)

    @property
    def worker_peak_rss_mb(self) -> float | None:
        """The largest resident-memory high-water mark a solving worker reported (None: none solved)."""
        peaks = [c.peak_rss_mb for c in self.candidates if c.peak_rss_mb is not None]
        extras = [self.polish, self.final_continuation]
        extras += [s[k] for s in self.segments for k in ("polish", "final_continuation")]
        peaks += [extra["peak_rss_mb"] for extra in extras if extra and extra.get("peak_rss_mb") is not None]
        return max(peaks, default=None)

    def segment_summary(self, index: int) -> dict:
        """What one segment's search did, for the summary of the plan it is part of."""
        return {"segment": index, "seed": self.seed, "code": self.code.name, "message": self.message,
                "feasible": self.feasible, "violations": self.violations, "wall_time_s": self.planning_time,
                "cem_iterations": self.cem_iterations, "evaluations": self.evaluations,
                "duration_s": self.trajectory.duration if self.trajectory else None,
                "phases": len(self.schedule), "polish": self.polish,
                "final_continuation": self.final_continuation, "compile_time_s": self.compile_time_s}

    def summary(self) -> dict:
        return {"plan_id": self.plan_id, "code": self.code.name, "message": self.message,
                "feasible": self.feasible, "violations": self.violations, "wall_time_s": self.planning_time,
                "objective": self.objective, "objective_value": self.objective_value,
                "objective_history": [list(h) for h in self.objective_history],
                "cem_iterations": self.cem_iterations, "evaluations": self.evaluations,
                "contact_sequence": self.schedule, "seed": self.seed, "scenario": self.scenario,
                "best_violations_per_iteration": self.best_violations_per_iteration,
                "physics_check": self.physics.as_dict() if self.physics else None, "polish": self.polish,
                "final_continuation": self.final_continuation,
                "worker_peak_rss_mb": self.worker_peak_rss_mb, "compile_time_s": self.compile_time_s,
                "segment_count": self.segment_count, "segments": self.segments,
                "candidates": [c.__dict__ for c in self.candidates]}


ProgressCallback = Callable[[Progress], None]


def request_for_scenario(name: str, overrides: dict | None = None,
                         extra_surfaces: tuple[Surface, ...] = ()) -> PlanRequest:
    """A plan request from a named scenario (CLI, benchmarks, tests); surfaces are added to its preset."""
    scenario = load_scenario(name, overrides)
    robot = load_robot(scenario.robot)
    env = make_environment(scenario.environment, extra_surfaces, robot.ee_names, robot.surface_kinds)
    return PlanRequest(sized_for_task(scenario, scenario.goal, robot), env, scenario.goal)


def usable_codes(codes: tuple[int, ...], ee_names: list[str], environment: Environment) -> list[int]:
    """Codes (``()`` = the robot's default, see ``contact_codes``) whose every end-effector has a surface."""
    reachable = [bool(environment.allowed_for(name)) for name in ee_names]
    return [c for c in contact_codes(codes, len(ee_names))
            if all(reachable[i] for i in range(len(ee_names)) if c >> i & 1)]


def check_start_clearance(robot: RobotModel, environment: Environment, first_phase: Phase | None,
                          start_q: np.ndarray | None = None) -> None:
    """A thin surface (thickness 0) is a half-space: nothing may go below it where its patch covers (with
    the TO's guard margin). A body that starts below one (in the TO's initial configuration) violates that
    from the first node on: the task is infeasible before any search, so say so instead. ``first_phase``:
    the scenario's first fixed phase (None: none, the reference posture as it is); ``start_q``: the goal's
    own start (None: the reference posture placed on the first phase's surfaces)."""
    start = (first_phase or Phase((), 1.0),)
    assignment, _ = assign_surfaces(robot, environment, start, np.zeros(3), start_q)
    bodies = robot.body_positions(initial_configuration(robot, environment, assignment, start_q))
    touching = assignment[0][:, None] == np.arange(len(environment.surfaces))
    guarded = clearance_active(robot, environment, bodies, touching)  # the TO's own rule
    for k, srf in enumerate(environment.surfaces):
        if srf.is_solid:
            continue
        for b, (name, point, radius) in enumerate(zip(robot.body_names, bodies, robot.body_radii)):
            height = srf.local_coordinates(point)[2]
            if guarded[b, k] and height < radius - START_TOLERANCE:
                raise PlanningError(ErrorCode.INVALID_REQUEST, (
                    f"surface {srf.name!r} has thickness 0 (a half-space: nothing may go below its patch) but "
                    f"the robot's {name} starts {radius - height:.3f} m too low under it; give the surface its "
                    "real thickness (> 0 m: a solid the robot may pass beside and under) or move it"))


def fixed_phases(scenario: Scenario, ee_names: list[str]) -> tuple[ContactSchedule, ContactSchedule]:
    """The scenario's leading and trailing phases around the searched ones."""
    return (tuple(phase_from_dict(p, ee_names, fixed=True) for p in scenario.leading_phases),
            tuple(phase_from_dict(p, ee_names, fixed=True) for p in scenario.trailing_phases))


def make_search(s: SearchSettings, n_end_effectors: int, codes: list[int], seed: int) -> CemMD:
    """CEM-MD over ``s.free_phases`` (contact code, log-duration) pairs, as configured."""
    return CemMD(CemParameters(
        n_categories=2 ** n_end_effectors, population_size=s.population_size, elites=s.elites,
        max_iterations=s.max_iterations, initial_mean=s.initial_log_duration, initial_sigma=s.initial_sigma,
        lower=s.log_duration_bounds[0], upper=s.log_duration_bounds[1], allowed_categories=[codes] * s.free_phases,
        min_prob=s.min_prob, sigma_min=s.sigma_min, variance_update=s.variance_update),
        s.free_phases, np.random.default_rng(seed))


def make_objective(s: SearchSettings) -> Objective:
    return Objective(s.objective, s.violation_penalty, s.effort_reference)


class Planner:
    """Runs plans; owns (or borrows) a worker pool so built solvers survive between plans."""

    def __init__(self, executor: CandidateExecutor | None = None) -> None:
        self._executor = executor
        self._owns_executor = executor is None

    def close(self) -> None:
        if self._owns_executor and self._executor is not None:
            self._executor.close()
            self._executor = None

    def _executor_for(self, request: PlanRequest) -> CandidateExecutor:
        if self._executor is None:
            s = request.scenario.search
            self._executor = make_executor(s.executor, s.workers or None,  # None = one per core
                                           timeout_s=s.candidate_timeout_s,
                                           address=s.scheduler_address or None)
        return self._executor

    def plan(self, request: PlanRequest, on_progress: ProgressCallback | None = None,
             should_cancel: Callable[[], bool] | None = None) -> PlanResult:
        segments = segment_count(request.goal, request.scenario.search)
        if segments == 1:
            return _PlanRun(self, request, on_progress, should_cancel).run()
        return self._plan_in_segments(request, segments, on_progress, should_cancel)

    def _plan_in_segments(self, request: PlanRequest, segments: int, on_progress: ProgressCallback | None,
                          should_cancel: Callable[[], bool] | None) -> PlanResult:
        """Plan the task as ``segments`` searches, each from the last one's end (``core/composition.py``);
        stop at the first that ends without a feasible plan. Progress reports count from the request."""
        started = time.monotonic()
        search = request.scenario.search
        seed = search.seed if search.seed is not None else int.from_bytes(os.urandom(4), "little")
        parts: list[PlanResult] = []
        for index in range(segments):
            elapsed = time.monotonic() - started
            evaluated = sum(p.evaluations for p in parts)
            left = 0.0 if search.time_limit <= 0 else search.time_limit - elapsed + sum(p.compile_time_s for p in parts)
            if search.time_limit > 0 and left <= 0:
                break
            start = start_after(parts[-1].trajectory) if parts else None
            part_request = PlanRequest(segment_scenario(request.scenario, index, seed, left), request.environment,
                                       segment_goal(request.goal, segments, start, last=index == segments - 1),
                                       request.plan_id)

            def report(progress: Progress, index: int = index, elapsed: float = elapsed, evaluated: int = evaluated
                       ) -> None:
                on_progress(dataclasses.replace(progress, segment=index + 1, segments=segments,
                                                elapsed=progress.elapsed + elapsed,
                                                evaluated=progress.evaluated + evaluated))

            parts.append(_PlanRun(self, part_request, report if on_progress else None, should_cancel).run())
            if not parts[-1].feasible or parts[-1].code is not ErrorCode.SUCCESS:
                break
        return _joined_result(request, parts, segments, seed, time.monotonic() - started)


class _PlanRun:
    """State of one plan: best-so-far bookkeeping, stop reasons, progress reports."""

    def __init__(self, planner: Planner, request: PlanRequest, on_progress: ProgressCallback | None,
                 should_cancel: Callable[[], bool] | None) -> None:
        self.request = request
        self.scenario = request.scenario
        self.search = request.scenario.search
        self.robot = load_robot(request.scenario.robot)
        self.executor = planner._executor_for(request)
        self.on_progress = on_progress
        self.should_cancel = should_cancel or (lambda: False)
        self.start = time.monotonic()
        self.seed = self.search.seed if self.search.seed is not None else int.from_bytes(os.urandom(4), "little")
        ee = self.robot.ee_names
        self.leading, self.trailing = fixed_phases(self.scenario, ee)
        self.objective = make_objective(self.search)
        self.candidates: list[CandidateRecord] = []
        self.best: TrajOptResult | None = None
        self.best_fitness = -np.inf
        self.best_key = (0, 0)  # (iteration, index) of the best candidate
        self.retime_factor = RETIME_FIRST_FACTOR
        self.retimed_plan: tuple[int, int] | None = None  # the kept plan the factor applies to
        self.retimed_near_miss: RetimedNearMiss | None = None  # continued in the next population
        self.objective_history: list[tuple[float, int, float]] = []
        self.worst_fitness: float | None = None
        self.best_per_iteration: list[int] = []
        self.iteration = 0
        self.stop_reason: ErrorCode | None = None
        self.compile_time_s = 0.0

    # --- stopping
    def _stop_requested(self) -> bool:
        if self.stop_reason is None:
            if self.should_cancel():
                self.stop_reason = ErrorCode.CANCELLED
            elif self.search.time_limit > 0 and self._search_time() > self.search.time_limit:
                self.stop_reason = ErrorCode.TIMEOUT
        return self.stop_reason is not None

    def _search_time(self) -> float:
        """Seconds since the request, without a first compile on this machine: a 240 s limit would
        otherwise expire inside Talos's 5 minutes of gcc before any candidate was solved."""
        return time.monotonic() - self.start - self.compile_time_s

    # --- progress
    @property
    def feasible_found(self) -> bool:
        return bool(self.best and self.best.feasible)

    def best_objective(self) -> float | None:
        if self.best is None or (not self.objective.stops_at_first_feasible and not self.best.feasible):
            return None
        return self.objective.value(self.best.violations, self.best.trajectory)

    def _report(self, last: CandidateRecord | None = None, stage: str = STAGE_SEARCHING) -> None:
        if self.on_progress is None:
            return
        self.on_progress(Progress(
            plan_id=self.request.plan_id, iteration=self.iteration, evaluated=len(self.candidates),
            best_violations=self.best.violations if self.best else -1,
            best_fitness=float(self.best_fitness) if self.best else 0.0,
            feasible_found=self.feasible_found, elapsed=time.monotonic() - self.start,
            best_schedule=schedule_to_dicts(self.best.trajectory.schedule) if self.best else [],
            last_candidate=last, objective=self.objective.name, best_objective=self.best_objective(), stage=stage))

    def _payload(self, schedule: ContactSchedule, max_iterations: int | None = None,
                 warm_start: dict | None = None, polish: bool = False,
                 time_limit_s: float | None = None) -> CandidatePayload:
        """``time_limit_s`` None: the polish's or a candidate's own."""
        t = self.scenario.trajopt
        if time_limit_s is None:
            time_limit_s = t.polish_time_limit_s if polish else t.candidate_time_limit_s
        return CandidatePayload(self.robot.name, self.request.environment, self.request.goal, schedule, t,
                                max_iterations or t.max_solver_iterations, self.search.violation_penalty, warm_start,
                                stop_when_feasible=not polish, time_limit_s=time_limit_s)

    def _warm_payload(self, schedule: ContactSchedule, member: WarmMember) -> CandidatePayload:
        """A warm member's payload; one with its own budget is a continuation, with a continuation's time."""
        limit = None if member.max_iterations is None else self._continuation_time_limit(member.max_iterations)
        return self._payload(schedule, member.max_iterations, member.warm_start, time_limit_s=limit)

    def _continuation_time_limit(self, iterations: int) -> float:
        """The candidates' time limit scaled to ``iterations``, within the workers' hard timeout and what the
        plan's time limit leaves."""
        t = self.scenario.trajopt
        limit = min(t.candidate_time_limit_s * iterations / t.max_solver_iterations,
                    HARD_TIMEOUT_SHARE * self.search.candidate_timeout_s)
        if self.search.time_limit > 0:
            limit = min(limit, self.search.time_limit - self._search_time())
        return limit

    def _record(self, index: int, schedule: ContactSchedule, outcome: object, origin: str) -> CandidateRecord:
        if isinstance(outcome, TrajOptResult):
            fitness = self.objective.fitness(outcome.violations, outcome.trajectory)
            self.worst_fitness = fitness if self.worst_fitness is None else min(self.worst_fitness, fitness)
            key = (self.iteration, index)
            if self._ranks_above(outcome, fitness, key):
                self._keep(outcome, fitness, key, evaluations=len(self.candidates) + 1)
            record = CandidateRecord(self.iteration, index, schedule_to_dicts(schedule), fitness, outcome.violations,
                                     None, outcome.stats.status, outcome.stats.iterations, outcome.stats.solve_time_s,
                                     outcome.violated_groups, origin, outcome.stats.peak_rss_mb)
        else:
            reason = outcome.reason if isinstance(outcome, EvalFailure) else f"error: unexpected {outcome!r}"
            record = CandidateRecord(self.iteration, index, schedule_to_dicts(schedule), float("nan"), None, reason,
                                     None, None, None, {}, origin)
        self.candidates.append(record)
        return record

    def _scored(self, index: int, schedule: ContactSchedule, outcome: object, origin: str) -> CandidateRecord | None:
        """Record and report one evaluation; None for one cancelled before it was scored (it must not count
        as a scored candidate)."""
        if isinstance(outcome, EvalFailure) and outcome.reason == "cancelled":
            return None
        record = self._record(index, schedule, outcome, origin)
        self._report(record)
        return record

    def _ranks_above(self, outcome: TrajOptResult, fitness: float, key: tuple[int, int]) -> bool:
        """Feasible before infeasible, then by fitness; ties go to the earlier candidate, not to whichever
        worker finished first."""
        if self.best is None:
            return True
        mine, kept = (outcome.feasible, fitness), (self.best.feasible, self.best_fitness)
        return mine > kept or (mine == kept and key < self.best_key)

    def _keep(self, outcome: TrajOptResult, fitness: float, key: tuple[int, int], evaluations: int) -> None:
        self.best, self.best_fitness, self.best_key = outcome, fitness, key
        value = self.best_objective()
        if value is not None and (not self.objective_history or value < self.objective_history[-1][2]):
            self.objective_history.append((time.monotonic() - self.start, evaluations, value))

    def _failure_fitness(self) -> float:
        # Never NaN: below the worst fitness seen so far (or below any plausible score if none yet).
        base = self.worst_fitness if self.worst_fitness is not None else self.search.violation_penalty * 1e6
        return base - self.search.failure_penalty

    def _evaluate(self, schedules: list[ContactSchedule], warm: dict[int, WarmMember] | None = None
                  ) -> tuple[list[CandidateRecord], dict[int, TrajOptResult]]:
        """Score the schedules; ``warm[i]`` starts schedule i from a known solution. Returns the records
        and the outcomes of the warm-started schedules."""
        records: dict[int, CandidateRecord] = {}
        warm = warm or {}
        warm_outcomes: dict[int, TrajOptResult] = {}

        def on_result(index: int, outcome: object) -> None:
            record = self._scored(index, schedules[index], outcome, warm[index].origin if index in warm else "sampled")
            if record is None:
                return
            records[index] = record
            if index in warm and isinstance(outcome, TrajOptResult):
                warm_outcomes[index] = outcome

        payloads = [self._warm_payload(s, warm[i]) if i in warm else self._payload(s) for i, s in enumerate(schedules)]
        self.executor.evaluate(evaluate_candidate, payloads, on_result=on_result,
                               should_stop=lambda: self._stop_requested() or self._done(),
                               # candidates still running once the objective is met would only delay the plan
                               should_interrupt=lambda: self._stop_requested() or self._done())
        return [records.get(i) for i in range(len(schedules))], warm_outcomes

    def _done(self) -> bool:
        """The objective is met: a feasible plan under ``feasibility``; never before the end otherwise."""
        return self.objective.stops_at_first_feasible and self.feasible_found

    def run(self) -> PlanResult:
        s = self.search
        ee = self.robot.ee_names
        codes = usable_codes(s.allowed_codes, ee, self.request.environment)
        if not codes:
            raise PlanningError(ErrorCode.INVALID_REQUEST, f"none of the allowed contact codes {list(s.allowed_codes)} "
                                "can be realised: some end-effector in each has no surface it may touch")
        check_start_clearance(self.robot, self.request.environment, self.leading[0] if self.leading else None,
                              start_configuration(self.request.goal))
        started = time.monotonic()
        if ensure_compiled(self.robot, self.request.environment, self.scenario.trajopt,
                           on_compile=lambda: self._report(stage=STAGE_COMPILING)):
            self.compile_time_s = time.monotonic() - started
        if s.free_phases == 0:
            self.iteration = 1
            self._evaluate([self.leading + self.trailing])
            self.best_per_iteration.append(self.best.violations if self.best else -1)
        else:
            cem = make_search(s, len(ee), codes, self.seed)
            for iteration in range(1, s.max_iterations + 1):
                if self._stop_requested():
                    break
                self.iteration = iteration
                population = cem.ask()
                if s.weight_bearing_phases != "off":
                    population.discrete[:] = [self._weight_bearing(cem, codes, logs)
                                              for codes, logs in zip(population.discrete, population.continuous)]
                continued, self.retimed_near_miss = self.retimed_near_miss, None
                retimed = self._retimed_member(s) if self.objective.retimes_kept_plan and continued is None else None
                warm: dict[int, WarmMember] = {}
                if continued is not None:  # in place of a sample: the population keeps its size
                    population.discrete[0], population.continuous[0] = continued.codes, continued.log_durations
                    warm[0] = self._continued_member(continued)
                elif retimed is not None:
                    population.discrete[0], population.continuous[0] = retimed
                    warm[0] = WarmMember({"x": self.best.warm_start.get("x"),
                                          "retimed_from": self.best.trajectory.schedule})
                schedules = [decode_member(population.discrete[m], population.continuous[m], ee, self.leading,
                                           self.trailing) for m in range(len(population))]
                records, warm_outcomes = self._evaluate(schedules, warm)
                if (retimed is not None or continued is not None) and records[0] is not None \
                        and self.best_key != (iteration, 0):
                    outcome = warm_outcomes.get(0)
                    if retimed is not None and outcome is not None and self._worth_continuing(outcome):
                        self.retimed_near_miss = RetimedNearMiss(*retimed, outcome.warm_start,
                                                                 self.objective.value(0, outcome.trajectory))
                    else:
                        self.retime_factor = math.sqrt(self.retime_factor)  # too fast: try a smaller step
                self.best_per_iteration.append(self.best.violations if self.best else -1)
                if self._done():
                    break
                if any(r is None for r in records):
                    break  # stopped part-way: the population was not fully scored
                fitness = [r.fitness if r.violations is not None else self._failure_fitness() for r in records]
                cem.tell(Population(population.discrete, population.continuous), np.array(fitness))
                self._report()
            self._continue_last_retimed_near_miss()
        final_continuation = self._final_continuation()
        polish = self._polish()
        return self._result(polish, final_continuation)

    def _worth_continuing(self, retimed: TrajOptResult) -> bool:
        """A retimed member a few rows short of a plan shorter than the kept one: optimising on from its
        iterate costs less than a new try."""
        return (self.scenario.trajopt.final_continuation_iterations > 0 and self._near_miss(retimed)
                and self.objective.value(0, retimed.trajectory) < self.best_objective())

    def _continued_member(self, near_miss: RetimedNearMiss) -> WarmMember:
        return WarmMember(near_miss.own_iterate, "retimed_continued",
                          self.scenario.trajopt.final_continuation_iterations)

    def _continue_last_retimed_near_miss(self) -> None:
        """The last population's retimed member ended a near miss: no population is left to carry it, so it is
        optimised on alone (one more evaluation of the last iteration, indexed after its members), if the
        search was not stopped and it is still shorter than the kept plan."""
        near_miss, self.retimed_near_miss = self.retimed_near_miss, None
        if near_miss is None or self._stop_requested() or near_miss.value >= self.best_objective():
            return
        schedule = decode_member(near_miss.codes, near_miss.log_durations, self.robot.ee_names, self.leading,
                                 self.trailing)
        member = self._continued_member(near_miss)
        self._report(stage=STAGE_CONTINUING)
        outcome = self.executor.evaluate(evaluate_candidate, [self._warm_payload(schedule, member)],
                                         should_interrupt=self._stop_requested)[0]
        self._scored(self.search.population_size, schedule, outcome, member.origin)

    def _near_miss(self, outcome: TrajOptResult) -> bool:
        return 0 < outcome.violations <= self.scenario.trajopt.near_miss_violations

    def _weight_bearing(self, cem: CemMD, codes: np.ndarray, log_durations: np.ndarray) -> np.ndarray:
        return weight_bearing_codes_of_member(self.robot, self.request.environment, codes, log_durations,
                                              self.leading, self.trailing,
                                              np.asarray(self.request.goal.base_displacement, float),
                                              cem.sample_category,
                                              keep_flight=self.search.weight_bearing_phases == "contacts",
                                              start_q=start_configuration(self.request.goal))

    def _retimed_member(self, s: SearchSettings) -> tuple[np.ndarray, np.ndarray] | None:
        """The kept feasible plan's member with its free phases shortened by the current factor (within the
        search's duration bounds), or None: nothing feasible yet, the factor has run out, or the phases are
        already as short as the bounds allow."""
        if not self.feasible_found:
            return None
        if self.best_key != self.retimed_plan:  # a new kept plan: start again with the first factor
            self.retimed_plan, self.retime_factor = self.best_key, RETIME_FIRST_FACTOR
        if self.retime_factor > RETIME_LAST_FACTOR:
            return None
        schedule = self.best.trajectory.schedule
        codes, logs = encode_phases(schedule[len(self.leading):len(schedule) - len(self.trailing)], self.robot.ee_names)
        shorter = np.clip(logs + math.log(self.retime_factor), s.log_duration_bounds[0], s.log_duration_bounds[1])
        return (codes, shorter) if np.any(shorter < logs) else None

    def _final_continuation(self) -> dict | None:
        """The search ended (not stopped) without a feasible plan: if its best candidate is a near miss, optimise
        it on from its last iterate for ``final_continuation_iterations``, stopping at its first feasible
        iterate, and keep the result if it ranks above. Its time limit is the candidates' scaled to this
        budget, within the workers' hard timeout and what the plan's time limit leaves."""
        t = self.scenario.trajopt
        best = self.best
        if best is None or not self._near_miss(best) or t.final_continuation_iterations == 0 \
                or self._stop_requested():
            return None
        payload = self._payload(best.trajectory.schedule, t.final_continuation_iterations, best.warm_start,
                                time_limit_s=self._continuation_time_limit(t.final_continuation_iterations))
        self._report(stage=STAGE_CONTINUING)
        info = self._solve_kept_again(payload, keep_ties=False)  # a tie keeps the searched candidate
        self._report()
        return info

    def _polish(self) -> dict | None:
        """Re-solve the kept plan from its own solution with a larger budget; keep the result only if it
        ranks at least as well (same schedule, so the same duration under min_time: the polish can only
        lose feasibility or, under min_effort, spend more effort, and is then dropped)."""
        wanted = self.objective.polish_can_improve if self.search.polish is None else self.search.polish
        if self.best is None or not wanted or self.stop_reason is not None or self._stop_requested():
            return None
        budget = self.scenario.trajopt.polish_iterations
        payload = self._payload(self.best.trajectory.schedule, budget, self.best.warm_start, polish=True)
        return self._solve_kept_again(payload, keep_ties=True)

    def _solve_kept_again(self, payload: CandidatePayload, keep_ties: bool) -> dict:
        """Solve the kept candidate's schedule again (``payload``) and keep the outcome if it ranks above the
        kept one (or as well, with ``keep_ties``); what happened, for the summary."""
        outcome = self.executor.evaluate(evaluate_candidate, [payload], should_interrupt=self._stop_requested)[0]
        if not isinstance(outcome, TrajOptResult):
            return {"failure": getattr(outcome, "reason", repr(outcome))}
        fitness = self.objective.fitness(outcome.violations, outcome.trajectory)
        rank, kept_rank = (outcome.feasible, fitness), (self.best.feasible, self.best_fitness)
        kept = rank >= kept_rank if keep_ties else rank > kept_rank
        info = {"violations_before": self.best.violations, "violations_after": outcome.violations,
                "fitness_before": self.best_fitness, "fitness_after": fitness, "kept": kept,
                "iterations": outcome.stats.iterations, "status": outcome.stats.status,
                "solve_time_s": outcome.stats.solve_time_s, "peak_rss_mb": outcome.stats.peak_rss_mb}
        if kept:
            self._keep(outcome, fitness, self.best_key, evaluations=len(self.candidates))
        return info

    def _result(self, polish: dict | None, final_continuation: dict | None) -> PlanResult:
        best = self.best
        feasible = bool(best and best.feasible)
        if self.stop_reason is ErrorCode.CANCELLED:  # honoured even when the best so far is feasible
            code = ErrorCode.CANCELLED
            message = "cancelled; returning the best plan so far" + (" (feasible)" if feasible else "")
        elif feasible and self.objective.stops_at_first_feasible:
            code, message = ErrorCode.SUCCESS, "feasible plan found"
            if final_continuation and final_continuation.get("kept"):
                message += " by the final continuation of the search's best candidate"
        elif feasible:
            found = sum(1 for c in self.candidates if c.violations == 0)
            code = ErrorCode.SUCCESS
            message = (f"best of {found} feasible candidates by {self.objective.name}: "
                       f"{self.best_objective():.6g} {self.objective.unit}")
        elif self.stop_reason is not None:
            code = self.stop_reason
            message = ("cancelled" if code is ErrorCode.CANCELLED else
                       f"time limit of {self.search.time_limit} s reached") + "; returning the best plan so far"
        elif best is None:
            code, message = ErrorCode.NO_FEASIBLE_PLAN, "every candidate evaluation failed"
        else:
            code = ErrorCode.NO_FEASIBLE_PLAN
            message = (f"no feasible plan within {self.iteration} CEM iterations; best has {best.violations} "
                       f"violated constraints ({best.violated_groups})")
        physics = physics_check(self.robot, self.request.environment, best.trajectory) if best else None
        return PlanResult(
            plan_id=self.request.plan_id, code=code, message=message, feasible=feasible,
            violations=best.violations if best else -1, trajectory=best.trajectory if best else None,
            schedule=schedule_to_dicts(best.trajectory.schedule) if best else [],
            planning_time=time.monotonic() - self.start, cem_iterations=self.iteration,
            evaluations=len(self.candidates), best_violations_per_iteration=self.best_per_iteration,
            candidates=self.candidates, physics=physics, seed=self.seed, scenario=self.scenario.name, polish=polish,
            final_continuation=final_continuation,
            objective=self.objective.name, objective_value=self.best_objective(),
            objective_history=self.objective_history, compile_time_s=self.compile_time_s)


def _joined_result(request: PlanRequest, parts: list[PlanResult], segments: int, seed: int,
                   planning_time: float) -> PlanResult:
    """One result of a plan in segments: their trajectories joined and checked as one; its code and message
    those of the last segment planned (the one that failed, if one did)."""
    last = parts[-1] if parts else None
    complete = len(parts) == segments and all(p.feasible for p in parts)
    robot = load_robot(request.scenario.robot)
    trajectories = [p.trajectory for p in parts if p.trajectory is not None]
    trajectory = joined(trajectories) if trajectories else None
    if complete:
        code, message = ErrorCode.SUCCESS, f"feasible plan found in {segments} segments"
    elif last is None:
        code, message = ErrorCode.TIMEOUT, f"time limit of {request.scenario.search.time_limit} s reached"
    elif last.feasible:  # stopped between segments (time limit) or cancelled with a feasible last segment
        code = last.code if last.code is not ErrorCode.SUCCESS else ErrorCode.TIMEOUT
        message = f"{len(parts)} of {segments} segments planned; returning them"
    else:
        code, message = last.code, f"segment {len(parts)} of {segments}: {last.message}"
    violations = sum(p.violations for p in parts) if trajectories and all(p.violations >= 0 for p in parts) else -1
    evaluations = sum(p.evaluations for p in parts)
    objective = make_objective(request.scenario.search)
    value = objective.value(violations, trajectory) if trajectory is not None and (
        complete or objective.stops_at_first_feasible) else None
    return PlanResult(
        plan_id=request.plan_id, code=code, message=message, feasible=complete, violations=violations,
        trajectory=trajectory, schedule=schedule_to_dicts(trajectory.schedule) if trajectory else [],
        planning_time=planning_time, cem_iterations=sum(p.cem_iterations for p in parts),
        evaluations=evaluations,
        best_violations_per_iteration=[v for p in parts for v in p.best_violations_per_iteration],
        candidates=[dataclasses.replace(c, segment=i + 1) for i, p in enumerate(parts) for c in p.candidates],
        physics=physics_check(robot, request.environment, trajectory) if trajectory is not None else None,
        seed=seed, scenario=request.scenario.name, objective=objective.name, objective_value=value,
        objective_history=[(planning_time, evaluations, value)] if complete and value is not None else [],
        compile_time_s=sum(p.compile_time_s for p in parts), segment_count=segments,
        segments=[p.segment_summary(i + 1) for i, p in enumerate(parts)])
