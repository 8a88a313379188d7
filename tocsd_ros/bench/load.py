"""``tocsd bench load`` and ``tocsd bench shutdown``: the planner node under load and faults (prints numbers).

Both start the installed ``planner`` executable in its own process (with LOCALHOST discovery, no static
peers and the caller's ROS_DOMAIN_ID, or a random one in 1..101) and talk to it through
``tocsd_ros.client.PlanClient``. Plans are the cheap ``flat`` scenario with a tiny search.

``load``: (1) N sequential plans through the service with the resident memory of the node and its workers
sampled every 0.1 s (peak per plan; growth from plan 5 to plan N), every response checked against its
recording; (2) 10 concurrent requests under ``reject`` and under ``queue``; (3) a worker SIGKILLed
mid-plan (the plan completes, the candidate counts as crashed); (4) the node SIGKILLed mid-plan (the
workers die with it, the ``.partial`` recovers, the next start reports it and plans).

``shutdown``: N starts of the node, each ended by SIGTERM (or SIGINT) while idle or mid-plan (a goal
running, a second request queued): exit code and seconds from the signal to the exit.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Sequence

# The cheap flat plan: one CEM iteration of two candidates with a small Ipopt budget (a few seconds with
# built solvers; the verdict does not matter here, the node's behaviour does).
FLAT_OPTIONS = dict(population_size=2, elites=1, max_iterations=1, free_phases=2, max_solver_iterations=5)
# A search that keeps both workers busy for a while: candidates of some seconds each, many iterations.
LONG_OPTIONS = dict(population_size=4, elites=2, max_iterations=20, free_phases=2, max_solver_iterations=15)
MID_PLAN_WAIT_S = (1.0, 4.0)  # shutdown: how long after the goal was accepted the signal comes


def ros_environment(domain_id: int | None = None) -> dict[str, str]:
    env = dict(os.environ)
    value = env.get("ROS_DOMAIN_ID", "").strip()
    if domain_id is None:
        domain_id = int(value) if value.isdigit() and 1 <= int(value) <= 101 else random.SystemRandom().randint(1, 101)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="", ROS_DOMAIN_ID=str(domain_id),
               OMP_NUM_THREADS="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def _children(pid: int) -> list[int]:
    """Child processes of every thread of ``pid`` (workers replaced from executor threads included)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return sorted(set(out))


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


