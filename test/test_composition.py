"""A long task planned in segments, each from the last one's end state (core/composition.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from test_trajopt import assert_physical
from tocsd_ros.core import trajopt
from tocsd_ros.core.composition import joined, segment_count, segment_goal, segment_scenario, start_after
from tocsd_ros.core.environment import make_environment
from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.params import SearchSettings, TaskGoal, load_scenario
from tocsd_ros.core.planner import Planner, request_for_scenario
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.schedule import make_phase
from tocsd_ros.core.verify import physics_check


def test_a_task_is_cut_into_equal_segments_no_longer_than_the_setting() -> None:
    climb = TaskGoal((0.0, 0.0, 3.0))
    assert segment_count(climb, SearchSettings()) == 1  # 0: one search
    assert [segment_count(climb, SearchSettings(segment_length=x)) for x in (1.0, 1.2, 3.0, 4.0)] == [3, 3, 1, 1]
    assert segment_count(TaskGoal((3.0, 4.0, 0.0)), SearchSettings(segment_length=2.0)) == 3  # |d| = 5 m
    part = segment_goal(climb, 3)
    assert part.base_displacement == pytest.approx((0.0, 0.0, 1.0)) and part.start is None
    chimney = load_scenario("chimney")
    first, second = (segment_scenario(chimney, i, 7, 0.0) for i in (0, 1))
    assert first.leading_phases == chimney.leading_phases and first.search.seed == 7
    # after the first segment (the jump onto the walls) each starts in the stance the last one ended in
    assert second.leading_phases == chimney.trailing_phases and second.search.seed == 8
    with pytest.raises(PlanningError) as info:
        load_scenario("chimney", {"search": {"segment_length": -1.0}})
    assert info.value.code is ErrorCode.INVALID_REQUEST
    assert info.value.message == "segment_length = -1.0; allowed [0, 20.0] m (0 = one segment)"


def trot(ee: list[str]) -> tuple:
    lf, rf, lh, rh = ee
    contacts = [ee, [lf, rh], ee, [rf, lh], ee]
    return tuple(make_phase(c, d, ee) for c, d in zip(contacts, (0.2, 0.3, 0.1, 0.3, 0.2)))


def test_a_solve_from_a_start_state_takes_its_node_whole() -> None:
    """The second step starts from the first one's last node: configuration, acceleration and forces."""
    robot = load_robot("solo12")
    flat = make_environment("flat", (), robot.ee_names, robot.surface_kinds)
    settings = load_scenario("solo12_flat").trajopt
    first = trajopt.solve_schedule(flat, TaskGoal((0.1, 0.0, 0.0), True), trot(robot.ee_names), settings,
                                   robot_name="solo12", max_iterations=100, stop_when_feasible=False)
    assert first.violations == 0, first.violated_groups
    start = start_after(first.trajectory)
    second = trajopt.solve_schedule(flat, TaskGoal((0.1, 0.0, 0.0), True, start), trot(robot.ee_names), settings,
                                    robot_name="solo12", max_iterations=100, stop_when_feasible=False)
    assert second.violations == 0, second.violated_groups
    a, b = first.trajectory, second.trajectory
    for key in ("q", "v", "a", "forces"):
        assert np.allclose(getattr(b, key)[0], getattr(a, key)[-1], atol=1e-9), key
    both = joined([a, b])
    assert len(both.times) == len(a.times) + len(b.times) - 1 and np.all(np.diff(both.times) > 0)
    assert both.duration == pytest.approx(a.duration + b.duration)
    feet = robot.body_positions(both.q[-1])[:4, 0] - robot.body_positions(both.q[0])[:4, 0]
    assert feet == pytest.approx([0.2] * 4, abs=1e-4)  # each foot made both steps
    assert_physical(physics_check(robot, flat, both), robot)
    with pytest.raises(PlanningError, match="does not start where the last one ended"):
        joined([b, a])


