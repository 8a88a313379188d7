"""Continuous-time check: the motion a controller executes between the TO's nodes (Pinocchio + numpy).

Each interval ``k`` is integrated from node ``k`` at sub-steps of at most ``step_s`` under the plan's own
interpolation of its controls (``Trajectory.control_interpolation``):

- ``"zero_order_hold"``: ``a(t) = a_k`` and ``f(t) = f_k`` on interval k;
- ``"first_order_hold"``: ``a(t) = (1 - s) a_k + s a_{k+1}``, ``s = (t - t_k) / h_k``, same for forces.

``v(t) = v_k + integral of a`` and the configuration moves by ``pin.integrate(q, integral of v over the
sub-step)``, both in closed form for the polynomial ``a``, so the only approximation is the Lie-group
composition of sub-steps. The closed forms below are also the first-order-hold integration rule the node
check (``verify.py``) holds the TO to: ``displacement(h)`` = ``h v_k + h^2 (a_k / 3 + a_{k+1} / 6)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np
import pinocchio as pin

from .environment import Environment
from .result import Trajectory
from .robot import RobotModel

ZERO_ORDER_HOLD = "zero_order_hold"
FIRST_ORDER_HOLD = "first_order_hold"
INTERPOLATIONS = (ZERO_ORDER_HOLD, FIRST_ORDER_HOLD)
DEFAULT_STEP_S = 1e-3


def external_forces(model: pin.Model, data: pin.Data, frame_ids: list[int],
                    forces: np.ndarray) -> list[pin.Force]:
    """World point forces at the contact frames' origins as spatial forces in their joints' local frames.

    ``data`` must hold the forward kinematics of the current configuration.
    """
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for fid, f_world in zip(frame_ids, forces):
        if not f_world.any():
            continue
        frame = model.frames[fid]
        joint = frame.parentJoint
        linear = data.oMi[joint].rotation.T @ f_world
        # A pure force at the frame origin, moved to the joint origin (adds its moment p x f).
        at_frame = pin.SE3(np.eye(3), frame.placement.translation)
        fext[joint] += at_frame.act(pin.Force(linear, np.zeros(3)))
    return fext


def interval_controls(trajectory: Trajectory, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(a at the start, a at the end, forces at the start, forces at the end) of interval ``k``."""
    if trajectory.control_interpolation == ZERO_ORDER_HOLD:
        return trajectory.a[k], trajectory.a[k], trajectory.forces[k], trajectory.forces[k]
    if trajectory.control_interpolation == FIRST_ORDER_HOLD:
        return trajectory.a[k], trajectory.a[k + 1], trajectory.forces[k], trajectory.forces[k + 1]
    raise ValueError(f"unknown control_interpolation {trajectory.control_interpolation!r}; "
                     f"known: {list(INTERPOLATIONS)}")


def velocity_increment(a0: np.ndarray, a1: np.ndarray, h: float, tau: np.ndarray) -> np.ndarray:
    """Integral over [0, tau] of the linear acceleration from ``a0`` (tau = 0) to ``a1`` (tau = h); rows per tau."""
    tau = np.asarray(tau, float)[..., None]
    return a0 * tau + (a1 - a0) * tau ** 2 / (2.0 * h)


def displacement(v0: np.ndarray, a0: np.ndarray, a1: np.ndarray, h: float, tau: np.ndarray) -> np.ndarray:
    """Integral over [0, tau] of the velocity starting at ``v0`` under that acceleration; rows per tau."""
    tau = np.asarray(tau, float)[..., None]
    return v0 * tau + a0 * tau ** 2 / 2.0 + (a1 - a0) * tau ** 3 / (6.0 * h)


@dataclass
class _Samples:
    """The integrated motion at every sub-step time (both ends of each interval included)."""
    interval: np.ndarray  # (S,) interval index of each sample
    points: np.ndarray  # (S, P, 3) contact-point world positions (where the forces act)
    spheres: np.ndarray  # (S, C, 3) collision-sphere centres
    joints: np.ndarray  # (S, nj) joint positions
    v: np.ndarray  # (S, nv)
    a: np.ndarray  # (S, nv)
    base_wrench: np.ndarray  # (S, 6) floating-base rows of RNEA with the interpolated forces
    end_q: np.ndarray  # (K, nq) integrated end of each interval
    end_v: np.ndarray  # (K, nv)


