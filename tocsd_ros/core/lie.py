"""SO(3)/SE(3) operators in CasADi (SX or MX), plus a few numpy helpers.

Conventions follow Pinocchio: a twist / tangent vector xi in R^6 is [linear; angular], a pose is a
pair (R, p) mapping local coordinates to world coordinates (x_world = R x + p), quaternions are
stored x, y, z, w.

Every closed-form expression that is singular at a special angle (0 for exp/log, pi for log) is
replaced near that angle by a Taylor expansion or a better-conditioned formula selected with
`casadi.if_else`. CasADi evaluates both branches of an `if_else` and its derivative multiplies the
unselected branch's derivative by zero, so each branch is also fed "safe" arguments outside its
domain: a NaN or inf in an unselected branch would otherwise poison Ipopt's derivatives.
"""
from __future__ import annotations

import functools
from typing import Tuple, Union

import casadi as ca
import numpy as np
import pinocchio as pin

Sym = Union[ca.SX, ca.MX]
Pose = Tuple[Sym, Sym]

# theta^2 below which sin/cos ratios switch to Taylor series (terms up to theta^6; truncation
# error < 1e-20 there, while the closed forms lose at most ~1e-11 relative just above it).
_SMALL_THETA2 = 1e-4
# The V^-1 coefficient 1/t^2 - cot(t/2)/(2t) cancels badly, so it switches later (series error
# ~2e-16 at t = 0.1).
_SMALL_THETA2_VINV = 1e-2
# so3_log: above this cos(theta) the axis-angle is recovered from the skew part with an
# arcsin series; below _NEAR_PI_COS (theta > ~3.0 rad) the axis comes from the symmetric part.
_SMALL_COS = 1.0 - 0.5 * _SMALL_THETA2
_NEAR_PI_COS = -0.99


def skew(w: Sym) -> Sym:
    """3x3 matrix [w]_x such that [w]_x y = w x y."""
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def _vee_skew_part(R: Sym) -> Sym:
    """vee((R - R^T) / 2) = sin(theta) * axis for a rotation matrix."""
    return 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])


def _rotation_coefficients(theta2: Sym) -> Tuple[Sym, Sym, Sym]:
    """A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3 for t^2 = theta2."""
    small = theta2 < _SMALL_THETA2
    t2 = theta2
    a_small = 1 - t2 / 6 * (1 - t2 / 20 * (1 - t2 / 42))
    b_small = 0.5 - t2 / 24 * (1 - t2 / 30 * (1 - t2 / 56))
    c_small = 1.0 / 6 - t2 / 120 * (1 - t2 / 42 * (1 - t2 / 72))
    t = ca.sqrt(ca.if_else(small, 1.0, theta2))
    sin_t = ca.sin(t)
    half_sin = ca.sin(0.5 * t)
    a_big = sin_t / t
    b_big = 2 * half_sin * half_sin / (t * t)  # 1 - cos t = 2 sin^2(t/2) avoids cancellation
    c_big = (t - sin_t) / (t * t * t)
    return (ca.if_else(small, a_small, a_big),
            ca.if_else(small, b_small, b_big),
            ca.if_else(small, c_small, c_big))


def so3_exp(w: Sym) -> Sym:
    """Rotation matrix exp([w]_x) (Rodrigues), smooth at w = 0."""
    theta2 = ca.dot(w, w)
    a, b, _ = _rotation_coefficients(theta2)
    # [w]_x^2 = w w^T - |w|^2 I
    return ca.DM.eye(3) * (1 - b * theta2) + a * skew(w) + b * ca.mtimes(w, w.T)


