"""Whole-body TO on Talos: violation counting, convergence, physics re-check, solver reuse, warm start,
surface assignment.

Problems are grouped so that each shape is built once per module (the build dominates the run time).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tocsd_ros.core import trajopt
from tocsd_ros.core.continuous import BetweenNodes, PenetrationSite, ResidualSite
from tocsd_ros.core.environment import make_environment
from tocsd_ros.core.params import TaskGoal, TrajOptSettings, load_scenario
from tocsd_ros.core.planner import fixed_phases
from tocsd_ros.core.result import PhysicsCheck, TrajOptResult
from tocsd_ros.core.robot import RobotModel, load_robot
from tocsd_ros.core.schedule import make_phase, phase_from_dict
from tocsd_ros.core.verify import physics_check

ITERATIONS = 200
WALK = (0.3, 0.0, 0.0)
TANGENT = TrajOptSettings(parameterization="tangent")
# The baseline runs interpreted: compiling its derivatives once more would cost a fresh machine minutes.
QUATERNION = TrajOptSettings(parameterization="quaternion", compile_derivatives=False)
INTERPRETED_TANGENT = TrajOptSettings(parameterization="tangent", compile_derivatives=False)


@pytest.fixture(scope="module", autouse=True)
def keep_built_problems():
    """This module's tests come back to shapes built earlier (solver reuse, warm starts): keep them all."""
    kept = trajopt.BUILT_PROBLEMS_KEPT
    trajopt.BUILT_PROBLEMS_KEPT = 16
    yield
    trajopt.BUILT_PROBLEMS_KEPT = kept


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("talos")


@pytest.fixture(scope="module")
def flat():
    return make_environment("flat")


def feet_schedule(robot: RobotModel, durations: tuple[float, ...], swing_first: str = "left_foot"):
    """Double support, single support (swinging ``swing_first``), double, the other foot, double."""
    ee = robot.ee_names
    both = ["left_foot", "right_foot"]
    stance_first = "right_foot" if swing_first == "left_foot" else "left_foot"
    contacts = [both, [stance_first], both, [swing_first], both]
    return tuple(make_phase(c, d, ee) for c, d in zip(contacts, durations))


# What a controller executing the plan between the nodes sees (issue 10's limits).
CT_SLIP_M = 0.01
CT_PENETRATION_M = 0.01
CT_NODE_DEFECT_M = 0.01
CT_BASE_FORCE_MG = 0.1


def assert_physical(check: PhysicsCheck, robot: RobotModel, integration_tolerance: float = 1e-6,
                    feasible_iterate: bool = False) -> None:
    """``feasible_iterate``: the solve stopped at its first feasible iterate, whose rows hold within the
    violation tolerance (scaled: body weights, effort limits), not to convergence."""
    weight = robot.mass * robot.gravity
    row_tolerance = TANGENT.violation_tolerance if feasible_iterate else 1e-6
    assert check.max_base_wrench_residual < (row_tolerance * weight if feasible_iterate else 1e-3), check
    assert check.worst_effort_ratio <= 1 + row_tolerance, check
    assert check.worst_friction_violation <= row_tolerance * weight, check
    assert check.max_contact_drift < 1e-5, check
    assert check.max_penetration < 1e-5, check
    assert check.max_integration_residual < integration_tolerance, check
    # between the nodes, integrated at 1 ms under the plan's own first-order hold
    assert check.ct_interpolation == "first_order_hold" and check.ct_step_s <= 1e-3, check
    assert check.ct_max_stance_slip <= CT_SLIP_M, check
    assert check.ct_max_penetration <= CT_PENETRATION_M, check
    assert check.ct_max_node_defect <= CT_NODE_DEFECT_M, check
    assert check.ct_base_force_residual_max <= CT_BASE_FORCE_MG, check
    assert check.ct_max_touchdown_speed < 1e-3, check  # contacts begin at rest: no impact
    # the velocity rows bound the whole quadratic between the nodes (its Bernstein hull), not samples of it
    assert check.ct_worst_joint_velocity_ratio <= 1 + row_tolerance, check


# --- violation counter ------------------------------------------------------------------------------

def test_count_violations_on_hand_made_arrays() -> None:
    tol = 1e-5
    inf = np.inf
    args = {"lbx": np.array([0.0, 0.0, 0.0, 0.0, -inf, 1.0]),
            "ubx": np.array([1.0, 1.0, 1.0, 1.0, inf, 1.0]),
            "lbg": np.array([-inf, 0.0, 0.0, -inf, 0.0]),
            "ubg": np.array([inf, 0.0, 0.0, 2.0, 0.0])}
    # inside, upper bound + tol/2, lower bound - 2 tol, NaN, unbounded huge value, equality + tol/2
    x = np.array([0.5, 1.0 + tol / 2, -2 * tol, np.nan, 1e300, 1.0 - tol / 2])
    # unbounded, equality + 2 tol, equality - tol/2, upper bound exactly, NaN
    g = np.array([-1e300, 2 * tol, -tol / 2, 2.0, np.nan])
    x_mask, g_mask = trajopt.count_violations(x, g, args, tol)
    assert x_mask.tolist() == [False, False, True, True, False, False]
    assert g_mask.tolist() == [False, True, False, False, True]
    # infinite values against infinite bounds are never violated
    x_inf = np.array([0.5, 0.5, 0.5, 0.5, -inf, 1.0])
    x_mask, _ = trajopt.count_violations(x_inf, g, args, tol)
    assert not x_mask.any()
    # the largest excess over the bounds, NaN counting as infinitely far
    assert trajopt.largest_violation(x, g, args) == np.inf
    finite_x, finite_g = np.nan_to_num(x, nan=0.5), np.nan_to_num(g, nan=0.0)
    assert trajopt.largest_violation(finite_x, finite_g, args) == pytest.approx(2 * tol)


