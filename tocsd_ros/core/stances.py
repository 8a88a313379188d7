"""Which stances can carry the robot's weight: a linear test on the surfaces' friction pyramids.

A stance (a contact code, each end-effector in contact on the surface the TO assigns it) can hold the
robot at rest only if forces inside those surfaces' pyramids (the TO's, ``transcription.friction_pyramid``)
add up to the weight. Moments are left out (they depend on where the contacts are), so this is a
necessary condition: a stance that fails it cannot stop the body falling while it lasts, whatever the
posture. Examples: one limb or two on the same wall of a chimney (every normal force pushes one way),
a flight phase. A flight is also too long when the robot cannot jump that high
(``RobotModel.max_flight_duration``). ``core/support.py`` measures how much a stance that passes can hold
within the joints' effort limits (a nonconvex problem; this one is a small LP).
"""
from __future__ import annotations

import functools
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from .environment import Environment, Surface
from .robot import RobotModel
from .schedule import Phase, decode_member
from .trajopt import assign_surfaces, slot_values
from .transcription import friction_pyramid

ROUNDING = 6  # decimals: surfaces whose pyramids agree to this are one cone
MAX_REDRAWS = 50  # per free phase


def _cone(surface: Surface) -> tuple[float, ...]:
    """normal, axis_u, axis_v, mu: the pyramid's part of the TO's contact-slot parameters."""
    return tuple(np.round(slot_values(surface)[3:13], ROUNDING).tolist())


@functools.lru_cache(maxsize=64)
def _weight_problem(n_contacts: int) -> ca.Function:
    """LP in the forces (weights of the robot): pyramid rows of each contact, their sum = the weight."""
    forces = ca.SX.sym("f", 3, n_contacts)
    cones = ca.SX.sym("cones", 10, n_contacts)  # normal, axis_u, axis_v, mu per contact
    rows = [r for i in range(n_contacts)
            for r in friction_pyramid(forces[:, i], cones[0:3, i], cones[3:6, i], cones[6:9, i], cones[9, i])]
    g = ca.vertcat(*rows, ca.sum2(forces))
    # minimise the normal forces: a bounded LP, its value unused
    cost = sum(rows[5 * i] for i in range(n_contacts))
    return ca.qpsol("weight_bearing", "highs", {"x": ca.vec(forces), "p": ca.vec(cones), "f": cost, "g": g},
                    {"error_on_fail": False, "highs": {"output_flag": False}})


@functools.lru_cache(maxsize=4096)
def cones_bear_weight(cones: tuple[tuple[float, ...], ...]) -> bool:
    """Whether forces inside these pyramids (normal, axis_u, axis_v, mu each) can add up to the weight,
    gravity along -z."""
    if not cones:
        return False  # a flight phase
    solver = _weight_problem(len(cones))
    n = len(cones)
    lower = np.tile([0.0, -np.inf, -np.inf, -np.inf, -np.inf], n)
    upper = np.tile([np.inf, 0.0, 0.0, 0.0, 0.0], n)
    weight = np.array([0.0, 0.0, 1.0])
    solver(p=np.array(cones, float).T.ravel(order="F"), lbg=np.concatenate([lower, weight]),
           ubg=np.concatenate([upper, weight]))
    return bool(solver.stats()["success"])


def airborne_time(schedule: Sequence[Phase], index: int, n_leading: int, n_free: int) -> float:
    """How long the body has been in the air at the end of phase ``index`` of ``schedule`` (0 if that phase
    has contacts): its flight and the flights just before it. Free phases after it are not counted (they
    are still to be checked); after the last free phase, the fixed flights that follow it are."""
    if schedule[index].contacts:
        return 0.0
    first = index
    while first > 0 and not schedule[first - 1].contacts:
        first -= 1
    last = index
    if index == n_leading + n_free - 1:
        while last + 1 < len(schedule) and not schedule[last + 1].contacts:
            last += 1
    return float(sum(phase.duration for phase in schedule[first:last + 1]))


def weight_bearing_codes_of_member(robot: RobotModel, environment: Environment, codes: np.ndarray,
                                   log_durations: np.ndarray, leading: Sequence[Phase], trailing: Sequence[Phase],
                                   displacement: np.ndarray, redraw: Callable[[int], int], keep_flight: bool = False,
                                   max_redraws: int = MAX_REDRAWS, start_q: np.ndarray | None = None) -> np.ndarray:
    """A search member's codes with each free phase whose stance cannot carry the weight (on the surfaces
    the TO assigns it, ``trajopt.assign_surfaces``, given the phases before it) drawn again with
    ``redraw(phase)``, up to ``max_redraws`` times a phase (then it is kept as drawn); with ``keep_flight`` a
    flight phase is kept unless the body would then be in the air longer than the robot can jump
    (``RobotModel.max_flight_duration``); ``start_q``: the plan's own start (None: the reference posture)."""
    codes = np.array(codes, dtype=np.int64)

    def decoded() -> tuple[list[Phase], np.ndarray]:  # a phase's surfaces depend on the phases before it
        schedule = decode_member(codes, log_durations, robot.ee_names, leading, trailing)
        return schedule, assign_surfaces(robot, environment, schedule, displacement, start_q)[0]

    def holds(j: int) -> bool:
        index = len(leading) + j
        if codes[j] == 0 and keep_flight:
            return airborne_time(schedule, index, len(leading), len(codes)) <= robot.max_flight_duration
        return cones_bear_weight(tuple(_cone(environment.surfaces[k]) for k in assignment[index] if k >= 0))

    schedule, assignment = decoded()
    for j in range(len(codes)):
        for _ in range(max_redraws):
            if holds(j):
                break
            codes[j] = redraw(j)
            schedule, assignment = decoded()
    return codes
