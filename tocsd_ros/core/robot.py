"""Robot model: a Pinocchio model plus the planner's view of it, loaded from YAML in ``config/robots``.

A robot description names its URDF/SRDF (relative to the example-robot-data share directory, found
at run time), the reference posture, and the end-effectors in a fixed order: end-effector ``i`` is bit
``i`` of a contact code, and its name is what requests use.
"""
from __future__ import annotations

import functools
import glob
import os
import site
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

from .errors import ErrorCode, PlanningError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"


def config_dir() -> Path:
    """The ``config/`` directory: the source tree's, or the installed package share's."""
    if CONFIG_DIR.is_dir():
        return CONFIG_DIR
    from importlib import resources  # an installed (non-editable) package ships config as data

    share = Path(sys.prefix) / "share" / "tocsd_ros" / "config"
    if share.is_dir():
        return share
    return Path(str(resources.files("tocsd_ros"))) / "config"


@dataclass(frozen=True)
class EndEffector:
    name: str
    frame: str
    bit: int


@dataclass(frozen=True)
class CollisionSphere:
    """A sphere rigidly attached to a frame that must stay out of solids (knees, ankles, hands).

    ``end_effector`` names the end-effector whose limb carries it: while that end-effector touches a
    surface, the sphere is not kept away from that surface (a gripping hand's fingers wrap the rail).
    """
    name: str
    frame: str
    radius: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    end_effector: str = ""


def _robot_data_roots() -> list[Path]:
    """Places where example-robot-data may be installed (PyPI/cmeel, conda, ROS, robotpkg)."""
    roots: list[Path] = []
    if os.environ.get("EXAMPLE_ROBOT_DATA_DIR"):
        roots.append(Path(os.environ["EXAMPLE_ROBOT_DATA_DIR"]))
    prefixes = [sys.prefix, *site.getsitepackages()]
    for prefix in prefixes:
        roots += [Path(p) for p in glob.glob(f"{prefix}/cmeel.prefix/share/example-robot-data")]
        roots.append(Path(prefix) / "share" / "example-robot-data")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + ["/opt/openrobots"]:
        if prefix:
            roots.append(Path(prefix) / "share" / "example-robot-data")
    return [r for r in roots if r.is_dir()]


def find_robot_file(relative: str) -> Path:
    for root in _robot_data_roots():
        candidate = root / relative
        if candidate.is_file():
            return candidate
    raise PlanningError(
        ErrorCode.INTERNAL_ERROR,
        f"robot file {relative!r} not found in any example-robot-data install "
        f"(searched: {[str(r) for r in _robot_data_roots()] or 'none found'}; set EXAMPLE_ROBOT_DATA_DIR)",
    )


def known_robots() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "robots").glob("*.yaml"))


