"""ROS 2 node ``tocsd_planner``: the planning service, action, result topics and MCAP recording.

Interfaces (all relative to the node, e.g. ``/tocsd_planner/plan``):

* service ``~/plan`` (tocsd_msgs/srv/PlanMotion) and action ``~/plan_motion``
  (tocsd_msgs/action/PlanMotion, feedback = PlanProgress, cancel honoured between candidates);
* ``~/progress`` (PlanProgress after every evaluated candidate);
* ``~/joint_trajectory``, ``~/base_trajectory``, ``~/contact_sequence`` (transient local, depth 1):
  the last plan that produced a trajectory.

Request semantics (robot/preset/goal/options defaults) are documented in ``conversions``: notably the
request's goal is used unless it is entirely default (zero displacement, constrain_full_posture false),
in which case the scenario's goal is. Every plan that passes validation is recorded to
``<recording_dir>/<UTC time>_<plan_id>.mcap`` (see ``tocsd_ros.io.recording``).

One plan runs at a time, on an executor thread (MultiThreadedExecutor + reentrant group), so the node
keeps answering parameters, cancels and other requests. A request arriving while busy is answered BUSY
(``queue_policy: reject``) or waits its turn (``queue``, at most ``max_queue`` waiting, BUSY beyond).
One worker pool lives as long as the node, so solvers built in the workers are reused between plans.
"""
from __future__ import annotations

import os
import sys
import threading
import traceback
from pathlib import Path
from typing import Any, Callable

import rclpy
import yaml
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tocsd_msgs.action import PlanMotion as PlanMotionAction
from tocsd_msgs.msg import ContactSequence, PlanProgress
from tocsd_msgs.srv import PlanMotion
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from ..core.errors import ErrorCode, PlanningError
from ..core.params import SearchSettings
from ..core.planner import Planner, PlanResult
from ..core.robot import config_dir, load_robot
from ..core.workers import make_executor
from ..io.recording import PlanRecorder, environment_json
from . import conversions

NODE_NAME = "tocsd_planner"
QUEUE_POLICIES = ("reject", "queue")
OPTION_PARAMETERS = ("population_size", "elites", "max_iterations", "free_phases", "max_solver_iterations",
                     "time_limit")
SHUTDOWN_GRACE_S = 10.0  # how long a running plan gets to stop between candidates at shutdown
_POLL_S = 0.1


def default_parameters() -> dict[str, Any]:
    """The node's parameter defaults: the package's ``config/planner.yaml``."""
    spec = yaml.safe_load((config_dir() / "planner.yaml").read_text())
    return dict(spec[NODE_NAME]["ros__parameters"])


def default_recording_dir() -> Path:
    ros_home = os.environ.get("ROS_HOME")
    return (Path(ros_home) if ros_home else Path.home() / ".ros") / "tocsd_plans"


class PlanSlot:
    """Admission to the single planning slot: run now, wait in a bounded queue, or be refused (BUSY)."""

    def __init__(self, policy: str, max_queue: int) -> None:
        if policy not in QUEUE_POLICIES:
            raise ValueError(f"queue_policy = {policy!r}; allowed {list(QUEUE_POLICIES)}")
        self.policy = policy
        self.max_queue = max(0, max_queue)
        self._lock = threading.Lock()
        self._state = threading.Lock()
        self._waiting = 0

    @property
    def busy(self) -> bool:
        return self._lock.locked()

    def acquire(self, give_up: Callable[[], bool]) -> ErrorCode | None:
        """None once the slot is ours; BUSY if refused; CANCELLED if ``give_up()`` while queued."""
        if self._lock.acquire(blocking=False):
            return None
        with self._state:
            if self.policy == "reject" or self._waiting >= self.max_queue:
                return ErrorCode.BUSY
            self._waiting += 1
        try:
            while not self._lock.acquire(timeout=_POLL_S):
                if give_up():
                    return ErrorCode.CANCELLED
            return None
        finally:
            with self._state:
                self._waiting -= 1

    def release(self) -> None:
        self._lock.release()

    def wait_idle(self, timeout: float) -> bool:
        if self._lock.acquire(timeout=timeout):
            self._lock.release()
            return True
        return False


