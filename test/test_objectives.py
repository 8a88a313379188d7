"""Search objectives (feasibility / min_time / min_effort), task-derived search sizes and the request
fields that select them. The planner loop runs for real on a cheap stand-in for the TO."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tocsd_ros.core import planner as planner_module
from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.objectives import Objective, integrated_squared_torque
from tocsd_ros.core.params import load_scenario
from tocsd_ros.core.planner import Planner, Progress, request_for_scenario
from tocsd_ros.core.result import SolveStats, Trajectory, TrajOptResult
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.schedule import schedule_to_dicts
from tocsd_ros.core.workers import SerialExecutor
from tocsd_ros.progress import stage_text

TALOS = load_robot("talos")


def fake_trajectory(schedule, torque: float) -> Trajectory:
    """One node per phase boundary, the reference posture throughout, a constant torque on every joint."""
    times = np.concatenate([[0.0], np.cumsum([p.duration for p in schedule])])
    n, nv, n_ee = len(times), TALOS.model.nv, len(TALOS.ee_names)
    return Trajectory(times=times, q=np.tile(TALOS.reference_q, (n, 1)), v=np.zeros((n, nv)), a=np.zeros((n, nv)),
                      forces=np.zeros((n, n_ee, 3)), tau=np.full((n, nv), torque), contact=np.zeros((n, n_ee), bool),
                      surface=-np.ones((n, n_ee), int), joint_names=list(TALOS.joint_names),
                      end_effectors=TALOS.ee_names, surface_names=["ground"], schedule=tuple(schedule),
                      control_interpolation="first_order_hold")


def cheap_evaluation(payload) -> TrajOptResult:
    """Stand-in for the TO: one violation per free phase shorter than 0.3 s (too quick: the tension
    min_time has to live with), torque grows with the number of single-support phases; the polish
    (stop_when_feasible False) always breaks the plan."""
    free = [p for p in payload.schedule if not p.fixed]
    violations = 7 if not payload.stop_when_feasible else sum(1 for p in free if p.duration < 0.3)
    torque = 10.0 + 5.0 * sum(1 for p in free if len(p.contacts) == 1)
    stats = SolveStats("fake", 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)
    return TrajOptResult(violations, payload.penalty * violations, {}, stats,
                         fake_trajectory(payload.schedule, torque), {"x": None})


class CheapExecutor(SerialExecutor):
    """The serial executor running the stand-in instead of the TO."""

    def evaluate(self, fn, payloads, on_result=None, should_stop=None, should_interrupt=None):
        return super().evaluate(cheap_evaluation, payloads, on_result, should_stop, should_interrupt)


def plan(monkeypatch, objective: str, polish: bool | None = False, penalty: float = -10.0):
    monkeypatch.setattr(planner_module, "physics_check", lambda *args: None)  # the stand-in has no physics
    request = request_for_scenario("flat", {"search": {"population_size": 6, "elites": 3, "max_iterations": 4,
                                                       "free_phases": 3, "seed": 4, "objective": objective,
                                                       "polish": polish, "violation_penalty": penalty}})
    progress: list[Progress] = []
    result = Planner(CheapExecutor()).plan(request, on_progress=progress.append)
    return result, progress


def duration(record) -> float:
    return sum(p["duration"] for p in record.schedule)


def test_feasibility_stops_at_the_first_feasible_iteration(monkeypatch) -> None:
    result, _ = plan(monkeypatch, "feasibility")
    first = [c for c in result.candidates if c.violations == 0][0]
    assert result.feasible and result.cem_iterations == first.iteration == 1
    assert result.evaluations == first.index + 1  # candidates after the first feasible one are not started


def test_min_time_runs_every_iteration_and_keeps_the_shortest_feasible_plan(monkeypatch) -> None:
    result, progress = plan(monkeypatch, "min_time")
    assert result.code is ErrorCode.SUCCESS and result.feasible
    # feasible in iteration 1, went on; after the last population, its retimed member optimised on alone
    # when it ended a near miss (indexed after the population's 6 members)
    after_search = [c for c in result.candidates if c.index == 6]
    assert result.cem_iterations == 4 and result.evaluations == 24 + len(after_search)
    assert all(c.iteration == 4 and c.origin == "retimed_continued" for c in after_search)
    assert any(c.violations == 0 for c in result.candidates if c.iteration == 1)
    feasible = [c for c in result.candidates if c.violations == 0]
    shortest = min(duration(c) for c in feasible)
    assert result.objective == "min_time" and result.objective_value == pytest.approx(shortest)
    assert result.trajectory.duration == pytest.approx(shortest)
    # The authors' fitness can rank a short infeasible candidate above a longer feasible one; the plan
    # returned is still the best feasible.
    assert all(c.fitness == pytest.approx(-10 * c.violations - duration(c)) for c in result.candidates)
    values = [p.best_objective for p in progress if p.best_objective is not None]
    assert values and values == sorted(values, reverse=True) and values[-1] == pytest.approx(shortest)
    assert values[0] > values[-1]  # it improved after the first feasible plan
    history = [h[2] for h in result.objective_history]
    assert history == sorted(set(history), reverse=True) and history[-1] == pytest.approx(shortest)
    assert "min_time" in result.message


def test_min_time_retimes_the_kept_plan_after_the_first_feasible_one(monkeypatch) -> None:
    result, _ = plan(monkeypatch, "min_time")
    lower, upper = np.exp([-1.6, -0.35])  # the flat scenario's duration bounds
    retimed = [c for c in result.candidates if c.origin == "retimed"]
    # feasible in iteration 1: each later population has the kept plan retimed in place of one sample
    assert [c.iteration for c in retimed] == [2, 3, 4] and all(c.index == 0 for c in retimed)
    assert len([c for c in result.candidates if c.index < 6]) == 24
    iteration_1 = [c for c in result.candidates if c.iteration == 1 and c.violations == 0]
    kept = max(iteration_1, key=lambda c: (c.fitness, -c.index))
    free = [p["duration"] for p in kept.schedule[1:-1]]
    first = [p["duration"] for p in retimed[0].schedule[1:-1]]
    assert first == pytest.approx(np.clip(np.array(free) * planner_module.RETIME_FIRST_FACTOR, lower, upper))
    assert [p["end_effectors"] for p in retimed[0].schedule] == [p["end_effectors"] for p in kept.schedule]
    # the stand-in rejects free phases under 0.3 s: a retimed plan is kept only while all stay above
    for c in retimed:
        assert (c.violations == 0) == all(p["duration"] >= 0.3 for p in c.schedule[1:-1])
    assert result.objective_value <= duration(kept)


OWN_ITERATE = "multipliers of the candidate's own last iterate"
SLOW_PHASE_S = 0.4


class NearMissRetimingExecutor(SerialExecutor):
    """The stand-in, except that a retimed plan ends one row short, and optimised on from its own iterate
    (its outcome's warm start) it becomes feasible; records each payload's iteration budget."""

    def __init__(self) -> None:
        super().__init__()
        self.budgets: list[tuple[tuple, int]] = []

    def evaluate(self, fn, payloads, on_result=None, should_stop=None, should_interrupt=None):
        def evaluation(payload) -> TrajOptResult:
            self.budgets.append((payload.schedule, payload.max_iterations))
            result = cheap_evaluation(payload)
            warm = payload.warm_start or {}
            # sampled members: feasible only with every free phase of at least SLOW_PHASE_S, so that no
            # sampled plan undercuts a retimed one
            slow = sum(1 for p in payload.schedule if not p.fixed and p.duration < SLOW_PHASE_S)
            violations = 1 if "retimed_from" in warm else 0 if warm.get("lam_g") == OWN_ITERATE else slow
            return TrajOptResult(violations, payload.penalty * violations, {}, result.stats, result.trajectory,
                                 {"x": None, "lam_x": None, "lam_g": OWN_ITERATE})
        return super().evaluate(evaluation, payloads, on_result, should_stop, should_interrupt)


def test_min_time_optimises_a_retimed_near_miss_on_from_its_own_iterate(monkeypatch) -> None:
    monkeypatch.setattr(planner_module, "physics_check", lambda *args: None)
    request = request_for_scenario("flat", {"search": {"population_size": 6, "elites": 3, "max_iterations": 4,
                                                       "free_phases": 3, "seed": 4, "objective": "min_time",
                                                       "polish": False}})
    executor = NearMissRetimingExecutor()
    progress: list[Progress] = []
    result = Planner(executor).plan(request, on_progress=progress.append)
    by_key = {(c.iteration, c.index): c for c in result.candidates}
    continued = [c for c in result.candidates if c.origin == "retimed_continued"]
    population = request.scenario.search.population_size
    # iteration 1 feasible; 2 retimed, a near miss; 3 that one continued (member 0), kept; 4 the new plan
    # retimed, a near miss, with no population left: continued alone after the search (index 6)
    assert [(c.iteration, c.index) for c in continued] == [(3, 0), (4, population)]
    for c in continued:
        # the retimed member it continues: one population before, or the last population's
        tried = by_key[(c.iteration - 1, 0) if c.index == 0 else (c.iteration, 0)]
        assert tried.origin == "retimed" and tried.violations == 1 and c.schedule == tried.schedule
        assert c.violations == 0  # optimised on from its own iterate (the stand-in's marker)
    budgets = [n for schedule, n in executor.budgets if schedule_to_dicts(schedule) == continued[0].schedule]
    assert request.scenario.trajopt.final_continuation_iterations in budgets
    assert result.objective_value == pytest.approx(min(duration(c) for c in result.candidates if c.violations == 0))
    assert result.objective_value == pytest.approx(duration(continued[-1]))  # the one after the search is kept
    assert result.evaluations == 4 * population + 1
    # a task manager is told before that last solve starts, and sees the value it brings afterwards
    continuing = [i for i, p in enumerate(progress) if p.stage == "continuing"]
    assert len(continuing) == 1 and progress[continuing[0]].feasible_found
    assert "retimed near miss" in stage_text(progress[continuing[0]])
    assert progress[-1].best_objective == pytest.approx(duration(continued[-1]))


def test_min_time_returns_a_feasible_plan_over_shorter_infeasible_ones(monkeypatch) -> None:
    # A small penalty makes short infeasible candidates outrank long feasible ones in the fitness.
    result, _ = plan(monkeypatch, "min_time", penalty=-0.01)
    fittest = max(result.candidates, key=lambda c: c.fitness)
    assert fittest.violations > 0 and result.feasible
    assert result.objective_value == pytest.approx(min(duration(c) for c in result.candidates if c.violations == 0))


def test_a_first_compile_does_not_count_against_the_time_limit(monkeypatch) -> None:
    """A fresh machine compiles the derivatives before the first candidate (Talos: minutes of gcc); the
    request's time limit is for the search, so it starts after that, and the result says how long it took."""
    import time

    def slow_compile(*args, on_compile) -> bool:
        on_compile()
        time.sleep(1.5)
        return True

    monkeypatch.setattr(planner_module, "ensure_compiled", slow_compile)
    monkeypatch.setattr(planner_module, "physics_check", lambda *args: None)
    request = request_for_scenario("flat", {"search": {"population_size": 6, "elites": 3, "max_iterations": 2,
                                                       "free_phases": 3, "seed": 4, "time_limit": 1.0}})
    reports = []
    result = Planner(CheapExecutor()).plan(request, on_progress=reports.append)
    assert result.code is ErrorCode.SUCCESS and result.evaluations >= 1, result.message
    assert result.compile_time_s >= 1.5 and result.planning_time >= result.compile_time_s
    assert result.summary()["compile_time_s"] == result.compile_time_s
    # the first report says the run is compiling, before any candidate; every later one that it searches
    assert reports[0].stage == "compiling" and reports[0].evaluated == 0
    assert len(reports) > 1 and all(r.stage == "searching" for r in reports[1:])


def test_polish_that_breaks_the_plan_is_dropped(monkeypatch) -> None:
    result, _ = plan(monkeypatch, "min_time", polish=True)
    assert result.polish["violations_after"] == 7 and result.polish["kept"] is False
    assert result.feasible and result.violations == 0
    assert result.objective_value == pytest.approx(min(duration(c) for c in result.candidates if c.violations == 0))


def test_by_default_only_min_effort_is_polished(monkeypatch) -> None:
    # feasibility: the kept plan has 0 violations already; min_time: its schedule fixes its duration
    for objective in ("feasibility", "min_time"):
        result, _ = plan(monkeypatch, objective, polish=None)
        assert result.feasible and result.polish is None
    result, _ = plan(monkeypatch, "min_effort", polish=None)
    assert result.feasible and result.polish["iterations"] >= 0 and "kept" in result.polish
    with pytest.raises(PlanningError, match=r"polish = 'yes'; allowed true, false or null"):
        request_for_scenario("flat", {"search": {"polish": "yes"}})


def test_min_effort_keeps_the_least_effort_feasible_plan(monkeypatch) -> None:
    result, _ = plan(monkeypatch, "min_effort")
    assert result.cem_iterations == 4 and result.feasible
    feasible = [c for c in result.candidates if c.violations == 0]
    best = max(feasible, key=lambda c: c.fitness)
    assert result.objective_value == pytest.approx(integrated_squared_torque(result.trajectory))
    assert all(-10.0 < c.fitness <= 0.0 for c in feasible)  # every feasible plan ranks above any violation
    assert best.fitness == pytest.approx(-10 * result.objective_value / (result.objective_value + 1e5))


class NearMissExecutor(SerialExecutor):
    """Every sampled candidate ends ``violations`` rows short; a warm-started solve (the final
    continuation: it continues the best candidate's iterate) ends with ``continued`` rows."""

    def __init__(self, violations: int, continued: int) -> None:
        super().__init__()
        self.violations, self.continued, self.payloads = violations, continued, []

    def evaluate(self, fn, payloads, on_result=None, should_stop=None, should_interrupt=None):
        def evaluation(payload) -> TrajOptResult:
            self.payloads.append(payload)
            n = self.continued if payload.warm_start is not None else self.violations
            stats = SolveStats("fake", 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)
            return TrajOptResult(n, payload.penalty * n, {"touchdown": n} if n else {}, stats,
                                 fake_trajectory(payload.schedule, 10.0), {"x": np.full(3, float(n))})
        return super().evaluate(evaluation, payloads, on_result, should_stop, should_interrupt)


def plan_near_miss(monkeypatch, violations: int, continued: int, **trajopt):
    monkeypatch.setattr(planner_module, "physics_check", lambda *args: None)
    request = request_for_scenario("flat", {"search": {"population_size": 4, "elites": 2, "max_iterations": 2,
                                                       "free_phases": 3, "seed": 4, "time_limit": 0},
                                            "trajopt": trajopt})
    executor = NearMissExecutor(violations, continued)
    progress: list[Progress] = []
    return Planner(executor).plan(request, on_progress=progress.append), executor, progress


def test_a_search_without_a_feasible_plan_continues_its_best_near_miss(monkeypatch) -> None:
    result, executor, progress = plan_near_miss(monkeypatch, 2, 0)
    searched, final = executor.payloads[:-1], executor.payloads[-1]
    assert len(searched) == 8 and all(p.warm_start is None for p in searched)
    # the best candidate (ties: the first) goes on from its own iterate, with the final budget
    assert final.warm_start["x"].tolist() == [2.0, 2.0, 2.0] and final.stop_when_feasible
    assert final.schedule == searched[0].schedule and final.max_iterations == 150
    # its time limit: the candidates' scaled to that budget (180 s per 50 iterations), within the
    # workers' hard timeout (300 s) less a margin for one slow iteration
    assert final.time_limit_s == pytest.approx(min(180.0 * 150 / 50, planner_module.HARD_TIMEOUT_SHARE * 300.0))
    assert result.feasible and result.code is ErrorCode.SUCCESS and result.evaluations == 8
    assert result.final_continuation == {"violations_before": 2, "violations_after": 0, "fitness_before": -20.0,
                                         "fitness_after": 0.0, "kept": True, "iterations": 1, "status": "fake",
                                         "solve_time_s": 0.0, "peak_rss_mb": 0}
    assert result.message == "feasible plan found by the final continuation of the search's best candidate"
    assert result.summary()["final_continuation"]["kept"]
    continuing = [p for p in progress if p.stage == "continuing"]
    assert len(continuing) == 1 and continuing[0].best_violations == 2 and not continuing[0].feasible_found
    assert progress[-1].feasible_found and progress[-1].stage == "searching"


def test_a_final_continuation_that_ends_worse_is_not_kept(monkeypatch) -> None:
    result, _, _ = plan_near_miss(monkeypatch, 2, 5)
    assert result.code is ErrorCode.NO_FEASIBLE_PLAN and result.violations == 2
    assert result.final_continuation["violations_after"] == 5 and result.final_continuation["kept"] is False


@pytest.mark.parametrize("violations, iterations", [(101, 150), (2, 0)])
def test_no_final_continuation_far_from_feasible_or_when_switched_off(monkeypatch, violations: int,
                                                                     iterations: int) -> None:
    # beyond near_miss_violations (100) the candidate is not a near miss; 0 iterations: switched off
    result, executor, _ = plan_near_miss(monkeypatch, violations, 0, final_continuation_iterations=iterations)
    assert len(executor.payloads) == 8 and result.final_continuation is None
    assert result.code is ErrorCode.NO_FEASIBLE_PLAN


def test_a_feasible_search_is_not_continued(monkeypatch) -> None:
    result, executor, _ = plan_near_miss(monkeypatch, 0, 0)
    assert result.feasible and result.final_continuation is None and len(executor.payloads) == 1


def test_integrated_squared_torque_is_exact_for_linear_torques() -> None:
    traj = fake_trajectory((planner_module.Phase(("left_foot",), 1.0), planner_module.Phase(("left_foot",), 2.0)), 0.0)
    traj.tau[:, 6:] = 0.0
    traj.tau[:, 6] = [0.0, 3.0, 3.0]  # one joint: ramp 0 -> 3 N m over 1 s, then 3 N m for 2 s
    assert integrated_squared_torque(traj) == pytest.approx(3.0 + 18.0)  # int (3t)^2 dt + 9 * 2
    traj.tau[:, 0:6] = 100.0  # base rows are not actuated
    assert integrated_squared_torque(traj) == pytest.approx(21.0)


def test_objective_fitness_scales() -> None:
    traj = fake_trajectory((planner_module.Phase((), 2.5),), 20.0)
    effort = integrated_squared_torque(traj)
    assert Objective("min_time", -10.0, 1e5).fitness(2, traj) == pytest.approx(-22.5)
    assert Objective("feasibility", -10.0, 1e5).fitness(2, traj) == -20.0
    assert Objective("min_effort", -10.0, 1e5).fitness(0, traj) == pytest.approx(-10 * effort / (effort + 1e5))
    assert Objective("min_effort", -10.0, 1e5).fitness(1, traj) == -10.0
    with pytest.raises(PlanningError, match=r"allowed \['feasibility', 'min_time', 'min_effort'\]"):
        Objective("fastest", -10.0, 1e5)


# ---------------------------------------------------------------------------------------------
# the request path: PlannerOptions.objective / phase_duration / weight_bearing_phases, progress, sizes
# ---------------------------------------------------------------------------------------------
GROUND = {"name": "ground", "origin": [0, 0, 0], "normal": [0, 0, 1], "axis_u": [1, 0, 0], "half_length_u": 50.0,
          "half_length_v": 50.0, "friction": 0.8, "allowed_end_effectors": ["left_foot", "right_foot"]}


def rail(side: str, y: float, thickness: float) -> dict:
    return {"name": f"{side}_rail", "origin": [2.0, y, 0.95], "normal": [0, 0, 1], "axis_u": [1, 0, 0],
            "half_length_u": 5.0, "half_length_v": 0.01, "friction": 0.8, "thickness": thickness,
            "allowed_end_effectors": [f"{side}_hand"]}


def convert(surfaces=(), preset: str = "", goal=(0.3, 0.0, 0.0), **options):
    from tocsd_ros.client import build_request
    from tocsd_ros.ros.conversions import plan_request_from_msg

    request = build_request(preset=preset, surfaces=list(surfaces), goal=list(goal), constrain_full_posture=True,
                            options=options, validate=False)
    return plan_request_from_msg(request)


def test_objective_and_phase_duration_from_the_message() -> None:
    assert convert(preset="flat").scenario.search.objective == "feasibility"  # "" = the scenario's
    request = convert(preset="flat", objective="min_time", phase_duration=0.3)
    assert request.scenario.search.objective == "min_time"
    assert request.scenario.search.initial_log_duration == pytest.approx(math.log(0.3))
    with pytest.raises(PlanningError) as info:
        convert(preset="flat", objective="fastest")
    assert info.value.code is ErrorCode.INVALID_REQUEST
    assert "options.objective = 'fastest'" in info.value.message and "['feasibility', 'min_time', 'min_effort']" in info.value.message
    with pytest.raises(PlanningError, match=r"phase_duration = 2.0 s; allowed 0.202..0.705 s"):
        convert(preset="flat", phase_duration=2.0)


def test_weight_bearing_phases_from_the_message() -> None:
    """A custom climb can ask the search to redraw every flight (as the chimney preset does)."""
    assert convert([GROUND]).scenario.search.weight_bearing_phases == "contacts"  # "" = the scenario's
    assert convert(preset="chimney").scenario.search.weight_bearing_phases == "all"
    assert convert([GROUND], weight_bearing_phases="all").scenario.search.weight_bearing_phases == "all"
    with pytest.raises(PlanningError) as info:
        convert([GROUND], weight_bearing_phases="flights")
    assert info.value.code is ErrorCode.INVALID_REQUEST
    assert info.value.message == ("options.weight_bearing_phases = 'flights'; allowed ['contacts', 'all', 'off'] "
                                  "or '' (the scenario's)")


def test_progress_message_carries_the_objective_value() -> None:
    from tocsd_ros.ros.conversions import progress_msg

    progress = Progress("p", 2, 9, 0, -4.2, True, 12.5, [], objective="min_time", best_objective=4.2)
    msg = progress_msg(progress)
    assert (msg.objective, msg.best_objective, msg.feasible_found) == ("min_time", 4.2, True)
    progress.best_objective = None  # nothing feasible yet
    assert progress_msg(progress).best_objective == -1.0
    assert (msg.stage, msg.segment, msg.segments) == ("searching", 1, 1)
    progress.segment, progress.segments = 2, 3  # a task planned in segments (core/composition.py)
    assert (progress_msg(progress).segment, progress_msg(progress).segments) == (2, 3)
    progress.stage = "compiling"
    assert progress_msg(progress).stage == "compiling"


def test_custom_requests_derive_free_phases_and_duration_from_the_task() -> None:
    surfaces = [GROUND, rail("left", 0.45, 0.02), rail("right", -0.45, 0.02)]
    quarter_period = 0.5 * math.pi * math.sqrt(1.01927 / 9.81)  # Talos leg: base 1.019 m above the soles
    for goal, phases in (((0.3, 0, 0), 4), ((2.0, 0, 0), 10), ((3.0, 0, 0), 12), ((1.0, 0, 0.45), 8)):
        search = convert(surfaces, goal=goal).scenario.search
        assert search.free_phases == phases, goal  # 2 (swings per foot + 1)
        assert math.exp(search.initial_log_duration) == pytest.approx(quarter_period, rel=1e-3)
    assert convert(surfaces, goal=(2.0, 0, 0), free_phases=6).scenario.search.free_phases == 6  # given: kept
    handrails = convert(preset="handrails", goal=(2.0, 0, 0)).scenario.search
    assert (handrails.free_phases, handrails.initial_log_duration) == (10, -0.625)  # presets keep theirs
    # the chimney preset leaves its size open: a swing of each limb climbs 0.35 leg lengths there, and a
    # climb is planned in segments of at most 1 m (0.75 m each for 1.5 m), each search sized for one
    for dz, phases in ((0.5, 6), (1.0, 8), (1.5, 8), (3.0, 8)):
        chimney = convert(preset="chimney", goal=(0, 0, dz)).scenario.search
        assert (chimney.free_phases, chimney.initial_log_duration) == (phases, -1.1), dz
    one_search = convert(preset="chimney", goal=(0, 0, 3.0), segment_length=-1.0).scenario.search
    assert (one_search.segment_length, one_search.free_phases) == (0.0, 20)
    halves = convert(preset="chimney", goal=(0, 0, 3.0), segment_length=1.5).scenario.search
    assert (halves.segment_length, halves.free_phases) == (1.5, 12)  # 1.5 m: 5 swings of each limb
    with pytest.raises(PlanningError) as info:
        convert(preset="chimney", goal=(0, 0, 3.0), segment_length=25.0)
    assert info.value.message == ("options.segment_length = 25.0 m; allowed up to 20.0 m, 0 (the scenario's) or "
                                  "< 0 (one search)")
    with pytest.raises(PlanningError) as info:
        load_scenario("chimney", {"search": {"rise_per_swing": 0.0}})
    assert info.value.message == "rise_per_swing = 0.0; allowed (0, 2] leg lengths"


def test_thin_surface_over_a_starting_body_is_refused_before_any_search() -> None:
    from tocsd_ros.core.planner import check_start_clearance, fixed_phases

    for thickness, refused in ((0.0, True), (0.02, False)):
        request = convert([GROUND, rail("left", 0.45, thickness), rail("right", -0.45, thickness)], goal=(2, 0, 0))
        leading, _ = fixed_phases(request.scenario, TALOS.ee_names)
        if not refused:
            check_start_clearance(TALOS, request.environment, leading[0])
            continue
        with pytest.raises(PlanningError) as info:
            check_start_clearance(TALOS, request.environment, leading[0])
        assert info.value.code is ErrorCode.INVALID_REQUEST
        assert "'left_rail' has thickness 0" in info.value.message and "left_hand starts 0.168 m" in info.value.message
