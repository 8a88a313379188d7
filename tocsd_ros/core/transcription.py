"""Transcription of a contact-phase TO into a CasADi NLP whose *shape* is fixed and whose candidate
(contact modes, surfaces, durations, goal) enters only through parameters and bounds.

Direct multiple shooting with semi-implicit Euler (``v+ = v + a dt``, ``q+ = q (+) v+ dt``); phase ``j``
has a fixed number of intervals, its duration enters as the parameter ``dt_j`` (paper Sec. IV-B with a
per-phase step, so that every candidate of a scenario shares one built solver).

Per node ``k`` the state is the base pose (``xi`` in R^6 with ``T = Exp(xi)`` for the tangent
parameterisation, or position + unit quaternion), the joints and the velocity ``v``; per interval the
control is the acceleration ``a`` and one 3D force per end-effector, in units of the robot's weight.
Variables are ordered ``x_0, u_0, x_1, u_1, ..., x_K`` so interval ``k`` sees the contiguous slice
``z_k = (x_k, u_k, x_{k+1})``.

Constraints of interval ``k`` (rows switched off by infinite bounds when a candidate does not use them):
integration; inverse dynamics with the 6 base rows = 0 and the joint rows within effort limits
(scaled by the limit); per end-effector a *contact slot* (plane, in-patch coordinates, linearised
4-sided friction pyramid of the slot's surface and positive normal force), *guard* rows
``n_s.(p - o_s) >= 0`` against every surface (no penetration) and a *stick* row (no displacement to the
next node while in contact with the same surface). The last node adds its slot and guard rows and the
goal position and, optionally, orientation; joints and zero velocity come as bounds.

Cost (documented regularisation): sum_k dt_k (w_a |a_k|^2 + w_f |F_k|^2 + w_q |qj_k - qj_ref|^2
+ w_v |v_k|^2); the weights are parameters too.

Derivatives are taken symbolically on ONE interval (gradient, Jacobian, upper-triangular Hessian of
its Lagrangian) and evaluated for all intervals with ``Function.map``; the global sparse matrices are
assembled by a fixed gather (Jacobian: every row belongs to one interval) or a fixed sparse sum
(Hessian and gradient: neighbouring intervals share a node). This builds in seconds instead of
differentiating the whole expanded NLP, and lets the per-interval functions be compiled once.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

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
    """Hands out consecutive index blocks."""

    def __init__(self) -> None:
        self.n = 0

    def take(self, *shape: int) -> np.ndarray:
        size = int(np.prod(shape))
        block = np.arange(self.n, self.n + size).reshape(shape)
        self.n += size
        return block


def base_variable_size(parameterization: str) -> int:
    return 6 if parameterization == "tangent" else 7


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


@dataclass(frozen=True)
class Sizes:
    nb: int
    nj: int
    nv: int
    n_ee: int
    n_s: int

    @property
    def nx(self) -> int:
        return self.nb + self.nj + self.nv

    @property
    def nu(self) -> int:
        return self.nv + 3 * self.n_ee

    @property
    def n_integration(self) -> int:
        return self.nb + self.nj + self.nv

    @property
    def n_stage_rows(self) -> int:
        e = self.n_ee
        return self.n_integration + 6 + self.nj + e * (CONE_ROWS + SLOT_ROWS + self.n_s + 3)

    @property
    def n_stage_params(self) -> int:
        return 1 + 2 * N_SLOT * self.n_ee + N_SURFACE * self.n_s + self.nj + N_WEIGHTS

    @property
    def n_terminal_params(self) -> int:
        return N_SLOT * self.n_ee + N_SURFACE * self.n_s + 12


def interval_functions(robot: RobotModel, sizes: Sizes, parameterization: str) -> tuple[ca.Function, ca.Function]:
    """``stage(z, ps) -> (f, g)`` for one interval and ``terminal(x_K, pt) -> g`` (SX)."""
    s = sizes
    dynamics = WholeBodyDynamics(robot.model, robot.contact_frames)
    rnea = dynamics.rnea_function()
    positions = dynamics.contact_positions_function()
    weight = robot.mass * robot.gravity
    effort = np.where(np.isfinite(robot.effort_limit[6:]), robot.effort_limit[6:], 1.0)

    def split_state(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        return x[0:s.nb], x[s.nb:s.nb + s.nj], x[s.nb + s.nj:s.nx]

    def slot_and_guard(base: ca.SX, joints: ca.SX, slots: ca.SX, surfaces: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        rotation, translation = base_pose(parameterization, base)
        points = positions(rotation, translation, joints)
        slot_rows, guard_rows = [], []
        for i in range(s.n_ee):
            d = points[:, i] - slots[0:3, i]
            slot_rows.append(ca.vertcat(ca.dot(slots[3:6, i], d), ca.dot(slots[6:9, i], d), ca.dot(slots[9:12, i], d)))
            guard_rows.append(ca.vertcat(*[ca.dot(surfaces[3:6, k], points[:, i] - surfaces[0:3, k])
                                           for k in range(s.n_s)]))
        return points, ca.vertcat(*slot_rows), ca.vertcat(*guard_rows)

    z = ca.SX.sym("z", 2 * s.nx + s.nu)
    ps = ca.SX.sym("ps", s.n_stage_params)
    base, joints, vel = split_state(z[0:s.nx])
    acc = z[s.nx:s.nx + s.nv]
    force = ca.reshape(z[s.nx + s.nv:s.nx + s.nu], 3, s.n_ee)
    base_n, joints_n, vel_n = split_state(z[s.nx + s.nu:])
    o = 0
    h = ps[o]; o += 1
    slot = ca.reshape(ps[o:o + N_SLOT * s.n_ee], N_SLOT, s.n_ee); o += N_SLOT * s.n_ee
    slot_n = ca.reshape(ps[o:o + N_SLOT * s.n_ee], N_SLOT, s.n_ee); o += N_SLOT * s.n_ee
    surfaces = ca.reshape(ps[o:o + N_SURFACE * s.n_s], N_SURFACE, s.n_s); o += N_SURFACE * s.n_s
    q_ref = ps[o:o + s.nj]; o += s.nj
    weights = ps[o:o + N_WEIGHTS]

    rotation, translation = base_pose(parameterization, base)
    points, slot_rows, guard_rows = slot_and_guard(base, joints, slot, surfaces)
    points_n = positions(*base_pose(parameterization, base_n), joints_n)
    integration = ca.vertcat(base_integration_residual(parameterization, base, base_n, vel_n[0:6], h),
                             joints_n - joints - vel_n[6:] * h, vel_n - vel - acc * h)
    tau = rnea(rotation, translation, joints, vel, acc, force * weight)
    cone = []
    for i in range(s.n_ee):
        n, u, v, mu = slot[3:6, i], slot[6:9, i], slot[9:12, i], slot[12, i]
        f = force[:, i]
        fn, fu, fv = ca.dot(n, f), ca.dot(u, f), ca.dot(v, f)
        cone.append(ca.vertcat(fn, fu - mu * fn, -fu - mu * fn, fv - mu * fn, -fv - mu * fn))
    cost = h * (weights[0] * ca.sumsqr(acc) + weights[1] * ca.sumsqr(force)
                + weights[2] * ca.sumsqr(joints - q_ref) + weights[3] * ca.sumsqr(vel))
    g = ca.vertcat(integration, tau[0:6] / weight, tau[6:] / effort, *cone, slot_rows, guard_rows,
                   ca.vec(points_n - points))
    stage = ca.Function("tocsd_stage", [z, ps], [cost, g], ["z", "ps"], ["f", "g"], {"cse": True})

    x_last = ca.SX.sym("xK", s.nx)
    pt = ca.SX.sym("pt", s.n_terminal_params)
    base_n, joints_n, _ = split_state(x_last)
    slot_n = ca.reshape(pt[0:N_SLOT * s.n_ee], N_SLOT, s.n_ee)
    o = N_SLOT * s.n_ee
    surfaces_n = ca.reshape(pt[o:o + N_SURFACE * s.n_s], N_SURFACE, s.n_s); o += N_SURFACE * s.n_s
    goal = pt[o:o + 12]
    rotation_n, translation_n = base_pose(parameterization, base_n)
    _, slot_rows_n, guard_rows_n = slot_and_guard(base_n, joints_n, slot_n, surfaces_n)
    goal_rotation = ca.reshape(goal[3:12], 3, 3)
    g_last = ca.vertcat(slot_rows_n, guard_rows_n, translation_n - goal[0:3],
                        lie.so3_log(ca.mtimes(goal_rotation.T, rotation_n)))
    terminal = ca.Function("tocsd_terminal", [x_last, pt], [g_last], ["x", "pt"], ["g"], {"cse": True})
    return stage, terminal


def derivative_functions(stage: ca.Function, terminal: ca.Function) -> tuple[dict[str, ca.Function], dict]:
    """Per-interval value, gradient, Jacobian and triu Hessian functions (nonzeros as column vectors),
    and the sparsity patterns those nonzeros belong to."""
    z, ps = stage.sx_in()
    f, g = stage(z, ps)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    hess = ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g, g), z)[0])
    jac = ca.jacobian(g, z)
    x_last, pt = terminal.sx_in()
    g_last = terminal(x_last, pt)
    lam_last = ca.SX.sym("lam_last", g_last.numel())
    hess_last = ca.triu(ca.hessian(ca.dot(lam_last, g_last), x_last)[0])
    jac_last = ca.jacobian(g_last, x_last)
    opts = {"cse": True}
    functions = {
        "stage_fg": ca.Function("tocsd_stage_fg", [z, ps], [f, g], opts),
        "stage_grad": ca.Function("tocsd_stage_grad", [z, ps], [ca.gradient(f, z)], opts),
        "stage_jac": ca.Function("tocsd_stage_jac", [z, ps], [g, jac.nz[:]], opts),
        "stage_hess": ca.Function("tocsd_stage_hess", [z, ps, lam_f, lam_g], [hess.nz[:]], opts),
        "terminal_g": ca.Function("tocsd_terminal_g", [x_last, pt], [g_last], opts),
        "terminal_jac": ca.Function("tocsd_terminal_jac", [x_last, pt], [jac_last.nz[:]], opts),
        "terminal_hess": ca.Function("tocsd_terminal_hess", [x_last, pt, lam_last], [hess_last.nz[:]], opts),
    }
    patterns = {"jac": jac.sparsity(), "hess": hess.sparsity(), "jac_last": jac_last.sparsity(),
                "hess_last": hess_last.sparsity()}
    return functions, patterns


def _triplets(pattern: ca.Sparsity) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = pattern.get_triplet()
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _assemble(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray,
              nonzeros: ca.MX) -> ca.MX:
    """Sparse MX matrix whose entry (rows[t], cols[t]) is the sum of nonzeros[t] over duplicates."""
    keys = cols * n_rows + rows  # column-major keys sort into CCS order
    unique, inverse = np.unique(keys, return_inverse=True)
    u_rows, u_cols = unique % n_rows, unique // n_rows
    colind = np.searchsorted(u_cols, np.arange(n_cols + 1))
    pattern = ca.Sparsity(n_rows, n_cols, colind.tolist(), u_rows.tolist())
    if len(unique) == len(keys):
        values = nonzeros[np.argsort(inverse).tolist()]  # a permutation: plain gather
    else:
        summing = ca.DM(ca.Sparsity.triplet(len(unique), len(keys), inverse.tolist(), list(range(len(keys)))), 1.0)
        values = ca.mtimes(summing, nonzeros)
    return ca.MX(pattern, values)


Compiler = Callable[[dict[str, ca.Function]], dict[str, ca.Function]]


def build_nlp(robot: RobotModel, shape: ProblemShape, compiler: Compiler | None = None) -> tuple[dict, dict, Layout]:
    """The NLP dict and derivative-function options for ``casadi.nlpsol``, and the index layout."""
    par = shape.parameterization
    s = Sizes(base_variable_size(par), robot.n_joints, robot.model.nv, len(robot.end_effectors), shape.n_surfaces)
    stage, terminal = interval_functions(robot, s, par)
    interpreted, patterns = derivative_functions(stage, terminal)
    # Only derivatives are compiled: CasADi differentiates the plain f and g once more (multipliers
    # at the end of a solve), which a compiled function cannot do.
    functions = interpreted if compiler is None else compiler(
        {k: v for k, v in interpreted.items() if k not in ("stage_fg", "terminal_g")})
    n_int, n_phases = shape.n_intervals, len(shape.intervals_per_phase)
    step = s.nx + s.nu
    x_off = step * np.arange(n_int + 1)
    base = x_off[:, None] + np.arange(s.nb)
    joints = x_off[:, None] + s.nb + np.arange(s.nj)
    velocity = x_off[:, None] + s.nb + s.nj + np.arange(s.nv)
    acceleration = x_off[:n_int, None] + s.nx + np.arange(s.nv)
    force = (x_off[:n_int, None] + s.nx + s.nv + np.arange(3 * s.n_ee)).reshape(n_int, s.n_ee, 3)
    n_x = step * n_int + s.nx

    rows = s.n_stage_rows
    g_off = rows * np.arange(n_int)[:, None]
    gc = _Counter()
    g_int, g_wrench, g_eff = gc.take(s.n_integration), gc.take(6), gc.take(s.nj)
    g_cone, g_slot, g_guard, g_stick = (gc.take(s.n_ee, CONE_ROWS), gc.take(s.n_ee, SLOT_ROWS),
                                        gc.take(s.n_ee, s.n_s), gc.take(s.n_ee, 3))
    tc = _Counter()
    t_slot, t_guard, t_pos, t_rot = tc.take(s.n_ee, SLOT_ROWS), tc.take(s.n_ee, s.n_s), tc.take(3), tc.take(3)
    t0 = rows * n_int
    n_g = t0 + tc.n

    def per_interval(block: np.ndarray) -> np.ndarray:
        return g_off.reshape((n_int,) + (1,) * block.ndim) + block[None]

    pc = _Counter()
    p_dt, p_slot, p_surface = pc.take(n_phases), pc.take(n_int + 1, s.n_ee, N_SLOT), pc.take(s.n_s, N_SURFACE)
    p_goal, p_ref, p_w = pc.take(12), pc.take(s.nj), pc.take(N_WEIGHTS)
    interval_phase = np.repeat(np.arange(n_phases), shape.intervals_per_phase)

    z_index = x_off[:n_int, None] + np.arange(2 * s.nx + s.nu)
    ps_index = np.array([np.concatenate([[p_dt[interval_phase[k]]], p_slot[k].ravel(), p_slot[k + 1].ravel(),
                                         p_surface.ravel(), p_ref, p_w]) for k in range(n_int)])
    pt_index = np.concatenate([p_slot[n_int].ravel(), p_surface.ravel(), p_goal])

    x, p = ca.MX.sym("x", n_x), ca.MX.sym("p", pc.n)
    z_all = ca.reshape(x[z_index.ravel().tolist()], z_index.shape[1], n_int)
    ps_all = ca.reshape(p[ps_index.ravel().tolist()], ps_index.shape[1], n_int)
    x_last, pt = x[x_off[n_int]:n_x], p[pt_index.tolist()]

    costs, g_stages = interpreted["stage_fg"].map(n_int)(z_all, ps_all)
    f = ca.sum2(costs)
    g_last = interpreted["terminal_g"](x_last, pt)
    g = ca.vertcat(ca.vec(g_stages), g_last)

    grads = functions["stage_grad"].map(n_int)(z_all, ps_all)
    grad_rows = z_index.ravel()
    grad_f = _assemble(n_x, 1, grad_rows, np.zeros_like(grad_rows), ca.vec(grads))

    g_jac, jac_nz = functions["stage_jac"].map(n_int)(z_all, ps_all)
    jr, jc = _triplets(patterns["jac"])
    lr, lc = _triplets(patterns["jac_last"])
    jac_rows = np.concatenate([(g_off + jr[None, :]).ravel(), t0 + lr])
    jac_cols = np.concatenate([z_index[:, jc].ravel(), x_off[n_int] + lc])
    jac_g = _assemble(n_g, n_x, jac_rows, jac_cols,
                      ca.vertcat(ca.vec(jac_nz), functions["terminal_jac"](x_last, pt)))

    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g)
    hess_nz = functions["stage_hess"].map(n_int)(z_all, ps_all, lam_f, ca.reshape(lam_g[0:t0], rows, n_int))
    hr, hc = _triplets(patterns["hess"])
    er, ec = _triplets(patterns["hess_last"])
    hess_rows = np.concatenate([z_index[:, hr].ravel(), x_off[n_int] + er])
    hess_cols = np.concatenate([z_index[:, hc].ravel(), x_off[n_int] + ec])
    hess = _assemble(n_x, n_x, hess_rows, hess_cols,
                     ca.vertcat(ca.vec(hess_nz), functions["terminal_hess"](x_last, pt, lam_g[t0:])))

    derivatives = {
        "grad_f": ca.Function("grad_f", [x, p], [f, grad_f], ["x", "p"], ["f", "grad_f_x"]),
        "jac_g": ca.Function("jac_g", [x, p], [ca.vertcat(ca.vec(g_jac), g_last), jac_g], ["x", "p"],
                             ["g", "jac_g_x"]),
        "hess_lag": ca.Function("hess_lag", [x, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"],
                                ["triu_hess_gamma_x_x"]),
    }
    layout = Layout(
        n_x=n_x, n_g=n_g, n_p=pc.n, base=base, joints=joints, velocity=velocity, acceleration=acceleration,
        force=force, g_integration=per_interval(g_int), g_base_wrench=per_interval(g_wrench),
        g_effort=per_interval(g_eff), g_cone=per_interval(g_cone),
        g_slot=np.concatenate([per_interval(g_slot), (t0 + t_slot)[None]]),
        g_guard=np.concatenate([per_interval(g_guard), (t0 + t_guard)[None]]),
        g_stick=per_interval(g_stick), g_goal_position=t0 + t_pos, g_goal_rotation=t0 + t_rot,
        p_dt=p_dt, p_slot=p_slot, p_surface=p_surface, p_goal=p_goal, p_reference_joints=p_ref, p_weights=p_w,
        interval_phase=interval_phase)
    return {"x": x, "p": p, "f": f, "g": g}, derivatives, layout