def test_progress_check_stops_only_at_its_iterate_without_progress() -> None:
    check = trajopt.ProgressCheck(iteration=30, window=10, ratio=0.5)
    falling = list(np.geomspace(20.0, 0.1, 31))  # 20 -> 0.1 over 30 iterations: 0.17 x per 10
    flat_tail = [20.0] * 20 + [10.0] * 11  # halved by iterate 20, then stuck
    assert not check.stalled(falling)
    assert check.stalled(flat_tail)
    near = [x * 0.05 for x in flat_tail]  # as slow, but close to feasible: may still get there
    assert near[-1] < trajopt.FAR_FROM_FEASIBLE and not check.stalled(near)
    assert not check.stalled(flat_tail[:30]) and not check.stalled(flat_tail + [10.0])  # other iterates
    settings = TrajOptSettings()
    assert trajopt.progress_check(settings) == trajopt.ProgressCheck(30, 10, 0.5)
    assert trajopt.progress_check(dataclasses.replace(settings, progress_check_iteration=0)) is None


def test_intervals_follow_the_phase_durations(robot: RobotModel) -> None:
    """The scenario's interval budget is fixed; a candidate shares it so that its coarsest step is as
    fine as it can be (at least two intervals a phase)."""
    ee = robot.ee_names
    settings = TrajOptSettings(nodes_per_free_phase=6, fixed_phase_dt=0.1)
    fixed = phase_from_dict({"end_effectors": ["left_foot", "right_foot"], "duration": 0.3}, ee, fixed=True)
    short, long = make_phase(["left_foot"], 0.2, ee), make_phase(["right_foot"], 0.7, ee)
    schedule = (fixed, short, long, short, long, fixed)
    counts = trajopt.intervals_for(schedule, settings)
    assert sum(counts) == trajopt.interval_budget(schedule, settings) == 3 + 4 * 6 + 3
    steps = np.array([p.duration for p in schedule]) / np.array(counts)
    assert min(counts) >= trajopt.MIN_INTERVALS_PER_PHASE
    assert steps.max() <= 2.6 / 30 * 1.5  # nearly uniform (total 2.6 s over 30 intervals)
    # taking an interval from any phase with more than the minimum makes some step coarser
    for j, c in enumerate(counts):
        if c > trajopt.MIN_INTERVALS_PER_PHASE:
            fewer = np.array(counts)
            fewer[j] -= 1
            assert (np.array([p.duration for p in schedule]) / fewer).max() >= steps.max()
    # the budget depends on the phases, not on the sampled durations
    assert trajopt.interval_budget((fixed, long, long, long, long, fixed), settings) == sum(counts)


def test_a_fixed_phase_with_a_max_step_gets_the_intervals_it_needs(robot: RobotModel) -> None:
    """A 0.2 s flight with max_step 0.05 s: four intervals (two at the fixed step of 0.1 s, two more in the
    budget), whatever the sampled phases around it; the rest shared as before (coarsest step finest)."""
    ee = robot.ee_names
    settings = TrajOptSettings(nodes_per_free_phase=6, fixed_phase_dt=0.1)
    stand = phase_from_dict({"end_effectors": ["left_foot", "right_foot"], "duration": 0.5}, ee, fixed=True)
    flight = phase_from_dict({"end_effectors": [], "duration": 0.2, "max_step": 0.05}, ee, fixed=True)
    plain = phase_from_dict({"end_effectors": [], "duration": 0.2}, ee, fixed=True)
    for free in (make_phase(["left_foot"], 0.2, ee), make_phase(["left_foot"], 0.7, ee)):
        schedule = (stand, flight, free, free)
        counts = trajopt.intervals_for(schedule, settings)
        assert trajopt.interval_budget(schedule, settings) == sum(counts) == 5 + 4 + 12
        assert counts[1] == 4
        assert trajopt.interval_budget((stand, plain, free, free), settings) == 5 + 2 + 12
        others = np.array([schedule[j].duration / counts[j] for j in (0, 2, 3)])
        for j, c in zip((0, 2, 3), counts[0:1] + counts[2:]):
            if c > trajopt.MIN_INTERVALS_PER_PHASE:  # no other share has a finer coarsest step
                fewer = np.array(counts, float)
                fewer[j] -= 1
                assert max(schedule[i].duration / fewer[i] for i in (0, 2, 3)) >= others.max()


