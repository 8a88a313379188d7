"""Every robot of config/robots: its description loads, presets work by surface kind, requests select it,
it is drawn with its own meshes, and a short plan on flat ground is feasible and physical.

The CasADi dynamics of every robot are compared with Pinocchio in test_dynamics.py (parametrised over
the same descriptions). The short plans run with interpreted derivatives: nothing is compiled, so a
fresh machine pays about 10 s (Go2, Solo-12) and 30 s (G1) per robot instead of minutes of gcc.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from test_trajopt import assert_physical
from tocsd_ros.core import trajopt
from tocsd_ros.core.environment import make_environment, make_surface
from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.params import TaskGoal, TrajOptSettings, load_scenario, scenario_for
from tocsd_ros.core.planner import fixed_phases, request_for_scenario, usable_codes
from tocsd_ros.core.robot import default_robot, known_robots, load_robot
from tocsd_ros.core.schedule import contact_codes, make_phase
from tocsd_ros.core.verify import physics_check
from tocsd_ros.io.animation import FACES_PER_LINK, animation_data
from tocsd_ros.io.figures import ee_abbreviations
from tocsd_ros.io.meshes import posed_triangles, robot_meshes
from tocsd_ros.io.render import load_trajectory_files, robot_of, save_trajectory_files

# nq, nv, mass [kg], end-effectors in bit order, top of the drawn robot (60-triangle links) [m]
EXPECTED = {
    "talos": (39, 38, 90.272, ["left_foot", "right_foot", "left_hand", "right_hand"], 1.692),
    "talos_line_feet": (39, 38, 90.272, ["left_foot", "right_foot", "left_hand", "right_hand"], 1.692),
    "g1": (36, 35, 33.341, ["left_foot", "right_foot", "left_hand", "right_hand"], 1.286),
    "go2": (19, 18, 16.085, ["lf_foot", "rf_foot", "lh_foot", "rh_foot"], 0.424),
    "solo12": (19, 18, 2.500, ["lf_foot", "rf_foot", "lh_foot", "rh_foot"], 0.262),
}
NEW_ROBOTS = ["g1", "go2", "solo12"]
INTERPRETED = TrajOptSettings(compile_derivatives=False)


def test_every_description_is_tested() -> None:
    assert known_robots() == sorted(EXPECTED)
    assert default_robot() == "talos"  # config/planner.yaml, the one place that names it


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_description_loads(name: str) -> None:
    robot = load_robot(name)
    nq, nv, mass, ee, _ = EXPECTED[name]
    assert (robot.model.nq, robot.model.nv) == (nq, nv)
    assert robot.mass == pytest.approx(mass, abs=1e-3)
    assert robot.ee_names == ee and [e.bit for e in robot.end_effectors] == list(range(len(ee)))
    # the soles of talos_line_feet are line contacts (two forces each), every other end-effector a point
    lines = {"talos_line_feet": ["left_foot", "right_foot"]}.get(name, [])
    assert [e.name for e in robot.end_effectors if e.contact == "line"] == lines
    assert len(robot.contact_points) == len(ee) + len(lines)
    q = robot.reference_q
    assert np.all(q[7:] >= robot.q_lower[7:]) and np.all(q[7:] <= robot.q_upper[7:])
    assert np.linalg.norm(q[3:7]) == pytest.approx(1.0)
    # the end-effectors that stand on the ground do so in the reference posture, at z = 0
    standing = [i for i, e in enumerate(robot.end_effectors) if "ground" in e.surface_kinds]
    heights = [robot.frame_placements(q)[i].translation[2] for i in standing]
    assert len(standing) in (2, 4) and np.abs(heights).max() < 1e-4
    # the centre of mass is above the support: inside the feet's bounding box in x and y
    com = pin.centerOfMass(robot.model, robot.model.createData(), q)
    feet = np.array([robot.frame_placements(q)[i].translation for i in standing])
    assert np.all(com[:2] >= feet[:, :2].min(axis=0) - 0.02) and np.all(com[:2] <= feet[:, :2].max(axis=0) + 0.02)
    # joints keep finite, positive limits (placeholders overridden in the description where needed)
    for limit in (robot.effort_limit[6:], robot.v_limit[6:]):
        assert np.all(np.isfinite(limit)) and np.all(limit > 0)


def test_limit_overrides_replace_urdf_placeholders() -> None:
    solo = load_robot("solo12")  # its URDF says 1000 N m, 1000 rad/s, +-10 rad
    assert np.all(solo.effort_limit[6:] == 2.7) and np.all(solo.v_limit[6:] == 25.0)
    haa = [solo.model.joints[solo.model.getJointId(n)].idx_q for n in solo.joint_names if n.endswith("_HAA")]
    assert solo.q_lower[haa].tolist() == [-1.2] * 4 and solo.q_upper[haa].tolist() == [1.2] * 4
    assert load_robot("go2").effort_limit[6:9].tolist() == [23.7, 23.7, 45.43]  # as in the URDF


def test_added_contact_frames_sit_where_described() -> None:
    g1 = load_robot("g1")
    data = g1.model.createData()
    pin.framesForwardKinematics(g1.model, data, g1.reference_q)
    ankle = data.oMf[g1.model.getFrameId("left_ankle_roll_link")]
    sole = data.oMf[g1.model.getFrameId("left_sole")]
    assert np.allclose(ankle.actInv(sole).translation, [0.038, 0.0, -0.0354], atol=1e-12)


def test_a_line_contact_has_two_points_along_its_axis() -> None:
    talos = load_robot("talos_line_feet")
    foot = talos.end_effector("right_foot")
    assert [p.frame for p in foot.points] == ["right_sole_link_plus", "right_sole_link_minus"]
    assert [p.along for p in foot.points] == [-1, 0]  # the second point's motion along x is implied
    data = talos.model.createData()
    pin.framesForwardKinematics(talos.model, data, talos.reference_q)
    sole = data.oMf[talos.model.getFrameId("right_sole_link")]
    for point, x in zip(foot.points, (0.08, -0.08)):
        assert np.allclose(sole.actInv(data.oMf[talos.model.getFrameId(point.frame)]).homogeneous,
                           pin.SE3(np.eye(3), np.array([x, 0.0, 0.0])).homogeneous, atol=1e-12)
    assert talos.point_owner.tolist() == [0, 0, 1, 1, 2, 3]
    assert talos.body_names[:6] == ["left_foot_plus", "left_foot_minus", "right_foot_plus", "right_foot_minus",
                                    "left_hand", "right_hand"]


@pytest.mark.parametrize("name, roots", [
    ("talos", ["leg_left_1_joint", "leg_right_1_joint", "arm_left_1_joint", "arm_right_1_joint"]),
    ("go2", ["FL_hip_joint", "FR_hip_joint", "RL_hip_joint", "RR_hip_joint"])])
def test_limb_roots_are_the_first_joints_no_other_limb_shares(name: str, roots: list[str]) -> None:
    """Talos's hands share the torso joints: their roots are the shoulders."""
    robot = load_robot(name)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.reference_q)
    expected = [data.oMi[robot.model.getJointId(j)].translation for j in roots]
    assert np.allclose(robot.reference_limb_roots, expected)
    # limb lengths, joint to joint to the contact frame: Talos's legs 0.812 m hip to sole, arms 0.776 m
    assert robot.limb_lengths == pytest.approx({"talos": [0.812] * 2 + [0.776] * 2, "go2": [0.54] * 4}[name],
                                               abs=1e-3)


