"""Transcription of a contact-phase TO into a CasADi NLP whose *shape* is fixed and whose candidate
(contact modes, surfaces, durations, goal) enters only through parameters and bounds.

Direct multiple shooting with semi-implicit Euler (``v+ = v + a dt``, ``q+ = q (+) v+ dt``); phase ``j``
has a fixed number of intervals, its duration enters as the parameter ``dt_j`` (paper Sec. IV-B with a
per-phase step, so that every candidate of a scenario shares one built solver).

Per node ``k`` the variables are the base pose (``xi`` in R^6 with ``T = Exp(xi)`` for the tangent
parameterisation, or position + unit quaternion), the joints, the velocity ``v``; per interval the
acceleration ``a`` and one 3D force per end-effector, in units of the robot's weight (for scaling).

Constraints per interval (rows switched off by infinite bounds when a candidate does not use them):
integration; inverse dynamics with the 6 base rows = 0 and the joint rows within effort limits
(scaled by the limit); per end-effector a *contact slot* (plane, in-patch coordinates, linearised
4-sided friction pyramid of the slot's surface and positive normal force), ``guard`` rows
``n_s.(p - o_s) >= 0`` against every surface (no penetration) and a *stick* row (no displacement between
consecutive nodes in contact with the same surface). At the last node: goal position and, optionally,
orientation; joints and zero velocity come as bounds.

Cost (documented regularisation): sum_k dt_k (w_a |a_k|^2 + w_f |F_k|^2 + w_q |qj_k - qj_ref|^2
+ w_v |v_k|^2); weights are parameters too.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import lie
from .dynamics import WholeBodyDynamics
from .robot import RobotModel

N_SLOT = 13  # contact slot parameters: origin 3, normal 3, axis_u 3, axis_v 3, friction 1
N_SURFACE = 6  # guard parameters per surface: origin 3, normal 3
N_WEIGHTS = 4
CONE_ROWS = 5  # f.n >= 0 and four pyramid faces
SLOT_ROWS = 3  # height above the plane, u and v in-patch coordinates


@dataclass(frozen=True)
class ProblemShape:
    """Everything that changes the NLP's structure; candidates of one shape share a built solver."""
    robot: str
    parameterization: str
    intervals_per_phase: tuple[int, ...]
    n_surfaces: int

    @property
    def n_intervals(self) -> int:
        return int(sum(self.intervals_per_phase))


@dataclass
class Layout:
    """Index arrays into x, g and p, so a candidate's bounds and parameters are set with numpy."""
    n_x: int
    n_g: int
    n_p: int
    base: np.ndarray        # (K+1, nb)
    joints: np.ndarray      # (K+1, nj)
    velocity: np.ndarray    # (K+1, nv)
    acceleration: np.ndarray  # (K, nv)
    force: np.ndarray       # (K, E, 3)
    g_integration: np.ndarray  # (K, nb_rows + nj + nv)
    g_base_wrench: np.ndarray  # (K, 6)
    g_effort: np.ndarray       # (K, nj)
    g_cone: np.ndarray         # (K, E, 5)
    g_slot: np.ndarray         # (K+1, E, 3)
    g_guard: np.ndarray        # (K+1, E, S)
    g_stick: np.ndarray        # (K, E, 3)
    g_goal_position: np.ndarray  # (3,)
    g_goal_rotation: np.ndarray  # (3,)
    p_dt: np.ndarray          # (n_phases,)
    p_slot: np.ndarray        # (K+1, E, 13)
    p_surface: np.ndarray     # (S, 6)
    p_goal: np.ndarray        # (12,) position 3 + rotation 9 (column-major)
    p_reference_joints: np.ndarray  # (nj,)
    p_weights: np.ndarray     # (4,)
    interval_phase: np.ndarray  # (K,) phase index of each interval


class _Counter:
    """Hands out consecutive index blocks while symbols/rows are appended."""

    def __init__(self) -> None:
        self.n = 0

    def take(self, *shape: int) -> np.ndarray:
        size = int(np.prod(shape))
        block = np.arange(self.n, self.n + size).reshape(shape)
        self.n += size
        return block


