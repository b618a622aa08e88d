r"""
Node ``mcap_recorder``: record a run's topics to a rosbag2-compatible MCAP bag.

Subscribes (``raw=True``: serialized CDR, nothing is deserialized in the hot path) to
``interfaces.recorded_topics(modules)`` and writes every message with
:class:`reconfig_insmc.bag.Rosbag2McapWriter` (docs/interfaces.md, "Recorder").

log_time of a message:

* types whose first field is ``std_msgs/Header`` (JointState, WrenchStamped, PointStamped,
  JointTrajectory, DiagnosticArray): ``header.stamp``, read straight from the CDR bytes;
* types whose first field is ``builtin_interfaces/Time`` (``rosgraph_msgs/Clock``): that time;
* ``MarkerArray``: the stamp of its first marker (the latest ``/clock`` if it is empty);
* anything else (``DiagnosticStatus`` on ``/modules``, ``/run_status``): the latest ``/clock``.

Readiness: a publisher's ``get_subscription_count()`` sees the recorder before the recorder's
reader has matched that publisher, and what is published in between is lost to the recording
(seen here once: the first 13 steps of a 1 kHz run; intermittent). So the recorder publishes,
latched, on ``~/matched`` (``/mcap_recorder/matched``) a ``DiagnosticStatus`` whose values
``matched:<topic>`` are the publishers each of its subscriptions has matched (updated within
0.1 s of a change). A sender waits until its topics are listed with >= 1 (see
:func:`matched_counts`) before the first message.

It stops when ``/run_status`` says ``finished``, ``degraded`` or ``failed`` and it has written
at least the ``count:<topic>`` messages announced there for every topic it records (exit 0),
or when ``finish_timeout_s`` of wall time has passed since that status without that (it logs
the short topics, exit 1). SIGINT/SIGTERM close the file cleanly (exit 0, with a warning). A bad
parameter prints one line ``mcap_recorder: error: ...`` and exits 2.

Usage (the JSON must reach rcl as a YAML *string*, hence the quotes; see :func:`ros_args`)::

    python -m reconfig_insmc.ros.mcap_recorder --ros-args -p output:=runs/x/bag \\
        -p "modules:=[joint1,joint2]" -p "run_meta:='{\\"config\\": \\"a\\"}'"

Why one file of this length: it is one node, its subscriptions, its stamps and its
shutdown protocol (the counts it waits for); the writing is :mod:`reconfig_insmc.bag`'s.
"""

from __future__ import annotations

import json
import math
import struct
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rclpy.task import Future

from reconfig_insmc.core import interfaces
from reconfig_insmc.ros import common as ros_common
from reconfig_insmc.bag import (
    add_run_meta,
    McapIOError,
    message_class,
    Rosbag2McapWriter,
    RUN_META_RECORD,
)
from reconfig_insmc.core.module_params import ParameterError

NODE_NAME = "mcap_recorder"
EXIT_OK, EXIT_SHORT, EXIT_USAGE = 0, 1, 2
FINAL_STATES = interfaces.FINAL_RUN_STATES
MATCHED_PREFIX = "matched:"
MATCHED_TOPIC = "~/matched"  #: /mcap_recorder/matched with the default node name

#: chunk size of the live recording (bytes): docs/benchmarks.md, "MCAP chunks"
RECORDER_CHUNK_SIZE = 64 * 1024

#: every parameter of the node
PARAMETERS: Dict[str, ros_common.Param] = {
    "output": ros_common.Param("", "bag directory (or .mcap file) to create; required"),
    "modules": ros_common.Param(
        Parameter.Type.STRING_ARRAY,
        "module names; their /<m>/state, /<m>/reference, /<m>/command are recorded",
    ),
    "run_meta": ros_common.Param(
        "{}",
        "JSON object describing the run, stored as MCAP metadata record and "
        "bag custom_data 'reconfig_insmc.run'",
    ),
    "chunk_size_bytes": ros_common.Param(
        RECORDER_CHUNK_SIZE,
        "uncompressed size at which an MCAP chunk is finished (compressed, indexed, written); "
        "64 KiB keeps each finish under a control period (768 KiB, rosbag2's, takes 5-20 ms)",
    ),
    "finish_timeout_s": ros_common.Param(
        30.0,
        "wall time to wait, after /run_status finished/failed, for the "
        "announced message counts",
        dynamic=True,
    ),
}


