"""Whole-body rigid-body dynamics and kinematics in CasADi SX, built from a `pinocchio.Model`.

The PyPI `pin` wheel has no `pinocchio.casadi`, so the recursive Newton-Euler algorithm (RNEA)
and the kinematics the transcription needs are written here over the model's data.

Conventions follow Pinocchio: spatial vectors are [linear; angular] and expressed in each joint's
local frame; the free-flyer's velocity / acceleration are the base body twist and its derivative.
The base pose enters as (R, p) of the free-flyer joint in the world (what Pinocchio builds from
q[0:7]). Everything is kept as 3-vectors and rotations instead of 6x6 matrices, single-axis joints
use their closed-form rotation, and numeric model constants are folded in as DM so that CasADi's
on-the-fly simplification drops the many zeros and ones (identity placements, unit axes).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Set, Tuple

import casadi as ca
import numpy as np
import pinocchio as pin

from tocsd_ros.core.lie import quat_to_rotation

Vec = ca.SX
Motion = Tuple[ca.SX, ca.SX]  # (linear, angular) or (force, moment about the frame origin)
Trig = List[Optional[Tuple[ca.SX, ca.SX]]]  # (cos q, sin q) per joint id, None if not revolute

_AXIS_JOINTS = {
    'JointModelRX': ('revolute', 0), 'JointModelRY': ('revolute', 1),
    'JointModelRZ': ('revolute', 2), 'JointModelPX': ('prismatic', 0),
    'JointModelPY': ('prismatic', 1), 'JointModelPZ': ('prismatic', 2),
}
_UNALIGNED_JOINTS = {
    'JointModelRevoluteUnaligned': 'revolute', 'JointModelPrismaticUnaligned': 'prismatic',
}


@dataclass(frozen=True)
class _Joint:
    """One 1-DoF joint: its placement in the parent joint's frame and its axis."""
    parent: int
    kind: str                   # 'revolute' or 'prismatic'
    axis: ca.DM                 # unit axis in the joint frame
    axis_index: Optional[int]   # 0/1/2 for x/y/z-aligned joints, None for unaligned ones
    iq: int                     # index in qj
    iv: int                     # index in v
    rot: ca.DM                  # placement rotation (parent joint frame <- this joint frame)
    trans: ca.DM                # placement translation


def _rotate_about(joint: _Joint, c: ca.SX, s: ca.SX, x: Vec) -> Vec:
    """R_J(q) x for the rotation by angle q (cos c, sin s) about the joint axis.

    Pass -s to apply the transpose."""
    k = joint.axis_index
    if k is None:
        ax = ca.cross(joint.axis, x)
        return x + s * ax + (1 - c) * ca.cross(joint.axis, ax)
    i, j = (k + 1) % 3, (k + 2) % 3
    out = [x[0], x[1], x[2]]
    out[i] = c * x[i] - s * x[j]
    out[j] = s * x[i] + c * x[j]
    return ca.vertcat(*out)


def _rotation_of(joint: _Joint, c: ca.SX, s: ca.SX) -> ca.SX:
    """R_J(q) as a 3x3 matrix (only needed for world orientations)."""
    cols = [_rotate_about(joint, c, s, ca.DM.eye(3)[:, n]) for n in range(3)]
    return ca.horzcat(*cols)


def _parse_joints(model: pin.Model) -> List[Optional[_Joint]]:
    """Per-joint constants; entries 0 (universe) and 1 (free-flyer) are None."""
    if model.njoints < 2 or model.joints[1].shortname() != 'JointModelFreeFlyer':
        raise NotImplementedError('the model must have a JointModelFreeFlyer root (joint 1)')
    joints: List[Optional[_Joint]] = [None, None]
    for jid in range(2, model.njoints):
        jm = model.joints[jid]
        name = jm.shortname()
        if name in _AXIS_JOINTS:
            kind, k = _AXIS_JOINTS[name]
            axis = np.eye(3)[:, k]
        elif name in _UNALIGNED_JOINTS:
            kind, k = _UNALIGNED_JOINTS[name], None
            axis = np.asarray(jm.extract().axis, dtype=float)
            axis = axis / np.linalg.norm(axis)
        else:
            raise NotImplementedError(
                f"joint '{model.names[jid]}' has type {name}; supported: JointModelFreeFlyer "
                f"(root), {', '.join(sorted(_AXIS_JOINTS) + sorted(_UNALIGNED_JOINTS))}")
        if model.parents[jid] == 0:
            raise NotImplementedError(f"joint '{model.names[jid]}' is attached to the universe")
        placement = model.jointPlacements[jid]
        joints.append(_Joint(
            parent=model.parents[jid], kind=kind, axis=ca.DM(axis), axis_index=k,
            iq=jm.idx_q - 7, iv=jm.idx_v, rot=ca.DM(placement.rotation),
            trans=ca.DM(placement.translation)))
    return joints