def base_pose(parameterization: str, base: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(R, p) of the free-flyer from its variables."""
    if parameterization == "tangent":
        return lie.se3_exp(base)
    return lie.quat_to_rotation(base[3:7]), base[0:3]


def base_integration_residual(parameterization: str, base: ca.SX, base_next: ca.SX,
                              twist_next: ca.SX, h: ca.SX) -> ca.SX:
    """Residual of ``base_next = base (+) twist_next * h`` (zero when satisfied)."""
    if parameterization == "tangent":
        # Paper Eq. 12: difference of the integrated pose and the next pose, both as SE(3) elements.
        predicted = lie.se3_compose(lie.se3_exp(base), lie.se3_exp(twist_next * h))
        return lie.se3_log(*lie.se3_compose(lie.se3_inverse(predicted), lie.se3_exp(base_next)))
    # Usual baseline: Euler on the position, first-order quaternion update (paper Eq. 4) + normalisation.
    rotation = lie.quat_to_rotation(base[3:7])
    position_residual = base_next[0:3] - (base[0:3] + ca.mtimes(rotation, twist_next[0:3]) * h)
    quat = lie.quat_integrate(base[3:7], twist_next[3:6], h)
    quat = quat / ca.norm_2(quat)
    return ca.vertcat(position_residual, base_next[3:7] - quat)


def base_variable_size(parameterization: str) -> int:
    return 6 if parameterization == "tangent" else 7


def stage_functions(robot: RobotModel, shape: ProblemShape, dynamics: WholeBodyDynamics) -> dict[str, ca.Function]:
    """Per-interval and terminal constraint functions (SX), inlined into the NLP by calling them."""
    par = shape.parameterization
    nb, nj, nv, n_ee, n_s = base_variable_size(par), robot.n_joints, robot.model.nv, len(robot.end_effectors), \
        shape.n_surfaces
    weight = robot.mass * robot.gravity
    rnea = dynamics.rnea_function()
    positions = dynamics.contact_positions_function()
    effort = np.where(np.isfinite(robot.effort_limit[6:]), robot.effort_limit[6:], 1.0)

    def sym(name: str, n: int) -> ca.SX:
        return ca.SX.sym(name, n)

    base, joints, vel, acc = sym("base", nb), sym("qj", nj), sym("v", nv), sym("a", nv)
    force = ca.SX.sym("F", 3, n_ee)
    base_n, joints_n, vel_n = sym("base_n", nb), sym("qj_n", nj), sym("v_n", nv)
    h = ca.SX.sym("h")
    slot = ca.SX.sym("slot", N_SLOT, n_ee)
    slot_n = ca.SX.sym("slot_n", N_SLOT, n_ee)
    surfaces = ca.SX.sym("surf", N_SURFACE, n_s)
    q_ref, weights = sym("q_ref", nj), sym("w", N_WEIGHTS)

    def contact_geometry(b: ca.SX, qj: ca.SX, slots: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        rotation, translation = base_pose(par, b)
        points = positions(rotation, translation, qj)
        slot_rows, guard_rows = [], []
        for i in range(n_ee):
            d = points[:, i] - slots[0:3, i]
            slot_rows.append(ca.vertcat(ca.dot(slots[3:6, i], d), ca.dot(slots[6:9, i], d),
                                        ca.dot(slots[9:12, i], d)))
            guard_rows.append(ca.vertcat(*[ca.dot(surfaces[3:6, s], points[:, i] - surfaces[0:3, s])
                                           for s in range(n_s)]))
        return points, ca.horzcat(*slot_rows), ca.horzcat(*guard_rows)

    rotation, translation = base_pose(par, base)
    points, slot_rows, guard_rows = contact_geometry(base, joints, slot)
    points_n, _, _ = contact_geometry(base_n, joints_n, slot_n)
    integration = ca.vertcat(base_integration_residual(par, base, base_n, vel_n[0:6], h),
                             joints_n - joints - vel_n[6:] * h,
                             vel_n - vel - acc * h)
    tau = rnea(rotation, translation, joints, vel, acc, force * weight)
    cone = []
    for i in range(n_ee):
        n, u, v, mu = slot[3:6, i], slot[6:9, i], slot[9:12, i], slot[12, i]
        f = force[:, i]
        fn, fu, fv = ca.dot(n, f), ca.dot(u, f), ca.dot(v, f)
        cone.append(ca.vertcat(fn, fu - mu * fn, -fu - mu * fn, fv - mu * fn, -fv - mu * fn))
    stage_cost = h * (weights[0] * ca.sumsqr(acc) + weights[1] * ca.sumsqr(force)
                      + weights[2] * ca.sumsqr(joints - q_ref) + weights[3] * ca.sumsqr(vel))
    stage = ca.Function(
        "stage", [base, joints, vel, acc, force, base_n, joints_n, vel_n, h, slot, slot_n, surfaces, q_ref, weights],
        [integration, tau[0:6] / weight, tau[6:] / effort, ca.horzcat(*cone), slot_rows, guard_rows,
         points_n - points, stage_cost], {"cse": True})

    goal = sym("goal", 12)
    goal_rotation = ca.reshape(goal[3:12], 3, 3)
    rot_n, trans_n = base_pose(par, base_n)
    _, slot_rows_n, guard_rows_n = contact_geometry(base_n, joints_n, slot_n)
    terminal = ca.Function(
        "terminal", [base_n, joints_n, slot_n, surfaces, goal],
        [slot_rows_n, guard_rows_n, trans_n - goal[0:3], lie.so3_log(ca.mtimes(goal_rotation.T, rot_n))],
        {"cse": True})
    return {"stage": stage, "terminal": terminal}


def build_nlp(robot: RobotModel, shape: ProblemShape) -> tuple[dict, Layout]:
    """The NLP dict for ``casadi.nlpsol`` and the index layout of its x, g and p."""
    dynamics = WholeBodyDynamics(robot.model, robot.contact_frames)
    funcs = stage_functions(robot, shape, dynamics)
    par = shape.parameterization
    n_int, n_phases = shape.n_intervals, len(shape.intervals_per_phase)
    nb, nj, nv, n_ee, n_s = base_variable_size(par), robot.n_joints, robot.model.nv, len(robot.end_effectors), \
        shape.n_surfaces

    xc = _Counter()
    base_idx, joints_idx, vel_idx = (np.zeros((n_int + 1, n), int) for n in (nb, nj, nv))
    acc_idx, force_idx = np.zeros((n_int, nv), int), np.zeros((n_int, n_ee, 3), int)
    for k in range(n_int + 1):  # node-major order keeps the KKT matrix banded
        base_idx[k], joints_idx[k], vel_idx[k] = xc.take(nb), xc.take(nj), xc.take(nv)
        if k < n_int:
            acc_idx[k], force_idx[k] = xc.take(nv), xc.take(n_ee, 3)
    x = ca.SX.sym("x", xc.n)

    pc = _Counter()
    p_dt, p_slot, p_surface = pc.take(n_phases), pc.take(n_int + 1, n_ee, N_SLOT), pc.take(n_s, N_SURFACE)
    p_goal, p_ref, p_w = pc.take(12), pc.take(nj), pc.take(N_WEIGHTS)
    p = ca.SX.sym("p", pc.n)

    interval_phase = np.repeat(np.arange(n_phases), shape.intervals_per_phase)
    surfaces = ca.reshape(p[p_surface.ravel()], N_SURFACE, n_s)  # column-major: (6, S) from (S, 6)
    slot = [ca.reshape(p[p_slot[k].ravel()], N_SLOT, n_ee) for k in range(n_int + 1)]

    gc = _Counter()
    n_integration = (6 if par == "tangent" else 7) + nj + nv
    g_int, g_wrench, g_eff = gc.take(n_int, n_integration), gc.take(n_int, 6), gc.take(n_int, nj)
    g_cone, g_slot, g_guard = gc.take(n_int, n_ee, CONE_ROWS), gc.take(n_int + 1, n_ee, SLOT_ROWS), \
        gc.take(n_int + 1, n_ee, n_s)
    g_stick, g_gpos, g_grot = gc.take(n_int, n_ee, 3), gc.take(3), gc.take(3)
    g = [None] * gc.n

    def put(rows: np.ndarray, expr: ca.SX) -> None:
        # column-major vec of a (rows, E) matrix matches the row-major (E, rows) index blocks
        flat = ca.vec(expr)
        for r, i in enumerate(rows.ravel()):
            g[i] = flat[r]

    cost = 0
    for k in range(n_int):
        h = p[p_dt[interval_phase[k]]]
        force = ca.reshape(x[force_idx[k].ravel()], 3, n_ee)
        (integration, wrench, effort, cone, slot_rows, guard_rows, stick, stage_cost) = funcs["stage"](
            x[base_idx[k]], x[joints_idx[k]], x[vel_idx[k]], x[acc_idx[k]], force,
            x[base_idx[k + 1]], x[joints_idx[k + 1]], x[vel_idx[k + 1]], h, slot[k], slot[k + 1],
            surfaces, p[p_ref], p[p_w])
        put(g_int[k], integration)
        put(g_wrench[k], wrench)
        put(g_eff[k], effort)
        put(g_cone[k], cone)
        put(g_slot[k], slot_rows)
        put(g_guard[k], guard_rows)
        put(g_stick[k], stick)
        cost = cost + stage_cost
    slot_rows, guard_rows, goal_position, goal_rotation = funcs["terminal"](
        x[base_idx[n_int]], x[joints_idx[n_int]], slot[n_int], surfaces, p[p_goal])
    put(g_slot[n_int], slot_rows)
    put(g_guard[n_int], guard_rows)
    put(g_gpos, goal_position)
    put(g_grot, goal_rotation)

    nlp = {"x": x, "p": p, "f": cost, "g": ca.vertcat(*g)}
    layout = Layout(n_x=xc.n, n_g=gc.n, n_p=pc.n, base=base_idx, joints=joints_idx, velocity=vel_idx,
                    acceleration=acc_idx, force=force_idx, g_integration=g_int, g_base_wrench=g_wrench,
                    g_effort=g_eff, g_cone=g_cone, g_slot=g_slot, g_guard=g_guard, g_stick=g_stick,
                    g_goal_position=g_gpos, g_goal_rotation=g_grot, p_dt=p_dt, p_slot=p_slot,
                    p_surface=p_surface, p_goal=p_goal, p_reference_joints=p_ref, p_weights=p_w,
                    interval_phase=interval_phase)
    return nlp, layout
