"""Kinematic initial guess for the TO: put each phase's contacts where they are meant to be.

A guess with every limb in the reference posture is far from feasible when the contacts are on
walls or rails (measured on the chimney: Ipopt started at a primal infeasibility of 22 and spent most
of its time in inertia corrections). Here every node gets a configuration from damped
least-squares inverse kinematics started at the previous node's (contact points on their targets,
base near its straight-line reference, reference orientation and posture as weak tasks), and
velocities/accelerations follow by a clamped cubic spline consistent with the first-order-hold
integration rule of the transcription.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .robot import RobotModel

CONTACT_WEIGHT = 1.0
BASE_POSITION_WEIGHT = 0.3
BASE_ROTATION_WEIGHT = 0.5
POSTURE_WEIGHT = 0.05
DAMPING = 1e-3
IK_ITERATIONS_PER_NODE = 10  # warm-started from the previous node


def solve_ik(robot: RobotModel, q_init: np.ndarray, base_target: np.ndarray, base_rotation: np.ndarray,
             targets: dict[int, np.ndarray], posture: np.ndarray, iterations: int = IK_ITERATIONS_PER_NODE
             ) -> np.ndarray:
    """Configuration with end-effector ``i`` near ``targets[i]``, the base near its targets and the joints
    near ``posture``."""
    model, data = robot.model, robot.model.createData()
    frame_ids = [model.getFrameId(f) for f in robot.contact_frames]
    nv, q = model.nv, q_init.copy()
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        rotation = pin.Quaternion(q[3:7]).toRotationMatrix()
        rows, errors = [], []
        for i, target in targets.items():
            jac = pin.getFrameJacobian(model, data, frame_ids[i], pin.LOCAL_WORLD_ALIGNED)[:3]
            rows.append(CONTACT_WEIGHT * jac)
            errors.append(CONTACT_WEIGHT * (target - data.oMf[frame_ids[i]].translation))
        base_jac = np.zeros((6, nv))
        base_jac[0:3, 0:3] = rotation  # world velocity of the base origin from its body twist
        base_jac[3:6, 3:6] = rotation
        rows += [BASE_POSITION_WEIGHT * base_jac[0:3], BASE_ROTATION_WEIGHT * base_jac[3:6]]
        errors += [BASE_POSITION_WEIGHT * (base_target - q[0:3]),
                   BASE_ROTATION_WEIGHT * pin.log3(base_rotation @ rotation.T)]
        posture_jac = np.zeros((nv - 6, nv))
        posture_jac[:, 6:] = np.eye(nv - 6)
        rows.append(POSTURE_WEIGHT * posture_jac)
        errors.append(POSTURE_WEIGHT * (posture - q[7:]))
        jac, err = np.vstack(rows), np.concatenate(errors)
        step = np.linalg.solve(jac.T @ jac + DAMPING * np.eye(nv), jac.T @ err)
        q = pin.integrate(model, q, step)
        q[7:] = np.clip(q[7:], robot.q_lower[7:], robot.q_upper[7:])
    return q


def kinematic_guess(robot: RobotModel, q0: np.ndarray, base_line: np.ndarray, node_targets: np.ndarray,
                    q_final: np.ndarray | None) -> np.ndarray:
    """Configurations (K+1, nq) on the nodes, each from IK started at the previous node's.

    ``base_line`` (K+1, 3) is the base position reference per node, ``node_targets`` (K+1, E, 3) the
    point each end-effector should be at (NaN: no target), ``q_final`` an imposed final configuration
    (full-posture goals) or None. The joints keep near ``q0``'s (the reference posture, or the posture a
    segment of a longer plan starts in: pulled to the reference instead, a 0.4 s hold between the chimney
    walls from a segment's end still had 258 violated rows after 56 iterations; from this guess it was
    feasible after 16).
    """
    rotation = pin.Quaternion(q0[3:7]).toRotationMatrix()
    configurations = np.zeros((len(base_line), robot.model.nq))
    configurations[0] = q = q0
    for k in range(1, len(base_line)):
        wanted = {i: t for i, t in enumerate(node_targets[k]) if np.all(np.isfinite(t))}
        configurations[k] = q = solve_ik(robot, q, base_line[k], rotation, wanted, q0[7:])
    if q_final is not None:
        configurations[-1] = q_final
    return configurations


def spline_motion(robot: RobotModel, configurations: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations (K+1, nv) on the nodes that reproduce the configurations exactly under
    the transcription's first-order-hold rule (a clamped cubic spline: zero velocity at both ends):

        h_k v_k + h_k^2 (a_k / 3 + a_{k+1} / 6) = q_{k+1} (-) q_k,    v_{k+1} - v_k = h_k (a_k + a_{k+1}) / 2.

    An initial guess that satisfies the integration rows leaves Ipopt only the dynamics to fix."""
    h = np.diff(times)
    n_int = len(h)
    increments = np.array([pin.difference(robot.model, configurations[k], configurations[k + 1])
                           for k in range(n_int)])
    # unknowns: v_1 .. v_{K-1}, then a_0 .. a_K
    n_v = n_int - 1
    system = np.zeros((2 * n_int, n_v + n_int + 1))
    rhs = np.zeros((2 * n_int, increments.shape[1]))

    def v_col(k: int) -> int | None:
        return k - 1 if 0 < k < n_int else None

    for k in range(n_int):
        row = 2 * k
        if v_col(k) is not None:
            system[row, v_col(k)] = h[k]
        system[row, n_v + k] = h[k] ** 2 / 3
        system[row, n_v + k + 1] = h[k] ** 2 / 6
        rhs[row] = increments[k]
        row += 1
        if v_col(k + 1) is not None:
            system[row, v_col(k + 1)] = 1.0
        if v_col(k) is not None:
            system[row, v_col(k)] = -1.0
        system[row, n_v + k] = system[row, n_v + k + 1] = -h[k] / 2
    solution = np.linalg.solve(system, rhs)
    v = np.zeros((n_int + 1, increments.shape[1]))
    v[1:n_int] = solution[:n_v]
    return v, solution[n_v:]