def test_force_capacity_is_where_the_first_joint_reaches_its_limit() -> None:
    talos = load_robot("talos")
    q = talos.reference_q
    up, inward = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])
    capacity = talos.force_capacity(q, {0: up, 2: inward})
    data = talos.model.createData()
    pin.computeJointJacobians(talos.model, data, q)
    pin.updateFramePlacements(talos.model, data)
    for i, direction in ((0, up), (2, inward)):
        jac = pin.getFrameJacobian(talos.model, data, talos.model.getFrameId(talos.contact_frames[i]),
                                   pin.LOCAL_WORLD_ALIGNED)[:3, 6:]
        ratio = np.abs(jac.T @ (capacity[i] * direction)) / talos.effort_limit[6:]
        assert ratio.max() == pytest.approx(1.0)  # one joint exactly at its limit, none beyond
    # a Talos shoulder (22.3 N m) lets a hand push sideways with a few per cent of the body weight; a
    # stretched leg holds the whole weight upwards through its joint axes (the knee is straight)
    weight = talos.mass * talos.gravity
    assert 0.02 < capacity[2] / weight < 0.15 and capacity[0] / weight > 2.0


GO2 = {"urdf": "robots/go2_description/urdf/go2.urdf", "reference_posture": {"base": [0, 0, 0.3, 0, 0, 0, 1]},
       "end_effectors": [{"name": "lf_foot", "frame": "FL_foot"}]}


