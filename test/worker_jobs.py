"""Module-level job functions for test_workers.py (spawned workers must be able to import them)."""

from __future__ import annotations

import os
import signal
import time
from typing import Any

_calls = 0  # per-process, survives across evaluate() calls if the worker is reused
_marker: Any = None


def square(x: float) -> float:
    return x * x


def fail_if_negative(x: float) -> float:
    if x < 0:
        raise ValueError(f"negative input {x}")
    return x


def die_if_negative(x: float) -> float:
    if x < 0:
        os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(10)  # not reached
    return x


def sleep_then_return(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def env_value(name: str) -> str | None:
    return os.environ.get(name)


def count_calls(_: Any) -> tuple[int, int]:
    global _calls
    _calls += 1
    return os.getpid(), _calls


def set_marker(value: Any) -> None:
    global _marker
    _marker = value


def read_marker(_: Any) -> Any:
    return _marker


def failing_initializer() -> None:
    raise RuntimeError("initializer exploded")


def return_unpicklable(_: Any) -> Any:
    return lambda: None


def freed_block_returned_mb(_: Any) -> float:
    """Resident MB handed back when an 8 MiB array is freed with small blocks allocated after it, once a
    16 MiB one has come and gone: glibc's adaptive threshold then serves 8 MiB from the heap, which the
    small blocks above it keep from shrinking (0 MB); mapped on its own, it is all returned (8 MB)."""
    import numpy as np

    from tocsd_ros.core.result import current_rss_mb

    larger = np.ones(2 * 2**20)
    del larger
    block = np.ones(2**20)
    above = [np.ones(1000) for _ in range(100)]  # alive above the block until it is freed
    before = current_rss_mb()
    del block
    return before - current_rss_mb()
