"""Error codes shared by the core, the CLI and the ROS layer.

The numeric values are the ones of ``tocsd_msgs/srv/PlanMotion`` response constants, so a
``PlanningError`` raised anywhere in the core maps one-to-one onto a ROS response.
"""
from __future__ import annotations

import enum


class ErrorCode(enum.IntEnum):
    SUCCESS = 0
    INVALID_REQUEST = 1
    UNKNOWN_ROBOT = 2
    UNKNOWN_ENVIRONMENT = 3
    NO_FEASIBLE_PLAN = 4
    TIMEOUT = 5
    CANCELLED = 6
    BUSY = 7
    INTERNAL_ERROR = 8


class PlanningError(ValueError):
    """A request the planner cannot take, with the code a client should see."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message

    def __str__(self) -> str:
        return f"{self.code.name}: {self.message}"
