"""ROS 2 node ``tocsd_planner``: the planning service, action, result topics and MCAP recording.

Interfaces (all relative to the node, e.g. ``/tocsd_planner/plan``):

* service ``~/plan`` (tocsd_msgs/srv/PlanMotion) and action ``~/plan_motion``
  (tocsd_msgs/action/PlanMotion, feedback = PlanProgress; a cancel interrupts the candidates still
  solving and ends the goal as canceled with the best plan so far, recorded);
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
SIGINT/SIGTERM stop the running plan the same way as a cancel, make queued requests give up, close the
recording and the worker pool and exit 0 (``main``; see ``_StopSignal`` for why rclpy's handlers are not
used). At start, ``.partial`` recordings left in the recording directory are reported.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import rclpy
import yaml
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.signals import SignalHandlerOptions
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
from . import conversions
from .recorder import PlanRecorder

NODE_NAME = "tocsd_planner"
QUEUE_POLICIES = ("reject", "queue")
OPTION_PARAMETERS = ("population_size", "elites", "max_iterations", "free_phases", "max_solver_iterations",
                     "time_limit")
SHUTDOWN_GRACE_S = 6.0  # how long a running plan gets to stop (its candidate is interrupted) at shutdown
EXIT_DEADLINE_S = 9.0  # from the signal to the process exit, whatever happens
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
            recorder.result(result, code, message)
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

    def request_stop(self) -> None:
        """The running plan stops (its candidates are interrupted), queued requests give up."""
        self._stopping.set()

    def shutdown(self, spin: Callable[[float], None] | None = None) -> bool:
        """Stop a running plan and the queue, let their answers go out (``spin`` keeps the executor
        turning meanwhile), close the worker pool. True if everything stopped in time."""
        self.request_stop()
        deadline = time.monotonic() + SHUTDOWN_GRACE_S
        while self.slot.busy and time.monotonic() < deadline:
            spin(0.05) if spin is not None else time.sleep(0.05)
        clean = not self.slot.busy
        if not clean:
            self.get_logger().warning("a plan is still running; closing the worker pool under it")
        if spin is not None:  # the answers (cancelled goals and requests) are sent by the executor
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                spin(0.05)
        self.pool.close()
        return self.slot.wait_idle(1.0) and clean


def report_partial_recordings(logger: Any, directory: Path) -> list[Path]:
    """Log the ``.partial`` recordings a killed run left behind, with the command that repairs them."""
    from ..io.recording import find_partial_recordings

    found = find_partial_recordings(directory)
    for path in found:
        logger.warning(f"partial recording from an interrupted run: {path} "
                       f"(recover it with: tocsd recover {path})")
    return found


class _StopSignal:
    """SIGINT/SIGTERM handling owned by the node, not by rclpy.

    Root cause of the shutdown hang: rclpy's own handler (Jazzy) triggers the executor's signal guard
    condition and shuts the context down from a separate thread. When the executor wakes on the guard
    condition before the context is marked shut down, it sees ``context.ok()``, waits again, and nothing
    wakes it any more: ``executor.spin()`` stays blocked until a second signal. Here rclpy installs no
    handler; the Python handler only sets an event that the main thread polls between short
    ``spin_once`` calls, and the main thread then shuts everything down in order."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.received_at: float | None = None
        self.signals: list[int] = []

    def install(self) -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._handler)

    def _handler(self, signum: int, _frame: Any) -> None:
        self.signals.append(signum)
        if self.received_at is None:
            self.received_at = time.monotonic()
        self.event.set()


def _hard_exit_after(seconds: float, code: int) -> threading.Timer:
    """Last resort: exit even if some thread is stuck (the recording is closed by then or lost anyway)."""
    def fire() -> None:
        sys.stderr.write(f"tocsd_planner: shutdown took more than {seconds:.0f} s; exiting now\n")
        sys.stderr.flush()
        os._exit(code)

    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    timer.start()
    return timer


def main(argv: list[str] | None = None) -> int:
    stop = _StopSignal()
    stop.install()
    rclpy.init(args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.NO)
    node: PlannerNode | None = None
    executor: MultiThreadedExecutor | None = None
    code = 0
    try:
        node = PlannerNode()
        report_partial_recordings(node.get_logger(), node.recording_dir)
        # One thread per possibly waiting request, plus the running plan and the graph/cancel work.
        executor = MultiThreadedExecutor(num_threads=node.slot.max_queue + 4)
        executor.add_node(node)
        while not stop.event.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # start-up failure (bad parameter, pool that cannot start)
        sys.stderr.write(f"tocsd_planner: {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        code = 1
    finally:
        started = stop.received_at or time.monotonic()
        _hard_exit_after(max(1.0, EXIT_DEADLINE_S - (time.monotonic() - started)), 1)
        if node is not None:
            if stop.event.is_set():
                node.get_logger().info("signal received: stopping the running plan, the queue and the workers")
            spin = (lambda t: executor.spin_once(timeout_sec=t)) if executor is not None and rclpy.ok() else None
            try:
                clean = node.shutdown(spin)
            except Exception as exc:  # spinning a half-shut-down executor; the pool is what matters
                node.get_logger().warning(f"while stopping: {type(exc).__name__}: {exc}")
                node.pool.close()
                clean = False
            if not clean:
                code = code or 1
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
            executor._executor.shutdown(wait=False, cancel_futures=True)  # threads still in a callback
        if node is not None:
            node.get_logger().info("stopped")
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
