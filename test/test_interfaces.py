"""tocsd_msgs: importable without sourcing anything, complete, and usable across processes."""
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ECHO_SERVER = HERE / 'helpers' / 'echo_plan_server.py'

ERROR_CODES = {
    'SUCCESS': 0, 'INVALID_REQUEST': 1, 'UNKNOWN_ROBOT': 2, 'UNKNOWN_ENVIRONMENT': 3,
    'NO_FEASIBLE_PLAN': 4, 'TIMEOUT': 5, 'CANCELLED': 6, 'BUSY': 7, 'INTERNAL_ERROR': 8,
}
REQUEST_FIELDS = {
    'robot': 'string', 'environment': 'tocsd_msgs/Environment', 'goal': 'tocsd_msgs/TaskGoal',
    'options': 'tocsd_msgs/PlannerOptions',
}
RESPONSE_FIELDS = {
    'error_code': 'int16', 'message': 'string', 'feasible': 'boolean', 'violations': 'int32',
    'joint_trajectory': 'trajectory_msgs/JointTrajectory',
    'base_trajectory': 'trajectory_msgs/MultiDOFJointTrajectory',
    'contact_sequence': 'sequence<tocsd_msgs/ContactPhase>', 'planning_time': 'double',
    'cem_iterations': 'uint32', 'recording_path': 'string', 'plan_id': 'string',
}


def clean_env(extra=None):
    """An environment with nothing ROS-related sourced: no LD_LIBRARY_PATH, PYTHONPATH, ..."""
    env = {
        'PATH': '/usr/bin:/bin',
        'HOME': os.environ.get('HOME', '/tmp'),
        'LANG': 'C.UTF-8',
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_STATIC_PEERS': '',
        'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID'],
    }
    env.update(extra or {})
    return env


