"""Solve one contact schedule: set a cached, built-once NLP up for a candidate, run Ipopt, judge it.

``solve_schedule`` is what a worker runs. Per process, one problem (derivatives, layout) is built per
``ProblemShape`` (robot, parameterisation, number of intervals, number of surfaces) and reused for every
candidate of that shape: the candidate only changes parameters (interval steps, contact-slot geometry,
goal), bounds (which constraints and forces are active) and the initial guess. Ipopt gets only the rows
the candidate bounds (``CandidateSolver``), an instance made from the problem's derivatives per row set.

Surface choice (stated, not searched): a phase may pin the surface per end-effector (fixed phases of
a scenario); otherwise an end-effector that stays in contact keeps its surface, and a new contact goes
to the allowed surface nearest to the end-effector's *reference point* at the phase start whose closest
point to it can be reached from above (``nearest_reachable``); a stance that lasts to the end takes the
surface nearest to where the final posture puts the end-effector. The reference point starts at the
end-effector's initial position, follows the base's reference motion (straight line from start to
goal), and is re-anchored onto each assigned surface.

Node counts follow the durations within a fixed total: a scenario's interval budget is
``round(duration / fixed_phase_dt)`` per fixed phase plus ``nodes_per_free_phase`` per searched phase
(the same for every candidate, hence one shape), and a candidate hands those intervals out to its
phases one at a time, each to the phase whose step is then the coarsest (at least two a phase, so a
contact has a loaded node). The steps are then nearly uniform: a 0.7 s phase no longer gets the same
six intervals as a 0.2 s one (h = 0.117 s against the paper's 0.05 s; measured: a finger 2.6 cm into a
rail between nodes).

Contacts on the nodes (first-order-hold forces): a stance covers the intervals of its phases; its
first node (touchdown) puts the point on the surface patch at rest, every stance interval keeps the
point where it was, and the force may be non-zero only on nodes inside the stance (it ramps from and to
zero over the first and last interval). Clearance: every body (end-effector points and the robot's
collision spheres) keeps out of every solid (by the bound of its rounded distance's error,
``solid_clearance_overestimate``), and above every thin surface whose patch covers its home
point (its initial position carried along the base's reference line), at the nodes and at the
interval midpoints; a limb is not kept from the surface its end-effector touches.
"""
from __future__ import annotations

import ctypes
import dataclasses
import gc
import math
import os
import statistics
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np
import pinocchio as pin

from .environment import Environment, Surface
from .errors import ErrorCode, PlanningError
from .guess import kinematic_guess, spline_motion
from .params import TaskGoal, TrajOptSettings
from .result import SolveStats, Trajectory, TrajOptResult, process_peak_rss_mb
from .robot import RobotModel, load_robot
from .schedule import ContactSchedule, Phase
from .codegen import cached_derivatives, is_cached
from .continuous import PenetrationSite, ResidualSite, continuous_check_and_sites, exceeded_limits
from .transcription import (MID_FORCE_SQUARED_ROW, PARAMETERIZATIONS, BaseParameterization, Layout, ProblemShape,
                            build_nlp, formulation_key, sizes_for, solid_clearance_overestimate)

GUARD_MARGIN = 0.05  # m: a thin surface guards its patch plus this margin
SURFACE_BLOCK = 4
SWING_HEIGHT = 0.05  # m: apex of a swinging end-effector's arc in the initial guess
POSTURE_TOLERANCE = 1e-4  # m: a final-posture contact point this close to where it must be is consistent
INF = np.inf
FULL_SHARE_CAPACITY = 2.0  # body weights: a limb that can hold this much gets a full share of the guess's load


@dataclass
class CandidateSolver:
    """Ipopt on the rows one candidate uses (``rows`` of the problem's g): a row with no finite bound is
    not given to Ipopt, which would otherwise keep it with a free slack and a multiplier in every KKT
    system (a quarter of the rows of a handrail candidate) and in its infeasibility measure."""
    rows: np.ndarray
    solver: ca.Function
    monitor: IterateMonitor
    warm: bool = False  # built with WARM_START_OPTIONS


@dataclass
class BuiltProblem:
    layout: Layout
    nlp: dict
    derivatives: dict
    options: dict  # nlpsol options but the iteration callback
    constraints: ca.Function  # every row of g at (x, p)
    build_time_s: float
    solves: int = 0  # the build time is reported with the first solve only
    # seconds per Ipopt iteration of this process's recent solves (how fast this machine runs this problem)
    iteration_seconds: list[float] = field(default_factory=list)
    current: CandidateSolver | None = None  # the last candidate's solver (its continuation and polish reuse it)

    def all_rows(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.asarray(self.constraints(x, p)).ravel()

    def record_iteration_time(self, solve_time_s: float, iterations: int) -> None:
        if iterations >= MIN_TIMED_ITERATIONS:
            self.iteration_seconds = (self.iteration_seconds + [solve_time_s / iterations])[-RECENT_SOLVES:]

    def solver_for(self, rows: np.ndarray, warm: bool = False) -> CandidateSolver:
        """The solver on these rows of g, built from the problem's derivatives (a few hundredths of a
        second) unless the last solve used the same rows and start. ``warm``: Ipopt starts from the given
        iterate and multipliers as they are (``WARM_START_OPTIONS``)."""
        if self.current is not None and np.array_equal(self.current.rows, rows) and self.current.warm == warm:
            return self.current
        self.current = None  # the previous solver's workspace goes before the next one's is allocated
        release_freed_memory()
        nlp, derivatives = restricted_to_rows(self.nlp, self.derivatives, rows, self.layout.n_g)
        monitor = IterateMonitor(self.layout.n_x, len(rows), self.layout.n_p)
        options = {**self.options, **derivatives, "iteration_callback": monitor}
        if warm:
            options["ipopt"] = {**options["ipopt"], **WARM_START_OPTIONS}
        solver = ca.nlpsol("trajopt", "ipopt", nlp, options)
        self.current = CandidateSolver(rows, solver, monitor, warm)
        return self.current


def restricted_to_rows(nlp: dict, derivatives: dict, rows: np.ndarray, n_g: int) -> tuple[dict, dict]:
    """The NLP and its derivative functions on ``rows`` of g (all of them: unchanged)."""
    if len(rows) == n_g:
        return nlp, derivatives
    x, p = nlp["x"], nlp["p"]
    selected = rows.tolist()
    g, jac = derivatives["jac_g"](x, p)
    lam_f, lam_rows = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", len(rows))
    # multipliers of the rows left out are zero
    scatter = ca.DM(ca.Sparsity.triplet(n_g, len(rows), selected, list(range(len(rows)))), 1.0)
    return {**nlp, "g": nlp["g"][selected]}, {
        "grad_f": derivatives["grad_f"],
        "jac_g": ca.Function("jac_g", [x, p], [g[selected], jac[selected, :]], ["x", "p"], ["g", "jac_g_x"]),
        "hess_lag": ca.Function("hess_lag", [x, p, lam_f, lam_rows],
                                [derivatives["hess_lag"](x, p, lam_f, ca.mtimes(scatter, lam_rows))],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])}


def solved_rows(args: dict, drop_unused: bool) -> np.ndarray:
    """Rows of g Ipopt gets for a candidate: those with a finite bound, or all."""
    if not drop_unused:
        return np.arange(len(args["lbg"]))
    return np.nonzero(np.isfinite(args["lbg"]) | np.isfinite(args["ubg"]))[0]


MIN_TIMED_ITERATIONS = 5  # fewer: dominated by the setup of the first iterations
RECENT_SOLVES = 20


def stall_time_limit(requested_s: float | None, budget: int, stall_factor: float,
                     iteration_seconds: list[float]) -> float | None:
    """The requested limit, lowered to ``stall_factor`` x the budget at the median of
    ``iteration_seconds`` (this problem's recent iteration times here), once there are any: a stalled
    solve (inertia corrections, seen at 8 s an iteration) stops early on a fast machine, and a slow
    machine still gets the whole budget."""
    if requested_s is None or not iteration_seconds:
        return requested_s
    return min(requested_s, stall_factor * budget * statistics.median(iteration_seconds))


