"""MCAP recording without ROS running: schemas, third-party readers, load_plan round trip, crash safety,
recovery of partial files, the serialisation module and the layering rules.

Uses the solved fixture trajectory in test/data (no solver run). The node's recordings are checked in
test_node.py.
"""
from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data" / "flat_walk_trajectory.npz"


@pytest.fixture(scope="module")
def plan():
    """(PlanResult, PlanRequest, progress reports) around the fixture trajectory."""
    from tocsd_ros.core.errors import ErrorCode
    from tocsd_ros.core.planner import CandidateRecord, PlanResult, Progress, request_for_scenario
    from tocsd_ros.core.result import PhysicsCheck
    from tocsd_ros.core.schedule import schedule_to_dicts
    from tocsd_ros.io.render import load_trajectory_files

    trajectory, _ = load_trajectory_files(DATA)
    schedule = schedule_to_dicts(trajectory.schedule)
    candidates = [CandidateRecord(1, 0, schedule, -30.0, 3, None, "Maximum_Iterations_Exceeded", 50, 1.2,
                                  {"dynamics": 3}),
                  CandidateRecord(1, 1, schedule, math.nan, None, "crashed", None, None, None, {}),
                  CandidateRecord(2, 0, schedule, 0.0, 0, None, "Solve_Succeeded", 41, 0.9, {})]
    physics = PhysicsCheck(1e-6, 0.4, 0.0, 1e-4, 0.0, 1e-7)
    result = PlanResult("fixture0001", ErrorCode.SUCCESS, "feasible plan found", True, 0, trajectory, schedule,
                        12.5, 2, 3, [3, 0], candidates, physics, 7, "flat", {"violations_after": 0})
    request = request_for_scenario("flat", {"search": {"seed": 7}})
    progress = [Progress("fixture0001", 1, i + 1, 3, -30.0, False, 1.0 + i, schedule) for i in range(2)]
    return result, request, progress


@pytest.fixture(scope="module")
def recorded(plan, tmp_path_factory):
    from tocsd_ros.ros.recorder import write_plan

    result, request, progress = plan
    return write_plan(result, request, tmp_path_factory.mktemp("rec"), progress)


def test_schema_text_is_the_full_concatenated_definition():
    from tocsd_ros.ros.messages import message_definition

    text = message_definition("trajectory_msgs/msg/JointTrajectory")
    assert "std_msgs/Header header" in text.split("=" * 80)[0]
    names = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                     "MSG: trajectory_msgs/JointTrajectoryPoint", "MSG: builtin_interfaces/Duration"]
    assert text.count("=" * 80) == 4
    request = message_definition("tocsd_msgs/msg/PlanRequest")
    assert "tocsd_msgs/Environment environment" in request  # same-package names are qualified
    assert "MSG: geometry_msgs/Vector3" in request and "float64 thickness" in request
    tf = message_definition("tf2_msgs/msg/TFMessage")  # built into the venv by make setup
    assert "MSG: geometry_msgs/TransformStamped" in tf and "MSG: geometry_msgs/Quaternion" in tf


def test_tf2_msgs_is_built_with_the_public_fields():
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {"transforms": "sequence<geometry_msgs/TransformStamped>"}


def test_recording_name_and_no_partial_left(recorded, plan):
    assert recorded.suffix == ".mcap" and recorded.name.endswith(f"_{plan[0].plan_id}.mcap")
    assert recorded.name[:8].isdigit() and "T" in recorded.name.split("_")[0]
    assert [p.name for p in recorded.parent.iterdir()] == [recorded.name]


def test_load_plan_round_trips_the_result_exactly(recorded, plan):
    from tocsd_ros.io.recording import load_plan

    result = plan[0]
    back = load_plan(recorded)
    for name, value in result.trajectory.to_arrays().items():
        loaded = getattr(back.trajectory, name)
        assert loaded.dtype.kind == value.dtype.kind and np.array_equal(loaded, value), name
    assert back.trajectory.schedule == result.trajectory.schedule
    assert back.trajectory.control_interpolation == result.trajectory.control_interpolation
    assert (back.trajectory.joint_names, back.trajectory.end_effectors, back.trajectory.surface_names) == \
        (result.trajectory.joint_names, result.trajectory.end_effectors, result.trajectory.surface_names)
    assert back.code is result.code and back.physics == result.physics
    assert math.isnan(back.candidates[1].fitness) and back.candidates[2] == result.candidates[2]
    a, b = back.summary(), result.summary()
    a.pop("candidates"), b.pop("candidates")
    assert a == b