class _Kinematics:
    """One pin.Data and the frame ids the check reads (the forces' contact points, collision spheres)."""

    def __init__(self, robot: RobotModel, trajectory: Trajectory) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        self.contact_ids = [self.model.getFrameId(f) for f in trajectory.frames_of_forces(robot.contact_frames)]
        self.sphere_ids = [self.model.getFrameId(s.frame) for s in robot.collision_spheres]
        self.sphere_offsets = [np.asarray(s.offset, float) for s in robot.collision_spheres]

    def points(self) -> np.ndarray:
        return np.array([pin.updateFramePlacement(self.model, self.data, f).translation for f in self.contact_ids])

    def sphere_centres(self) -> np.ndarray:
        centres = [pin.updateFramePlacement(self.model, self.data, f).act(o)
                   for f, o in zip(self.sphere_ids, self.sphere_offsets)]
        return np.array(centres).reshape(len(self.sphere_ids), 3)


def _substeps(h: float, step_s: float) -> int:
    return max(1, math.ceil(h / step_s - 1e-9))


def _integrate_interval(kin: _Kinematics, trajectory: Trajectory, k: int, step_s: float) -> _Samples:
    """Interval ``k`` from node ``k`` under its own controls; the closed forms give v, and q by sub-steps."""
    model, data = kin.model, kin.data
    h = float(trajectory.times[k + 1] - trajectory.times[k])
    a0, a1, f0, f1 = interval_controls(trajectory, k)
    tau = np.linspace(0.0, h, _substeps(h, step_s) + 1)
    v = trajectory.v[k] + velocity_increment(a0, a1, h, tau)
    moved = displacement(trajectory.v[k], a0, a1, h, tau)
    steps = np.diff(moved, axis=0)
    s = (tau / h)[:, None]
    acc = a0 + s * (a1 - a0)
    force = f0 + s[:, :, None] * (f1 - f0)
    q = trajectory.q[k]
    points, spheres, wrenches = [], [], []
    for j in range(len(tau)):
        if j:
            q = pin.integrate(model, q, steps[j - 1])
        pin.forwardKinematics(model, data, q)  # external_forces needs this q's joint placements
        wrenches.append(pin.rnea(model, data, q, v[j], acc[j], external_forces(model, data, kin.contact_ids,
                                                                               force[j]))[:6].copy())
        points.append(kin.points())
        spheres.append(kin.sphere_centres())
    joints = trajectory.q[k, 7:] + moved[:, 6:]  # joints are Euclidean: no integration needed
    return _Samples(np.full(len(tau), k), np.array(points), np.array(spheres), joints, v, acc,
                    np.array(wrenches), q[None], v[-1:])


def _integrate(kin: _Kinematics, trajectory: Trajectory, step_s: float) -> _Samples:
    parts = [_integrate_interval(kin, trajectory, k, step_s) for k in range(len(trajectory.times) - 1)]
    return _Samples(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(_Samples)))


