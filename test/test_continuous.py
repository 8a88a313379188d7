"""Continuous-time check (``core/continuous.py``): synthetic motions with known answers, and the plan of the
first (4-node, semi-implicit Euler) transcription, which this check must reject.

``data/handrails_4node_plan.npz`` is ``tocsd plan --scenario handrails --seed 1`` at commit 8aead14 (the old
transcription, 47 nodes, dt up to 0.176 s); issue 10 measured 0.36 m stance slip and 1.06 m g base force
residual on that plan.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from tocsd_ros.core.continuous import continuous_check, continuous_check_and_sites
from tocsd_ros.core.environment import Environment, make_environment, make_surface
from tocsd_ros.core.result import Trajectory
from tocsd_ros.core.robot import RobotModel, load_robot
from tocsd_ros.core.verify import physics_check
from tocsd_ros.io.render import load_trajectory_files

DATA = Path(__file__).resolve().parent / "data"
UP, X = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("talos")


@pytest.fixture(scope="module")
def standing_q(robot: RobotModel) -> np.ndarray:
    """Half-sitting with the soles on z = 0."""
    q = robot.reference_q.copy()
    q[2] -= min(p.translation[2] for p in robot.frame_placements(q)[:2])
    return q


def synthetic(robot: RobotModel, times: np.ndarray, q: np.ndarray, v: np.ndarray, a: np.ndarray,
              forces: np.ndarray, contact: np.ndarray, surface: np.ndarray, interpolation: str) -> Trajectory:
    return Trajectory(times=times, q=q, v=v, a=a, forces=forces, tau=np.zeros_like(a), contact=contact,
                      surface=surface, joint_names=robot.joint_names, end_effectors=robot.ee_names,
                      surface_names=[], schedule=(), control_interpolation=interpolation)


def still(robot: RobotModel, q: np.ndarray, n_nodes: int, interpolation: str, forces: np.ndarray | None = None,
          contact: np.ndarray | None = None, surface: np.ndarray | None = None) -> Trajectory:
    """The robot held at ``q`` for (n_nodes - 1) intervals of 0.1 s."""
    n_controls = n_nodes if interpolation == "first_order_hold" else n_nodes - 1
    n_ee = len(robot.ee_names)
    return synthetic(robot, np.linspace(0.0, 0.1 * (n_nodes - 1), n_nodes), np.tile(q, (n_nodes, 1)),
                     np.zeros((n_nodes, robot.model.nv)), np.zeros((n_controls, robot.model.nv)),
                     np.zeros((n_controls, n_ee, 3)) if forces is None else np.tile(forces, (n_controls, 1, 1)),
                     np.zeros((n_nodes, n_ee), bool) if contact is None else contact,
                     np.full((n_nodes, n_ee), -1) if surface is None else surface, interpolation)


def balancing_forces(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """World point forces at the four contact points whose base wrench cancels gravity's (least norm).

    Four non-collinear points are needed: two feet alone cannot resist a moment about the line between them.
    """
    model, data = robot.model, robot.model.createData()
    gravity = pin.rnea(model, data, q, np.zeros(model.nv), np.zeros(model.nv))[:6]
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    blocks = [pin.getFrameJacobian(model, data, model.getFrameId(f), pin.LOCAL_WORLD_ALIGNED)[:3, :6].T
              for f in robot.contact_frames]
    forces, *_ = np.linalg.lstsq(np.hstack(blocks), gravity, rcond=None)
    return forces.reshape(len(blocks), 3)


def hand_pads(robot: RobotModel, q: np.ndarray) -> list:
    """Small thin pads under each hand's contact point, for the hands only."""
    hands = robot.frame_placements(q)[2:]
    return [make_surface(f"pad_{i}", p.translation, UP, X, 0.03, 0.03, 0.8, (name,))
            for i, (p, name) in enumerate(zip(hands, ("left_hand", "right_hand")))]


# --- Surface.signed_distance ------------------------------------------------------------------------

def test_signed_distance_of_a_solid_box_and_a_thin_patch() -> None:
    box = make_surface("box", (0, 0, 1), UP, X, 0.5, 0.2, 0.8, thickness=0.1)  # spans z in [0.9, 1.0]
    points = np.array([[0, 0, 0.97], [0, 0, 1.1], [0.6, 0, 0.95], [0.6, 0.3, 1.0], [0, 0, 0.5]])
    np.testing.assert_allclose(box.signed_distance(points), [-0.03, 0.1, 0.1, np.hypot(0.1, 0.1), 0.4])
    thin = make_surface("thin", (0, 0, 0), UP, X, 0.5, 0.2, 0.8)
    np.testing.assert_allclose(thin.signed_distance(np.array([[0, 0, -0.1], [0, 0, 0.3], [1, 0, -1]])),
                               [-0.1, 0.3, np.inf])