def test_band_is_tightened_only_on_the_intervals_where_the_residual_peaked() -> None:
    """Interval 2 found twice (0.125 then 0.11 m g), interval 4 once: their bands shrink by
    BAND_SAFETY x limit / peak each time; every other interval keeps the settings' band."""
    settings = TrajOptSettings(midpoint_wrench_band=0.08, limit_base_force_mg=0.1)
    np.testing.assert_array_equal(trajopt.midpoint_bands(settings, 6, ()), np.full(6, 0.08))
    sites = (ResidualSite(2, 0.125), ResidualSite(4, 0.2), ResidualSite(2, 0.11))
    bands = trajopt.midpoint_bands(settings, 6, sites)
    safety = trajopt.BAND_SAFETY
    assert bands[2] == pytest.approx(0.08 * safety * 0.1 / 0.125 * safety * 0.1 / 0.11)
    assert bands[4] == pytest.approx(0.08 * safety * 0.1 / 0.2)
    np.testing.assert_array_equal(bands[[0, 1, 3, 5]], np.full(4, 0.08))


def test_candidate_time_limit_follows_this_machines_iteration_time() -> None:
    # no history yet: the configured cap; then stall factor x budget x median seconds per iteration
    assert trajopt.stall_time_limit(180.0, 50, 2.0, []) == 180.0
    assert trajopt.stall_time_limit(180.0, 50, 2.0, [0.7, 0.8, 3.0]) == pytest.approx(80.0)  # fast machine
    assert trajopt.stall_time_limit(180.0, 50, 2.0, [1.9, 2.1, 2.0]) == 180.0  # slow machine: the cap
    assert trajopt.stall_time_limit(None, 50, 2.0, [0.8]) is None
    problem = trajopt.BuiltProblem(layout=None, nlp={}, derivatives={}, options={}, constraints=None, build_time_s=0.0)
    problem.record_iteration_time(3.0, 4)  # too few iterations to time
    problem.record_iteration_time(40.0, 50)
    assert problem.iteration_seconds == [0.8]
    for _ in range(trajopt.RECENT_SOLVES):
        problem.record_iteration_time(100.0, 50)
    assert problem.iteration_seconds == [2.0] * trajopt.RECENT_SOLVES


@pytest.mark.parametrize("field, value", [("midpoint_wrench_band", 0.0), ("midpoint_wrench_band", 1.5),
                                          ("mu_init", 0.0), ("limit_base_force_mg", 0.0),
                                          ("candidate_stall_factor", 0.5), ("continuation_iterations", -1),
                                          ("near_miss_violations", -1), ("progress_check_iteration", -1),
                                          ("progress_window", 0), ("progress_window", 31), ("progress_ratio", 0.0),
                                          ("progress_ratio", 1.5), ("max_hessian_perturbation", 0.5),
                                          ("max_hessian_perturbation", 1e21)])
def test_invalid_trajopt_settings_are_refused_with_what_is_allowed(field: str, value: float) -> None:
    from tocsd_ros.core.errors import ErrorCode, PlanningError
    from tocsd_ros.core.params import validate_trajopt
    with pytest.raises(PlanningError) as info:
        validate_trajopt(dataclasses.replace(TrajOptSettings(), **{field: value}))
    assert info.value.code is ErrorCode.INVALID_REQUEST and field in str(info.value)


# --- solves ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def standing(robot: RobotModel, flat) -> TrajOptResult:
    ee = robot.ee_names
    both = ["left_foot", "right_foot"]
    schedule = (make_phase(both, 0.4, ee), make_phase(both, 0.4, ee))
    return trajopt.solve_schedule(flat, TaskGoal((0.0, 0.0, 0.0), True), schedule, TANGENT,
                                  max_iterations=ITERATIONS, stop_when_feasible=False)


@pytest.fixture(scope="module")
def walk_tangent(robot: RobotModel, flat) -> TrajOptResult:
    return trajopt.solve_schedule(flat, TaskGoal(WALK, True), feet_schedule(robot, (0.3, 0.5, 0.3, 0.5, 0.3)),
                                  TANGENT, max_iterations=ITERATIONS, stop_when_feasible=False)


@pytest.fixture(scope="module")
def walk_quaternion(robot: RobotModel, flat) -> TrajOptResult:
    return trajopt.solve_schedule(flat, TaskGoal(WALK, True), feet_schedule(robot, (0.3, 0.5, 0.3, 0.5, 0.3)),
                                  QUATERNION, max_iterations=ITERATIONS, stop_when_feasible=False)


def test_standing_converges_and_is_physical(standing: TrajOptResult, robot: RobotModel, flat) -> None:
    assert standing.violations == 0, standing.violated_groups
    assert standing.feasible and standing.fitness == 0
    assert_physical(physics_check(robot, flat, standing.trajectory), robot)
    tr = standing.trajectory
    assert tr.contact[:, :2].all() and not tr.contact[:, 2:].any()
    # at rest at both ends, the feet carry the weight on average (momentum balance)
    lift = tr.forces.sum(axis=1)[:, 2]  # first-order hold: linear between the nodes
    mean_lift = np.sum(0.5 * (lift[:-1] + lift[1:]) * np.diff(tr.times)) / tr.duration
    assert mean_lift == pytest.approx(robot.mass * robot.gravity, rel=1e-2)