# Rows are scaled (m, rad, body weights): a candidate whose largest violation is above this is still far
# from feasible; one below it may be converging slowly and is never cut short.
FAR_FROM_FEASIBLE = 1.0


@dataclass(frozen=True)
class ProgressCheck:
    """A candidate makes no progress when, at iterate ``iteration``, its largest violation is still far
    from feasible and above ``ratio`` x what it was ``window`` iterates earlier: it is judged there on its
    least-violated iterate (its violation count never falls below its initial guess's, so the rest of its
    budget would not change its rank)."""
    iteration: int
    window: int
    ratio: float

    def stalled(self, largest: list[float]) -> bool:
        taken = len(largest) - 1  # largest[0] is the starting point's
        return (taken == self.iteration and largest[-1] > FAR_FROM_FEASIBLE
                and largest[-1] > self.ratio * largest[-1 - self.window])


def progress_check(settings: TrajOptSettings) -> ProgressCheck | None:
    if settings.progress_check_iteration == 0:
        return None
    return ProgressCheck(settings.progress_check_iteration, settings.progress_window, settings.progress_ratio)


class IterateMonitor(ca.Callback):
    """Watches Ipopt's iterates: per-solve iteration budget (max_iter is fixed when a solver is built),
    the iterate with the fewest violations (latest on ties), and an early stop at the first feasible
    iterate, which is all the search needs to know (the polish step optimises further), an optional
    wall-clock limit (a polish that stalls in inertia corrections must not dominate a plan), and an
    optional ``ProgressCheck``."""

    def __init__(self, n_x: int, n_g: int, n_p: int) -> None:
        ca.Callback.__init__(self)
        self.sizes = {"x": n_x, "lam_x": n_x, "g": n_g, "lam_g": n_g, "p": n_p, "lam_p": n_p, "f": 1}
        self.reset(0, None, 0.0, False, None, None)
        self.construct("iterate_monitor", {})

    def reset(self, budget: int, bounds: dict | None, tolerance: float, stop_when_feasible: bool,
              time_limit_s: float | None, progress: ProgressCheck | None) -> None:
        self.budget, self.bounds, self.tolerance = budget, bounds, tolerance
        self.stop_when_feasible = stop_when_feasible
        self.deadline = None if time_limit_s is None else time.monotonic() + time_limit_s
        self.progress = progress
        self.count = 0
        self.best: dict | None = None
        self.largest: list[float] = []  # largest violation per iterate
        self.stalled = False

    def interrupt(self) -> None:
        """Stop the running solve at its next iterate (until the next ``reset``)."""
        self.deadline = float("-inf")

    @property
    def interrupted(self) -> bool:
        return self.deadline == float("-inf")

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg: list) -> list:
        self.count += 1
        values = {name: np.asarray(arg[i]).ravel() for i, name in enumerate(ca.nlpsol_out()) if name != "lam_p"}
        violations = violation_count(values["x"], values["g"], self.bounds, self.tolerance)
        if self.best is None or violations <= self.best["violations"]:
            self.best = {**values, "violations": violations, "iteration": self.count - 1}
        self.largest.append(largest_violation(values["x"], values["g"], self.bounds))
        self.stalled = self.progress is not None and self.progress.stalled(self.largest)
        # Ipopt calls back once at iteration 0, so `count - 1` iterations have been taken.
        done = (self.count - 1 >= self.budget or (self.stop_when_feasible and violations == 0) or self.stalled
                or (self.deadline is not None and time.monotonic() > self.deadline))
        return [1 if done else 0]


HARD_MAX_ITER = 3000


def interrupt_running_solves() -> None:
    """Worker-side interrupt (cancel / time limit): a running Ipopt solve stops at its next iterate and
    returns its least-violated one, through the iteration callback's wall-clock deadline."""
    for built in list(_CACHE.values()):
        if built.current is not None:
            built.current.monitor.interrupt()


def solver_options(settings: TrajOptSettings) -> dict:
    """Ipopt options fixed when a solver is built (part of the cache key)."""
    # TOCSD_IPOPT_PRINT=5 shows the iteration log (diagnosing a slow candidate)
    return {"print_level": int(os.environ.get("TOCSD_IPOPT_PRINT", "0")), "sb": "yes",
            "linear_solver": settings.linear_solver, "hessian_approximation": "exact", "max_iter": HARD_MAX_ITER,
            "tol": 1e-6, "constr_viol_tol": 1e-7,
            "mu_strategy": settings.mu_strategy, "mu_init": settings.mu_init,
            "max_hessian_perturbation": settings.max_hessian_perturbation}


# A continuation starts from an iterate of the same problem and its multipliers. Ipopt's defaults re-estimate
# the multipliers and push the start 1e-2 into the bounds at mu_init 0.1, which walked a near miss away
# from its iterate: handrails seed 7's candidate 2.3, one row short, went from inf_pr 2e-5 to 6e-2 while
# mu rose to 1e3, and was still one row short after 100 iterations.
WARM_START_OPTIONS = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9, "warm_start_bound_frac": 1e-9,
                      "warm_start_slack_bound_push": 1e-9, "warm_start_slack_bound_frac": 1e-9,
                      "warm_start_mult_bound_push": 1e-9, "mu_init": 1e-4}

# Built problems a process keeps, least recently used dropped first (with the Ipopt instance of each). A
# plan's candidates share one shape, but a long-lived worker serving other tasks (robots, phase counts,
# surface counts) would otherwise keep every problem it ever built with its solver's workspace (Talos walks of 3, 5, 7, 9, 3 phases in one process: peak
# 726 MB keeping all, 412 MB keeping one). Rebuilding from compiled derivatives takes 1-2 s for Talos.
BUILT_PROBLEMS_KEPT = 1
_CACHE: OrderedDict[tuple, BuiltProblem] = OrderedDict()


def _cache_key(shape: ProblemShape, settings: TrajOptSettings) -> tuple:
    return shape, tuple(sorted(solver_options(settings).items())), settings.compile_derivatives


def get_problem(robot: RobotModel, shape: ProblemShape, settings: TrajOptSettings) -> BuiltProblem:
    """The built problem for this shape and these solver options, built on first use in this process (the
    ``BUILT_PROBLEMS_KEPT`` most recently used stay built); ``BuiltProblem.solver_for`` gives its Ipopt."""
    key = _cache_key(shape, settings)
    cached = _CACHE.get(key)
    if cached is not None:
        _CACHE.move_to_end(key)
        return cached
    while len(_CACHE) >= BUILT_PROBLEMS_KEPT:
        _CACHE.popitem(last=False)
    start = time.perf_counter()
    nlp, derivatives, layout = build_nlp(robot, shape, cached_derivatives if settings.compile_derivatives else None)
    options = {
        "print_time": False,
        "calc_lam_p": False,  # needs derivatives of the compiled functions we do not provide
        "ipopt": solver_options(settings),
    }
    constraints = ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"]])
    built = BuiltProblem(layout, nlp, derivatives, options, constraints, time.perf_counter() - start)
    _CACHE[key] = built
    release_freed_memory()
    return built


def release_freed_memory() -> None:
    """Hand memory freed by the build back to the OS: the symbolic derivatives (about 0.5 GB for Talos)
    are garbage once compiled, but glibc keeps freed heap pages, so a worker would hold them for good
    (measured: 728 MB RSS after a handrail build, 172 MB after the trim)."""
    gc.collect()
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (AttributeError, OSError):  # not glibc: nothing to trim with
        pass


MIN_INTERVALS_PER_PHASE = 2  # a stance of one interval carries no force (it ramps from and to zero)


def _own_minimum(phase: Phase) -> int:
    """Intervals a phase's own ``max_step`` needs (0 without one)."""
    return 0 if phase.max_step is None else math.ceil(phase.duration / phase.max_step - 1e-9)


def interval_budget(schedule: ContactSchedule, settings: TrajOptSettings) -> int:
    """Intervals of the NLP for this schedule: fixed by the scenario, not by the sampled durations (a
    fixed phase adds what its ``max_step`` needs beyond its share at the fixed step)."""
    return int(sum(max(1, round(p.duration / settings.fixed_phase_dt), _own_minimum(p)) if p.fixed
                   else settings.nodes_per_free_phase for p in schedule))


