"""
A stand-in ROS peer for the fault tests (run as a separate process; prints one JSON line).

    python _fake_peer.py module NAME INDEX TYPE ANSWER_STEPS EFFORT [VERSION]
        announces a module, answers the first ANSWER_STEPS states with EFFORT, then stays silent;
        VERSION: the interface version it announces (default: the current one; "none": no
        version, as versions 1 and 2 announced).
    python _fake_peer.py simulator NAME
        feeds module NAME the states and references of FEED (good ones and bad ones); reports
        the module's commands and diagnostics.
"""

import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from reconfig_insmc.core import interfaces
from reconfig_insmc.ros import common as rc


def spin_for(node, seconds, until=lambda: False):
    end = time.monotonic() + seconds
    while time.monotonic() < end and not until():
        rclpy.spin_once(node, timeout_sec=0.02)


def fake_module(name, index, type_name, answer_steps, effort, version=None):
    node = Node("controller", namespace=f"/{name}")
    pub = node.create_publisher(JointState, interfaces.COMMAND, rc.STEP_QOS)
    answered = [0]

    def on_state(msg):
        if answered[0] < answer_steps:
            cmd = JointState(name=[name + "_motor"], effort=[effort])
            cmd.header.stamp = msg.header.stamp
            pub.publish(cmd)
            answered[0] += 1

    node.create_subscription(JointState, interfaces.STATE, on_state, rc.STEP_QOS)
    node.create_subscription(JointTrajectory, interfaces.REFERENCE, lambda m: None, rc.STEP_QOS)
    ann = node.create_publisher(DiagnosticStatus, interfaces.MODULES, rc.LATCHED_QOS)
    s = DiagnosticStatus(name=name, hardware_id=type_name, message="module announcement")
    from reconfig_insmc.core.config import load_arm_config

    m = load_arm_config("a").modules[index]  # mounted as in configuration A
    s.values = [
        KeyValue(key="index", value=str(index)),
        KeyValue(key="type", value=type_name),
        KeyValue(key="controller", value="fake"),
        KeyValue(
            key="mount",
            value=json.dumps({"xyz_m": list(m.mount_xyz), "rpy_rad": list(m.mount_rpy)}),
        ),
        KeyValue(key="instance", value=f"fake-{time.time_ns()}"),
    ]
    version = str(interfaces.INTERFACE_VERSION) if version is None else version
    if version != "none":
        s.values.append(KeyValue(key=interfaces.INTERFACE_VERSION_KEY, value=version))
    ann.publish(s)
    print(json.dumps({"ready": True}), flush=True)
    spin_for(node, 120.0)


#: what fake_simulator feeds the module, step by step: (label, stamp step k, link q, motor theta,
#: dq, dtheta, reference (position, velocity, acceleration), positions override)
FEED = [
    ("non-finite state", 0, 0.1, 10.0, 0.0, float("nan"), (0.1, 0.0, 0.0), None),
    ("good", 1, 0.1, 10.0, 0.0, 0.0, (0.1, 0.0, 0.0), None),
    ("malformed state", 2, 0.1, 10.0, 0.0, 0.0, (0.1, 0.0, 0.0), [0.1]),
    ("stamp out of order", 1, 0.1, 10.0, 0.0, 0.0, (0.1, 0.0, 0.0), None),
    ("non-finite reference", 3, 0.1, 10.0, 0.0, 0.0, (0.1, 0.0, float("inf")), None),
    ("far from the reference", 4, 0.1, 10.0, 0.0, 0.0, (3.0, 50.0, 0.0), None),
    ("good again", 5, 0.1, 10.0, 0.0, 0.0, (0.1, 0.0, 0.0), None),
]


def fake_simulator(name):
    node = Node("probe_simulator")
    got, diags = [], []
    node.create_subscription(
        JointState,
        f"/{name}/command",
        lambda m: got.append([interfaces.stamp_to_ns(m.header.stamp), list(m.effort)]),
        rc.STEP_QOS,
    )
    node.create_subscription(
        DiagnosticArray,
        interfaces.DIAGNOSTICS,
        lambda m: diags.extend(s.message for s in m.status),
        rc.STEP_QOS,
    )
    ps = node.create_publisher(JointState, f"/{name}/state", rc.STEP_QOS)
    pr = node.create_publisher(JointTrajectory, f"/{name}/reference", rc.STEP_QOS)
    spin_for(
        node,
        30.0,
        lambda: ps.get_subscription_count() > 0
        and pr.get_subscription_count() > 0
        and node.count_publishers(f"/{name}/command") > 0
        and node.count_publishers(interfaces.DIAGNOSTICS) > 0,
    )
    spin_for(node, 0.5)
    for label, k, q, theta, dq, dtheta, (yr, dyr, ddyr), positions in FEED:
        st = JointState(
            name=[name, name + "_motor"], position=positions or [q, theta], velocity=[dq, dtheta]
        )
        interfaces.ns_to_stamp(k * 1_000_000, st.header.stamp)
        # a chunk of one sample: header.stamp = the episode's start (0), sample time t_k
        ref = JointTrajectory(joint_names=[name])
        pt = JointTrajectoryPoint(positions=[yr], velocities=[dyr], accelerations=[ddyr])
        interfaces.ns_to_stamp(k * 1_000_000, pt.time_from_start)
        ref.points = [pt]
        n_cmd, n_diag = len(got), len(diags)
        pr.publish(ref)
        ps.publish(st)
        spin_for(node, 1.5, lambda: len(got) > n_cmd or len(diags) > n_diag)
        spin_for(node, 0.1)
    spin_for(node, 0.5)
    print(json.dumps({"commands": got, "diagnostics": diags}), flush=True)


if __name__ == "__main__":
    rclpy.init()
    try:
        if sys.argv[1] == "module":
            fake_module(
                sys.argv[2], int(sys.argv[3]), sys.argv[4], int(sys.argv[5]), float(sys.argv[6]),
                *sys.argv[7:8],
            )
        else:
            fake_simulator(sys.argv[2])
    finally:
        rclpy.try_shutdown()