@pytest.mark.parametrize("name", ["walk_tangent", "walk_quaternion"])
def test_flat_walk_converges_and_is_physical(name: str, request, robot: RobotModel, flat) -> None:
    res: TrajOptResult = request.getfixturevalue(name)
    assert res.violations == 0, res.violated_groups
    assert res.stats.status == "Solve_Succeeded"
    tr = res.trajectory
    assert tr.q[-1, 0] == pytest.approx(tr.q[0, 0] + 0.3, abs=1e-5)
    assert tr.q[-1, 1:3] == pytest.approx(tr.q[0, 1:3], abs=1e-5)
    assert tr.duration == pytest.approx(1.9)
    # the swing foot is free in its single-support phase: both feet were off the ground at some node
    assert (~tr.contact[:, 0]).any() and (~tr.contact[:, 1]).any()
    check = physics_check(robot, flat, tr)
    if name == "walk_tangent":
        # Exp(xi) Exp(V h) is exactly Pinocchio's free-flyer integration
        assert_physical(check, robot)
    else:
        # The quaternion baseline integrates position with R_k v h and a first-order quaternion step:
        # it differs from the SE(3) exponential by O(h^2 |omega| |v|) (~2e-3 here), not a defect.
        assert_physical(check, robot, integration_tolerance=1e-2)


def test_a_sole_carries_a_moment_along_its_line(flat) -> None:
    """``talos_line_feet``'s soles are line contacts (heel and toe forces 16 cm apart): the same walk
    converges, holds between the nodes, and in single support the centre of pressure moves along the
    stance sole, which a point foot (no contact moment) cannot do."""
    line_robot = load_robot("talos_line_feet")
    # measured: feasible at iterate 48; the search's progress check would judge it at iterate 30, its
    # largest violation not yet halved in 10 iterates (the check is the search's, not this test's subject)
    unjudged = dataclasses.replace(INTERPRETED_TANGENT, progress_check_iteration=0)
    res = trajopt.solve_schedule(flat, TaskGoal(WALK, True), feet_schedule(line_robot, (0.3, 0.5, 0.3, 0.5, 0.3)),
                                 unjudged, robot_name=line_robot.name, max_iterations=ITERATIONS)
    assert res.violations == 0, res.violated_groups
    tr = res.trajectory
    assert tr.forces.shape[1] == len(line_robot.contact_points) == 6 and tr.force_owner == [0, 0, 1, 1, 2, 3]
    assert_physical(physics_check(line_robot, flat, tr), line_robot, feasible_iterate=True)
    normal = tr.forces[:, :4, 2]  # heel/toe normal forces of both feet (flat ground)
    assert normal.min() >= -1e-6
    single = tr.contact[:, 0] ^ tr.contact[:, 1]
    centre = []  # centre of pressure along the stance sole (x of its frame), single-support nodes
    weight = line_robot.mass * line_robot.gravity
    for k in np.nonzero(single & (tr.ee_forces()[:, :2, 2].sum(axis=1) > 0.5 * weight))[0]:
        foot = 0 if tr.contact[k, 0] else 1
        plus, minus = normal[k, 2 * foot], normal[k, 2 * foot + 1]
        centre.append(0.08 * (plus - minus) / (plus + minus))
    assert len(centre) >= 4 and np.all(np.abs(centre) <= 0.08 + 1e-9)
    assert np.ptp(centre) > 0.01  # it moves: the foot carries a varying moment about its lateral axis


def test_handrail_walk_holds_between_the_nodes(robot: RobotModel) -> None:
    """A diagonal gait along the solid handrails (each foot and the opposite hand swing together), 3 m in
    5.6 s: feasible, and physical at the nodes and at 1 ms between them."""
    scenario = load_scenario("handrails")
    env = make_environment(scenario.environment)
    LF, RF, LH, RH = robot.ee_names
    free = tuple(make_phase([RF, LH] if j % 2 == 0 else [LF, RH], 0.5, robot.ee_names) for j in range(10))
    leading, trailing = fixed_phases(scenario, robot.ee_names)
    schedule = leading + free + trailing
    res = trajopt.solve_schedule(env, scenario.goal, schedule, scenario.trajopt, max_iterations=150)
    assert res.violations == 0, res.violated_groups
    tr = res.trajectory
    assert tr.q[-1, 0] == pytest.approx(tr.q[0, 0] + 3.0, abs=1e-4)
    rails = [tr.surface_names.index(n) for n in ("left_rail", "right_rail")]
    assert set(np.unique(tr.surface[:, 2:][tr.contact[:, 2:]])) <= set(rails)
    # measured: feasible at iteration 26 (131 before solids kept bodies out by their rounding's bound, 61
    # with equal force shares in the initial guess). The solve stops at its first feasible iterate: the
    # node rows hold to the TO's own tolerance (of m g; 9.3e-3 N allowed), not to a converged solve's 1e-3 N.
    assert scenario.trajopt.violation_tolerance == TANGENT.violation_tolerance
    assert_physical(physics_check(robot, env, tr), robot, feasible_iterate=True)


def test_a_candidate_without_progress_is_judged_at_its_check(robot: RobotModel) -> None:
    """A handrail sequence the search sampled (seed 9's fifth candidate, 2026-12-19): two flight phases of
    0.38 and 0.49 s. Its largest violation falls only from 10 to 9.5 between iterates 20 and 30, so it is
    stopped at 30 and judged on its least-violated iterate, which is its initial guess (at 50 iterations:
    the same)."""
    scenario = load_scenario("handrails")
    env = make_environment(scenario.environment)
    LF, RF, LH, RH = robot.ee_names
    contacts = [[RF], [LF], [LH], [LH, RH], [LF, RF, LH], [], [RF], [RH], [], [LH]]
    durations = [0.394, 0.705, 0.409, 0.205, 0.239, 0.377, 0.705, 0.202, 0.489, 0.29]
    leading, trailing = fixed_phases(scenario, robot.ee_names)
    schedule = leading + tuple(make_phase(c, d, robot.ee_names) for c, d in zip(contacts, durations)) + trailing
    judged = trajopt.solve_schedule(env, scenario.goal, schedule, scenario.trajopt)
    assert judged.stats.status == "Stopped_Without_Progress"
    assert judged.stats.iterations == scenario.trajopt.progress_check_iteration
    guess = trajopt.solve_schedule(env, scenario.goal, schedule, scenario.trajopt, max_iterations=0)
    assert judged.violations == guess.violations > scenario.trajopt.near_miss_violations