def _node_points_and_speeds(kin: _Kinematics, trajectory: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Contact-point positions (K+1, P, 3) and world linear speeds (K+1, P) at the nodes."""
    n = len(trajectory.times)
    points = np.zeros((n, len(kin.contact_ids), 3))
    speeds = np.zeros((n, len(kin.contact_ids)))
    for k in range(n):
        pin.forwardKinematics(kin.model, kin.data, trajectory.q[k], trajectory.v[k])
        points[k] = kin.points()
        speeds[k] = [np.linalg.norm(pin.getFrameVelocity(kin.model, kin.data, f, pin.LOCAL_WORLD_ALIGNED).linear)
                     for f in kin.contact_ids]
    return points, speeds


def stance_starts(contact: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """(K+1, E) bool: node k begins a contiguous stance of end-effector i on one surface."""
    start = contact.copy()
    start[1:] &= ~(contact[:-1] & (surface[:-1] == surface[1:]))
    return start


def _stance_slip(samples: _Samples, node_points: np.ndarray, trajectory: Trajectory) -> float:
    """Max distance of a stance contact point from its position at the stance's first node."""
    contact, surface = trajectory.point_contact()
    starts = stance_starts(contact, surface)
    anchors = node_points.copy()
    for k in range(1, len(anchors)):
        keep = ~starts[k]
        anchors[k, keep] = anchors[k - 1, keep]
    held = contact[:-1] & contact[1:] & (surface[:-1] == surface[1:])  # (K, P)
    slip = np.linalg.norm(samples.points - anchors[samples.interval], axis=-1)
    slip = np.where(held[samples.interval], slip, 0.0)
    return float(slip.max(initial=0.0))


def _touching(trajectory: Trajectory, n_surfaces: int) -> np.ndarray:
    """(K, E, N) bool: end-effector i touches surface s at either end of interval k."""
    on = trajectory.contact[..., None] & (trajectory.surface[..., None] == np.arange(n_surfaces))
    return on[:-1] | on[1:]


@dataclass(frozen=True)
class PenetrationSite:
    """Where the motion between two nodes goes into a surface: interval, body (the TO's order: contact
    points, then collision spheres), surface, and the deepest depth (m) there."""
    interval: int
    body: int
    surface: int
    depth: float


def _penetration_depths(samples: _Samples, robot: RobotModel, environment: Environment,
                        trajectory: Trajectory) -> np.ndarray:
    """(S, B, N) depth of every body into every surface at every sample (0 where outside or exempt).

    Bodies are the contact points (radius 0) and the collision spheres. Thin surfaces are checked against
    the contact points of end-effectors allowed on them and against every sphere; a pair (end-effector or
    its limb's sphere, surface) is skipped on intervals where that end-effector touches that surface at
    either end (its contact is the stance, not a penetration).
    """
    names = robot.ee_names
    owner = np.array([names.index(c.end_effector) if c.end_effector else -1 for c in robot.collision_spheres], int)
    point_owner = trajectory.owner()
    radius = np.array([c.radius for c in robot.collision_spheres])
    touching = _touching(trajectory, len(environment.surfaces))[samples.interval]  # (S, E, N)
    depths = []
    for s, srf in enumerate(environment.surfaces):
        checked = np.array([srf.is_solid or srf.allows(names[i]) for i in point_owner]) & ~touching[:, point_owner, s]
        point_depth = np.where(checked, -srf.signed_distance(samples.points), 0.0)
        sphere_skip = (owner >= 0) & touching[:, np.maximum(owner, 0), s]
        sphere_depth = np.where(sphere_skip, 0.0, radius - srf.signed_distance(samples.spheres))
        depths.append(np.fmax(np.concatenate([point_depth, sphere_depth], axis=1), 0.0))
    return np.stack(depths, axis=-1)


def _penetration_sites(depths: np.ndarray, interval: np.ndarray, min_depth: float) -> list[PenetrationSite]:
    """One site per (interval, body, surface) deeper than ``min_depth`` somewhere, with its deepest depth."""
    deepest: dict[tuple[int, int, int], float] = {}
    for sample, body, surface in zip(*np.nonzero(depths > min_depth)):
        key = (int(interval[sample]), int(body), int(surface))
        deepest[key] = max(deepest.get(key, 0.0), float(depths[sample, body, surface]))
    return [PenetrationSite(k, b, s, d) for (k, b, s), d in sorted(deepest.items())]


@dataclass(frozen=True)
class ResidualSite:
    """An interval whose base force residual peaks above a limit between its nodes, and that peak (m g)."""
    interval: int
    peak: float


def _residual_sites(force: np.ndarray, interval: np.ndarray, above: float) -> list[ResidualSite]:
    """One site per interval whose force residual (per sample, m g) exceeds ``above`` somewhere."""
    peaks = np.full(int(interval.max()) + 1, -np.inf)
    np.maximum.at(peaks, interval, force)
    return [ResidualSite(int(k), float(peaks[k])) for k in np.nonzero(peaks > above)[0]]


@dataclass(frozen=True)
class BetweenNodes:
    """The continuous check's values and the places a repair works on: penetration sites deeper than
    its ``min_depth``, intervals whose force residual peaks above its ``min_force_residual``."""
    values: dict[str, float | str]
    penetration_sites: list[PenetrationSite]
    residual_sites: list[ResidualSite]


def _node_defects(model: pin.Model, samples: _Samples, trajectory: Trajectory) -> tuple[float, float, float]:
    """Max gaps between each interval's integrated end and the next node: base position [m],
    full configuration (norm of the tangent difference), joint velocity [rad/s]."""
    nxt_q, nxt_v = trajectory.q[1:], trajectory.v[1:]
    base = np.linalg.norm(samples.end_q[:, :3] - nxt_q[:, :3], axis=1)
    config = [np.linalg.norm(pin.difference(model, e, n)) for e, n in zip(samples.end_q, nxt_q)]
    joint_v = np.abs(samples.end_v[:, 6:] - nxt_v[:, 6:])
    return float(base.max()), float(max(config)), float(joint_v.max(initial=0.0))


def _touchdown_speed(node_speeds: np.ndarray, trajectory: Trajectory) -> float:
    """Max contact-point speed at the first node of a stance after t = 0 (an impact the grid may hide)."""
    onset = stance_starts(*trajectory.point_contact())[1:]
    return float(np.where(onset, node_speeds[1:], 0.0).max(initial=0.0))


def _max_and_p95(values: np.ndarray) -> tuple[float, float]:
    return float(values.max()), float(np.percentile(values, 95))


# (ct_* value, TrajOptSettings attribute of its limit): what a plan must meet between its nodes to be
# feasible.
CONTINUOUS_LIMITS = (("ct_max_stance_slip", "limit_stance_slip_m"), ("ct_max_penetration", "limit_penetration_m"),
                     ("ct_max_node_defect", "limit_node_defect_m"),
                     ("ct_base_force_residual_max", "limit_base_force_mg"),
                     ("ct_max_joint_position_excess", "limit_joint_position_excess_rad"))


def exceeded_limits(values: Mapping[str, Any], limits: Any) -> list[str]:
    """The ``ct_*`` values above their limit; ``limits`` has the attributes named in CONTINUOUS_LIMITS."""
    return [value for value, limit in CONTINUOUS_LIMITS if values[value] > getattr(limits, limit)]


def continuous_check(robot: RobotModel, environment: Environment, trajectory: Trajectory,
                     step_s: float = DEFAULT_STEP_S) -> dict[str, float | str]:
    """Integrate ``trajectory`` between its nodes and return the ``PhysicsCheck.ct_*`` values.

    Every sub-step time of every interval is a sample (both ends included; an interval starts at its
    node, so its end is where the plan's own controls take the robot, compared with the next node).
    """
    return continuous_check_and_sites(robot, environment, trajectory, math.inf, math.inf, step_s).values


def continuous_check_and_sites(robot: RobotModel, environment: Environment, trajectory: Trajectory,
                               min_depth: float, min_force_residual: float, step_s: float = DEFAULT_STEP_S
                               ) -> BetweenNodes:
    """``continuous_check`` and, from the same integration, every penetration site deeper than
    ``min_depth`` (m) and every interval whose base force residual peaks above ``min_force_residual`` (m g)."""
    if step_s <= 0:
        raise ValueError(f"step_s must be > 0, got {step_s}")
    if len(trajectory.times) < 2:
        raise ValueError(f"a trajectory needs at least 2 nodes, got {len(trajectory.times)}")
    kin = _Kinematics(robot, trajectory)
    samples = _integrate(kin, trajectory, step_s)
    node_points, node_speeds = _node_points_and_speeds(kin, trajectory)
    depths = _penetration_depths(samples, robot, environment, trajectory)
    weight = robot.mass * robot.gravity
    force = np.linalg.norm(samples.base_wrench[:, :3], axis=1) / weight
    force_max, force_p95 = _max_and_p95(force)
    moment_max, moment_p95 = _max_and_p95(np.linalg.norm(samples.base_wrench[:, 3:], axis=1) / weight)
    base_defect, config_defect, velocity_defect = _node_defects(kin.model, samples, trajectory)
    limited = np.isfinite(robot.v_limit[6:]) & (robot.v_limit[6:] > 0)
    velocity_ratio = np.abs(samples.v[:, 6:][:, limited]) / robot.v_limit[6:][limited]
    beyond_range = np.maximum(samples.joints - robot.q_upper[7:], robot.q_lower[7:] - samples.joints)
    values = {"ct_interpolation": trajectory.control_interpolation, "ct_step_s": float(step_s),
              "ct_max_stance_slip": _stance_slip(samples, node_points, trajectory),
              "ct_max_penetration": float(depths.max(initial=0.0)),
              "ct_base_force_residual_max": force_max, "ct_base_force_residual_p95": force_p95,
              "ct_base_moment_residual_max": moment_max, "ct_base_moment_residual_p95": moment_p95,
              "ct_max_node_defect": base_defect, "ct_max_configuration_defect": config_defect,
              "ct_max_joint_velocity_defect": velocity_defect,
              "ct_max_touchdown_speed": _touchdown_speed(node_speeds, trajectory),
              "ct_worst_joint_velocity_ratio": float(velocity_ratio.max(initial=0.0)),
              "ct_max_joint_position_excess": float(np.fmax(beyond_range, 0.0).max(initial=0.0)),
              "ct_max_joint_acceleration": float(np.abs(samples.a[:, 6:]).max(initial=0.0))}
    return BetweenNodes(values, _penetration_sites(depths, samples.interval, min_depth),
                        _residual_sites(force, samples.interval, min_force_residual))
