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
