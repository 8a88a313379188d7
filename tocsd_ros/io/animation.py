"""A self-contained HTML animation of a trajectory (no server, no network, no third-party JavaScript).

Python does the kinematics: per frame (<= 30 fps of plan time) the world placement of every joint that
carries a visual mesh, the skeleton segments and the contact forces, all embedded as JSON. The page's
own small script poses the decimated link meshes, depth-sorts their triangles and fills them on a 2D
canvas with an orthographic camera the user can rotate (drag) and zoom (wheel).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..core.environment import Environment
from ..core.result import Trajectory
from ..core.robot import RobotModel
from .figures import (ARROW_M_PER_N, SURFACE_COLORS, ee_abbreviations, ee_colors, motion_points,
                      surface_quads)
from .meshes import interpolate_configurations, robot_meshes

MAX_FPS = 30.0
FACES_PER_LINK = 90
DECIMALS = 4  # 0.1 mm: plenty for drawing, keeps the embedded JSON small


def _round(values: np.ndarray) -> list:
    return np.round(np.asarray(values, float), DECIMALS).tolist()


def animation_data(trajectory: Trajectory, environment: Environment, robot: RobotModel) -> dict:
    """Everything the page draws, as JSON-serialisable lists."""
    model = robot.model
    duration = float(trajectory.times[-1] - trajectory.times[0])
    count = max(2, int(math.ceil(duration * MAX_FPS)) + 1)
    times = np.linspace(trajectory.times[0], trajectory.times[-1], count)
    configurations = interpolate_configurations(robot, trajectory.times, trajectory.q, times)

    meshes = robot_meshes(robot, FACES_PER_LINK)
    joints = sorted({m.joint for m in meshes})
    slot = {j: i for i, j in enumerate(joints)}
    mesh_data = []
    for m in meshes:  # vertices moved into the parent joint frame: only joint placements vary per frame
        local = m.vertices @ m.placement.rotation.T + m.placement.translation
        mesh_data.append({"joint": slot[m.joint], "v": _round(local.ravel()), "f": m.faces.ravel().tolist(),
                          "c": [round(c, 3) for c in m.color]})

    colors = ee_colors(trajectory.end_effectors)
    short = ee_abbreviations(trajectory.end_effectors)
    frames = [model.getFrameId(f) for f in robot.contact_frames]
    data = model.createData()
    totals = trajectory.ee_forces()
    poses, segments, forces, contacts = [], [], [], []
    for t, q in zip(times, configurations):
        pin.framesForwardKinematics(model, data, q)
        pose = []
        for j in joints:
            pose += [*data.oMi[j].rotation.ravel(), *data.oMi[j].translation]
        poses.append(_round(pose))
        seg = []
        for j in range(2, model.njoints):  # joint 1 is the floating base: segments start at its children
            seg += [*data.oMi[model.parents[j]].translation, *data.oMi[j].translation]
        segments.append(_round(seg))
        k = int(np.clip(np.searchsorted(trajectory.times, t, side="right") - 1, 0, len(trajectory.forces) - 1))
        arrows = []
        for e in range(len(trajectory.end_effectors)):
            if trajectory.contact[k, e]:
                arrows += [*data.oMf[frames[e]].translation, *(totals[k, e] * ARROW_M_PER_N), e]
        forces.append(_round(arrows))
        contacts.append(" ".join(short[n] for e, n in enumerate(trajectory.end_effectors)
                                 if trajectory.contact[k, e]) or "flight")

    reach = motion_points(trajectory, robot)
    surfaces = []
    for i, s in enumerate(environment.surfaces):
        surfaces.append({"name": s.name, "color": SURFACE_COLORS[i % len(SURFACE_COLORS)],
                         "normal": _round(s.normal), "origin": _round(s.origin),
                         "top": _round(surface_quads(s, reach, slab=False).ravel()),
                         "slab": _round(surface_quads(s, reach).ravel())})
    return {"times": _round(times), "duration": duration, "base": _round(configurations[:, :3]),
            "meshes": mesh_data, "poses": poses, "segments": segments, "forces": forces, "contacts": contacts,
            "surfaces": surfaces,
            "end_effectors": [{"name": n, "color": colors[n]} for n in trajectory.end_effectors],
            "arrow_m_per_kn": ARROW_M_PER_N * 1000, "centre": _round(reach.mean(axis=0)),
            "extent": float(np.ptp(reach, axis=0).max()) + 2.0}


PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>__TITLE__</title>
<style>
  body { font-family: sans-serif; margin: 0; background: #f4f4f4; color: #222; }
  #bar { display: flex; gap: 12px; align-items: center; padding: 8px 12px; background: #fff;
         border-bottom: 1px solid #ccc; flex-wrap: wrap; }
  #slider { flex: 1; min-width: 200px; }
  #time { font-variant-numeric: tabular-nums; min-width: 150px; }
  #legend span { margin-right: 10px; }
  canvas { display: block; background: #fff; cursor: grab; }
  .hint { color: #777; font-size: 12px; }
</style>
</head>
<body>
<div id="bar">
  <button id="play">Pause</button>
  <input id="slider" type="range" min="0" value="0" step="1">
  <span id="time">t = 0.000 s</span>
  <span id="contacts"></span>
  <label>speed <select id="speed"><option>0.25</option><option>0.5</option><option selected>1</option>
    <option>2</option></select></label>
  <label><input id="skeleton" type="checkbox"> skeleton</label>
  <label><input id="follow" type="checkbox" checked> follow</label>
  <span id="legend"></span>
  <span class="hint">drag: rotate, wheel: zoom</span>
</div>
<canvas id="view"></canvas>
<script id="tocsd-data" type="application/json">__DATA__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("tocsd-data").textContent);
const canvas = document.getElementById("view"), ctx = canvas.getContext("2d");
const slider = document.getElementById("slider"), playButton = document.getElementById("play");
const timeLabel = document.getElementById("time"), contactLabel = document.getElementById("contacts");
const nFrames = D.times.length;
slider.max = nFrames - 1;
const cam = { az: -0.6, el: 0.3, scale: 1 };
const light = norm([0.35, -0.6, 0.75]);
let frame = 0, playing = true, playTime = 0, last = null;

function norm(a) { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function hexRgb(h) { return [1, 3, 5].map(i => parseInt(h.substr(i, 2), 16) / 255); }
function rgba(c, k, a) {
  return "rgba(" + c.map(x => Math.round(255 * Math.min(1, x * k))).join(",") + "," + a + ")";
}

function resize() {
  canvas.width = window.innerWidth;
  canvas.height = Math.max(300, window.innerHeight - document.getElementById("bar").offsetHeight);
  cam.scale = Math.min(canvas.width, canvas.height) / Math.max(2.2, 0.75 * D.extent);
}

function basis() {  // right, up, towards-camera unit vectors of the orthographic camera
  const ca = Math.cos(cam.az), sa = Math.sin(cam.az), ce = Math.cos(cam.el), se = Math.sin(cam.el);
  const back = [ce * ca, ce * sa, se], right = [-sa, ca, 0];
  const up = [back[1] * right[2] - back[2] * right[1], back[2] * right[0] - back[0] * right[2],
              back[0] * right[1] - back[1] * right[0]];
  return { right, up, back };
}

function target(f) {  // the camera looks at the robot (follow) or at the middle of the motion
  const c = document.getElementById("follow").checked ? D.base[f] : D.centre;
  return [c[0], c[1], D.centre[2] + 0.3];  // centre holds feet and base: lift it to mid-body
}

function posedTriangles(f, out) {
  const pose = D.poses[f];
  for (const m of D.meshes) {
    const o = m.joint * 12, R = pose.slice(o, o + 9), t = pose.slice(o + 9, o + 12), v = m.v;
    const w = new Array(v.length);
    for (let i = 0; i < v.length; i += 3) {
      w[i] = R[0] * v[i] + R[1] * v[i + 1] + R[2] * v[i + 2] + t[0];
      w[i + 1] = R[3] * v[i] + R[4] * v[i + 1] + R[5] * v[i + 2] + t[1];
      w[i + 2] = R[6] * v[i] + R[7] * v[i + 1] + R[8] * v[i + 2] + t[2];
    }
    for (let i = 0; i < m.f.length; i += 3) {
      const a = 3 * m.f[i], b = 3 * m.f[i + 1], c = 3 * m.f[i + 2];
      out.push({ pts: [[w[a], w[a + 1], w[a + 2]], [w[b], w[b + 1], w[b + 2]], [w[c], w[c + 1], w[c + 2]]],
                 color: m.c, alpha: 1 });
    }
  }
  return out;
}

function quads(flat, color, alpha, out) {
  for (let i = 0; i < flat.length; i += 12) {
    const pts = [];
    for (let j = 0; j < 12; j += 3) pts.push([flat[i + j], flat[i + j + 1], flat[i + j + 2]]);
    out.push({ pts, color, alpha });
  }
  return out;
}

function shade(pts) {
  const u = [0, 1, 2].map(i => pts[1][i] - pts[0][i]), v = [0, 1, 2].map(i => pts[2][i] - pts[0][i]);
  const n = norm([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]);
  return 0.35 + 0.65 * Math.abs(dot(n, light));
}

function draw() {
  const { right, up, back } = basis(), c = target(frame), W = canvas.width, H = canvas.height;
  const px = p => [W / 2 + cam.scale * (dot(p, right) - dot(c, right)),
                   H / 2 - cam.scale * (dot(p, up) - dot(c, up))];
  ctx.clearRect(0, 0, W, H);
  const faces = posedTriangles(frame, []);
  for (const s of D.surfaces) {  // the floor under the robot, seen from above, cannot hide it: draw it first
    let lowest = Infinity;
    const offset = dot(s.origin, s.normal);
    for (const f of faces) for (const p of f.pts) lowest = Math.min(lowest, dot(p, s.normal) - offset);
    const color = hexRgb(s.color);
    if (lowest > -0.06 && dot(s.normal, back) > 0) {
      for (const f of quads(s.top, color, 0.35, [])) fill(f, px, "rgba(0,0,0,0.12)");
    } else {
      quads(s.slab, color, 0.45, faces);
    }
  }
  for (const f of faces) f.depth = (dot(f.pts[0], back) + dot(f.pts[1], back) + dot(f.pts[2], back)) / 3;
  faces.sort((a, b) => a.depth - b.depth);
  for (const f of faces) fill(f, px, f.alpha < 1 ? "rgba(0,0,0,0.15)" : null);
  if (document.getElementById("skeleton").checked) {
    const s = D.segments[frame];
    ctx.strokeStyle = "#d00"; ctx.lineWidth = 2;
    for (let i = 0; i < s.length; i += 6) {
      const a = px(s.slice(i, i + 3)), b = px(s.slice(i + 3, i + 6));
      ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
    }
  }
  const fs = D.forces[frame];
  for (let i = 0; i < fs.length; i += 7) {
    const a = fs.slice(i, i + 3), tip = [a[0] + fs[i + 3], a[1] + fs[i + 4], a[2] + fs[i + 5]];
    arrow(px(a), px(tip), D.end_effectors[fs[i + 6]].color);
  }
  slider.value = frame;
  timeLabel.textContent = "t = " + D.times[frame].toFixed(3) + " s / " + D.duration.toFixed(3) + " s";
  contactLabel.textContent = "contacts: " + D.contacts[frame];
  canvas.dataset.frame = frame;
  canvas.dataset.triangles = faces.length;
  document.body.setAttribute("data-tocsd-drawn", "frames=" + nFrames);
}

function fill(f, px, edge) {
  const k = shade(f.pts), p = f.pts.map(px);
  ctx.beginPath(); ctx.moveTo(p[0][0], p[0][1]);
  for (let i = 1; i < p.length; i++) ctx.lineTo(p[i][0], p[i][1]);
  ctx.closePath();
  ctx.fillStyle = rgba(f.color, k, f.alpha); ctx.fill();
  ctx.strokeStyle = edge || ctx.fillStyle; ctx.lineWidth = edge ? 0.5 : 0.7; ctx.stroke();
}

function arrow(a, b, color) {
  const dx = b[0] - a[0], dy = b[1] - a[1], L = Math.hypot(dx, dy);
  if (L < 1) return;
  const h = Math.min(12, 0.4 * L), ux = dx / L, uy = dy / L;
  ctx.strokeStyle = ctx.fillStyle = color; ctx.lineWidth = 3;
  ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0] - ux * h, b[1] - uy * h); ctx.stroke();
  ctx.beginPath(); ctx.moveTo(b[0], b[1]);
  ctx.lineTo(b[0] - ux * h - uy * h * 0.5, b[1] - uy * h + ux * h * 0.5);
  ctx.lineTo(b[0] - ux * h + uy * h * 0.5, b[1] - uy * h - ux * h * 0.5);
  ctx.closePath(); ctx.fill();
}

function tick(now) {
  if (playing && last !== null) {
    playTime += (now - last) / 1000 * parseFloat(document.getElementById("speed").value);
    if (playTime > D.duration) playTime = 0;
    const t = D.times[0] + playTime;
    let f = 0;
    while (f < nFrames - 1 && D.times[f + 1] <= t) f++;
    if (f !== frame) { frame = f; draw(); }
  }
  last = now;
  requestAnimationFrame(tick);
}

playButton.onclick = () => { playing = !playing; playButton.textContent = playing ? "Pause" : "Play"; };
slider.oninput = () => {
  frame = parseInt(slider.value, 10); playTime = D.times[frame] - D.times[0];
  playing = false; playButton.textContent = "Play"; draw();
};
for (const id of ["skeleton", "follow"]) document.getElementById(id).onchange = draw;
let drag = null;
canvas.onmousedown = e => { drag = [e.clientX, e.clientY]; };
window.onmouseup = () => { drag = null; };
window.onmousemove = e => {
  if (!drag) return;
  cam.az -= (e.clientX - drag[0]) * 0.01;
  cam.el = Math.max(-1.5, Math.min(1.5, cam.el + (e.clientY - drag[1]) * 0.01));
  drag = [e.clientX, e.clientY]; draw();
};
canvas.onwheel = e => { e.preventDefault(); cam.scale *= Math.exp(-e.deltaY * 0.001); draw(); };
window.onresize = () => { resize(); draw(); };
document.getElementById("legend").innerHTML = D.end_effectors.map(e =>
  '<span style="color:' + e.color + '">&#9632; ' + e.name.replace(/_/g, " ") + "</span>").join("") +
  '<span class="hint">force arrows: ' + D.arrow_m_per_kn.toFixed(1) + " m per kN</span>";
resize();
draw();  // synchronously, so that a headless load already has a drawn frame
requestAnimationFrame(tick);
</script>
</body>
</html>
"""


def write_html_animation(trajectory: Trajectory, environment: Environment, robot: RobotModel,
                         path: Path) -> Path:
    """Write the animation page to ``path`` (parent directories created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = json.dumps(animation_data(trajectory, environment, robot), separators=(",", ":"))
    payload = payload.replace("</", "<\\/")  # the JSON sits inside a <script> element
    title = f"tocsd_ros: {robot.name} on {environment.preset or 'custom'} ({trajectory.duration:.2f} s)"
    path.write_text(PAGE.replace("__TITLE__", title).replace("__DATA__", payload), encoding="utf-8")
    return path
