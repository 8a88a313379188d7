"""Independent physics check of a TO trajectory with Pinocchio's own algorithms (no CasADi).

The TO evaluates its dynamics with the CasADi RNEA of ``dynamics.py``; re-checking with ``pin.rnea``,
``pin.integrate`` and Pinocchio's kinematics catches transcription errors (frames, signs, units) that a
self-consistent NLP would not reveal.

Conventions match the transcription: on interval ``k`` the dynamics are evaluated at
``(q_k, v_k, a_k)`` with the interval's contact forces, and semi-implicit Euler integrates
``q_{k+1} = q_k (+) v_{k+1} dt_k``.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .environment import Environment
from .result import PhysicsCheck, Trajectory
from .robot import RobotModel


def _external_forces(model: pin.Model, data: pin.Data, frame_ids: list[int],
                     forces: np.ndarray) -> list[pin.Force]:
    """World point forces at the contact frames' origins as spatial forces in their joints' local frames.

    ``data`` must hold the forward kinematics of the current configuration.
    """
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for fid, f_world in zip(frame_ids, forces):
        if not np.any(f_world):
            continue
        frame = model.frames[fid]
        joint = frame.parentJoint
        linear = data.oMi[joint].rotation.T @ f_world
        # Moment about the joint origin of a force applied at the frame origin.
        angular = np.cross(frame.placement.translation, linear)
        fext[joint] += pin.Force(linear, angular)
    return fext


def _pyramid_violation(surface_normal: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, mu: float,
                       force: np.ndarray) -> float:
    fn, fu, fv = force @ surface_normal, force @ axis_u, force @ axis_v
    return float(max(abs(fu) - mu * fn, abs(fv) - mu * fn, -fn))


def physics_check(robot: RobotModel, environment: Environment, trajectory: Trajectory) -> PhysicsCheck:
    """Re-check dynamics, limits, contacts and integration of ``trajectory`` with Pinocchio.

    - base wrench residual: max |tau[:6]| of ``pin.rnea(q_k, v_k, a_k, fext_k)`` (N and Nm mixed);
    - effort ratio: max |tau_j| / effort limit over joints with a finite limit;
    - friction: the 4-sided pyramid the TO uses (|f.u| <= mu f_n, |f.v| <= mu f_n, f_n >= 0 along the
      surface's axes), reported as max(|f.u| - mu f_n, |f.v| - mu f_n, -f_n) in N over in-contact
      intervals (negative = margin);
    - contact drift: max distance of a contact point from where it was when its contact with the same
      surface began;
    - penetration: max depth below a surface the end-effector may touch and whose patch covers the point;
    - integration: max norm of ``q_{k+1} (-) integrate(q_k, v_{k+1} dt_k)``.
    """
    model = robot.model
    data = model.createData()
    frame_ids = [model.getFrameId(f) for f in robot.contact_frames]
    names = robot.ee_names
    n_nodes = len(trajectory.times)
    dt = np.diff(trajectory.times)
    limited = np.isfinite(robot.effort_limit[6:])
    effort_limit = robot.effort_limit[6:][limited]

    # Contact-point world positions at every node.
    points = np.zeros((n_nodes, len(frame_ids), 3))
    for k in range(n_nodes):
        pin.framesForwardKinematics(model, data, trajectory.q[k])
        points[k] = [data.oMf[fid].translation for fid in frame_ids]

    wrench_residual = effort_ratio = 0.0
    friction = -np.inf
    integration = 0.0
    for k in range(n_nodes - 1):
        q, v, a = trajectory.q[k], trajectory.v[k], trajectory.a[k]
        pin.forwardKinematics(model, data, q)
        fext = _external_forces(model, data, frame_ids, trajectory.forces[k])
        tau = pin.rnea(model, data, q, v, a, fext)
        wrench_residual = max(wrench_residual, float(np.max(np.abs(tau[:6]))))
        if effort_limit.size:
            effort_ratio = max(effort_ratio, float(np.max(np.abs(tau[6:][limited]) / effort_limit)))
        for i in range(len(names)):
            if trajectory.contact[k, i]:
                srf = environment.surfaces[trajectory.surface[k, i]]
                friction = max(friction, _pyramid_violation(srf.normal, srf.axis_u, srf.axis_v, srf.friction,
                                                            trajectory.forces[k, i]))
        predicted = pin.integrate(model, q, trajectory.v[k + 1] * dt[k])
        integration = max(integration, float(np.linalg.norm(pin.difference(model, predicted,
                                                                           trajectory.q[k + 1]))))

    drift = 0.0
    for i in range(len(names)):
        start = None  # position where the current stance on one surface began
        for k in range(n_nodes):
            if not trajectory.contact[k, i]:
                start = None
                continue
            if start is None or trajectory.surface[k, i] != trajectory.surface[k - 1, i]:
                start = points[k, i]
            drift = max(drift, float(np.linalg.norm(points[k, i] - start)))

    penetration = 0.0
    for i, name in enumerate(names):
        for s in environment.allowed_for(name):
            srf = environment.surfaces[s]
            for k in range(n_nodes):
                if srf.covers(points[k, i], 0.0):
                    penetration = max(penetration, -float(srf.local_coordinates(points[k, i])[2]))

    return PhysicsCheck(max_base_wrench_residual=wrench_residual, worst_effort_ratio=effort_ratio,
                        worst_friction_violation=float(friction) if np.isfinite(friction) else 0.0,
                        max_contact_drift=drift, max_penetration=penetration,
                        max_integration_residual=integration)
