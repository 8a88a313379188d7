"""MCAP recording without ROS running: schemas, third-party readers, load_plan round trip, crash safety.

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
    from tocsd_ros.io.recording import write_plan

    result, request, progress = plan
    return write_plan(result, request, tmp_path_factory.mktemp("rec"), progress)


def test_schema_text_is_the_full_concatenated_definition():
    from tocsd_ros.io.recording import message_definition

    text = message_definition("trajectory_msgs/msg/JointTrajectory")
    assert "std_msgs/Header header" in text.split("=" * 80)[0]
    names = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                     "MSG: trajectory_msgs/JointTrajectoryPoint", "MSG: builtin_interfaces/Duration"]
    assert text.count("=" * 80) == 4
    request = message_definition("tocsd_msgs/srv/PlanMotion_Request")
    assert "tocsd_msgs/Environment environment" in request  # same-package names are qualified
    assert "MSG: geometry_msgs/Vector3" in request and "---" not in request
    tf = message_definition("tf2_msgs/msg/TFMessage")  # embedded: tf2_msgs is not installed
    assert "MSG: geometry_msgs/TransformStamped" in tf and "MSG: geometry_msgs/Quaternion" in tf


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
    assert (back.trajectory.joint_names, back.trajectory.end_effectors, back.trajectory.surface_names) == \
        (result.trajectory.joint_names, result.trajectory.end_effectors, result.trajectory.surface_names)
    assert back.code is result.code and back.physics == result.physics
    assert math.isnan(back.candidates[1].fitness) and back.candidates[2] == result.candidates[2]
    a, b = back.summary(), result.summary()
    a.pop("candidates"), b.pop("candidates")
    assert a == b


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # mcap_ros2.reader, used as third-party readers do
def test_mcap_ros2_and_rosbags_decode_the_same_trajectory(recorded, plan):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    traj = plan[0].trajectory
    by_topic: dict[str, list] = {}
    for m in read_ros2_messages(str(recorded)):
        by_topic.setdefault(m.channel.topic, []).append(m.ros_msg)
    assert {"/tocsd/request", "/tocsd/progress", "/tocsd/joint_trajectory", "/tocsd/base_trajectory",
            "/tocsd/contact_sequence", "/tocsd/response", "/tocsd/plan_result", "/robot_description",
            "/joint_states", "/tf", "/tocsd/markers"} <= set(by_topic)
    jt = by_topic["/tocsd/joint_trajectory"][0]
    assert list(jt.joint_names) == traj.joint_names and len(jt.points) == len(traj.times)
    assert np.array_equal([p.positions for p in jt.points], traj.q[:, 7:])
    assert np.array_equal([p.effort for p in jt.points[:-1]], traj.tau[:, 6:])
    assert not any(jt.points[-1].accelerations)
    assert len(by_topic["/tocsd/progress"]) == 2 and len(by_topic["/joint_states"]) == len(traj.times)
    assert "file://" in by_topic["/robot_description"][0].data
    assert "package://" not in by_topic["/robot_description"][0].data

    with AnyReader([recorded]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/tocsd/progress"] == 2
        for connection, _, raw in reader.messages():
            # rosbags files service types under pkg/srv/msg/...; everything must decode.
            message = reader.deserialize(raw, connection.msgtype.replace("/srv/", "/srv/msg/"))
            if connection.topic == "/tocsd/joint_trajectory":
                assert list(message.joint_names) == traj.joint_names
                assert np.array_equal(np.array([p.positions for p in message.points]), traj.q[:, 7:])
                assert np.array_equal(np.array([p.velocities for p in message.points]), traj.v[:, 6:])
            if connection.topic == "/tocsd/base_trajectory":
                xyzw = [(p.transforms[0].rotation.x, p.transforms[0].rotation.y, p.transforms[0].rotation.z,
                         p.transforms[0].rotation.w) for p in message.points]
                assert np.array_equal(np.array(xyzw), traj.q[:, 3:7])


def test_recorder_never_closed_leaves_only_a_partial_file(tmp_path):
    """A process killed mid-plan: a clearly named .partial file, never a .mcap."""
    script = textwrap.dedent(f"""
        import os, signal
        from tocsd_ros.io.recording import PlanRecorder
        rec = PlanRecorder({str(tmp_path)!r}, "killed01")
        rec.request({{"robot": "talos"}})
        rec.progress({{"plan_id": "killed01", "iteration": 1, "evaluated": 1}})
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], timeout=120)
    assert proc.returncode == -9
    names = [p.name for p in tmp_path.iterdir()]
    assert len(names) == 1 and names[0].endswith("_killed01.mcap.partial")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_close_renames_atomically_and_is_idempotent(tmp_path):
    from tocsd_ros.core.errors import ErrorCode
    from tocsd_ros.io.recording import PlanRecorder

    rec = PlanRecorder(tmp_path, "shortplan")
    assert rec.partial_path.exists() and not rec.path.exists()
    rec.result(None, ErrorCode.INTERNAL_ERROR, "boom")
    path = rec.close()
    assert path == rec.close() and path.exists() and not rec.partial_path.exists()

    from mcap_ros2.reader import read_ros2_messages
    (response,) = [m.ros_msg for m in read_ros2_messages(str(path), topics=["/tocsd/response"])]
    assert response.error_code == ErrorCode.INTERNAL_ERROR and response.message == "boom"
    assert len(response.joint_trajectory.points) == 0
