"""Shared ROS 2 interface definitions: topic names, QoS profiles, stamps (docs/interfaces.md).

Only the ROS nodes, the runner and the MCAP tools import this module.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

#: set by the runner to its PID: a node whose supervisor has gone stops by itself
SUPERVISOR_ENV = "RECONFIG_INSMC_SUPERVISOR_PID"

# --- topics (relative names resolve in the node's namespace) ---------------------------------
STATE = "state"                  # sensor_msgs/JointState, simulator -> module, per module namespace
REFERENCE = "reference"          # trajectory_msgs/JointTrajectory, simulator -> module
COMMAND = "command"              # sensor_msgs/JointState, module -> simulator
MODULES = "/modules"             # diagnostic_msgs/DiagnosticStatus, module announcements (latched)
CLOCK = "/clock"                 # rosgraph_msgs/Clock
JOINT_STATES = "/joint_states"   # sensor_msgs/JointState, every joint of the arm
CONSTRAINT_FORCE = "/constraint_force"        # geometry_msgs/WrenchStamped
EE_ACTUAL = "/end_effector/actual"            # geometry_msgs/PointStamped
EE_DESIRED = "/end_effector/desired"          # geometry_msgs/PointStamped
DIAGNOSTICS = "/diagnostics"                  # diagnostic_msgs/DiagnosticArray
MARKERS = "/arm_markers"                      # visualization_msgs/MarkerArray
RUN_STATUS = "/run_status"                    # diagnostic_msgs/DiagnosticStatus (latched)
RECORDER_MATCHED = "/mcap_recorder/matched"   # diagnostic_msgs/DiagnosticStatus (latched): matched:<topic>

WORLD_FRAME = "world"

# --- QoS -----------------------------------------------------------------------------------
#: step data: reliable, volatile; a reliable writer with KEEP_LAST drops unacknowledged samples
#: once its history is full, so the depth covers a recorder that falls 1000 messages behind
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: announcements and run status: the last value reaches late joiners
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: the recorder keeps everything until it is written
RECORDER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
RECORDER_LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                  reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)


def step_time_ns(k: int, period_ns: int) -> int:
    """Sim time of step k (integer ns): exact, so stamps of step k compare equal everywhere."""
    return k * period_ns


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def duration_to_ns(d) -> int:
    """builtin_interfaces/Duration -> integer ns."""
    return int(d.sec) * 1_000_000_000 + int(d.nanosec)


def ns_to_stamp(ns: int, stamp) -> None:
    """Fill a builtin_interfaces/Time in place from integer ns."""
    stamp.sec = int(ns // 1_000_000_000)
    stamp.nanosec = int(ns % 1_000_000_000)


def module_topics(module: str) -> dict[str, str]:
    """Absolute names of a module's own topics (namespace ``/<module>``)."""
    return {"state": f"/{module}/{STATE}", "reference": f"/{module}/{REFERENCE}",
            "command": f"/{module}/{COMMAND}"}


def recorded_topics(modules: list[str]) -> dict[str, str]:
    """Every topic of a run and its type, as the recorder subscribes to them."""
    topics = {CLOCK: "rosgraph_msgs/msg/Clock", JOINT_STATES: "sensor_msgs/msg/JointState",
              CONSTRAINT_FORCE: "geometry_msgs/msg/WrenchStamped",
              EE_ACTUAL: "geometry_msgs/msg/PointStamped", EE_DESIRED: "geometry_msgs/msg/PointStamped",
              DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray", MARKERS: "visualization_msgs/msg/MarkerArray",
              MODULES: "diagnostic_msgs/msg/DiagnosticStatus", RUN_STATUS: "diagnostic_msgs/msg/DiagnosticStatus"}
    for m in modules:
        t = module_topics(m)
        topics[t["state"]] = "sensor_msgs/msg/JointState"
        topics[t["reference"]] = "trajectory_msgs/msg/JointTrajectory"
        topics[t["command"]] = "sensor_msgs/msg/JointState"
    return topics


LATCHED_TOPICS = (MODULES, RUN_STATUS)


def supervisor_gone() -> bool:
    """True when this node was started by a runner that no longer exists (it was killed): the
    node then stops by itself instead of running on as an orphan."""
    pid = os.environ.get(SUPERVISOR_ENV)
    return bool(pid) and os.getppid() != int(pid)


def events_executor(context=None):
    """rclpy's EventsExecutor (the nodes' executor), or a SingleThreadedExecutor where an older
    rclpy has none. rclpy 7.1.6: spin it with spin_once in the main thread; its spin() delivers
    no callbacks to a node with use_sim_time, and it cannot spin in a background thread."""
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)


def declare_parameters(node, spec: dict, dynamic=(), error=ValueError) -> dict:
    """Declare every parameter of ``spec`` (name -> (default or Parameter.Type, description)) on
    ``node`` and return their values; an unset typed parameter gives None. ``dynamic``: names
    that accept int or float. A value of the wrong type raises ``error`` naming the parameter."""
    from rclpy.exceptions import (InvalidParameterTypeException, ParameterException,
                                  ParameterUninitializedException)
    from rcl_interfaces.msg import ParameterDescriptor
    values = {}
    for name, (default, description) in spec.items():
        descriptor = ParameterDescriptor(description=description, dynamic_typing=name in dynamic)
        try:
            node.declare_parameter(name, default, descriptor)
            values[name] = node.get_parameter(name).value
        except ParameterUninitializedException:
            values[name] = None
        except (InvalidParameterTypeException, ParameterException, TypeError, ValueError) as exc:
            raise error(f"parameter {name!r}: {exc}") from None
    return values


def init_rclpy(node_name: str, args=None) -> bool:
    """rclpy.init without rclpy's own signal handlers (the caller uses :func:`stop_signals`).

    Malformed ``--ros-args`` print one error line naming the node and return False."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl reports malformed --ros-args as RCLError
        print(f"{node_name}: error: bad arguments: {exc}", file=sys.stderr)
        return False
    return True


@contextlib.contextmanager
def stop_signals():
    """SIGINT and SIGTERM append their name to the yielded list instead of raising, so a node
    can finish what it holds (close a recording) before it exits."""
    received: list[str] = []

    def on_signal(signum, _frame):
        received.append(signal.Signals(signum).name)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