def test_serialisation_carries_new_fields_and_reads_old_documents(plan):
    import dataclasses
    import json

    from tocsd_ros.core.result import PhysicsCheck
    from tocsd_ros.io import serialization as ser

    result = plan[0]
    physics = PhysicsCheck(1e-6, 0.4, 0.0, 1e-4, 0.0, 1e-7, ct_interpolation="first_order_hold", ct_step_s=0.01,
                           ct_max_penetration=0.002)
    traj = dataclasses.replace(result.trajectory, control_interpolation="first_order_hold")
    doc = json.loads(ser.result_to_json(dataclasses.replace(result, physics=physics, trajectory=traj)))
    back = ser.plan_result_from_dict(doc)
    assert back.physics == physics and back.trajectory.control_interpolation == "first_order_hold"
    # a plan in segments and its objective come back whole
    parts = [{"segment": 1, "cem_iterations": 1, "polish": None, "final_continuation": None},
             {"segment": 2, "cem_iterations": 5, "polish": {"peak_rss_mb": 612.0}, "final_continuation": None}]
    composed = dataclasses.replace(result, segment_count=3, segments=parts, objective="min_time",
                                   objective_value=4.2, objective_history=[(10.0, 8, 4.2)])
    again = ser.result_from_json(ser.result_to_json(composed))
    assert (again.segment_count, again.segments, again.objective, again.objective_value,
            again.objective_history, again.worker_peak_rss_mb) == (3, parts, "min_time", 4.2, [(10.0, 8, 4.2)], 612.0)
    # A document written before those fields existed (and with the old phase shape) still loads.
    for key in [k for k in doc["physics"] if k.startswith("ct_")]:
        del doc["physics"][key]
    del doc["trajectory"]["control_interpolation"]
    doc["trajectory"]["schedule"] = [{"contacts": p["end_effectors"], "duration": p["duration"],
                                      "surfaces": p["surfaces"], "fixed": p["fixed"]}
                                     for p in doc["trajectory"]["schedule"]]
    old = ser.plan_result_from_dict(doc)
    assert old.physics.ct_step_s is None and old.trajectory.control_interpolation == "zero_order_hold"
    assert old.trajectory.schedule == result.trajectory.schedule
    assert json.loads(ser.dumps({"a": np.float32(1.5), "b": (1, 2), "c": np.arange(2)})) == \
        {"a": 1.5, "b": [1, 2], "c": [0, 1]}


