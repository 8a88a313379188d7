"""Robot model: a Pinocchio model plus the planner's view of it, loaded from YAML in ``config/robots``.

A robot description (one file per robot, ``config/robots/<name>.yaml``; see README "Robots") names:

- ``urdf`` and optionally ``srdf``, relative to the example-robot-data share directory (found at run time);
- ``reference_posture``: an SRDF group state by name, or ``{base: [x, y, z, qx, qy, qz, qw], joints:
  {name: angle}}`` (unlisted joints at 0) for robots whose SRDF has none;
- ``end_effectors`` in a fixed order: end-effector ``i`` is bit ``i`` of a contact code, its name is what
  requests and scenarios use. Each has a contact ``frame`` (an existing one, or a new one placed at
  ``offset`` in the ``parent`` frame when the URDF has no frame at the contact point), a ``contact`` type
  (``point``, or ``line`` with ``line: {axis: x|y, half_length: m}``: two forces along that frame axis)
  and the ``surface_kinds`` it may touch by default (a surface with a ``kind`` and no explicit
  ``allowed_end_effectors`` admits the end-effectors listing that kind);
- ``limits``: optional overrides of the URDF's ``effort``, ``velocity`` and ``position`` limits, by joint
  name pattern (for URDFs that carry placeholders);
- ``collision_spheres`` kept out of solids, and ``meshes`` (``visual`` or ``collision``): the URDF
  geometry drawn by the figures and the animation;
- ``max_jump_height`` (m, optional): how far the robot can throw its body up. A flight of duration T
  between stances at one height rises g T^2 / 8, so the search draws again any flight longer than
  sqrt(8 h / g) (``core/stances.py``); without it flights of any length are tried.

A description may ``extends: <robot>`` another one (one level): its own top-level keys replace that
robot's (``talos_line_feet``: Talos with line-contact soles).
"""
from __future__ import annotations

import fnmatch
import functools
import glob
import os
import site
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pinocchio as pin
import yaml

from .errors import ErrorCode, PlanningError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
# point: one 3D force at the frame origin (paper Sec. III-B), no contact moment; line: two 3D forces at
# +-half_length along one axis of the frame (the authors' code models Talos's soles so), which carry a
# moment about the other two axes (the centre of pressure moves along the line) and about the normal.
CONTACT_TYPES = ("point", "line")
LINE_AXES = {"x": 0, "y": 1}
MESH_SOURCES = ("visual", "collision")
LIMIT_KINDS = ("effort", "velocity", "position")


def config_dir() -> Path:
    """The ``config/`` directory: the source tree's, or the installed package share's."""
    if CONFIG_DIR.is_dir():
        return CONFIG_DIR
    from importlib import resources  # an installed (non-editable) package ships config as data

    share = Path(sys.prefix) / "share" / "tocsd_ros" / "config"
    if share.is_dir():
        return share
    return Path(str(resources.files("tocsd_ros"))) / "config"


def default_robot() -> str:
    """The robot used when none is named: ``default_robot`` of ``config/planner.yaml`` (one place)."""
    spec = yaml.safe_load((config_dir() / "planner.yaml").read_text())
    return str(spec["tocsd_planner"]["ros__parameters"]["default_robot"])


@dataclass(frozen=True)
class EndEffector:
    name: str
    frame: str
    bit: int
    contact: str = "point"
    surface_kinds: tuple[str, ...] = ()
    points: tuple["ContactPoint", ...] = ()


@dataclass(frozen=True)
class ContactPoint:
    """Where one 3D contact force acts: a frame of the model, on end-effector ``owner``.

    ``along`` is the index (0 x, 1 y) of the owner frame's axis this point lies along from the other
    point of a line contact (-1: the first point, or a point contact). Two points of one rigid body
    are a fixed distance apart, so the second point's motion along that axis is implied by the
    first's: its stick and at-rest rows hold only the two components across the line (all three
    would make the constraint Jacobian rank-deficient)."""
    name: str
    frame: str
    owner: int
    along: int = -1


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


def find_robot_file(relative: str) -> tuple[Path, Path]:
    """(file, the example-robot-data root holding it) of a path relative to that root."""
    for root in _robot_data_roots():
        candidate = root / relative
        if candidate.is_file():
            return candidate, root
    raise PlanningError(
        ErrorCode.INTERNAL_ERROR,
        f"robot file {relative!r} not found in any example-robot-data install "
        f"(searched: {[str(r) for r in _robot_data_roots()] or 'none found'}; set EXAMPLE_ROBOT_DATA_DIR)",
    )


def known_robots() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "robots").glob("*.yaml"))