@pytest.mark.parametrize("change, message", [
    ({"reference_posture": {"base": [0, 0, 0.3, 0, 0, 0, 1], "joints": {"knee": 1.0}}},
     r"reference_posture names unknown joint 'knee'; joints: \['FL_calf_joint'"),
    ({"reference_posture": "standing"}, "names an SRDF state but the description has no srdf"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "FL_foot", "contact": "plane"}]},
     r"contact 'plane'; supported \['point', 'line'\]"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "FL_foot", "contact": "line"}]},
     r"'lf_foot': a line contact needs line: \{axis: x or y, half_length: metres > 0\}, got None"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "FL_foot", "contact": "line",
                         "line": {"axis": "z", "half_length": 0.05}}]}, "a line contact needs line"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "FL_foot", "contact": "line",
                         "line": {"axis": "x", "half_length": 0.0}}]}, r"line.half_length must be > 0 m, got 0.0"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "FL_foot", "line": {"axis": "x", "half_length": 0.05}}]},
     "'line' is for contact: line only"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "toe", "parent": "FL_toe"}]}, "parent frame 'FL_toe'"),
    ({"end_effectors": [{"name": "lf_foot", "frame": "paw"}]}, "frame 'paw' not in the URDF"),
    ({"end_effectors": []}, "end_effectors is empty"),
    ({"extends": "atlas"}, r"extends = 'atlas': must name another known robot, one of \['"),
    ({"limits": {"effort": {"*_wheel": 3.0}}}, r"pattern '\*_wheel' matches no joint"),
    ({"limits": {"torque": {}}}, r"unknown kinds \['torque'\]; allowed \['effort', 'velocity', 'position'\]"),
    ({"meshes": "dae"}, r"meshes = 'dae'; allowed \['visual', 'collision'\]"),
    ({"max_jump_height": -0.1}, r"max_jump_height = -0.1: must be a height in metres > 0 \(or left out"),
    ({"max_jump_height": "high"}, r"max_jump_height = 'high': must be a height in metres > 0"),
])
def test_broken_descriptions_say_what_is_wrong(change: dict, message: str, tmp_path, monkeypatch) -> None:
    import yaml

    from tocsd_ros.core import robot as robot_module

    (tmp_path / "robots").mkdir()
    name = tmp_path.name  # unique per case: the loaders cache by name
    (tmp_path / "robots" / f"{name}.yaml").write_text(yaml.safe_dump({**GO2, **change}))
    monkeypatch.setattr(robot_module, "config_dir", lambda: tmp_path)
    with pytest.raises(PlanningError, match=message) as err:
        load_robot(name)
    assert err.value.code is ErrorCode.INTERNAL_ERROR and f"robot {name!r}" in err.value.message


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_drawn_with_its_own_meshes(name: str) -> None:
    robot = load_robot(name)
    meshes = robot_meshes(robot, 60)
    urdf_links = {f.name for f in robot.model.frames if f.type == pin.FrameType.BODY}
    assert len(meshes) >= 10 and all(m.name.rsplit("_", 1)[0] in urdf_links for m in meshes)
    triangles, _ = posed_triangles(robot, meshes, robot.reference_q)
    lowest, highest = triangles[..., 2].min(), triangles[..., 2].max()
    assert -0.01 < lowest < 0.03 and highest == pytest.approx(EXPECTED[name][4], abs=0.005)


# --- surfaces by kind: one preset, robots with different end-effector names ---------------------------