def test_surface_thickness_goes_both_ways_through_the_messages():
    from tocsd_ros.client import surface_msg
    from tocsd_ros.core.environment import make_surface
    from tocsd_ros.ros import conversions, messages
    from tocsd_msgs.srv import PlanMotion

    rail = make_surface("rail", (0.5, 0.3, 1.0), (0, 0, 1), (1, 0, 0), 1.0, 0.01, 0.8, (), None, thickness=0.02)
    as_msg = messages.surface_msg_dict(rail)
    assert as_msg["thickness"] == 0.02
    request = PlanMotion.Request()
    request.environment.surfaces = [surface_msg(dict(as_msg, origin=[0.5, 0.3, 1.0], normal=[0, 0, 1],
                                                     axis_u=[1, 0, 0]))]
    back = conversions.plan_request_from_msg(request)
    assert back.environment.surfaces[-1].thickness == 0.02


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # mcap_ros2.reader, used as third-party readers do
def test_every_channel_decodes_with_mcap_ros2_and_rosbags(recorded, plan):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    traj = plan[0].trajectory
    by_topic: dict[str, list] = {}
    for m in read_ros2_messages(str(recorded)):
        by_topic.setdefault(m.channel.topic, []).append(m.ros_msg)
    expected_topics = {"/tocsd/request", "/tocsd/progress", "/tocsd/joint_trajectory", "/tocsd/base_trajectory",
                       "/tocsd/contact_sequence", "/tocsd/result", "/tocsd/plan_result", "/robot_description",
                       "/joint_states", "/tf", "/tocsd/markers"}
    assert set(by_topic) == expected_topics
    jt = by_topic["/tocsd/joint_trajectory"][0]
    assert list(jt.joint_names) == traj.joint_names and len(jt.points) == len(traj.times)
    assert np.array_equal([p.positions for p in jt.points], traj.q[:, 7:])
    assert np.array_equal([p.effort for p in jt.points[:-1]], traj.tau[:, 6:])
    assert not any(jt.points[-1].accelerations)  # zero_order_hold fixture: K interval rows
    assert len(by_topic["/tocsd/progress"]) == 2 and len(by_topic["/joint_states"]) == len(traj.times)
    assert by_topic["/tocsd/request"][0].plan_id == plan[0].plan_id
    assert by_topic["/tocsd/result"][0].plan_id == plan[0].plan_id
    assert "file://" in by_topic["/robot_description"][0].data
    assert "package://" not in by_topic["/robot_description"][0].data

    total = sum(len(v) for v in by_topic.values())
    decoded = 0
    with AnyReader([recorded]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/tocsd/progress"] == 2 and set(counts) == expected_topics
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)  # plain message types: no special cases
            decoded += 1
            if connection.topic == "/tocsd/joint_trajectory":
                assert list(message.joint_names) == traj.joint_names
                assert np.array_equal(np.array([p.positions for p in message.points]), traj.q[:, 7:])
                assert np.array_equal(np.array([p.velocities for p in message.points]), traj.v[:, 6:])
            if connection.topic == "/tocsd/base_trajectory":
                xyzw = [(p.transforms[0].rotation.x, p.transforms[0].rotation.y, p.transforms[0].rotation.z,
                         p.transforms[0].rotation.w) for p in message.points]
                assert np.array_equal(np.array(xyzw), traj.q[:, 3:7])
    assert decoded == total


def test_first_order_hold_points_carry_the_node_accelerations(plan):
    import dataclasses

    from tocsd_ros.ros import messages

    traj = plan[0].trajectory
    k1 = len(traj.times)
    foh = dataclasses.replace(traj, control_interpolation="first_order_hold",
                              a=np.vstack([traj.a, traj.a[-1:] * 0.5]), tau=np.vstack([traj.tau, traj.tau[-1:]]),
                              forces=np.concatenate([traj.forces, traj.forces[-1:]]))
    assert foh.a.shape[0] == k1
    points = messages.joint_trajectory_dict(foh)["points"]
    assert np.array_equal([p["accelerations"] for p in points], foh.a[:, 6:])
    assert np.array_equal(points[-1]["accelerations"], foh.a[-1, 6:]) and any(points[-1]["accelerations"])


