"""Search size from the task, for scenarios that leave it open (``free_phases`` / ``initial_log_duration``
null, as ``config/scenarios/custom.yaml`` and ``chimney.yaml`` do): how many free phases and how long each.

With ``l`` the robot's leg length (height of the base above its lowest end-effector in the reference
posture; Talos 1.02 m), ``g`` gravity and ``r`` the scenario's ``rise_per_swing``:

- each limb must swing ``n = max(1, ceil(horizontal distance / (STRIDE_PER_LEG l)),
  ceil(|height change| / (r l)))`` times (Talos: 0.61 m of foot travel per swing; 0.15 m of rise at
  the default r = 0.15, stepping up on the feet);
- the limbs swing in two alternating groups (left/right, the diagonal pairs of a trot, or of a
  chimney climb), so a stride takes two phases; one spare stride lets a random sequence spend phases
  on support changes: ``free_phases = 2 (n + 1)``, at most ``MAX_FREE_PHASES``. For Talos this gives 4
  for 0.3 m (the flat preset's value), 10 for 2 m (the handrail preset's) and 12 for 3 m; in the
  chimney (r = 0.35: its ten feasible 1 m plans moved each limb 2-3 times) 8 for a 1 m climb, the
  authors' value, and 20 for 3 m, where their 8 would ask 0.75-1.5 m of every limb's move;
- a task planned in segments (``search.segment_length``, ``core/composition.py``) is sized for one
  segment;
- a phase lasts a quarter period of the leg as a pendulum, ``(pi / 2) sqrt(l / g)`` (Talos 0.51 s, the
  handrail preset's 0.5 s), clamped into the scenario's duration bounds.
"""
from __future__ import annotations

import dataclasses
import math

from .composition import segment_count, segment_goal
from .params import MAX_FREE_PHASES, Scenario, TaskGoal
from .robot import RobotModel

STRIDE_PER_LEG = 0.6  # foot travel per swing / leg length


def leg_length(robot: RobotModel) -> float:
    """Height of the base above the lowest end-effector in the reference posture (m)."""
    q = robot.reference_q
    lowest = min(m.translation[2] for m in robot.frame_placements(q))
    return float(q[2] - lowest)


def swings_per_limb(goal: TaskGoal, leg: float, rise_per_swing: float) -> int:
    dx, dy, dz = goal.base_displacement
    horizontal = math.hypot(dx, dy)
    return max(1, math.ceil(horizontal / (STRIDE_PER_LEG * leg)), math.ceil(abs(dz) / (rise_per_swing * leg)))


def derived_free_phases(goal: TaskGoal, robot: RobotModel, rise_per_swing: float) -> int:
    return min(MAX_FREE_PHASES, 2 * (swings_per_limb(goal, leg_length(robot), rise_per_swing) + 1))


def derived_log_duration(robot: RobotModel, bounds: tuple[float, float]) -> float:
    quarter_period = 0.5 * math.pi * math.sqrt(leg_length(robot) / robot.gravity)
    return min(max(math.log(quarter_period), bounds[0]), bounds[1])


def sized_for_task(scenario: Scenario, goal: TaskGoal, robot: RobotModel) -> Scenario:
    """The scenario with its open search sizes (None) derived from the goal (one segment of it) and the robot."""
    s = scenario.search
    updates = {}
    if s.free_phases is None:
        one_segment = segment_goal(goal, segment_count(goal, s))
        updates["free_phases"] = derived_free_phases(one_segment, robot, s.rise_per_swing)
    if s.initial_log_duration is None:
        updates["initial_log_duration"] = derived_log_duration(robot, s.log_duration_bounds)
    if not updates:
        return scenario
    return dataclasses.replace(scenario, search=dataclasses.replace(s, **updates))