def test_physics_check_detects_wrong_forces(walk_tangent: TrajOptResult, robot: RobotModel, flat) -> None:
    tr = walk_tangent.trajectory
    wrong = dataclasses.replace(tr, forces=tr.forces * 1.1)
    check = physics_check(robot, flat, wrong)
    assert check.max_base_wrench_residual > 0.05 * robot.mass * robot.gravity
    shifted = tr.q.copy()
    shifted[:, 2] -= 0.01  # sink the whole trajectory 1 cm into the ground
    assert physics_check(robot, flat, dataclasses.replace(tr, q=shifted)).max_penetration == pytest.approx(
        0.01, abs=1e-4)


@pytest.fixture(scope="module")
def walk_other(robot: RobotModel, flat, walk_tangent: TrajOptResult) -> TrajOptResult:
    """Same shape as ``walk_tangent`` (built solver reused), other durations and swing order."""
    schedule = feet_schedule(robot, (0.25, 0.6, 0.25, 0.6, 0.25), swing_first="right_foot")
    return trajopt.solve_schedule(flat, TaskGoal(WALK, True), schedule, TANGENT, max_iterations=ITERATIONS,
                                  stop_when_feasible=False)


def test_reused_solver(walk_other: TrajOptResult, walk_tangent: TrajOptResult, robot: RobotModel, flat) -> None:
    assert walk_other.stats.build_time_s == 0.0
    assert walk_other.stats.nodes == walk_tangent.stats.nodes
    assert walk_other.stats.variables == walk_tangent.stats.variables
    assert walk_other.violations == 0, walk_other.violated_groups
    a, b = walk_tangent.trajectory, walk_other.trajectory
    assert b.duration == pytest.approx(1.95)
    assert not np.allclose(a.times, b.times)
    # the swing order is swapped: phase by phase, the feet's contacts are exchanged
    swap = {"left_foot": "right_foot", "right_foot": "left_foot"}
    assert [{swap[c] for c in p.contacts} for p in a.schedule] == [set(p.contacts) for p in b.schedule]
    # one node budget, shared by duration: b's longer single supports get more of the nodes
    single = [int(np.sum(t.contact[:, :2].sum(axis=1) == 1)) for t in (a, b)]
    assert single[1] > single[0]
    assert_physical(physics_check(robot, flat, b), robot)


def test_rows_without_a_bound_are_left_out_of_the_solver(walk_tangent: TrajOptResult, robot: RobotModel,
                                                       flat) -> None:
    """Ipopt gets only the rows the candidate bounds; given all of them it finds the same optimum."""
    all_rows = trajopt.solve_schedule(flat, TaskGoal(WALK, True), feet_schedule(robot, (0.3, 0.5, 0.3, 0.5, 0.3)),
                                      dataclasses.replace(TANGENT, drop_unused_rows=False),
                                      max_iterations=ITERATIONS, stop_when_feasible=False)
    assert all_rows.stats.build_time_s == 0.0  # the same built problem, another row set
    assert all_rows.stats.solver_rows == all_rows.stats.constraints
    # the swing foot's contact rows and the hands' rows are unbounded in this walk
    assert walk_tangent.stats.solver_rows < 0.8 * walk_tangent.stats.constraints
    assert all_rows.stats.status == walk_tangent.stats.status == "Solve_Succeeded"
    # m, rad: a flat optimum. The grippers' finger joints see only the posture cost: 2.6e-3 apart since
    # joint ranges are rows too (1.1e-3 before); everything else within 2e-3.
    fingers = [7 + j for j, name in enumerate(robot.joint_names) if name.startswith("gripper_")]
    others = np.setdiff1d(np.arange(robot.model.nq), fingers)
    np.testing.assert_allclose(walk_tangent.trajectory.q[:, others], all_rows.trajectory.q[:, others], atol=2e-3)
    np.testing.assert_allclose(walk_tangent.trajectory.q[:, fingers], all_rows.trajectory.q[:, fingers], atol=5e-3)
    # N: the net force per node; each foot's may differ by an internal force the cost barely sees (measured
    # 0.62 N sideways between the two feet at one node)
    np.testing.assert_allclose(walk_tangent.trajectory.forces.sum(axis=1), all_rows.trajectory.forces.sum(axis=1),
                               atol=0.5)
    np.testing.assert_allclose(walk_tangent.trajectory.forces, all_rows.trajectory.forces, atol=1.0)
    # a row left out has no multiplier, and has none at the all-rows optimum either
    schedule = walk_tangent.trajectory.schedule
    shape = trajopt.shape_for(robot, flat, schedule, TANGENT)
    layout = trajopt.get_problem(robot, shape, TANGENT).layout
    args = trajopt.setup_candidate(robot, flat, TaskGoal(WALK, True), schedule, TANGENT, layout, shape)["args"]
    left_out = np.ones(layout.n_g, dtype=bool)
    left_out[trajopt.solved_rows(args, True)] = False
    assert left_out.sum() == walk_tangent.stats.constraints - walk_tangent.stats.solver_rows
    assert not walk_tangent.warm_start["lam_g"][left_out].any()
    assert np.abs(all_rows.warm_start["lam_g"][left_out]).max() < 1e-6


