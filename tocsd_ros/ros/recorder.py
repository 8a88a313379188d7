"""Record one plan to MCAP with the ROS message layouts of ``messages`` (no rclpy: the CLI uses it too).

Topics and crash-safety are described in ``tocsd_ros.io.recording``. The motion samples (/joint_states,
/tf, force arrows) are stamped ``t_result + t`` where ``t_result`` is the time the result was recorded and
``t`` the trajectory time, so a viewer plays the motion right after the planning phase.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..core.environment import Environment
from ..core.errors import ErrorCode
from ..core.planner import PlanRequest, PlanResult, Progress
from ..core.result import Trajectory
from ..io.recording import TOPICS, CrashSafeMcap, recording_name
from ..io.serialization import environment_to_dict, result_to_json
from . import messages as m


class PlanRecorder:
    """Streams one plan into ``<directory>/<UTC time>_<plan_id>.mcap.partial``; ``close()`` renames it.

    ``robot`` (a RobotModel) enables /robot_description, /joint_states, /tf and force arrows;
    ``environment`` the surface markers and the recorded environment. Both are optional."""

    def __init__(self, directory: str | os.PathLike, plan_id: str, robot: Any = None,
                 environment: Environment | None = None) -> None:
        self.plan_id = plan_id
        self._file = CrashSafeMcap(Path(directory).expanduser() / recording_name(plan_id), m.message_definition)
        self.path, self.partial_path = self._file.path, self._file.partial_path
        self._robot = robot
        self._environment = environment

    def _write(self, key: str, message: dict, log_time_ns: int | None = None) -> None:
        topic, type_name = TOPICS[key]
        self._file.write(topic, type_name, message, log_time_ns)

    def request(self, fields: dict) -> None:
        """The request first (robot, environment, goal, options: ``msg_to_dict`` of a request or goal, or
        ``messages.request_fields_dict``), then the robot description and the surfaces."""
        self._write("request", m.plan_request_dict(self.plan_id, fields))
        now = time.time_ns()
        if self._robot is not None:
            self._write("robot_description", {"data": m.urdf_with_file_uris(Path(self._robot.urdf_path))}, now)
        if self._environment is not None:
            self._write("markers", m.surface_markers(self._environment, now), now)

    def progress(self, progress: Progress | dict) -> None:
        self._write("progress", progress if isinstance(progress, dict) else m.progress_dict(progress))

    def result(self, result: PlanResult | None, code: ErrorCode, message: str, extra: dict | None = None) -> None:
        """Final trajectories, contact sequence, motion samples, the result message and the JSON result."""
        now = time.time_ns()
        if result is not None and result.trajectory is not None:
            traj = result.trajectory
            self._write("joint_trajectory", m.joint_trajectory_dict(traj, now), now)
            self._write("base_trajectory", m.base_trajectory_dict(traj, now), now)
            self._write("contact_sequence", m.contact_sequence_dict(self.plan_id, result.schedule, now), now)
            if self._robot is not None:
                self._motion_samples(traj, now)
        self._write("result", m.response_dict(result, code, message, self.plan_id, str(self.path), now), now)
        if result is not None:
            extra = dict(extra or {})
            if self._environment is not None:
                extra.setdefault("environment", environment_to_dict(self._environment))
            self._write("plan_result", {"data": result_to_json(result, extra)}, now)

    def _motion_samples(self, traj: Trajectory, start_ns: int) -> None:
        robot = self._robot
        base_frame = m.root_link(robot)
        ee_forces = traj.ee_forces()
        for k, t in enumerate(traj.times):
            stamp = start_ns + int(round(float(t) * 1e9))
            self._write("joint_states", m.joint_state_dict(traj, k, stamp), stamp)
            self._write("tf", m.tf_dict(traj, k, stamp, base_frame), stamp)
            dt = float(traj.times[k + 1] - t) if k + 1 < len(traj.times) else 0.0
            positions = np.array([p.translation for p in robot.frame_placements(traj.q[k])])
            self._write("markers", m.force_markers(traj, ee_forces, k, positions, stamp, dt), stamp)

    def close(self) -> Path:
        """Finish the file and rename ``.partial`` to ``.mcap`` atomically; returns the final path."""
        return self._file.close()


def write_plan(result: PlanResult, request: PlanRequest, directory: str | os.PathLike,
               progress: Iterable[Progress] = ()) -> Path:
    """Record a finished plan (``tocsd plan``) with the same topics as the node; returns the .mcap path."""
    from ..core.robot import load_robot

    recorder = PlanRecorder(directory, result.plan_id, load_robot(request.scenario.robot), request.environment)
    recorder.request(m.request_fields_dict(request))
    for report in progress:
        recorder.progress(report)
    recorder.result(result, result.code, result.message)
    return recorder.close()
