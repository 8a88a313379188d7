"""Environment model: rectangular planar contact surfaces, presets from ``config/environments``.

A surface is a rectangle in a plane: ``origin`` is its centre, ``normal`` points to the free side,
``axis_u`` is an in-plane direction and ``axis_v = normal x axis_u``; the patch spans
``+-half_length_u`` along ``axis_u`` and ``+-half_length_v`` along ``axis_v``. ``friction`` is the
Coulomb coefficient; ``allowed_end_effectors`` restricts which end-effectors may touch it (empty = all).
``kind`` (e.g. ``ground``, ``rail``, ``wall``) names what the surface is, independently of any robot: a
surface with a kind and no ``allowed_end_effectors`` admits the end-effectors whose robot description
lists that kind in ``surface_kinds`` (resolved when the environment is made for a robot); if none does,
the surface is an obstacle only (``touchable`` false). This is what makes one preset usable by robots
whose end-effectors have different names.
``thickness`` > 0 makes the surface a solid: the patch extruded by that depth against its normal (a
rail, a box top, a wall slab), which no end-effector point or collision sphere may enter. With
``thickness`` 0 the surface keeps half-space semantics: nothing goes below it where its patch covers.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import yaml

from .errors import ErrorCode, PlanningError
from .robot import config_dir, default_robot, robot_surface_kinds

UNIT_TOLERANCE = 1e-6  # how far from 1 a "unit" normal and 0 an in-plane axis may be
MAX_SURFACES = 32  # each surface adds constraints per node and end-effector: keep the NLP bounded


@dataclass(frozen=True)
class Surface:
    name: str
    origin: np.ndarray
    normal: np.ndarray
    axis_u: np.ndarray
    half_length_u: float
    half_length_v: float
    friction: float
    allowed_end_effectors: tuple[str, ...] = ()
    thickness: float = 0.0
    kind: str = ""
    touchable: bool = True  # false: no end-effector may touch it (a kind no end-effector of the robot uses)

    @property
    def is_solid(self) -> bool:
        return self.thickness > 0.0

    @functools.cached_property
    def axis_v(self) -> np.ndarray:  # cached: np.cross is most of the time of a search's stance checks
        n, u = self.normal, self.axis_u
        return np.array([n[1] * u[2] - n[2] * u[1], n[2] * u[0] - n[0] * u[2], n[0] * u[1] - n[1] * u[0]])

    def allows(self, end_effector: str) -> bool:
        return self.touchable and (not self.allowed_end_effectors or end_effector in self.allowed_end_effectors)

    def local_coordinates(self, point: np.ndarray) -> np.ndarray:
        """(u, v, height above the plane) of a world point."""
        d = np.asarray(point, float) - self.origin
        return np.array([d @ self.axis_u, d @ self.axis_v, d @ self.normal])

    def distance(self, point: np.ndarray) -> float:
        """Euclidean distance from a world point to the rectangle."""
        u, v, h = self.local_coordinates(point)
        du = max(abs(u) - self.half_length_u, 0.0)
        dv = max(abs(v) - self.half_length_v, 0.0)
        return math.sqrt(du * du + dv * dv + h * h)

    def signed_distance(self, point: np.ndarray) -> np.ndarray:
        """Signed distance of world points (..., 3) to what the surface keeps out; negative inside.

        Solid: exact distance to the box (the patch extruded by ``thickness`` against the normal). Thin
        (half-space semantics): the height above the plane where the patch covers the point, +inf elsewhere.
        """
        d = np.asarray(point, float) - self.origin
        u, v, height = d @ self.axis_u, d @ self.axis_v, d @ self.normal
        if not self.is_solid:
            covered = (np.abs(u) <= self.half_length_u) & (np.abs(v) <= self.half_length_v)
            return np.where(covered, height, np.inf)
        # Box frame: centre half a thickness below the patch, half extents along (u, v, normal).
        local = np.stack([u, v, height + 0.5 * self.thickness], axis=-1)
        excess = np.abs(local) - np.array([self.half_length_u, self.half_length_v, 0.5 * self.thickness])
        outside = np.linalg.norm(np.maximum(excess, 0.0), axis=-1)
        inside = np.minimum(np.max(excess, axis=-1), 0.0)
        return outside + inside

    def covers(self, point: np.ndarray, margin: float = 0.0) -> bool:
        """Whether the point's projection onto the plane falls inside the rectangle (+ margin)."""
        u, v, _ = self.local_coordinates(point)
        return abs(u) <= self.half_length_u + margin and abs(v) <= self.half_length_v + margin

    def project(self, point: np.ndarray) -> np.ndarray:
        """Closest point of the rectangle to a world point."""
        u, v, _ = self.local_coordinates(point)
        u = float(np.clip(u, -self.half_length_u, self.half_length_u))
        v = float(np.clip(v, -self.half_length_v, self.half_length_v))
        return self.origin + u * self.axis_u + v * self.axis_v


