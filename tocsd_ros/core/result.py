"""In-memory result types shared by the TO, the planner, recording, figures and the ROS layer."""
from __future__ import annotations

import os
import resource
from dataclasses import dataclass, field

import numpy as np

from .schedule import ContactSchedule


@dataclass
class Trajectory:
    """A whole-body trajectory on the TO's nodes (Pinocchio conventions).

    ``q`` (K+1, nq) with the base as position + quaternion xyzw; ``v`` (K+1, nv) with the base as its
    body twist; ``a``, ``forces`` (world frame, newtons, one 3D force per contact point) and ``tau``
    (joint efforts from the TO's inverse dynamics) live on the K intervals. Force ``j`` acts at the
    origin of frame ``force_frames[j]`` of end-effector ``force_owner[j]`` (both empty: one force per
    end-effector at its contact frame, as plans recorded before line contacts).
    ``contact[k, i]`` says whether end-effector i is in contact at node k, on surface ``surface[k, i]``
    (an index into ``surface_names``, -1 when free).

    ``control_interpolation`` says how the motion runs between the nodes:
    ``"first_order_hold"``: ``a``, ``forces`` and ``tau`` live on the K+1 nodes and vary linearly over
    each interval (so ``q`` is a cubic and a quintic through (q, v, a) at the nodes is exact);
    ``"zero_order_hold"``: they live on the K intervals and are held (plans of the first transcription,
    integrated semi-implicitly).
    """
    times: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    forces: np.ndarray
    tau: np.ndarray
    contact: np.ndarray
    surface: np.ndarray
    joint_names: list[str]
    end_effectors: list[str]
    surface_names: list[str]
    schedule: ContactSchedule
    control_interpolation: str = "zero_order_hold"
    force_frames: list[str] = field(default_factory=list)
    force_owner: list[int] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def owner(self) -> np.ndarray:
        """End-effector index of each force."""
        return np.array(self.force_owner if self.force_owner else range(len(self.end_effectors)), int)

    def frames_of_forces(self, robot_contact_frames: list[str]) -> list[str]:
        return list(self.force_frames) if self.force_frames else list(robot_contact_frames)

    def ee_forces(self) -> np.ndarray:
        """(rows, E, 3) total force of each end-effector (the sum of its points')."""
        out = np.zeros(self.forces.shape[:1] + (len(self.end_effectors), 3))
        np.add.at(out, (slice(None), self.owner()), self.forces)
        return out

    def point_contact(self) -> tuple[np.ndarray, np.ndarray]:
        """(contact, surface) per node and force: its end-effector's."""
        owner = self.owner()
        return self.contact[:, owner], self.surface[:, owner]

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"times": self.times, "q": self.q, "v": self.v, "a": self.a, "forces": self.forces,
                "tau": self.tau, "contact": self.contact, "surface": self.surface}


@dataclass
class PhysicsCheck:
    """Independent re-check of a trajectory with Pinocchio (not CasADi)."""
    max_base_wrench_residual: float  # N / Nm: floating-base rows of M a + h - J^T f
    worst_effort_ratio: float  # max |tau_j| / effort limit
    worst_friction_violation: float  # N: max(|f_t| - mu f_n, -f_n) over contacts in the exact cone
    max_contact_drift: float  # m: motion of a contact point during a stance
    max_penetration: float  # m: depth below any surface an end-effector is guarded against
    max_integration_residual: float  # norm of q_{k+1} (-) integrate(q_k, v_{k+1} dt)
    # Continuous-time check (``core/continuous.py``): the motion between the nodes, integrated at
    # ``ct_step_s`` under the plan's own interpolation ``ct_interpolation``. None = not checked.
    ct_interpolation: str | None = None
    ct_step_s: float | None = None
    ct_max_stance_slip: float | None = None  # m: contact point displacement from its stance anchor
    ct_max_penetration: float | None = None  # m: depth of any end-effector point / collision sphere in a solid
    ct_base_force_residual_max: float | None = None  # |linear base rows of RNEA| / (m g)
    ct_base_force_residual_p95: float | None = None
    ct_base_moment_residual_max: float | None = None  # |angular base rows| / (m g x 1 m)
    ct_base_moment_residual_p95: float | None = None
    ct_max_node_defect: float | None = None  # m: integrated end of an interval vs the next node (base)
    ct_max_configuration_defect: float | None = None  # norm of next node (-) integrated end (tangent)
    ct_max_joint_velocity_defect: float | None = None  # rad/s: max |v_j| gap at the next node
    ct_max_touchdown_speed: float | None = None  # m/s: contact-point speed at contact onset (impact)
    ct_worst_joint_velocity_ratio: float | None = None  # max |v_j| / velocity limit
    ct_max_joint_position_excess: float | None = None  # rad: max distance of a joint past its range
    ct_max_joint_acceleration: float | None = None  # rad/s^2: max |a_j| (the URDF gives no limit)

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def process_peak_rss_mb() -> float:
    """This process's resident-memory high-water mark (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def current_rss_mb() -> float:
    """Resident memory now (a worker's steady state between candidates)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


@dataclass
class SolveStats:
    status: str
    iterations: int
    build_time_s: float
    setup_time_s: float
    solve_time_s: float
    function_eval_time_s: float
    variables: int
    constraints: int
    nodes: int
    solver_rows: int = 0  # rows of g given to Ipopt (those the candidate bounds)
    peak_rss_mb: float = 0.0  # resident-memory high-water mark of the process that solved, after the solve

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class TrajOptResult:
    violations: int
    fitness: float
    violated_groups: dict[str, int]
    stats: SolveStats
    trajectory: Trajectory
    warm_start: dict[str, np.ndarray] = field(repr=False, default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.violations == 0
