"""tocsd_ros.core.dynamics.WholeBodyDynamics against Pinocchio (every robot of config/robots and a small
test model)."""
import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from tocsd_ros.core import lie
from tocsd_ros.core.dynamics import WholeBodyDynamics
from tocsd_ros.core.robot import known_robots, load_robot

TOL = 1e-9
TALOS_CONTACTS = ['left_sole_link', 'right_sole_link',
                  'gripper_left_base_link', 'gripper_right_base_link']


def load_talos() -> pin.Model:
    return load_robot('talos').model


def build_small_model() -> pin.Model:
    """Free-flyer with an offset placement, then every supported 1-DoF joint type, armature."""
    rng = np.random.default_rng(42)
    model = pin.Model()
    parent = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Random(), 'root')
    model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
    root = parent
    joint_types = [pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRZ(),
                   pin.JointModelRevoluteUnaligned(*pin.SE3.Random().translation),
                   pin.JointModelPX(), pin.JointModelPY(), pin.JointModelPZ(),
                   pin.JointModelPrismaticUnaligned(*pin.SE3.Random().translation)]
    for k, jm in enumerate(joint_types):
        parent = model.addJoint(root if k == 4 else parent, jm, pin.SE3.Random(), f'j{k}')
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        model.addFrame(pin.Frame(f'f{k}', parent, pin.SE3.Random(), pin.FrameType.OP_FRAME))
    model.armature = rng.uniform(0.0, 0.5, model.nv)
    return model


class Case:
    """A model, its CasADi dynamics and random states."""

    def __init__(self, model: pin.Model, contacts, n_states: int = 6, seed: int = 0) -> None:
        self.model = model
        self.data = model.createData()
        self.contacts = contacts
        self.wb = WholeBodyDynamics(model, contacts)
        # finite sampling box: the free-flyer's limits are +-1.8e308, added joints' are infinite
        lo = np.maximum(model.lowerPositionLimit, -3.0)
        hi = np.minimum(model.upperPositionLimit, 3.0)
        rng = np.random.default_rng(seed)
        self.states = []
        for _ in range(n_states):
            q = pin.randomConfiguration(model, lo, hi)
            v = rng.normal(size=model.nv)
            a = rng.normal(size=model.nv)
            F = rng.normal(size=(3, len(contacts))) * 100
            self.states.append((q, v, a, F))

    @staticmethod
    def base(q):
        R = pin.Quaternion(q[3:7]).matrix()
        return R, q[:3], q[7:]

    def fext(self, q, F):
        """World point forces at the contact frames as local spatial forces on their joints."""
        pin.framesForwardKinematics(self.model, self.data, q)
        fext = [pin.Force.Zero() for _ in range(self.model.njoints)]
        for i, name in enumerate(self.contacts):
            fid = self.model.getFrameId(name)
            jid = self.model.frames[fid].parentJoint
            point = self.data.oMf[fid].translation
            fext[jid] += self.data.oMi[jid].actInv(pin.Force(F[:, i], np.cross(point, F[:, i])))
        return fext


@pytest.fixture(scope='module', params=[*known_robots(), 'small'])
def case(request) -> Case:
    """A robot with its description's contact points (frames added there: at an offset, a line's two ends), or
    the test model."""
    if request.param == 'small':
        return Case(build_small_model(), [f'f{k}' for k in range(8)])
    robot = load_robot(request.param)
    return Case(robot.model, robot.point_frames)


def np_(x):
    return np.array(x, dtype=float)


def close(x, ref, tol=TOL):
    """Absolute error below tol, relative to the magnitude when it exceeds 1."""
    return np.abs(np_(x).reshape(np.shape(ref)) - ref).max() <= tol * max(1.0, np.abs(ref).max())


def test_rnea_matches_pinocchio(case):
    f, fq = case.wb.rnea_function(), case.wb.rnea_q_function()
    for q, v, a, F in case.states:
        ref = pin.rnea(case.model, case.data, q, v, a, case.fext(q, F))
        assert close(f(*case.base(q), v, a, F), ref)
        assert close(fq(q, v, a, F), ref)
        # without forces and at rest: gravity torques only
        assert close(f(*case.base(q), 0 * v, 0 * a, 0 * F),
                     pin.computeGeneralizedGravity(case.model, case.data, q))


