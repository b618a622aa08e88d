"""
Names of the ROS 2 interface: topics, frames, keys, and the sim-time arithmetic of stamps.

Plain strings and integer arithmetic, no ROS import, so that the nodes, the recorder, the MCAP
tools and the analysis share one definition (docs/interfaces.md).
"""

from __future__ import annotations

import os

#: set by the runner to its PID: a node whose supervisor has gone stops by itself
SUPERVISOR_ENV = "RECONFIG_INSMC_SUPERVISOR_PID"

# --- topics (relative names resolve in the node's namespace) ---------------------------------
STATE = "state"  # sensor_msgs/JointState, simulator -> module, per module namespace
REFERENCE = "reference"  # trajectory_msgs/JointTrajectory, simulator -> module
COMMAND = "command"  # sensor_msgs/JointState, module -> simulator
MODULES = "/modules"  # diagnostic_msgs/DiagnosticStatus, module announcements (latched)
CLOCK = "/clock"  # rosgraph_msgs/Clock
JOINT_STATES = "/joint_states"  # sensor_msgs/JointState, every joint of the arm
CONSTRAINT_FORCE = "/constraint_force"  # geometry_msgs/WrenchStamped
EE_ACTUAL = "/end_effector/actual"  # geometry_msgs/PointStamped
EE_DESIRED = "/end_effector/desired"  # geometry_msgs/PointStamped
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray
MARKERS = "/arm_markers"  # visualization_msgs/MarkerArray
RUN_STATUS = "/run_status"  # diagnostic_msgs/DiagnosticStatus (latched)
RECORDER_MATCHED = (
    "/mcap_recorder/matched"  # diagnostic_msgs/DiagnosticStatus (latched): matched:<topic>
)

WORLD_FRAME = "world"
ROBOT_DESCRIPTION = "/robot_description"  # std_msgs/String (latched): URDF of the current arm

#: version of this interface, recorded in the run description (``interface_version``); a
#: recording without it is version 1.
#: 1: one reference message per module and step (header.stamp = t_k, one point).
#: 2: the reference goes ahead in chunks (header.stamp = the episode's start, one point per
#:    step, sample time = header.stamp + time_from_start); per step only state and command.
#: 3: a module's announcement on /modules carries ``interface_version`` (the simulator refuses
#:    a module of another version) and names its command writer (``writer``); a module node
#:    deactivated announces itself ``inactive`` (the simulator holds its torque); the state of
#:    a module whose torque the simulator holds carries that torque in ``effort``; the other
#:    step topics are those of version 2.
INTERFACE_VERSION = 3
INTERFACE_VERSION_KEY = "interface_version"
REFERENCE_CHUNK_STEPS = 100  #: samples per reference chunk the simulator sends


def interface_version(run_meta: dict) -> int:
    """Return the interface version a run description says its recording uses (default 1)."""
    try:
        return int(run_meta.get(INTERFACE_VERSION_KEY, 1))
    except (TypeError, ValueError):
        return 1


# --- keys --------------------------------------------------------------------------------------
#: MCAP metadata record (and bag custom_data key) holding the run description, as JSON
RUN_META_RECORD = "reconfig_insmc.run"
RUN_META_KEY = "json"  #: the key of the run description in that record
COUNT_PREFIX = "count:"  #: /run_status values: count:<topic> = messages published on <topic>
PLANT_EVENT_PREFIX = "plant_simulator/"  #: /diagnostics status names of the plant's events
PLANT_STATUS = "plant_simulator/plant"  #: the plant's periodic status (not an event)
LEAVING = "leaving"  #: message of the last /modules announcement of a module that stops
INACTIVE = "inactive"  #: message of the /modules announcement of a module node deactivated
#: the final ``/run_status`` messages: every step run (``finished``), every step run but a
#: module lost and not rejoined (``degraded``), or the run stopped early (``failed``)
FINAL_RUN_STATES = ("finished", "degraded", "failed")
PARAM_PREFIX = "param:"  #: /modules announcement values: param:<name> = JSON value
#: a module node's parameter: configure and activate itself at start (true, the runner's own
#: processes) or wait for ``~/change_state`` (false: arm_host or launch drives its transitions)
AUTOSTART = "autostart"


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
    return {
        "state": f"/{module}/{STATE}",
        "reference": f"/{module}/{REFERENCE}",
        "command": f"/{module}/{COMMAND}",
    }


def recorded_topics(modules: list[str]) -> dict[str, str]:
    """Every topic of a run and its type, as the recorder subscribes to them."""
    topics = {
        CLOCK: "rosgraph_msgs/msg/Clock",
        JOINT_STATES: "sensor_msgs/msg/JointState",
        CONSTRAINT_FORCE: "geometry_msgs/msg/WrenchStamped",
        EE_ACTUAL: "geometry_msgs/msg/PointStamped",
        EE_DESIRED: "geometry_msgs/msg/PointStamped",
        DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
        MARKERS: "visualization_msgs/msg/MarkerArray",
        MODULES: "diagnostic_msgs/msg/DiagnosticStatus",
        RUN_STATUS: "diagnostic_msgs/msg/DiagnosticStatus",
        ROBOT_DESCRIPTION: "std_msgs/msg/String",
    }
    for m in modules:
        t = module_topics(m)
        topics[t["state"]] = "sensor_msgs/msg/JointState"
        topics[t["reference"]] = "trajectory_msgs/msg/JointTrajectory"
        topics[t["command"]] = "sensor_msgs/msg/JointState"
    return topics


LATCHED_TOPICS = (MODULES, RUN_STATUS, ROBOT_DESCRIPTION)


def supervisor_gone() -> bool:
    """
    Tell whether the runner that started this node no longer exists.

    True when the runner was killed: the node then stops by itself instead of running on as an
    orphan.
    """
    pid = os.environ.get(SUPERVISOR_ENV)
    return bool(pid) and os.getppid() != int(pid)