class RobotModel:
    """A floating-base robot: Pinocchio model, reference posture, end-effectors, sanitised limits."""

    def __init__(self, name: str, model: pin.Model, reference_q: np.ndarray,
                 end_effectors: list[EndEffector], urdf_path: Path,
                 collision_spheres: tuple[CollisionSphere, ...] = ()) -> None:
        self.name = name
        self.collision_spheres = collision_spheres
        self.model = model
        self.reference_q = reference_q
        self.end_effectors = end_effectors
        self.urdf_path = urdf_path
        self.mass = float(pin.computeTotalMass(model))
        self.joint_names = [model.names[j] for j in range(2, model.njoints)]
        # Pinocchio stores the free-flyer's unbounded limits as +-DBL_MAX; make them explicit infinities.
        self.q_lower = np.where(np.abs(model.lowerPositionLimit) > 1e300, -np.inf, model.lowerPositionLimit)
        self.q_upper = np.where(np.abs(model.upperPositionLimit) > 1e300, np.inf, model.upperPositionLimit)
        self.v_limit = np.where(np.abs(model.velocityLimit) > 1e300, np.inf, model.velocityLimit)
        self.effort_limit = np.where(np.abs(model.effortLimit) > 1e300, np.inf, model.effortLimit)
        self.gravity = float(np.linalg.norm(model.gravity.linear))

    @property
    def n_joints(self) -> int:
        return self.model.nv - 6

    @property
    def ee_names(self) -> list[str]:
        return [e.name for e in self.end_effectors]

    @property
    def contact_frames(self) -> list[str]:
        return [e.frame for e in self.end_effectors]

    def end_effector(self, name: str) -> EndEffector:
        for ee in self.end_effectors:
            if ee.name == name:
                return ee
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"unknown end-effector {name!r} for robot {self.name!r}; allowed: {self.ee_names}")

    @property
    def body_names(self) -> list[str]:
        """Bodies kept clear of surfaces: the end-effector points, then the collision spheres."""
        return self.ee_names + [sphere.name for sphere in self.collision_spheres]

    @property
    def body_radii(self) -> np.ndarray:
        return np.array([0.0] * len(self.end_effectors) + [sphere.radius for sphere in self.collision_spheres])

    @property
    def body_owner(self) -> list[int]:
        """Index of the end-effector whose limb carries each body (-1: none)."""
        names = self.ee_names
        return list(range(len(names))) + [names.index(sphere.end_effector) if sphere.end_effector else -1
                                          for sphere in self.collision_spheres]

    def body_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions (n_bodies, 3) of the end-effector points and collision-sphere centres."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        points = [data.oMf[self.model.getFrameId(e.frame)].translation for e in self.end_effectors]
        for sphere in self.collision_spheres:
            placement = data.oMf[self.model.getFrameId(sphere.frame)]
            points.append(placement.act(np.asarray(sphere.offset, float)))
        return np.array(points)

    def frame_placements(self, q: np.ndarray) -> list[pin.SE3]:
        """World placements of the end-effector frames at configuration ``q``."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return [data.oMf[self.model.getFrameId(e.frame)].copy() for e in self.end_effectors]


@functools.lru_cache(maxsize=8)
def load_robot(name: str = "talos") -> RobotModel:
    """Load ``config/robots/<name>.yaml``. Cached: a worker process loads each robot once."""
    path = config_dir() / "robots" / f"{name}.yaml"
    if not name or not path.is_file():
        raise PlanningError(ErrorCode.UNKNOWN_ROBOT, f"unknown robot {name!r}; known robots: {known_robots()}")
    spec = yaml.safe_load(path.read_text())
    urdf = find_robot_file(spec["urdf"])
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    pin.loadReferenceConfigurations(model, str(find_robot_file(spec["srdf"])), False)
    posture = spec["reference_posture"]
    try:
        reference_q = np.array(model.referenceConfigurations[posture])
    except (KeyError, IndexError) as exc:
        raise PlanningError(ErrorCode.INTERNAL_ERROR, f"robot {name!r}: SRDF has no posture {posture!r}") from exc
    end_effectors = []
    for bit, ee in enumerate(spec["end_effectors"]):
        if not model.existFrame(ee["frame"]):
            raise PlanningError(ErrorCode.INTERNAL_ERROR, f"robot {name!r}: frame {ee['frame']!r} not in the URDF")
        end_effectors.append(EndEffector(name=ee["name"], frame=ee["frame"], bit=bit))
    ee_names = [e.name for e in end_effectors]
    spheres = []
    for sphere in spec.get("collision_spheres", []):
        if not model.existFrame(sphere["frame"]):
            raise PlanningError(ErrorCode.INTERNAL_ERROR,
                                f"robot {name!r}: collision sphere frame {sphere['frame']!r} not in the URDF")
        owner = sphere.get("end_effector", "")
        if owner and owner not in ee_names:
            raise PlanningError(ErrorCode.INTERNAL_ERROR, f"robot {name!r}: collision sphere {sphere['name']!r} "
                                f"names unknown end-effector {owner!r}; end-effectors: {ee_names}")
        spheres.append(CollisionSphere(sphere["name"], sphere["frame"], float(sphere["radius"]),
                                       tuple(float(x) for x in sphere.get("offset", (0.0, 0.0, 0.0))), owner))
    return RobotModel(name, model, reference_q, end_effectors, urdf, tuple(spheres))