def test_contact_kinematics(case):
    poses = case.wb.contact_poses_function()
    vel = case.wb.contact_velocities_function()
    for q, v, _, _ in case.states:
        pin.forwardKinematics(case.model, case.data, q, v)
        pin.updateFramePlacements(case.model, case.data)
        fids = [case.model.getFrameId(n) for n in case.contacts]
        P = np.stack([case.data.oMf[i].translation for i in fids], axis=1)
        Rc = np.hstack([case.data.oMf[i].rotation for i in fids])
        V = np.stack([pin.getFrameVelocity(case.model, case.data, i,
                                           pin.LOCAL_WORLD_ALIGNED).linear for i in fids], axis=1)
        positions, rotations = poses(*case.base(q))
        assert close(positions, P)
        assert close(rotations, Rc)
        assert close(vel(*case.base(q), v), V)


def test_com(case):
    com = case.wb.com_function()
    for q, _, _, _ in case.states:
        assert close(com(*case.base(q)), pin.centerOfMass(case.model, case.data, q))


def test_rnea_derivatives(case):
    wb = case.wb
    R, p, qj = ca.SX.sym('R', 3, 3), ca.SX.sym('p', 3), ca.SX.sym('qj', wb.n_joints)
    v, a = ca.SX.sym('v', wb.nv), ca.SX.sym('a', wb.nv)
    F = ca.SX.sym('F', 3, wb.n_contacts)
    # configuration tangent as in Pinocchio: base moved by Exp(dq[0:6]) in its local frame
    dq = ca.SX.sym('dq', wb.nv)
    R2, p2 = lie.se3_compose((R, p), lie.se3_exp(dq[:6]))
    tau = wb.rnea_function()(R2, p2, qj + dq[6:], v, a, F)
    jac = ca.Function('rnea_jacobians', [R, p, qj, v, a, F, dq],
                      [ca.jacobian(tau, dq), ca.jacobian(tau, v), ca.jacobian(tau, a)])
    for q, vn, an, Fn in case.states:
        # Pinocchio keeps fext fixed in the joint frames, so compare dtau/dq without forces
        dq_ref, _, _ = pin.computeRNEADerivatives(case.model, case.data, q, vn, an)
        dq_ref = dq_ref.copy()
        _, dv_ref, M = pin.computeRNEADerivatives(case.model, case.data, q, vn, an,
                                                  case.fext(q, Fn))
        M = np.triu(M) + np.triu(M, 1).T  # only the upper triangle is filled
        Jq, _, _ = jac(*case.base(q), vn, an, 0 * Fn, np.zeros(wb.nv))
        _, Jv, Ja = jac(*case.base(q), vn, an, Fn, np.zeros(wb.nv))
        assert close(Jq, dq_ref)
        assert close(Jv, dv_ref)
        assert close(Ja, M)


def test_talos_is_lean():
    wb = WholeBodyDynamics(load_talos(), TALOS_CONTACTS)
    assert (wb.nq, wb.nv, wb.n_joints, wb.n_contacts) == (39, 38, 32, 4)
    assert wb.rnea_function().n_instructions() < 7500
    assert wb.rnea_function() is wb.rnea_function()


def test_half_sitting_feet_on_ground():
    model = load_talos()
    wb = WholeBodyDynamics(model, TALOS_CONTACTS)
    q0 = model.referenceConfigurations['half_sitting']
    P = np_(wb.contact_poses_function()(*Case.base(q0))[0])
    assert np.abs(P[2, :2]).max() < 1e-5
    assert np.allclose(P[1, :2], [0.085, -0.085], atol=1e-3)
    # at rest without contact forces the base force, seen in the world, holds the whole weight
    tau = np_(wb.rnea_function()(*Case.base(q0), np.zeros(38), np.zeros(38),
                                 np.zeros((3, 4)))).ravel()
    mass = sum(inertia.mass for inertia in model.inertias)
    assert np.allclose(pin.Quaternion(q0[3:7]).matrix() @ tau[:3], [0, 0, mass * 9.81], atol=1e-9)


def test_unsupported_joint_and_frame():
    model = pin.Model()
    root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), 'root')
    model.addJoint(root, pin.JointModelSpherical(), pin.SE3.Identity(), 'ball')
    with pytest.raises(NotImplementedError, match='JointModelSpherical'):
        WholeBodyDynamics(model, [])
    with pytest.raises(ValueError, match='unknown frame'):
        WholeBodyDynamics(load_talos(), ['no_such_frame'])