@dataclass(frozen=True)
class Environment:
    preset: str
    surfaces: tuple[Surface, ...] = field(default_factory=tuple)

    def surface(self, name: str) -> Surface:
        for s in self.surfaces:
            if s.name == name:
                return s
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"unknown surface {name!r}; surfaces: {[s.name for s in self.surfaces]}")

    def allowed_for(self, end_effector: str) -> list[int]:
        return [i for i, s in enumerate(self.surfaces) if s.allows(end_effector)]


def known_presets() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "environments").glob("*.yaml"))


def _vector(value: object, what: str) -> np.ndarray:
    try:
        vec = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError) as exc:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"{what} must be 3 numbers, got {value!r}") from exc
    if not np.all(np.isfinite(vec)):
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"{what} must be finite, got {vec.tolist()}")
    return vec


def make_surface(name: str, origin: Sequence[float], normal: Sequence[float], axis_u: Sequence[float],
                 half_length_u: float, half_length_v: float, friction: float,
                 allowed_end_effectors: Iterable[str] = (),
                 known_end_effectors: Sequence[str] | None = None, thickness: float = 0.0,
                 kind: str = "", touchable: bool = True) -> Surface:
    """Build a validated surface; every error names the surface, the field, the value and what is allowed."""
    where = f"surface {name!r}"
    if not name:
        raise PlanningError(ErrorCode.INVALID_REQUEST, "every surface needs a non-empty name")
    origin_v = _vector(origin, f"{where}: origin")
    normal_v = _vector(normal, f"{where}: normal")
    axis_v = _vector(axis_u, f"{where}: axis_u")
    n_norm = float(np.linalg.norm(normal_v))
    if n_norm < UNIT_TOLERANCE:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"{where}: normal is zero; it must be a unit vector")
    if abs(n_norm - 1.0) > UNIT_TOLERANCE:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where}: normal {normal_v.tolist()} has norm {n_norm:.6g}; it must be a unit vector")
    u_norm = float(np.linalg.norm(axis_v))
    if abs(u_norm - 1.0) > UNIT_TOLERANCE:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where}: axis_u {axis_v.tolist()} has norm {u_norm:.6g}; it must be a unit vector")
    if abs(float(axis_v @ normal_v)) > UNIT_TOLERANCE:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where}: axis_u is not in the plane (axis_u . normal = {float(axis_v @ normal_v):.6g}, "
                            "must be 0)")
    for label, value in (("half_length_u", half_length_u), ("half_length_v", half_length_v)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise PlanningError(ErrorCode.INVALID_REQUEST,
                                f"{where}: {label} = {value!r}; it must be a finite number > 0 (metres)")
    if not (isinstance(friction, (int, float)) and math.isfinite(friction) and friction > 0):
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where}: friction = {friction!r}; it must be a finite number > 0")
    if not (isinstance(thickness, (int, float)) and math.isfinite(thickness) and thickness >= 0):
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{where}: thickness = {thickness!r}; it must be a finite number >= 0 (metres; "
                            "0 = half-space, > 0 = solid extruded against the normal)")
    if not isinstance(kind, str):
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"{where}: kind = {kind!r}; it must be a string "
                            "(e.g. 'ground', 'rail', 'wall'; '' = none)")
    allowed = tuple(allowed_end_effectors)
    if known_end_effectors is not None:
        unknown = [e for e in allowed if e not in known_end_effectors]
        if unknown:
            raise PlanningError(ErrorCode.INVALID_REQUEST,
                                f"{where}: unknown end-effectors {unknown}; allowed: {list(known_end_effectors)}")
    return Surface(name, origin_v, normal_v, axis_v, float(half_length_u), float(half_length_v),
                   float(friction), allowed, float(thickness), kind, bool(touchable))