def intervals_for(schedule: ContactSchedule, settings: TrajOptSettings) -> tuple[int, ...]:
    """Intervals per phase: each fixed phase with a ``max_step`` gets what that needs, and the rest of the
    budget is handed out so that the coarsest step is as fine as it can be.

    Why a phase may ask for more: the base force residual between two nodes has an odd part (peaks of
    opposite sign either side of the midpoint) that the midpoint row cannot see and that grows like h^3
    with the motion's violence. On the chimney's jump (lift-off and flight at 0.067 s steps) it reached
    0.13-0.14 m g with the midpoint within 0.09; the same two candidates with the flight and the landing
    at 0.05 s were feasible between the nodes at 0.094-0.097 m g (0.091-0.093 at 0.033 s), without a
    repair, in 102-115 iterations instead of 250-301."""
    durations = np.array([p.duration for p in schedule], float)
    total = interval_budget(schedule, settings)
    floor = MIN_INTERVALS_PER_PHASE if total >= MIN_INTERVALS_PER_PHASE * len(schedule) else 1
    counts = np.maximum(floor, [_own_minimum(p) for p in schedule])
    for _ in range(total - int(counts.sum())):
        counts[int(np.argmax(durations / counts))] += 1
    return tuple(int(c) for c in counts)


def surface_slots(environment: Environment) -> int:
    # Surface slots come in blocks of four so environments with a similar surface count share one
    # built (and compiled) problem; unused slots stay inactive.
    return SURFACE_BLOCK * math.ceil(len(environment.surfaces) / SURFACE_BLOCK)


def shape_for(robot: RobotModel, environment: Environment, schedule: ContactSchedule,
              settings: TrajOptSettings) -> ProblemShape:
    return ProblemShape(robot.name, settings.parameterization, interval_budget(schedule, settings),
                        surface_slots(environment))


def ensure_compiled(robot: RobotModel, environment: Environment, settings: TrajOptSettings,
                    on_compile: Callable[[], None] | None = None) -> bool:
    """Compile the derivatives this environment's problems use here, in the caller's process, unless this
    machine already has: a worker compiling inside a candidate runs into the candidate timeout (a fresh
    machine needs minutes of gcc for Talos), is killed and replaced, and the next one starts over. The
    per-interval functions do not depend on the number of intervals, so a one-interval problem compiles
    them; once compiled, this is a cache lookup (``codegen.cached_derivatives``). ``on_compile`` is called
    before a compile starts (progress reports say so). True if it compiled."""
    if not settings.compile_derivatives:
        return False
    shape = ProblemShape(robot.name, settings.parameterization, 1, surface_slots(environment))
    if is_cached(formulation_key(robot, sizes_for(robot, shape), PARAMETERIZATIONS[shape.parameterization])):
        return False
    if on_compile is not None:
        on_compile()
    build_nlp(robot, shape, cached_derivatives)
    release_freed_memory()
    return True


