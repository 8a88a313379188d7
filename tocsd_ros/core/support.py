"""How much weight a stance can hold: the static support capacity of a robot on given surfaces.

``gamma*`` is the largest multiple of its own weight the robot holds at rest with a chosen set of
end-effectors on chosen surfaces: over every posture within the joint limits and every set of contact
forces inside the surfaces' friction pyramids (the TO's), with the floating base in equilibrium and
every joint torque within its effort limit. At rest, gravity ``gamma g`` is the load of accelerating
the whole robot upward at ``(gamma - 1) g`` with locked joints: a stance with ``gamma* < 1`` cannot hold
the robot (the body falls while it lasts), and a stance without any equilibrium (every force pushing
one way) has none at all (reported as 0).

Formulation: forces in units of the robot's weight, ``tau = g(q) - J(q)^T F``; ``min t`` subject to zero
floating-base rows and ``|tau_j| <= t tau_max_j`` gives ``gamma* = 1 / t*`` (scaling gravity and the
forces by gamma scales tau by gamma). Each contact point is a row in its surface's frame (height 0, u
and v within the patch). The problem is nonconvex in the posture: the result is the best of several
starts of a local solver, a lower bound on the true maximum. The robot's collision spheres stay out of
the surfaces it touches, by the TO's own clearance (a solid's box, a thin surface's plane); other surfaces
and self-collisions are left out (they could only lower it).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np
import pinocchio as pin

from .dynamics import WholeBodyDynamics
from .environment import Environment
from .errors import ErrorCode, PlanningError
from .lie import so3_exp
from .robot import RobotModel, load_robot
from .trajopt import slot_values, surface_values
from .transcription import N_SLOT, N_SURFACE, friction_pyramid, surface_clearance


@dataclass(frozen=True)
class StanceProblem:
    """The robot's stance NLP (x = [base position, base rotation vector, joints, forces, t]) and the index
    blocks of its variables and rows; which points are loaded and where is set by the bounds."""
    robot: RobotModel
    solver: ca.Function
    n_joints: int
    n_points: int
    limited: np.ndarray  # joints with an effort limit
    rows_coordinates: slice  # (height, u, v) per point
    rows_free_side: slice  # base height above each point's surface
    rows_clearance: slice  # (sphere, point): sphere clearance from the point's surface
    n_g: int

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        nj, n_f = self.n_joints, 3 * self.n_points
        return x[0:3], x[3:6], x[6:6 + nj], x[6 + nj:6 + nj + n_f].reshape(-1, 3), float(x[-1])

    def bounds(self) -> dict[str, np.ndarray]:
        """Joint limits, no force, free coordinates: the caller loads points and places them."""
        robot, nj, n_f = self.robot, self.n_joints, 3 * self.n_points
        lbx = np.concatenate([np.full(6, -np.inf), robot.q_lower[7:], np.zeros(n_f), [0.0]])
        ubx = np.concatenate([np.full(6, np.inf), robot.q_upper[7:], np.zeros(n_f), [np.inf]])
        lbg, ubg = np.full(self.n_g, -np.inf), np.full(self.n_g, np.inf)
        lbg[0:6] = ubg[0:6] = 0.0  # floating-base equilibrium
        ubg[6:6 + 2 * len(self.limited)] = 0.0  # |tau_j| <= t tau_max_j
        pyramid = self.rows_clearance.stop
        lbg[pyramid::5] = 0.0  # normal force >= 0 (the rows are zero for an unloaded point)
        for k in range(1, 5):
            ubg[pyramid + k::5] = 0.0
        return {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}

    def load(self, bounds: dict[str, np.ndarray], point: int) -> None:
        nj = self.n_joints
        bounds["lbx"][6 + nj + 3 * point:9 + nj + 3 * point] = -np.inf
        bounds["ubx"][6 + nj + 3 * point:9 + nj + 3 * point] = np.inf

    def keep_clear(self, bounds: dict[str, np.ndarray], point: int) -> None:
        """Every collision sphere not on the point's own limb stays out of the point's surface."""
        robot = self.robot
        for b, sphere in enumerate(robot.collision_spheres):
            if sphere.end_effector != robot.ee_names[robot.point_owner[point]]:
                bounds["lbg"][self.rows_clearance.start + b * self.n_points + point] = 0.0

    def coordinate_rows(self, point: int) -> np.ndarray:
        start = self.rows_coordinates.start + 3 * point
        return np.arange(start, start + 3)


@functools.lru_cache(maxsize=4)
def stance_problem(robot_name: str) -> StanceProblem:
    robot = load_robot(robot_name)
    dynamics = WholeBodyDynamics(robot.model, robot.point_frames)
    nj, n_points = robot.n_joints, len(robot.point_frames)
    p, w, qj = ca.SX.sym("p", 3), ca.SX.sym("w", 3), ca.SX.sym("qj", nj)
    forces, t = ca.SX.sym("F", 3, n_points), ca.SX.sym("t")
    # per contact point, its surface as the TO gives it: contact-slot and clearance parameters
    surfaces = ca.SX.sym("surfaces", N_SLOT, n_points)
    solids = ca.SX.sym("solids", N_SURFACE, n_points)
    rotation = so3_exp(w)
    weight = robot.mass * robot.gravity
    rest = ca.DM.zeros(robot.model.nv)
    tau = dynamics.rnea_function()(rotation, p, qj, rest, rest, forces * weight)
    positions, _ = dynamics.contact_poses_function()(rotation, p, qj)
    spheres = robot.collision_spheres
    centres = []
    if spheres:
        sphere_frames, sphere_rotations = WholeBodyDynamics(robot.model, [sp.frame for sp in spheres]
                                                            ).contact_poses_function()(rotation, p, qj)
        centres = [sphere_frames[:, b] + ca.mtimes(sphere_rotations[:, 3 * b:3 * b + 3], ca.DM(sp.offset))
                   for b, sp in enumerate(spheres)]
    limited = np.flatnonzero(np.isfinite(robot.effort_limit[6:]))
    scaled = tau[6:][limited.tolist()] / robot.effort_limit[6:][limited]
    coordinates, free_side, pyramids = [], [], []
    for i in range(n_points):
        origin, normal, axis_u, axis_v = (surfaces[3 * j:3 * j + 3, i] for j in range(4))
        offset = positions[:, i] - origin
        coordinates += [ca.dot(offset, normal), ca.dot(offset, axis_u), ca.dot(offset, axis_v)]
        free_side.append(ca.dot(p - origin, normal))
        pyramids += friction_pyramid(forces[:, i], normal, axis_u, axis_v, surfaces[12, i])
    # each collision sphere clear of each contact point's surface (bounded where that surface is touched)
    clearance = [surface_clearance(centres[b], sp.radius, solids[:, i])
                 for b, sp in enumerate(spheres) for i in range(n_points)]
    g = ca.vertcat(tau[0:6] / weight, scaled - t, -scaled - t, *coordinates, *free_side, *clearance, *pyramids)
    x = ca.vertcat(p, w, qj, ca.vec(forces), t)  # forces point by point (column-major)
    solver = ca.nlpsol("stance", "ipopt", {"x": x, "p": ca.vertcat(ca.vec(surfaces), ca.vec(solids)), "f": t, "g": g},
                       {"print_time": False, "ipopt": {"print_level": 0, "max_iter": 300, "tol": 1e-8, "sb": "yes"}})
    start = 6 + 2 * len(limited)
    free_side_rows = slice(start + 3 * n_points, start + 4 * n_points)
    clearance_rows = slice(free_side_rows.stop, free_side_rows.stop + len(clearance))
    return StanceProblem(robot, solver, nj, n_points, limited, slice(start, start + 3 * n_points),
                         free_side_rows, clearance_rows, int(g.numel()))


@dataclass(frozen=True)
class SupportCapacity:
    """The best stance found for one set of contacts."""
    stance: dict[str, str]          # end-effector -> surface name
    gamma: float                    # best weight multiple held (0: no start found an equilibrium)
    gammas: list[float]             # per start (0 for a start that did not converge)
    limiting_joints: list[str]      # joints at their effort limit in the best posture
    point_forces: np.ndarray        # (P, 3) world force at each contact point, in m g
    q: np.ndarray                   # best posture (Pinocchio configuration)


def _check_stance(robot: RobotModel, environment: Environment, stance: Mapping[str, str]) -> None:
    if not stance:
        raise PlanningError(ErrorCode.INVALID_REQUEST, "a stance needs at least one end-effector on a surface")
    for ee, surface in stance.items():
        if ee not in robot.ee_names:
            raise PlanningError(ErrorCode.INVALID_REQUEST,
                                f"unknown end-effector {ee!r} of robot {robot.name!r}; known: {robot.ee_names}")
        environment.surface(surface)  # raises with the known names


def support_capacity(robot: RobotModel, environment: Environment, stance: Mapping[str, str], starts: int = 8,
                     seed: int = 0) -> SupportCapacity:
    """``gamma*`` of ``stance`` (end-effector -> surface name) over ``starts`` local solves: the reference
    posture first, then joints perturbed by up to 0.3 rad; the base above the stance surfaces' centre."""
    _check_stance(robot, environment, stance)
    problem = stance_problem(robot.name)
    bounds = problem.bounds()
    surfaces, solids = np.zeros((N_SLOT, problem.n_points)), np.zeros((N_SURFACE, problem.n_points))
    for i, owner in enumerate(robot.point_owner):
        name = stance.get(robot.ee_names[owner])
        if name is None:
            continue
        surface = environment.surface(name)
        surfaces[:, i], solids[:, i] = slot_values(surface), surface_values(surface)
        problem.load(bounds, i)
        rows = problem.coordinate_rows(i)
        bounds["lbg"][rows], bounds["ubg"][rows] = ([0.0, -surface.half_length_u, -surface.half_length_v],
                                                    [0.0, surface.half_length_u, surface.half_length_v])
        bounds["lbg"][problem.rows_free_side.start + i] = 0.0  # the body on the side it is pushed to
        problem.keep_clear(bounds, i)
    parameters = np.concatenate([surfaces.ravel(order="F"), solids.ravel(order="F")])
    centre = np.mean([environment.surface(s).origin for s in stance.values()], axis=0)
    rng = np.random.default_rng(seed)
    gammas, best = [], None
    for k in range(starts):
        base = np.array([centre[0], centre[1], robot.reference_q[2]]) + rng.uniform(-0.1, 0.1, 3)
        joints = np.clip(robot.reference_q[7:] + (rng.uniform(-0.3, 0.3, problem.n_joints) if k else 0.0),
                         robot.q_lower[7:], robot.q_upper[7:])
        x0 = np.concatenate([base, np.zeros(3), joints, np.zeros(3 * problem.n_points), [1.0]])
        solution = problem.solver(x0=x0, p=parameters, **bounds)
        t = float(solution["f"])
        converged = problem.solver.stats()["success"] and t > 0
        gammas.append(1.0 / t if converged else 0.0)
        if converged and (best is None or t < float(best["f"])):
            best = solution
    if best is None:
        return SupportCapacity(dict(stance), 0.0, gammas, [], np.zeros((problem.n_points, 3)), robot.reference_q.copy())
    base, offset, joints, forces, t = problem.split(np.asarray(best["x"]).ravel())
    q = np.concatenate([base, pin.Quaternion(pin.exp3(offset)).coeffs(), joints])
    n_limited = len(problem.limited)
    ratio = np.abs(np.asarray(best["g"]).ravel()[6:6 + n_limited] + t)  # the rows are tau_j / tau_max_j - t
    names = [robot.model.names[j] for j in range(2, robot.model.njoints)]
    limiting = [names[problem.limited[i]] for i in np.flatnonzero(ratio >= ratio.max() - 1e-4)]
    return SupportCapacity(dict(stance), max(gammas), gammas, limiting, forces, q)