class PlannerNode(Node):
    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        defaults = default_parameters()
        for name, value in defaults.items():
            self.declare_parameter(name, value)
        p = {name: self.get_parameter(name).value for name in defaults}
        self.default_robot: str = p["default_robot"]
        self.recording_dir = Path(p["recording_dir"]).expanduser() if p["recording_dir"] else default_recording_dir()
        self.option_defaults = {name: p[name] for name in OPTION_PARAMETERS}
        self.slot = PlanSlot(p["queue_policy"], int(p["max_queue"]))
        self._stopping = threading.Event()

        workers = int(p["workers"]) or os.cpu_count() or 1
        # Spawned (never forked) workers, kept for the node's lifetime: built solvers are reused.
        self.pool = make_executor(p["executor"], workers, timeout_s=SearchSettings().candidate_timeout_s,
                                  address=p["scheduler_address"] or None)
        self.planner = Planner(self.pool)

        group = ReentrantCallbackGroup()
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.progress_pub = self.create_publisher(PlanProgress, "~/progress", 50)
        self.joint_pub = self.create_publisher(JointTrajectory, "~/joint_trajectory", latched)
        self.base_pub = self.create_publisher(MultiDOFJointTrajectory, "~/base_trajectory", latched)
        self.contacts_pub = self.create_publisher(ContactSequence, "~/contact_sequence", latched)
        self.service = self.create_service(PlanMotion, "~/plan", self._on_service, callback_group=group)
        self.action = ActionServer(self, PlanMotionAction, "~/plan_motion", self._on_goal_execute,
                                   goal_callback=lambda _goal: GoalResponse.ACCEPT,
                                   cancel_callback=lambda _handle: CancelResponse.ACCEPT, callback_group=group)
        self.get_logger().info(
            f"ready: {workers} {p['executor']} workers, queue_policy={self.slot.policy} "
            f"(max_queue={self.slot.max_queue}), recordings in {self.recording_dir}")

    # --- entry points
    def _on_service(self, request: PlanMotion.Request, response: PlanMotion.Response) -> PlanMotion.Response:
        return self._handle(request, response, None, lambda: False)

    def _on_goal_execute(self, goal_handle: Any) -> PlanMotionAction.Result:
        def feedback(progress: PlanProgress) -> None:
            goal_handle.publish_feedback(PlanMotionAction.Feedback(progress=progress))

        result = self._handle(goal_handle.request, PlanMotionAction.Result(), feedback,
                              lambda: goal_handle.is_cancel_requested)
        if result.error_code == ErrorCode.CANCELLED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif result.error_code in (ErrorCode.SUCCESS, ErrorCode.NO_FEASIBLE_PLAN, ErrorCode.TIMEOUT):
            goal_handle.succeed()  # the planner did its job; feasibility is in the result
        else:
            goal_handle.abort()
        return result

    # --- one request
    def _handle(self, request: Any, response: Any, feedback: Callable[[PlanProgress], None] | None,
                cancelled: Callable[[], bool]) -> Any:
        try:
            plan_request = conversions.plan_request_from_msg(request, self.default_robot, self.option_defaults)
        except PlanningError as exc:
            self.get_logger().warning(f"rejected request ({exc.code.name}): {exc.message}")
            return conversions.fill_response(response, None, exc.code, exc.message)
        except Exception as exc:  # a bug in validation must not take the node down
            self.get_logger().error(f"validation failed unexpectedly: {exc}\n{traceback.format_exc()}")
            return conversions.fill_response(response, None, ErrorCode.INTERNAL_ERROR, f"validation error: {exc}")

        give_up = lambda: cancelled() or self._shutting_down()  # noqa: E731
        refused = self.slot.acquire(give_up)
        if refused is not None:
            message = ("busy: another plan is running (queue_policy=reject)" if self.slot.policy == "reject"
                       else f"busy: the queue is full ({self.slot.max_queue} waiting)")
            if refused is ErrorCode.CANCELLED:
                message = "cancelled while waiting for the running plan"
            return conversions.fill_response(response, None, refused, message)
        try:
            return self._plan(request, plan_request, response, feedback, give_up)
        finally:
            self.slot.release()

    def _plan(self, request: Any, plan_request: Any, response: Any,
              feedback: Callable[[PlanProgress], None] | None, give_up: Callable[[], bool]) -> Any:
        plan_id = plan_request.plan_id
        requested = int(request.options.workers)
        if requested and requested != self.pool.workers:
            self.get_logger().warning(f"plan {plan_id}: options.workers = {requested} ignored; the node's pool "
                                      f"has {self.pool.workers} workers (parameter 'workers')")
        self.get_logger().info(f"plan {plan_id}: scenario {plan_request.scenario.name!r}, "
                               f"{len(plan_request.environment.surfaces)} surfaces, goal {plan_request.goal}")
        recorder = PlanRecorder(self.recording_dir, plan_id, load_robot(plan_request.scenario.robot),
                                plan_request.environment)
        recorder.request(conversions.msg_to_dict(request))

        def on_progress(progress: Any) -> None:
            msg = conversions.progress_msg(progress)
            self._publish(self.progress_pub, msg)
            if feedback is not None:
                self._send(lambda: feedback(msg))
            recorder.progress(progress)

        result: PlanResult | None = None
        try:
            result = self.planner.plan(plan_request, on_progress, give_up)
            code, message = result.code, result.message
        except PlanningError as exc:
            code, message = exc.code, exc.message
            self.get_logger().warning(f"plan {plan_id}: {code.name}: {message}")
        except Exception as exc:
            code, message = ErrorCode.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"plan {plan_id} failed: {message}\n{traceback.format_exc()}")
        path = ""
        try:
            recorder.result(result, code, message, {"environment": environment_json(plan_request.environment)})
            path = str(recorder.close())
        except Exception as exc:  # the plan stands even if its recording failed
            self.get_logger().error(f"plan {plan_id}: recording failed ({exc}); partial file "
                                    f"{recorder.partial_path}\n{traceback.format_exc()}")
        stamp = self.get_clock().now().nanoseconds
        conversions.fill_response(response, result, code, message, plan_id, path, stamp)
        if result is not None and result.trajectory is not None:
            self._publish(self.joint_pub, response.joint_trajectory)
            self._publish(self.base_pub, response.base_trajectory)
            self._publish(self.contacts_pub, conversions.contact_sequence_msg(plan_id, result.schedule, stamp))
        self.get_logger().info(f"plan {plan_id}: {code.name} ({message}) in "
                               f"{result.planning_time if result else 0.0:.1f} s; recorded to {path or '-'}")
        return response

    def _shutting_down(self) -> bool:
        # The signal handler shuts the context down before main() gets to shutdown(): check both.
        return self._stopping.is_set() or not self.context.ok()

    def _publish(self, publisher: Any, msg: Any) -> None:
        self._send(lambda: publisher.publish(msg))

    def _send(self, send: Callable[[], None]) -> None:
        """Publish unless shutting down: a plan winding up after Ctrl-C/SIGTERM has nobody to tell."""
        if self._shutting_down():
            return
        try:
            send()
        except Exception:
            if not self._shutting_down():  # lost the race with the signal handler: fine, else a real error
                raise

    def shutdown(self) -> None:
        """Stop a running plan (between candidates), then close the worker pool."""
        self._stopping.set()
        if not self.slot.wait_idle(SHUTDOWN_GRACE_S):
            self.get_logger().warning("a plan is still running; closing the worker pool under it")
        self.pool.close()
        self.slot.wait_idle(SHUTDOWN_GRACE_S)


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=sys.argv if argv is None else argv)
    node: PlannerNode | None = None
    executor: MultiThreadedExecutor | None = None
    try:
        node = PlannerNode()
        # One thread per possibly waiting request, plus the running plan and the graph/cancel work.
        executor = MultiThreadedExecutor(num_threads=node.slot.max_queue + 4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.shutdown()
        if executor is not None:
            executor.shutdown(timeout_sec=SHUTDOWN_GRACE_S)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