_KILLED_SCRIPT = """
import os, signal, sys
from tocsd_ros.ros.recorder import PlanRecorder
rec = PlanRecorder(sys.argv[1], "killed01")
rec.request({"robot": "talos", "environment": {"preset": "flat", "surfaces": []},
             "goal": {"base_displacement": {"x": 0.3, "y": 0.0, "z": 0.0}, "constrain_full_posture": True},
             "options": {"population_size": 2, "elites": 1, "seed": 3, "use_seed": True}})
for i in range(3):
    rec.progress({"plan_id": "killed01", "iteration": 1, "evaluated": i + 1, "best_violations": 5 - i})
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_killed_recorder_leaves_a_readable_partial_that_recovers(tmp_path):
    """SIGKILL mid-plan: a .partial (never a .mcap) whose request and progress read back, and which
    ``tocsd recover`` turns into a valid indexed MCAP that third-party readers open."""
    from mcap.reader import make_reader
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    from tocsd_ros.io.recording import find_partial_recordings, iter_complete_records

    proc = subprocess.run([sys.executable, "-c", _KILLED_SCRIPT, str(tmp_path)], timeout=120)
    assert proc.returncode == -9
    (partial,) = find_partial_recordings(tmp_path)
    assert partial.name.endswith("_killed01.mcap.partial") and [p.name for p in tmp_path.iterdir()] == [partial.name]
    records = [(channel.topic, schema.name) for schema, channel, _ in iter_complete_records(partial)]
    assert records == [("/tocsd/request", "tocsd_msgs/msg/PlanRequest")] + \
        [("/tocsd/progress", "tocsd_msgs/msg/PlanProgress")] * 3

    out = subprocess.run([str(Path(sys.executable).parent / "tocsd"), "recover", str(partial)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    (fixed,) = tmp_path.iterdir()
    assert fixed.name == partial.name[:-len(".partial")] and "(4 messages)" in out.stdout
    with open(fixed, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics.message_count == 4 and summary.chunk_indexes
    messages = list(read_ros2_messages(str(fixed)))
    assert messages[0].ros_msg.options.population_size == 2 and messages[0].ros_msg.plan_id == "killed01"
    assert [m.ros_msg.evaluated for m in messages[1:]] == [1, 2, 3]
    with AnyReader([fixed]) as reader:
        assert [reader.deserialize(raw, c.msgtype).plan_id for c, _, raw in reader.messages()] == ["killed01"] * 4


def test_a_truncated_partial_recovers_up_to_the_cut(tmp_path):
    from tocsd_ros.io.recording import iter_complete_records, recover
    from tocsd_ros.ros.recorder import PlanRecorder

    rec = PlanRecorder(tmp_path, "cut01")
    rec.request({"robot": "talos", "environment": {"preset": "flat", "surfaces": []},
                 "goal": {"base_displacement": {"x": 0.0, "y": 0.0, "z": 0.0}, "constrain_full_posture": False},
                 "options": {}})
    rec.progress({"plan_id": "cut01", "iteration": 1, "evaluated": 1})
    size = rec.partial_path.stat().st_size
    rec.progress({"plan_id": "cut01", "iteration": 1, "evaluated": 2})
    data = rec.partial_path.read_bytes()
    rec.partial_path.write_bytes(data[:size + (len(data) - size) // 2])  # cut inside the last chunk
    assert len(list(iter_complete_records(rec.partial_path))) == 2
    out, count = recover(rec.partial_path)
    assert count == 2 and out.exists() and not rec.partial_path.exists()


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_close_renames_atomically_and_is_idempotent(tmp_path):
    from tocsd_ros.core.errors import ErrorCode
    from tocsd_ros.ros.recorder import PlanRecorder

    rec = PlanRecorder(tmp_path, "shortplan")
    assert rec.partial_path.exists() and not rec.path.exists()
    rec.result(None, ErrorCode.INTERNAL_ERROR, "boom")
    path = rec.close()
    assert path == rec.close() and path.exists() and not rec.partial_path.exists()

    from mcap_ros2.reader import read_ros2_messages
    (response,) = [m.ros_msg for m in read_ros2_messages(str(path), topics=["/tocsd/result"])]
    assert response.error_code == ErrorCode.INTERNAL_ERROR and response.message == "boom"
    assert len(response.joint_trajectory.points) == 0


def test_layering_io_imports_nothing_from_ros_and_bench_not_cli():
    import ast

    package = Path(__file__).resolve().parents[1] / "tocsd_ros"

    def imports(path: Path) -> list[str]:
        tree = ast.parse(path.read_text())
        out = []
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                out.append("." * node.level + (node.module or ""))
            elif isinstance(node, ast.Import):
                out += [a.name for a in node.names]
        return out

    for path in (package / "io").glob("*.py"):
        bad = [m for m in imports(path) if m.startswith("..ros") or m.startswith("tocsd_ros.ros") or m == "rclpy"
               or m.startswith("rclpy.")]
        assert not bad, f"{path.name} imports {bad}"
    for path in (package / "bench").glob("*.py"):
        bad = [m for m in imports(path) if m in ("..cli", "tocsd_ros.cli")]
        assert not bad, f"{path.name} imports {bad}"
    sources = [p.read_text() for p in package.rglob("*.py")]
    assert sum("def _json_default" in s for s in sources) == 0
