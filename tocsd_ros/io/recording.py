"""Plan recordings on disk: crash-safe MCAP writing, listing and recovering partial files, loading plans.

No rclpy and nothing from ``tocsd_ros.ros`` here: this module moves messages given as plain dicts with
their ``ros2msg`` schema text (``tocsd_ros.ros.messages`` builds both; ``tocsd_ros.ros.recorder`` records
a plan) and reads back the plan-result JSON (``tocsd_ros.io.serialization``).

One plan = one file ``<UTC time>_<plan_id>.mcap`` in the recording directory, written as
``<name>.mcap.partial`` and renamed atomically when closed. Crash safety: every message goes into its own
small chunk, written and flushed to the OS as soon as it is recorded (the request first), so a process
killed mid-plan (even with SIGKILL) leaves a ``.partial`` whose complete messages all read back;
``recover()`` (``tocsd recover FILE``) rewrites such a file as a valid MCAP with summary and index.

Topics (every type a plain message type, so rosbags, mcap_ros2 and rosbag2 all decode every channel):

===========================  ====================================  ==================================
topic                        type                                  content
===========================  ====================================  ==================================
/tocsd/request               tocsd_msgs/msg/PlanRequest            the request as received
/tocsd/progress              tocsd_msgs/msg/PlanProgress           after every evaluated candidate
/tocsd/joint_trajectory      trajectory_msgs/msg/JointTrajectory   the planned joints
/tocsd/base_trajectory       trajectory_msgs/msg/MultiDOFJoint...  the floating base ('base')
/tocsd/contact_sequence      tocsd_msgs/msg/ContactSequence        the contact schedule
/tocsd/result                tocsd_msgs/msg/PlanResult             what the client got
/tocsd/plan_result           std_msgs/msg/String                   JSON, everything ``load_plan`` needs
/robot_description           std_msgs/msg/String                   URDF, mesh URIs made file://
/joint_states, /tf           sensor_msgs/JointState, tf2_msgs/TFM  one sample per trajectory node
/tocsd/markers               visualization_msgs/msg/MarkerArray    surfaces (cubes), forces (arrows)
===========================  ====================================  ==================================
"""
from __future__ import annotations

import os
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer as RawWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

from ..core.environment import Environment
from ..core.planner import PlanResult
from .serialization import environment_from_result_json, result_from_json

TOPICS = {
    "request": ("/tocsd/request", "tocsd_msgs/msg/PlanRequest"),
    "progress": ("/tocsd/progress", "tocsd_msgs/msg/PlanProgress"),
    "joint_trajectory": ("/tocsd/joint_trajectory", "trajectory_msgs/msg/JointTrajectory"),
    "base_trajectory": ("/tocsd/base_trajectory", "trajectory_msgs/msg/MultiDOFJointTrajectory"),
    "contact_sequence": ("/tocsd/contact_sequence", "tocsd_msgs/msg/ContactSequence"),
    "result": ("/tocsd/result", "tocsd_msgs/msg/PlanResult"),
    "plan_result": ("/tocsd/plan_result", "std_msgs/msg/String"),
    "robot_description": ("/robot_description", "std_msgs/msg/String"),
    "joint_states": ("/joint_states", "sensor_msgs/msg/JointState"),
    "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
    "markers": ("/tocsd/markers", "visualization_msgs/msg/MarkerArray"),
}
PARTIAL_SUFFIX = ".partial"
# Every message closes its chunk (a chunk is written once it holds more than this many bytes), so nothing
# recorded waits in memory; rosbag2 flushes small chunks for the same reason.
CHUNK_BYTES = 1


def recording_name(plan_id: str, when: datetime | None = None) -> str:
    when = when or datetime.now(timezone.utc)
    return f"{when.strftime('%Y%m%dT%H%M%S.%fZ')}_{plan_id}.mcap"


