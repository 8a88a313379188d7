"""Kinematic initial guess for the TO: put each phase's contacts where they are meant to be.

A guess with every limb in the reference posture is far from feasible when the contacts are on
walls or rails (measured on the chimney: Ipopt started at a primal infeasibility of 22 and spent most
of its time in inertia corrections). Here each phase start gets a configuration from damped
least-squares inverse kinematics (contact points on their targets, base near its straight-line
reference, reference orientation and posture as weak tasks); nodes in between are interpolated on
the configuration manifold, and velocities/accelerations follow by finite differences consistent with
the semi-implicit Euler scheme of the transcription.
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
IK_ITERATIONS = 30


def solve_ik(robot: RobotModel, q_init: np.ndarray, base_target: np.ndarray, base_rotation: np.ndarray,
             targets: dict[int, np.ndarray]) -> np.ndarray:
    """Configuration with end-effector ``i`` near ``targets[i]`` and the base near its targets."""
    model, data = robot.model, robot.model.createData()
    frame_ids = [model.getFrameId(f) for f in robot.contact_frames]
    nv, q = model.nv, q_init.copy()
    posture = robot.reference_q[7:]
    for _ in range(IK_ITERATIONS):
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


def kinematic_guess(robot: RobotModel, q0: np.ndarray, times: np.ndarray, phase_start_nodes: list[int],
                    base_line: np.ndarray, targets: np.ndarray, q_final: np.ndarray | None) -> np.ndarray:
    """Configurations (K+1, nq) on the nodes.

    ``base_line`` (K+1, 3) is the base position reference per node, ``targets`` (n_phases, E, 3) the
    contact point per phase and end-effector (NaN where free), ``q_final`` an imposed final
    configuration (full-posture goals) or None.
    """
    rotation = pin.Quaternion(q0[3:7]).toRotationMatrix()
    keys: list[tuple[int, np.ndarray]] = [(0, q0)]
    q = q0
    for j, node in enumerate(phase_start_nodes):
        if node == 0:
            continue
        wanted = {i: t for i, t in enumerate(targets[j]) if np.all(np.isfinite(t))}
        q = solve_ik(robot, q, base_line[node], rotation, wanted)
        keys.append((node, q))
    last = len(times) - 1
    keys.append((last, q_final if q_final is not None else q))
    configurations = np.zeros((len(times), robot.model.nq))
    for (k_a, q_a), (k_b, q_b) in zip(keys[:-1], keys[1:]):
        for k in range(k_a, k_b + 1):
            alpha = (times[k] - times[k_a]) / max(times[k_b] - times[k_a], 1e-12)
            configurations[k] = pin.interpolate(robot.model, q_a, q_b, alpha)
    return configurations


def finite_difference_motion(robot: RobotModel, configurations: np.ndarray,
                             times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (K+1, nv) with q_{k+1} = q_k (+) v_{k+1} dt_k, zero at both ends, and accelerations (K, nv)."""
    dt = np.diff(times)
    v = np.zeros((len(times), robot.model.nv))
    for k in range(1, len(times) - 1):
        v[k] = pin.difference(robot.model, configurations[k - 1], configurations[k]) / dt[k - 1]
    a = np.diff(v, axis=0) / dt[:, None]
    return v, a