def test_penetration_sites_raise_their_own_clearance_rows_only(walk_tangent: TrajOptResult, robot: RobotModel,
                                                               flat) -> None:
    """Two places of the left knee sphere against the ground sharing node 3 (the second found twice), and
    one of the left sole's point while that foot stands (its rows are off): the two nodes and midpoint
    around each place are raised by its depths plus SITE_MARGIN_M each time it was found (the larger where
    they share node 3); no other bound changes."""
    schedule = walk_tangent.trajectory.schedule
    goal = TaskGoal(WALK, True)
    shape = trajopt.shape_for(robot, flat, schedule, TANGENT)
    layout = trajopt.get_problem(robot, shape, TANGENT).layout
    nodes = trajopt.candidate_nodes(robot, flat, goal, schedule, trajopt.intervals_for(schedule, TANGENT))
    knee, sole = robot.body_names.index("left_knee"), 0
    assert nodes.in_contact[1, robot.body_owner[sole]]
    sites = (PenetrationSite(2, knee, 0, 0.01), PenetrationSite(3, knee, 0, 0.004), PenetrationSite(0, sole, 0, 0.02),
             PenetrationSite(3, knee, 0, 0.003))
    plain_lbg, plain_ubg = trajopt.constraint_bounds(robot, flat, goal, layout, nodes, TANGENT.midpoint_wrench_band)
    lbg, ubg = trajopt.constraint_bounds(robot, flat, goal, layout, nodes, TANGENT.midpoint_wrench_band, sites)
    clearance, mid = layout.rows["clearance"][:, knee, 0], layout.rows["clearance_mid"][:, knee, 0]
    first, second = 0.01 + trajopt.SITE_MARGIN_M, 0.004 + 0.003 + 2 * trajopt.SITE_MARGIN_M
    raised = {clearance[2]: first, clearance[3]: max(first, second), mid[2]: first, clearance[4]: second,
              mid[3]: second}
    assert np.isfinite(plain_lbg[list(raised)]).all()
    for row, margin in raised.items():
        assert lbg[row] - plain_lbg[row] == pytest.approx(margin, abs=1e-12)
    others = np.setdiff1d(np.arange(layout.n_g), list(raised))
    np.testing.assert_array_equal(lbg[others], plain_lbg[others])
    np.testing.assert_array_equal(ubg, plain_ubg)
    for row in (layout.rows["clearance"][0, sole, 0], layout.rows["clearance"][1, sole, 0],
                layout.rows["clearance_mid"][0, sole, 0]):
        assert lbg[row] == -np.inf


def test_a_motion_failing_between_the_nodes_is_repaired_twice_with_what_each_check_found(
        walk_tangent: TrajOptResult, robot: RobotModel, flat, monkeypatch: pytest.MonkeyPatch) -> None:
    """A check that finds the left knee sphere 2 cm into the ground on interval 3, and the base force
    residual peaking at 0.15 m g on interval 2, after every solve: the search's solve is continued
    REPAIR_ROUNDS (2) times, each continuation bounded with every site found so far (the knee's clearance
    margins, interval 2's midpoint force band tightened once more each time, the other intervals' bands
    and every moment band as they were), and the result still reports the limits it misses (its rows are
    real: the walk stays feasible at the nodes with the knee's margin)."""
    knee = robot.body_names.index("left_knee")
    site, peak = PenetrationSite(3, knee, 0, 0.02), ResidualSite(2, 0.15)
    real_check, real_bounds = trajopt.continuous_check_and_sites, trajopt.constraint_bounds
    margins_of_each_solve, bands_of_each_solve = [], []

    def knee_in_and_residual_over(robot_, environment, trajectory, min_depth, min_force_residual):
        between = real_check(robot_, environment, trajectory, min_depth, min_force_residual)
        values = {**between.values, "ct_max_penetration": site.depth, "ct_base_force_residual_max": peak.peak}
        return BetweenNodes(values, [site], [peak])

    def recording(*args):
        assert args[5] == TANGENT.midpoint_wrench_band  # the moment's band stays
        bands_of_each_solve.append(np.array(args[7]))
        margins_of_each_solve.append(args[6])
        return real_bounds(*args)

    monkeypatch.setattr(trajopt, "continuous_check_and_sites", knee_in_and_residual_over)
    monkeypatch.setattr(trajopt, "constraint_bounds", recording)
    result = trajopt.solve_schedule(flat, TaskGoal(WALK, True), walk_tangent.trajectory.schedule, TANGENT,
                                    max_iterations=ITERATIONS)
    assert trajopt.REPAIR_ROUNDS == 2
    assert margins_of_each_solve == [(), (site,), (site, site)]
    shrink = trajopt.BAND_SAFETY * TANGENT.limit_base_force_mg / peak.peak
    band = TANGENT.midpoint_wrench_band
    for solve, bands in enumerate(bands_of_each_solve):
        assert bands[2] == pytest.approx(band * shrink ** solve)
        np.testing.assert_array_equal(np.delete(bands, 2), band)
    assert result.violations == 2 and result.violated_groups == {"continuous_time": 2}


