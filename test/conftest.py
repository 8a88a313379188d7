"""Test-session environment for tocsd_ros.

At import time (before any test module or subprocess runs) this pins the ROS 2
network environment in ``os.environ`` so that every test and every child process
inherits it:

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` -- discovery never leaves loopback;
* ``ROS_STATIC_PEERS`` cleared -- no unicast peers either;
* ``ROS_DOMAIN_ID`` -- one value in 1..101 per test session (kept if already set,
  e.g. by ``make test``), so concurrent sessions do not see each other;
* ``OMP_NUM_THREADS=1`` -- numerical libraries do not oversubscribe the cores.

Keep this module light: no pinocchio / casadi / rclpy imports at module level.
"""
import os
import random

import pytest

DOMAIN_ID_RANGE = (1, 101)


def _session_domain_id():
    value = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if value.isdigit() and DOMAIN_ID_RANGE[0] <= int(value) <= DOMAIN_ID_RANGE[1]:
        return int(value)
    return random.SystemRandom().randint(*DOMAIN_ID_RANGE)


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_STATIC_PEERS'] = ''
os.environ.pop('ROS_LOCALHOST_ONLY', None)
os.environ['OMP_NUM_THREADS'] = '1'
ROS_DOMAIN_ID = _session_domain_id()
os.environ['ROS_DOMAIN_ID'] = str(ROS_DOMAIN_ID)


def pytest_configure(config):
    # Also declared in setup.cfg; registering here keeps `--strict-markers` happy
    # when pytest is run with another config file.
    config.addinivalue_line(
        'markers', 'experiment: long-running experiment reproductions (skipped by default)')
    config.addinivalue_line('markers', 'slow: tests taking more than about a minute')


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")


@pytest.fixture(scope='session')
def ros_domain_id():
    """The ROS_DOMAIN_ID of this test session."""
    return ROS_DOMAIN_ID


@pytest.fixture
def ros_env():
    """A copy of the environment for subprocesses, with the session's ROS settings."""
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_STATIC_PEERS='',
               ROS_DOMAIN_ID=str(ROS_DOMAIN_ID), OMP_NUM_THREADS='1')
    return env


@pytest.fixture
def rclpy_context():
    """A fresh, initialised ``rclpy.Context`` on the session domain; shut down afterwards."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ROS_DOMAIN_ID)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