class CrashSafeMcap:
    """An MCAP file written as ``<path>.partial``: each message flushed as it comes, renamed on close."""

    def __init__(self, path: str | os.PathLike, schema_text: Callable[[str], str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self._schema_text = schema_text
        self._file = open(self.partial_path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES)
        self._schemas: dict[str, Any] = {}
        self.closed = False
        self._file.flush()

    def write(self, topic: str, type_name: str, message: dict, log_time_ns: int | None = None) -> None:
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_msgdef(type_name, self._schema_text(type_name))
        stamp = time.time_ns() if log_time_ns is None else log_time_ns
        self._writer.write_message(topic, self._schemas[type_name], message, log_time=stamp, publish_time=stamp)
        self._file.flush()  # in the OS now: survives the process being killed

    def close(self) -> Path:
        """Write the summary and index, fsync, and rename ``.partial`` to the final name atomically."""
        if not self.closed:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self.partial_path, self.path)
            self.closed = True
        return self.path


# ---------------------------------------------------------------------------------------------
# partial recordings
# ---------------------------------------------------------------------------------------------
def find_partial_recordings(directory: str | os.PathLike) -> list[Path]:
    directory = Path(directory).expanduser()
    return sorted(directory.glob(f"*.mcap{PARTIAL_SUFFIX}")) if directory.is_dir() else []


def iter_complete_records(path: str | os.PathLike) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """(schema, channel, message) of every complete message of an MCAP file, finished or not: a file cut
    short by a crash yields everything before the cut."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as stream:
        reader = StreamReader(stream, skip_magic=False, emit_chunks=False)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    channel = channels[record.channel_id]
                    yield schemas.get(channel.schema_id), channel, record
        except (McapError, EOFError, ValueError, OSError, Exception) as exc:  # the cut: stop there
            if not _is_truncation(exc):
                raise


def _is_truncation(exc: BaseException) -> bool:
    """Errors a file cut mid-record produces (short reads, a chunk failing its CRC or decompression)."""
    return not isinstance(exc, (KeyboardInterrupt, MemoryError))


def recover(path: str | os.PathLike, out: str | os.PathLike | None = None) -> tuple[Path, int]:
    """Rewrite a ``.partial`` (or any damaged) recording as a valid, indexed MCAP; returns (path, messages).

    The output defaults to the name without ``.partial``; the partial file is removed once the output is
    complete. Message bytes, schemas and channels are copied unchanged."""
    path = Path(path)
    if out is None:
        name = path.name[:-len(PARTIAL_SUFFIX)] if path.name.endswith(PARTIAL_SUFFIX) else path.stem + ".recovered.mcap"
        out = path.with_name(name)
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    count = 0
    with open(tmp, "wb") as stream:
        writer = RawWriter(stream)
        writer.start(profile="ros2", library="tocsd_ros recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, message in iter_complete_records(path):
            if channel.id not in channel_ids:
                sid = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schema_ids[schema.id]
                channel_ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, sid,
                                                                  dict(channel.metadata))
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
            count += 1
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, out)
    if path.name.endswith(PARTIAL_SUFFIX) and out != path:
        path.unlink()
    return out, count


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------
def _plan_result_text(path: str | os.PathLike) -> str:
    topic = TOPICS["plan_result"][0]
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(topics=[topic]):
            return decoded.data
    raise ValueError(f"{path}: no {topic} message (the plan produced no result, or the file is not a tocsd plan)")


def load_plan(path: str | os.PathLike) -> PlanResult:
    """The PlanResult recorded in a .mcap (from its /tocsd/plan_result topic)."""
    return result_from_json(_plan_result_text(path))


def load_plan_robot(path: str | os.PathLike) -> str | None:
    """The robot named by the recorded request ("" there = the node's default; None: no request recorded)."""
    topic = TOPICS["request"][0]
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(topics=[topic]):
            return decoded.robot
    return None


def load_plan_environment(path: str | os.PathLike) -> Environment | None:
    """The environment the plan was made in, as recorded (None for recordings that carry none)."""
    return environment_from_result_json(_plan_result_text(path))