def _parsed_file(name: str) -> dict:
    path = config_dir() / "robots" / f"{name}.yaml"
    if not name or not path.is_file():
        raise PlanningError(ErrorCode.UNKNOWN_ROBOT, f"unknown robot {name!r}; known robots: {known_robots()}")
    return yaml.safe_load(path.read_text())


@functools.lru_cache(maxsize=16)
def robot_description(name: str) -> dict:
    """The parsed ``config/robots/<name>.yaml`` (no model loaded); UNKNOWN_ROBOT lists the known ones."""
    spec = _parsed_file(name)
    base = spec.pop("extends", None)
    if base is None:
        return spec
    # A variant of another description: its top-level keys replace the base's (e.g. other end-effectors).
    if base == name or not isinstance(base, str) or base not in known_robots():
        raise _bad(name, f"extends = {base!r}: must name another known robot, one of {known_robots()}")
    parent = _parsed_file(base)
    if "extends" in parent:
        raise _bad(name, f"extends {base!r}, which extends another robot: one level only")
    return {**parent, **spec}


def robot_surface_kinds(name: str) -> dict[str, tuple[str, ...]]:
    """Per end-effector of robot ``name``, the surface kinds it may touch by default (from its YAML only)."""
    return {ee["name"]: tuple(ee.get("surface_kinds", ())) for ee in robot_description(name)["end_effectors"]}