def ros_args(
    output: str,
    modules: Sequence[str],
    run_meta: Any = None,
    finish_timeout_s: Optional[float] = None,
) -> List[str]:
    """
    ``--ros-args`` list that starts the recorder with these parameters (quoting done right).

    ``run_meta`` is a dict (dumped as JSON) or a JSON string. rcl parses ``-p`` values as YAML,
    so the JSON is passed as a single-quoted YAML string.
    """
    args = ["--ros-args", "-p", f"output:={_yaml_quote(str(output))}"]
    if modules:
        args += ["-p", "modules:=[" + ",".join(_yaml_quote(m) for m in modules) + "]"]
    if run_meta is not None:
        text = (
            run_meta if isinstance(run_meta, str) else json.dumps(run_meta, separators=(",", ":"))
        )
        args += ["-p", f"run_meta:={_yaml_quote(text)}"]
    if finish_timeout_s is not None:
        args += ["-p", f"finish_timeout_s:={float(finish_timeout_s)!r}"]
    return args


def matched_counts(status: Any) -> Dict[str, int]:
    """``{topic: matched publishers}`` from a ``/mcap_recorder/matched`` DiagnosticStatus."""
    out = {}
    for kv in status.values:
        if kv.key.startswith(MATCHED_PREFIX):
            try:
                out[kv.key[len(MATCHED_PREFIX):]] = int(kv.value)
            except ValueError:
                pass
    return out


def _yaml_quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


# ---------------------------------------------------------------------------- stamps from CDR
_LE = struct.Struct("<iI")
_BE = struct.Struct(">iI")
_LE_U32 = struct.Struct("<I")
_BE_U32 = struct.Struct(">I")

STAMP_HEADER = "header"  # first field std_msgs/Header: stamp at payload offset 0
STAMP_TIME = "time"  # first field builtin_interfaces/Time (Clock)
STAMP_FIRST_ELEMENT = "first"  # first field a sequence of header types (MarkerArray)
STAMP_CLOCK = "clock"  # no stamp: the latest /clock


def _first_field_type(cls: Any) -> str:
    fields = cls.get_fields_and_field_types()
    return next(iter(fields.values()), "") if fields else ""


def stamp_kind(msg_type: str) -> str:
    """How the recorder finds the log time of ``pkg/msg/Type`` (one of the STAMP_* kinds)."""
    first = _first_field_type(message_class(msg_type))
    if first == "std_msgs/Header":
        return STAMP_HEADER
    if first == "builtin_interfaces/Time":
        return STAMP_TIME
    if first.startswith("sequence<") and first.endswith(">"):
        inner = first[len("sequence<"):-1].split(",")[0].strip()
        if "/" in inner:
            pkg, name = inner.split("/", 1)
            try:
                if _first_field_type(message_class(f"{pkg}/msg/{name}")) == "std_msgs/Header":
                    return STAMP_FIRST_ELEMENT
            except (ImportError, AttributeError):
                pass
    return STAMP_CLOCK


def cdr_stamp_ns(data: bytes, kind: str) -> Optional[int]:
    """
    Return the stamp (ns) of a serialized message of stamp kind ``kind``; None if it has none.

    CDR: 4 bytes of encapsulation header (byte 1: 1 = little endian), then the payload; a leading
    ``Time`` is int32 sec, uint32 nanosec; a leading sequence is a uint32 length.
    """
    if kind == STAMP_CLOCK:
        return None
    little = data[1] == 1
    if kind == STAMP_FIRST_ELEMENT:
        (length,) = (_LE_U32 if little else _BE_U32).unpack_from(data, 4)
        if length == 0:
            return None
        sec, nsec = (_LE if little else _BE).unpack_from(data, 8)
    else:
        sec, nsec = (_LE if little else _BE).unpack_from(data, 4)
    ns = sec * 1_000_000_000 + nsec
    return ns if ns >= 0 else None


