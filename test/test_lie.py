"""SE(3)/SO(3) operators in tocsd_ros.core.lie against Pinocchio."""
import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from tocsd_ros.core import lie

TOL = 1e-9
# rotation angles covering both Taylor branches, their thresholds and the near-pi branch
ANGLES = [0.0, 1e-9, 1e-5, 1e-3, 0.0099, 0.0101, 0.0141, 0.0142, 0.099, 0.101, 0.5, 1.0, 2.0,
          3.0, np.pi - 0.15, np.pi - 0.1, np.pi - 1e-3, np.pi - 1e-6]


def unit(rng):
    x = rng.normal(size=3)
    return x / np.linalg.norm(x)


def twists(seed=0, per_angle=4):
    """Tangent vectors whose angular part has each of ANGLES as norm, plus fully random ones."""
    rng = np.random.default_rng(seed)
    out = [np.concatenate([rng.normal(size=3), th * unit(rng)])
           for th in ANGLES for _ in range(per_angle)]
    out += [rng.normal(size=6) for _ in range(20)]
    return [x for x in out if np.linalg.norm(x[3:]) < np.pi]


SX3 = ca.SX.sym('w', 3)
SO3_EXP = ca.Function('so3_exp', [SX3], [lie.so3_exp(SX3)])
SXR = ca.SX.sym('R', 3, 3)
SO3_LOG = ca.Function('so3_log', [SXR], [lie.so3_log(SXR)])


def np_(x):
    return np.array(x, dtype=float)


def test_so3_exp_log_match_pinocchio():
    for xi in twists():
        w = xi[3:]
        R = pin.exp3(w)
        assert np.abs(np_(SO3_EXP(w)) - R).max() <= TOL
        assert np.abs(np_(SO3_LOG(R)).ravel() - pin.log3(R)).max() <= TOL
        assert np.abs(np_(SO3_LOG(R)).ravel() - w).max() <= TOL


def test_se3_exp_log_match_pinocchio():
    exp, log = lie.exp_function(), lie.log_function()
    for xi in twists(seed=1):
        M = pin.exp6(pin.Motion(xi))
        R, p = exp(xi)
        assert np.abs(np_(R) - M.rotation).max() <= TOL
        assert np.abs(np_(p).ravel() - M.translation).max() <= TOL
        ref = pin.log6(M).vector
        assert np.abs(np_(log(M.rotation, M.translation)).ravel() - ref).max() <= TOL
        assert np.abs(ref - xi).max() <= TOL  # Log(Exp(xi)) = xi


def test_log_at_exactly_pi_is_a_valid_logarithm():
    rng = np.random.default_rng(2)
    for _ in range(10):
        axis = unit(rng)
        R = pin.exp3(np.pi * axis)
        w = np_(SO3_LOG(R)).ravel()
        assert np.isfinite(w).all()
        assert abs(np.linalg.norm(w) - np.pi) <= TOL
        assert np.abs(pin.exp3(w) - R).max() <= TOL
    # axis along a coordinate axis: the symmetric part has a single non-zero column
    for k in range(3):
        R = pin.exp3(np.pi * np.eye(3)[k])
        assert np.abs(pin.exp3(np_(SO3_LOG(R)).ravel()) - R).max() <= TOL


def test_difference_and_integrate():
    diff, integ = lie.difference_function(), lie.integrate_function()
    rng = np.random.default_rng(3)
    for xi in twists(seed=3, per_angle=1):
        for h in (1e-3, 0.05):
            V = rng.normal(size=6)
            nxt = np_(integ(xi, V, h)).ravel()
            ref = pin.log6(pin.exp6(pin.Motion(xi)) * pin.exp6(pin.Motion(V * h))).vector
            assert np.abs(nxt - ref).max() <= TOL
            assert np.abs(np_(diff(xi, nxt)).ravel() - V * h).max() <= TOL
        xi2 = rng.normal(size=6)
        ref = pin.log6(pin.exp6(pin.Motion(xi)).inverse() * pin.exp6(pin.Motion(xi2))).vector
        assert np.abs(np_(diff(xi, xi2)).ravel() - ref).max() <= TOL
    assert np.abs(np_(diff(xi2, xi2))).max() <= TOL


def test_compose_inverse_act():
    Ra, pa, Rb, pb = (ca.SX.sym(n, *s) for n, s in
                      (('Ra', (3, 3)), ('pa', (3, 1)), ('Rb', (3, 3)), ('pb', (3, 1))))
    x = ca.SX.sym('x', 3)
    f = ca.Function('f', [Ra, pa, Rb, pb, x],
                    [*lie.se3_compose((Ra, pa), (Rb, pb)), *lie.se3_inverse((Ra, pa)),
                     lie.se3_act_point((Ra, pa), x)])
    for _ in range(5):
        A, B = pin.SE3.Random(), pin.SE3.Random()
        pt = np.random.default_rng(4).normal(size=3)
        RC, pC, Ri, pi_, y = (np_(o) for o in f(A.rotation, A.translation, B.rotation,
                                                 B.translation, pt))
        C, Ai = A * B, A.inverse()
        assert np.abs(RC - C.rotation).max() <= TOL
        assert np.abs(pC.ravel() - C.translation).max() <= TOL
        assert np.abs(Ri - Ai.rotation).max() <= TOL
        assert np.abs(pi_.ravel() - Ai.translation).max() <= TOL
        assert np.abs(y.ravel() - A.act(pt)).max() <= TOL