class RobotModel:
    """A floating-base robot: Pinocchio model, reference posture, end-effectors, sanitised limits."""

    def __init__(self, name: str, model: pin.Model, reference_q: np.ndarray,
                 end_effectors: list[EndEffector], urdf_path: Path, collision_spheres: tuple[CollisionSphere, ...],
                 data_root: Path, mesh_source: str, max_jump_height: float = np.inf) -> None:
        self.name = name
        self.collision_spheres = collision_spheres
        self.model = model
        self.reference_q = reference_q
        self.end_effectors = end_effectors
        self.urdf_path = urdf_path
        # Mesh URIs are package://example-robot-data/...: the root's parent resolves them.
        self.data_root = data_root
        self.mesh_source = mesh_source
        self.mass = float(pin.computeTotalMass(model))
        self.joint_names = [model.names[j] for j in range(2, model.njoints)]
        # Pinocchio stores the free-flyer's unbounded limits as +-DBL_MAX; make them explicit infinities.
        self.q_lower = np.where(np.abs(model.lowerPositionLimit) > 1e300, -np.inf, model.lowerPositionLimit)
        self.q_upper = np.where(np.abs(model.upperPositionLimit) > 1e300, np.inf, model.upperPositionLimit)
        self.v_limit = np.where(np.abs(model.velocityLimit) > 1e300, np.inf, model.velocityLimit)
        self.effort_limit = np.where(np.abs(model.effortLimit) > 1e300, np.inf, model.effortLimit)
        self.gravity = float(np.linalg.norm(model.gravity.linear))
        # ballistic: a flight of duration T between two stances at one height peaks g T^2 / 8 above them
        self.max_flight_duration = float(np.sqrt(8.0 * max_jump_height / self.gravity))

    @property
    def n_joints(self) -> int:
        return self.model.nv - 6

    @property
    def joint_range_limited(self) -> np.ndarray:
        """Per actuated joint, whether both its position limits are finite."""
        return np.isfinite(self.q_lower[7:]) & np.isfinite(self.q_upper[7:])

    @property
    def ee_names(self) -> list[str]:
        return [e.name for e in self.end_effectors]

    @property
    def contact_frames(self) -> list[str]:
        return [e.frame for e in self.end_effectors]

    @property
    def contact_points(self) -> list[ContactPoint]:
        """Every point a contact force acts at, end-effector by end-effector (a point contact: its frame)."""
        return [p for e in self.end_effectors for p in e.points]

    @property
    def point_frames(self) -> list[str]:
        return [p.frame for p in self.contact_points]

    @property
    def point_owner(self) -> np.ndarray:
        """End-effector index of each contact point."""
        return np.array([p.owner for p in self.contact_points], int)

    @property
    def surface_kinds(self) -> dict[str, tuple[str, ...]]:
        """Per end-effector name, the surface kinds it may touch by default."""
        return {e.name: e.surface_kinds for e in self.end_effectors}

    def end_effector(self, name: str) -> EndEffector:
        for ee in self.end_effectors:
            if ee.name == name:
                return ee
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"unknown end-effector {name!r} for robot {self.name!r}; allowed: {self.ee_names}")

    @property
    def body_names(self) -> list[str]:
        """Bodies kept clear of surfaces: the contact points, then the collision spheres."""
        return [p.name for p in self.contact_points] + [sphere.name for sphere in self.collision_spheres]

    @property
    def body_radii(self) -> np.ndarray:
        return np.array([0.0] * len(self.contact_points) + [sphere.radius for sphere in self.collision_spheres])

    @property
    def body_owner(self) -> list[int]:
        """Index of the end-effector whose limb carries each body (-1: none)."""
        names = self.ee_names
        return self.point_owner.tolist() + [names.index(sphere.end_effector) if sphere.end_effector else -1
                                            for sphere in self.collision_spheres]

    def body_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions (n_bodies, 3) of the contact points and collision-sphere centres."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        points = [data.oMf[self.model.getFrameId(frame)].translation for frame in self.point_frames]
        for sphere in self.collision_spheres:
            placement = data.oMf[self.model.getFrameId(sphere.frame)]
            points.append(placement.act(np.asarray(sphere.offset, float)))
        return np.array(points)

    def force_capacity(self, q: np.ndarray, directions: Mapping[int, np.ndarray]) -> dict[int, float]:
        """Per end-effector ``i``, the largest force (N) along the unit vector ``directions[i]`` that the
        joints can hold at ``q`` within their effort limits (static share J^T f, gravity aside); inf where
        no limited joint resists it."""
        data = self.model.createData()
        pin.computeJointJacobians(self.model, data, q)
        pin.updateFramePlacements(self.model, data)
        limits = self.effort_limit[6:]
        out = {}
        for i, direction in directions.items():
            jac = pin.getFrameJacobian(self.model, data, self.model.getFrameId(self.end_effectors[i].frame),
                                       pin.LOCAL_WORLD_ALIGNED)[:3, 6:]
            torque = np.abs(jac.T @ direction)
            loaded = torque > 1e-9
            out[i] = float(np.min(limits[loaded] / torque[loaded])) if loaded.any() else np.inf
        return out

    @functools.cached_property
    def reference_ee_positions(self) -> np.ndarray:
        """World positions (n_end_effectors, 3) of the end-effector frames in the reference posture."""
        return np.array([m.translation for m in self.frame_placements(self.reference_q)])

    @functools.cached_property
    def _limbs(self) -> tuple[list[int], np.ndarray]:
        """Per end-effector: its limb root joint (the first joint of its chain that no other end-effector's
        chain shares: a hip, a shoulder; the torso is shared), and the limb's length, summed joint to joint
        from the root to the frame in the reference posture (no posture reaches farther)."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.reference_q)
        chains = [list(self.model.supports[self.model.frames[self.model.getFrameId(e.frame)].parentJoint])
                  for e in self.end_effectors]
        roots, lengths = [], []
        for i, (ee, chain) in enumerate(zip(self.end_effectors, chains)):
            shared = {j for k, other in enumerate(chains) if k != i for j in other}
            start = next((n for n, j in enumerate(chain) if n >= 2 and j not in shared), len(chain) - 1)
            points = [data.oMi[j].translation for j in chain[start:]]
            points.append(data.oMf[self.model.getFrameId(ee.frame)].translation)
            roots.append(chain[start])
            lengths.append(sum(float(np.linalg.norm(b - a)) for a, b in zip(points, points[1:])))
        return roots, np.array(lengths)

    def limb_roots(self, q: np.ndarray) -> np.ndarray:
        """World positions (n_end_effectors, 3) of the limb roots (``_limbs``) at configuration ``q``."""
        data = self.model.createData()
        pin.forwardKinematics(self.model, data, q)
        return np.array([data.oMi[j].translation.copy() for j in self._limbs[0]])

    @functools.cached_property
    def reference_limb_roots(self) -> np.ndarray:
        """The limb roots in the reference posture."""
        return self.limb_roots(self.reference_q)

    @property
    def limb_lengths(self) -> np.ndarray:
        """Upper bound of each limb's reach from its root (``_limbs``), m."""
        return self._limbs[1]

    def frame_placements(self, q: np.ndarray) -> list[pin.SE3]:
        """World placements of the end-effector frames at configuration ``q``."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return [data.oMf[self.model.getFrameId(e.frame)].copy() for e in self.end_effectors]


def _bad(robot: str, message: str) -> PlanningError:
    # A broken description is the installation's fault, not the request's.
    return PlanningError(ErrorCode.INTERNAL_ERROR, f"robot {robot!r}: {message}")


def _vector(robot: str, value: Any, size: int, what: str) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float).reshape(size)
    except (TypeError, ValueError) as exc:
        raise _bad(robot, f"{what} must be {size} numbers, got {value!r}") from exc
    if not np.all(np.isfinite(out)):
        raise _bad(robot, f"{what} must be finite, got {out.tolist()}")
    return out


def _joint_slices(model: pin.Model) -> dict[str, tuple[int, int]]:
    """(idx_q, idx_v) of every 1-DoF joint by name (the free-flyer excluded)."""
    return {model.names[j]: (model.joints[j].idx_q, model.joints[j].idx_v) for j in range(2, model.njoints)}


def _reference_posture(robot: str, model: pin.Model, spec: Any, srdf: str | None) -> np.ndarray:
    if isinstance(spec, str):
        if srdf is None:
            raise _bad(robot, f"reference_posture {spec!r} names an SRDF state but the description has no srdf")
        pin.loadReferenceConfigurations(model, str(find_robot_file(srdf)[0]), False)
        try:
            return np.array(model.referenceConfigurations[spec])
        except (KeyError, IndexError) as exc:
            raise _bad(robot, f"SRDF has no posture {spec!r}") from exc
    if not isinstance(spec, Mapping) or set(spec) - {"base", "joints"} or "base" not in spec:
        raise _bad(robot, "reference_posture must be an SRDF state name or {base: [x, y, z, qx, qy, qz, qw], "
                   f"joints: {{name: angle}}}}, got {spec!r}")
    q = pin.neutral(model)
    base = _vector(robot, spec["base"], 7, "reference_posture.base")
    q[:3], q[3:7] = base[:3], base[3:] / np.linalg.norm(base[3:])
    joints = _joint_slices(model)
    for name, angle in (spec.get("joints") or {}).items():
        if name not in joints:
            raise _bad(robot, f"reference_posture names unknown joint {name!r}; joints: {sorted(joints)}")
        q[joints[name][0]] = float(angle)
    return q


def _apply_limits(robot: str, model: pin.Model, spec: Mapping[str, Any]) -> None:
    """Override URDF limits in place: ``{kind: {joint-name pattern: value}}``, patterns in file order."""
    unknown = sorted(set(spec) - set(LIMIT_KINDS))
    if unknown:
        raise _bad(robot, f"limits: unknown kinds {unknown}; allowed {list(LIMIT_KINDS)}")
    joints = _joint_slices(model)
    effort, velocity = model.effortLimit.copy(), model.velocityLimit.copy()
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    for kind, patterns in spec.items():
        for pattern, value in patterns.items():
            matched = [n for n in joints if fnmatch.fnmatchcase(n, pattern)]
            if not matched:
                raise _bad(robot, f"limits.{kind}: pattern {pattern!r} matches no joint; joints: {sorted(joints)}")
            for name in matched:
                iq, iv = joints[name]
                if kind == "position":
                    lower[iq], upper[iq] = _vector(robot, value, 2, f"limits.position[{pattern!r}]")
                elif kind == "effort":
                    effort[iv] = float(value)
                else:
                    velocity[iv] = float(value)
    model.effortLimit, model.velocityLimit = effort, velocity
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper


def _contact_frame(robot: str, model: pin.Model, ee: Mapping[str, Any]) -> str:
    """The end-effector's frame; a new frame at ``offset`` in ``parent`` when ``parent`` is given."""
    frame = ee["frame"]
    if "parent" not in ee:
        if not model.existFrame(frame):
            raise _bad(robot, f"frame {frame!r} not in the URDF (give parent and offset to define it)")
        return frame
    if model.existFrame(frame):
        raise _bad(robot, f"frame {frame!r} already exists in the URDF; drop parent/offset or rename it")
    if not model.existFrame(ee["parent"]):
        raise _bad(robot, f"parent frame {ee['parent']!r} of {frame!r} not in the URDF")
    parent_id = model.getFrameId(ee["parent"])
    parent = model.frames[parent_id]
    offset = pin.SE3(np.eye(3), _vector(robot, ee.get("offset", (0, 0, 0)), 3, f"{frame} offset"))
    model.addFrame(pin.Frame(frame, parent.parentJoint, parent_id, parent.placement * offset,
                             pin.FrameType.OP_FRAME))
    return frame


