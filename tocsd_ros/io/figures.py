"""PNG figures of a planned trajectory: gait diagram, robot snapshots, base motion, forces, torques, CEM history.

Everything is drawn with matplotlib's Agg backend (no display needed). The snapshots are a small
painter's-algorithm renderer: the robot's decimated visual meshes (``meshes.py``) and the environment's
surfaces are projected orthographically, depth-sorted and filled as 2D polygons, which is far faster than
matplotlib's 3D axes and gives the same picture for opaque, non-intersecting parts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # before pyplot: figures are rendered off-screen (CLI, ROS node, CI)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from ..core.composition import iteration_offsets  # noqa: E402
from ..core.environment import Environment, Surface  # noqa: E402
from ..core.result import Trajectory  # noqa: E402
from ..core.transcription import friction_pyramid  # noqa: E402
from ..core.robot import RobotModel  # noqa: E402
from .meshes import interpolate_configurations, posed_triangles, robot_meshes  # noqa: E402

if TYPE_CHECKING:
    from ..core.planner import PlanResult

DPI = 130
SNAPSHOT_COUNT = 7
SNAPSHOT_FACES_PER_LINK = 160
ARROW_M_PER_N = 0.0005  # contact-force arrows: 0.5 m per kN (the robot weighs about 0.9 kN)
SLAB_THICKNESS = 0.03  # m: surfaces are drawn as thin slabs so that edge-on rails stay visible
TILE = 0.3  # m: surface tiles that take part in the depth sort
SURFACE_MARGIN = 0.5  # m: how far around the robot's motion unbounded surfaces are drawn
LIGHT = np.array([0.35, -0.6, 0.75]) / np.linalg.norm([0.35, -0.6, 0.75])
SURFACE_COLORS = ["#b9a98a", "#4f7cac", "#a0522d", "#6a994e", "#8e7dbe", "#c77d4f"]


def ee_colors(names: list[str]) -> dict[str, str]:
    """A fixed colour per end-effector, shared by all figures."""
    palette = plt.get_cmap("tab10").colors
    return {n: matplotlib.colors.to_hex(palette[i % 10]) for i, n in enumerate(names)}


def ee_label(name: str) -> str:
    return name.replace("_", " ")


def ee_abbreviations(names: list[str]) -> dict[str, str]:
    """Short labels: initials ("left_foot" -> "LF") when they tell the end-effectors apart, else the
    first word ("lf_foot", "lh_foot" -> "LF", "LH": a quadruped's legs share their initials)."""
    initials = ["".join(part[0].upper() for part in n.split("_") if part) for n in names]
    if len(set(initials)) == len(names):
        return dict(zip(names, initials))
    first = [n.split("_")[0].upper() for n in names]
    return dict(zip(names, first if len(set(first)) == len(names) else [n.upper() for n in names]))


def _finish(fig: plt.Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def contact_intervals(trajectory: Trajectory, ee: int) -> list[tuple[float, float, int]]:
    """(start, end, surface index) of each stance of end-effector ``ee``.

    The state of node k holds until node k+1, so a stance ends where the next phase's first node is,
    which is the phase boundary of the schedule.
    """
    times, surface = trajectory.times, trajectory.surface[:, ee]
    out: list[tuple[float, float, int]] = []
    k = 0
    while k < len(times) - 1:
        if surface[k] < 0:
            k += 1
            continue
        start = k
        while k < len(times) - 1 and surface[k] == surface[start]:
            k += 1
        out.append((float(times[start]), float(times[k]), int(surface[start])))
    return out


def phase_boundaries(trajectory: Trajectory) -> list[float]:
    return list(np.cumsum([p.duration for p in trajectory.schedule])[:-1])


def plot_gait(trajectory: Trajectory, path: Path) -> Path:
    names = trajectory.end_effectors
    colors = ee_colors(names)
    fig, ax = plt.subplots(figsize=(9, 0.55 * len(names) + 1.4))
    for row, name in enumerate(names):
        y = len(names) - 1 - row  # first end-effector on top
        for start, end, s in contact_intervals(trajectory, row):
            ax.broken_barh([(start, end - start)], (y - 0.35, 0.7), facecolors=colors[name], edgecolor="black",
                           linewidth=0.6)
            label = trajectory.surface_names[s] if 0 <= s < len(trajectory.surface_names) else f"#{s}"
            ax.text((start + end) / 2, y, label, ha="center", va="center", fontsize=8, color="white",
                    fontweight="bold", clip_on=True)
    for t in phase_boundaries(trajectory):
        ax.axvline(t, color="0.5", linestyle=":", linewidth=0.8)
    ax.set_yticks(range(len(names)), [ee_label(n) for n in reversed(names)])
    ax.set_ylim(-0.6, len(names) - 0.4)
    ax.set_xlim(trajectory.times[0], trajectory.times[-1])
    ax.set_xlabel("time [s]")
    ax.set_title("Gait diagram: contact intervals (label = surface touched; dotted = phase boundaries)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return _finish(fig, path)


def plot_base(trajectory: Trajectory, path: Path) -> Path:
    t, q = trajectory.times, trajectory.q
    rpy = np.array([pin.rpy.matrixToRpy(pin.Quaternion(q[k, 3:7]).toRotationMatrix()) for k in range(len(t))])
    rpy = np.degrees(np.unwrap(rpy, axis=0))
    fig, (ax_p, ax_o) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for i, axis in enumerate("xyz"):
        ax_p.plot(t, q[:, i], marker=".", label=axis)
    ax_p.set_ylabel("base position [m]")
    ax_p.set_title("Floating base")
    for i, angle in enumerate(("roll", "pitch", "yaw")):
        ax_o.plot(t, rpy[:, i], marker=".", label=angle)
    ax_o.set_ylabel("base orientation [deg]")
    ax_o.set_xlabel("time [s]")
    for ax in (ax_p, ax_o):
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        for b in phase_boundaries(trajectory):
            ax.axvline(b, color="0.6", linestyle=":", linewidth=0.8)
    fig.tight_layout()
    return _finish(fig, path)


def _surface_for(environment: Environment, trajectory: Trajectory, index: int) -> Surface | None:
    if not 0 <= index < len(trajectory.surface_names):
        return None
    name = trajectory.surface_names[index]
    return next((s for s in environment.surfaces if s.name == name), None)


def friction_margins(trajectory: Trajectory, environment: Environment) -> np.ndarray:
    """(rows of forces, E) margin of each end-effector's forces inside the TO's friction pyramid, in
    newtons: the smallest of f_n and mu f_n - |f_u|, mu f_n - |f_v| over its contact points (NaN when free)."""
    n_rows = trajectory.forces.shape[0]
    out = np.full((n_rows, len(trajectory.end_effectors)), np.nan)
    owner = trajectory.owner()
    for k in range(n_rows):
        for point, e in enumerate(owner):
            surface = _surface_for(environment, trajectory, int(trajectory.surface[k, e]))
            if surface is None:
                continue
            rows = friction_pyramid(trajectory.forces[k, point], surface.normal, surface.axis_u, surface.axis_v,
                                    surface.friction)
            out[k, e] = np.fmin(out[k, e], min(float(rows[0]), *(-float(r) for r in rows[1:])))
    return out


def _control_curve(trajectory: Trajectory, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """Controls as the TO interpolates them: linear between nodes, or held over each interval."""
    if trajectory.control_interpolation == "first_order_hold":
        return trajectory.times, values, "default"
    return trajectory.times, np.append(values, values[-1:], axis=0), "steps-post"


def plot_forces(trajectory: Trajectory, environment: Environment, path: Path) -> Path:
    names = trajectory.end_effectors
    colors = ee_colors(names)
    norms = np.linalg.norm(trajectory.ee_forces(), axis=2)
    margins = friction_margins(trajectory, environment)
    fig, (ax_f, ax_m) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for e, name in enumerate(names):
        times, values, style = _control_curve(trajectory, norms[:, e])
        ax_f.plot(times, values, drawstyle=style, color=colors[name], label=ee_label(name))
        if np.isfinite(margins[:, e]).any():
            times, values, style = _control_curve(trajectory, margins[:, e])
            ax_m.plot(times, values, drawstyle=style, color=colors[name], label=ee_label(name))
    ax_f.set_ylabel("contact force |f| [N]")
    ax_f.set_title("Contact forces")
    ax_m.axhline(0.0, color="red", linestyle="--", linewidth=1, label="cone boundary")
    ax_m.set_ylabel("friction pyramid margin [N]")
    ax_m.set_xlabel("time [s]")
    for ax in (ax_f, ax_m):
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _finish(fig, path)


def plot_torques(trajectory: Trajectory, robot: RobotModel, path: Path) -> Path:
    tau = np.abs(trajectory.tau[:, 6:])  # the first 6 rows are the (unactuated) floating base
    limit = robot.effort_limit[6:]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.isfinite(limit) & (limit > 0), tau / limit, np.nan)
    names = trajectory.joint_names
    fig, ax = plt.subplots(figsize=(9, 0.17 * len(names) + 1.6))
    image = ax.imshow(ratio.T, aspect="auto", cmap="magma", vmin=0.0, vmax=1.0, interpolation="nearest",
                      extent=(trajectory.times[0], trajectory.times[-1], len(names) - 0.5, -0.5))
    ax.set_yticks(range(len(names)), [n.removesuffix("_joint") for n in names], fontsize=7)
    ax.set_xlabel("time [s]")
    ax.set_title(f"Joint torques relative to their limits (worst {np.nanmax(ratio):.0%})")
    fig.colorbar(image, ax=ax, label=r"$|\tau| / \tau_{max}$", fraction=0.04, pad=0.02)
    fig.tight_layout()
    return _finish(fig, path)


def plot_cem(plan: "PlanResult", path: Path) -> Path:
    fig, (ax_b, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    best = np.array([v if v >= 0 else np.nan for v in plan.best_violations_per_iteration], float)
    offsets = iteration_offsets(plan.segments)  # a plan in segments: its searches one after the other
    bounds = sorted(offsets.values()) + [len(best)]
    for start, end in zip(bounds, bounds[1:]):  # each search its own line
        ax_b.plot(np.arange(start + 1, end + 1), best[start:end], marker="o", color="C0")
    for segment, offset in offsets.items():
        if segment > 1:
            for ax in (ax_b, ax_c):
                ax.axvline(offset + 0.5, color="grey", linestyle="--", linewidth=0.8)
            ax_b.annotate(f"segment {segment}", (offset + 0.55, 0.97), xycoords=("data", "axes fraction"),
                          fontsize=8, va="top", color="grey")
    ax_b.set_xlabel("CEM iteration" + (" (the segments' searches in turn)" if len(offsets) > 1 else ""))
    ax_b.set_ylabel("best violations so far [count]")
    ax_b.set_title("Best candidate per iteration")
    ax_b.xaxis.get_major_locator().set_params(integer=True)
    ax_b.yaxis.get_major_locator().set_params(integer=True)
    ax_b.grid(alpha=0.3)
    records = plan.candidates
    width = max((c.index for c in records), default=0) + 1
    x = np.array([offsets.get(c.segment, 0) + c.iteration + 0.6 * ((c.index + 0.5) / width - 0.5) for c in records])
    scored = np.array([c.violations is not None for c in records], bool)
    v = np.array([c.violations if c.violations is not None else -1 for c in records], float)
    top = max(float(v.max()) if len(v) else 0.0, 1.0) + 1.0
    feasible = scored & (v == 0)
    ax_c.scatter(x[scored & ~feasible], v[scored & ~feasible], s=14, color="C0", alpha=0.7, label="scored")
    ax_c.scatter(x[feasible], v[feasible], s=30, color="green", marker="*", label="feasible")
    ax_c.scatter(x[~scored], np.full((~scored).sum(), top), s=24, color="red", marker="x",
                 label="failed evaluation")
    ax_c.set_xlabel("CEM iteration (candidates spread within)")
    ax_c.set_ylabel("violations [count]")
    ax_c.set_title(f"{len(records)} evaluated candidates")
    ax_c.xaxis.get_major_locator().set_params(integer=True)
    ax_c.legend(loc="best", fontsize=8)
    ax_c.grid(alpha=0.3)
    fig.tight_layout()
    return _finish(fig, path)


# --- snapshots ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class View:
    label: str
    azimuth_deg: float  # of the camera position around z, 0 = on +x
    elevation_deg: float
    axes: bool  # show metric axes (only meaningful for views along a world axis)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, towards camera) unit vectors of the orthographic camera."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        right = np.array([-math.sin(az), math.cos(az), 0.0])
        return right, np.cross(back, right), back


VIEWS = (View("side view (from the right)", -90.0, 0.0, True), View("oblique view", -35.0, 22.0, False))


def motion_points(trajectory: Trajectory, robot: RobotModel) -> np.ndarray:
    """The base and end-effector positions at every node: what drawn surfaces must extend around."""
    data = robot.model.createData()
    frames = [robot.model.getFrameId(f) for f in robot.contact_frames]
    points = []
    for q in trajectory.q:
        pin.framesForwardKinematics(robot.model, data, q)
        points += [q[:3]] + [data.oMf[f].translation.copy() for f in frames]
    return np.array(points)


def _surface_extent(surface: Surface, points: np.ndarray) -> tuple[float, float, float, float]:
    """The part of a (possibly huge) surface near the robot's motion: (u0, u1, v0, v1) in its own axes."""
    local = (points - surface.origin) @ np.stack([surface.axis_u, surface.axis_v]).T
    u0, v0 = local.min(axis=0) - SURFACE_MARGIN
    u1, v1 = local.max(axis=0) + SURFACE_MARGIN
    hu, hv = surface.half_length_u, surface.half_length_v
    return max(u0, -hu), min(u1, hu), max(v0, -hv), min(v1, hv)


def surface_quads(surface: Surface, points: np.ndarray, slab: bool = True) -> np.ndarray:
    """Faces (n, 4, 3) of the surface cut into tiles for depth sorting; with ``slab``, as a thin slab under
    its free side (so that a rail seen edge-on is still a visible bar)."""
    u0, u1, v0, v1 = _surface_extent(surface, points)
    if u0 >= u1 or v0 >= v1:
        return np.zeros((0, 4, 3))
    us = np.linspace(u0, u1, max(1, math.ceil((u1 - u0) / TILE)) + 1)
    vs = np.linspace(v0, v1, max(1, math.ceil((v1 - v0) / TILE)) + 1)
    down = -max(surface.thickness, SLAB_THICKNESS) * surface.normal  # solids at their own depth
    quads = []
    for a, b in zip(us[:-1], us[1:]):
        for c, d in zip(vs[:-1], vs[1:]):
            top = np.array([surface.origin + u * surface.axis_u + v * surface.axis_v
                            for u, v in ((a, c), (b, c), (b, d), (a, d))])
            quads.append(top)
            if not slab:
                continue
            quads.append(top + down)
            for i in range(4):  # side walls of the slab
                j = (i + 1) % 4
                quads.append(np.array([top[i], top[j], top[j] + down, top[i] + down]))
    return np.array(quads)


def _shade(faces: np.ndarray, colors: np.ndarray) -> np.ndarray:
    normals = np.cross(faces[:, 1] - faces[:, 0], faces[:, 2] - faces[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    light = 0.35 + 0.65 * np.abs(normals @ LIGHT)  # two-sided: decimated meshes have no reliable winding
    return np.clip(colors * light[:, None], 0.0, 1.0)


@dataclass
class Scene:
    """What one snapshot draws: world triangles with colours, surfaces, contact-force arrows."""
    triangles: np.ndarray  # (m, 3, 3)
    colors: np.ndarray  # (m, 3)
    surfaces: list[tuple[Surface, np.ndarray, np.ndarray, str, bool]]  # surface, top tiles, slab tiles,
    # colour, robot entirely on its free side
    arrows: list[tuple[np.ndarray, np.ndarray, str]]  # (contact point, force [N], colour)


def _draw_scene(ax: plt.Axes, scene: Scene, view: View, centre: np.ndarray, half_w: float, half_h: float) -> None:
    right, up, back = view.basis()
    project = np.stack([right, up]).T
    # A surface with the robot and the camera on its free side (the floor) can hide nothing of the robot:
    # its top is drawn first. Others (rails seen from the side, walls) go as slabs into the depth sort.
    polys, depth, face, edge = [], [], [], []
    sorted_faces = [(scene.triangles, _shade(scene.triangles, scene.colors), 1.0)]
    for surface, top, slab, color, robot_above in scene.surfaces:
        if robot_above and float(surface.normal @ back) > 0:
            order = np.argsort(top.mean(axis=1) @ back)
            shaded = _shade(top, np.tile(matplotlib.colors.to_rgb(color), (len(top), 1)))
            ax.add_collection(PolyCollection(top[order] @ project, facecolors=np.c_[shaded[order], np.full(
                len(top), 0.35)], edgecolors=(0, 0, 0, 0.12), linewidths=0.4, zorder=1))
        else:
            sorted_faces.append((slab, _shade(slab, np.tile(matplotlib.colors.to_rgb(color), (len(slab), 1))),
                                 0.45))
    for faces, shaded, alpha in sorted_faces:
        for f, c in zip(faces, shaded):
            polys.append(f @ project)
            depth.append(float(f.mean(axis=0) @ back))
            face.append((*c, alpha))
            edge.append((*c, alpha) if alpha == 1.0 else (0, 0, 0, 0.15))
    order = np.argsort(depth)
    ax.add_collection(PolyCollection([polys[i] for i in order], facecolors=[face[i] for i in order],
                                     edgecolors=[edge[i] for i in order], linewidths=0.3, zorder=2))
    for point, force, color in scene.arrows:
        start = point @ project
        delta = (force * ARROW_M_PER_N) @ project
        length = float(np.linalg.norm(delta))
        if length > 1e-3:  # in data units, so that short arrows get proportionally short heads
            ax.arrow(*start, *delta, width=0.01, head_width=0.04, head_length=min(0.05, 0.5 * length),
                     length_includes_head=True, color=color, zorder=4)
        ax.plot(*start, "o", color=color, markersize=3, zorder=4)
    ax.set_xlim(centre[0] - half_w, centre[0] + half_w)
    ax.set_ylim(centre[1] - half_h, centre[1] + half_h)
    ax.set_aspect("equal")


def _scenes(trajectory: Trajectory, environment: Environment, robot: RobotModel,
            instants: np.ndarray) -> list[Scene]:
    meshes = robot_meshes(robot, SNAPSHOT_FACES_PER_LINK)
    configurations = interpolate_configurations(robot, trajectory.times, trajectory.q, instants)
    colors = ee_colors(trajectory.end_effectors)
    frames = [robot.model.getFrameId(f) for f in robot.contact_frames]
    data = robot.model.createData()
    reach = motion_points(trajectory, robot)
    totals = trajectory.ee_forces()
    scenes = []
    for t, q in zip(instants, configurations):
        triangles, tri_colors = posed_triangles(robot, meshes, q)
        pin.framesForwardKinematics(robot.model, data, q)
        k = int(np.clip(np.searchsorted(trajectory.times, t, side="right") - 1, 0, len(trajectory.forces) - 1))
        arrows = [(data.oMf[frames[e]].translation.copy(), totals[k, e], colors[name])
                  for e, name in enumerate(trajectory.end_effectors)
                  if trajectory.contact[k, e] and np.linalg.norm(totals[k, e]) > 1.0]
        scenes.append(Scene(triangles, tri_colors, [], arrows))
    for i, s in enumerate(environment.surfaces):
        top, slab = surface_quads(s, reach, slab=False), surface_quads(s, reach)
        for scene in scenes:
            # Tolerant: a foot's visual mesh may dip a few centimetres below its sole frame.
            above = bool(np.all((scene.triangles.reshape(-1, 3) - s.origin) @ s.normal > -0.06))
            scene.surfaces.append((s, top, slab, SURFACE_COLORS[i % len(SURFACE_COLORS)], above))
    return scenes


def _contacts_at(trajectory: Trajectory, t: float) -> str:
    k = int(np.clip(np.searchsorted(trajectory.times, t, side="right") - 1, 0, len(trajectory.times) - 1))
    short = ee_abbreviations(trajectory.end_effectors)
    names = [short[n] for e, n in enumerate(trajectory.end_effectors) if trajectory.contact[k, e]]
    return " ".join(names) or "flight"


def plot_snapshots(trajectory: Trajectory, environment: Environment, robot: RobotModel, path: Path,
                   count: int = SNAPSHOT_COUNT) -> Path:
    instants = np.linspace(trajectory.times[0], trajectory.times[-1], count)
    scenes = _scenes(trajectory, environment, robot, instants)
    fig, axes = plt.subplots(len(VIEWS), count, figsize=(2.1 * count, 3.5 * len(VIEWS)), squeeze=False,
                             gridspec_kw={"hspace": 0.25, "wspace": 0.08})
    for row, view in enumerate(VIEWS):
        right, up, back = view.basis()
        project = np.stack([right, up]).T
        # One window per row: horizontally centred on each snapshot's robot, vertically shared (so that
        # heights compare across a row); wide enough for the largest robot extent.
        boxes = [(s.triangles.reshape(-1, 3) @ project) for s in scenes]
        half_w = max(float(np.ptp(b[:, 0])) for b in boxes) / 2 + 0.25
        low = min(float(b[:, 1].min()) for b in boxes)
        high = max(float(b[:, 1].max()) for b in boxes)
        half_h = (high - low) / 2 + 0.2
        for col, (scene, t) in enumerate(zip(scenes, instants)):
            ax = axes[row, col]
            b = boxes[col]
            centre = np.array([(b[:, 0].min() + b[:, 0].max()) / 2, (low + high) / 2])
            _draw_scene(ax, scene, view, centre, half_w, half_h)
            if row == 0:
                ax.set_title(f"t = {t:.2f} s\n{_contacts_at(trajectory, t)}", fontsize=9)
            if view.axes:
                ax.tick_params(labelsize=7)
                ax.set_xlabel("x [m]", fontsize=8)
                if col == 0:
                    ax.set_ylabel(f"{view.label}\nz [m]", fontsize=9)
                else:
                    ax.set_yticklabels([])
            else:
                ax.set_xticks([])
                ax.set_yticks([])
                if col == 0:
                    ax.set_ylabel(view.label, fontsize=9)
    colors = ee_colors(trajectory.end_effectors)
    short = ee_abbreviations(trajectory.end_effectors)
    handles = [Patch(color=colors[n], label=f"{ee_label(n)} ({short[n]}) force")
               for e, n in enumerate(trajectory.end_effectors) if trajectory.contact[:, e].any()]
    handles += [Patch(color=SURFACE_COLORS[i % len(SURFACE_COLORS)], alpha=0.5, label=s.name)
                for i, s in enumerate(environment.surfaces)]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 7), fontsize=8, frameon=False,
               title=f"contact-force arrows: {ARROW_M_PER_N * 1000:.1f} m per kN", title_fontsize=8)
    fig.suptitle("Robot snapshots", fontsize=11)
    fig.subplots_adjust(left=0.06, right=0.99, top=0.88, bottom=0.1)
    return _finish(fig, path)


def render_figures(trajectory: Trajectory, environment: Environment, robot: RobotModel, out_dir: Path,
                   plan: "PlanResult | None" = None) -> list[Path]:
    """Write gait, snapshots, base, forces, torques (and cem when ``plan`` is given) PNGs into ``out_dir``."""
    if trajectory.q.shape[1] != robot.model.nq:
        raise ValueError(f"trajectory has nq = {trajectory.q.shape[1]} but robot {robot.name!r} has "
                         f"nq = {robot.model.nq}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [plot_gait(trajectory, out / "gait.png"),
             plot_snapshots(trajectory, environment, robot, out / "snapshots.png"),
             plot_base(trajectory, out / "base.png"),
             plot_forces(trajectory, environment, out / "forces.png"),
             plot_torques(trajectory, robot, out / "torques.png")]
    if plan is not None:
        paths.append(plot_cem(plan, out / "cem.png"))
    return paths