# --- synthetic motions ------------------------------------------------------------------------------

@pytest.mark.parametrize("interpolation", ["zero_order_hold", "first_order_hold"])
def test_standing_still_with_balancing_forces_has_no_residual(robot: RobotModel, standing_q: np.ndarray,
                                                              interpolation: str) -> None:
    env = Environment("", (*make_environment("flat").surfaces, *hand_pads(robot, standing_q)))
    contact = np.ones((6, 4), bool)
    surface = np.tile([0, 0, 1, 2], (6, 1))
    tr = still(robot, standing_q, 6, interpolation, balancing_forces(robot, standing_q), contact, surface)
    ct = continuous_check(robot, env, tr)
    assert ct["ct_interpolation"] == interpolation and ct["ct_step_s"] == 1e-3
    for key in ("ct_base_force_residual_max", "ct_base_force_residual_p95", "ct_base_moment_residual_max",
                "ct_base_moment_residual_p95"):
        assert ct[key] < 1e-9, (key, ct)
    for key in ("ct_max_stance_slip", "ct_max_penetration", "ct_max_node_defect", "ct_max_configuration_defect",
                "ct_max_touchdown_speed", "ct_worst_joint_velocity_ratio", "ct_max_joint_acceleration",
                "ct_max_joint_position_excess"):
        assert ct[key] < 1e-9, (key, ct)


def test_standing_still_without_forces_leaves_gravity_unbalanced(robot: RobotModel, standing_q: np.ndarray) -> None:
    ct = continuous_check(robot, make_environment("flat"), still(robot, standing_q, 3, "zero_order_hold"))
    assert ct["ct_base_force_residual_max"] == pytest.approx(1.0, rel=1e-9)
    assert ct["ct_base_force_residual_p95"] == pytest.approx(1.0, rel=1e-9)


def cubic_motion(robot: RobotModel, q0: np.ndarray, times: np.ndarray) -> Trajectory:
    """Base translation (fixed orientation) and joints following one cubic in time: the acceleration is
    linear in t, so a first-order hold of its node values reproduces it exactly."""
    rng = np.random.default_rng(3)
    nv = robot.model.nv
    c1, c2, c3 = (rng.uniform(-s, s, nv) for s in (0.3, 0.5, 0.5))
    c1[3:6] = c2[3:6] = c3[3:6] = 0.0  # no base rotation: the base position then lives in a vector space
    t = times[:, None]
    disp, v, a = c1 * t + c2 * t ** 2 + c3 * t ** 3, c1 + 2 * c2 * t + 3 * c3 * t ** 2, 2 * c2 + 6 * c3 * t
    q = np.array([pin.integrate(robot.model, q0, d) for d in disp])
    n = len(times)
    return synthetic(robot, times, q, v, a, np.zeros((n, 4, 3)), np.zeros((n, 4), bool), np.full((n, 4), -1),
                     "first_order_hold")


def test_first_order_hold_of_a_cubic_motion_lands_on_every_node(robot: RobotModel, standing_q: np.ndarray) -> None:
    times = np.cumsum([0.0, 0.05, 0.12, 0.0731, 0.2, 0.09])  # uneven, not multiples of the step
    tr = cubic_motion(robot, standing_q, times)
    ct = continuous_check(robot, make_environment("flat"), tr)
    assert ct["ct_max_node_defect"] < 1e-9, ct
    assert ct["ct_max_configuration_defect"] < 1e-9, ct
    assert ct["ct_max_joint_velocity_defect"] < 1e-9, ct
    # |a| of each joint is linear in t, so its maximum is at a node.
    assert ct["ct_max_joint_acceleration"] == pytest.approx(np.abs(tr.a[:, 6:]).max(), rel=1e-12)
    limited = np.isfinite(robot.v_limit[6:])
    assert ct["ct_worst_joint_velocity_ratio"] >= np.max(np.abs(tr.v[:, 6:][:, limited]) / robot.v_limit[6:][limited])
    # The node check holds the nodes to the same first-order-hold rule.
    assert physics_check(robot, make_environment("flat"), tr).max_integration_residual < 1e-9