def test_import_with_nothing_sourced():
    code = ('import tocsd_msgs.msg, tocsd_msgs.srv, tocsd_msgs.action, sys;'
            'from tocsd_msgs.srv import PlanMotion;'
            'r = PlanMotion.Request(); r.robot = "talos";'
            'print(tocsd_msgs.msg.__file__); print(PlanMotion.Response.TIMEOUT)')
    proc = subprocess.run([sys.executable, '-c', code], env=clean_env(),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    path, timeout_code = proc.stdout.split()
    assert Path(path).resolve().is_relative_to(Path(sys.prefix).resolve())
    assert int(timeout_code) == 5


def test_message_fields():
    from tocsd_msgs.msg import (ContactPhase, Environment, PlannerOptions, PlanProgress,
                                Surface, TaskGoal)

    assert Surface.get_fields_and_field_types() == {
        'name': 'string', 'origin': 'geometry_msgs/Point', 'normal': 'geometry_msgs/Vector3',
        'axis_u': 'geometry_msgs/Vector3', 'half_length_u': 'double',
        'half_length_v': 'double', 'friction': 'double', 'thickness': 'double',
        'allowed_end_effectors': 'sequence<string>', 'kind': 'string'}
    assert Environment.get_fields_and_field_types() == {
        'preset': 'string', 'surfaces': 'sequence<tocsd_msgs/Surface>'}
    assert TaskGoal.get_fields_and_field_types() == {
        'base_displacement': 'geometry_msgs/Vector3', 'constrain_full_posture': 'boolean'}
    assert ContactPhase.get_fields_and_field_types() == {
        'end_effectors': 'sequence<string>', 'duration': 'double'}
    assert PlannerOptions.get_fields_and_field_types() == {
        'population_size': 'uint32', 'elites': 'uint32', 'max_iterations': 'uint32',
        'free_phases': 'uint32', 'max_solver_iterations': 'uint32', 'workers': 'uint32',
        'use_seed': 'boolean', 'seed': 'uint64', 'time_limit': 'double', 'objective': 'string',
        'phase_duration': 'double', 'weight_bearing_phases': 'string', 'segment_length': 'double'}
    assert PlanProgress.get_fields_and_field_types() == {
        'plan_id': 'string', 'iteration': 'uint32', 'evaluated': 'uint32',
        'best_violations': 'int32', 'best_fitness': 'double', 'feasible_found': 'boolean',
        'elapsed': 'double', 'best_contact_sequence': 'sequence<tocsd_msgs/ContactPhase>',
        'objective': 'string', 'best_objective': 'double', 'stage': 'string', 'segment': 'uint32',
        'segments': 'uint32'}


def test_service_and_action_definitions():
    from tocsd_msgs.action import PlanMotion as PlanMotionAction
    from tocsd_msgs.srv import PlanMotion

    assert PlanMotion.Request.get_fields_and_field_types() == REQUEST_FIELDS
    assert PlanMotion.Response.get_fields_and_field_types() == RESPONSE_FIELDS
    assert PlanMotionAction.Goal.get_fields_and_field_types() == REQUEST_FIELDS
    assert PlanMotionAction.Result.get_fields_and_field_types() == RESPONSE_FIELDS
    assert PlanMotionAction.Feedback.get_fields_and_field_types() == {
        'progress': 'tocsd_msgs/PlanProgress'}
    for cls in (PlanMotion.Response, PlanMotionAction.Result):
        assert {k: getattr(cls, k) for k in ERROR_CODES} == ERROR_CODES
    # Defaults are the "use configured default" values.
    options = PlanMotion.Request().options
    assert (options.population_size, options.use_seed, options.time_limit) == (0, False, 0.0)


def test_recorded_message_types_mirror_the_service():
    from tocsd_msgs.msg import PlanRequest, PlanResult

    assert PlanRequest.get_fields_and_field_types() == {'plan_id': 'string', **REQUEST_FIELDS}
    assert PlanResult.get_fields_and_field_types() == RESPONSE_FIELDS
    assert {k: getattr(PlanResult, k) for k in ERROR_CODES} == ERROR_CODES


def test_definition_files_installed():
    """The .msg texts are installed (MCAP schemas are built from them)."""
    share = Path(sys.prefix) / 'share' / 'tocsd_msgs'
    for rel in ('msg/Surface.msg', 'msg/PlanProgress.msg', 'srv/PlanMotion.srv',
                'action/PlanMotion.action'):
        assert (share / rel).is_file(), rel


def _read_lines(stream, sink):
    for line in stream:
        sink.put(line)


@pytest.fixture
def echo_server(ros_env):
    """The echo PlanMotion server in its own process; yields its service name."""
    service = f'/tocsd_test_{os.getpid()}/plan_motion'
    proc = subprocess.Popen([sys.executable, str(ECHO_SERVER), service], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = queue.Queue()
    threading.Thread(target=_read_lines, args=(proc.stdout, lines), daemon=True).start()
    output = []
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f'echo server not ready in 30 s: {"".join(output)}')
            output.append(line)
            if line.startswith('READY'):
                break
            if proc.poll() is not None and lines.empty():
                pytest.fail(f'echo server exited ({proc.returncode}): {"".join(output)}')
        yield service
    finally:
        if proc.poll() is None:
            proc.terminate()  # by PID: only the process this fixture started
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def test_plan_motion_service_across_processes(rclpy_context, echo_server):
    import rclpy
    from geometry_msgs.msg import Point
    from rclpy.executors import SingleThreadedExecutor
    from tocsd_msgs.msg import Surface
    from tocsd_msgs.srv import PlanMotion

    node = rclpy.create_node('tocsd_test_client', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        client = node.create_client(PlanMotion, echo_server)
        assert client.wait_for_service(timeout_sec=20.0), 'service not discovered in 20 s'
        request = PlanMotion.Request(robot='talos')
        request.environment.preset = ''
        request.environment.surfaces = [
            Surface(name='left_rail', origin=Point(x=0.0, y=0.5, z=1.0), friction=0.7),
            Surface(name='floor', friction=0.5)]
        request.options.population_size = 12
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=20.0)
        assert future.done(), 'no response in 20 s'
        response = future.result()
    finally:
        executor.shutdown()
        node.destroy_node()

    assert response.error_code == PlanMotion.Response.SUCCESS
    assert response.message == 'echo:talos:'
    assert response.plan_id == 'echo-1'
    assert response.violations == 12
    assert [p.end_effectors for p in response.contact_sequence] == [['left_rail'], ['floor']]
    assert list(response.joint_trajectory.joint_names) == ['j1', 'j2']