def assign_surfaces(robot: RobotModel, environment: Environment, schedule: ContactSchedule,
                    displacement: np.ndarray, start_q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Surface index per (phase, end-effector) (-1 where free) and the contact point aimed at
    (the reference point projected onto the surface; NaN where free), for the initial guess. The
    reference points start where the end-effectors are at ``start_q`` (None: the reference posture)."""
    names = robot.ee_names
    total = sum(p.duration for p in schedule)

    def base_ref(time_s: float) -> np.ndarray:
        return displacement * min(time_s / total, 1.0)

    if start_q is None:
        ee_initial, roots_initial = robot.reference_ee_positions, robot.reference_limb_roots
    else:
        ee_initial = np.array([m.translation for m in robot.frame_placements(start_q)])
        roots_initial = robot.limb_roots(start_q)
    anchors = [(0.0, ee_initial[i].copy()) for i in range(len(names))]
    reach = np.linalg.norm(ee_initial - roots_initial, axis=1)
    final_stance = [_final_stance_start(schedule, name) for name in names]
    assignment = -np.ones((len(schedule), len(names)), dtype=int)
    targets = np.full((len(schedule), len(names), 3), np.nan)
    t = 0.0
    for j, phase in enumerate(schedule):
        for i, name in enumerate(names):
            if name not in phase.contacts:
                continue
            t_anchor, anchor = anchors[i]
            point = anchor + base_ref(t) - base_ref(t_anchor)
            allowed = environment.allowed_for(name)
            if name in phase.surfaces:
                s = [k for k, srf in enumerate(environment.surfaces) if srf.name == phase.surfaces[name]]
                if not s:
                    raise PlanningError(ErrorCode.INVALID_REQUEST, f"phase {j} pins {name} to unknown surface "
                                        f"{phase.surfaces[name]!r}; surfaces: {[x.name for x in environment.surfaces]}")
                if s[0] not in allowed:
                    raise PlanningError(ErrorCode.INVALID_REQUEST,
                                        f"phase {j} pins {name} to surface {phase.surfaces[name]!r}, which it may "
                                        "not touch")
                chosen = s[0]
            elif j > 0 and assignment[j - 1, i] >= 0:
                chosen = assignment[j - 1, i]  # a continuing contact keeps its surface
            else:
                if not allowed:
                    raise PlanningError(ErrorCode.INVALID_REQUEST,
                                        f"{name} is in contact in phase {j} but no surface allows it")
                # a stance that lasts to the end is where the motion ends: its surface is the one there (the
                # guess still aims at the reference point, projected onto it: moving the target there as
                # well made make plan's handrail candidate infeasible)
                final = 0 < j == final_stance[i]
                choice_point = ee_initial[i] + displacement if final else point
                root = roots_initial[i] + (displacement if final else base_ref(t))
                chosen = nearest_reachable(environment, allowed, choice_point, root, robot.limb_lengths[i])
            assignment[j, i] = chosen
            if j == 0 or assignment[j - 1, i] != chosen:
                root = roots_initial[i] + base_ref(t)
                anchors[i] = (t, within_reach(environment.surfaces[chosen], point, root, reach[i],
                                              robot.limb_lengths[i]))
            targets[j, i] = anchors[i][1]
        t += phase.duration
    return assignment, targets


def within_reach(surface: Surface, point: np.ndarray, root: np.ndarray, reach: float,
                 length: float) -> np.ndarray:
    """The contact target for an end-effector aimed at ``point``: its projection onto the surface, or, if
    that is beyond the limb's ``length`` from its ``root``, moved towards the projection of the root until
    the root is within ``reach`` (its distance in the reference posture), or as near as the surface allows.

    The projection alone put Talos's feet on the chimney's walls at their standing height, 0.86 m from
    the hips (beyond the straight leg's 0.81 m, at the hip roll limit); a bent limb can also push."""
    aimed, nearest = surface.project(point), surface.project(root)
    if np.linalg.norm(aimed - root) <= length:
        return aimed
    if np.linalg.norm(nearest - root) >= reach:
        return nearest
    # |aimed + s (nearest - aimed) - root| = reach for s in (0, 1): the root side of the quadratic
    step, offset = nearest - aimed, aimed - root
    a, b, c = step @ step, 2.0 * step @ offset, offset @ offset - reach ** 2
    s = (-b - np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return aimed + s * step


def _final_stance_start(schedule: ContactSchedule, name: str) -> int | None:
    """The first phase of the stance of ``name`` that lasts to the end of the schedule (None: it ends free)."""
    start = None
    for j in range(len(schedule) - 1, -1, -1):
        if name not in schedule[j].contacts:
            break
        start = j
    return start


APPROACH_PROBE = 0.01  # m: a contact is approached along its surface's normal; this far above it must be free


def nearest_reachable(environment: Environment, allowed: list[int], point: np.ndarray, root: np.ndarray,
                      reach: float) -> int:
    """The allowed surface nearest to ``point`` whose closest point to it can be reached: the point
    ``APPROACH_PROBE`` above it (along the surface's normal) is not inside another solid, and the surface
    is within ``reach`` of the limb's ``root`` (its length, ``RobotModel.limb_lengths``).

    Without the reach a foot at the end of a 0.3 m climb between two walls took the ground, 0.3 m below
    its reference point (the walls were 0.42 m beside it) and 1.05 m below its hip.

    Without the second condition a foot reaching a step's top from below (its reference point rises
    with the base, which takes the whole motion to climb) takes the ground under the step (where the
    step's bottom face lies on the ground), and every later stance of that foot starts from there
    (measured: go2_step ended every candidate with all four feet on the ground, against a goal on the
    step). The nearest allowed surface when none qualifies: the candidate's rows then say what is wrong."""
    ranked = sorted(allowed, key=lambda k: environment.surfaces[k].distance(point))

    def reachable(k: int) -> bool:
        surface = environment.surfaces[k]
        probe = surface.project(point) + APPROACH_PROBE * surface.normal
        return surface.distance(root) <= reach and all(
            float(other.signed_distance(probe)) >= 0.0
            for m, other in enumerate(environment.surfaces) if m != k and other.is_solid)

    return next((k for k in ranked if reachable(k)), ranked[0])


def start_configuration(goal: TaskGoal) -> np.ndarray | None:
    """The goal's own start configuration (None: the reference posture, placed by ``initial_configuration``)."""
    return None if goal.start is None else np.asarray(goal.start.q, float)


def initial_configuration(robot: RobotModel, environment: Environment, assignment: np.ndarray,
                          start_q: np.ndarray | None = None) -> np.ndarray:
    """``start_q`` when a plan has its own start, else the reference posture moved so the first phase's
    contacts rest on their surfaces on average."""
    if start_q is not None:
        return start_q.copy()
    q0 = robot.reference_q.copy()
    placements = robot.frame_placements(q0)
    offsets = [environment.surfaces[s].normal * (environment.surfaces[s].local_coordinates(
        placements[i].translation)[2]) for i, s in enumerate(assignment[0]) if s >= 0]
    if offsets:
        q0[0:3] -= np.mean(offsets, axis=0)
    return q0


@dataclass
class CandidateNodes:
    """What a candidate's schedule means on the NLP's nodes and intervals.

    A node belongs to a stance when an adjacent interval is in contact: the touchdown and lift-off
    nodes carry the contact geometry, but with first-order-hold forces their force must be zero (the
    force ramps up over the first stance interval and down over the last)."""
    times: np.ndarray  # (K+1,)
    dt: np.ndarray  # (K,) step of each interval
    interval_phase: np.ndarray  # (K,) phase of each interval
    interval_surface: np.ndarray  # (K, E) surface index per interval, -1 = free
    node_surface: np.ndarray  # (K+1, E) surface index per node, -1 = free
    targets: np.ndarray  # (n_phases, E, 3) contact points aimed at by the initial guess
    q0: np.ndarray  # initial configuration
    q_final: np.ndarray  # the full-posture goal's configuration: q0's base moved by the goal, reference joints
    displacement: np.ndarray  # goal displacement of the base
    home: np.ndarray  # (K+1, B, 3) body home points (reference posture along the base line)
    home_mid: np.ndarray  # (K, B, 3) the same at interval midpoints
    initial_points: np.ndarray  # (P, 3) contact points at q0
    final_points: np.ndarray  # (P, 3) the same at the full-posture goal's configuration
    owner: np.ndarray  # (P,) end-effector of each contact point

    def per_point(self, mask: np.ndarray) -> np.ndarray:
        """A (nodes or intervals, E) array taken per contact point: (.., P)."""
        return mask[:, self.owner]

    @property
    def in_contact(self) -> np.ndarray:
        return self.node_surface >= 0

    @property
    def sticking(self) -> np.ndarray:
        """(K, E): the interval is a stance on one surface from its first node to its last."""
        s = self.interval_surface
        return (s >= 0) & (self.node_surface[:-1] == s) & (self.node_surface[1:] == s)

    @property
    def onset(self) -> np.ndarray:
        """(K+1, E): a node where a contact begins (not carried over from the previous interval)."""
        carried = np.zeros_like(self.in_contact)
        carried[1:] = self.sticking
        return self.in_contact & ~carried

    @property
    def lift_off(self) -> np.ndarray:
        """(K+1, E): the last node of a stance that ends before the last node."""
        out = np.zeros_like(self.in_contact)
        out[1:-1] = self.sticking[:-1] & ~self.sticking[1:]
        return out

    @property
    def force_free(self) -> np.ndarray:
        """(K+1, E): nodes whose force may be non-zero: every adjacent interval is a stance."""
        stance = self.sticking
        free = self.in_contact.copy()
        free[:-1] &= stance
        free[1:] &= stance
        return free

    @property
    def posture(self) -> np.ndarray:
        """(nj,) the joints' reference: posture cost and full-posture goal."""
        return self.q_final[7:]

    @property
    def initial_rotation(self) -> np.ndarray:
        return pin.Quaternion(self.q0[3:7]).toRotationMatrix()


def _node_grid(schedule: ContactSchedule, counts: tuple[int, ...]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interval steps, node times, the phase each node starts (the last node: the last phase) and each
    phase's start time."""
    interval_phase = np.repeat(np.arange(len(schedule)), counts)
    durations = np.array([p.duration for p in schedule])
    dt = (durations / np.array(counts))[interval_phase]
    return (dt, np.concatenate([[0.0], np.cumsum(dt)]), np.append(interval_phase, len(schedule) - 1),
            np.concatenate([[0.0], np.cumsum(durations)[:-1]]))


def candidate_nodes(robot: RobotModel, environment: Environment, goal: TaskGoal, schedule: ContactSchedule,
                    counts: tuple[int, ...]) -> CandidateNodes:
    dt, times, node_phase, _ = _node_grid(schedule, counts)
    interval_phase = node_phase[:-1]
    displacement = np.asarray(goal.base_displacement, float)
    start_q = start_configuration(goal)
    assignment, targets = assign_surfaces(robot, environment, schedule, displacement, start_q)
    q0 = initial_configuration(robot, environment, assignment, start_q)
    interval_surface = assignment[interval_phase]
    node_surface = np.vstack([interval_surface, interval_surface[-1:]])
    node_surface[1:] = np.where(node_surface[1:] >= 0, node_surface[1:], interval_surface)
    bodies0 = robot.body_positions(q0)
    fraction = times / times[-1]
    home = bodies0[None] + fraction[:, None, None] * displacement
    home_mid = bodies0[None] + (0.5 * (fraction[:-1] + fraction[1:]))[:, None, None] * displacement
    q_final = q0.copy()
    q_final[0:3] += displacement
    q_final[7:] = robot.reference_q[7:]
    n_points = len(robot.contact_points)
    return CandidateNodes(times, dt, interval_phase, interval_surface, node_surface, targets, q0, q_final,
                          displacement, home, home_mid,
                          bodies0[:n_points], robot.body_positions(q_final)[:n_points], robot.point_owner)


def variable_bounds(robot: RobotModel, goal: TaskGoal, layout: Layout, base_par: BaseParameterization,
                    nodes: CandidateNodes) -> tuple[np.ndarray, np.ndarray]:
    """Limits, the fixed initial state, the goal posture, zero end velocity (and acceleration, for a hand-off),
    zero force off stance; a goal's own start fixes the first node's acceleration and forces too
    (``StartState``)."""
    lbx, ubx = np.full(layout.n_x, -INF), np.full(layout.n_x, INF)
    q0 = nodes.q0
    lbx[layout.base[0]] = ubx[layout.base[0]] = base_par.variables(nodes.initial_rotation, q0[0:3])
    lbx[layout.joints], ubx[layout.joints] = robot.q_lower[7:], robot.q_upper[7:]
    lbx[layout.joints[0]] = ubx[layout.joints[0]] = q0[7:]
    if goal.constrain_full_posture:
        lbx[layout.joints[-1]] = ubx[layout.joints[-1]] = nodes.posture
    v_lim = robot.v_limit[6:]
    lbx[layout.velocity[:, 6:]], ubx[layout.velocity[:, 6:]] = -v_lim, v_lim
    lbx[layout.velocity[0]] = ubx[layout.velocity[0]] = 0.0
    lbx[layout.velocity[-1]] = ubx[layout.velocity[-1]] = 0.0
    zero_force = ~nodes.per_point(nodes.force_free)
    lbx[layout.force[zero_force]] = ubx[layout.force[zero_force]] = 0.0
    if goal.hand_off:  # at rest: what the next plan starts from holds still
        lbx[layout.acceleration[-1]] = ubx[layout.acceleration[-1]] = 0.0
    if goal.start is not None:
        lbx[layout.acceleration[0]] = ubx[layout.acceleration[0]] = goal.start.a
        forces = np.reshape(goal.start.forces, layout.force[0].shape) / (robot.mass * robot.gravity)
        lbx[layout.force[0]] = ubx[layout.force[0]] = forces
    return lbx, ubx


def held_rows(robot: RobotModel) -> list[list[int]]:
    """Per contact point, its stick and at-rest rows a stance holds (``transcription``: a line's second
    point has its component along the line last, implied by the first point)."""
    return [[0, 1, 2] if p.along < 0 else [0, 1] for p in robot.contact_points]


def clearance_active(robot: RobotModel, environment: Environment, home: np.ndarray,
                      touching: np.ndarray) -> np.ndarray:
    """(B, S) pairs kept apart: every body against every solid, and against a thin surface whose patch
    covers the body's home point; never a limb against the surface its end-effector touches."""
    n_s = len(environment.surfaces)
    active = np.zeros((len(home), n_s), dtype=bool)
    for b, owner in enumerate(robot.body_owner):
        for k, srf in enumerate(environment.surfaces):
            if owner >= 0 and touching[owner, k]:
                continue
            active[b, k] = srf.is_solid or srf.covers(home[b], GUARD_MARGIN)
    return active


def constraint_bounds(robot: RobotModel, environment: Environment, goal: TaskGoal, layout: Layout,
                      nodes: CandidateNodes, midpoint_wrench_band: float,
                      clearance_margins: tuple[PenetrationSite, ...] = (),
                      midpoint_force_bands: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which rows a candidate uses (the others get infinite bounds) and their bounds, family by family;
    ``clearance_margins``: see ``margin_rows``; ``midpoint_force_bands``: the force's band per interval
    (``midpoint_bands``; default ``midpoint_wrench_band``, which always bounds the moment components)."""
    rows = layout.rows
    lbg, ubg = np.full(layout.n_g, -INF), np.full(layout.n_g, INF)
    n_s = len(environment.surfaces)

    def equal(index: np.ndarray) -> None:
        lbg[index] = ubg[index] = 0.0

    equal(rows["integration"])
    equal(rows["base_wrench"])
    if goal.start is not None:  # node 0 fixed whole: its rows are constant, held by the plan it continues
        lbg[rows["base_wrench"][0]], ubg[rows["base_wrench"][0]] = -INF, INF
    mid_force = rows["base_wrench_mid"][:, MID_FORCE_SQUARED_ROW]
    mid_moment = np.delete(rows["base_wrench_mid"], MID_FORCE_SQUARED_ROW, axis=1)
    force_band = midpoint_wrench_band if midpoint_force_bands is None else midpoint_force_bands
    ubg[mid_force] = np.broadcast_to(force_band, mid_force.shape) ** 2  # the row is |f|^2
    lbg[mid_moment], ubg[mid_moment] = -midpoint_wrench_band, midpoint_wrench_band
    speed_limited = np.isfinite(robot.v_limit[6:])
    lbg[rows["velocity_between"][:, speed_limited]], ubg[rows["velocity_between"][:, speed_limited]] = -1.0, 1.0
    ranged = rows["position_between"][:, :, robot.joint_range_limited]
    lbg[ranged], ubg[ranged] = -1.0, 1.0
    limited = np.isfinite(robot.effort_limit[6:])
    lbg[rows["effort"][:, limited]], ubg[rows["effort"][:, limited]] = -1.0, 1.0
    cone = rows["cone"][nodes.per_point(nodes.force_free)]  # (n_active, 5)
    lbg[cone[:, 0]], ubg[cone[:, 0]] = 0.0, INF
    ubg[cone[:, 1:]] = 0.0
    held = held_rows(robot)
    sticking = nodes.per_point(nodes.sticking)
    for p in range(len(nodes.owner)):
        equal(rows["stick"][sticking[:, p], p][:, held[p]])
    # Node 0 is fixed by bounds: rows of x_0 alone would be constant (a rank-deficient Jacobian).
    onset = nodes.per_point(nodes.onset)
    onset[0] = False
    for k, p in zip(*np.nonzero(onset)):
        srf = environment.surfaces[nodes.node_surface[k, nodes.owner[p]]]
        slot = rows["slot"][k, p]
        equal(slot[0])
        lbg[slot[1]], ubg[slot[1]] = -srf.half_length_u, srf.half_length_u
        lbg[slot[2]], ubg[slot[2]] = -srf.half_length_v, srf.half_length_v
        equal(rows["touchdown"][k, p, held[p]])  # no impact: the point arrives at rest
    # ... and leaves at rest: held at the nodes only, a point that lifts off with some speed slides out
    # and back within the stance's last interval (measured: 1.1 cm on a handrail walk). The last node
    # is at rest by its velocity bounds already.
    for k, p in zip(*np.nonzero(nodes.per_point(nodes.lift_off))):
        equal(rows["touchdown"][k, p, held[p]])
    touching_node = nodes.node_surface[:, :, None] == np.arange(n_s)  # (K+1, E, S)
    # A solid's rounded distance reads clear a fraction of a millimetre inside it: keep bodies that far out.
    clear_of = np.array([solid_clearance_overestimate([s.half_length_u, s.half_length_v, 0.5 * s.thickness])
                         if s.is_solid else 0.0 for s in environment.surfaces])
    for k in range(1, len(nodes.times)):
        active = clearance_active(robot, environment, nodes.home[k], touching_node[k])
        lbg[rows["clearance"][k, :, :n_s]] = np.where(active, clear_of, -INF)
    for k in range(len(nodes.times) - 1):
        active = clearance_active(robot, environment, nodes.home_mid[k], touching_node[k] | touching_node[k + 1])
        lbg[rows["clearance_mid"][k, :, :n_s]] = np.where(active, clear_of, -INF)
    for row, margin in margin_rows(rows, clearance_margins).items():
        lbg[row] += margin  # an inactive row stays at -inf
    equal(rows["goal_position"])
    if goal.constrain_full_posture or goal.hand_off:
        equal(rows["goal_rotation"])
    if goal.constrain_full_posture:
        _drop_rows_implied_by_final_posture(environment, nodes, rows, lbg, ubg)
    return lbg, ubg


SITE_DEPTH_SHARE = 0.5  # sites deeper than this share of the penetration limit get a margin
SITE_MARGIN_M = 0.002  # beyond a site's depth: the re-solved motion moves a little too


def margin_rows(rows: dict[str, np.ndarray], sites: tuple[PenetrationSite, ...]) -> dict[int, float]:
    """Clearance rows raised around the places where the motion went into a surface between the nodes.

    The clearance rows hold a body out at its interval's nodes and midpoint only; a body that passes a
    solid's edge fast cuts into it between them (measured: a Go2 foot 3 cm into a step at a fifth of an
    interval). Each site's two nodes and midpoint keep that body that much farther from that surface
    (its depth plus ``SITE_MARGIN_M``), which lifts the path between them by about as much, and leaves
    every other row as it was. A site found again after its margin (a later check) adds to it; where two
    places share a node row, the larger margin holds."""
    per_place: dict[tuple[int, int, int], float] = {}
    for site in sites:
        place = (site.interval, site.body, site.surface)
        per_place[place] = per_place.get(place, 0.0) + site.depth + SITE_MARGIN_M
    margin: dict[int, float] = {}
    for (interval, body, surface), amount in per_place.items():
        for row in (rows["clearance"][interval, body, surface], rows["clearance"][interval + 1, body, surface],
                    rows["clearance_mid"][interval, body, surface]):
            margin[int(row)] = max(margin.get(int(row), 0.0), amount)
    return margin


def _drop_rows_implied_by_final_posture(environment: Environment, nodes: CandidateNodes, rows: dict[str, np.ndarray],
                                        lbg: np.ndarray, ubg: np.ndarray) -> None:
    """A full-posture goal fixes the last configuration, so the contact point of a stance that lasts to
    the end is fixed too: where the goal already puts it on its surface (or, for a stance held from the
    start, where it started), the stance's own row fixing that is redundant and would make the
    constraint Jacobian rank-deficient. Dropped: the plane row at the stance's onset, or the last
    interval's stick rows. An inconsistent goal keeps all rows (the candidate is then infeasible)."""
    last = len(nodes.times) - 1
    final_points = nodes.final_points
    for p, i in enumerate(nodes.owner):
        if not nodes.in_contact[last, i]:
            continue
        onset = int(np.nonzero(nodes.onset[:, i])[0].max())
        if onset == 0:
            if np.linalg.norm(final_points[p] - nodes.initial_points[p]) <= POSTURE_TOLERANCE:
                lbg[rows["stick"][last - 1, p]], ubg[rows["stick"][last - 1, p]] = -INF, INF
            continue
        srf = environment.surfaces[nodes.node_surface[last, i]]
        if abs(srf.local_coordinates(final_points[p])[2]) <= POSTURE_TOLERANCE:
            lbg[rows["slot"][onset, p, 0]], ubg[rows["slot"][onset, p, 0]] = -INF, INF


def surface_values(surface: Surface) -> np.ndarray:
    return np.concatenate([surface.origin, surface.normal, surface.axis_u,
                           [surface.half_length_u, surface.half_length_v, surface.thickness,
                            1.0 if surface.is_solid else 0.0]])


def slot_values(srf: Surface) -> np.ndarray:
    """A contact slot's ``N_SLOT`` parameters for a surface (its in-stance flag 0)."""
    return np.concatenate([srf.origin, srf.normal, srf.axis_u, srf.axis_v, [srf.friction, 0.0]])


def parameters(environment: Environment, settings: TrajOptSettings, layout: Layout, shape: ProblemShape,
               nodes: CandidateNodes) -> np.ndarray:
    """Phase steps, contact-slot and surface geometry, goal, posture reference, cost weights."""
    p = np.zeros(layout.n_p)
    p[layout.p_dt] = nodes.dt
    slots = np.array([slot_values(s) for s in environment.surfaces])
    # inactive slots get a valid, unused geometry (surface 0)
    p[layout.p_slot] = slots[np.maximum(nodes.per_point(nodes.node_surface), 0)]
    p[layout.p_slot[..., 13]] = nodes.per_point(nodes.in_contact)
    surface_rows = np.array([surface_values(s) for s in environment.surfaces])
    padding = np.tile(surface_rows[:1], (shape.n_surfaces - len(surface_rows), 1))
    p[layout.p_surface] = np.vstack([surface_rows, padding])
    goal_position = nodes.q0[0:3] + nodes.displacement
    p[layout.p_goal] = np.concatenate([goal_position, nodes.initial_rotation.ravel(order="F")])
    p[layout.p_reference_joints] = nodes.posture
    p[layout.p_weights] = [settings.weight_acceleration, settings.weight_force, settings.weight_posture,
                           settings.weight_base_velocity, settings.weight_control_rate,
                           settings.weight_stance_velocity]
    return p


def setup_candidate(robot: RobotModel, environment: Environment, goal: TaskGoal, schedule: ContactSchedule,
                    settings: TrajOptSettings, layout: Layout, shape: ProblemShape,
                    warm_start: dict | None = None, clearance_margins: tuple[PenetrationSite, ...] = (),
                    residual_sites: tuple[ResidualSite, ...] = ()) -> dict:
    """Parameters, bounds and initial guess of one candidate, plus what extraction needs."""
    base_par = PARAMETERIZATIONS[shape.parameterization]
    nodes = candidate_nodes(robot, environment, goal, schedule, intervals_for(schedule, settings))
    lbx, ubx = variable_bounds(robot, goal, layout, base_par, nodes)
    lbg, ubg = constraint_bounds(robot, environment, goal, layout, nodes, settings.midpoint_wrench_band,
                                 clearance_margins, midpoint_bands(settings, shape.n_intervals, residual_sites))
    args = {"p": parameters(environment, settings, layout, shape, nodes), "lbx": lbx, "ubx": ubx,
            "lbg": lbg, "ubg": ubg}
    if warm_start is not None and warm_start.get("retimed_from") is not None and warm_start.get("x") is not None:
        warm_start = {"x": retimed_variables(layout, warm_start["x"], warm_start["retimed_from"], schedule, settings)}
    if warm_start is not None and warm_start.get("x") is not None and len(warm_start["x"]) == layout.n_x:
        args["x0"] = np.clip(warm_start["x"], lbx, ubx)
        if warm_start.get("lam_x") is not None and warm_start.get("lam_g") is not None:
            args.update(lam_x0=warm_start["lam_x"], lam_g0=warm_start["lam_g"])
    else:
        q_final = nodes.q_final if goal.constrain_full_posture else None
        base_line = nodes.q0[0:3] + np.outer(nodes.times / nodes.times[-1], nodes.displacement)
        configurations = kinematic_guess(robot, nodes.q0, base_line, node_targets(environment, nodes), q_final)
        args["x0"] = np.clip(initial_guess(environment, layout, base_par, robot, configurations, nodes), lbx, ubx)
    return {"args": args, "nodes": nodes}


def retimed_variables(layout: Layout, x: np.ndarray, solved: ContactSchedule, schedule: ContactSchedule,
                      settings: TrajOptSettings) -> np.ndarray:
    """The solution ``x`` of ``solved`` carried onto ``schedule`` (the same phases with other durations), as
    an initial guess: the same path run at each phase's new pace. A node sits at the same fraction of its
    phase as the solved instant it copies; configurations and forces are interpolated there, velocities
    scale with old/new phase duration and accelerations with its square. Only the node counts of one
    problem shape are needed, so the phases may get their intervals differently."""
    if [p.contacts for p in solved] != [p.contacts for p in schedule] or len(x) != layout.n_x:
        raise ValueError("a solution is retimed onto the same phases of the same problem shape only")
    _, old_times, _, old_start = _node_grid(solved, intervals_for(solved, settings))
    _, new_times, new_phase, new_start = _node_grid(schedule, intervals_for(schedule, settings))
    pace = np.array([a.duration / b.duration for a, b in zip(solved, schedule)])[new_phase]
    at = np.clip(old_start[new_phase] + (new_times - new_start[new_phase]) * pace, 0.0, old_times[-1])
    after = np.clip(np.searchsorted(old_times, at, side="right"), 1, len(old_times) - 1)
    w = ((at - old_times[after - 1]) / (old_times[after] - old_times[after - 1]))[:, None]

    def interpolated(block: np.ndarray) -> np.ndarray:
        rows = x[block.reshape(len(old_times), -1)]
        return (1.0 - w) * rows[after - 1] + w * rows[after]

    out = x.copy()
    for block in (layout.base, layout.joints, layout.force):
        out[block.reshape(len(new_times), -1)] = interpolated(block)
    out[layout.velocity] = interpolated(layout.velocity) * pace[:, None]
    out[layout.acceleration] = interpolated(layout.acceleration) * pace[:, None] ** 2
    return out


def node_targets(environment: Environment, nodes: CandidateNodes) -> np.ndarray:
    """(K+1, E, 3) where the initial guess puts each end-effector: on its stance's contact point, and on
    an arc between the lift-off point and the next contact point while it swings (NaN: before its
    first and after its last contact)."""
    n_nodes, n_ee = nodes.node_surface.shape
    out = np.full((n_nodes, n_ee, 3), np.nan)
    phase = np.append(nodes.interval_phase, nodes.interval_phase[-1])
    for i in range(n_ee):
        stance = nodes.in_contact[:, i]
        for k in np.nonzero(stance)[0]:
            j = phase[k] if k < n_nodes - 1 and nodes.interval_surface[k, i] >= 0 else phase[k - 1]
            out[k, i] = nodes.targets[j, i]
        contact_nodes = np.nonzero(stance)[0]
        for a, b in zip(contact_nodes[:-1], contact_nodes[1:]):
            if b == a + 1:
                continue
            up = environment.surfaces[nodes.node_surface[b, i]].normal
            for k in range(a + 1, b):
                s = (nodes.times[k] - nodes.times[a]) / (nodes.times[b] - nodes.times[a])
                out[k, i] = out[a, i] + s * (out[b, i] - out[a, i]) + SWING_HEIGHT * math.sin(math.pi * s) * up
    return out


def initial_guess(environment: Environment, layout: Layout, base_par: BaseParameterization, robot: RobotModel,
                  configurations: np.ndarray, nodes: CandidateNodes) -> np.ndarray:
    """Variables from guessed configurations; the weight is shared by the loaded contacts of each node,
    with enough normal force to sit inside each friction cone (walls carry weight by friction), each
    contact's share in proportion to the force its limb can hold there (``RobotModel.force_capacity``):
    an equal share put 0.8 body weights on a Talos hand on a chimney wall, 12-24x its shoulder's
    effort limit, and Ipopt then spent its budget on torques, not on the motion."""
    x0 = np.zeros(layout.n_x)
    velocity, acceleration = spline_motion(robot, configurations, nodes.times)
    for k, q in enumerate(configurations):
        rotation = pin.Quaternion(q[3:7]).toRotationMatrix()
        x0[layout.base[k]] = base_par.variables(rotation, q[0:3])
        x0[layout.joints[k]] = q[7:]
        x0[layout.velocity[k]] = velocity[k]
    x0[layout.acceleration] = acceleration
    up = np.array([0.0, 0.0, 1.0])
    weight = robot.mass * robot.gravity
    for k in range(len(nodes.times)):
        lifting = {}  # per loaded contact: the force (in body weights) that lifts one body weight
        for i in np.nonzero(nodes.force_free[k])[0]:
            srf = environment.surfaces[nodes.node_surface[k, i]]
            tangential = np.linalg.norm(up - (up @ srf.normal) * srf.normal)
            lifting[i] = up + srf.normal * 1.2 * tangential / srf.friction
        if not lifting:
            continue
        length = {i: np.linalg.norm(f) for i, f in lifting.items()}
        capacity = robot.force_capacity(configurations[k], {i: f / length[i] for i, f in lifting.items()})
        # how many such forces the limb holds; an unlimited limb counts as strong as FULL_SHARE_CAPACITY
        share = {i: min(capacity[i] / (weight * length[i]), FULL_SHARE_CAPACITY) for i in lifting}
        total = sum(share.values())
        for i, force in lifting.items():
            points = np.nonzero(nodes.owner == i)[0]  # a line contact's two points share its force
            x0[layout.force[k, points]] = force * (share[i] / total if total > 0 else 1.0 / len(lifting)) / len(points)
    return x0


def count_violations(x: np.ndarray, g: np.ndarray, args: dict, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Masks of violated variable bounds and constraints (outside [lb - tol, ub + tol]); NaN is violated."""
    def outside(value: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return ~((value >= lo - tolerance) & (value <= hi + tolerance))

    return outside(x, args["lbx"], args["ubx"]), outside(g, args["lbg"], args["ubg"])


def violation_count(x: np.ndarray, g: np.ndarray, args: dict, tolerance: float) -> int:
    return sum(int(np.count_nonzero(mask)) for mask in count_violations(x, g, args, tolerance))


def largest_violation(x: np.ndarray, g: np.ndarray, args: dict) -> float:
    """The largest distance of a variable or constraint outside its bounds (scaled units; NaN: inf)."""
    def excess(value: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        outside = np.fmax(np.fmax(lo - value, value - hi), 0.0)
        return float(np.inf if np.isnan(value).any() else outside.max(initial=0.0))

    return max(excess(x, args["lbx"], args["ubx"]), excess(g, args["lbg"], args["ubg"]))


def _violated_groups(layout: Layout, g_mask: np.ndarray, x_mask: np.ndarray) -> dict[str, int]:
    groups = {name: int(np.count_nonzero(g_mask[index])) for name, index in layout.rows.items()}
    groups["variable_bounds"] = int(np.count_nonzero(x_mask))
    return {k: v for k, v in groups.items() if v}


def extract_trajectory(robot: RobotModel, environment: Environment, schedule: ContactSchedule, layout: Layout,
                       base_par: BaseParameterization, x: np.ndarray, g: np.ndarray,
                       nodes: CandidateNodes) -> Trajectory:
    n_nodes = len(nodes.times)
    q = np.zeros((n_nodes, robot.model.nq))
    for k in range(n_nodes):
        q[k, 0:3], q[k, 3:7] = base_par.position_quaternion(x[layout.base[k]])
        q[k, 7:] = x[layout.joints[k]]
    weight = robot.mass * robot.gravity
    effort = np.where(np.isfinite(robot.effort_limit[6:]), robot.effort_limit[6:], 1.0)
    tau = np.concatenate([g[layout.rows["base_wrench"]] * weight, g[layout.rows["effort"]] * effort], axis=1)
    return Trajectory(times=nodes.times, q=q, v=x[layout.velocity], a=x[layout.acceleration],
                      forces=x[layout.force] * weight, tau=tau, contact=nodes.in_contact,
                      surface=nodes.node_surface, joint_names=list(robot.joint_names),
                      end_effectors=robot.ee_names, surface_names=[s.name for s in environment.surfaces],
                      schedule=tuple(schedule), control_interpolation="first_order_hold",
                      force_frames=robot.point_frames, force_owner=robot.point_owner.tolist())


def solve_schedule(environment: Environment, goal: TaskGoal, schedule: ContactSchedule,
                   settings: TrajOptSettings, robot_name: str | None = None, max_iterations: int | None = None,
                   warm_start: dict | None = None, penalty: float = -10.0,
                   stop_when_feasible: bool = True, time_limit_s: float | None = None,
                   clearance_margins: tuple[PenetrationSite, ...] = (),
                   residual_sites: tuple[ResidualSite, ...] = (), repairs: int = 0) -> TrajOptResult:
    """Run the TO on one schedule with an iteration budget; fitness = penalty x violations.

    By default the solve stops at the first feasible iterate (the search's verdict); pass
    ``stop_when_feasible=False`` to let Ipopt converge (polishing, tests of optimality). ``time_limit_s``
    stops the solve between iterations; the iterate with the fewest violations is returned.
    ``clearance_margins``: places kept farther from a surface (``margin_rows``); ``residual_sites``:
    intervals whose midpoint band is tightened (``midpoint_bands``). ``repairs``: how many
    more times a solve to convergence (``stop_when_feasible=False``) whose motion fails the check between
    the nodes is continued (a search's solve gets ``REPAIR_ROUNDS`` of them)."""
    robot = load_robot(robot_name)
    shape = shape_for(robot, environment, schedule, settings)
    problem = get_problem(robot, shape, settings)
    start = time.perf_counter()
    setup = setup_candidate(robot, environment, goal, schedule, settings, problem.layout, shape, warm_start,
                            clearance_margins, residual_sites)
    args = setup["args"]
    candidate = problem.solver_for(solved_rows(args, settings.drop_unused_rows), warm="lam_g0" in args)
    setup_time = time.perf_counter() - start
    budget = settings.max_solver_iterations if max_iterations is None else max_iterations
    requested_limit_s = time_limit_s
    time_limit_s = stall_time_limit(time_limit_s, budget, settings.candidate_stall_factor,
                                    problem.iteration_seconds)
    # the search's verdict on a fresh candidate: a continuation or polish starts from an iterate that has
    # already shown its progress, and a solve to convergence is not asked whether it gets feasible
    progress = progress_check(settings) if warm_start is None and stop_when_feasible else None
    rows = candidate.rows
    solver_args = {**args, "lbg": args["lbg"][rows], "ubg": args["ubg"][rows]}
    if candidate.warm:
        solver_args["lam_g0"] = args["lam_g0"][rows]
    candidate.monitor.reset(budget, solver_args, settings.violation_tolerance, stop_when_feasible, time_limit_s,
                            progress)
    start = time.perf_counter()
    sol = candidate.solver(**solver_args)
    first_solve = problem.solves == 0
    problem.solves += 1
    solve_time = time.perf_counter() - start
    stats = candidate.solver.stats()
    problem.record_iteration_time(solve_time, int(stats.get("iter_count", 0)))
    x, lam_x, lam_rows = (np.asarray(sol[k]).ravel() for k in ("x", "lam_x", "lam_g"))
    best = candidate.monitor.best
    final = violation_count(x, np.asarray(sol["g"]).ravel(), solver_args, settings.violation_tolerance)
    if best is not None and best["violations"] < final:
        x, lam_x, lam_rows = best["x"], best["lam_x"], best["lam_g"]  # Ipopt wandered off a better iterate
    g = problem.all_rows(x, args["p"])
    lam_g = np.zeros(problem.layout.n_g)
    lam_g[rows] = lam_rows  # a row left out has no multiplier
    x_mask, g_mask = count_violations(x, g, args, settings.violation_tolerance)
    violations = int(np.count_nonzero(x_mask) + np.count_nonzero(g_mask))
    layout = problem.layout
    eval_time = sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_"))
    status = str(stats.get("return_status"))
    if status == "User_Requested_Stop" and violations == 0 and stop_when_feasible:
        status = "Stopped_At_Feasible_Iterate"
    elif status == "User_Requested_Stop" and candidate.monitor.stalled:
        status = "Stopped_Without_Progress"
    solve_stats = SolveStats(status=status, iterations=int(stats.get("iter_count", 0)),
                             build_time_s=problem.build_time_s if first_solve else 0.0, setup_time_s=setup_time,
                             solve_time_s=solve_time, function_eval_time_s=float(eval_time),
                             variables=layout.n_x, constraints=layout.n_g, nodes=shape.n_intervals + 1,
                             solver_rows=len(rows),
                             peak_rss_mb=process_peak_rss_mb())
    trajectory = extract_trajectory(robot, environment, schedule, layout, PARAMETERIZATIONS[shape.parameterization],
                                    x, g, setup["nodes"])
    groups = _violated_groups(layout, g_mask, x_mask)
    warm = {"x": x, "lam_x": lam_x, "lam_g": lam_g}
    continuation, margins, tightened = settings, clearance_margins, residual_sites
    if violations == 0:
        between = continuous_check_and_sites(robot, environment, trajectory,
                                             SITE_DEPTH_SHARE * settings.limit_penetration_m,
                                             settings.limit_base_force_mg)
        exceeded = exceeded_limits(between.values, settings)
        if exceeded:  # feasible at the nodes only: not a motion a controller could follow
            groups, violations = {"continuous_time": len(exceeded)}, len(exceeded)
            tightened = residual_sites + tuple(between.residual_sites)
            if "ct_max_penetration" in exceeded:
                margins = clearance_margins + tuple(between.penetration_sites)
    result = TrajOptResult(violations=violations, fitness=penalty * violations, violated_groups=groups,
                           stats=solve_stats, trajectory=trajectory, warm_start=warm)
    left = budget - solve_stats.iterations + settings.continuation_iterations
    between_nodes = "continuous_time" in groups
    if between_nodes:
        # a repair converges again from a feasible point: 36-99 iterations measured (Go2, G1, Talos)
        left = max(left, REPAIR_ITERATIONS_FACTOR * settings.continuation_iterations)
    near_miss = not between_nodes and 0 < violations <= settings.near_miss_violations
    repairing = between_nodes and not stop_when_feasible and repairs > 0
    # not after interrupt_running_solves (cancel, time limit): the continuation's reset would drop it
    if (between_nodes or near_miss) and (stop_when_feasible or repairing) and left > 0 \
            and not candidate.monitor.interrupted:
        # Feasible at the nodes only: the first feasible iterate is barely so, and optimising on from it
        # smooths the motion. A near miss: optimise on until feasible (its own check between the nodes
        # may then continue it within the same iterations: no further extension). Kept only if it ends
        # better (Ipopt may wander off a better iterate); its time limit follows the iterations it
        # gets, as a candidate's does, within what the solve's limit leaves. A continuation whose motion
        # still fails between the nodes is repaired again from what its own check found (raising the
        # clearance around a penetration moved a Go2 foot's path and its force residual went over); each
        # repair has at least REPAIR_ITERATIONS_FACTOR x continuation_iterations, except within a near
        # miss's continuation (its settings have none).
        if near_miss:
            continuation = dataclasses.replace(settings, continuation_iterations=0)
        # within this solve's own limit (a final continuation's 270 s, what a parent left a repair), else
        # within the candidates' cap
        cap_s = settings.candidate_time_limit_s if requested_limit_s is None else requested_limit_s
        del candidate  # the continuation builds its own Ipopt: this one's workspace goes first
        more = _optimise_on(environment, goal, schedule, continuation, robot_name, left, warm, penalty,
                            cap_s - solve_time, solve_stats,
                            stop_when_feasible=near_miss, clearance_margins=margins, residual_sites=tightened,
                            repairs=REPAIR_ROUNDS - 1 if stop_when_feasible else repairs - 1)
        return more if more.violations < violations else dataclasses.replace(result, stats=more.stats)
    return result


BAND_SAFETY = 0.8
REPAIR_ROUNDS = 2  # continuations of a candidate whose motion fails between the nodes
REPAIR_ITERATIONS_FACTOR = 2  # each gets at least this many times continuation_iterations


def midpoint_bands(settings: TrajOptSettings, n_intervals: int, residual_sites: tuple[ResidualSite, ...]
                   ) -> np.ndarray:
    """The midpoint force band of each interval: ``settings.midpoint_wrench_band``, times
    BAND_SAFETY x limit / peak on an interval for each time the check found its force residual peaking
    above the limit there (the peak falls with the band, if by less: a quarter-point peak is partly the
    residual's odd part, which the midpoint does not see). Only there, and only the force (the check
    limits the force; the moment keeps its band): a tight band everywhere slows Ipopt down (a diagonal
    handrail gait converged in 37 iterations at 0.08 m g, not in 150 at 0.05; a chimney candidate whose
    residual peaked at 0.132 m g on the jump's lift-off interval alone, tightened everywhere to 0.054
    then 0.040, did not get feasible at the nodes again in 100 iterations; tightened there alone (its
    moment band too, then), it did, at 0.106 then 0.097 m g). The rows' bounds change, the built solver
    stays."""
    bands = np.full(n_intervals, settings.midpoint_wrench_band)
    for site in residual_sites:
        bands[site.interval] *= BAND_SAFETY * settings.limit_base_force_mg / site.peak
    return bands


def _optimise_on(environment: Environment, goal: TaskGoal, schedule: ContactSchedule, settings: TrajOptSettings,
                 robot_name: str, budget: int, warm_start: dict, penalty: float, time_limit_s: float,
                 before: SolveStats, stop_when_feasible: bool,
                 clearance_margins: tuple[PenetrationSite, ...], residual_sites: tuple[ResidualSite, ...],
                 repairs: int) -> TrajOptResult:
    """Continue a candidate from its iterate; stats cover both solves."""
    result = solve_schedule(environment, goal, schedule, settings, robot_name, budget, warm_start, penalty,
                            stop_when_feasible=stop_when_feasible,
                            time_limit_s=max(time_limit_s, 1.0), clearance_margins=clearance_margins,
                            residual_sites=residual_sites,
                            repairs=repairs)
    stats = dataclasses.replace(result.stats, iterations=before.iterations + result.stats.iterations,
                                build_time_s=before.build_time_s, setup_time_s=before.setup_time_s,
                                solve_time_s=before.solve_time_s + result.stats.solve_time_s,
                                function_eval_time_s=before.function_eval_time_s + result.stats.function_eval_time_s)
    return dataclasses.replace(result, stats=stats)