def test_a_joint_swinging_past_its_limit_between_nodes_within_it_is_reported(robot: RobotModel,
                                                                             standing_q: np.ndarray) -> None:
    """Both nodes at a joint's upper limit, leaving it at +v and coming back at -v: the cubic between them
    peaks v h / 4 above the limit (its node values alone say nothing is wrong)."""
    joint, h, speed = 3, 0.1, 0.4  # leg_left_4 (knee): its range's upper end
    q = np.array([standing_q, standing_q])
    q[:, 7 + joint] = robot.q_upper[7 + joint]
    v = np.zeros((2, robot.model.nv))
    v[0, 6 + joint], v[1, 6 + joint] = speed, -speed
    a = np.zeros((2, robot.model.nv))
    a[:, 6 + joint] = -2 * speed / h  # the constant deceleration that turns +v into -v over h
    tr = synthetic(robot, np.array([0.0, h]), q, v, a, np.zeros((2, 4, 3)), np.zeros((2, 4), bool),
                   np.full((2, 4), -1), "first_order_hold")
    ct = continuous_check(robot, make_environment("flat"), tr)
    assert ct["ct_max_configuration_defect"] < 1e-9, ct  # the motion lands on the second node
    assert ct["ct_max_joint_position_excess"] == pytest.approx(speed * h / 4, rel=1e-6)


def test_held_accelerations_with_semi_implicit_euler_nodes_miss_the_next_node(robot: RobotModel,
                                                                             standing_q: np.ndarray) -> None:
    """Nodes built by the first transcription's rule (q+ = q (+) v+ dt) sit a dt^2 / 2 off the motion the held
    acceleration produces: the defect the issue measured on its plans."""
    h, base_a = 0.176, np.array([4.0, 0.0, -3.0])
    a = np.zeros(robot.model.nv)
    a[:3] = base_a
    v1 = a * h
    tr = synthetic(robot, np.array([0.0, h]), np.array([standing_q, pin.integrate(robot.model, standing_q, v1 * h)]),
                   np.array([np.zeros_like(a), v1]), a[None], np.zeros((1, 4, 3)), np.zeros((2, 4), bool),
                   np.full((2, 4), -1), "zero_order_hold")
    ct = continuous_check(robot, make_environment("flat"), tr)
    assert ct["ct_max_node_defect"] == pytest.approx(np.linalg.norm(base_a) * h ** 2 / 2, rel=1e-6)
    assert physics_check(robot, make_environment("flat"), tr).max_integration_residual < 1e-12


def test_a_foot_landing_while_the_base_glides_slips_and_impacts(robot: RobotModel, standing_q: np.ndarray) -> None:
    """Base at a constant 0.5 m/s, joints fixed: every point moves at 0.5 m/s; the left foot is declared in
    contact from node 3 (t = 0.3 s) to the end (t = 0.5 s)."""
    speed, n = 0.5, 6
    times = np.linspace(0.0, 0.5, n)
    v = np.zeros((n, robot.model.nv))
    v[:, 0] = speed
    q = np.array([pin.integrate(robot.model, standing_q, v[0] * t) for t in times])
    contact = np.zeros((n, 4), bool)
    contact[3:, 0] = True
    surface = np.where(contact, 0, -1)
    tr = synthetic(robot, times, q, v, np.zeros((n - 1, robot.model.nv)), np.zeros((n - 1, 4, 3)), contact, surface,
                   "zero_order_hold")
    ct = continuous_check(robot, make_environment("flat"), tr)
    assert ct["ct_max_stance_slip"] == pytest.approx(speed * 0.2, rel=1e-9)
    assert ct["ct_max_touchdown_speed"] == pytest.approx(speed, rel=1e-9)
    assert ct["ct_max_node_defect"] < 1e-12 and ct["ct_max_penetration"] < 1e-9


def test_a_contact_point_inside_a_solid_box_is_reported(robot: RobotModel, standing_q: np.ndarray) -> None:
    """A 20 cm slab whose top is 3 cm above the left sole, 5 cm either side of it: depth 3 cm (the top is the
    nearest face), unless the left foot stands on that box."""
    sole = robot.frame_placements(standing_q)[0].translation
    box = make_surface("box", sole + [0, 0, 0.03], UP, X, 0.05, 0.05, 0.8, thickness=0.2)
    env = Environment("", (box,))
    ct = continuous_check(robot, env, still(robot, standing_q, 3, "first_order_hold"))
    assert ct["ct_max_penetration"] == pytest.approx(0.03, abs=1e-9)
    on_box = np.zeros((3, 4), bool)
    on_box[:, 0] = True
    standing_on_it = still(robot, standing_q, 3, "first_order_hold", contact=on_box, surface=np.where(on_box, 0, -1))
    assert continuous_check(robot, env, standing_on_it)["ct_max_penetration"] < 1e-12


