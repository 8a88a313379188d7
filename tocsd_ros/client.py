"""``PlanClient``: call the planner node from a task manager or a plain script.

    from tocsd_ros.client import PlanClient

    with PlanClient() as client:                         # own rclpy context; ROS_DOMAIN_ID from the env
        request = client.request(preset="flat", goal=(0.3, 0, 0), options={"seed": 3, "time_limit": 60})
        outcome = client.plan(request)                   # service; or client.plan(request, action=True)
        if outcome.ok:
            controller.follow(outcome.joint_trajectory)

Requests are built from Python values (``request``) or a YAML task file (``request_from_task``). Every
number is converted to the field's type (an ``int`` put into a ``float64`` field is serialised as garbage
by rclpy otherwise), and the request is validated before anything is sent, exactly as the node
validates it (robot, preset, end-effector and option names, finite numbers, unit normals, ...): a bad
request raises ``PlanningError`` with the node's error code and message. With ``action=True`` progress
comes to ``on_progress`` and a goal can be cancelled (``send`` returns a ``PlanHandle``).

A goal is never sent twice. Right after ``wait_for_server`` the node may not yet have discovered this
client's response readers, and its middleware then drops the goal response ("failed to send response
(timeout)") although the goal was accepted and is being planned. The client therefore chooses the goal's
UUID itself and also follows the action's status topic: a goal listed there was accepted, response or
not. A result that does not come within ``RESULT_GRACE_S`` of the goal's terminal status is requested
again (a result request is idempotent).
"""
from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .core.errors import ErrorCode, PlanningError

NODE_NAME = "tocsd_planner"
OPTION_NAMES = ("population_size", "elites", "max_iterations", "free_phases", "max_solver_iterations", "workers",
                "seed", "time_limit", "objective", "phase_duration", "weight_bearing_phases", "segment_length")
SURFACE_KEYS = ("name", "origin", "normal", "axis_u", "half_length_u", "half_length_v", "friction", "thickness",
                "allowed_end_effectors", "kind")
TASK_KEYS = ("robot", "environment", "goal", "options")
RESULT_GRACE_S = 5.0  # after a terminal status, wait this long for the result before requesting it again


def _invalid(message: str) -> PlanningError:
    return PlanningError(ErrorCode.INVALID_REQUEST, message)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _invalid(f"{where} = {value!r}; a number is required")
    return float(value)


def _count(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) and not (isinstance(value, float) and value.is_integer()):
        raise _invalid(f"{where} = {value!r}; a whole number >= 0 is required")
    if value < 0:
        raise _invalid(f"{where} = {value!r}; a whole number >= 0 is required")
    return int(value)


def _vector(values: Any, where: str, cls: Any) -> Any:
    if isinstance(values, Mapping):
        values = [values.get(k, 0.0) for k in ("x", "y", "z")]
    if not isinstance(values, (list, tuple)) or len(values) != 3:
        raise _invalid(f"{where} = {values!r}; three numbers [x, y, z] are required")
    x, y, z = (_number(v, f"{where}[{i}]") for i, v in enumerate(values))
    return cls(x=x, y=y, z=z)