def _contact_points(robot: str, model: pin.Model, ee: Mapping[str, Any], frame: str, bit: int
                    ) -> tuple[ContactPoint, ...]:
    """A point contact's frame; for a line contact two new frames at +-``line.half_length`` along
    ``line.axis`` (x or y) of the end-effector frame, named ``<frame>_plus`` and ``<frame>_minus``."""
    if ee.get("contact", "point") == "point":
        if "line" in ee:
            raise _bad(robot, f"end-effector {ee['name']!r}: 'line' is for contact: line only")
        return (ContactPoint(ee["name"], frame, bit),)
    line = ee.get("line")
    if not isinstance(line, Mapping) or set(line) != {"axis", "half_length"} or line["axis"] not in LINE_AXES:
        raise _bad(robot, f"end-effector {ee['name']!r}: a line contact needs line: {{axis: x or y, half_length: "
                   f"metres > 0}}, got {line!r}")
    half = float(line["half_length"])
    if not half > 0:
        raise _bad(robot, f"end-effector {ee['name']!r}: line.half_length must be > 0 m, got {half}")
    axis = LINE_AXES[line["axis"]]
    parent_id = model.getFrameId(frame)
    parent = model.frames[parent_id]
    points = []
    for k, (suffix, sign) in enumerate((("plus", 1.0), ("minus", -1.0))):
        offset = np.zeros(3)
        offset[axis] = sign * half
        name = f"{frame}_{suffix}"
        if model.existFrame(name):
            raise _bad(robot, f"frame {name!r} (a line contact's point) already exists in the URDF")
        model.addFrame(pin.Frame(name, parent.parentJoint, parent_id, parent.placement * pin.SE3(np.eye(3), offset),
                                 pin.FrameType.OP_FRAME))
        points.append(ContactPoint(f"{ee['name']}_{suffix}", name, bit, axis if k else -1))
    return tuple(points)


