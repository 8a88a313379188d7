"""Transcription of a contact-phase TO into a CasADi NLP whose *shape* is fixed and whose candidate
(contact modes, surfaces, durations, goal) enters only through parameters and bounds.

Continuous-time model (what a controller executes): the accelerations ``a`` and the contact forces
``F`` live on the nodes and vary **linearly** over each interval (first-order hold). Over interval
``k`` of length ``h`` the joints then follow a cubic, integrated exactly by

    v_{k+1} = v_k + h (a_k + a_{k+1}) / 2,      q_{k+1} = q_k (+) (h v_k + h^2 (a_k / 3 + a_{k+1} / 6)),

(the free-flyer part is the first Magnus term of the same increment, exact up to O(h^3 |v||a|)), and a
quintic through (q, v, a) at the nodes reproduces the planned motion. Every interval's step ``h_k`` is a
parameter, so the NLP's shape is only its number of intervals: how a candidate's phases share them
(``trajopt.intervals_for``) is set per candidate, and every candidate of a scenario shares one built
solver.

Per node ``k`` the variables are the state ``x_k`` (base, joints, velocity) and the controls
``u_k`` (acceleration, one 3D force per contact point in units of the robot's weight: one point per
point contact, two per line contact, ``robot.ContactPoint``), ordered
``x_0, u_0, x_1, u_1, ..., x_K, u_K``; interval ``k`` sees the contiguous slice ``z_k = (x_k, u_k,
x_{k+1}, u_{k+1})`` and the last node is ``(x_K, u_K)``.

Every constraint family is declared once in ``FAMILIES`` (name, where its rows live, how many rows per
contact point / body / surface, what they mean); the NLP assembly, the candidate's bounds
(``trajopt.py``), the violation count and the figures all index rows through it. Rows a candidate does
not use get infinite bounds. Families:

- ``integration`` (interval): the rule above;
- ``base_wrench``, ``effort`` (node): inverse dynamics, floating-base rows = 0, joint rows within limits;
- ``cone`` (node, per contact point): normal force >= 0 and the 4-sided friction pyramid of its surface;
- ``slot`` (node, per contact point): height above the contact plane and in-patch coordinates;
- ``touchdown`` (node, per contact point): velocity of the contact point (zero where a contact
  begins, so no impact, and where it ends, so the point does not slide within the last interval);
- ``stick`` (interval, per contact point): displacement of the contact point over the interval.
  Both in world axes for a contact's first point; for a line's second point in its frame's axes, the
  component along the line last (implied by the first point: a candidate leaves it unbounded);
- ``base_wrench_mid`` (interval): the floating-base rows of inverse dynamics at the interval midpoint
  (state, acceleration and forces of the hold there; the squared norm of the force and each moment
  component held within a small band, ``TrajOptSettings.midpoint_wrench_band``): dynamics held at the
  nodes alone miss by about 0.1 m g in between;
- ``velocity_between`` (interval): the joint velocities' middle Bernstein coefficient over the interval
  against their limits (with the node velocities' bounds, the whole interval is within them);
- ``position_between`` (interval): the joint positions' two inner Bernstein coefficients over the
  interval, scaled to [-1, 1] over each joint's range (with the nodes' bounds, the whole cubic is in it);
- ``clearance`` (node) and ``clearance_mid`` (interval midpoint), per body and surface: distance of a
  body (contact point, radius 0, or collision sphere) from a surface minus its radius; a solid
  surface (thickness > 0) is a box and the distance is its (smoothed) signed distance, a thin one is its
  plane;
- ``goal_position``, ``goal_rotation`` (last node).

Cost (documented regularisation): trapezoidal sum of ``h (w_a |a|^2 + w_f |F|^2 + w_q |qj - qj_ref|^2
+ w_v |v|^2)`` plus ``w_j |a_{k+1} - a_k|^2 / h`` (smooth controls) and ``w_s h |dp/dt|^2`` over stance
contact points (no sliding between the nodes); the weights are parameters.

Derivatives are taken symbolically on ONE interval and on the last node (gradient, Jacobian,
upper-triangular Hessian of the Lagrangian) and evaluated for all intervals with ``Function.map``; the
global sparse matrices are assembled by a fixed gather (Jacobian: every row belongs to one interval) or
a fixed sparse sum (Hessian and gradient: neighbouring intervals share a node).
"""
from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from . import lie
from .codegen import Derivatives
from .dynamics import WholeBodyDynamics
from .robot import RobotModel

N_SLOT = 14  # contact slot parameters: origin 3, normal 3, axis_u 3, axis_v 3, friction 1, in stance 1
N_SURFACE = 13  # clearance parameters per surface: origin 3, normal 3, axis_u 3, half u, half v, thickness, solid
MID_FORCE_SQUARED_ROW = 0  # base_wrench_mid: |midpoint base force|^2 in this row, the moment in the others
N_WEIGHTS = 6  # acceleration, force, posture, velocity, control rate, stance point velocity
SDF_SMOOTHING = 1e-3  # m: rounding of the box distance (keeps it twice differentiable)


