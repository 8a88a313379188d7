"""The NLP's hand-assembled derivatives (per-interval functions gathered into global sparse matrices)
equal CasADi's own derivatives of the assembled constraints and Lagrangian, on a small Talos problem at
a random point: any row, column or Hessian part assembled in the wrong place shows up here."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tocsd_ros.core.environment import make_surface
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.trajopt import surface_values
from tocsd_ros.core.transcription import (FAMILIES, ProblemShape, _assemble, build_nlp,
                                          solid_clearance_overestimate, surface_clearance)


@pytest.fixture(scope="module")
def problem():
    robot = load_robot("talos")
    nlp, derivatives, layout = build_nlp(robot, ProblemShape("talos", "tangent", 3, 4))
    return nlp, derivatives, layout


def test_every_family_has_rows_where_it_says(problem) -> None:
    _, _, layout = problem
    n_intervals = 3
    for family in FAMILIES:
        rows = layout.rows[family.name]
        expected = {"interval": n_intervals, "node": n_intervals + 1}.get(family.where)
        if expected is not None:
            assert rows.shape[0] == expected, family.name
    every = np.concatenate([layout.rows[f.name].ravel() for f in FAMILIES])
    assert np.array_equal(np.sort(every), np.arange(layout.n_g))  # each row owned by exactly one family


def test_assembled_jacobian_and_hessian_match_casadi(problem) -> None:
    nlp, derivatives, layout = problem
    rng = np.random.default_rng(7)
    x_value = 0.1 * rng.standard_normal(layout.n_x)
    p_value = rng.uniform(0.2, 1.0, layout.n_p)
    lam_g_value = rng.standard_normal(layout.n_g)
    x, p = nlp["x"], nlp["p"]
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", layout.n_g)
    reference = ca.Function("reference", [x, p, lam_f, lam_g], [
        ca.jacobian(nlp["g"], x), ca.triu(ca.hessian(lam_f * nlp["f"] + ca.dot(lam_g, nlp["g"]), x)[0])])
    jac_expected, hess_expected = (np.asarray(ca.densify(m)) for m in reference(x_value, p_value, 0.7, lam_g_value))
    _, jac = derivatives["jac_g"](x_value, p_value)
    hess = derivatives["hess_lag"](x_value, p_value, 0.7, lam_g_value)
    np.testing.assert_allclose(np.asarray(ca.densify(jac)), jac_expected, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(np.asarray(ca.densify(hess)), hess_expected, rtol=1e-7, atol=1e-7)


def test_joint_velocity_rows_bound_the_whole_interval(problem) -> None:
    """Under the first-order hold the joint velocity is quadratic over an interval; with the node
    velocities within their limits, the ``velocity_between`` rows within [-1, 1] bound every instant of
    it (a row at the midpoint alone let it peak at 1.11 x the limit between the nodes)."""
    nlp, _, layout = problem
    robot = load_robot("talos")
    rng = np.random.default_rng(3)
    x_value = rng.standard_normal(layout.n_x)
    p_value = rng.uniform(0.05, 0.2, layout.n_p)
    g = np.asarray(ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"]])(x_value, p_value)).ravel()
    limit = robot.v_limit[6:]
    for k in range(layout.p_dt.shape[0]):
        h = p_value[layout.p_dt[k]]
        v0, a0, a1 = (x_value[idx[k + i]][6:] for idx, i in
                      ((layout.velocity, 0), (layout.acceleration, 0), (layout.acceleration, 1)))
        rows = g[layout.rows["velocity_between"][k]]
        np.testing.assert_allclose(rows * limit, v0 + h / 2 * a0, rtol=1e-12, atol=1e-12)
        v1 = v0 + h * (a0 + a1) / 2  # the velocity the integration rows give the next node
        t = np.linspace(0.0, h, 201)[:, None]
        speeds = np.abs(v0 + a0 * t + (a1 - a0) * t ** 2 / (2 * h))  # a linear in t over the interval
        hull = np.max(np.abs([v0, rows * limit, v1]), axis=0)
        assert np.all(speeds.max(axis=0) <= hull + 1e-12)
        # not a loose bound: where the hold's acceleration changes sign, the peak is inside the interval
        inside = (a0 * a1 < 0) & (speeds.max(axis=0) > np.maximum(np.abs(v0), np.abs(v1)) + 1e-9)
        assert inside.any()


def test_joint_position_rows_bound_the_whole_interval(problem) -> None:
    """Under the first-order hold a joint's position is cubic over an interval; its inner Bernstein
    coefficients are the ``position_between`` rows (scaled to [-1, 1] over the joint's range), and with
    the nodes within the range the whole cubic lies within their hull."""
    nlp, _, layout = problem
    robot = load_robot("talos")
    lower, upper = robot.q_lower[7:], robot.q_upper[7:]
    centre, half = (lower + upper) / 2, (upper - lower) / 2
    rng = np.random.default_rng(4)
    x_value = rng.standard_normal(layout.n_x)
    p_value = rng.uniform(0.05, 0.2, layout.n_p)
    g = np.asarray(ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"]])(x_value, p_value)).ravel()
    for k in range(layout.p_dt.shape[0]):
        h = p_value[layout.p_dt[k]]
        q0, v0, a0, a1 = (x_value[idx[k + i]][j] for idx, i, j in
                          ((layout.joints, 0, slice(None)), (layout.velocity, 0, slice(6, None)),
                           (layout.acceleration, 0, slice(6, None)), (layout.acceleration, 1, slice(6, None))))
        inner = centre + half * g[layout.rows["position_between"][k]]  # (2, nj) in rad
        np.testing.assert_allclose(inner[0], q0 + h / 3 * v0, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(inner[1], q0 + 2 * h / 3 * v0 + h * h / 6 * a0, rtol=1e-12, atol=1e-12)
        q1 = q0 + h * v0 + h * h * (a0 / 3 + a1 / 6)  # where the integration rows put the next node
        t = np.linspace(0.0, h, 201)[:, None]
        path = q0 + v0 * t + a0 * t ** 2 / 2 + (a1 - a0) * t ** 3 / (6 * h)
        coefficients = np.array([q0, inner[0], inner[1], q1])
        assert np.all(path.max(axis=0) <= coefficients.max(axis=0) + 1e-12)
        assert np.all(path.min(axis=0) >= coefficients.min(axis=0) - 1e-12)


def test_assembly_sums_repeated_entries() -> None:
    """Entries named up to six times, in any order: the assembled matrix holds each position's sum."""
    rng = np.random.default_rng(5)
    rows, cols = rng.integers(0, 7, 300), rng.integers(0, 5, 300)
    rows[:6], cols[:6] = 3, 2  # one position six times, the rest as they fall
    values = rng.standard_normal(300)
    symbols = ca.MX.sym("v", 300)
    matrix = ca.Function("m", [symbols], [_assemble(7, 5, rows, cols, symbols)])(values)
    expected = np.zeros((7, 5))
    np.add.at(expected, (rows, cols), values)
    assert matrix.nnz() == len(set(zip(rows.tolist(), cols.tolist())))
    np.testing.assert_allclose(np.asarray(ca.densify(matrix)), expected, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("half_extents", [(1.5, 0.01, 0.01), (0.3, 0.3, 0.001), (0.0005, 0.0005, 0.15)])
def test_a_solid_reads_clear_at_most_its_bound_inside(half_extents) -> None:
    """The rounded box distance of the NLP against Surface.signed_distance: no point inside the solid
    reads more than ``solid_clearance_overestimate`` (the lower bound a solid's clearance rows get), the
    bound is reached at its corners, and outside the rounding keeps within 1 mm of the truth."""

    hu, hv, half_thickness = half_extents
    surface = make_surface("bar", (0.2, -0.1, 0.9), (0, 0, 1), (1, 0, 0), hu, hv, 0.8, thickness=2 * half_thickness)
    point = ca.SX.sym("p", 3)
    clearance = ca.Function("clearance", [point], [surface_clearance(point, 0.0, ca.DM(surface_values(surface)))])
    rng = np.random.default_rng(3)
    half = np.array(half_extents)
    centre = np.array([0.2, -0.1, 0.9 - half_thickness])
    local = rng.uniform(-1.0, 1.0, (20000, 3)) * half
    face = rng.integers(0, 3, 10000)  # the first half pushed onto a face each
    local[np.arange(10000), face] = np.sign(local[np.arange(10000), face]) * half[face]
    corners = np.array([[su, sv, sn] for su in (-1, 1) for sv in (-1, 1) for sn in (-1, 1)]) * half
    inside = centre + np.vstack([local, corners])
    rounded = np.asarray(clearance.map(len(inside))(inside.T)).ravel()
    bound = solid_clearance_overestimate(half_extents)
    assert rounded.max() <= bound + 1e-12  # reached at the corners
    assert rounded.max() >= 0.99 * bound
    outside = centre + rng.uniform(-1.0, 1.0, (20000, 3)) * (half + 0.05)
    outside = outside[surface.signed_distance(outside) > 0]
    np.testing.assert_allclose(np.asarray(clearance.map(len(outside))(outside.T)).ravel(),
                               surface.signed_distance(outside), atol=1e-3)