def test_a_long_walk_is_planned_in_segments_and_checked_as_one() -> None:
    request = request_for_scenario("solo12_flat", {"goal": {"base_displacement": (0.4, 0.0, 0.0)},
                                                   "search": {"segment_length": 0.2, "seed": 1, "workers": 1,
                                                              "executor": "serial"}})
    reports = []
    planner = Planner()
    try:
        result = planner.plan(request, on_progress=reports.append)
    finally:
        planner.close()
    assert result.feasible and result.code is ErrorCode.SUCCESS, result.message
    assert result.message == "feasible plan found in 2 segments"
    assert [(s["segment"], s["seed"], s["feasible"]) for s in result.segments] == [(1, 1, True), (2, 2, True)]
    assert result.evaluations == sum(s["evaluations"] for s in result.segments) == len(result.candidates)
    assert {c.segment for c in result.candidates} == {1, 2}
    robot = load_robot("solo12")
    traj = result.trajectory
    assert traj.duration == pytest.approx(sum(s["duration_s"] for s in result.segments))
    assert traj.q[-1][0] - traj.q[0][0] == pytest.approx(0.4, abs=1e-6)
    # both segments' trailing and leading four-foot stances meet at rest in the middle
    seam = len(traj.schedule) // 2
    assert traj.schedule[seam - 1].contacts == traj.schedule[seam].contacts == tuple(robot.ee_names)
    assert_physical(result.physics, robot, feasible_iterate=True)  # the search stops at a first feasible iterate
    assert result.physics == physics_check(robot, request.environment, traj)
    # progress counts from the request: segment 2's reports follow segment 1's
    assert {(r.segment, r.segments) for r in reports} == {(1, 2), (2, 2)}
    evaluated = [r.evaluated for r in reports]
    assert evaluated == sorted(evaluated) and evaluated[-1] == result.evaluations
    assert [r.elapsed for r in reports] == sorted(r.elapsed for r in reports)
    summary = result.summary()
    assert summary["segments"] == result.segments and summary["feasible"]


def test_a_failed_segment_ends_the_plan_and_says_which() -> None:
    """A segment that finds nothing feasible: the later ones are not planned (they would start from it)."""
    request = request_for_scenario("solo12_flat", {"goal": {"base_displacement": (0.4, 0.0, 0.0)},
                                                   "search": {"segment_length": 0.2, "seed": 1, "executor": "serial",
                                                              "population_size": 1, "elites": 1,
                                                              "max_iterations": 1},
                                                   "trajopt": {"max_solver_iterations": 2,
                                                               "final_continuation_iterations": 0,
                                                               "continuation_iterations": 0}})
    planner = Planner()
    try:
        result = planner.plan(dataclasses.replace(request))
    finally:
        planner.close()
    assert not result.feasible and result.code is ErrorCode.NO_FEASIBLE_PLAN
    assert result.message.startswith("segment 1 of 2: no feasible plan within 1 CEM iterations")
    assert len(result.segments) == 1 and result.violations == result.segments[0]["violations"] > 0


def test_the_report_counts_each_segment_of_the_runs_that_reached_it() -> None:
    from tocsd_ros.bench.experiments import Group, best_candidate, segments_section

    def part(index: int, feasible: bool, wall: float) -> dict:
        return {"segment": index, "feasible": feasible, "wall_time_s": wall}

    runs = [{"segment_count": 3, "segments": [part(1, True, 100.0), part(2, True, 300.0), part(3, True, 200.0)]},
            {"segment_count": 3, "segments": [part(1, True, 200.0), part(2, False, 500.0)]}]
    lines = segments_section([Group("chimney-high", "", runs), Group("handrails", "", [{"feasible": True}])])
    assert lines[-2] == "| chimney-high | – | 2 | 3 | 1: 2/2, 150.0 s; 2: 1/2, 400.0 s; 3: 1/1, 200.0 s |"
    assert segments_section([Group("handrails", "", [{"feasible": True}])]) == []
    # a failed run's best candidate is its failed segment's, not an earlier segment's feasible one
    failed = {"candidates": [{"segment": 1, "violations": 0}, {"segment": 2, "violations": 40},
                             {"segment": 2, "violations": 12}]}
    assert best_candidate(failed) == {"segment": 2, "violations": 12}