# ------------------------------------------------------------------------------------------------
# Base parameterisation
# ------------------------------------------------------------------------------------------------
class BaseParameterization:
    """How the free-flyer pose is represented by the NLP's base variables."""
    name: str
    size: int

    def pose(self, base: ca.SX) -> tuple[ca.SX, ca.SX]:
        """(R, p) of the free-flyer from its variables."""
        raise NotImplementedError

    def integrate(self, base: ca.SX, increment: ca.SX) -> ca.SX:
        """Base variables of ``base (+) increment`` (body-frame twist increment, 6)."""
        raise NotImplementedError

    def integration_residual(self, base: ca.SX, base_next: ca.SX, increment: ca.SX) -> ca.SX:
        """Residual of ``base_next = base (+) increment`` (zero when satisfied)."""
        raise NotImplementedError

    def variables(self, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def position_quaternion(self, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class TangentBase(BaseParameterization):
    """Paper Eq. 8-12: ``xi`` in R^6 with ``T = Exp(xi)``; the integration residual is the SE(3)
    difference of the integrated pose and the next pose."""
    name, size = "tangent", 6

    def pose(self, base: ca.SX) -> tuple[ca.SX, ca.SX]:
        return lie.se3_exp(base)

    def integrate(self, base: ca.SX, increment: ca.SX) -> ca.SX:
        return lie.se3_log(*lie.se3_compose(lie.se3_exp(base), lie.se3_exp(increment)))

    def integration_residual(self, base: ca.SX, base_next: ca.SX, increment: ca.SX) -> ca.SX:
        predicted = lie.se3_compose(lie.se3_exp(base), lie.se3_exp(increment))
        return lie.se3_log(*lie.se3_compose(lie.se3_inverse(predicted), lie.se3_exp(base_next)))

    def variables(self, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        return lie.xi_from_pose(rotation, position)

    def position_quaternion(self, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rotation, position = lie.pose_from_xi(base)
        return position, lie.rotation_to_quat(rotation)


class QuaternionBase(BaseParameterization):
    """The usual baseline: position + quaternion (xyzw), first-order quaternion update (paper Eq. 4)
    with normalisation."""
    name, size = "quaternion", 7

    def pose(self, base: ca.SX) -> tuple[ca.SX, ca.SX]:
        return lie.quat_to_rotation(base[3:7]), base[0:3]

    def integrate(self, base: ca.SX, increment: ca.SX) -> ca.SX:
        rotation = lie.quat_to_rotation(base[3:7])
        quat = lie.quat_integrate(base[3:7], increment[3:6], 1.0)
        return ca.vertcat(base[0:3] + ca.mtimes(rotation, increment[0:3]), quat / ca.norm_2(quat))

    def integration_residual(self, base: ca.SX, base_next: ca.SX, increment: ca.SX) -> ca.SX:
        return base_next - self.integrate(base, increment)

    def variables(self, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        return np.concatenate([position, lie.rotation_to_quat(rotation)])

    def position_quaternion(self, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return base[0:3], base[3:7] / np.linalg.norm(base[3:7])


PARAMETERIZATIONS: dict[str, BaseParameterization] = {p.name: p for p in (TangentBase(), QuaternionBase())}


# ------------------------------------------------------------------------------------------------
# Constraint families
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConstraintFamily:
    """Rows of one kind: ``where`` is "interval", "node" or "last"; per-item shape in units of
    ("point", "body", "surface", "joints") or a fixed count; ``meaning`` is what a violated row says."""
    name: str
    where: str
    shape: tuple[str | int, ...]
    meaning: str


FAMILIES: tuple[ConstraintFamily, ...] = (
    ConstraintFamily("integration", "interval", ("integration",), "motion between nodes"),
    ConstraintFamily("base_wrench", "node", (6,), "floating-base dynamics"),
    ConstraintFamily("effort", "node", ("joints",), "joint effort limits"),
    ConstraintFamily("cone", "node", ("point", 5), "friction pyramid / unilateral force"),
    ConstraintFamily("slot", "node", ("point", 3), "contact point on its surface patch"),
    ConstraintFamily("touchdown", "node", ("point", 3), "contact point at rest when contact begins and ends"),
    ConstraintFamily("clearance", "node", ("body", "surface"), "body outside solids / above surfaces"),
    ConstraintFamily("stick", "interval", ("point", 3), "stance contact point does not slide"),
    ConstraintFamily("clearance_mid", "interval", ("body", "surface"), "clearance at interval midpoints"),
    ConstraintFamily("base_wrench_mid", "interval", (4,),
                     "floating-base dynamics at interval midpoints (squared force norm, moment)"),
    ConstraintFamily("velocity_between", "interval", ("joints",),
                     "joint velocity limits over the interval (middle Bernstein coefficient)"),
    ConstraintFamily("position_between", "interval", (2, "joints"),
                     "joint position limits over the interval (inner Bernstein coefficients)"),
    ConstraintFamily("goal_position", "last", (3,), "base reaches the goal"),
    ConstraintFamily("goal_rotation", "last", (3,), "final orientation"),
)
FAMILY_NAMES = tuple(f.name for f in FAMILIES)


def friction_pyramid(force, normal, axis_u, axis_v, mu):
    """Rows (f.n, f.u - mu f.n, -f.u - mu f.n, f.v - mu f.n, -f.v - mu f.n) of the linearised cone:
    feasible when the first is >= 0 and the others <= 0. Works on CasADi and numpy values."""
    fn = sum(force[i] * normal[i] for i in range(3))
    fu = sum(force[i] * axis_u[i] for i in range(3))
    fv = sum(force[i] * axis_v[i] for i in range(3))
    return [fn, fu - mu * fn, -fu - mu * fn, fv - mu * fn, -fv - mu * fn]


def _smooth_abs(x: ca.SX) -> ca.SX:
    return ca.sqrt(x * x + SDF_SMOOTHING ** 2)


def _smooth_positive(x: ca.SX) -> ca.SX:
    return 0.5 * (x + ca.sqrt(x * x + SDF_SMOOTHING ** 2))


def surface_clearance(point: ca.SX, radius: float, surface: ca.SX) -> ca.SX:
    """Clearance of a sphere (radius 0: a point) from a surface given by its 13 parameters: signed
    distance to the box of a solid (thickness > 0, flag 1), height above the plane of a thin one."""
    origin, normal, axis_u = surface[0:3], surface[3:6], surface[6:9]
    half_u, half_v, thickness, solid = surface[9], surface[10], surface[11], surface[12]
    d = point - origin
    height = ca.dot(normal, d)
    local = ca.vertcat(ca.dot(axis_u, d), ca.dot(ca.cross(normal, axis_u), d), height + 0.5 * thickness)
    excess = ca.vertcat(_smooth_abs(local[0]) - half_u, _smooth_abs(local[1]) - half_v,
                        _smooth_abs(local[2]) - 0.5 * thickness)
    outside = ca.sqrt(ca.sumsqr(_smooth_positive(excess)) + SDF_SMOOTHING ** 2) - SDF_SMOOTHING
    inside = ca.fmin(ca.fmax(excess[0], ca.fmax(excess[1], excess[2])), 0.0)
    return solid * (outside + inside) + (1 - solid) * height - radius


def solid_clearance_overestimate(half_extents: np.ndarray) -> float:
    """Upper bound (m) of ``surface_clearance`` over the points inside a solid of these half extents
    (u, v, thickness / 2): the rounding lets a point this deep read clear. On the box's boundary each
    rounded excess is at most sqrt(h^2 + eps^2) - h, and the rounded distance increases with each excess;
    the bound is reached at the corners (0.34 mm for a 2 cm bar, 0.69 mm for a 1 mm needle)."""
    h = np.asarray(half_extents, float)
    excess = np.sqrt(h * h + SDF_SMOOTHING ** 2) - h
    positive = 0.5 * (excess + np.sqrt(excess * excess + SDF_SMOOTHING ** 2))
    return float(np.sqrt(np.sum(positive * positive) + SDF_SMOOTHING ** 2) - SDF_SMOOTHING)


# ------------------------------------------------------------------------------------------------
# Shape, sizes and layout
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProblemShape:
    """Everything that changes the NLP's structure; candidates of one shape share a built solver."""
    robot: str
    parameterization: str
    n_intervals: int
    n_surfaces: int


@dataclass(frozen=True)
class Sizes:
    nb: int
    nj: int
    nv: int
    n_points: int  # contact points (each carries one 3D force)
    n_bodies: int
    n_s: int

    @property
    def nx(self) -> int:
        return self.nb + self.nj + self.nv

    @property
    def nu(self) -> int:
        return self.nv + 3 * self.n_points

    @property
    def node_width(self) -> int:
        return self.nx + self.nu

    def rows_of(self, family: ConstraintFamily) -> tuple[int, ...]:
        units = {"point": self.n_points, "body": self.n_bodies, "surface": self.n_s, "joints": self.nj,
                 "integration": self.nb + self.nj + self.nv}
        return tuple(units[d] if isinstance(d, str) else d for d in family.shape)

    @property
    def n_stage_params(self) -> int:
        return 1 + N_SLOT * self.n_points + N_SURFACE * self.n_s + self.nj + N_WEIGHTS

    @property
    def n_terminal_params(self) -> int:
        return N_SLOT * self.n_points + N_SURFACE * self.n_s + 12


@dataclass
class Layout:
    """Index arrays into x, g and p, so a candidate's bounds and parameters are set with numpy.

    ``rows[name]`` has shape (K, ...) for interval families, (K+1, ...) for node families (the last
    entry on the last node) and the family's own shape for "last" families."""
    n_x: int
    n_g: int
    n_p: int
    base: np.ndarray        # (K+1, nb)
    joints: np.ndarray      # (K+1, nj)
    velocity: np.ndarray    # (K+1, nv)
    acceleration: np.ndarray  # (K+1, nv)
    force: np.ndarray       # (K+1, P, 3) per contact point
    rows: dict[str, np.ndarray]
    p_dt: np.ndarray          # (K,) step of each interval
    p_slot: np.ndarray        # (K+1, P, 14) per contact point (its end-effector's surface)
    p_surface: np.ndarray     # (S, 13)
    p_goal: np.ndarray        # (12,) position 3 + rotation 9 (column-major)
    p_reference_joints: np.ndarray  # (nj,)
    p_weights: np.ndarray     # (N_WEIGHTS,)
    p_stage: np.ndarray       # (K, n_ps) what interval k's function reads of p, in its order
    p_terminal: np.ndarray    # (n_pt,) what the last node's function reads


class _Counter:
    """Hands out consecutive index blocks."""

    def __init__(self) -> None:
        self.n = 0

    def take(self, *shape: int) -> np.ndarray:
        size = int(np.prod(shape))
        block = np.arange(self.n, self.n + size).reshape(shape)
        self.n += size
        return block


def sizes_for(robot: RobotModel, shape: ProblemShape) -> Sizes:
    return Sizes(PARAMETERIZATIONS[shape.parameterization].size, robot.n_joints, robot.model.nv,
                 len(robot.contact_points), len(robot.contact_points) + len(robot.collision_spheres),
                 shape.n_surfaces)


# ------------------------------------------------------------------------------------------------
# Per-interval and last-node functions
# ------------------------------------------------------------------------------------------------
def interval_functions(robot: RobotModel, sizes: Sizes, base_par: BaseParameterization
                       ) -> tuple[ca.Function, ca.Function]:
    """``stage(z, ps) -> (f, g, force_mid)`` for one interval and ``terminal(y_K, pt) -> g`` for the last node,
    rows in the order of ``FAMILIES``."""
    s = sizes
    frames = robot.point_frames + [sphere.frame for sphere in robot.collision_spheres]
    along = [p.along for p in robot.contact_points]
    dynamics = WholeBodyDynamics(robot.model, robot.point_frames)
    bodies = WholeBodyDynamics(robot.model, frames)
    rnea = dynamics.rnea_function()
    body_poses = bodies.contact_poses_function()
    contact_velocities = dynamics.contact_velocities_function()
    offsets = [np.zeros(3)] * s.n_points + [np.asarray(sp.offset, float) for sp in robot.collision_spheres]
    radii = [0.0] * s.n_points + [sp.radius for sp in robot.collision_spheres]
    weight = robot.mass * robot.gravity
    effort = np.where(np.isfinite(robot.effort_limit[6:]), robot.effort_limit[6:], 1.0)
    joint_speed = np.where(np.isfinite(robot.v_limit[6:]), robot.v_limit[6:], 1.0)
    limited = robot.joint_range_limited
    range_centre = np.where(limited, (robot.q_lower[7:] + robot.q_upper[7:]) / 2, 0.0)
    half_range = np.where(limited, (robot.q_upper[7:] - robot.q_lower[7:]) / 2, 1.0)

    def split_node(y: ca.SX) -> tuple[ca.SX, ...]:
        """base, joints, velocity, acceleration, forces (3 x P)."""
        o1, o2, o3 = s.nb, s.nb + s.nj, s.nx
        return (y[0:o1], y[o1:o2], y[o2:o3], y[o3:o3 + s.nv],
                ca.reshape(y[o3 + s.nv:s.node_width], 3, s.n_points))

    def body_poses_of(base: ca.SX, joints: ca.SX) -> tuple[list[ca.SX], list[ca.SX]]:
        """Body points (contact points, sphere centres) and the contact points' frame rotations."""
        rotation, translation = base_par.pose(base)
        positions, rotations = body_poses(rotation, translation, joints)
        points = [positions[:, b] + ca.mtimes(rotations[:, 3 * b:3 * b + 3], ca.DM(offsets[b]))
                  if np.any(offsets[b]) else positions[:, b] for b in range(s.n_bodies)]
        return points, [rotations[:, 3 * i:3 * i + 3] for i in range(s.n_points)]

    def body_points(base: ca.SX, joints: ca.SX) -> list[ca.SX]:
        return body_poses_of(base, joints)[0]

    def held_components(i: int, vector: ca.SX, rotation: ca.SX) -> ca.SX:
        """World components of a contact point's motion; a line's second point: across the line first."""
        if along[i] < 0:
            return vector
        across = [a for a in range(3) if a != along[i]]
        return ca.mtimes(rotation[:, across + [along[i]]].T, vector)

    def clearance(points: list[ca.SX], surfaces: ca.SX) -> ca.SX:
        return ca.vertcat(*[surface_clearance(points[b], radii[b], surfaces[:, k])
                            for b in range(s.n_bodies) for k in range(s.n_s)])

    def node_rows(y: ca.SX, slots: ca.SX, surfaces: ca.SX) -> tuple[dict[str, ca.SX], list[ca.SX]]:
        base, joints, vel, acc, force = split_node(y)
        rotation, translation = base_par.pose(base)
        tau = rnea(rotation, translation, joints, vel, acc, force * weight)
        points, point_rotations = body_poses_of(base, joints)
        cone, slot = [], []
        for i in range(s.n_points):
            cone += friction_pyramid(force[:, i], slots[3:6, i], slots[6:9, i], slots[9:12, i], slots[12, i])
            d = points[i] - slots[0:3, i]
            slot += [ca.dot(slots[3:6, i], d), ca.dot(slots[6:9, i], d), ca.dot(slots[9:12, i], d)]
        point_velocities = contact_velocities(rotation, translation, joints, vel)
        rows = {"base_wrench": tau[0:6] / weight, "effort": tau[6:] / effort, "cone": ca.vertcat(*cone),
                "slot": ca.vertcat(*slot),
                "touchdown": ca.vertcat(*[held_components(i, point_velocities[:, i], point_rotations[i])
                                          for i in range(s.n_points)]),
                "clearance": clearance(points, surfaces)}
        # Stance points are held at the nodes; what remains free is a velocity that flips sign from node
        # to node (the point leaves and comes back within each interval): damped by this cost.
        stance_speed = sum(slots[13, i] * ca.sumsqr(point_velocities[:, i]) for i in range(s.n_points))
        return rows, (points, point_rotations), stance_speed

    w = s.node_width
    z = ca.SX.sym("z", 2 * w)
    ps = ca.SX.sym("ps", s.n_stage_params)
    y0, y1 = z[0:w], z[w:2 * w]
    base, joints, vel, acc, force = split_node(y0)
    base_n, joints_n, vel_n, acc_n, force_n = split_node(y1)
    o = 0
    h = ps[o]; o += 1
    slot = ca.reshape(ps[o:o + N_SLOT * s.n_points], N_SLOT, s.n_points); o += N_SLOT * s.n_points
    surfaces = ca.reshape(ps[o:o + N_SURFACE * s.n_s], N_SURFACE, s.n_s); o += N_SURFACE * s.n_s
    q_ref = ps[o:o + s.nj]; o += s.nj
    weights = ps[o:o + N_WEIGHTS]

    increment = h * vel + h * h * (acc / 3 + acc_n / 6)
    half_increment = h / 2 * vel + h * h * (5 * acc / 48 + acc_n / 48)  # q(t_k + h/2) under the same hold
    rows, (points, point_rotations), stance_speed = node_rows(y0, slot, surfaces)
    points_n = body_points(base_n, joints_n)
    rows["integration"] = ca.vertcat(base_par.integration_residual(base, base_n, increment[0:6]),
                                     joints_n - joints - increment[6:], vel_n - vel - h * (acc + acc_n) / 2)
    rows["stick"] = ca.vertcat(*[held_components(i, points_n[i] - points[i], point_rotations[i])
                                 for i in range(s.n_points)])
    base_mid, joints_mid = base_par.integrate(base, half_increment[0:6]), joints + half_increment[6:]
    rows["clearance_mid"] = clearance(body_points(base_mid, joints_mid), surfaces)
    vel_mid = vel + h * (3 * acc + acc_n) / 8
    rotation_mid, translation_mid = base_par.pose(base_mid)
    tau_mid = rnea(rotation_mid, translation_mid, joints_mid, vel_mid, (acc + acc_n) / 2,
                   (force + force_n) / 2 * weight)
    # The force limit is on |f| (the check's norm): a per-component band let |f| reach sqrt(3) x the band
    # (measured: 0.113 m g between the nodes with every component within 0.08). Squared, so the row stays
    # smooth; the moment keeps per-component rows (no limit of the check applies to it).
    wrench_mid = tau_mid[0:6] / weight
    force_mid = wrench_mid[0:3]
    mid_rows = [wrench_mid[3 + i] for i in range(3)]
    mid_rows.insert(MID_FORCE_SQUARED_ROW, ca.sumsqr(force_mid))
    rows["base_wrench_mid"] = ca.vertcat(*mid_rows)
    # Under the hold the joint velocity is quadratic over the interval; its Bernstein coefficients are
    # v_k, v_k + a_k h / 2 and v_k+1, and it stays within their hull. The nodes bound the outer two, this
    # row the middle one: the whole interval is within the limits (a midpoint row let it peak at 1.11 x).
    rows["velocity_between"] = (vel[6:] + h / 2 * acc[6:]) / joint_speed
    # The position is cubic: q_k + v_k h s + a_k h^2 s^2 / 2 + (a_k+1 - a_k) h^2 s^3 / 6 for s in [0, 1].
    # Its Bernstein coefficients are q_k, q_k + v_k h / 3, q_k + 2 v_k h / 3 + a_k h^2 / 6 and q_k+1;
    # bounding the inner two keeps every instant within the range (committed plans went up to 3.3 deg
    # past a limit between nodes that were within it).
    inner = [joints + h / 3 * vel[6:], joints + 2 * h / 3 * vel[6:] + h * h / 6 * acc[6:]]
    rows["position_between"] = ca.vertcat(*[(b - range_centre) / half_range for b in inner])

    def running(b_joints: ca.SX, b_vel: ca.SX, b_acc: ca.SX, b_force: ca.SX) -> ca.SX:
        return (weights[0] * ca.sumsqr(b_acc) + weights[1] * ca.sumsqr(b_force)
                + weights[2] * ca.sumsqr(b_joints - q_ref) + weights[3] * ca.sumsqr(b_vel))

    cost = (h / 2 * (running(joints, vel, acc, force) + running(joints_n, vel_n, acc_n, force_n))
            + weights[4] * ca.sumsqr(acc_n - acc) / h + weights[5] * h * stance_speed)
    stage_order = [f.name for f in FAMILIES if f.where != "last"]
    g = ca.vertcat(*[rows[name] for name in stage_order])
    # force_mid: what the squared-norm row of base_wrench_mid squares (derivative_functions needs it).
    stage = ca.Function("tocsd_stage", [z, ps], [cost, g, force_mid], ["z", "ps"], ["f", "g", "force_mid"],
                        {"cse": True})

    y_last = ca.SX.sym("yK", w)
    pt = ca.SX.sym("pt", s.n_terminal_params)
    slot_n = ca.reshape(pt[0:N_SLOT * s.n_points], N_SLOT, s.n_points)
    o = N_SLOT * s.n_points
    surfaces_n = ca.reshape(pt[o:o + N_SURFACE * s.n_s], N_SURFACE, s.n_s); o += N_SURFACE * s.n_s
    goal = pt[o:o + 12]
    last_rows, _, _ = node_rows(y_last, slot_n, surfaces_n)
    rotation_n, translation_n = base_par.pose(split_node(y_last)[0])
    last_rows["goal_position"] = translation_n - goal[0:3]
    last_rows["goal_rotation"] = lie.so3_log(ca.mtimes(ca.reshape(goal[3:12], 3, 3).T, rotation_n))
    last_order = [f.name for f in FAMILIES if f.where != "interval"]
    g_last = ca.vertcat(*[last_rows[name] for name in last_order])
    terminal = ca.Function("tocsd_terminal", [y_last, pt], [g_last], ["y", "pt"], ["g"], {"cse": True})
    return stage, terminal


def derivative_functions(stage: ca.Function, terminal: ca.Function, stage_rows: dict[str, list[int]]
                         ) -> Derivatives:
    """Per-interval gradient, Jacobian and triu Hessian functions (nonzeros as column vectors),
    and the sparsity patterns those nonzeros belong to.

    The stage Hessian comes in parts ``stage_hess_<i>`` (patterns ``hess_<i>``) that sum to it: the cost
    with the node families' rows (``stage_rows``: each family's rows in one stage), then one part per
    interval family. They compile in parallel, and gcc -O1 time grows steeply with a function's size (Talos,
    measured: the midpoint wrench rows' 642 k instructions 619 s, the other interval rows' 435 k 214 s,
    both in one function 35 min). Splitting a family by rows would not help: each midpoint wrench row
    alone takes 600 k instructions, the six share one RNEA."""
    z, ps = stage.sx_in()
    f, g, force_mid = stage(z, ps)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    where = {family.name: family.where for family in FAMILIES}
    node_idx = [i for name, rows in stage_rows.items() if where[name] == "node" for i in rows]
    parts = [ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g[node_idx], g[node_idx]), z)[0])]
    for name, rows in stage_rows.items():
        if where[name] != "interval":
            continue
        if name == "base_wrench_mid":
            squared, others = rows[MID_FORCE_SQUARED_ROW], [r for r in rows if r != rows[MID_FORCE_SQUARED_ROW]]
            parts += _squared_norm_hessian(lam_g[squared], force_mid, ca.dot(lam_g[others], g[others]), z)
        else:
            parts.append(ca.triu(ca.hessian(ca.dot(lam_g[rows], g[rows]), z)[0]))
    parts = [part for part in parts if part.nnz()]
    jac = ca.jacobian(g, z)
    y_last, pt = terminal.sx_in()
    g_last = terminal(y_last, pt)
    lam_last = ca.SX.sym("lam_last", g_last.numel())
    hess_last = ca.triu(ca.hessian(ca.dot(lam_last, g_last), y_last)[0])
    jac_last = ca.jacobian(g_last, y_last)
    opts = {"cse": True}
    functions = {
        "stage_grad": ca.Function("tocsd_stage_grad", [z, ps], [ca.gradient(f, z)], opts),
        "stage_jac": ca.Function("tocsd_stage_jac", [z, ps], [g, jac.nz[:]], opts),
        "terminal_jac": ca.Function("tocsd_terminal_jac", [y_last, pt], [jac_last.nz[:]], opts),
        "terminal_hess": ca.Function("tocsd_terminal_hess", [y_last, pt, lam_last], [hess_last.nz[:]], opts),
    }
    patterns = {"jac": jac.sparsity(), "jac_last": jac_last.sparsity(), "hess_last": hess_last.sparsity()}
    for i, part in enumerate(parts):
        functions[f"stage_hess_{i}"] = ca.Function(f"tocsd_stage_hess_{i}", [z, ps, lam_f, lam_g], [part.nz[:]], opts)
        patterns[f"hess_{i}"] = part.sparsity()
    return functions, patterns


def _squared_norm_hessian(lam: ca.SX, root: ca.SX, rest: ca.SX, z: ca.SX) -> list[ca.SX]:
    """triu Hessian in ``z`` of ``lam |root|^2 + rest`` in two parts that sum to it: ``2 lam sum_i root_i
    H_i`` plus the Hessian of ``rest``, and ``2 lam J^T J``. Differentiating the square itself twice made
    CasADi's symbolic Hessian of the midpoint wrench rows 32 MB of C (the seeds of the second sweep depend
    on every variable); this way the second-order sweep is the one the plain rows take, with the seed
    ``2 lam root`` set afterwards, and the outer product compiles beside it."""
    seed = ca.SX.sym("seed", root.numel())
    second_order = ca.substitute(ca.hessian(ca.dot(seed, root) + rest, z)[0], seed, 2 * lam * root)
    jac = ca.jacobian(root, z)
    return [ca.triu(second_order), ca.triu(2 * lam * ca.mtimes(jac.T, jac))]


def _triplets(pattern: ca.Sparsity) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = pattern.get_triplet()
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _assemble(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray,
              nonzeros: ca.MX) -> ca.MX:
    """Sparse MX matrix whose entry (rows[t], cols[t]) is the sum of nonzeros[t] over duplicates.

    Duplicates are summed in layers: the first occurrence of every entry gathered into one vector, then
    each later occurrence (second, third, ...) added to it as a sparse vector. A (unique x entries)
    selection matrix times the entries did the same with a 300 MB transient on the Talos Hessian (two
    million entries, half of them duplicates), the peak of a worker's whole life."""
    keys = cols * n_rows + rows  # column-major keys sort into CCS order
    unique, inverse = np.unique(keys, return_inverse=True)
    u_rows, u_cols = unique % n_rows, unique // n_rows
    colind = np.searchsorted(u_cols, np.arange(n_cols + 1))
    pattern = ca.Sparsity(n_rows, n_cols, colind.tolist(), u_rows.tolist())
    by_entry = np.argsort(inverse, kind="stable")  # entries grouped by the unique entry they add to
    group_starts = np.flatnonzero(np.r_[True, np.diff(inverse[by_entry]) != 0])
    occurrence = np.empty(len(keys), dtype=np.int64)
    occurrence[by_entry] = np.arange(len(keys)) - np.repeat(group_starts, np.diff(np.r_[group_starts, len(keys)]))
    values = nonzeros[by_entry[group_starts].tolist()]
    for layer in range(1, int(occurrence.max(initial=0)) + 1):
        entries = by_entry[occurrence[by_entry] == layer]  # at most one per unique entry, in its order
        targets = inverse[entries].tolist()
        values = values + ca.MX(ca.Sparsity(len(unique), 1, [0, len(targets)], targets), nonzeros[entries.tolist()])
    return ca.MX(pattern, values)


def _stage_rows(s: Sizes) -> dict[str, list[int]]:
    """Each family's row indices within one stage's rows (node families depend on x_k, u_k only): the
    first interval's rows of ``_row_layout``."""
    rows, _, _ = _row_layout(s, 1)
    return {f.name: rows[f.name][0].ravel().tolist() for f in FAMILIES if f.where != "last"}


def _row_layout(s: Sizes, n_int: int) -> tuple[dict[str, np.ndarray], int, int]:
    """Global row indices of every family, the stage row count and the total row count."""
    stage_counter, last_counter = _Counter(), _Counter()
    stage_blocks, last_blocks = {}, {}
    for family in FAMILIES:
        if family.where != "last":
            stage_blocks[family.name] = stage_counter.take(*s.rows_of(family))
        if family.where != "interval":
            last_blocks[family.name] = last_counter.take(*s.rows_of(family))
    per_stage, t0 = stage_counter.n, stage_counter.n * n_int
    offsets = per_stage * np.arange(n_int)
    rows = {}
    for family in FAMILIES:
        name = family.name
        if family.where == "last":
            rows[name] = t0 + last_blocks[name]
            continue
        block = stage_blocks[name]
        per_interval = offsets.reshape((n_int,) + (1,) * block.ndim) + block[None]
        rows[name] = per_interval if family.where == "interval" else np.concatenate(
            [per_interval, (t0 + last_blocks[name])[None]])
    return rows, per_stage, t0 + last_counter.n


DerivativeCache = Callable[[str, Callable[[], Derivatives]], Derivatives]
FORMULATION_SOURCES = ("transcription.py", "dynamics.py", "lie.py")


def formulation_key(robot: RobotModel, s: Sizes, base_par: BaseParameterization) -> str:
    """Hash of everything the per-interval functions depend on: this formulation's sources, the robot's
    model (inertias, limits, gravity) and the frames and spheres they read beside it, the sizes, the
    parameterisation and the CasADi version."""
    digest = hashlib.sha256()
    for name in FORMULATION_SOURCES:
        digest.update(Path(__file__).with_name(name).read_bytes())
    digest.update(pickle.dumps(robot.model))
    spheres = [(c.frame, tuple(c.offset), c.radius) for c in robot.collision_spheres]
    points = [(p.frame, p.along) for p in robot.contact_points]
    digest.update(repr((points, spheres, s, base_par.name, ca.__version__)).encode())
    return digest.hexdigest()


def build_nlp(robot: RobotModel, shape: ProblemShape, cache: DerivativeCache | None = None
              ) -> tuple[dict, dict, Layout]:
    """The NLP dict and derivative-function options for ``casadi.nlpsol``, and the index layout.

    ``cache`` (``codegen.cached_derivatives``) supplies the derivative functions compiled, keyed by
    ``formulation_key``; without it they are derived here and stay interpreted."""
    base_par = PARAMETERIZATIONS[shape.parameterization]
    s = sizes_for(robot, shape)
    stage, terminal = interval_functions(robot, s, base_par)

    def derive() -> Derivatives:
        return derivative_functions(stage, terminal, _stage_rows(s))

    # Only derivatives are compiled: CasADi differentiates the plain f and g (stage, terminal) once
    # more (multipliers at the end of a solve), which a compiled function cannot do.
    functions, patterns = derive() if cache is None else cache(formulation_key(robot, s, base_par), derive)
    n_int = shape.n_intervals
    w = s.node_width
    node_off = w * np.arange(n_int + 1)
    base = node_off[:, None] + np.arange(s.nb)
    joints = node_off[:, None] + s.nb + np.arange(s.nj)
    velocity = node_off[:, None] + s.nb + s.nj + np.arange(s.nv)
    acceleration = node_off[:, None] + s.nx + np.arange(s.nv)
    force = (node_off[:, None] + s.nx + s.nv + np.arange(3 * s.n_points)).reshape(n_int + 1, s.n_points, 3)
    n_x = w * (n_int + 1)

    rows, per_stage, n_g = _row_layout(s, n_int)
    t0 = per_stage * n_int
    g_off = per_stage * np.arange(n_int)[:, None]

    pc = _Counter()
    p_dt, p_slot, p_surface = pc.take(n_int), pc.take(n_int + 1, s.n_points, N_SLOT), pc.take(s.n_s, N_SURFACE)
    p_goal, p_ref, p_w = pc.take(12), pc.take(s.nj), pc.take(N_WEIGHTS)

    z_index = node_off[:n_int, None] + np.arange(2 * w)
    p_stage = np.array([np.concatenate([[p_dt[k]], p_slot[k].ravel(), p_surface.ravel(), p_ref, p_w])
                        for k in range(n_int)])
    p_terminal = np.concatenate([p_slot[n_int].ravel(), p_surface.ravel(), p_goal])

    x, p = ca.MX.sym("x", n_x), ca.MX.sym("p", pc.n)
    z_all = ca.reshape(x[z_index.ravel().tolist()], z_index.shape[1], n_int)
    ps_all = ca.reshape(p[p_stage.ravel().tolist()], p_stage.shape[1], n_int)
    y_last, pt = x[node_off[n_int]:n_x], p[p_terminal.tolist()]

    costs, g_stages, _ = stage.map(n_int)(z_all, ps_all)
    f = ca.sum2(costs)
    g_last = terminal(y_last, pt)
    g = ca.vertcat(ca.vec(g_stages), g_last)

    grads = functions["stage_grad"].map(n_int)(z_all, ps_all)
    grad_rows = z_index.ravel()
    grad_f = _assemble(n_x, 1, grad_rows, np.zeros_like(grad_rows), ca.vec(grads))

    g_jac, jac_nz = functions["stage_jac"].map(n_int)(z_all, ps_all)
    jr, jc = _triplets(patterns["jac"])
    lr, lc = _triplets(patterns["jac_last"])
    jac_rows = np.concatenate([(g_off + jr[None, :]).ravel(), t0 + lr])
    jac_cols = np.concatenate([z_index[:, jc].ravel(), node_off[n_int] + lc])
    jac_g = _assemble(n_g, n_x, jac_rows, jac_cols,
                      ca.vertcat(ca.vec(jac_nz), functions["terminal_jac"](y_last, pt)))

    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g)
    lam_stages = ca.reshape(lam_g[0:t0], per_stage, n_int)
    hess_rows, hess_cols, hess_nz = [], [], []
    for i in range(sum(key.startswith("stage_hess_") for key in functions)):
        r, c = _triplets(patterns[f"hess_{i}"])
        hess_rows.append(z_index[:, r].ravel())
        hess_cols.append(z_index[:, c].ravel())
        hess_nz.append(ca.vec(functions[f"stage_hess_{i}"].map(n_int)(z_all, ps_all, lam_f, lam_stages)))
    er, ec = _triplets(patterns["hess_last"])
    hess = _assemble(n_x, n_x, np.concatenate(hess_rows + [node_off[n_int] + er]),
                     np.concatenate(hess_cols + [node_off[n_int] + ec]),
                     ca.vertcat(*hess_nz, functions["terminal_hess"](y_last, pt, lam_g[t0:])))

    derivatives = {
        "grad_f": ca.Function("grad_f", [x, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
        "jac_g": ca.Function("jac_g", [x, p], [ca.vertcat(ca.vec(g_jac), g_last), jac_g], ["x", "p"],
                             ["g", "jac_g_x"]),
        "hess_lag": ca.Function("hess_lag", [x, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"],
                                ["triu_hess_gamma_x_x"]),
    }
    layout = Layout(
        n_x=n_x, n_g=n_g, n_p=pc.n, base=base, joints=joints, velocity=velocity, acceleration=acceleration,
        force=force, rows=rows, p_dt=p_dt, p_slot=p_slot, p_surface=p_surface, p_goal=p_goal,
        p_reference_joints=p_ref, p_weights=p_w, p_stage=p_stage, p_terminal=p_terminal)
    return {"x": x, "p": p, "f": f, "g": g}, derivatives, layout