def test_warm_start_converges_faster(walk_other: TrajOptResult, robot: RobotModel, flat) -> None:
    schedule = feet_schedule(robot, (0.25, 0.6, 0.25, 0.6, 0.25), swing_first="right_foot")
    warm = trajopt.solve_schedule(flat, TaskGoal(WALK, True), schedule, TANGENT, max_iterations=ITERATIONS,
                                  warm_start=walk_other.warm_start)
    assert warm.violations == 0, warm.violated_groups
    assert warm.stats.build_time_s == 0.0
    assert warm.stats.iterations < walk_other.stats.iterations


def test_a_warm_start_begins_where_its_iterate_is(walk_other: TrajOptResult, robot: RobotModel, flat) -> None:
    # started from a converged solution with its multipliers, Ipopt's first iterate is that solution (no push
    # into the bounds, no new multiplier estimate), so the continuation stops there, feasible
    schedule = walk_other.trajectory.schedule
    again = trajopt.solve_schedule(flat, TaskGoal(WALK, True), schedule, TANGENT, max_iterations=ITERATIONS,
                                   warm_start=walk_other.warm_start)
    problem = trajopt.get_problem(robot, trajopt.shape_for(robot, flat, schedule, TANGENT), TANGENT)
    assert problem.current.warm
    assert again.violations == 0 and again.stats.iterations == 0, (again.violated_groups, again.stats.iterations)
    assert again.warm_start["x"] == pytest.approx(walk_other.warm_start["x"], abs=1e-6)


def test_a_retimed_solution_is_the_same_path_at_the_new_pace(walk_tangent: TrajOptResult, robot: RobotModel,
                                                             flat) -> None:
    solved = walk_tangent.trajectory.schedule
    layout = trajopt.get_problem(robot, trajopt.shape_for(robot, flat, solved, TANGENT), TANGENT).layout
    x = walk_tangent.warm_start["x"]
    assert trajopt.retimed_variables(layout, x, solved, solved, TANGENT) == pytest.approx(x)
    # every phase 20 % shorter: the same nodes (the intervals follow relative durations), faster
    faster = tuple(dataclasses.replace(p, duration=0.8 * p.duration) for p in solved)
    y = trajopt.retimed_variables(layout, x, solved, faster, TANGENT)
    for block in (layout.base, layout.joints, layout.force):
        assert y[block] == pytest.approx(x[block])
    assert y[layout.velocity] == pytest.approx(x[layout.velocity] / 0.8)
    assert y[layout.acceleration] == pytest.approx(x[layout.acceleration] / 0.8 ** 2)
    # one phase shorter: the nodes are handed out anew, phase boundaries keep their configurations
    other = tuple(dataclasses.replace(p, duration=0.25) if j == 1 else p for j, p in enumerate(solved))
    z = trajopt.retimed_variables(layout, x, solved, other, TANGENT)
    ends = [np.cumsum(trajopt.intervals_for(s, TANGENT)) for s in (solved, other)]
    assert z[layout.joints[ends[1]]] == pytest.approx(x[layout.joints[ends[0]]])
    with pytest.raises(ValueError):
        trajopt.retimed_variables(layout, x, solved, feet_schedule(robot, (0.3,) * 5, "right_foot"), TANGENT)


def test_a_retimed_warm_start_solves_the_faster_walk(walk_tangent: TrajOptResult, robot: RobotModel, flat) -> None:
    # min_time's retimed candidate: the free phases 15 % shorter, started from the solved walk
    solved = walk_tangent.trajectory.schedule
    faster = tuple(dataclasses.replace(p, duration=0.85 * p.duration) for p in solved)
    goal = TaskGoal(WALK, True)
    warm = trajopt.solve_schedule(flat, goal, faster, TANGENT, max_iterations=ITERATIONS,
                                  warm_start={"x": walk_tangent.warm_start["x"], "retimed_from": solved})
    cold = trajopt.solve_schedule(flat, goal, faster, TANGENT, max_iterations=ITERATIONS)
    assert warm.violations == 0 and cold.violations == 0, (warm.violated_groups, cold.violated_groups)
    assert warm.trajectory.duration == pytest.approx(0.85 * 1.9)
    assert warm.stats.iterations < cold.stats.iterations
    assert_physical(physics_check(robot, flat, warm.trajectory), robot, feasible_iterate=True)


def test_near_miss_is_optimised_on_until_feasible(robot: RobotModel, flat) -> None:
    # measured: the flat walk ends its first 18 Ipopt iterations 58 rows short; optimised on, it is
    # feasible 2 iterations later (continuation stops at its first feasible iterate)
    schedule = feet_schedule(robot, (0.3, 0.5, 0.3, 0.5, 0.3))
    goal, budget = TaskGoal(WALK, True), 18
    cut = trajopt.solve_schedule(flat, goal, schedule, dataclasses.replace(TANGENT, near_miss_violations=0),
                                 max_iterations=budget)
    assert 0 < cut.violations <= TANGENT.near_miss_violations and cut.stats.iterations == budget
    more = trajopt.solve_schedule(flat, goal, schedule, TANGENT, max_iterations=budget)
    assert more.violations == 0, more.violated_groups
    assert budget < more.stats.iterations <= budget + TANGENT.continuation_iterations
    assert more.stats.status == "Stopped_At_Feasible_Iterate"
    assert_physical(physics_check(robot, flat, more.trajectory), robot, feasible_iterate=True)


