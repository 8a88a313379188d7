"""The planner node end to end: the installed ``planner`` executable in its own process, this test
process as the client (own rclpy context on the session's domain, LOCALHOST discovery from conftest).

One node serves the whole module (its worker pool builds the solver once); plans are tiny. Also unit
tests of the request conversions/validation that need no node.
"""
from __future__ import annotations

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
TINY = dict(population_size=2, elites=1, max_iterations=2, free_phases=2, use_seed=True, seed=3)
PLAN_TIMEOUT_S = 240.0
ROS_DOMAIN_ID = int(os.environ["ROS_DOMAIN_ID"])  # set by conftest at import


def _ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="", ROS_DOMAIN_ID=str(ROS_DOMAIN_ID),
               OMP_NUM_THREADS="1")
    return env


def _stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    """SIGTERM by PID, then SIGKILL if it does not exit."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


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


@pytest.fixture(scope="module")
def node_process(recording_dir, tmp_path_factory):
    log = (tmp_path_factory.mktemp("node") / "planner.log").open("w")
    proc = subprocess.Popen([str(VENV_BIN / "planner"), "--ros-args", "-p", "workers:=2",
                             "-p", f"recording_dir:={recording_dir}", "-p", "queue_policy:=reject"],
                            env=_ros_env(), stdout=log, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        code = _stop(proc)
        log.close()
        print(Path(log.name).read_text()[-4000:])
    assert code == 0, f"planner exited with {code} on SIGTERM"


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
def test_service_plan_returns_a_feasible_trajectory(client, first_plan):
    from tocsd_msgs.srv import PlanMotion
    from tocsd_ros.core.robot import load_robot
    from tocsd_ros.io.recording import load_plan

    r = first_plan
    assert r.error_code == PlanMotion.Response.SUCCESS, r.message
    assert r.feasible and r.violations == 0 and r.plan_id and r.cem_iterations >= 1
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


def test_cancel_a_running_goal_while_busy_requests_are_refused(client, first_plan):
    from action_msgs.msg import GoalStatus
    from tocsd_msgs.srv import PlanMotion

    feedback = []
    # Few solver iterations: candidates stay infeasible, so the search runs until cancelled.
    goal = _goal(seed=5, population_size=4, elites=2, max_iterations=5, max_solver_iterations=2)
    handle = client.wait(client.action.send_goal_async(goal, feedback_callback=feedback.append), 30)
    assert handle.accepted
    assert client.spin_until(lambda: feedback, PLAN_TIMEOUT_S), "no feedback from the running goal"

    busy = client.call(_request(), timeout=30)
    assert busy.error_code == PlanMotion.Response.BUSY and "busy" in busy.message
    params = client.wait(client.params.call_async(_get_parameters("workers")), 10)
    assert params.values[0].integer_value == 2  # parameters answered while planning

    t0 = time.monotonic()
    client.wait(handle.cancel_goal_async(), 30)
    outcome = client.wait(handle.get_result_async())
    print(f"cancel honoured after {time.monotonic() - t0:.1f} s")
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_code == PlanMotion.Response.CANCELLED
    assert Path(outcome.result.recording_path).is_file()  # cancelled plans are recorded too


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
    assert not list(recording_dir.glob("*.partial"))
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
    assert topics["/tocsd/response"][0].plan_id == first_plan.plan_id
    assert len(topics["/tocsd/progress"]) >= 1
    assert topics["/tocsd/request"][0].options.population_size == TINY["population_size"]

    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == "/tocsd/joint_trajectory"]
        (message,) = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
        assert list(message.joint_names) == list(expected.joint_names)
        same(message.points)


def test_replay_republishes_the_recorded_trajectory(client, first_plan):
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    recorded = deserialize_message(_recorded_raw(first_plan.recording_path, "/tocsd/joint_trajectory"),
                                   JointTrajectory)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    received, states = [], []
    subs = [client.node.create_subscription(JointTrajectory, "/tocsd/joint_trajectory", received.append, latched),
            client.node.create_subscription(JointState, "/joint_states", states.append, 100)]
    proc = subprocess.Popen([str(VENV_BIN / "replay"), first_plan.recording_path, "--rate", "0", "--hold", "5"],
                            env=_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert client.spin_until(lambda: received, 30), "no JointTrajectory from replay"
        assert received[0] == recorded
        assert received[0].points == first_plan.joint_trajectory.points
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
        assert "skipping /tf" in out or "/tf" not in out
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
    request = _request(population_size=0, elites=0, max_iterations=0, free_phases=0, use_seed=False)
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
