"""The bi-level planner end to end on small flat-ground problems (real TO in real worker processes)."""
from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from tocsd_ros.core.errors import ErrorCode
from tocsd_ros.core.planner import Planner, request_for_scenario
from tocsd_ros.core.workers import make_executor


def flat_request(trajopt: dict | None = None, **search):
    settings = {"population_size": 4, "elites": 2, "max_iterations": 2, "free_phases": 4, "seed": 5, **search}
    return request_for_scenario("flat", {"search": settings, "trajopt": trajopt or {}})


def test_flat_plan_is_feasible_with_progress_and_physics_check() -> None:
    progress = []
    with make_executor("process", 2) as executor:
        result = Planner(executor).plan(flat_request(), on_progress=progress.append)
    assert result.code is ErrorCode.SUCCESS and result.feasible and result.violations == 0
    assert 1 <= result.cem_iterations <= 2
    assert result.trajectory is not None and len(result.trajectory.times) == result.trajectory.q.shape[0]
    assert len(result.schedule) == 4 + 2  # free phases + the scenario's leading and trailing phases
    assert result.trajectory.q[-1, 0] - result.trajectory.q[0, 0] == pytest.approx(0.3, abs=1e-4)
    assert progress and progress[-1].feasible_found
    assert [p.evaluated for p in progress] == sorted(p.evaluated for p in progress)
    assert result.physics.max_base_wrench_residual < 1e-2 and result.physics.worst_effort_ratio <= 1 + 1e-4
    assert result.polish is None  # feasibility: the first feasible plan is returned as it is
    # every solved candidate reports its worker's memory high-water mark (a built Talos solver: > 100 MB)
    assert all(c.peak_rss_mb > 100 for c in result.candidates if c.violations is not None)
    assert result.summary()["worker_peak_rss_mb"] == max(c.peak_rss_mb for c in result.candidates if c.peak_rss_mb)


def iteration_one(workers: int) -> dict[int, list[dict]]:
    # 3 solver iterations: nothing becomes feasible, so the whole first population is evaluated.
    request = request_for_scenario("flat", {"search": {"population_size": 4, "elites": 2, "max_iterations": 1,
                                                       "free_phases": 3, "seed": 11, "polish": False},
                                            "trajopt": {"max_solver_iterations": 3}})
    with make_executor("process", workers) as executor:
        result = Planner(executor).plan(request)
    assert result.evaluations == 4 and result.code is ErrorCode.NO_FEASIBLE_PLAN
    return {c.index: c.schedule for c in result.candidates if c.iteration == 1}


def test_same_seed_same_candidates_whatever_the_worker_count() -> None:
    assert iteration_one(1) == iteration_one(2)


def test_worker_killed_mid_evaluation_costs_one_candidate() -> None:
    request = flat_request(max_iterations=1, polish=False)
    executor = make_executor("process", 2)
    victims: list[int] = []

    def kill_one_worker() -> None:
        time.sleep(1.0)  # candidates are being solved (building the solver alone takes seconds)
        victims.append(executor.pids()[0])
        os.kill(victims[0], signal.SIGKILL)

    killer = threading.Thread(target=kill_one_worker)
    try:
        killer.start()
        result = Planner(executor).plan(request)
        killer.join()
        assert victims and victims[0] not in executor.pids() and len(executor.pids()) == 2  # pool repaired
    finally:
        executor.close()
    failures = [c for c in result.candidates if c.failure is not None]
    assert [c.failure for c in failures] == ["crashed"]
    assert failures[0].violations is None
    assert any(c.violations is not None for c in result.candidates)  # the plan went on
    assert result.code in (ErrorCode.SUCCESS, ErrorCode.NO_FEASIBLE_PLAN)


def test_dask_backend_evaluates_a_population() -> None:
    pytest.importorskip("dask.distributed")
    request = request_for_scenario("flat", {"search": {"population_size": 2, "elites": 1, "max_iterations": 1,
                                                       "free_phases": 2, "seed": 2, "polish": False}})
    with make_executor("dask", 2) as executor:
        result = Planner(executor).plan(request)
    assert result.evaluations >= 1 and all(c.failure is None for c in result.candidates)
    assert result.code in (ErrorCode.SUCCESS, ErrorCode.NO_FEASIBLE_PLAN)


def test_cancel_between_candidates_returns_best_so_far() -> None:
    stop = threading.Event()
    request = flat_request({"max_solver_iterations": 3}, seed=9)  # nothing feasible in 3 iterations
    with make_executor("process", 1) as executor:
        result = Planner(executor).plan(request, on_progress=lambda p: stop.set(), should_cancel=stop.is_set)
    assert result.code is ErrorCode.CANCELLED and "cancelled" in result.message
    assert result.evaluations == 1 and result.trajectory is not None  # the best (only) candidate so far