def _check_keys(spec: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    unknown = [k for k in spec if k not in allowed]
    if unknown:
        raise _invalid(f"{where}: unknown key(s) {unknown}; allowed: {list(allowed)}")


def surface_msg(spec: Mapping[str, Any]) -> Any:
    """tocsd_msgs/Surface from a dict (the keys of config/environments/*.yaml, plus ``thickness``)."""
    from geometry_msgs.msg import Point, Vector3
    from tocsd_msgs.msg import Surface

    if not isinstance(spec, Mapping):
        raise _invalid(f"a surface must be a mapping with keys {list(SURFACE_KEYS)}, got {spec!r}")
    name = spec.get("name", "")
    where = f"surface {name!r}"
    _check_keys(spec, SURFACE_KEYS, where)
    missing = [k for k in ("name", "origin", "normal", "axis_u", "half_length_u", "half_length_v", "friction")
               if k not in spec]
    if missing:
        raise _invalid(f"{where}: missing {missing}")
    allowed = spec.get("allowed_end_effectors", [])
    if not isinstance(allowed, (list, tuple)) or not all(isinstance(e, str) for e in allowed):
        raise _invalid(f"{where}.allowed_end_effectors = {allowed!r}; a list of end-effector names is required")
    return Surface(name=str(name), origin=_vector(spec["origin"], f"{where}.origin", Point),
                   normal=_vector(spec["normal"], f"{where}.normal", Vector3),
                   axis_u=_vector(spec["axis_u"], f"{where}.axis_u", Vector3),
                   half_length_u=_number(spec["half_length_u"], f"{where}.half_length_u"),
                   half_length_v=_number(spec["half_length_v"], f"{where}.half_length_v"),
                   friction=_number(spec["friction"], f"{where}.friction"),
                   thickness=_number(spec.get("thickness", 0.0), f"{where}.thickness"),
                   allowed_end_effectors=[str(e) for e in allowed], kind=str(spec.get("kind", "")))


def build_request(robot: str = "", preset: str = "", surfaces: Sequence[Mapping[str, Any]] = (),
                  goal: Sequence[float] | Mapping[str, Any] | None = None, constrain_full_posture: bool = False,
                  options: Mapping[str, Any] | None = None, validate: bool = True) -> Any:
    """A ``tocsd_msgs/srv/PlanMotion.Request`` from Python values, types enforced, validated like the node.

    ``goal``: the base displacement [x, y, z] in metres (or a mapping with ``base_displacement`` and
    ``constrain_full_posture``); None = the scenario's goal. ``options``: any of ``OPTION_NAMES``
    (``seed`` given = reproducible run; 0 / missing = the node's default)."""
    from tocsd_msgs.srv import PlanMotion

    request = PlanMotion.Request()
    if not isinstance(robot, str) or not isinstance(preset, str):
        raise _invalid(f"robot and preset must be strings, got {robot!r}, {preset!r}")
    request.robot, request.environment.preset = robot, preset
    request.environment.surfaces = [surface_msg(s) for s in surfaces]
    if isinstance(goal, Mapping):
        _check_keys(goal, ("base_displacement", "constrain_full_posture"), "goal")
        constrain_full_posture = goal.get("constrain_full_posture", constrain_full_posture)
        goal = goal.get("base_displacement", (0.0, 0.0, 0.0))
    if goal is not None:
        from geometry_msgs.msg import Vector3

        request.goal.base_displacement = _vector(goal, "goal.base_displacement", Vector3)
    if not isinstance(constrain_full_posture, bool):
        raise _invalid(f"goal.constrain_full_posture = {constrain_full_posture!r}; true or false is required")
    request.goal.constrain_full_posture = constrain_full_posture
    options = dict(options or {})
    _check_keys(options, OPTION_NAMES, "options")
    for name, value in options.items():
        if name in ("time_limit", "phase_duration", "segment_length"):
            setattr(request.options, name, _number(value, f"options.{name}"))
        elif name in ("objective", "weight_bearing_phases"):
            if not isinstance(value, str):
                raise _invalid(f"options.{name} = {value!r}; a string is required")
            setattr(request.options, name, value)
        elif name == "seed":
            if value is not None:
                request.options.use_seed, request.options.seed = True, _count(value, "options.seed")
        else:
            setattr(request.options, name, _count(value, f"options.{name}"))
    if validate:
        validate_request(request)
    return request


def validate_request(request: Any) -> None:
    """Raise PlanningError exactly where the node would refuse the request (no work done)."""
    from .ros.conversions import plan_request_from_msg

    plan_request_from_msg(request)


def request_from_task(path: str | Path, validate: bool = True) -> Any:
    """A request from a YAML task file with the keys ``robot``, ``environment`` (``preset``, ``surfaces``),
    ``goal`` (``base_displacement``, ``constrain_full_posture``) and ``options`` (see ``build_request``)."""
    import yaml

    path = Path(path)
    try:
        spec = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise _invalid(f"cannot read task file {str(path)!r}: {exc}") from exc
    if not isinstance(spec, Mapping):
        raise _invalid(f"{str(path)!r}: a task file is a mapping with keys {list(TASK_KEYS)}")
    _check_keys(spec, TASK_KEYS, str(path))
    environment = spec.get("environment") or {}
    if not isinstance(environment, Mapping):
        raise _invalid(f"{str(path)!r}: environment must be a mapping with keys preset, surfaces")
    _check_keys(environment, ("preset", "surfaces"), f"{path}: environment")
    return build_request(robot=spec.get("robot", "") or "", preset=environment.get("preset", "") or "",
                         surfaces=environment.get("surfaces") or (), goal=spec.get("goal"),
                         options=spec.get("options") or {}, validate=validate)


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------
@dataclass
class PlanOutcome:
    """What the planner answered (service response or action result), typed."""
    code: ErrorCode
    message: str
    plan_id: str
    feasible: bool
    violations: int
    planning_time: float
    cem_iterations: int
    recording_path: str
    contact_sequence: list[tuple[tuple[str, ...], float]]
    joint_trajectory: Any  # trajectory_msgs/JointTrajectory (empty without a trajectory)
    base_trajectory: Any  # trajectory_msgs/MultiDOFJointTrajectory
    status: str = "answered"  # action: succeeded / canceled / aborted; service: answered
    progress: list[Any] = field(default_factory=list)  # PlanProgress messages received (action)

    @property
    def ok(self) -> bool:
        return self.code is ErrorCode.SUCCESS and self.feasible

    @property
    def has_trajectory(self) -> bool:
        return len(self.joint_trajectory.points) > 0

    @classmethod
    def from_msg(cls, msg: Any, status: str = "answered", progress: list | None = None) -> "PlanOutcome":
        return cls(ErrorCode(int(msg.error_code)), msg.message, msg.plan_id, bool(msg.feasible), int(msg.violations),
                   float(msg.planning_time), int(msg.cem_iterations), msg.recording_path,
                   [(tuple(p.end_effectors), float(p.duration)) for p in msg.contact_sequence],
                   msg.joint_trajectory, msg.base_trajectory, status, list(progress or []))

    def summary(self) -> dict:
        return {"code": self.code.name, "message": self.message, "plan_id": self.plan_id, "feasible": self.feasible,
                "violations": self.violations, "planning_time": self.planning_time,
                "cem_iterations": self.cem_iterations, "recording_path": self.recording_path, "status": self.status,
                "points": len(self.joint_trajectory.points),
                "contact_sequence": [[list(e), d] for e, d in self.contact_sequence]}


class GoalStatusBoard:
    """The goals the action server lists on its status topic (each message lists all it tracks) and when
    each was first seen terminal, fed by the spinner thread; waiters are woken on every status message and
    whenever ``notify`` is called."""

    def __init__(self) -> None:
        from action_msgs.msg import GoalStatus

        self.changed = threading.Condition()  # an RLock: a done callback may notify from inside a wait
        self._terminal = (GoalStatus.STATUS_SUCCEEDED, GoalStatus.STATUS_CANCELED, GoalStatus.STATUS_ABORTED)
        self._listed: set[bytes] = set()
        self._terminal_at: dict[bytes, float] = {}

    def update(self, message: Any) -> None:
        with self.changed:
            goals = [(bytes(entry.goal_info.goal_id.uuid), entry.status) for entry in message.status_list]
            now = time.monotonic()
            self._listed = {key for key, _ in goals}
            self._terminal_at = {key: self._terminal_at.get(key, now) for key, status in goals
                                 if status in self._terminal}
            self.changed.notify_all()

    def notify(self, _future: Any = None) -> None:
        with self.changed:
            self.changed.notify_all()

    def listed(self, goal_id: Any) -> bool:
        return bytes(goal_id.uuid) in self._listed

    def terminal_for(self, goal_id: Any) -> float | None:
        """Seconds since the goal's terminal status arrived, None while it is not terminal."""
        since = self._terminal_at.get(bytes(goal_id.uuid))
        return None if since is None else time.monotonic() - since


class PlanHandle:
    """A goal sent through the action: progress, cancel, result."""

    def __init__(self, client: "PlanClient", goal_handle: Any, progress: list) -> None:
        self._client = client
        self._goal = goal_handle
        self.progress = progress
        self._result_futures: list = []
        self._request_result()

    def _request_result(self) -> None:
        future = self._client._in_spinner(self._goal.get_result_async, self._client.wait_s)
        if future is None:
            raise TimeoutError(f"the result request could not be sent in {self._client.wait_s} s")
        future.add_done_callback(self._client._status.notify)
        self._result_futures.append(future)

    def _answer(self) -> Any:
        return next((f.result() for f in self._result_futures if f.done()), None)

    @property
    def done(self) -> bool:
        return any(f.done() for f in self._result_futures)

    def cancel(self, timeout_s: float = 10.0) -> bool:
        """Ask the node to cancel; True if it accepted (the result then comes as canceled)."""
        request = self._client._in_spinner(self._goal.cancel_goal_async, timeout_s)
        response = None if request is None else self._client._wait(request, timeout_s)
        return response is not None and len(response.goals_canceling) > 0

    def result(self, timeout_s: float | None = None) -> PlanOutcome:
        from action_msgs.msg import GoalStatus

        board = self._client._status
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while (wrapped := self._answer()) is None:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                raise TimeoutError(f"no result within {timeout_s} s")
            since = board.terminal_for(self._goal.goal_id)
            if since is not None and since >= RESULT_GRACE_S * len(self._result_futures):
                self._client._node.get_logger().warning(
                    f"goal finished {since:.1f} s ago but its result has not arrived: requesting it again")
                self._request_result()  # outside the board's lock: the spinner takes it to deliver statuses
                continue
            with board.changed:
                if self._answer() is None:
                    board.changed.wait(RESULT_GRACE_S if remaining is None else min(remaining, RESULT_GRACE_S))
        status = {GoalStatus.STATUS_SUCCEEDED: "succeeded", GoalStatus.STATUS_CANCELED: "canceled",
                  GoalStatus.STATUS_ABORTED: "aborted"}.get(wrapped.status, f"status {wrapped.status}")
        return PlanOutcome.from_msg(wrapped.result, status, self.progress)


class PlanClient:
    """Client of the planner node on its own rclpy context (does not touch the global one, installs no
    signal handlers), spun in a background thread so calls can be waited on from any thread."""

    def __init__(self, node: str = NODE_NAME, domain_id: int | None = None, wait_s: float = 30.0,
                 client_name: str = "tocsd_plan_client") -> None:
        import rclpy
        from action_msgs.msg import GoalStatusArray
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_action_status_default
        from rclpy.signals import SignalHandlerOptions
        from tocsd_msgs.action import PlanMotion as PlanMotionAction
        from tocsd_msgs.srv import PlanMotion

        self.node_name = node.lstrip("/")
        self.wait_s = wait_s
        self.context = rclpy.Context()
        kwargs = {} if domain_id is None else {"domain_id": int(domain_id)}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        self._node = rclpy.create_node(client_name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self._node)
        self._service = self._node.create_client(PlanMotion, f"/{self.node_name}/plan")
        self._action = ActionClient(self._node, PlanMotionAction, f"/{self.node_name}/plan_motion")
        self._status = GoalStatusBoard()
        self._node.create_subscription(GoalStatusArray, f"/{self.node_name}/plan_motion/_action/status",
                                       self._status.update, qos_profile_action_status_default)
        self._closing = threading.Event()
        self._spinner = threading.Thread(target=self._spin, name="tocsd-plan-client", daemon=True)
        self._spinner.start()

    # --- plumbing
    def _spin(self) -> None:
        while not self._closing.is_set() and self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:
                if self._closing.is_set() or not self.context.ok():
                    return
                raise

    @staticmethod
    def _wait(future: Any, timeout_s: float | None) -> Any:
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            return None
        return future.result()

    def _in_spinner(self, call: Callable[[], Any], timeout_s: float | None) -> Any:
        """Run ``call`` on the spinner thread; what it returns, or None after ``timeout_s``. Jazzy's
        rclpy ActionClient sends a request first and registers its future after, without a lock: a
        response the spinner takes in between is dropped ("Ignoring unexpected goal response", seen once
        in a full suite) and the call never completes. Action requests therefore go out from the thread
        that spins."""
        return self._wait(self._executor.create_task(call), timeout_s)

    def close(self) -> None:
        import rclpy

        self._closing.set()
        self._spinner.join(2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self._node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "PlanClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- requests
    @staticmethod
    def request(**kwargs: Any) -> Any:
        """``build_request(**kwargs)``."""
        return build_request(**kwargs)

    @staticmethod
    def request_from_task(path: str | Path, validate: bool = True) -> Any:
        return request_from_task(path, validate)

    def wait_for_planner(self, timeout_s: float | None = None) -> bool:
        timeout_s = self.wait_s if timeout_s is None else timeout_s
        return self._service.wait_for_service(timeout_sec=timeout_s) and \
            self._action.wait_for_server(timeout_sec=timeout_s)

    # --- calls
    def plan(self, request: Any, timeout_s: float | None = None, action: bool = False,
             on_progress: Callable[[Any], None] | None = None) -> PlanOutcome:
        """Plan and wait for the answer (``timeout_s`` None = as long as it takes)."""
        if action:
            return self.send(request, on_progress).result(timeout_s)
        if not self._service.wait_for_service(timeout_sec=self.wait_s):
            raise TimeoutError(f"the planner's service /{self.node_name}/plan did not appear in {self.wait_s} s")
        response = self._wait(self._service.call_async(request), timeout_s)
        if response is None:
            raise TimeoutError(f"no answer within {timeout_s} s")
        return PlanOutcome.from_msg(response)

    def send(self, request: Any, on_progress: Callable[[Any], None] | None = None,
             timeout_s: float | None = None) -> PlanHandle:
        """Send the request as an action goal; returns once the node accepted it."""
        from tocsd_msgs.action import PlanMotion as PlanMotionAction
        from unique_identifier_msgs.msg import UUID

        if not self._action.wait_for_server(timeout_sec=self.wait_s):
            raise TimeoutError(f"the planner's action /{self.node_name}/plan_motion did not appear in {self.wait_s} s")
        goal = PlanMotionAction.Goal(robot=request.robot, environment=request.environment, goal=request.goal,
                                     options=request.options)
        progress: list = []

        def feedback(message: Any) -> None:
            progress.append(message.feedback.progress)
            if on_progress is not None:
                on_progress(message.feedback.progress)

        wait_s = self.wait_s if timeout_s is None else timeout_s
        goal_id = UUID(uuid=list(uuid.uuid4().bytes))
        sent = self._in_spinner(lambda: self._action.send_goal_async(goal, feedback, goal_id), wait_s)
        handle = None if sent is None else self._accepted_goal(sent, goal_id, wait_s)
        if handle is None:
            raise RuntimeError(f"the planner neither answered the goal nor listed it as accepted in {wait_s} s")
        if not handle.accepted:
            raise RuntimeError("the planner rejected the goal")
        return PlanHandle(self, handle, progress)

    def _accepted_goal(self, sent: Any, goal_id: Any, timeout_s: float) -> Any:
        """The goal handle from the goal response, or one made from the status topic when the node lists the
        goal (it was accepted) but its response is lost; None if neither comes within ``timeout_s``."""
        from rclpy.action.client import ClientGoalHandle
        from tocsd_msgs.action import PlanMotion as PlanMotionAction

        deadline = time.monotonic() + timeout_s
        sent.add_done_callback(self._status.notify)
        with self._status.changed:
            while not sent.done():
                if self._status.listed(goal_id):
                    self._node.get_logger().warning("the goal response was lost; the planner lists the goal as "
                                                    "accepted on its status topic: following it from there")
                    response = PlanMotionAction.Impl.SendGoalService.Response(accepted=True)
                    return ClientGoalHandle(self._action, goal_id, response)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._status.changed.wait(remaining)
            return sent.result()


def call_main(argv: Sequence[str]) -> int:
    """``tocsd call TASK.yaml [--action] [--timeout S] [--cancel-after S] [--node NAME]``."""
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="tocsd call", description="Send a YAML task to the planner node and "
                                     "print the outcome (exit 0 feasible, 1 not, 2 bad request or no node).")
    parser.add_argument("task", type=Path, help="YAML task file (robot, environment, goal, options)")
    parser.add_argument("--action", action="store_true", help="use the action (progress on stderr)")
    parser.add_argument("--timeout", type=float, default=None, help="seconds to wait for the answer")
    parser.add_argument("--cancel-after", type=float, default=None, help="action: cancel after S seconds")
    parser.add_argument("--node", default=NODE_NAME, help=f"planner node name (default {NODE_NAME})")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the node to appear")
    args = parser.parse_args(list(argv))
    try:
        request = request_from_task(args.task)
    except PlanningError as exc:
        print(f"tocsd call: {exc.code.name}: {exc.message}", file=__import__("sys").stderr)
        return 2
    import sys

    def show(p: Any) -> None:
        print(f"progress: iteration {p.iteration}, {p.evaluated} evaluated, best violations {p.best_violations}",
              file=sys.stderr)

    with PlanClient(args.node, wait_s=args.wait) as client:
        try:
            if args.action or args.cancel_after is not None:
                handle = client.send(request, on_progress=show)
                if args.cancel_after is not None:
                    deadline = time.monotonic() + args.cancel_after
                    while not handle.done and time.monotonic() < deadline:
                        time.sleep(0.05)
                    if not handle.done:
                        handle.cancel()
                outcome = handle.result(args.timeout)
            else:
                outcome = client.plan(request, args.timeout)
        except (TimeoutError, RuntimeError) as exc:
            print(f"tocsd call: {exc}", file=sys.stderr)
            return 2
    print(json.dumps(outcome.summary(), indent=1))
    if outcome.code in (ErrorCode.INVALID_REQUEST, ErrorCode.UNKNOWN_ROBOT, ErrorCode.UNKNOWN_ENVIRONMENT,
                        ErrorCode.BUSY, ErrorCode.INTERNAL_ERROR):
        return 2
    return 0 if outcome.feasible else 1