def test_jacobians_finite_and_correct_at_zero():
    xi = ca.SX.sym('xi', 6)
    R, p = lie.se3_exp(xi)
    J = np_(ca.Function('J', [xi], [ca.jacobian(ca.vertcat(ca.vec(R), p), xi)])(np.zeros(6)))
    assert np.isfinite(J).all()
    expected = np.zeros((12, 6))
    for k in range(3):  # dR/domega_k at 0 = [e_k]_x, column-major vec
        expected[:9, 3 + k] = pin.skew(np.eye(3)[k]).ravel(order='F')
    expected[9:, :3] = np.eye(3)
    assert np.abs(J - expected).max() <= TOL

    # d Log(Exp(xi)) / d xi = I, at 0 and on both sides of every branch switch
    roundtrip = ca.Function('rt', [xi], [ca.jacobian(lie.se3_log(R, p), xi)])
    for x in [np.zeros(6)] + twists(seed=5, per_angle=1):
        Jrt = np_(roundtrip(x))
        assert np.isfinite(Jrt).all()
        assert np.abs(Jrt - np.eye(6)).max() <= TOL

    # integrate at the identity with zero twist: the Jacobian wrt the twist is h * I
    tw, h = ca.SX.sym('tw', 6), 0.05
    Ji = ca.Function('Ji', [xi, tw],
                     [ca.jacobian(lie.se3_integrate(xi, tw, h), ca.vertcat(xi, tw))])
    Jv = np_(Ji(np.zeros(6), np.zeros(6)))
    assert np.isfinite(Jv).all()
    assert np.abs(Jv - np.hstack([np.eye(6), h * np.eye(6)])).max() <= TOL


def test_log_jacobian_finite_at_pi():
    J = ca.Function('J', [SXR], [ca.jacobian(lie.so3_log(SXR), SXR)])
    for k in range(3):
        assert np.isfinite(np_(J(pin.exp3(np.pi * np.eye(3)[k])))).all()
    assert np.isfinite(np_(J(pin.exp3(np.pi * unit(np.random.default_rng(6)))))).all()


def test_mx_symbols():
    xi = ca.MX.sym('xi', 6)
    f = ca.Function('f', [xi], [lie.se3_log(*lie.se3_exp(xi))])
    for x in twists(seed=7, per_angle=1):
        assert np.abs(np_(f(x)).ravel() - x).max() <= TOL


def test_quaternions():
    rng = np.random.default_rng(8)
    qa, qb, w = ca.SX.sym('qa', 4), ca.SX.sym('qb', 4), ca.SX.sym('w', 3)
    h = ca.SX.sym('h')
    to_rot = ca.Function('r', [qa], [lie.quat_to_rotation(qa)])
    mult = ca.Function('m', [qa, qb], [lie.quat_multiply(qa, qb)])
    step = ca.Function('s', [qa, w, h], [lie.quat_integrate(qa, w, h)])
    model = pin.buildSampleModelHumanoid()  # any free-flyer model: only its base is used
    for _ in range(10):
        A, B = pin.Quaternion(pin.SE3.Random().rotation), pin.Quaternion(pin.SE3.Random().rotation)
        assert np.abs(np_(to_rot(A.coeffs())) - A.matrix()).max() <= TOL
        assert np.abs(np_(mult(A.coeffs(), B.coeffs())).ravel() - (A * B).coeffs()).max() <= TOL
        omega = rng.normal(size=3)
        q = pin.neutral(model)
        q[3:7] = A.coeffs()
        for dt in (1e-3, 1e-4):
            v = np.zeros(model.nv)
            v[3:6] = omega * dt
            ref = pin.integrate(model, q, v)
            err = np.abs(np_(step(A.coeffs(), omega, dt)).ravel() - ref[3:7]).max()
            assert err <= 0.5 * (np.linalg.norm(omega) * dt) ** 2


def test_numpy_helpers():
    rng = np.random.default_rng(9)
    for _ in range(10):
        M = pin.SE3.Random()
        quat = lie.rotation_to_quat(M.rotation)
        assert quat[3] >= 0 and abs(np.linalg.norm(quat) - 1) <= TOL
        assert np.abs(pin.Quaternion(quat).matrix() - M.rotation).max() <= TOL
        xi = lie.xi_from_pose(M.rotation, M.translation)
        R, p = lie.pose_from_xi(xi)
        assert np.abs(R - M.rotation).max() <= TOL and np.abs(p - M.translation).max() <= TOL
        x = rng.normal(size=6)
        R, p = lie.pose_from_xi(x)
        assert np.abs(np_(lie.exp_function()(x)[0]) - R).max() <= TOL


@pytest.mark.parametrize('factory', [lie.exp_function, lie.log_function,
                                     lie.difference_function, lie.integrate_function])
def test_factories_are_cached_sx(factory):
    assert factory() is factory()
    assert factory().is_a('SXFunction')
