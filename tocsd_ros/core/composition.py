"""Long motions as segments, each planned from the last one's end state.

A task whose base displacement is longer than its scenario's ``search.segment_length`` is planned as
``n = ceil(|d| / segment_length)`` equal segments of ``d / n``: each is a search of its own (CEM-MD and
the TO, sized for one segment by ``core/sizing.py``), and their plans are joined into one. Why: the
search's reach falls with the number of free phases it must order. Measured on the chimney: a 1 m
climb with 8 free phases was feasible for 10 of 10 seeds, a 3 m climb for none of 3 with 8 phases
(each limb would move 0.75-1.5 m a swing) and for none with 20 (every candidate of seed 1 still 3 046
rows or more short at the progress check).

The seam: a segment ends at rest (zero final velocity) in the scenario's trailing phases; the next one
starts in those phases (its leading phases) from that last node whole, configuration, acceleration and
contact forces (``params.StartState``), so the joined motion's q, v and its first-order-hold controls
are continuous there, and the physics check of the joined plan checks every interval with its own
controls. A segment that ends without a feasible plan ends the plan (the later ones would start from
a motion no controller can follow).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np

from .errors import ErrorCode, PlanningError
from .params import Scenario, SearchSettings, StartState, TaskGoal
from .result import Trajectory

SEAM_TOLERANCE = 1e-6  # the next segment's first node is the last one's end, up to rounding


def segment_count(goal: TaskGoal, search: SearchSettings) -> int:
    """How many segments the task is planned in (1 when ``segment_length`` is 0)."""
    length = float(np.linalg.norm(goal.base_displacement))
    if search.segment_length <= 0 or length <= search.segment_length:
        return 1
    return math.ceil(length / search.segment_length - 1e-9)


def segment_goal(goal: TaskGoal, segments: int, start: StartState | None = None, last: bool = True) -> TaskGoal:
    """One of ``segments`` equal parts of the goal, from ``start`` (None: the goal's own start). A full
    posture is asked of every segment's end when the goal asks it; a segment before the ``last`` hands off
    (``TaskGoal.hand_off``): the next one starts from a state at rest, square to where the plan started."""
    displacement = tuple(float(x) / segments for x in goal.base_displacement)
    return dataclasses.replace(goal, base_displacement=displacement, start=start if start else goal.start,
                               hand_off=goal.hand_off or not last)


def segment_scenario(scenario: Scenario, index: int, seed: int, time_limit: float) -> Scenario:
    """The scenario of segment ``index`` (0-based): after the first, it starts in the trailing phases the
    last one ended in; its own seed (``seed + index``) and what is left of the plan's time limit (0: none)."""
    leading = scenario.leading_phases if index == 0 else scenario.trailing_phases
    search = dataclasses.replace(scenario.search, seed=seed + index, time_limit=time_limit)
    return dataclasses.replace(scenario, leading_phases=leading, search=search)


def start_after(trajectory: Trajectory) -> StartState:
    """The last node of a plan as the next one's start."""
    if trajectory.control_interpolation != "first_order_hold":
        raise PlanningError(ErrorCode.INTERNAL_ERROR, "a segment's controls must live on its nodes "
                            "(first-order hold) for the next one to start from its last node")
    if np.abs(trajectory.v[-1]).max() > SEAM_TOLERANCE:
        raise PlanningError(ErrorCode.INTERNAL_ERROR, "a segment must end at rest for the next one to start there")
    return StartState(tuple(map(float, trajectory.q[-1])), tuple(map(float, trajectory.a[-1])),
                      tuple(map(float, np.ravel(trajectory.forces[-1]))))


def iteration_offsets(segments: Sequence[Mapping]) -> dict[int, int]:
    """CEM iterations before each segment (segment number -> offset; a summary's ``segments``, in order): a
    joined plan's ``best_violations_per_iteration`` holds its segments' histories in turn. {1: 0} for one search."""
    offsets, total = {1: 0}, 0
    for number, part in enumerate(segments, start=1):
        offsets[number] = total
        total += part["cem_iterations"]
    return offsets


def joined(trajectories: list[Trajectory]) -> Trajectory:
    """Segments' trajectories as one: each next one's first node is the last one's end (kept once)."""
    first = trajectories[0]
    times, rows = [first.times], {k: [v] for k, v in first.to_arrays().items() if k != "times"}
    for before, after in zip(trajectories, trajectories[1:]):
        if np.abs(after.q[0] - before.q[-1]).max() > SEAM_TOLERANCE:
            raise PlanningError(ErrorCode.INTERNAL_ERROR, "a segment does not start where the last one ended")
        times.append(after.times[1:] + times[-1][-1])
        for key, value in after.to_arrays().items():
            if key != "times":
                rows[key].append(value[1:])
    stacked = {key: np.concatenate(parts) for key, parts in rows.items()}
    schedule = tuple(phase for t in trajectories for phase in t.schedule)
    return dataclasses.replace(first, times=np.concatenate(times), schedule=schedule, **stacked)
