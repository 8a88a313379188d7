"""What a plan optimises beyond feasibility: the search objective and the fitness it gives a candidate.

``penalty`` is the scenario's fitness per violated constraint (paper: -10), ``v`` the violation count.

- ``feasibility`` (paper Alg. 2): fitness = penalty x v; the search stops at the first feasible plan.
- ``min_time`` (the authors' ``--min_time``): fitness = penalty x v - T, T the plan's total duration in
  seconds, for every candidate; the search runs all its iterations (or to the time limit). Once a plan
  is feasible, one member of each later population is that plan retimed (see ``planner``).
- ``min_effort``: E = integral of sum_j tau_j^2 over the plan (joint torques in N m, so E in N^2 m^2 s).
  Infeasible: fitness = penalty x v (the violations alone guide the search, as in the paper); feasible:
  fitness = |penalty| x (-E / (E + effort_reference)), which lies in (penalty, 0]. So a feasible plan
  always ranks above an infeasible one (<= penalty), and among feasible plans less effort ranks higher.
  Runs all iterations too.

Whatever the objective, the plan returned is the best *feasible* candidate when there is one (a
``min_time`` fitness can rank a short infeasible candidate above a long feasible one; CEM-MD learns
from that ranking, the result does not), otherwise the least violated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ErrorCode, PlanningError
from .result import Trajectory

OBJECTIVES = ("feasibility", "min_time", "min_effort")


def validate_objective(name: str, where: str = "objective") -> None:
    if name not in OBJECTIVES:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"{where} = {name!r}; allowed {list(OBJECTIVES)}")


def integrated_squared_torque(trajectory: Trajectory) -> float:
    """Integral over the plan of the sum of squared joint torques (N^2 m^2 s), exact for the plan's own
    interpolation of the torques: linear per interval (first-order hold, on the nodes) or held."""
    tau = trajectory.tau[:, 6:]  # the floating base has no actuator
    h = np.diff(trajectory.times)[:, None]
    if len(tau) == len(trajectory.times):  # on the nodes, linear in between
        a, b = tau[:-1], tau[1:]
        return float(np.sum(h / 3.0 * (a * a + a * b + b * b)))
    return float(np.sum(h * tau * tau))


@dataclass(frozen=True)
class Objective:
    name: str
    penalty: float  # fitness per violated constraint (negative)
    effort_reference: float  # N^2 m^2 s: the effort whose fitness is half a violation's penalty

    def __post_init__(self) -> None:
        validate_objective(self.name)

    @property
    def stops_at_first_feasible(self) -> bool:
        return self.name == "feasibility"

    @property
    def polish_can_improve(self) -> bool:
        """Whether re-solving the kept plan on its own schedule can raise its fitness: not for feasibility
        (already 0 violations) nor min_time (the schedule fixes the duration)."""
        return self.name == "min_effort"

    @property
    def retimes_kept_plan(self) -> bool:
        """Whether the search also tries the kept plan's schedule with shorter free phases (min_time: the
        duration is the objective, and a feasible plan's own solution is the best guess for a faster one)."""
        return self.name == "min_time"

    @property
    def unit(self) -> str:
        return {"feasibility": "violations", "min_time": "s", "min_effort": "N^2 m^2 s"}[self.name]

    def value(self, violations: int, trajectory: Trajectory) -> float:
        """The quantity the objective minimises (feasibility: the violation count)."""
        if self.name == "min_time":
            return trajectory.duration
        if self.name == "min_effort":
            return integrated_squared_torque(trajectory)
        return float(violations)

    def fitness(self, violations: int, trajectory: Trajectory) -> float:
        """Higher is better (see the module docstring)."""
        violation_term = self.penalty * violations
        if self.name == "min_time":
            return violation_term - trajectory.duration
        if self.name == "min_effort" and violations == 0:
            effort = integrated_squared_torque(trajectory)
            return abs(self.penalty) * -effort / (effort + self.effort_reference)
        return violation_term
