"""Evaluate candidates ``fn(payload)`` in long-lived worker processes.

Workers are reused across ``evaluate()`` calls so that ``fn`` can keep process-local caches
(e.g. a built NLP solver) in module globals. A candidate that crashes its worker or overruns
the timeout costs that candidate only: it becomes an ``EvalFailure`` and the worker is replaced.

Backends (``make_executor(kind=...)``):

- ``"process"``: our own pool of ``multiprocessing`` spawn-context workers (never fork: the
  parent may hold rclpy/DDS threads), one pipe each, started with single-threaded BLAS.
- ``"serial"``: in-process, for debugging; no timeouts, a crash takes the caller down.
- ``"dask"``: a ``dask.distributed`` cluster, either given by ``address`` or an owned
  ``LocalCluster`` on 127.0.0.1.

Not thread-safe: one ``evaluate()`` at a time per executor.
"""

from __future__ import annotations

import ctypes
import logging
import os
import pickle
import signal
import sys
import threading
import time
import traceback
import uuid
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing import get_context
from multiprocessing.connection import Connection, wait
from typing import Any, Callable, Iterator, Protocol, Sequence, TypeVar

_log = logging.getLogger(__name__)

# Several workers each running a multi-threaded BLAS oversubscribe the CPU badly.
SINGLE_THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}
# glibc keeps freed heap pages for reuse, so a long-lived worker's peak grows with the solves it has run
# (handrails set, 1c90cb6: 477 MB in seed 1, 499.5 MB from seed 2 on, 521 MB from seed 7's near-miss
# continuation on). Blocks of 4 MiB and more (Ipopt's and MUMPS' matrices and factors) mapped on their own
# go back to the system when freed (1 MiB: a fifth slower, their pages faulted in at every factorisation).
HEAP_ENV: dict[str, str] = {"MALLOC_MMAP_THRESHOLD_": str(4 * 2**20)}
WORKER_ENV: dict[str, str] = {**SINGLE_THREAD_ENV, **HEAP_ENV}

# How often evaluate() re-checks should_stop() while waiting for results.
_STOP_POLL_S = 0.05
# Grace period for a worker to exit after the stop message before it is killed.
_CLOSE_GRACE_S = 2.0
# After an interrupt (SIGUSR1), how long a running candidate gets to return its best iterate before its
# worker is killed and replaced (a solve still building its problem does not see the signal).
INTERRUPT_GRACE_S = 1.0
INTERRUPT_SIGNAL = signal.SIGUSR1
_INTERRUPT_HOOKS: list[Callable[[], None]] = []


def add_interrupt_hook(hook: Callable[[], None]) -> None:
    """Register ``hook()`` to run in a worker process when the parent interrupts its running candidate
    (e.g. make the solver's iteration callback stop at its next iterate). Modules register at import."""
    if hook not in _INTERRUPT_HOOKS:
        _INTERRUPT_HOOKS.append(hook)


def _on_interrupt(signum: int, frame: object) -> None:
    for hook in list(_INTERRUPT_HOOKS):
        try:
            hook()
        except Exception:  # an interrupt must never take the worker down
            pass

OnResult = Callable[[int, Any], None]
ShouldStop = Callable[[], bool]


@dataclass(frozen=True)
class EvalFailure:
    """A candidate that produced no result.

    ``reason`` is ``"crashed"``, ``"timeout"``, ``"cancelled"`` or ``"error: <Type>: <msg>"``;
    ``detail`` holds the traceback text for errors (not part of equality).
    """

    reason: str
    detail: str = field(default="", compare=False)


class CandidateExecutor(Protocol):
    workers: int

    def evaluate(
        self,
        fn: Callable[[Any], Any],
        payloads: Sequence[Any],
        on_result: OnResult | None = None,
        should_stop: ShouldStop | None = None,
        should_interrupt: ShouldStop | None = None,
    ) -> list[Any]:
        """Run ``fn`` on every payload; results in payload order, each ``fn``'s return value
        or an ``EvalFailure``. ``on_result(index, result)`` is called in the caller's thread
        exactly once per payload as it completes (failures and cancellations included).
        Once ``should_stop()`` returns true, payloads not yet started are not started and
        get ``EvalFailure("cancelled")``; running ones finish. Once ``should_interrupt()``
        returns true, running ones are interrupted too (process pool: the interrupt hooks run
        in the worker, whose ``fn`` then returns early; a worker that has not answered
        ``INTERRUPT_GRACE_S`` later is replaced and its payload gets ``EvalFailure("cancelled")``);
        payloads not yet started are cancelled as by ``should_stop``."""
        ...

    def close(self) -> None: ...


