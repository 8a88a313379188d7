"""Independent physics check of a TO trajectory with Pinocchio's own algorithms (no CasADi).

The TO evaluates its dynamics with the CasADi RNEA of ``dynamics.py``; re-checking with ``pin.rnea``,
``pin.integrate`` and Pinocchio's kinematics catches transcription errors (frames, signs, units) that a
self-consistent NLP would not reveal.

Conventions match the transcription (``Trajectory.control_interpolation``):

- ``"zero_order_hold"`` (first transcription): the dynamics are evaluated on interval ``k`` at
  ``(q_k, v_k, a_k)`` with the interval's forces, and semi-implicit Euler integrates
  ``q_{k+1} = q_k (+) v_{k+1} dt_k``;
- ``"first_order_hold"``: the dynamics hold at every node ``k`` with ``(a_k, f_k)``, and the nodes follow
  the rule that is exact for linear accelerations, ``v_{k+1} = v_k + h (a_k + a_{k+1}) / 2``,
  ``q_{k+1} = q_k (+) (h v_k + h^2 (a_k / 3 + a_{k+1} / 6))`` (closed forms in ``continuous.py``).

Every check also runs ``continuous.continuous_check``: the motion between the nodes.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .continuous import (DEFAULT_STEP_S, FIRST_ORDER_HOLD, ZERO_ORDER_HOLD, continuous_check, displacement,
                         external_forces, velocity_increment)
from .environment import Environment
from .result import PhysicsCheck, Trajectory
from .robot import RobotModel
from .transcription import friction_pyramid


def _pyramid_violation(surface_normal: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, mu: float,
                       force: np.ndarray) -> float:
    """How far a force is outside the TO's pyramid (negative: its margin), from the transcription's rows."""
    rows = friction_pyramid(force, surface_normal, axis_u, axis_v, mu)
    return float(max(-rows[0], *rows[1:]))


def integration_residual(model: pin.Model, trajectory: Trajectory, k: int) -> float:
    """How far node ``k + 1`` is from the transcription's integration rule applied to node ``k``.

    Zero-order hold: norm of ``q_{k+1} (-) integrate(q_k, v_{k+1} dt_k)``. First-order hold: the larger of
    the configuration gap and ``h |v_{k+1} - v_pred|`` (the drift a velocity gap makes over the interval).
    """
    q, v, h = trajectory.q, trajectory.v, float(trajectory.times[k + 1] - trajectory.times[k])
    if trajectory.control_interpolation == ZERO_ORDER_HOLD:
        predicted = pin.integrate(model, q[k], v[k + 1] * h)
        return float(np.linalg.norm(pin.difference(model, predicted, q[k + 1])))
    if trajectory.control_interpolation != FIRST_ORDER_HOLD:
        raise ValueError(f"unknown control_interpolation {trajectory.control_interpolation!r}")
    a0, a1 = trajectory.a[k], trajectory.a[k + 1]
    predicted_q = pin.integrate(model, q[k], displacement(v[k], a0, a1, h, h))
    predicted_v = v[k] + velocity_increment(a0, a1, h, h)
    return float(max(np.linalg.norm(pin.difference(model, predicted_q, q[k + 1])),
                     h * np.linalg.norm(v[k + 1] - predicted_v)))


def physics_check(robot: RobotModel, environment: Environment, trajectory: Trajectory,
                  step_s: float = DEFAULT_STEP_S) -> PhysicsCheck:
    """Re-check dynamics, limits, contacts and integration of ``trajectory`` with Pinocchio.

    - base wrench residual: max |tau[:6]| of ``pin.rnea(q_k, v_k, a_k, fext_k)`` (N and Nm mixed);
    - effort ratio: max |tau_j| / effort limit over joints with a finite limit;
    - friction: the 4-sided pyramid the TO uses (|f.u| <= mu f_n, |f.v| <= mu f_n, f_n >= 0 along the
      surface's axes), reported as max(|f.u| - mu f_n, |f.v| - mu f_n, -f_n) in N over in-contact
      intervals (negative = margin);
    - contact drift: max distance of a contact point from where it was when its contact with the same
      surface began;
    - penetration: max depth of a contact point in a solid, or below a thin surface it may touch whose
      patch covers it, at the nodes;
    - integration: max ``integration_residual`` over the intervals;
    - ``ct_*``: ``continuous_check`` at ``step_s``.

    Dynamics, efforts and friction are checked where the controls live: on each interval's start node
    (zero-order hold) or on every node (first-order hold).
    """
    model = robot.model
    data = model.createData()
    frame_ids = [model.getFrameId(f) for f in trajectory.frames_of_forces(robot.contact_frames)]
    owner = trajectory.owner()
    names = [robot.ee_names[i] for i in owner]  # of each contact point
    contact, surface = trajectory.point_contact()
    n_nodes = len(trajectory.times)
    limited = np.isfinite(robot.effort_limit[6:])
    effort_limit = robot.effort_limit[6:][limited]

    # Contact-point world positions at every node.
    points = np.zeros((n_nodes, len(frame_ids), 3))
    for k in range(n_nodes):
        pin.framesForwardKinematics(model, data, trajectory.q[k])
        points[k] = [data.oMf[fid].translation for fid in frame_ids]

    wrench_residual = effort_ratio = 0.0
    friction = -np.inf
    for k in range(len(trajectory.a)):  # one control row per interval (held) or per node (first-order hold)
        q, v, a = trajectory.q[k], trajectory.v[k], trajectory.a[k]
        pin.forwardKinematics(model, data, q)
        fext = external_forces(model, data, frame_ids, trajectory.forces[k])
        tau = pin.rnea(model, data, q, v, a, fext)
        wrench_residual = max(wrench_residual, float(np.max(np.abs(tau[:6]))))
        if effort_limit.size:
            effort_ratio = max(effort_ratio, float(np.max(np.abs(tau[6:][limited]) / effort_limit)))
        for i in range(len(names)):
            if contact[k, i]:
                srf = environment.surfaces[surface[k, i]]
                friction = max(friction, _pyramid_violation(srf.normal, srf.axis_u, srf.axis_v, srf.friction,
                                                            trajectory.forces[k, i]))
    integration = max((integration_residual(model, trajectory, k) for k in range(n_nodes - 1)), default=0.0)

    drift = 0.0
    for i in range(len(names)):
        start = None  # position where the current stance on one surface began
        for k in range(n_nodes):
            if not contact[k, i]:
                start = None
                continue
            if start is None or surface[k, i] != surface[k - 1, i]:
                start = points[k, i]
            drift = max(drift, float(np.linalg.norm(points[k, i] - start)))

    penetration = 0.0
    for s, srf in enumerate(environment.surfaces):
        # solids against every contact point, thin surfaces against the points allowed on them; a point
        # is not checked against the surface it is in contact with (its stance is the drift above)
        checked = np.array([srf.is_solid or srf.allows(n) for n in names])[None] & ~(
            contact & (surface == s))
        depth = np.where(checked, -srf.signed_distance(points), 0.0)
        penetration = max(penetration, float(depth.max(initial=0.0)))

    return PhysicsCheck(max_base_wrench_residual=wrench_residual, worst_effort_ratio=effort_ratio,
                        worst_friction_violation=float(friction) if np.isfinite(friction) else 0.0,
                        max_contact_drift=drift, max_penetration=penetration,
                        max_integration_residual=integration,
                        **continuous_check(robot, environment, trajectory, step_s))
