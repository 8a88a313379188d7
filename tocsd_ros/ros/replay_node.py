"""``replay FILE.mcap [--rate R] [--loop] [--hold S]``: republish a recorded plan.

Republishes the recorded trajectories, contact sequence, joint states, markers, robot description and
/tf (world -> base link, ``tf2_msgs/TFMessage``, built into the venv by ``make setup``) on their recorded topics, with their recorded timing scaled by
``--rate`` (0 = as fast as possible). The exact recorded CDR bytes are published, so subscribers get
exactly the recorded messages. Final results and the robot description are transient local (depth 1),
so late subscribers get them too; after the last pass the node stays up ``--hold`` seconds for them.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from mcap.reader import make_reader
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..io.recording import TOPICS

NODE_NAME = "tocsd_replay"
REPLAYED = ("joint_trajectory", "base_trajectory", "contact_sequence", "joint_states", "tf", "markers",
            "robot_description")
LATCHED = ("joint_trajectory", "base_trajectory", "contact_sequence", "robot_description")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="replay", description=__doc__.split("\n\n")[1])
    parser.add_argument("file", type=Path, help="a .mcap recorded by the planner node or `tocsd plan`")
    parser.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast; 0 = no waiting)")
    parser.add_argument("--loop", action="store_true", help="repeat until interrupted")
    parser.add_argument("--hold", type=float, default=2.0,
                        help="seconds to stay up after the last pass, for late subscribers (default 2)")
    parser.add_argument("--start-delay", type=float, default=0.0,
                        help="seconds to wait at most before the first pass, ending as soon as every replayed "
                             "volatile topic (joint states, tf, markers) has a subscriber (default 0: start at once)")
    args = parser.parse_args(argv)
    if args.rate < 0 or args.hold < 0 or args.start_delay < 0:
        parser.error("--rate, --hold and --start-delay must be >= 0")
    if not args.file.is_file():
        parser.error(f"no such file: {args.file}")
    return args


def _message_type(type_name: str) -> Any:
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def read_recorded(path: Path) -> list[tuple[str, str, int, bytes]]:
    """(topic, type, log time ns, CDR bytes) of the replayed topics, in log-time order."""
    topics = [TOPICS[key][0] for key in REPLAYED]
    with open(path, "rb") as stream:
        return [(channel.topic, schema.name, message.log_time, message.data)
                for schema, channel, message in make_reader(stream).iter_messages(topics=topics, log_time_order=True)]


class ReplayNode(Node):
    def __init__(self, messages: list[tuple[str, str, int, bytes]]) -> None:
        super().__init__(NODE_NAME)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        latched_topics = {TOPICS[key][0] for key in LATCHED}
        self.publishers_by_topic: dict[str, Any] = {}
        skipped: set[str] = set()
        for topic, type_name, _, _ in messages:
            if topic in self.publishers_by_topic or topic in skipped:
                continue
            try:
                msg_type = _message_type(type_name)
            except (ImportError, AttributeError):
                skipped.add(topic)
                self.get_logger().info(f"skipping {topic}: its type {type_name} cannot be imported here")
                continue
            self.publishers_by_topic[topic] = self.create_publisher(
                msg_type, topic, latched if topic in latched_topics else 50)
        self.messages = [m for m in messages if m[0] in self.publishers_by_topic]
        self.live_publishers = [pub for topic, pub in self.publishers_by_topic.items() if topic not in latched_topics]

    def live_topics_subscribed(self) -> bool:
        """Whether every volatile topic has a subscriber (latched ones reach late subscribers anyway)."""
        return all(pub.get_subscription_count() > 0 for pub in self.live_publishers)

    def play(self, rate: float) -> None:
        """One pass: publish each message at its recorded offset from the first, divided by ``rate``."""
        if not self.messages:
            return
        first = self.messages[0][2]
        start = time.monotonic()
        for topic, _, log_time, data in self.messages:
            if not rclpy.ok():
                return  # interrupted: the context is shut down
            if rate > 0:
                delay = start + (log_time - first) * 1e-9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            self.publishers_by_topic[topic].publish(data)  # bytes: published as recorded


def replay_main(argv: list[str] | None = None) -> int:
    """Entry point shared by the ``replay`` executable and ``tocsd replay``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    args = parse_args(argv[:len(argv) - len(ros_args)])
    messages = read_recorded(args.file)
    rclpy.init(args=["replay", *ros_args])
    node: ReplayNode | None = None
    try:
        node = ReplayNode(messages)
        node.get_logger().info(f"replaying {len(node.messages)} messages from {args.file} "
                               f"(rate {args.rate or 'max'}{', loop' if args.loop else ''})")
        # Discovery takes longer on a loaded machine (a fixed 2 s once lost every volatile message).
        deadline = time.monotonic() + args.start_delay
        while rclpy.ok() and time.monotonic() < deadline and not node.live_topics_subscribed():
            rclpy.spin_once(node, timeout_sec=0.05)
        while True:
            node.play(args.rate)
            if not args.loop:
                break
        deadline = time.monotonic() + args.hold
        while rclpy.ok() and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    return replay_main(argv)


if __name__ == "__main__":
    sys.exit(main())