def surface_from_dict(spec: dict, known_end_effectors: Sequence[str] | None = None) -> Surface:
    return make_surface(spec.get("name", ""), spec.get("origin"), spec.get("normal"), spec.get("axis_u"),
                        spec.get("half_length_u"), spec.get("half_length_v"), spec.get("friction"),
                        spec.get("allowed_end_effectors", ()), known_end_effectors, spec.get("thickness", 0.0),
                        spec.get("kind", ""), spec.get("touchable", True))


def surface_to_dict(s: Surface) -> dict:
    return {"name": s.name, "origin": s.origin.tolist(), "normal": s.normal.tolist(),
            "axis_u": s.axis_u.tolist(), "half_length_u": s.half_length_u, "half_length_v": s.half_length_v,
            "friction": s.friction, "allowed_end_effectors": list(s.allowed_end_effectors),
            "thickness": s.thickness, "kind": s.kind, "touchable": s.touchable}


def resolve_kinds(surface: Surface, surface_kinds: Mapping[str, Sequence[str]]) -> Surface:
    """A kind-labelled surface without explicit end-effectors, restricted to those whose kinds include it."""
    if not surface.kind or surface.allowed_end_effectors:
        return surface
    users = tuple(name for name, kinds in surface_kinds.items() if surface.kind in kinds)
    return dataclasses.replace(surface, allowed_end_effectors=users, touchable=bool(users))


def surfaces_file(path: Path | None, known_end_effectors: Sequence[str] | None = None) -> tuple[Surface, ...]:
    """The surfaces of a YAML file holding a list ``surfaces:`` (as config/environments); none for None."""
    if path is None:
        return ()
    try:
        spec = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"cannot read surfaces file {str(path)!r}: {exc}") from exc
    if not isinstance(spec, dict) or not isinstance(spec.get("surfaces"), list):
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"{str(path)!r} must hold a mapping with a list `surfaces:` (see config/environments)")
    return tuple(surface_from_dict(s, known_end_effectors) for s in spec["surfaces"])


def make_environment(preset: str, extra_surfaces: Sequence[Surface] = (),
                     known_end_effectors: Sequence[str] | None = None,
                     surface_kinds: Mapping[str, Sequence[str]] | None = None) -> Environment:
    """A preset (or "" for custom) plus extra surfaces; names must be unique, at least one surface.

    ``surface_kinds`` (end-effector name -> kinds it may touch; default: the default robot's description)
    resolves surfaces given by kind, see ``resolve_kinds``."""
    surfaces: list[Surface] = []
    if preset:
        path = config_dir() / "environments" / f"{preset}.yaml"
        if not path.is_file():
            raise PlanningError(ErrorCode.UNKNOWN_ENVIRONMENT,
                                f"unknown environment preset {preset!r}; known presets: {known_presets()} "
                                "(or '' for custom surfaces only)")
        spec = yaml.safe_load(path.read_text())
        surfaces += [surface_from_dict(s, known_end_effectors) for s in spec["surfaces"]]
    surfaces += list(extra_surfaces)
    if not surfaces:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            "the environment has no surfaces: name a preset or give at least one surface")
    if len(surfaces) > MAX_SURFACES:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"the environment has {len(surfaces)} surfaces; at most {MAX_SURFACES} are allowed")
    names = [s.name for s in surfaces]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"surface names must be unique; repeated: {duplicated}")
    if known_end_effectors is not None:
        for s in surfaces:
            unknown = [e for e in s.allowed_end_effectors if e not in known_end_effectors]
            if unknown:
                raise PlanningError(ErrorCode.INVALID_REQUEST, f"surface {s.name!r}: unknown end-effectors "
                                    f"{unknown}; allowed: {list(known_end_effectors)}")
    kinds = surface_kinds if surface_kinds is not None else robot_surface_kinds(default_robot())
    return Environment(preset, tuple(resolve_kinds(s, kinds) for s in surfaces))