class NodeProcess:
    """The planner executable in its own process; stopped by PID only."""

    def __init__(self, recording_dir: Path, env: dict[str, str], log_path: Path, workers: int = 2,
                 queue_policy: str = "reject", max_queue: int = 4, extra: Sequence[str] = ()) -> None:
        exe = Path(sys.executable).parent / "planner"
        args = [str(exe), "--ros-args", "-p", f"workers:={workers}", "-p", f"recording_dir:={recording_dir}",
                "-p", f"queue_policy:={queue_policy}", "-p", f"max_queue:={max_queue}", *extra]
        self.log_path = log_path
        self._log = open(log_path, "a")
        self.proc = subprocess.Popen(args, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        self.pid = self.proc.pid

    def workers(self) -> list[int]:
        # multiprocessing's spawn also starts a resource tracker; the workers are the other children.
        pids = [p for p in _children(self.pid) if _alive(p)]
        return [p for p in pids if b"resource_tracker" not in _cmdline(p)]

    def rss_kb(self) -> int:
        return _rss_kb(self.pid) + sum(_rss_kb(p) for p in _children(self.pid))

    def signal_and_wait(self, signum: int = signal.SIGTERM, timeout: float = 30.0) -> tuple[int | None, float]:
        """(exit code or None if it had to be killed, seconds from the signal to the exit)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
        try:
            code: int | None = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            code = None
        elapsed = time.monotonic() - t0
        self._log.close()
        return code, elapsed

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self._log.close()

    def log(self) -> str:
        return self.log_path.read_text()


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


class RssSampler:
    """Samples node + workers resident memory every ``period`` s; ``take_peak()`` returns and resets the peak."""

    def __init__(self, node: NodeProcess, period: float = 0.1) -> None:
        self.node, self.period = node, period
        self._peak = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            value = self.node.rss_kb()
            with self._lock:
                self._peak = max(self._peak, value)
            self._stop.wait(self.period)

    def take_peak(self) -> int:
        with self._lock:
            peak, self._peak = self._peak, self.node.rss_kb()
        return peak

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


@contextmanager
def running_node(workdir: Path, env: dict[str, str], name: str, **kwargs: Any) -> Iterator[NodeProcess]:
    node = NodeProcess(workdir / "plans", env, workdir / f"{name}.log", **kwargs)
    try:
        yield node
    finally:
        if node.proc.poll() is None:
            code, seconds = node.signal_and_wait(signal.SIGTERM)
            print(f"  [{name}] stopped: exit {code} after {seconds:.2f} s")


_CLIENTS = itertools.count(1)


def _client(env: dict[str, str]) -> Any:
    from ..client import PlanClient

    return PlanClient(domain_id=int(env["ROS_DOMAIN_ID"]), wait_s=120.0,
                      client_name=f"bench_{os.getpid()}_{next(_CLIENTS)}")


def _request(seed: int, **options: Any) -> Any:
    from ..client import build_request

    return build_request(preset="flat", options={**FLAT_OPTIONS, "seed": seed, **options})


def _wait_ready(client: Any, node: NodeProcess, timeout: float = 120.0) -> None:
    if not client.wait_for_planner(timeout):
        raise RuntimeError(f"the planner did not come up; log:\n{node.log()[-3000:]}")


# ---------------------------------------------------------------------------------------------
# load
# ---------------------------------------------------------------------------------------------
def sequential(workdir: Path, env: dict[str, str], plans: int) -> dict:
    from ..io.recording import load_plan

    out: dict[str, Any] = {"plans": plans}
    with running_node(workdir, env, "sequential") as node, _client(env) as client:
        _wait_ready(client, node)
        sampler = RssSampler(node)
        peaks, seconds, codes, problems = [], [], [], []
        for i in range(plans):
            t0 = time.monotonic()
            outcome = client.plan(_request(seed=i + 1), timeout_s=600)
            seconds.append(time.monotonic() - t0)
            peaks.append(sampler.take_peak())
            codes.append(outcome.code.name)
            try:
                recorded = load_plan(outcome.recording_path)
                if recorded.plan_id != outcome.plan_id or recorded.code is not outcome.code or \
                        (recorded.trajectory is not None) != outcome.has_trajectory or \
                        (outcome.has_trajectory and len(recorded.trajectory.times) != len(outcome.joint_trajectory.points)):
                    problems.append(f"plan {i + 1}: response and recording differ")
            except Exception as exc:
                problems.append(f"plan {i + 1}: recording {outcome.recording_path!r}: {exc}")
            print(f"  plan {i + 1}/{plans}: {outcome.code.name} in {seconds[-1]:.1f} s, "
                  f"node+workers peak RSS {peaks[-1] / 1024:.0f} MB", flush=True)
        sampler.stop()
    base = peaks[min(4, plans - 1)]
    out.update(codes={c: codes.count(c) for c in set(codes)}, answered=len(codes), problems=problems,
               rss_mb_plan5=base / 1024, rss_mb_last=peaks[-1] / 1024, rss_mb_max=max(peaks) / 1024,
               rss_growth_pct_5_to_last=100.0 * (peaks[-1] - base) / base if base else float("nan"),
               # The peak of one plan varies with its candidates; windows of five plans show the trend.
               rss_mb_median_plans_5_9=statistics.median(peaks[4:9]) / 1024 if plans >= 9 else None,
               rss_mb_median_last_5=statistics.median(peaks[-5:]) / 1024,
               rss_mb_per_plan=[round(p / 1024, 1) for p in peaks],
               median_plan_s=statistics.median(seconds), first_plan_s=seconds[0],
               median_plan_s_after_first=statistics.median(seconds[1:]) if plans > 1 else seconds[0])
    return out


def concurrent(workdir: Path, env: dict[str, str], policy: str, requests: int = 10, max_queue: int = 4) -> dict:
    """``requests`` service calls sent at once (one client each, in threads) after a warm-up plan."""
    with running_node(workdir, env, f"concurrent_{policy}", queue_policy=policy, max_queue=max_queue) as node:
        clients = [_client(env) for _ in range(requests)]
        try:
            _wait_ready(clients[0], node)
            clients[0].plan(_request(seed=99), timeout_s=600)  # warm: solvers built
            for c in clients:
                c.wait_for_planner(60)
            answers: list[Any] = [None] * requests
            errors: list[str] = []

            def call(i: int) -> None:
                try:
                    answers[i] = clients[i].plan(_request(seed=100 + i), timeout_s=900)
                except Exception as exc:
                    errors.append(f"{i}: {exc}")

            threads = [threading.Thread(target=call, args=(i,)) for i in range(requests)]
            t0 = time.monotonic()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            wall = time.monotonic() - t0
        finally:
            for c in clients:
                c.close()
    codes = [a.code.name for a in answers if a is not None]
    result = {"policy": policy, "max_queue": max_queue, "requests": requests, "answered": len(codes),
              "codes": {c: codes.count(c) for c in sorted(set(codes))}, "errors": errors, "wall_s": wall}
    # "planned" = SUCCESS or NO_FEASIBLE_PLAN: the verdict of a cheap plan is the core's business.
    planned = sum(codes.count(c) for c in ("SUCCESS", "NO_FEASIBLE_PLAN"))
    expected = 1 if policy == "reject" else min(requests, 1 + max_queue)
    result["expected"] = {"planned": expected, "BUSY": requests - expected}
    result["as_expected"] = (len(codes) == requests and planned == expected
                             and codes.count("BUSY") == requests - expected)
    return result


def worker_killed(workdir: Path, env: dict[str, str]) -> dict:
    """SIGKILL one worker while it solves a candidate; the plan must complete and count it as crashed."""
    from ..io.recording import load_plan

    with running_node(workdir, env, "worker_kill") as node, _client(env) as client:
        _wait_ready(client, node)
        client.plan(_request(seed=5), timeout_s=600)  # warm
        handle = client.send(_request(seed=6, **{**LONG_OPTIONS, "max_iterations": 1}))
        deadline = time.monotonic() + 300
        while not handle.progress and time.monotonic() < deadline:
            time.sleep(0.05)
        victims = node.workers()
        victim = victims[0] if victims else None
        if victim is not None:
            time.sleep(0.3)  # into the next candidate's solve
            os.kill(victim, signal.SIGKILL)
        outcome = handle.result(600)
        recorded = load_plan(outcome.recording_path)
        crashed = [c for c in recorded.candidates if c.failure == "crashed"]
        replaced = [p for p in node.workers() if p != victim]
    return {"victim_pid": victim, "code": outcome.code.name, "status": outcome.status,
            "evaluated": len(recorded.candidates), "crashed_candidates": len(crashed),
            "workers_after": len(replaced), "ok": bool(crashed) and outcome.code.name in ("SUCCESS", "NO_FEASIBLE_PLAN")}


def node_killed(workdir: Path, env: dict[str, str]) -> dict:
    """SIGKILL the node mid-plan: workers die with it, the partial recording recovers, a restart is clean."""
    from ..io.recording import find_partial_recordings, recover
    from ..core.errors import ErrorCode

    plans = workdir / "plans"
    node = NodeProcess(plans, env, workdir / "node_kill.log")
    with _client(env) as client:
        _wait_ready(client, node)
        before = set(find_partial_recordings(plans))
        handle = client.send(_request(seed=7, **LONG_OPTIONS))
        deadline = time.monotonic() + 300
        while len(handle.progress) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = node.workers()
        node.kill()
        t0 = time.monotonic()
        while any(_alive(p) for p in workers) and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        workers_gone_s = time.monotonic() - t0
        orphans = [p for p in workers if _alive(p)]
    partials = sorted(set(find_partial_recordings(plans)) - before)
    result: dict[str, Any] = {"progress_before_kill": len(handle.progress), "workers": len(workers),
                              "orphan_workers": len(orphans), "workers_gone_s": workers_gone_s,
                              "partials": [p.name for p in partials]}
    # The next start reports the partial file, then plans as usual.
    with running_node(workdir, env, "after_kill") as again, _client(env) as client:
        _wait_ready(client, again)
        outcome = client.plan(_request(seed=8), timeout_s=600)
        log = again.log()
    result["restart_reports_partial"] = bool(partials) and all(p.name in log for p in partials)
    result["restart_plan"] = outcome.code.name
    recovered = []
    for p in partials:
        out, count = recover(p)
        recovered.append({"file": out.name, "messages": count})
    result["recovered"] = recovered
    result["ok"] = (not orphans and len(partials) == 1 and result["restart_reports_partial"]
                    and outcome.code in (ErrorCode.SUCCESS, ErrorCode.NO_FEASIBLE_PLAN) and recovered
                    and recovered[0]["messages"] >= 2)
    return result


def bench_load(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench load", description=__doc__.split("\n\n")[1])
    parser.add_argument("--plans", type=int, default=50)
    parser.add_argument("--concurrent", type=int, default=10)
    parser.add_argument("--only", default="sequential,concurrent,worker_kill,node_kill",
                        help="comma-separated parts to run")
    parser.add_argument("--workdir", type=Path, default=None, help="recordings and logs (default: a temp dir)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(list(argv))
    parts = args.only.split(",")
    env = ros_environment()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="tocsd_load_"))
    workdir.mkdir(parents=True, exist_ok=True)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_DOMAIN_ID")})
    print(f"tocsd bench load: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, workdir {workdir}", flush=True)
    results: dict[str, Any] = {}
    ok = True
    if "sequential" in parts:
        print(f"sequential: {args.plans} flat plans through the service", flush=True)
        r = results["sequential"] = sequential(workdir, env, args.plans)
        ok &= r["answered"] == args.plans and not r["problems"] and r["rss_growth_pct_5_to_last"] < 10
        print(f"  -> {r['codes']}, RSS plan 5 {r['rss_mb_plan5']:.0f} MB -> plan {args.plans} "
              f"{r['rss_mb_last']:.0f} MB ({r['rss_growth_pct_5_to_last']:+.1f} %), median plan "
              f"{r['median_plan_s_after_first']:.1f} s after the first ({r['first_plan_s']:.1f} s)", flush=True)
    if "concurrent" in parts:
        for policy in ("reject", "queue"):
            print(f"concurrent: {args.concurrent} requests at once, queue_policy={policy}", flush=True)
            r = results[f"concurrent_{policy}"] = concurrent(workdir, env, policy, args.concurrent)
            ok &= r["as_expected"] and not r["errors"]
            print(f"  -> answered {r['answered']}/{r['requests']}: {r['codes']} (expected {r['expected']}) "
                  f"in {r['wall_s']:.1f} s", flush=True)
    if "worker_kill" in parts:
        print("worker SIGKILLed mid-plan", flush=True)
        r = results["worker_kill"] = worker_killed(workdir, env)
        ok &= r["ok"]
        print(f"  -> {r}", flush=True)
    if "node_kill" in parts:
        print("node SIGKILLed mid-plan", flush=True)
        r = results["node_kill"] = node_killed(workdir, env)
        ok &= bool(r["ok"])
        print(f"  -> {r}", flush=True)
    print(json.dumps(results, indent=1, default=str))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str))
    print("load: all checks passed" if ok else "load: SOME CHECKS FAILED")
    return 0 if ok else 1


# ---------------------------------------------------------------------------------------------
# shutdown
# ---------------------------------------------------------------------------------------------
def shutdown_once(workdir: Path, env: dict[str, str], mode: str, index: int, signum: int = signal.SIGTERM,
                  client: Any = None) -> dict:
    """Start a node, bring it to ``mode`` (idle | plan | queued), signal it; exit code and seconds."""
    node = NodeProcess(workdir / "plans", env, workdir / f"shutdown_{index}.log",
                       queue_policy="queue" if mode == "queued" else "reject")
    own = client is None
    client = client or _client(env)
    try:
        _wait_ready(client, node)
        handles = []
        if mode in ("plan", "queued"):
            handles.append(client.send(_request(seed=index + 1, **LONG_OPTIONS)))
            if mode == "queued":
                handles.append(client.send(_request(seed=index + 2)))
            # A fresh node builds its solvers first; the signal lands during the build or a solve.
            low, high = MID_PLAN_WAIT_S
            time.sleep(low + (high - low) * ((index * 0.37) % 1.0))
        else:
            time.sleep(0.2 + 0.1 * (index % 5))
        workers = node.workers()
        code, seconds = node.signal_and_wait(signum, timeout=30)
        orphans = [p for p in workers if _alive(p)]
        statuses = []
        for h in handles:
            try:
                statuses.append(h.result(2.0).code.name)
            except Exception:
                statuses.append("no answer")
        return {"mode": mode, "signal": signal.Signals(signum).name, "exit": code, "seconds": seconds,
                "orphan_workers": len(orphans), "goals": statuses}
    finally:
        if node.proc.poll() is None:
            node.kill()
        if own:
            client.close()


def bench_shutdown(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench shutdown",
                                     description="Start the node and stop it by SIGTERM/SIGINT, N times.")
    parser.add_argument("--loops", type=int, default=50)
    parser.add_argument("--modes", default="idle,plan,queued", help="cycled through: idle, plan, queued")
    parser.add_argument("--sigint-every", type=int, default=5, help="every k-th stop uses SIGINT (0 = never)")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args(list(argv))
    env = ros_environment()
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_DOMAIN_ID")})
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="tocsd_shutdown_"))
    workdir.mkdir(parents=True, exist_ok=True)
    modes = args.modes.split(",")
    print(f"tocsd bench shutdown: {args.loops} stops, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, workdir {workdir}")
    runs = []
    with _client(env) as client:
        for i in range(args.loops):
            signum = signal.SIGINT if args.sigint_every and (i + 1) % args.sigint_every == 0 else signal.SIGTERM
            r = shutdown_once(workdir, env, modes[i % len(modes)], i, signum, client)
            runs.append(r)
            print(f"  {i + 1:3d} {r['mode']:6s} {r['signal']}: exit {r['exit']} in {r['seconds']:.2f} s"
                  f"{' goals ' + str(r['goals']) if r['goals'] else ''}"
                  f"{' ORPHANS ' + str(r['orphan_workers']) if r['orphan_workers'] else ''}", flush=True)
    good = [r for r in runs if r["exit"] == 0 and r["seconds"] <= 10 and not r["orphan_workers"]]
    by_mode = {m: [r["seconds"] for r in runs if r["mode"] == m] for m in modes}
    print(f"shutdown: {len(good)}/{len(runs)} exited 0 within 10 s without orphan workers; max "
          f"{max(r['seconds'] for r in runs):.2f} s; medians "
          + ", ".join(f"{m} {statistics.median(v):.2f} s" for m, v in by_mode.items() if v))
    partials = sorted((workdir / "plans").glob("*.partial")) if (workdir / "plans").is_dir() else []
    print(f"partial recordings left: {len(partials)}")
    return 0 if len(good) == len(runs) and not partials else 1