def so3_log(R: Sym) -> Sym:
    """Rotation vector w with exp([w]_x) = R and |w| <= pi, safe near 0 and near pi."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1)
    s = _vee_skew_part(R)
    s2 = ca.dot(s, s)
    small = c > _SMALL_COS
    near_pi = c < _NEAR_PI_COS
    general = ca.logic_and(ca.logic_not(small), ca.logic_not(near_pi))

    # theta / sin(theta) = arcsin(x) / x with x^2 = s2 (valid since theta < pi/2 here).
    w_small = s * (1 + s2 * (1.0 / 6 + s2 * (3.0 / 40 + s2 * 5.0 / 112)))

    sin_gen = ca.sqrt(ca.if_else(general, s2, 1.0))
    w_gen = ca.atan2(sin_gen, ca.if_else(general, c, 0.0)) / sin_gen * s

    # Near pi the skew part vanishes; (R + R^T)/2 - c I = (1 - c) a a^T gives the axis from its
    # column with the largest diagonal entry, the skew part only its sign. sin(theta) = s . a is
    # linear in R, so theta stays differentiable even at exactly pi.
    sym = 0.5 * (R + R.T) - c * ca.DM.eye(3)
    d0, d1, d2 = sym[0, 0], sym[1, 1], sym[2, 2]
    pick0 = ca.logic_and(d0 >= d1, d0 >= d2)
    col = ca.if_else(pick0, sym[:, 0], ca.if_else(d1 >= d2, sym[:, 1], sym[:, 2]))
    d_max = ca.if_else(pick0, d0, ca.if_else(d1 >= d2, d1, d2))
    axis = col / ca.sqrt(ca.if_else(near_pi, (1 - c) * d_max, 1.0))
    axis = ca.if_else(ca.dot(s, axis) >= 0, 1.0, -1.0) * axis
    theta_pi = ca.atan2(ca.dot(s, axis), ca.if_else(near_pi, c, -1.0))
    w_pi = theta_pi * axis

    return ca.if_else(small, w_small, ca.if_else(near_pi, w_pi, w_gen))


def _left_jacobian_apply(w: Sym, x: Sym) -> Sym:
    """V(w) x with V the SO(3) left Jacobian, V = I + B [w]_x + C [w]_x^2."""
    _, b, c = _rotation_coefficients(ca.dot(w, w))
    wx = ca.cross(w, x)
    return x + b * wx + c * ca.cross(w, wx)


def _left_jacobian_inverse_apply(w: Sym, x: Sym) -> Sym:
    """V(w)^-1 x = x - [w]_x x / 2 + D [w]_x^2 x, D = 1/t^2 - cot(t/2) / (2 t)."""
    theta2 = ca.dot(w, w)
    small = theta2 < _SMALL_THETA2_VINV
    t2 = theta2
    d_small = 1.0 / 12 + t2 * (1.0 / 720 + t2 * (1.0 / 30240 + t2 / 1209600))
    t = ca.sqrt(ca.if_else(small, 1.0, theta2))
    d_big = 1 / (t * t) - ca.cos(0.5 * t) / (2 * t * ca.sin(0.5 * t))
    d = ca.if_else(small, d_small, d_big)
    wx = ca.cross(w, x)
    return x - 0.5 * wx + d * ca.cross(w, wx)


def se3_exp(xi: Sym) -> Pose:
    """Pose (R, p) = Exp(xi), xi = [rho; omega]."""
    rho, omega = xi[0:3], xi[3:6]
    return so3_exp(omega), _left_jacobian_apply(omega, rho)


def se3_log(R: Sym, p: Sym) -> Sym:
    """Tangent vector xi = Log(R, p) = [V(omega)^-1 p; omega]."""
    omega = so3_log(R)
    return ca.vertcat(_left_jacobian_inverse_apply(omega, p), omega)


def se3_compose(a: Pose, b: Pose) -> Pose:
    """a * b."""
    Ra, pa = a
    Rb, pb = b
    return ca.mtimes(Ra, Rb), ca.mtimes(Ra, pb) + pa


def se3_inverse(a: Pose) -> Pose:
    """a^-1 = (R^T, -R^T p)."""
    R, p = a
    return R.T, -ca.mtimes(R.T, p)


def se3_act_point(a: Pose, x: Sym) -> Sym:
    """Image R x + p of a point x."""
    R, p = a
    return ca.mtimes(R, x) + p


def se3_difference(xi1: Sym, xi2: Sym) -> Sym:
    """Log(Exp(xi1)^-1 Exp(xi2)): body-frame displacement from pose 1 to pose 2."""
    return se3_log(*se3_compose(se3_inverse(se3_exp(xi1)), se3_exp(xi2)))


def se3_integrate(xi: Sym, twist: Sym, h: Union[Sym, float]) -> Sym:
    """Log(Exp(xi) Exp(twist h)): pose xi moved by the body twist for a time h."""
    return se3_log(*se3_compose(se3_exp(xi), se3_exp(twist * h)))


@functools.lru_cache(maxsize=None)
def exp_function() -> ca.Function:
    """se3_exp: xi (6) -> R (3x3), p (3)."""
    xi = ca.SX.sym('xi', 6)
    R, p = se3_exp(xi)
    return ca.Function('se3_exp', [xi], [R, p], ['xi'], ['R', 'p'])


@functools.lru_cache(maxsize=None)
def log_function() -> ca.Function:
    """se3_log: R (3x3), p (3) -> xi (6)."""
    R = ca.SX.sym('R', 3, 3)
    p = ca.SX.sym('p', 3)
    return ca.Function('se3_log', [R, p], [se3_log(R, p)], ['R', 'p'], ['xi'])


@functools.lru_cache(maxsize=None)
def difference_function() -> ca.Function:
    """se3_difference: xi1 (6), xi2 (6) -> dxi (6)."""
    xi1 = ca.SX.sym('xi1', 6)
    xi2 = ca.SX.sym('xi2', 6)
    return ca.Function('se3_difference', [xi1, xi2], [se3_difference(xi1, xi2)],
                       ['xi1', 'xi2'], ['dxi'])


@functools.lru_cache(maxsize=None)
def integrate_function() -> ca.Function:
    """se3_integrate: xi (6), twist (6), h (1) -> xi_next (6)."""
    xi = ca.SX.sym('xi', 6)
    twist = ca.SX.sym('twist', 6)
    h = ca.SX.sym('h')
    return ca.Function('se3_integrate', [xi, twist, h], [se3_integrate(xi, twist, h)],
                       ['xi', 'twist', 'h'], ['xi_next'])


def quat_multiply(q1: Sym, q2: Sym) -> Sym:
    """Hamilton product q1 (x) q2, both stored x, y, z, w."""
    v1, w1 = q1[0:3], q1[3]
    v2, w2 = q2[0:3], q2[3]
    return ca.vertcat(w1 * v2 + w2 * v1 + ca.cross(v1, v2), w1 * w2 - ca.dot(v1, v2))


def quat_to_rotation(quat: Sym) -> Sym:
    """Rotation matrix of a unit quaternion (x, y, z, w); same formula as Eigen/Pinocchio."""
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def quat_integrate(quat: Sym, omega_body: Sym, h: Union[Sym, float]) -> Sym:
    """First-order step quat + h/2 quat (x) [omega; 0].

    Not normalised: the TO adds a unit-norm constraint instead."""
    return quat + 0.5 * h * quat_multiply(quat, ca.vertcat(omega_body, 0))


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0."""
    quat = pin.Quaternion(np.asarray(R, dtype=float)).coeffs().copy()
    return -quat if quat[3] < 0 else quat


def pose_from_xi(xi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Numeric Exp: xi (6) -> (R, p)."""
    M = pin.exp6(pin.Motion(np.asarray(xi, dtype=float)))
    return M.rotation.copy(), M.translation.copy()


def xi_from_pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Numeric Log: (R, p) -> xi (6)."""
    return pin.log6(pin.SE3(np.asarray(R, dtype=float), np.asarray(p, dtype=float))).vector.copy()