def test_penetration_sites_name_interval_body_surface_and_depth(robot: RobotModel, standing_q: np.ndarray) -> None:
    """The box above: the left sole's contact point (body 0) is 3 cm in on both intervals, a site of each (no
    other body is a centimetre in); the check's values are continuous_check's; no site is 10 cm deep."""
    sole = robot.frame_placements(standing_q)[0].translation
    box = make_surface("box", sole + [0, 0, 0.03], UP, X, 0.05, 0.05, 0.8, thickness=0.2)
    env = Environment("", (box,))
    tr = still(robot, standing_q, 3, "first_order_hold")
    between = continuous_check_and_sites(robot, env, tr, 0.01, np.inf)
    values, sites = between.values, between.penetration_sites
    assert values == continuous_check(robot, env, tr)
    assert [(s.interval, s.body, s.surface) for s in sites] == [(0, 0, 0), (1, 0, 0)]
    assert [s.depth for s in sites] == pytest.approx([values["ct_max_penetration"]] * 2, abs=1e-12)
    assert values["ct_max_penetration"] == pytest.approx(0.03, abs=1e-9)
    assert continuous_check_and_sites(robot, env, tr, 0.1, np.inf).penetration_sites == []


def test_residual_sites_name_the_intervals_whose_force_residual_peaks_above_a_level(
        robot: RobotModel, standing_q: np.ndarray) -> None:
    """Standing on four points with balancing forces, except 80 % of them at node 3: the residual ramps to
    0.2 m g at node 3 on intervals 2 and 3 (first-order hold) and is zero on intervals 0 and 1."""
    env = Environment("", (*make_environment("flat").surfaces, *hand_pads(robot, standing_q)))
    contact, surface = np.ones((5, 4), bool), np.tile([0, 0, 1, 2], (5, 1))
    tr = still(robot, standing_q, 5, "first_order_hold", balancing_forces(robot, standing_q), contact, surface)
    tr.forces[3] *= 0.8
    between = continuous_check_and_sites(robot, env, tr, np.inf, 0.1)
    assert [s.interval for s in between.residual_sites] == [2, 3]
    assert [s.peak for s in between.residual_sites] == pytest.approx([0.2, 0.2], rel=1e-6)
    assert between.values["ct_base_force_residual_max"] == pytest.approx(0.2, rel=1e-6)
    assert between.penetration_sites == []
    assert continuous_check_and_sites(robot, env, tr, np.inf, 0.25).residual_sites == []


def test_a_sphere_near_a_thin_surface(robot: RobotModel, standing_q: np.ndarray) -> None:
    """A hands-only thin patch 5 cm below the left knee sphere's centre (radius 7 cm): 2 cm deep; moved so
    its patch no longer covers the centre: nothing."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, standing_q)
    knee = next(s for s in robot.collision_spheres if s.name == "left_knee")
    centre = data.oMf[model.getFrameId(knee.frame)].act(np.asarray(knee.offset))
    tr = still(robot, standing_q, 2, "zero_order_hold")
    for shift, expected in ((0.0, 0.02), (0.1, 0.0)):
        pad = make_surface("pad", centre + [shift, 0, -0.05], UP, X, 0.04, 0.04, 0.8, ("left_hand",))
        depth = continuous_check(robot, Environment("", (pad,)), tr)["ct_max_penetration"]
        assert depth == pytest.approx(expected, abs=1e-9), shift


# --- the plan of the first transcription ------------------------------------------------------------

def test_the_old_four_node_handrails_plan_fails_between_its_nodes(robot: RobotModel) -> None:
    tr, env = load_trajectory_files(DATA / "handrails_4node_plan.npz")
    assert tr.control_interpolation == "zero_order_hold" and len(tr.times) == 47
    start = time.perf_counter()
    check = physics_check(robot, env, tr)
    elapsed = time.perf_counter() - start
    # At its nodes the plan holds (the old transcription's own rule) ...
    assert check.max_base_wrench_residual < 1e-2 and check.max_integration_residual < 1e-5, check
    # ... between them it does not.
    assert check.ct_max_stance_slip > 0.01, check
    assert check.ct_base_force_residual_max > 0.1, check
    assert check.ct_max_node_defect > 0.01, check
    assert check.ct_max_penetration > 0.01, check
    assert elapsed < 5.0  # a 6.75 s plan at 1 ms: about 0.4 s on one free core