def test_presets_resolve_surface_kinds_per_robot() -> None:
    talos, go2 = load_robot("talos"), load_robot("go2")
    rails = make_environment("handrails", (), talos.ee_names, talos.surface_kinds)
    assert rails.surface("ground").allowed_end_effectors == ("left_foot", "right_foot")
    assert rails.surface("left_rail").allowed_end_effectors == ("left_hand", "right_hand")
    # Go2's feet only walk on ground: the rails become obstacles it may not touch
    for_go2 = make_environment("handrails", (), go2.ee_names, go2.surface_kinds)
    assert for_go2.surface("ground").allowed_end_effectors == tuple(go2.ee_names)
    assert not for_go2.surface("left_rail").touchable and for_go2.allowed_for("lf_foot") == [0]
    # an explicit list wins over the kind; a surface without either admits everyone
    listed = make_surface("box", (1, 0, 0.5), (0, 0, 1), (1, 0, 0), 0.2, 0.2, 0.8, ["lf_foot"], kind="rail")
    bare = make_surface("slab", (2, 0, 0.2), (0, 0, 1), (1, 0, 0), 0.2, 0.2, 0.8)
    env = make_environment("", (listed, bare), go2.ee_names, go2.surface_kinds)
    assert env.surface("box").allowed_end_effectors == ("lf_foot",)
    assert all(env.surface("slab").allows(n) for n in go2.ee_names)
    with pytest.raises(PlanningError, match="kind = 3; it must be a string") as err:
        make_surface("x", (0, 0, 0), (0, 0, 1), (1, 0, 0), 1, 1, 0.8, kind=3)
    assert err.value.code is ErrorCode.INVALID_REQUEST


def test_abbreviations_tell_end_effectors_apart() -> None:
    assert list(ee_abbreviations(load_robot("talos").ee_names).values()) == ["LF", "RF", "LH", "RH"]
    assert list(ee_abbreviations(load_robot("go2").ee_names).values()) == ["LF", "RF", "LH", "RH"]
    assert list(ee_abbreviations(["a_b", "a_bc", "ab"]).values()) == ["A_B", "A_BC", "AB"]


def test_contact_codes_follow_the_end_effector_count() -> None:
    assert contact_codes((), 4) == tuple(range(15))  # all but all-in-contact
    assert contact_codes((), 2) == (0, 1, 2)
    assert contact_codes((), 1) == (0, 1)
    assert contact_codes((6, 9), 4) == (6, 9)
    with pytest.raises(PlanningError, match=r"allowed_codes \[16\] out of range: with 4 end-effectors the "
                                            r"contact codes are 0\.\.15") as err:
        contact_codes((3, 16), 4)
    assert err.value.code is ErrorCode.INVALID_REQUEST
    # G1 on the step: its hands have no surface of their kinds, so only feet codes remain usable
    step = request_for_scenario("g1_step")
    assert usable_codes((), load_robot("g1").ee_names, step.environment) == [0, 1, 2, 3]


ROBOT_SCENARIOS = {"g1_handrails": "g1", "g1_step": "g1", "go2_flat": "go2", "go2_step": "go2",
                   "solo12_flat": "solo12", "go2_custom": "go2", "solo12_custom": "solo12"}


@pytest.mark.parametrize("scenario", sorted(ROBOT_SCENARIOS))
def test_robot_scenarios_fit_their_robot(scenario: str) -> None:
    s = load_scenario(scenario)
    robot = load_robot(s.robot)
    assert s.robot == ROBOT_SCENARIOS[scenario]
    leading, trailing = fixed_phases(s, robot.ee_names)  # raises on end-effectors the robot lacks
    assert leading and trailing and s.search.free_phases > 0
    # a request naming this robot and the scenario's environment preset ("" = custom) gets this scenario
    assert scenario_for(s.environment, s.robot) == scenario
    if s.environment:
        environment = request_for_scenario(scenario).environment
        codes = usable_codes(s.search.allowed_codes, robot.ee_names, environment)
        assert codes and max(codes) < 2 ** len(robot.ee_names)


# --- requests select the robot --------------------------------------------------------------------

def _request(robot: str, preset: str, surfaces: tuple[dict, ...] = ()):
    from tocsd_msgs.srv import PlanMotion

    from tocsd_ros.client import surface_msg
    from tocsd_ros.ros.conversions import plan_request_from_msg

    message = PlanMotion.Request(robot=robot)
    message.environment.preset = preset
    message.environment.surfaces = [surface_msg(s) for s in surfaces]
    return plan_request_from_msg(message)


FLOOR = {"name": "floor", "origin": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "axis_u": [1.0, 0.0, 0.0],
         "half_length_u": 5.0, "half_length_v": 5.0, "friction": 0.7, "kind": "ground"}


