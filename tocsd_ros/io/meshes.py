"""Coarse triangle meshes of a robot's visual geometry, posed with Pinocchio, for figures and the HTML view.

Pinocchio's visual geometry model gives, per link, the mesh file, its scale, its placement on the parent
joint and the URDF colour; the meshes themselves are read with a small binary-STL reader and decimated by
vertex clustering so that a whole robot is a few thousand triangles (fast to draw, still recognisable).
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..core.robot import RobotModel

log = logging.getLogger(__name__)

STL_TRIANGLE = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
CYLINDER_SIDES = 10
GRID_CELLS = 14  # initial vertex-clustering grid along a mesh's longest side


@dataclass(frozen=True)
class LinkMesh:
    """One visual geometry: vertices in the geometry frame (scale applied), on joint ``joint``."""
    name: str
    joint: int
    placement: pin.SE3  # geometry frame in the parent joint frame
    vertices: np.ndarray  # (n, 3)
    faces: np.ndarray  # (m, 3) vertex indices
    color: tuple[float, float, float]


def read_binary_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (3m, 3), faces (m, 3)) of a binary STL file; ValueError for anything else (e.g. ASCII)."""
    raw = Path(path).read_bytes()
    if len(raw) < 84:
        raise ValueError(f"{path}: too short for a binary STL")
    count = int(np.frombuffer(raw, "<u4", 1, 80)[0])
    if 84 + count * STL_TRIANGLE.itemsize != len(raw):
        raise ValueError(f"{path}: size does not match a binary STL of {count} triangles (ASCII STL?)")
    tris = np.frombuffer(raw, STL_TRIANGLE, count, 84)["vertices"].astype(np.float64)
    return tris.reshape(-1, 3), np.arange(3 * count).reshape(-1, 3)


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: merge vertices per grid cell, coarsening the grid until <= max_faces remain."""
    lo = vertices.min(axis=0)
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    cell = extent / GRID_CELLS
    while True:
        ijk = np.floor((vertices - lo) / cell).astype(np.int64)
        keys = (ijk[:, 0] * (GRID_CELLS * 4) + ijk[:, 1]) * (GRID_CELLS * 4) + ijk[:, 2]  # one int per cell
        _, cluster, counts = np.unique(keys, return_inverse=True, return_counts=True)
        merged = np.zeros((counts.size, 3))
        np.add.at(merged, cluster, vertices)
        merged /= counts[:, None]
        f = cluster[faces]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        f = np.sort(f, axis=1)  # winding is not used: sorting lets duplicates be found
        _, first = np.unique((f[:, 0] * len(merged) + f[:, 1]) * len(merged) + f[:, 2], return_index=True)
        f = f[first]
        if len(f) <= max_faces or cell > extent / 2:
            used, f = np.unique(f, return_inverse=True)
            return merged[used], f.reshape(-1, 3)
        cell *= 1.3


def _cylinder(radius: float, half_length: float) -> tuple[np.ndarray, np.ndarray]:
    angles = np.linspace(0.0, 2 * np.pi, CYLINDER_SIDES, endpoint=False)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
    vertices = np.vstack([np.c_[ring, np.full(CYLINDER_SIDES, -half_length)],
                          np.c_[ring, np.full(CYLINDER_SIDES, half_length)],
                          [[0, 0, -half_length], [0, 0, half_length]]])
    i = np.arange(CYLINDER_SIDES)
    j = (i + 1) % CYLINDER_SIDES
    n = CYLINDER_SIDES
    faces = np.vstack([np.c_[i, j, i + n], np.c_[j, j + n, i + n],
                       np.c_[i, j, np.full(n, 2 * n)], np.c_[i + n, j + n, np.full(n, 2 * n + 1)]])
    return vertices, faces


def _sphere(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """An octahedron subdivided once (32 triangles), projected onto the sphere: enough for a foot."""
    vertices = [np.array(v, float) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]
    faces = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    midpoints: dict[tuple[int, int], int] = {}

    def middle(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in midpoints:
            vertices.append((vertices[a] + vertices[b]) / 2)
            midpoints[key] = len(vertices) - 1
        return midpoints[key]

    fine = []
    for a, b, c in faces:
        ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
        fine += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    points = np.array(vertices)
    return radius * points / np.linalg.norm(points, axis=1, keepdims=True), np.array(fine)


def box_mesh(half_sides: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 12 triangles of an axis-aligned box centred at the origin."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half_sides
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return corners, faces


def _geometry_mesh(obj: pin.GeometryObject) -> tuple[np.ndarray, np.ndarray] | None:
    kind = type(obj.geometry).__name__
    if kind == "Sphere":
        return _sphere(float(obj.geometry.radius))
    if kind == "Cylinder":
        return _cylinder(float(obj.geometry.radius), float(obj.geometry.halfLength))
    if kind == "Box":
        return box_mesh(np.asarray(obj.geometry.halfSide, float))
    path = Path(obj.meshPath)
    if path.suffix.lower() != ".stl":
        log.warning("skipping visual %s: only binary STL meshes are read (%s)", obj.name, path.name)
        return None
    try:
        vertices, faces = read_binary_stl(path)
    except (OSError, ValueError) as exc:
        log.warning("skipping visual %s: %s", obj.name, exc)
        return None
    return vertices * np.asarray(obj.meshScale, float), faces


@functools.lru_cache(maxsize=2)
def _full_meshes(robot: RobotModel) -> tuple[LinkMesh, ...]:
    # The robot's own meshes: its description chooses visual or collision geometry (the latter for robots
    # whose visual meshes are not STL); URIs are package://example-robot-data/..., resolved from its root.
    kind = pin.GeometryType.COLLISION if robot.mesh_source == "collision" else pin.GeometryType.VISUAL
    geometry = pin.buildGeomFromUrdf(robot.model, str(robot.urdf_path), kind,
                                     package_dirs=[str(robot.data_root.parent)])
    meshes = []
    for obj in geometry.geometryObjects:
        mesh = _geometry_mesh(obj)
        if mesh is None:
            continue
        color = tuple(float(c) for c in np.asarray(obj.meshColor)[:3])
        meshes.append(LinkMesh(obj.name, int(obj.parentJoint), obj.placement.copy(), *mesh, color))
    return tuple(meshes)


@functools.lru_cache(maxsize=4)
def robot_meshes(robot: RobotModel, max_faces_per_link: int) -> tuple[LinkMesh, ...]:
    """The robot's visual meshes, each decimated to at most ``max_faces_per_link`` triangles (cached)."""
    return tuple(LinkMesh(m.name, m.joint, m.placement, *decimate(m.vertices, m.faces, max_faces_per_link), m.color)
                 for m in _full_meshes(robot))


def posed_triangles(robot: RobotModel, meshes: tuple[LinkMesh, ...], q: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """World triangles (m, 3, 3) and their RGB colours (m, 3) at configuration ``q``."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    tris, colors = [], []
    for mesh in meshes:
        pose = data.oMi[mesh.joint] * mesh.placement
        world = mesh.vertices @ pose.rotation.T + pose.translation
        tris.append(world[mesh.faces])
        colors.append(np.tile(mesh.color, (len(mesh.faces), 1)))
    return np.concatenate(tris), np.concatenate(colors)


def interpolate_configurations(robot: RobotModel, times: np.ndarray, q: np.ndarray,
                               at: np.ndarray) -> np.ndarray:
    """Configurations at times ``at``, interpolated on the configuration manifold between nodes."""
    out = np.empty((len(at), q.shape[1]))
    for n, t in enumerate(at):
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
        span = times[k + 1] - times[k]
        alpha = float(np.clip((t - times[k]) / span, 0.0, 1.0)) if span > 0 else 0.0
        out[n] = pin.interpolate(robot.model, q[k], q[k + 1], alpha)
    return out
