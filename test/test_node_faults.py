"""The planner node under faults, each in its own node process (through ``tocsd_ros.bench.load``, which
``tocsd bench load`` / ``tocsd bench shutdown`` run at full size):

* SIGTERM / SIGINT while idle, mid-plan and with a request queued: exit 0 within 10 s, workers gone,
  repeated so that a race shows up;
* a worker SIGKILLed mid-plan: the plan completes and counts the candidate as crashed;
* the node SIGKILLed mid-plan: its workers die with it, the partial recording recovers, the next start
  reports it and plans.
"""
from __future__ import annotations

import signal

import pytest

MODES = ("idle", "plan", "queued", "idle", "plan", "queued")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    from tocsd_ros.bench import load

    env = load.ros_environment()
    client = load._client(env)
    try:
        yield load, env, client, tmp_path_factory.mktemp("faults")
    finally:
        client.close()


@pytest.mark.parametrize("index, mode", list(enumerate(MODES)))
def test_signal_stops_the_node_cleanly(bench, index, mode):
    load, env, client, workdir = bench
    signum = signal.SIGINT if index == 3 else signal.SIGTERM
    run = load.shutdown_once(workdir, env, mode, index, signum, client)
    print(run)
    log = (workdir / f"shutdown_{index}.log").read_text()
    assert run["exit"] == 0 and run["seconds"] <= 10, f"{run}\n{log[-3000:]}"
    assert run["orphan_workers"] == 0, run
    if mode != "idle":
        assert "signal received: stopping" in log and "stopped" in log
    assert not list((workdir / "plans").glob("*.partial")), "a recording was left open"


def test_worker_killed_mid_plan_costs_one_candidate(bench):
    load, env, _client, workdir = bench
    run = load.worker_killed(workdir, env)
    print(run)
    assert run["victim_pid"] is not None and run["crashed_candidates"] >= 1, run
    assert run["code"] in ("SUCCESS", "NO_FEASIBLE_PLAN") and run["status"] == "succeeded", run
    assert run["workers_after"] == 2, run


def test_node_killed_mid_plan_leaves_a_recoverable_recording(bench):
    load, env, _client, workdir = bench
    run = load.node_killed(workdir, env)
    print(run)
    assert run["orphan_workers"] == 0 and run["workers_gone_s"] < 5, run
    assert len(run["partials"]) == 1 and run["restart_reports_partial"], run
    assert run["restart_plan"] in ("SUCCESS", "NO_FEASIBLE_PLAN"), run  # planned as usual
    assert run["recovered"][0]["messages"] >= 1 + run["progress_before_kill"], run
