"""Console-script entry points, kept import-light.

Worker processes are started with ``spawn``, which re-imports the parent's main module; with the
entry points here that costs nothing and keeps rclpy out of the workers.
"""
from __future__ import annotations


def planner() -> int:
    from tocsd_ros.ros.planner_node import main

    return main()


def replay() -> int:
    from tocsd_ros.ros.replay_node import main

    return main()


def tocsd() -> int:
    from tocsd_ros.cli import main

    return main()