def test_request_robot_selects_robot_and_its_scenario() -> None:
    go2 = _request("go2", "flat")
    assert (go2.scenario.robot, go2.scenario.name) == ("go2", "go2_flat")
    assert go2.environment.surface("ground").allowed_end_effectors == ("lf_foot", "rf_foot", "lh_foot", "rh_foot")
    custom = _request("solo12", "", (FLOOR,))  # the kind goes through tocsd_msgs/Surface
    assert (custom.scenario.robot, custom.scenario.name) == ("solo12", "solo12_custom")
    assert custom.environment.surface("floor").allowed_end_effectors == ("lf_foot", "rf_foot", "lh_foot", "rh_foot")
    assert _request("g1", "g1_handrails").scenario.name == "g1_handrails"
    g1 = _request("g1", "handrails")  # Talos' preset and scenario: G1's end-effectors have the same names
    assert (g1.scenario.robot, g1.scenario.name) == ("g1", "handrails")
    assert g1.environment.surface("left_rail").allowed_end_effectors == ("left_hand", "right_hand")
    assert _request("", "flat").scenario.robot == "talos"


def test_request_errors_name_what_is_allowed() -> None:
    with pytest.raises(PlanningError, match=r"unknown robot 'atlas'; known robots: "
                                            r"\['g1', 'go2', 'solo12', 'talos', 'talos_line_feet'\]") as err:
        _request("atlas", "flat")
    assert err.value.code is ErrorCode.UNKNOWN_ROBOT
    with pytest.raises(PlanningError, match=r"scenario 'handrails' has fixed phases for end-effectors "
                                            r"\['left_foot', 'right_foot'\], which robot 'go2' does not have .*"
                                            r"scenarios of 'go2': \['go2_custom', 'go2_flat', 'go2_step'\]") as err:
        _request("go2", "handrails")
    assert err.value.code is ErrorCode.INVALID_REQUEST


# --- a short plan per robot -----------------------------------------------------------------------

def short_walk(name: str) -> tuple:
    """Flat-ground steps on a known schedule: a humanoid steps with each foot, a quadruped trots."""
    ee = load_robot(name).ee_names
    if name == "g1":
        both = ["left_foot", "right_foot"]
        contacts = [both, ["right_foot"], both, ["left_foot"], both]
        durations = (0.3, 0.4, 0.2, 0.4, 0.3)
    else:
        lf, rf, lh, rh = ee
        contacts = [ee, [lf, rh], ee, [rf, lh], ee]
        durations = (0.2, 0.3, 0.1, 0.3, 0.2)
    return tuple(make_phase(c, d, ee) for c, d in zip(contacts, durations))


@pytest.mark.parametrize("name", NEW_ROBOTS)
def test_short_plan_is_feasible_and_physical(name: str, tmp_path) -> None:
    robot = load_robot(name)
    flat = make_environment("flat", (), robot.ee_names, robot.surface_kinds)
    step = 0.1
    result = trajopt.solve_schedule(flat, TaskGoal((step, 0.0, 0.0), True), short_walk(name), INTERPRETED,
                                    robot_name=name, max_iterations=100, stop_when_feasible=False)
    assert result.violations == 0, result.violated_groups
    assert result.stats.iterations < 60, result.stats  # measured: 16 (Go2), 18 (Solo-12, G1)
    traj = result.trajectory
    assert traj.end_effectors == robot.ee_names and traj.q.shape[1] == robot.model.nq
    # every foot has moved the base's displacement, and each swung once (lifted off, touched down)
    start, end = robot.body_positions(traj.q[0]), robot.body_positions(traj.q[-1])
    assert np.allclose(end[:len(robot.ee_names), 0] - start[:len(robot.ee_names), 0], step, atol=1e-4)
    lift_offs = [int(np.sum(np.diff(traj.contact[:, e].astype(int)) == -1)) for e in range(len(robot.ee_names))]
    assert lift_offs == ([1, 1, 0, 0] if name == "g1" else [1, 1, 1, 1])  # G1's hands never touch
    assert_physical(physics_check(robot, flat, traj), robot)
    # the trajectory file remembers its robot; the animation poses that robot's own meshes
    npz, _ = save_trajectory_files(traj, flat, tmp_path / "plan.npz", robot=name)
    assert robot_of(npz) == name
    page = animation_data(load_trajectory_files(npz)[0], flat, robot)
    assert len(page["meshes"]) == len(robot_meshes(robot, FACES_PER_LINK))
    assert [e["name"] for e in page["end_effectors"]] == robot.ee_names
    assert page["contacts"][0] == " ".join(ee_abbreviations(robot.ee_names)[n] for n in robot.ee_names
                                           if "ground" in robot.end_effector(n).surface_kinds)