def _error(exc: BaseException) -> EvalFailure:
    return EvalFailure(
        f"error: {type(exc).__name__}: {exc}",
        "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
    )


class _Collector:
    """Results in payload order plus the exactly-once ``on_result`` notification."""

    def __init__(self, n: int, on_result: OnResult | None) -> None:
        self.results: list[Any] = [None] * n
        self._on_result = on_result

    def put(self, index: int, result: Any) -> None:
        self.results[index] = result
        if self._on_result is not None:
            self._on_result(index, result)


_E = TypeVar("_E", bound="_ExecutorBase")


class _ExecutorBase:
    def __enter__(self: _E) -> _E:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError


# ---------------------------------------------------------------------------------------------
# serial
# ---------------------------------------------------------------------------------------------
class SerialExecutor(_ExecutorBase):
    """Runs ``fn`` in the calling process; the timeout is not enforced."""

    def __init__(
        self, initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()
    ) -> None:
        self.workers = 1
        if initializer is not None:
            initializer(*initargs)

    def evaluate(
        self,
        fn: Callable[[Any], Any],
        payloads: Sequence[Any],
        on_result: OnResult | None = None,
        should_stop: ShouldStop | None = None,
        should_interrupt: ShouldStop | None = None,
    ) -> list[Any]:
        out = _Collector(len(payloads), on_result)
        for i, payload in enumerate(payloads):
            if (should_stop is not None and should_stop()) or (should_interrupt is not None and should_interrupt()):
                result: Any = EvalFailure("cancelled")
            else:
                try:
                    result = fn(payload)
                except Exception as exc:  # the candidate failed, not the planner
                    result = _error(exc)
            out.put(i, result)
        return out.results

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------------------------
# process
# ---------------------------------------------------------------------------------------------
def _worker_main(
    conn: Connection, initializer: Callable[..., None] | None, initargs: tuple[Any, ...]
) -> None:
    """Worker loop. Messages to the parent: ("ready",), ("init_error", text),
    ("ok", result), ("error", reason, detail). A ``None`` request means exit."""
    # Ctrl-C in the terminal reaches the whole process group; shutdown is the parent's call.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(INTERRUPT_SIGNAL, _on_interrupt)
    _die_with_parent()
    if initializer is not None:
        try:
            initializer(*initargs)
        except Exception as exc:
            conn.send(("init_error", _error(exc).detail))
            return
    conn.send(("ready",))
    while True:
        try:
            request = conn.recv_bytes()
        except (EOFError, OSError):  # parent gone: nobody to work for
            return
        if not request:
            return
        try:
            fn, payload = pickle.loads(request)
            reply: tuple[Any, ...] = ("ok", fn(payload))
            data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            failure = _error(exc)
            data = pickle.dumps(("error", failure.reason, failure.detail))
        conn.send_bytes(data)


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this worker when its parent dies (a parent killed mid-plan would otherwise
    leave a worker solving for nobody); elsewhere the closed pipe ends the loop at the next request.
    Linux fires this when the parent *thread* that started the worker ends, so pools are started and
    repaired from long-lived threads (main thread, the node's executor threads)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
        except OSError:
            pass


_ENV_LOCK = threading.Lock()


@contextmanager
def _environ(overrides: dict[str, str]) -> Iterator[None]:
    """Temporarily set variables in os.environ: a spawned child inherits the environment at
    exec time, and multiprocessing has no per-process ``env`` argument."""
    with _ENV_LOCK:
        saved = {key: os.environ.get(key) for key in overrides}
        os.environ.update(overrides)
        try:
            yield
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@dataclass
class _Worker:
    process: Any  # multiprocessing.context.SpawnProcess
    conn: Connection
    ready: bool = False
    job: int | None = None  # payload index being evaluated
    deadline: float = float("inf")
    interrupted: bool = False  # the running job was interrupted; a missed deadline = "cancelled"


class ProcessExecutor(_ExecutorBase):
    """Pool of spawn-context worker processes with crash and timeout isolation."""

    def __init__(
        self,
        workers: int | None = None,
        timeout_s: float | None = None,
        initializer: Callable[..., None] | None = None,
        initargs: tuple[Any, ...] = (),
        env: dict[str, str] | None = None,
    ) -> None:
        n = workers if workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise ValueError(f"workers must be >= 1, got {n}")
        if timeout_s is not None and not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.workers = n
        self.timeout_s = timeout_s
        self._ctx = get_context("spawn")
        self._initializer = initializer
        self._initargs = initargs
        self._env = dict(WORKER_ENV if env is None else env)
        self._closed = False
        self._pool: list[_Worker] = []
        try:
            for _ in range(n):
                self._pool.append(self._spawn())
        except BaseException:
            self.close()
            raise

    def pids(self) -> list[int]:
        """PIDs of the current worker processes (for tests and diagnostics)."""
        return [w.process.pid for w in self._pool]

    def _spawn(self) -> _Worker:
        parent_conn, child_conn = self._ctx.Pipe(duplex=True)
        # daemon: multiprocessing's atexit hook kills the workers if close() is never called.
        proc = self._ctx.Process(
            target=_worker_main,
            args=(child_conn, self._initializer, self._initargs),
            name="tocsd-worker",
            daemon=True,
        )
        with _environ(self._env):
            proc.start()
        child_conn.close()
        return _Worker(proc, parent_conn)

    @staticmethod
    def _stop(worker: _Worker) -> None:
        if worker.process.is_alive():
            worker.process.kill()  # SIGKILL to this child's PID only
        worker.process.join()
        worker.conn.close()
        worker.process.close()

    def _replace(self, slot: int) -> None:
        self._stop(self._pool[slot])
        self._pool[slot] = self._spawn()

    def evaluate(
        self,
        fn: Callable[[Any], Any],
        payloads: Sequence[Any],
        on_result: OnResult | None = None,
        should_stop: ShouldStop | None = None,
        should_interrupt: ShouldStop | None = None,
    ) -> list[Any]:
        if self._closed:
            raise RuntimeError("executor is closed")
        out = _Collector(len(payloads), on_result)
        pending = deque(range(len(payloads)))
        interrupted = False
        try:
            while pending or self._busy():
                if not interrupted and should_interrupt is not None and should_interrupt():
                    interrupted = True
                    self._interrupt_running()
                if pending and (interrupted or (should_stop is not None and should_stop())):
                    while pending:
                        out.put(pending.popleft(), EvalFailure("cancelled"))
                for slot, worker in enumerate(self._pool):
                    if pending and worker.ready and worker.job is None:
                        self._submit(slot, fn, pending, payloads, out)
                if pending or self._busy():
                    poll = (should_stop is not None and bool(pending)) or (
                        should_interrupt is not None and not interrupted)
                    self._wait(out, poll=poll)
        finally:
            # Only reached with jobs in flight if on_result/should_stop raised: their late
            # replies would be mistaken for the next call's results, so drop those workers.
            for slot, worker in enumerate(self._pool):
                if worker.job is not None:
                    self._replace(slot)
        return out.results

    def _busy(self) -> bool:
        return any(w.job is not None for w in self._pool)

    def _interrupt_running(self) -> None:
        """Signal every worker with a job to stop it early; give each INTERRUPT_GRACE_S to answer."""
        end = time.monotonic() + INTERRUPT_GRACE_S
        for w in self._pool:
            if w.job is not None and not w.interrupted:
                w.interrupted = True
                w.deadline = min(w.deadline, end)
                try:
                    os.kill(w.process.pid, INTERRUPT_SIGNAL)  # this child's PID only
                except (ProcessLookupError, TypeError):
                    pass  # already gone: its sentinel reports it

    def _submit(
        self,
        slot: int,
        fn: Callable[[Any], Any],
        pending: deque[int],
        payloads: Sequence[Any],
        out: _Collector,
    ) -> None:
        index = pending.popleft()
        try:
            data = pickle.dumps((fn, payloads[index]), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # unpicklable payload: that candidate's problem only
            out.put(index, _error(exc))
            return
        worker = self._pool[slot]
        try:
            worker.conn.send_bytes(data)
        except OSError:  # died while idle: replace it and retry this payload later
            pending.appendleft(index)
            self._replace(slot)
            return
        worker.job = index
        worker.interrupted = False
        worker.deadline = time.monotonic() + self.timeout_s if self.timeout_s else float("inf")

    def _wait(self, out: _Collector, poll: bool) -> None:
        watched: dict[Any, int] = {}
        for slot, w in enumerate(self._pool):
            if w.job is not None or not w.ready:
                watched[w.conn] = slot
                watched[w.process.sentinel] = slot
        now = time.monotonic()
        timeout = min((w.deadline for w in self._pool), default=float("inf")) - now
        if poll:
            timeout = min(timeout, _STOP_POLL_S)
        ready = wait(list(watched), timeout=None if timeout == float("inf") else max(timeout, 0.0))
        for slot in sorted({watched[obj] for obj in ready}):
            self._collect(slot, out)
        now = time.monotonic()
        for slot, w in enumerate(self._pool):
            if w.job is not None and now >= w.deadline:
                out.put(w.job, EvalFailure("cancelled" if w.interrupted else "timeout"))
                w.job = None
                self._replace(slot)

    def _collect(self, slot: int, out: _Collector) -> None:
        worker = self._pool[slot]
        message: tuple[Any, ...] | None = None  # None: pipe closed or process gone
        try:
            if worker.conn.poll():
                message = pickle.loads(worker.conn.recv_bytes())
        except (EOFError, OSError):
            pass
        except Exception as exc:  # the result does not unpickle in the parent
            failure = _error(exc)
            message = ("error", failure.reason, failure.detail)
        if message is None:
            if not worker.ready:
                raise RuntimeError(
                    f"worker process exited during start-up (exit code {worker.process.exitcode})"
                )
            if worker.job is not None:
                out.put(worker.job, EvalFailure("cancelled" if worker.interrupted else "crashed"))
                worker.job = None
            self._replace(slot)
            return
        kind = message[0]
        if kind == "ready":
            worker.ready = True
        elif kind == "init_error":
            raise RuntimeError(f"worker initializer failed:\n{message[1]}")
        elif worker.job is not None:
            result = message[1] if kind == "ok" else EvalFailure(message[1], message[2])
            index, worker.job, worker.deadline = worker.job, None, float("inf")
            worker.interrupted = False
            out.put(index, result)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for w in self._pool:
            try:
                w.conn.send_bytes(b"")  # empty request = exit
            except OSError:
                pass
        end = time.monotonic() + _CLOSE_GRACE_S
        for w in self._pool:
            w.process.join(max(0.0, end - time.monotonic()))
            self._stop(w)
        self._pool.clear()


# ---------------------------------------------------------------------------------------------
# dask
# ---------------------------------------------------------------------------------------------
_DASK_INIT_LOCK = threading.Lock()
_DASK_INIT_DONE: set[str] = set()  # executor tokens initialised in this dask worker process


def _dask_call(
    token: str,
    initializer: Callable[..., None],
    initargs: tuple[Any, ...],
    fn: Callable[[Any], Any],
    payload: Any,
) -> Any:
    """Runs the initializer once per worker process (also after a worker restart) before fn."""
    with _DASK_INIT_LOCK:
        if token not in _DASK_INIT_DONE:
            initializer(*initargs)
            _DASK_INIT_DONE.add(token)
    return fn(payload)


class DaskExecutor(_ExecutorBase):
    """Evaluates on a dask.distributed cluster.

    At most ``workers`` (total worker threads) tasks are in flight, so a submitted task starts
    at once and the timeout measures its run time, not its queueing time. A timed-out task's
    worker is restarted when it is nanny-managed (a Python thread cannot be interrupted).
    """

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        timeout_s: float | None = None,
        initializer: Callable[..., None] | None = None,
        initargs: tuple[Any, ...] = (),
    ) -> None:
        from distributed import Client, LocalCluster

        if timeout_s is not None and not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.timeout_s = timeout_s
        self._init = (uuid.uuid4().hex, initializer, initargs) if initializer else None
        self._cluster: Any = None
        if address is None:
            n = workers if workers is not None else (os.cpu_count() or 1)
            self._cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, env=dict(WORKER_ENV),
                # A crashing candidate must not be retried on other workers (default: 3).
                scheduler_kwargs={"allowed_failures": 0},
            )
            self._client = Client(self._cluster)
        else:
            # External workers get BLAS limits from dask's own "pre-spawn-environ" config.
            self._client = Client(address)
        self.workers = self._threads()

    def _threads(self) -> int:
        return max(1, sum(self._client.nthreads().values()))

    def evaluate(
        self,
        fn: Callable[[Any], Any],
        payloads: Sequence[Any],
        on_result: OnResult | None = None,
        should_stop: ShouldStop | None = None,
        should_interrupt: ShouldStop | None = None,
    ) -> list[Any]:
        import asyncio  # distinct TimeoutError before Python 3.11 (ROS 2 Humble)

        from distributed import wait as dask_wait

        self.workers = self._threads()  # an external cluster may have scaled
        out = _Collector(len(payloads), on_result)
        pending = deque(range(len(payloads)))
        running: dict[Any, tuple[int, float]] = {}  # future -> (index, deadline)
        try:
            while pending or running:
                if should_interrupt is not None and should_interrupt():
                    for future, (index, _deadline) in list(running.items()):
                        del running[future]
                        future.cancel()  # a dask task cannot be interrupted: abandoned, reported as cancelled
                        out.put(index, EvalFailure("cancelled"))
                if pending and (should_stop is not None and should_stop()
                                or should_interrupt is not None and should_interrupt()):
                    while pending:
                        out.put(pending.popleft(), EvalFailure("cancelled"))
                while pending and len(running) < self.workers:
                    index = pending.popleft()
                    running[self._submit(fn, payloads[index])] = (index, self._deadline())
                if not running:
                    continue
                timeout = min(d for _, d in running.values()) - time.monotonic()
                if should_stop is not None and pending:
                    timeout = min(timeout, _STOP_POLL_S)
                try:
                    done, _ = dask_wait(
                        list(running),
                        timeout=None if timeout == float("inf") else max(timeout, 0.0),
                        return_when="FIRST_COMPLETED",
                    )
                except (TimeoutError, asyncio.TimeoutError):  # raised, not an empty "done"
                    done = set()
                for future in done:
                    out.put(running.pop(future)[0], self._outcome(future))
                now = time.monotonic()
                for future, (index, deadline) in list(running.items()):
                    if now >= deadline:
                        del running[future]
                        self._abandon(future)
                        out.put(index, EvalFailure("timeout"))
        finally:
            for future in running:  # only left over if a callback raised
                future.cancel()
        return out.results

    def _deadline(self) -> float:
        return time.monotonic() + self.timeout_s if self.timeout_s else float("inf")

    def _submit(self, fn: Callable[[Any], Any], payload: Any) -> Any:
        if self._init is None:
            return self._client.submit(fn, payload, pure=False)
        return self._client.submit(_dask_call, *self._init, fn, payload, pure=False)

    @staticmethod
    def _outcome(future: Any) -> Any:
        from distributed.scheduler import KilledWorker

        if future.status == "finished":
            return future.result()
        if future.status != "error":  # cancelled/lost by the cluster
            return EvalFailure("crashed")
        exc = future.exception()
        return EvalFailure("crashed") if isinstance(exc, KilledWorker) else _error(exc)

    def _abandon(self, future: Any) -> None:
        """Cancel a hung task and restart the worker still running it."""
        hosts = [w for w, keys in self._client.processing().items() if future.key in keys]
        future.cancel()
        if hosts:
            try:
                self._client.restart_workers(hosts, raise_for_error=False)
            except Exception as exc:  # e.g. workers without a nanny: the thread stays busy
                _log.warning("could not restart hung dask worker %s: %s", hosts, exc)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def make_executor(
    kind: str = "process",
    workers: int | None = None,
    timeout_s: float | None = None,
    address: str | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> SerialExecutor | ProcessExecutor | DaskExecutor:
    """Create a ``CandidateExecutor``; ``workers`` defaults to ``os.cpu_count()``."""
    if kind == "process":
        return ProcessExecutor(workers, timeout_s, initializer, initargs)
    if kind == "serial":
        return SerialExecutor(initializer, initargs)
    if kind == "dask":
        return DaskExecutor(address, workers, timeout_s, initializer, initargs)
    raise ValueError(f"unknown executor kind {kind!r} (expected 'process', 'serial' or 'dask')")