def _end_effectors(robot: str, model: pin.Model, specs: list[Mapping[str, Any]]) -> list[EndEffector]:
    if not specs:
        raise _bad(robot, "end_effectors is empty; a robot needs at least one")
    out = []
    for bit, ee in enumerate(specs):
        contact = ee.get("contact", "point")
        if contact not in CONTACT_TYPES:
            raise _bad(robot, f"end-effector {ee['name']!r}: contact {contact!r}; supported {list(CONTACT_TYPES)}")
        kinds = ee.get("surface_kinds", [])
        if not isinstance(kinds, list) or not all(isinstance(k, str) and k for k in kinds):
            raise _bad(robot, f"end-effector {ee['name']!r}: surface_kinds must be a list of names, got {kinds!r}")
        frame = _contact_frame(robot, model, ee)
        out.append(EndEffector(ee["name"], frame, bit, contact, tuple(kinds),
                               _contact_points(robot, model, ee, frame, bit)))
    names = [e.name for e in out]
    if len(set(names)) != len(names):
        raise _bad(robot, f"end-effector names must be unique, got {names}")
    return out


def _collision_spheres(robot: str, model: pin.Model, specs: list[Mapping[str, Any]],
                       ee_names: list[str]) -> tuple[CollisionSphere, ...]:
    spheres = []
    for sphere in specs:
        if not model.existFrame(sphere["frame"]):
            raise _bad(robot, f"collision sphere frame {sphere['frame']!r} not in the URDF")
        owner = sphere.get("end_effector", "")
        if owner and owner not in ee_names:
            raise _bad(robot, f"collision sphere {sphere['name']!r} names unknown end-effector {owner!r}; "
                       f"end-effectors: {ee_names}")
        spheres.append(CollisionSphere(sphere["name"], sphere["frame"], float(sphere["radius"]),
                                       tuple(float(x) for x in sphere.get("offset", (0.0, 0.0, 0.0))), owner))
    return tuple(spheres)


def load_robot(name: str | None = None) -> RobotModel:
    """Load ``config/robots/<name>.yaml`` (None: the default robot). Cached: a worker loads each robot once."""
    return _load_robot(default_robot() if name is None else name)


@functools.lru_cache(maxsize=8)
def _load_robot(name: str) -> RobotModel:
    spec = robot_description(name)
    urdf, root = find_robot_file(spec["urdf"])
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    _apply_limits(name, model, spec.get("limits") or {})
    reference_q = _reference_posture(name, model, spec["reference_posture"], spec.get("srdf"))
    end_effectors = _end_effectors(name, model, spec.get("end_effectors") or [])
    spheres = _collision_spheres(name, model, spec.get("collision_spheres") or [], [e.name for e in end_effectors])
    meshes = spec.get("meshes", "visual")
    if meshes not in MESH_SOURCES:
        raise _bad(name, f"meshes = {meshes!r}; allowed {list(MESH_SOURCES)}")
    jump = spec.get("max_jump_height", np.inf)
    if isinstance(jump, bool) or not isinstance(jump, (int, float)) or not jump > 0:
        raise _bad(name, f"max_jump_height = {jump!r}: must be a height in metres > 0 (or left out: no limit)")
    return RobotModel(name, model, reference_q, end_effectors, urdf, spheres, root, meshes, float(jump))
