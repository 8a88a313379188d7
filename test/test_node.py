"""The planner node end to end: the installed ``planner`` executable in its own process, this test
process as the client (own rclpy context on the session's domain, LOCALHOST discovery from conftest).

One node serves the whole module (its worker pool builds the solver once); plans are tiny. Also unit
tests of the request conversions/validation that need no node.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

VENV_BIN = Path(sys.executable).parent
NODE = "/tocsd_planner"
TINY = dict(population_size=2, elites=1, max_iterations=1, free_phases=2, max_solver_iterations=8, use_seed=True,
            seed=3)
PLAN_TIMEOUT_S = 240.0
ROS_DOMAIN_ID = int(os.environ["ROS_DOMAIN_ID"])  # set by conftest at import


def _ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="", ROS_DOMAIN_ID=str(ROS_DOMAIN_ID),
               OMP_NUM_THREADS="1")
    return env


def _stop(proc: subprocess.Popen, timeout: float = 30.0, signum: int = signal.SIGTERM) -> tuple[int, float]:
    """Signal by PID, then SIGKILL if it does not exit; (exit code, seconds from the signal to the exit)."""
    t0 = time.monotonic()
    if proc.poll() is None:
        proc.send_signal(signum)
        try:
            return proc.wait(timeout), time.monotonic() - t0
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait(), time.monotonic() - t0


def _request(preset: str = "flat", **options):
    from tocsd_msgs.srv import PlanMotion

    request = PlanMotion.Request()
    request.environment.preset = preset
    for name, value in {**TINY, **options}.items():
        setattr(request.options, name, value)
    return request


def _surface(**overrides):
    from tocsd_msgs.msg import Surface

    s = Surface(name="pad", half_length_u=1.0, half_length_v=1.0, friction=0.7)
    s.normal.z, s.axis_u.x = 1.0, 1.0
    for name, value in overrides.items():
        setattr(s, name, value)
    return s


# ---------------------------------------------------------------------------------------------
# fixtures: the node process, the client
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recording_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("plans")


STALE_PLAN_ID = "stale0000001"


def _leave_partial_recording(directory: Path) -> Path:
    """A recording as a killed planner leaves it: request written, never closed."""
    from tocsd_ros.ros.recorder import PlanRecorder

    recorder = PlanRecorder(directory, STALE_PLAN_ID)
    recorder.request({"robot": "talos", "environment": {"preset": "flat", "surfaces": []},
                      "goal": {"base_displacement": {"x": 0.0, "y": 0.0, "z": 0.0}, "constrain_full_posture": False},
                      "options": {}})
    return recorder.partial_path  # the file object is dropped unclosed, like a crash


@pytest.fixture(scope="module")
def node_log(tmp_path_factory):
    return tmp_path_factory.mktemp("node") / "planner.log"


@pytest.fixture(scope="module")
def node_process(recording_dir, node_log):
    _leave_partial_recording(recording_dir)
    log = node_log.open("w")
    proc = subprocess.Popen([str(VENV_BIN / "planner"), "--ros-args", "-p", "workers:=2",
                             "-p", f"recording_dir:={recording_dir}", "-p", "queue_policy:=reject"],
                            env=_ros_env(), stdout=log, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        code, seconds = _stop(proc)
        log.close()
        print(node_log.read_text()[-4000:])
    assert code == 0 and seconds <= 10, f"planner exited with {code} {seconds:.1f} s after SIGTERM"


class Client:
    """A client node on its own context; helpers that spin until a future or a condition."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rcl_interfaces.srv import GetParameters
        from tocsd_msgs.action import PlanMotion as PlanMotionAction
        from tocsd_msgs.msg import PlanProgress
        from tocsd_msgs.srv import PlanMotion

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=ROS_DOMAIN_ID)
        self.node = rclpy.create_node("tocsd_test_client", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.progress: list = []
        self.node.create_subscription(PlanProgress, f"{NODE}/progress", self.progress.append, 100)
        self.plan = self.node.create_client(PlanMotion, f"{NODE}/plan")
        self.params = self.node.create_client(GetParameters, f"{NODE}/get_parameters")
        self.action = ActionClient(self.node, PlanMotionAction, f"{NODE}/plan_motion")

    def wait(self, future, timeout: float = PLAN_TIMEOUT_S):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), "timed out"
        return future.result()

    def spin_until(self, condition, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
        return condition()

    def call(self, request, timeout: float = PLAN_TIMEOUT_S):
        return self.wait(self.plan.call_async(request), timeout)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture(scope="module")
def client(node_process):
    c = Client()
    try:
        assert c.plan.wait_for_service(timeout_sec=60), "the planner's ~/plan service did not appear"
        assert c.action.wait_for_server(timeout_sec=30)
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def first_plan(client):
    t0 = time.monotonic()
    response = client.call(_request())
    print(f"first plan: {time.monotonic() - t0:.1f} s, {response.message}")
    return response


# ---------------------------------------------------------------------------------------------
# (a) service
# ---------------------------------------------------------------------------------------------
def test_service_plan_returns_a_trajectory(client, first_plan):
    from tocsd_msgs.srv import PlanMotion
    from tocsd_ros.core.robot import load_robot
    from tocsd_ros.io.recording import load_plan

    r = first_plan
    # The tiny search may or may not find a feasible plan (that is the core's business); either way the
    # best trajectory comes back, consistent with its verdict and its recording.
    assert r.error_code in (PlanMotion.Response.SUCCESS, PlanMotion.Response.NO_FEASIBLE_PLAN), r.message
    assert r.feasible == (r.error_code == PlanMotion.Response.SUCCESS) == (r.violations == 0)
    assert r.plan_id and r.cem_iterations >= 1 and r.joint_trajectory.points
    result = load_plan(r.recording_path)
    assert list(r.joint_trajectory.joint_names) == load_robot("talos").joint_names
    assert len(r.joint_trajectory.points) == len(result.trajectory.times)
    assert len(r.base_trajectory.points) == len(result.trajectory.times)
    assert list(r.base_trajectory.joint_names) == ["base"]
    assert np.allclose(r.joint_trajectory.points[0].positions, result.trajectory.q[0, 7:], rtol=0, atol=0)
    assert [p.end_effectors for p in r.contact_sequence] == [s["end_effectors"] for s in result.schedule]
    assert client.spin_until(lambda: any(p.plan_id == r.plan_id for p in client.progress), 10)


def test_final_results_are_latched(client, first_plan):
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from tocsd_msgs.msg import ContactSequence
    from trajectory_msgs.msg import JointTrajectory

    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    joints, contacts = [], []
    subs = [client.node.create_subscription(JointTrajectory, f"{NODE}/joint_trajectory", joints.append, latched),
            client.node.create_subscription(ContactSequence, f"{NODE}/contact_sequence", contacts.append, latched)]
    try:
        assert client.spin_until(lambda: joints and contacts, 20)
        assert joints[-1] == first_plan.joint_trajectory
        assert contacts[-1].plan_id == first_plan.plan_id
        assert list(contacts[-1].phases) == list(first_plan.contact_sequence)
    finally:
        for s in subs:
            client.node.destroy_subscription(s)


# ---------------------------------------------------------------------------------------------
# (c) bad requests: each gets its code, and the node keeps serving
# ---------------------------------------------------------------------------------------------
def _bad_requests():
    from tocsd_msgs.srv import PlanMotion as P

    def make(**changes):
        request = _request(changes.pop("preset", "flat"))
        for path, value in changes.items():
            target = request
            *parents, leaf = path.split("__")
            for parent in parents:
                target = getattr(target, parent)
            setattr(target, leaf, value)
        return request

    return [
        ("robot", make(robot="r2d2"), P.Response.UNKNOWN_ROBOT),
        ("preset", make(preset="moon"), P.Response.UNKNOWN_ENVIRONMENT),
        ("nan goal", make(goal__base_displacement__x=math.nan), P.Response.INVALID_REQUEST),
        ("zero normal", make(preset="", environment__surfaces=[_surface(normal=_vector(0, 0, 0))]),
         P.Response.INVALID_REQUEST),
        ("elites > population", make(options__elites=5, options__population_size=2), P.Response.INVALID_REQUEST),
        ("huge population", make(options__population_size=100000, options__elites=1), P.Response.INVALID_REQUEST),
        ("unknown end-effector", make(preset="", environment__surfaces=[_surface(allowed_end_effectors=["tail"])]),
         P.Response.INVALID_REQUEST),
        ("negative time limit", make(options__time_limit=-1.0), P.Response.INVALID_REQUEST),
    ]


def _vector(x, y, z):
    from geometry_msgs.msg import Vector3

    return Vector3(x=float(x), y=float(y), z=float(z))


def test_bad_requests_get_their_code_and_the_node_keeps_serving(client, first_plan, recording_dir):
    before = sorted(recording_dir.iterdir())
    for label, request, code in _bad_requests():
        t0 = time.monotonic()
        response = client.call(request, timeout=30)
        assert response.error_code == code, f"{label}: {response.error_code} {response.message}"
        assert response.message and time.monotonic() - t0 < 10, label
        assert not response.joint_trajectory.points
    assert sorted(recording_dir.iterdir()) == before  # rejected before any work: nothing recorded
    response = client.wait(client.params.call_async(_get_parameters("queue_policy", "workers")), 30)
    assert [v.string_value for v in response.values][:1] == ["reject"]


def _get_parameters(*names):
    from rcl_interfaces.srv import GetParameters

    return GetParameters.Request(names=list(names))


# ---------------------------------------------------------------------------------------------
# (b) action: feedback; a second goal cancelled while running; BUSY meanwhile
# ---------------------------------------------------------------------------------------------
def _goal(**options):
    from tocsd_msgs.action import PlanMotion as PlanMotionAction

    goal = PlanMotionAction.Goal()
    request = _request(**options)
    for name in ("robot", "environment", "goal", "options"):
        setattr(goal, name, getattr(request, name))
    return goal


def test_action_plans_with_feedback(client, first_plan):
    from action_msgs.msg import GoalStatus
    from tocsd_msgs.srv import PlanMotion

    feedback = []
    handle = client.wait(client.action.send_goal_async(_goal(seed=4), feedback_callback=feedback.append), 30)
    assert handle.accepted
    outcome = client.wait(handle.get_result_async())
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED
    assert outcome.result.error_code in (PlanMotion.Response.SUCCESS, PlanMotion.Response.NO_FEASIBLE_PLAN)
    assert outcome.result.recording_path.endswith(f"_{outcome.result.plan_id}.mcap")
    assert feedback and all(f.feedback.progress.plan_id == outcome.result.plan_id for f in feedback)
    assert feedback[-1].feedback.progress.evaluated >= 1


# Candidates that stay infeasible for many iterations (a long walk in two short free phases): each solve
# runs for seconds, so a cancel or a time limit lands while a candidate is still solving.
SLOW = dict(seed=5, population_size=4, elites=2, max_iterations=20, max_solver_iterations=25)
SLOW_GOAL = (1.6, 0.0, 0.0)


def _slow_goal(**options):
    goal = _goal(**{**SLOW, **options})
    goal.goal.base_displacement.x, goal.goal.constrain_full_posture = SLOW_GOAL[0], True
    return goal


def test_cancel_right_after_the_first_feedback_is_prompt_and_keeps_the_best_plan(client, first_plan):
    from action_msgs.msg import GoalStatus
    from mcap_ros2.reader import read_ros2_messages
    from tocsd_msgs.srv import PlanMotion
    from tocsd_ros.io.recording import load_plan

    feedback = []
    handle = client.wait(client.action.send_goal_async(_slow_goal(), feedback_callback=feedback.append), 30)
    assert handle.accepted
    assert client.spin_until(lambda: feedback, PLAN_TIMEOUT_S), "no feedback from the running goal"
    progress = feedback[0].feedback.progress
    assert progress.evaluated < SLOW["population_size"], "the first population was already complete"

    busy = client.call(_request(), timeout=30)
    assert busy.error_code == PlanMotion.Response.BUSY and "busy" in busy.message
    t0 = time.monotonic()
    client.wait(handle.cancel_goal_async(), 30)
    outcome = client.wait(handle.get_result_async())
    latency = time.monotonic() - t0
    print(f"cancel honoured after {latency:.2f} s ({progress.evaluated} candidates evaluated at the first feedback)")
    assert outcome.status == GoalStatus.STATUS_CANCELED
    result = outcome.result
    assert result.error_code == PlanMotion.Response.CANCELLED and "cancelled" in result.message
    assert latency <= 2.0, f"cancel took {latency:.2f} s"
    assert result.joint_trajectory.points, "the best plan so far is not attached"
    params = client.wait(client.params.call_async(_get_parameters("workers")), 10)
    assert params.values[0].integer_value == 2  # parameters answered after the cancel

    recorded = load_plan(result.recording_path)  # cancelled plans are recorded too, with the best plan
    assert recorded.code.name == "CANCELLED" and recorded.polish is None
    budget = SLOW["max_solver_iterations"]
    print("recorded candidates (iterations):", [c.solver_iterations for c in recorded.candidates])
    # The candidate solving at the cancel was stopped by the interrupt, not run to its budget (or, if its
    # worker did not answer within a second, replaced and left out).
    interrupted = [c for c in recorded.candidates if c.solver_iterations is not None and c.solver_iterations < budget
                   and c.violations]
    assert interrupted or len(recorded.candidates) < SLOW["population_size"], recorded.candidates
    assert len(recorded.trajectory.times) == len(result.joint_trajectory.points)
    (answer,) = [m.ros_msg for m in read_ros2_messages(result.recording_path, topics=["/tocsd/result"])]
    assert answer.error_code == PlanMotion.Response.CANCELLED and answer.plan_id == result.plan_id


def test_time_limit_is_answered_within_two_seconds_of_it(client, first_plan):
    from tocsd_msgs.srv import PlanMotion

    limit = 4.0
    request = _request(**{**SLOW, "time_limit": limit})
    request.goal.base_displacement.x, request.goal.constrain_full_posture = SLOW_GOAL[0], True
    t0 = time.monotonic()
    response = client.call(request, timeout=120)
    elapsed = time.monotonic() - t0
    print(f"time limit {limit} s answered after {elapsed:.2f} s: {response.message}")
    assert response.error_code in (PlanMotion.Response.TIMEOUT, PlanMotion.Response.SUCCESS), response.message
    if response.error_code == PlanMotion.Response.TIMEOUT:
        assert elapsed <= limit + 2.0


# ---------------------------------------------------------------------------------------------
# (d) the recording, (e) replay
# ---------------------------------------------------------------------------------------------
def _recorded_raw(path: str, topic: str) -> bytes:
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        (record,) = [m for _, _, m in make_reader(stream).iter_messages(topics=[topic])]
    return record.data


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # mcap_ros2.reader, used as third-party readers do
def test_recording_holds_the_same_trajectory(first_plan, recording_dir):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    path = Path(first_plan.recording_path)
    assert path.parent == recording_dir and path.suffix == ".mcap"
    assert [p.name.split("_", 1)[1] for p in recording_dir.glob("*.partial")] == [f"{STALE_PLAN_ID}.mcap.partial"]
    expected = first_plan.joint_trajectory

    def same(points) -> None:
        assert len(points) == len(expected.points)
        for got, want in zip(points, expected.points):
            for field in ("positions", "velocities", "accelerations", "effort"):
                assert np.array_equal(np.asarray(getattr(got, field)), np.asarray(getattr(want, field))), field
            assert (got.time_from_start.sec, got.time_from_start.nanosec) == \
                (want.time_from_start.sec, want.time_from_start.nanosec)

    topics = {}
    for m in read_ros2_messages(str(path)):
        topics.setdefault(m.channel.topic, []).append(m.ros_msg)
    same(topics["/tocsd/joint_trajectory"][0].points)
    assert topics["/tocsd/result"][0].plan_id == first_plan.plan_id
    same(topics["/tocsd/result"][0].joint_trajectory.points)  # the recorded answer carries the same trajectory
    assert len(topics["/tocsd/progress"]) >= 1
    assert topics["/tocsd/request"][0].options.population_size == TINY["population_size"]
    assert topics["/tocsd/request"][0].plan_id == first_plan.plan_id

    decoded = 0
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():  # every channel decodes
            message = reader.deserialize(raw, connection.msgtype)
            decoded += 1
            if connection.topic == "/tocsd/joint_trajectory":
                assert list(message.joint_names) == list(expected.joint_names)
                same(message.points)
    assert decoded == sum(len(v) for v in topics.values())


def test_node_reports_partial_recordings_at_start_and_they_recover(node_process, first_plan, recording_dir,
                                                                   node_log):
    (partial,) = recording_dir.glob("*.partial")
    assert f"partial recording from an interrupted run: {partial}" in node_log.read_text()
    assert f"tocsd recover {partial}" in node_log.read_text()
    out = subprocess.run([str(VENV_BIN / "tocsd"), "recover", str(partial)], capture_output=True, text=True,
                         timeout=60, env=_ros_env())
    assert out.returncode == 0 and "(1 messages)" in out.stdout, out.stdout + out.stderr
    assert not partial.exists() and partial.with_name(partial.name[:-len(".partial")]).is_file()


def test_replay_republishes_the_recorded_trajectory(client, first_plan):
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    recorded = deserialize_message(_recorded_raw(first_plan.recording_path, "/tocsd/joint_trajectory"),
                                   JointTrajectory)
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import MarkerArray
    from tocsd_ros.io.recording import TOPICS, load_plan

    traj = load_plan(first_plan.recording_path).trajectory
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    received, states, tfs = [], [], []
    subs = [client.node.create_subscription(JointTrajectory, "/tocsd/joint_trajectory", received.append, latched),
            client.node.create_subscription(JointState, "/joint_states", states.append, 1000),
            client.node.create_subscription(TFMessage, "/tf", tfs.append, 1000),
            client.node.create_subscription(MarkerArray, TOPICS["markers"][0], lambda _: None, 10)]
    # The replay waits until every volatile topic is subscribed (a fixed 2 s lost every joint state once,
    # in a full suite), then replays at 10x real time.
    proc = subprocess.Popen([str(VENV_BIN / "replay"), first_plan.recording_path, "--rate", "10", "--hold", "3",
                             "--start-delay", "30"],
                            env=_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        n = len(traj.times)
        assert client.spin_until(lambda: received and len(states) >= n and len(tfs) >= n, 60), \
            f"replay: {len(received)} trajectories, {len(states)}/{n} joint states, {len(tfs)}/{n} tf"
        assert received[0] == recorded
        assert received[0].points == first_plan.joint_trajectory.points
        last_states = states[-n:]
        assert [list(s.name) for s in last_states[:1]] == [traj.joint_names]
        assert np.array_equal([s.position for s in last_states], traj.q[:, 7:])
        last_tf = [m.transforms[0] for m in tfs[-n:]]
        assert {t.header.frame_id for t in last_tf} == {"world"} and last_tf[0].child_frame_id
        assert np.array_equal([[t.transform.translation.x, t.transform.translation.y, t.transform.translation.z,
                                t.transform.rotation.w] for t in last_tf], traj.q[:, [0, 1, 2, 6]])
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, out
        assert "skipping" not in out, out
    finally:
        _stop(proc)
        for s in subs:
            client.node.destroy_subscription(s)


# ---------------------------------------------------------------------------------------------
# unit tests: conversions and validation (no node)
# ---------------------------------------------------------------------------------------------
def _convert(request, **defaults):
    from tocsd_ros.ros.conversions import plan_request_from_msg

    return plan_request_from_msg(request, "talos", defaults)


@pytest.mark.parametrize("label, change, code, fragment", [
    ("robot", lambda r: setattr(r, "robot", "r2d2"), "UNKNOWN_ROBOT", "known robots"),
    ("preset", lambda r: setattr(r.environment, "preset", "moon"), "UNKNOWN_ENVIRONMENT", "known presets"),
    ("nan", lambda r: setattr(r.goal.base_displacement, "y", math.nan), "INVALID_REQUEST", "goal.base_displacement.y"),
    ("inf", lambda r: r.environment.surfaces.append(_surface(friction=math.inf)), "INVALID_REQUEST", "finite"),
    ("zero normal", lambda r: r.environment.surfaces.append(_surface(normal=_vector(0, 0, 0))), "INVALID_REQUEST",
     "normal is zero"),
    ("non-unit normal", lambda r: r.environment.surfaces.append(_surface(normal=_vector(0, 0, 2))),
     "INVALID_REQUEST", "unit vector"),
    ("axis off plane", lambda r: r.environment.surfaces.append(_surface(axis_u=_vector(0, 0, 1))),
     "INVALID_REQUEST", "not in the plane"),
    ("size", lambda r: r.environment.surfaces.append(_surface(half_length_v=0.0)), "INVALID_REQUEST", "> 0"),
    ("friction", lambda r: r.environment.surfaces.append(_surface(friction=-0.1)), "INVALID_REQUEST", "friction"),
    ("end-effector", lambda r: r.environment.surfaces.append(_surface(allowed_end_effectors=["tail"])),
     "INVALID_REQUEST", "left_foot"),
    ("elites", lambda r: setattr(r.options, "elites", 3), "INVALID_REQUEST", "population_size"),
    ("population", lambda r: setattr(r.options, "population_size", 600), "INVALID_REQUEST", "1..512"),
    ("free phases", lambda r: setattr(r.options, "free_phases", 41), "INVALID_REQUEST", "0..40"),
    ("solver iterations", lambda r: setattr(r.options, "max_solver_iterations", 20000), "INVALID_REQUEST",
     "1..10000"),
    ("workers", lambda r: setattr(r.options, "workers", 300), "INVALID_REQUEST", "..256"),
    ("time limit", lambda r: setattr(r.options, "time_limit", -2.0), "INVALID_REQUEST", ">= 0"),
    ("displacement", lambda r: setattr(r.goal.base_displacement, "x", 30.0), "INVALID_REQUEST", "at most 20"),
])
def test_validation_rejects_with_a_clear_message(label, change, code, fragment):
    from tocsd_ros.core.errors import ErrorCode, PlanningError

    request = _request()
    change(request)
    with pytest.raises(PlanningError) as info:
        _convert(request)
    assert info.value.code is ErrorCode[code], label
    assert fragment in info.value.message, info.value.message


def test_goal_and_option_defaults():
    from tocsd_ros.core.params import TaskGoal, load_scenario

    flat = load_scenario("flat")
    request = _request(population_size=0, elites=0, max_iterations=0, free_phases=0, max_solver_iterations=0,
                       use_seed=False)
    converted = _convert(request)
    assert converted.goal == flat.goal  # entirely default goal -> the scenario's
    assert converted.scenario.search.population_size == flat.search.population_size
    assert converted.scenario.search.seed is None
    converted = _convert(request, population_size=3, max_solver_iterations=7, time_limit=9.0)
    s = converted.scenario
    assert (s.search.population_size, s.search.elites, s.trajopt.max_solver_iterations, s.search.time_limit) == \
        (3, 3, 7, 9.0)  # node defaults apply; defaulted elites capped at the population
    request.goal.constrain_full_posture = True  # any non-default goal field: the request's goal is used
    assert _convert(request).goal == TaskGoal((0.0, 0.0, 0.0), True)
    custom = _request(preset="")
    custom.environment.surfaces.append(_surface())
    converted = _convert(custom)
    assert converted.scenario.name == "custom" and [x.name for x in converted.environment.surfaces] == ["pad"]


def test_trajectory_messages_and_dict_round_trip():
    from tocsd_msgs.srv import PlanMotion
    from tocsd_ros.io.render import load_trajectory_files
    from tocsd_ros.ros import conversions

    traj, _ = load_trajectory_files(Path(__file__).resolve().parent / "data" / "flat_walk_trajectory.npz")
    jt = conversions.joint_trajectory_msg(traj, stamp_ns=1_500_000_000)
    assert (jt.header.stamp.sec, jt.header.stamp.nanosec) == (1, 500_000_000)
    assert list(jt.joint_names) == traj.joint_names and len(jt.points) == len(traj.times)
    assert np.array_equal([p.accelerations for p in jt.points[:-1]], traj.a[:, 6:])
    assert not any(jt.points[-1].accelerations) and not any(jt.points[-1].effort)
    t = jt.points[-1].time_from_start
    assert abs(t.sec + t.nanosec * 1e-9 - traj.times[-1]) < 1e-9
    base = conversions.base_trajectory_msg(traj)
    assert np.array_equal([[p.transforms[0].translation.x, p.transforms[0].rotation.w] for p in base.points],
                          traj.q[:, [0, 6]])
    request = _request()
    as_dict = conversions.msg_to_dict(request)
    assert isinstance(as_dict["options"]["seed"], int) and as_dict["goal"]["base_displacement"]["x"] == 0.0
    assert conversions.dict_to_msg(PlanMotion.Request, as_dict) == request


def test_plan_slot_rejects_queues_and_gives_up():
    import threading

    from tocsd_ros.core.errors import ErrorCode
    from tocsd_ros.ros.planner_node import PlanSlot

    never = lambda: False  # noqa: E731
    reject = PlanSlot("reject", 4)
    assert reject.acquire(never) is None and reject.acquire(never) is ErrorCode.BUSY
    reject.release()

    queue = PlanSlot("queue", 1)
    assert queue.acquire(never) is None
    outcome = []
    waiter = threading.Thread(target=lambda: outcome.append(queue.acquire(never)))
    waiter.start()
    deadline = time.monotonic() + 5
    while queue._waiting == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert queue.acquire(never) is ErrorCode.BUSY  # the one queue place is taken
    queue.release()
    waiter.join(5)
    assert outcome == [None] and queue.busy  # the waiter got the slot
    waiter = threading.Thread(target=lambda: outcome.append(queue.acquire(lambda: True)))
    waiter.start()
    waiter.join(5)
    assert outcome[-1] is ErrorCode.CANCELLED
    queue.release()
    assert not queue.busy
    with pytest.raises(ValueError):
        PlanSlot("drop", 1)


# ---------------------------------------------------------------------------------------------
# (f) PlanClient and `tocsd call`, from separate processes
# ---------------------------------------------------------------------------------------------
TASK_YAML = """
robot: talos
environment:
  preset: flat
goal:
  base_displacement: [0.3, 0, 0]      # ints on purpose: the client makes them floats
  constrain_full_posture: true
options: {population_size: 2, elites: 1, max_iterations: 1, free_phases: 2, max_solver_iterations: 5, seed: 3}
"""

CLIENT_SCRIPT = """
import json, sys
from tocsd_ros.client import PlanClient
with PlanClient(wait_s=60) as client:
    request = client.request(preset="flat", goal=(0.3, 0, 0), constrain_full_posture=True,
                             options={"population_size": 2, "elites": 1, "max_iterations": 1, "free_phases": 2,
                                      "max_solver_iterations": 5, "seed": 4})
    progress = []
    outcome = client.plan(request, action=True, timeout_s=600, on_progress=progress.append)
    print(json.dumps(dict(outcome.summary(), progress=len(progress), first_x=outcome.joint_trajectory.points[0]
                          .positions[0] if outcome.has_trajectory else None,
                          goal_z=request.goal.base_displacement.z)))
"""


def test_plan_client_from_a_plain_script(node_process, first_plan):
    proc = subprocess.run([sys.executable, "-c", CLIENT_SCRIPT], capture_output=True, text=True, timeout=600,
                          env=_ros_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["status"] == "succeeded" and summary["code"] in ("SUCCESS", "NO_FEASIBLE_PLAN")
    assert summary["progress"] >= 1 and summary["goal_z"] == 0.0
    assert summary["recording_path"].endswith(f"_{summary['plan_id']}.mcap") and summary["points"] > 0


def test_plan_client_follows_a_goal_whose_responses_are_lost(node_process, first_plan):
    """The middleware may drop the goal response of a client the node has not fully discovered yet (rmw:
    "failed to send response (timeout)") while the goal is accepted and planned: the client follows the goal
    from the status topic without sending it again, and asks again for a result that does not come."""
    from tocsd_ros.client import PlanClient

    with PlanClient(domain_id=ROS_DOMAIN_ID, wait_s=60, client_name="tocsd_lossy_client") as client:
        dropped: list[str] = []
        take = client._action.take_data

        def lossy_take():  # loses every goal response and the first result response
            data = take()
            for kind in ("goal", "result"):
                if kind in data and (kind == "goal" or kind not in dropped):
                    dropped.append(kind)
                    del data[kind]
            return data

        client._action.take_data = lossy_take
        handle = client.send(_request(seed=4))
        outcome = handle.result(PLAN_TIMEOUT_S)
    assert dropped == ["goal", "result"], dropped
    assert outcome.status == "succeeded" and outcome.code.name in ("SUCCESS", "NO_FEASIBLE_PLAN"), outcome.summary()
    assert handle.progress and all(p.plan_id == outcome.plan_id for p in handle.progress)
    assert outcome.has_trajectory and outcome.recording_path.endswith(f"_{outcome.plan_id}.mcap")


def test_tocsd_call_with_a_task_file(node_process, first_plan, tmp_path):
    task = tmp_path / "task.yaml"
    task.write_text(TASK_YAML)
    proc = subprocess.run([str(VENV_BIN / "tocsd"), "call", str(task)], capture_output=True, text=True,
                          timeout=600, env=_ros_env())
    summary = json.loads(proc.stdout)
    assert proc.returncode == (0 if summary["feasible"] else 1), proc.stderr
    assert summary["code"] in ("SUCCESS", "NO_FEASIBLE_PLAN") and summary["points"] > 0
    assert summary["status"] == "answered" and summary["recording_path"].endswith(".mcap")

    bad = tmp_path / "bad.yaml"  # caught before anything is sent: exit 2 with the node's code and message
    bad.write_text(TASK_YAML.replace("seed: 3", "seed: 3, speed: 2"))
    proc = subprocess.run([str(VENV_BIN / "tocsd"), "call", str(bad)], capture_output=True, text=True, timeout=120,
                          env=_ros_env())
    assert proc.returncode == 2 and "INVALID_REQUEST" in proc.stderr and "speed" in proc.stderr, proc.stderr
    bad.write_text(TASK_YAML.replace("preset: flat", "preset: moon"))
    proc = subprocess.run([str(VENV_BIN / "tocsd"), "call", str(bad)], capture_output=True, text=True, timeout=120,
                          env=_ros_env())
    assert proc.returncode == 2 and "UNKNOWN_ENVIRONMENT" in proc.stderr, proc.stderr


def test_client_builds_typed_requests_and_refuses_bad_ones():
    from tocsd_ros.client import build_request
    from tocsd_ros.core.errors import ErrorCode, PlanningError

    request = build_request(preset="", surfaces=[dict(name="pad", origin=[0, 0, 0], normal=[0, 0, 1],
                                                      axis_u=[1, 0, 0], half_length_u=1, half_length_v=1,
                                                      friction=1, thickness=0)],
                            goal=[1, 0, 0], options={"time_limit": 5, "seed": 2})
    s = request.environment.surfaces[0]
    assert isinstance(s.normal.z, float) and s.normal.z == 1.0 and isinstance(request.options.time_limit, float)
    assert request.goal.base_displacement.x == 1.0 and request.options.use_seed and request.options.seed == 2
    for kwargs, code, fragment in [
        (dict(robot="r2d2"), ErrorCode.UNKNOWN_ROBOT, "known robots"),
        (dict(preset="flat", options={"populaton_size": 3}), ErrorCode.INVALID_REQUEST, "population_size"),
        (dict(preset="flat", goal=[0, 0]), ErrorCode.INVALID_REQUEST, "three numbers"),
        (dict(preset="flat", goal=["a", 0, 0]), ErrorCode.INVALID_REQUEST, "a number is required"),
        (dict(preset="flat", options={"elites": -1}), ErrorCode.INVALID_REQUEST, ">= 0"),
        (dict(preset="", surfaces=[dict(name="pad", origin=[0, 0, 0], normal=[0, 0, 1], axis_u=[1, 0, 0],
                                        half_length_u=1, half_length_v=1, friction=1,
                                        allowed_end_effectors=["tail"])]), ErrorCode.INVALID_REQUEST, "tail"),
    ]:
        with pytest.raises(PlanningError) as info:
            build_request(**kwargs)
        assert info.value.code is code and fragment in info.value.message, info.value.message