# --- surface assignment ---------------------------------------------------------------------------

def assign(robot: RobotModel, scenario_name: str, free: list[list[str]], duration: float = 0.4):
    scenario = load_scenario(scenario_name)
    env = make_environment(scenario.environment)
    ee = robot.ee_names
    leading, trailing = fixed_phases(scenario, ee)
    schedule = leading + tuple(make_phase(c, duration, ee) for c in free) + trailing
    assignment, _ = trajopt.assign_surfaces(robot, env, schedule, np.asarray(scenario.goal.base_displacement, float))
    names = [s.name for s in env.surfaces]
    table = [[names[s] if s >= 0 else None for s in row] for row in assignment]
    return schedule, table


def test_assign_surfaces_handrails(robot: RobotModel) -> None:
    LF, RF, LH, RH = robot.ee_names
    free = [[LF, RF, LH, RH], [LF, LH, RH], [LF, RF], [RF, LH], [LF, RH], [LF, RF, LH, RH]]
    schedule, table = assign(robot, "handrails", free)
    rail = {LH: "left_rail", RH: "right_rail", LF: "ground", RF: "ground"}
    for phase, row in zip(schedule, table):
        for name, surface in zip(robot.ee_names, row):
            assert surface == (rail[name] if name in phase.contacts else None), (phase, row)


def test_assign_surfaces_chimney(robot: RobotModel) -> None:
    LF, RF, LH, RH = robot.ee_names
    free = [[RF, LH, RH], [LF, RF, LH, RH], [LF, LH, RH], [LF, RF], [LH, RH], [LF, RF, LH, RH]]
    schedule, table = assign(robot, "chimney", free)
    assert table[0] == ["ground", "ground", None, None]
    assert table[1] == [None] * 4
    wall = {LF: "left_wall", LH: "left_wall", RF: "right_wall", RH: "right_wall"}
    for phase, row in zip(schedule[2:], table[2:]):  # pinned onto the walls, then kept (also after a swing)
        for name, surface in zip(robot.ee_names, row):
            assert surface == (wall[name] if name in phase.contacts else None), (phase, row)


def test_assign_surfaces_climbs_onto_a_step_and_ends_where_the_goal_is() -> None:
    """A Go2 trot onto the 10 cm step: a foot whose reference point is over the step takes its top (the
    ground under it is inside the step), and a stance that lasts to the end takes the surface where the
    final posture puts it, the step (a hind foot's reference point is still 3 cm before the step then)."""
    go2 = load_robot("go2")
    scenario = load_scenario("go2_step")
    env = make_environment(scenario.environment, (), go2.ee_names, go2.surface_kinds)
    LF, RF, LH, RH = go2.ee_names
    free = tuple(make_phase([LF, RH] if j % 2 == 0 else [RF, LH], 0.25, go2.ee_names) for j in range(8))
    leading, trailing = fixed_phases(scenario, go2.ee_names)
    schedule = leading + free + trailing
    assignment, targets = trajopt.assign_surfaces(go2, env, schedule, np.asarray(scenario.goal.base_displacement, float))
    names = [s.name for s in env.surfaces]
    step = env.surfaces[names.index("step")]
    up = np.array([0.0, 0.0, 1.0])
    for j, i in zip(*np.nonzero(assignment >= 0)):
        on_step = names[assignment[j, i]] == "step"
        # the step's front face is at x = 0.3: targets beyond it are on its top, none under it
        assert on_step == (targets[j, i, 0] >= 0.3 - 1e-9), (j, go2.ee_names[i], targets[j, i])
        assert step.signed_distance(targets[j, i] + 0.01 * up) >= 0.0
        assert targets[j, i, 2] == pytest.approx(0.1 if on_step else 0.0)
    assert [names[s] for s in assignment[-1]] == ["step"] * 4


def test_a_process_keeps_only_its_most_recent_solvers(robot: RobotModel, flat, monkeypatch) -> None:
    """A worker serving other tasks drops its least recently used built solver, and its memory with it.
    Last in this module: it drops the solvers the tests above built."""
    monkeypatch.setattr(trajopt, "BUILT_PROBLEMS_KEPT", 1)
    ee = robot.ee_names
    both = ["left_foot", "right_foot"]
    short = (make_phase(both, 0.3, ee), make_phase(both, 0.3, ee))
    longer = short + (make_phase(both, 0.3, ee),)

    def solve(schedule) -> TrajOptResult:
        return trajopt.solve_schedule(flat, TaskGoal((0.0, 0.0, 0.0), True), schedule, TANGENT, max_iterations=3,
                                      stop_when_feasible=False)

    first = solve(short)
    assert solve(short).stats.build_time_s == 0.0  # the same shape: reused
    assert solve(longer).stats.nodes > first.stats.nodes
    assert len(trajopt._CACHE) == 1
    again = solve(short)  # dropped for the longer one: built anew, the same problem
    assert again.stats.build_time_s > 0.0
    assert again.stats.variables == first.stats.variables
    np.testing.assert_allclose(again.trajectory.q, first.trajectory.q, atol=1e-9)