# ---------------------------------------------------------------------------- node
class McapRecorder(Node):
    """Records; ``self.done`` completes with the exit code when the run's recording is complete."""

    def __init__(self, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)
        self.output, self.modules, self.run_meta_text, self.finish_timeout_s, self.chunk_size = (
            self._read_parameters()
        )
        self.topics = interfaces.recorded_topics(self.modules)
        self.done = Future()
        self.clock_ns = 0
        self.counts: Dict[str, int] = {t: 0 for t in self.topics}
        self.targets: Optional[Dict[str, int]] = None
        self.short: set = set()
        self.deadline: Optional[float] = None
        self.final_state: Optional[str] = None
        self._errors = 0
        try:
            self.writer = Rosbag2McapWriter(
                self.output,
                custom_data={RUN_META_RECORD: self.run_meta_text},
                chunk_size=self.chunk_size,
            )
        except McapIOError as exc:
            raise ParameterError(f"output: {exc}") from None
        add_run_meta(self.writer, self.run_meta_text)
        self._subs = []
        self._next_periodic = 0.0  # record_arrived: when periodic() is due (time.monotonic)
        for topic, msg_type in self.topics.items():
            self._subscribe(topic, msg_type)
        self._matched_pub = self.create_publisher(
            DiagnosticStatus, MATCHED_TOPIC, ros_common.LATCHED_QOS
        )
        self._matched: Optional[Dict[str, int]] = None
        self.update_matched()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self.periodic, clock=steady)
        self.get_logger().info(f"recording {len(self.topics)} topics to {self.writer.path}")

    def _subscribe(self, topic: str, msg_type: str) -> None:
        latched = topic in interfaces.LATCHED_TOPICS
        offered = ros_common.LATCHED_QOS if latched else ros_common.STEP_QOS
        channel = self.writer.add_topic(topic, msg_type, [offered])
        on_message = self._make_callback(topic, channel, msg_type)
        qos = ros_common.RECORDER_LATCHED_QOS if latched else ros_common.RECORDER_QOS
        self._subs.append(
            self.create_subscription(message_class(msg_type), topic, on_message, qos, raw=True)
        )

    def record_arrived(self, deadline: Optional[float] = None) -> bool:
        """
        Record the messages that have arrived, without an executor; return whether there were.

        For a process whose one thread has other work first (``arm_host``), which then spins no
        executor with this node: each subscription's messages are taken with rcl's take, as an
        executor would take them, and written by the same callback; nothing waits, and a pass
        that finds nothing costs about a microsecond per topic. ``deadline``
        (``time.perf_counter``; None: everything that has arrived) bounds it. The 0.1 s check
        of :meth:`periodic` runs here when it is due.
        """
        took = False
        for sub in self._subs:  # a module announced meanwhile appends its topics: taken too
            took = ros_common.take_arrived(sub, deadline) > 0 or took
        now = time.monotonic()
        if now >= self._next_periodic:
            self._next_periodic = now + 0.1
            self.periodic()
        return took

    def add_module(self, name: str) -> None:
        """
        Record a module that announced itself on /modules but was not in ``modules``.

        A module added to the arm while it runs: its state, reference and command.
        """
        if name in self.modules or not name or "/" in name or self.writer.closed:
            return
        self.modules.append(name)
        self.get_logger().info(f"module {name} announced: recording its topics too")
        for topic, msg_type in interfaces.recorded_topics([name]).items():
            if topic not in self.topics:
                self.topics[topic] = msg_type
                self.counts[topic] = 0
                self._subscribe(topic, msg_type)
        self.update_matched()

    def update_matched(self) -> None:
        """Publish the publishers matched per subscription if that changed."""
        matched = {sub.topic_name: sub.get_publisher_count() for sub in self._subs}
        if matched == self._matched:
            return
        self._matched = matched
        status = DiagnosticStatus(
            name=self.get_fully_qualified_name(),
            message="recording",
            hardware_id=str(self.writer.path),
        )
        status.values = [
            KeyValue(key=MATCHED_PREFIX + t, value=str(n)) for t, n in matched.items()
        ]
        self._matched_pub.publish(status)

    # ------------------------------------------------------------------ parameters
    def _read_parameters(self):
        values = ros_common.declare_parameters(self, PARAMETERS, ParameterError)
        output = values["output"]
        if not output:
            raise ParameterError(
                "parameter 'output' (bag directory) is required: -p output:=<dir>"
            )
        modules = list(values["modules"] or [])
        for m in modules:
            if not m or "/" in m:
                raise ParameterError(f"parameter 'modules': bad module name {m!r}")
        text = values["run_meta"] if values["run_meta"] is not None else "{}"
        try:
            meta = json.loads(text)
        except ValueError as exc:
            raise ParameterError(
                f"parameter 'run_meta' is not valid JSON ({exc}): {text[:80]!r}"
            ) from None
        if not isinstance(meta, dict):
            raise ParameterError(
                f"parameter 'run_meta' must be a JSON object, got {type(meta).__name__}"
            )
        timeout = values["finish_timeout_s"]
        if (
            isinstance(timeout, bool)
            or not isinstance(timeout, (int, float))
            or not (math.isfinite(timeout) and timeout > 0)
        ):
            raise ParameterError(
                f"parameter 'finish_timeout_s' must be a positive number, got {timeout!r}"
            )
        chunk = values["chunk_size_bytes"]
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1024:
            raise ParameterError(
                f"parameter 'chunk_size_bytes' must be an integer >= 1024, got {chunk!r}"
            )
        return str(output), modules, text, float(timeout), chunk

    # ------------------------------------------------------------------ hot path
    def _make_callback(self, topic: str, channel: int, msg_type: str) -> Callable[[bytes], None]:
        write = self.writer.write
        counts = self.counts
        kind = stamp_kind(msg_type)

        # the latched topics carry no stamp (log_time = the latest /clock); what follows the write
        after = {
            interfaces.RUN_STATUS: self._on_run_status,
            interfaces.MODULES: self._on_module,
        }.get(topic)
        if after is not None:

            def on_latched(data: bytes) -> None:
                try:
                    write(channel, data, self.clock_ns)
                except McapIOError as exc:
                    self._bad(topic, exc)
                    return
                counts[topic] += 1
                after(data)

            return on_latched

        is_clock = topic == interfaces.CLOCK

        def on_message(data: bytes) -> None:
            try:
                t = cdr_stamp_ns(data, kind)
                if t is None:
                    t = self.clock_ns
                elif is_clock:
                    self.clock_ns = t
                write(channel, data, t)
            except (struct.error, IndexError, McapIOError) as exc:
                self._bad(topic, exc)
                return
            n = counts[topic] = counts[topic] + 1
            if self.targets is not None:
                self._progress(topic, n)

        return on_message

    def _on_module(self, data: bytes) -> None:
        try:
            self.add_module(deserialize_message(data, DiagnosticStatus).name)
        except Exception as exc:  # noqa: BLE001 - a broken announcement is still recorded
            self._bad(interfaces.MODULES, exc)

    def _bad(self, topic: str, exc: Exception) -> None:
        self._errors += 1
        if self._errors <= 10:
            self.get_logger().error(f"{topic}: message not recorded: {exc}")

    # ------------------------------------------------------------------ end of the run
    def _on_run_status(self, data: bytes) -> None:
        try:
            status = deserialize_message(data, DiagnosticStatus)
        except Exception as exc:  # noqa: BLE001 - a broken status must not stop the recording
            self._bad(interfaces.RUN_STATUS, exc)
            return
        if status.message not in FINAL_STATES or self.targets is not None:
            return
        targets: Dict[str, int] = {}
        for kv in status.values:
            if not kv.key.startswith(interfaces.COUNT_PREFIX):
                continue
            topic = kv.key[len(interfaces.COUNT_PREFIX):]
            try:
                targets[topic] = int(kv.value)
            except ValueError:
                self.get_logger().warning(
                    f"/run_status: {kv.key} = {kv.value!r} is not a count; ignored"
                )
                continue
            if topic not in self.topics:
                self.get_logger().warning(
                    f"/run_status announces {topic} which is not recorded; ignored"
                )
                del targets[topic]
        self.final_state = status.message
        self.deadline = time.monotonic() + self.finish_timeout_s
        self.short = {t for t, n in targets.items() if self.counts[t] < n}
        self.targets = targets
        self.get_logger().info(
            f"run {status.message}; waiting for {len(self.short)} topic(s) to "
            f"reach the announced counts"
        )
        if not self.short:
            self._complete()

    def _progress(self, topic: str, n: int) -> None:
        if topic in self.short and n >= self.targets[topic]:
            self.short.discard(topic)
            if not self.short:
                self._complete()

    def _complete(self) -> None:
        if not self.done.done():
            wait = time.monotonic() - (self.deadline - self.finish_timeout_s)
            self.get_logger().info(
                f"all announced messages recorded ({wait:.3f} s after the final status)"
            )
            self.done.set_result(EXIT_OK)

    def periodic(self) -> None:
        """Each 0.1 s of wall time: the finish deadline, and what the readers matched."""
        self.check_deadline()
        if not self.writer.closed:
            self.update_matched()

    def check_deadline(self) -> None:
        """Complete ``done`` with EXIT_SHORT if the finish timeout has passed."""
        if self.deadline is not None and not self.done.done() and time.monotonic() > self.deadline:
            missing = ", ".join(
                f"{t} {self.counts[t]}/{self.targets[t]}" for t in sorted(self.short)
            )
            self.get_logger().error(
                f"timed out after {self.finish_timeout_s:g} s waiting for "
                f"announced messages; short topics: {missing}"
            )
            self.done.set_result(EXIT_SHORT)

    def close(self) -> None:
        """Close the bag (idempotent) and log the per-topic counts."""
        if self.writer.closed:
            return
        subs, self._subs = self._subs, []
        for sub in subs:
            self.destroy_subscription(sub)
        self.writer.close()
        per_topic = ", ".join(f"{t}: {n}" for t, n in self.counts.items())
        self.get_logger().info(
            f"closed {self.writer.path} ({self.writer.message_count} messages; {per_topic})"
        )

    def run_process(self, stop: list, executor=None) -> int:
        """
        Record until the run is complete or a signal; return the exit code.

        ``executor``: one that already holds this node and the others of this process
        (``arm_host``); None: a new one, for this node.
        """
        own = executor is None
        if own:
            executor = ros_common.events_executor()
            executor.add_node(self)
        code = EXIT_OK
        while not stop and not self.done.done() and rclpy.ok():
            if interfaces.supervisor_gone():
                stop.append("supervisor gone")
                break
            executor.spin_until_future_complete(self.done, timeout_sec=0.1)
        if stop:
            self.get_logger().warning(f"{stop[0]}: closing the recording early")
        elif self.done.done():
            code = self.done.result()
        if own:
            executor.remove_node(self)
            executor.shutdown(timeout_sec=5.0)
        return code

    def close_process(self, code: int) -> int:
        """Close the bag; return ``code``, or EXIT_SHORT if the bag cannot be completed."""
        try:
            self.close()
        except McapIOError as exc:
            print(f"{NODE_NAME}: error: {exc}", file=sys.stderr)
            return EXIT_SHORT
        return code


def main(args=None) -> int:
    """Run the recorder (``--ros-args`` in ``args``); return the exit code."""
    return ros_common.run_node(NODE_NAME, McapRecorder, args, (ParameterError,))


if __name__ == "__main__":
    sys.exit(main())