class WholeBodyDynamics:
    """CasADi functions for the inverse dynamics and kinematics of a free-flyer model.

    Inputs: base rotation R (3x3) and position p (3) of the free-flyer in the world, joint
    positions qj (nv - 6), velocities v and accelerations a (nv, Pinocchio convention) and
    world-frame point forces F (3 x n_contacts) applied at the contact frames' origins.
    """

    def __init__(self, model: pin.Model, contact_frames: Sequence[str]) -> None:
        self.model = model
        self.nq = model.nq
        self.nv = model.nv
        self.n_joints = model.nv - 6
        self._joints = _parse_joints(model)  # all supported joints below the root have nq = nv = 1
        base = model.jointPlacements[1]
        self._base_rot = ca.DM(base.rotation)
        self._base_trans = ca.DM(base.translation)
        # (mass, com, rotational inertia about the com) of each joint's body, in its frame
        self._inertias = [(float(inertia.mass), ca.DM(inertia.lever), ca.DM(inertia.inertia))
                          for inertia in model.inertias]
        self._armature = ca.DM(np.asarray(model.armature, dtype=float))
        self._gravity = (ca.DM(model.gravity.linear), ca.DM(model.gravity.angular))
        self.contact_frames = list(contact_frames)
        self.n_contacts = len(self.contact_frames)
        self._contact_joint: List[int] = []
        self._contact_placement: List[pin.SE3] = []
        for name in self.contact_frames:
            if not model.existFrame(name):
                raise ValueError(f"unknown frame '{name}'")
            frame = model.frames[model.getFrameId(name)]
            if frame.parentJoint == 0:
                raise ValueError(f"frame '{name}' is attached to the universe")
            self._contact_joint.append(frame.parentJoint)
            self._contact_placement.append(frame.placement)
        self._functions: Dict[str, ca.Function] = {}

    # ----------------------------------------------------------------- symbolic building blocks
    def _symbols(self) -> Tuple[ca.SX, ca.SX, ca.SX]:
        return ca.SX.sym('R', 3, 3), ca.SX.sym('p', 3), ca.SX.sym('qj', self.n_joints)

    def _trig(self, qj: ca.SX) -> Trig:
        """cos/sin of every revolute joint angle, built once per function (SX has no CSE)."""
        return [None if j is None or j.kind != 'revolute' else (ca.cos(qj[j.iq]), ca.sin(qj[j.iq]))
                for j in self._joints]

    def _base_pose(self, R: ca.SX, p: ca.SX) -> Tuple[ca.SX, ca.SX]:
        """World pose of the free-flyer joint frame: placement * (R, p)."""
        return ca.mtimes(self._base_rot, R), ca.mtimes(self._base_rot, p) + self._base_trans

    def _to_child(self, jid: int, trig: Trig, qj: ca.SX, m: Motion) -> Motion:
        """Express a parent-frame motion in joint jid's frame (inverse of placement * X_J(q))."""
        joint = self._joints[jid]
        lin, ang = m
        lin = ca.mtimes(joint.rot.T, lin + ca.cross(ang, joint.trans))
        ang = ca.mtimes(joint.rot.T, ang)
        if joint.kind == 'revolute':
            c, s = trig[jid]
            return _rotate_about(joint, c, -s, lin), _rotate_about(joint, c, -s, ang)
        return lin + ca.cross(ang, joint.axis * qj[joint.iq]), ang

    def _to_parent_force(self, jid: int, trig: Trig, qj: ca.SX, f: Motion) -> Motion:
        """Express a joint-frame spatial force (force; moment about its origin) in the parent's."""
        joint = self._joints[jid]
        force, moment = f
        if joint.kind == 'revolute':
            c, s = trig[jid]
            force, moment = _rotate_about(joint, c, s, force), _rotate_about(joint, c, s, moment)
        else:
            moment = moment + ca.cross(joint.axis * qj[joint.iq], force)
        force = ca.mtimes(joint.rot, force)
        moment = ca.mtimes(joint.rot, moment) + ca.cross(joint.trans, force)
        return force, moment

    def _rotate_to_child(self, jid: int, trig: Trig, x: Vec) -> Vec:
        """Parent-frame 3-vector expressed in joint jid's frame."""
        joint = self._joints[jid]
        x = ca.mtimes(joint.rot.T, x)
        if joint.kind == 'revolute':
            c, s = trig[jid]
            x = _rotate_about(joint, c, -s, x)
        return x

    def _velocities(self, trig: Trig, qj: ca.SX, v: ca.SX,
                    needed: Sequence[int]) -> Dict[int, Motion]:
        """Local-frame joint twists for the joints in `needed` and their ancestors."""
        out: Dict[int, Motion] = {1: (v[0:3], v[3:6])}
        for jid in sorted(self._with_ancestors(needed)):
            if jid == 1:
                continue
            joint = self._joints[jid]
            lin, ang = self._to_child(jid, trig, qj, out[joint.parent])
            qd = v[joint.iv]
            if joint.kind == 'revolute':
                ang = ang + joint.axis * qd
            else:
                lin = lin + joint.axis * qd
            out[jid] = (lin, ang)
        return out

    def _with_ancestors(self, jids: Sequence[int]) -> Set[int]:
        """The given joints and all their ancestors, universe excluded."""
        out: Set[int] = set()
        for jid in jids:
            while jid > 0 and jid not in out:
                out.add(jid)
                jid = self.model.parents[jid]
        return out

    def _world_poses(self, R: ca.SX, p: ca.SX, trig: Trig, qj: ca.SX,
                     needed: Sequence[int]) -> Dict[int, Tuple[ca.SX, ca.SX]]:
        """World rotation and position of the joints in `needed` and their ancestors."""
        out = {1: self._base_pose(R, p)}
        for jid in sorted(self._with_ancestors(needed)):
            if jid == 1:
                continue
            joint = self._joints[jid]
            R_par, p_par = out[joint.parent]
            R_place = ca.mtimes(R_par, joint.rot)
            if joint.kind == 'revolute':
                c, s = trig[jid]
                out[jid] = (ca.mtimes(R_place, _rotation_of(joint, c, s)),
                            p_par + ca.mtimes(R_par, joint.trans))
            else:
                out[jid] = (R_place, p_par + ca.mtimes(R_par, joint.trans)
                            + ca.mtimes(R_place, joint.axis * qj[joint.iq]))
        return out

    # ------------------------------------------------------------------------- the functions
    def _cached(self, name: str, build: Callable[[], ca.Function]) -> ca.Function:
        if name not in self._functions:
            self._functions[name] = build()
        return self._functions[name]

    def rnea_function(self) -> ca.Function:
        """rnea: (R, p, qj, v, a, F) -> tau = M a + h - sum_i J_i^T F_i + armature * a (nv).

        Equals pin.rnea(model, data, q, v, a, fext) with fext the spatial forces of the world
        point forces F[:, i] at the contact frames' origins, expressed in their joints' frames."""
        return self._cached('rnea', self._build_rnea)

    def _build_rnea(self) -> ca.Function:
        R, p, qj = self._symbols()
        v = ca.SX.sym('v', self.nv)
        a = ca.SX.sym('a', self.nv)
        F = ca.SX.sym('F', 3, self.n_contacts)
        trig = self._trig(qj)
        R1, _ = self._base_pose(R, p)
        all_joints = range(1, self.model.njoints)

        vel = self._velocities(trig, qj, v, all_joints)
        # Gravity as a base acceleration: a_universe = -g, seen from the base frame (p cancels).
        g_lin, g_ang = self._gravity
        acc: Dict[int, Motion] = {1: (a[0:3] - ca.mtimes(R1.T, g_lin),
                                      a[3:6] - ca.mtimes(R1.T, g_ang))}
        for jid in all_joints:
            if jid == 1:
                continue
            joint = self._joints[jid]
            lin, ang = self._to_child(jid, trig, qj, acc[joint.parent])
            v_lin, v_ang = vel[jid]
            qd, qdd = v[joint.iv], a[joint.iv]
            if joint.kind == 'revolute':
                # + S qdd + v x (S qd), S = [0; axis]
                sq = joint.axis * qd
                lin = lin + ca.cross(v_lin, sq)
                ang = ang + joint.axis * qdd + ca.cross(v_ang, sq)
            else:
                lin = lin + joint.axis * qdd + ca.cross(v_ang, joint.axis * qd)
            acc[jid] = (lin, ang)

        forces: Dict[int, Motion] = {}
        for jid in all_joints:
            forces[jid] = self._body_force(jid, vel[jid], acc[jid])

        # Contact forces: rotate world F down the chain into the parent joint's frame.
        for i, jid in enumerate(self._contact_joint):
            path = []
            k = jid
            while k > 1:
                path.append(k)
                k = self.model.parents[k]
            f_loc = ca.mtimes(R1.T, F[:, i])
            for k in reversed(path):
                f_loc = self._rotate_to_child(k, trig, f_loc)
            placement = self._contact_placement[i]
            f_lin, f_ang = forces[jid]
            forces[jid] = (f_lin - f_loc,
                           f_ang - ca.cross(ca.DM(placement.translation), f_loc))

        tau: List[ca.SX] = [None] * self.nv
        for jid in reversed(all_joints):
            if jid == 1:
                continue
            joint = self._joints[jid]
            f_lin, f_ang = forces[jid]
            tau[joint.iv] = ca.dot(joint.axis, f_ang if joint.kind == 'revolute' else f_lin)
            p_lin, p_ang = forces[joint.parent]
            c_lin, c_ang = self._to_parent_force(jid, trig, qj, forces[jid])
            forces[joint.parent] = (p_lin + c_lin, p_ang + c_ang)
        tau[0:6] = ca.vertsplit(ca.vertcat(*forces[1]))
        tau_vec = ca.vertcat(*tau) + self._armature * a
        return ca.Function('rnea', [R, p, qj, v, a, F], [tau_vec],
                           ['R', 'p', 'qj', 'v', 'a', 'F'], ['tau'])

    def _body_force(self, jid: int, vel: Motion, acc: Motion) -> Motion:
        """I a + v x* (I v) for the body of joint jid, in its frame."""
        mass, com, rot_inertia = self._inertias[jid]

        def apply_inertia(m: Motion) -> Motion:
            lin = mass * (m[0] - ca.cross(com, m[1]))
            return lin, ca.mtimes(rot_inertia, m[1]) + ca.cross(com, lin)

        h_lin, h_ang = apply_inertia(vel)
        f_lin, f_ang = apply_inertia(acc)
        v_lin, v_ang = vel
        return (f_lin + ca.cross(v_ang, h_lin),
                f_ang + ca.cross(v_ang, h_ang) + ca.cross(v_lin, h_lin))

    def rnea_q_function(self) -> ca.Function:
        """rnea_q: (q, v, a, F) -> tau with q = [p; quat xyzw; qj] in Pinocchio convention."""
        return self._cached('rnea_q', self._build_rnea_q)

    def _build_rnea_q(self) -> ca.Function:
        q = ca.SX.sym('q', self.nq)
        v = ca.SX.sym('v', self.nv)
        a = ca.SX.sym('a', self.nv)
        F = ca.SX.sym('F', 3, self.n_contacts)
        tau = self.rnea_function()(quat_to_rotation(q[3:7]), q[0:3], q[7:], v, a, F)
        return ca.Function('rnea_q', [q, v, a, F], [tau], ['q', 'v', 'a', 'F'], ['tau'])

    def contact_poses_function(self) -> ca.Function:
        """contact_poses: (R, p, qj) -> (P 3 x n, [R_0, R_1, ...] 3 x 3n): positions and rotations in one pass."""
        return self._cached('contact_poses', self._build_contact_poses)

    def _build_contact_poses(self) -> ca.Function:
        R, p, qj = self._symbols()
        poses = self._world_poses(R, p, self._trig(qj), qj, self._contact_joint)
        placed = [(poses[jid][0], poses[jid][1], pl) for jid, pl in zip(self._contact_joint, self._contact_placement)]
        positions = [ca.mtimes(R_j, ca.DM(pl.translation)) + p_j for R_j, p_j, pl in placed]
        rotations = [ca.mtimes(R_j, ca.DM(pl.rotation)) for R_j, _, pl in placed]
        return ca.Function('contact_poses', [R, p, qj], [ca.horzcat(*positions), ca.horzcat(*rotations)],
                           ['R', 'p', 'qj'], ['P', 'Rc'])

    def contact_velocities_function(self) -> ca.Function:
        """contact_velocities: (R, p, qj, v) -> 3 x n_contacts world-aligned linear velocities."""
        return self._cached('contact_velocities', self._build_contact_velocities)

    def _build_contact_velocities(self) -> ca.Function:
        R, p, qj = self._symbols()
        v = ca.SX.sym('v', self.nv)
        trig = self._trig(qj)
        poses = self._world_poses(R, p, trig, qj, self._contact_joint)
        vel = self._velocities(trig, qj, v, self._contact_joint)
        cols = []
        for jid, pl in zip(self._contact_joint, self._contact_placement):
            lin, ang = vel[jid]
            cols.append(ca.mtimes(poses[jid][0], lin + ca.cross(ang, ca.DM(pl.translation))))
        return ca.Function('contact_velocities', [R, p, qj, v], [ca.horzcat(*cols)],
                           ['R', 'p', 'qj', 'v'], ['Vc'])

    def com_function(self) -> ca.Function:
        """com: (R, p, qj) -> centre of mass (3) in the world."""
        return self._cached('com', self._build_com)

    def _build_com(self) -> ca.Function:
        R, p, qj = self._symbols()
        poses = self._world_poses(R, p, self._trig(qj), qj, range(1, self.model.njoints))
        mass0, com0, _ = self._inertias[0]  # the universe's body is fixed in the world
        weighted = mass0 * com0
        for jid in range(1, self.model.njoints):
            mass, com, _ = self._inertias[jid]
            R_j, p_j = poses[jid]
            weighted = weighted + mass * (ca.mtimes(R_j, com) + p_j)
        total = sum(m for m, _, _ in self._inertias)
        return ca.Function('com', [R, p, qj], [weighted / total], ['R', 'p', 'qj'], ['com'])
