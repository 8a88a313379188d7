"""Tests for the candidate executors (tocsd_ros.core.workers)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

# Spawned workers import the job functions by module name; the test dir is not a package
# (and "test" would clash with the stdlib), so put it on sys.path (children inherit it).
sys.path.insert(0, str(Path(__file__).resolve().parent))

import worker_jobs as jobs  # noqa: E402

from tocsd_ros.core.workers import (  # noqa: E402
    EvalFailure,
    ProcessExecutor,
    make_executor,
)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def pool() -> Iterator[ProcessExecutor]:
    executor = make_executor("process", workers=2, timeout_s=1.5)
    assert isinstance(executor, ProcessExecutor)
    pids = executor.pids()
    with executor:
        yield executor
    assert not any(alive(pid) for pid in pids + executor.pids())


def test_results_in_payload_order(pool: ProcessExecutor) -> None:
    seen: list[tuple[int, Any, int]] = []
    results = pool.evaluate(
        jobs.square, list(range(10)),
        on_result=lambda i, r: seen.append((i, r, threading.get_ident())),
    )
    assert results == [x * x for x in range(10)]
    assert sorted(i for i, _, _ in seen) == list(range(10))  # exactly once each
    assert all(tid == threading.get_ident() for _, _, tid in seen)
    assert pool.workers == 2 and len(pool.pids()) == 2


def test_exception_becomes_failure_and_worker_survives(pool: ProcessExecutor) -> None:
    before = pool.pids()
    results = pool.evaluate(jobs.fail_if_negative, [1.0, -2.0, 3.0, -4.0, 5.0])
    assert results[0::2] == [1.0, 3.0, 5.0]
    assert results[1] == EvalFailure("error: ValueError: negative input -2.0")
    assert "Traceback" in results[1].detail
    assert results[3].reason.startswith("error: ValueError")
    assert pool.pids() == before


def test_crash_costs_one_candidate_and_pool_is_repaired(pool: ProcessExecutor) -> None:
    before = pool.pids()
    results = pool.evaluate(jobs.die_if_negative, [1.0, -1.0, 2.0, 3.0, 4.0, 5.0])
    assert results[1] == EvalFailure("crashed")
    assert results[0] == 1.0 and results[2:] == [2.0, 3.0, 4.0, 5.0]
    after = pool.pids()
    assert len(after) == 2
    assert len(set(before) - set(after)) == 1  # exactly the crashed worker was replaced
    assert not any(alive(pid) for pid in set(before) - set(after))
    assert pool.evaluate(jobs.square, [2, 3]) == [4, 9]


def test_timeout_costs_one_candidate_and_kills_the_hung_worker(pool: ProcessExecutor) -> None:
    before = pool.pids()
    t0 = time.monotonic()
    results = pool.evaluate(jobs.sleep_then_return, [0.05, 30.0, 0.05, 0.05, 0.05])
    elapsed = time.monotonic() - t0
    assert results[1] == EvalFailure("timeout")
    assert results[0::2] == [0.05] * 3 and results[3] == 0.05
    assert elapsed < 5.0
    replaced = set(before) - set(pool.pids())
    assert len(replaced) == 1 and not any(alive(pid) for pid in replaced)
    assert pool.evaluate(jobs.square, [4]) == [16]


def test_should_stop_cancels_unstarted_payloads(pool: ProcessExecutor) -> None:
    stop = threading.Event()
    results = pool.evaluate(
        jobs.sleep_then_return, [0.2] * 10,
        on_result=lambda i, r: stop.set(), should_stop=stop.is_set,
    )
    done = [r for r in results if r == 0.2]
    cancelled = [r for r in results if r == EvalFailure("cancelled")]
    assert len(done) + len(cancelled) == 10
    assert 1 <= len(done) <= 2  # only what the two workers had already started
    # Already stopped: nothing starts at all.
    assert pool.evaluate(jobs.square, [1, 2], should_stop=lambda: True) == [
        EvalFailure("cancelled")
    ] * 2


def test_workers_are_reused_across_calls(pool: ProcessExecutor) -> None:
    pids = pool.pids()
    first = pool.evaluate(jobs.count_calls, list(range(6)))
    second = pool.evaluate(jobs.count_calls, list(range(6)))
    assert pool.pids() == pids
    assert {pid for pid, _ in first + second} <= set(pids)
    # Per-process counters keep counting in the second call: the module state survived.
    last_first = {pid: n for pid, n in first}
    for pid, n in second:
        assert n > last_first.get(pid, 0)
    # a worker that got no job (the other took them all) counts 0
    assert sum(max((n for p, n in first + second if p == pid), default=0) for pid in pids) >= 12


def test_unpicklable_payload_and_result_are_errors(pool: ProcessExecutor) -> None:
    results = pool.evaluate(jobs.return_unpicklable, [0])
    assert results[0].reason.startswith("error: ")
    results = pool.evaluate(jobs.square, [threading.Lock(), 3])
    assert results[0].reason.startswith("error: TypeError") and results[1] == 9


def test_callback_exception_propagates_and_pool_recovers(pool: ProcessExecutor) -> None:
    def boom(i: int, r: Any) -> None:
        raise KeyError("callback")

    with pytest.raises(KeyError):
        pool.evaluate(jobs.sleep_then_return, [0.01, 0.3, 0.3], on_result=boom)
    assert pool.evaluate(jobs.square, [5, 6, 7]) == [25, 36, 49]


def test_workers_start_with_single_threaded_blas(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "8")
    with ProcessExecutor(workers=1) as executor:
        assert executor.evaluate(jobs.env_value, ["MKL_NUM_THREADS"]) == ["1"]
        # The exec-time environment (after the worker is up), i.e. before numpy was imported.
        pid = executor.pids()[0]
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        assert b"OMP_NUM_THREADS=1" in environ and b"OPENBLAS_NUM_THREADS=1" in environ
    assert os.environ["OMP_NUM_THREADS"] == "8"  # the parent's environment is restored
    assert not alive(pid)


def test_workers_hand_large_freed_blocks_back_to_the_system() -> None:
    # a worker's peak otherwise grows with the solves it has run (workers.HEAP_ENV)
    with ProcessExecutor(workers=1) as executor:
        assert executor.evaluate(jobs.freed_block_returned_mb, [None]) == [pytest.approx(8.0, abs=0.5)]
    # the same job in a process started with glibc's defaults keeps the block (a dask cluster leaves its
    # MALLOC_TRIM_THRESHOLD_ in this process's environment, which also fixes glibc's threshold)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    defaults = subprocess.run([sys.executable, "-c", "import worker_jobs; print(worker_jobs.freed_block_returned_mb(None))"],
                              cwd=Path(jobs.__file__).parent, env=env, capture_output=True, text=True, check=True)
    assert float(defaults.stdout) == pytest.approx(0.0, abs=0.5)


def test_initializer_runs_in_each_worker() -> None:
    with make_executor("process", workers=2, initializer=jobs.set_marker, initargs=("ready",)) as ex:
        assert ex.evaluate(jobs.read_marker, [0, 1, 2]) == ["ready"] * 3
    with make_executor("process", workers=1, initializer=jobs.failing_initializer) as ex:
        with pytest.raises(RuntimeError, match="initializer"):
            ex.evaluate(jobs.square, [1])


def test_closed_executor_rejects_work() -> None:
    ex = make_executor("process", workers=1)
    pids = ex.pids()
    ex.close()
    ex.close()  # idempotent
    assert not any(alive(pid) for pid in pids)
    with pytest.raises(RuntimeError, match="closed"):
        ex.evaluate(jobs.square, [1])


def test_serial_backend() -> None:
    seen: list[int] = []
    with make_executor("serial", initializer=jobs.set_marker, initargs=("serial",)) as ex:
        assert ex.workers == 1
        results = ex.evaluate(jobs.fail_if_negative, [1.0, -1.0, 2.0], on_result=lambda i, r: seen.append(i))
        assert results[0] == 1.0 and results[2] == 2.0
        assert results[1] == EvalFailure("error: ValueError: negative input -1.0")
        assert seen == [0, 1, 2]
        assert ex.evaluate(jobs.read_marker, [0]) == ["serial"]
        calls = iter([False, True, True])
        assert ex.evaluate(jobs.square, [3, 4, 5], should_stop=lambda: next(calls)) == [
            9, EvalFailure("cancelled"), EvalFailure("cancelled")
        ]


def test_unknown_kind() -> None:
    with pytest.raises(ValueError, match="unknown executor kind"):
        make_executor("threads")


def test_dask_backend_on_local_cluster() -> None:
    pytest.importorskip("distributed", reason="dask.distributed is not installed")
    with make_executor("dask", workers=2, timeout_s=1.0) as ex:
        assert ex.workers == 2
        seen: list[int] = []
        results = ex.evaluate(jobs.square, list(range(8)), on_result=lambda i, r: seen.append(i))
        assert results == [x * x for x in range(8)]
        assert sorted(seen) == list(range(8))
        errors = ex.evaluate(jobs.fail_if_negative, [1.0, -1.0])
        assert errors[0] == 1.0 and errors[1] == EvalFailure("error: ValueError: negative input -1.0")
        # Workers are single-threaded for BLAS.
        assert ex.evaluate(jobs.env_value, ["OMP_NUM_THREADS"]) == ["1"]
        crashed = ex.evaluate(jobs.die_if_negative, [1.0, -1.0, 2.0])
        assert crashed == [1.0, EvalFailure("crashed"), 2.0]
        timed = ex.evaluate(jobs.sleep_then_return, [0.05, 30.0, 0.05])
        assert timed == [0.05, EvalFailure("timeout"), 0.05]
        assert ex.evaluate(jobs.square, [3]) == [9]
        assert ex.evaluate(jobs.square, [1, 2], should_stop=lambda: True) == [
            EvalFailure("cancelled")
        ] * 2
    with make_executor("dask", workers=1, initializer=jobs.set_marker, initargs=("dask",)) as ex:
        assert ex.evaluate(jobs.read_marker, [0, 1]) == ["dask", "dask"]
