"""
The module node's callbacks, without ROS traffic: a state that comes before its step's sample.

``replay --verify`` (and a run's first step) may deliver step k's state before the reference
chunk that holds step k's sample: they travel on different topics. The node keeps the state
and computes once the chunk is in; the commands are those of the other order, byte for byte.
The messages are built and serialized by rclpy, independently of ``reconfig_insmc.ros.cdr``.
"""

from __future__ import annotations

import types

import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from reconfig_insmc.core.config import load_arm_config  # noqa: E402
from reconfig_insmc.core.module_params import (  # noqa: E402
    controller_from_parameters,
    module_parameters,
)
from reconfig_insmc.core.step_clock import StepClock  # noqa: E402
from reconfig_insmc.ros import cdr  # noqa: E402
from reconfig_insmc.ros.module_controller import ModuleController  # noqa: E402

H_NS = 1_000_000


def _node():
    cfg = load_arm_config("a")
    params = module_parameters(cfg.modules[0], 0, "insmc", cfg.simulation.control_period)
    params["module"] = "joint1"
    node = types.SimpleNamespace(
        params=params,
        controller=controller_from_parameters(params),
        torque_limit=float(params["nominal.torque_limit_nm"]),
        gamma=float(params["nominal.gear_ratio"]),
        _refs={}, _states={}, _episode_start=-1, _last_k_ns=-1, _last_tau_ns=-1,
        _last_u=float("nan"), _events_sent=0, episodes=0, sent=[], warnings=[],
        _command=cdr.joint_state_layout(["joint1_motor"], 0, 0, 1),
        kind="insmc", failure="", _needs_reset=True, _overrun=0, _announce_on=False,
        _step_clock=StepClock(cfg.simulation.control_period),
        active=True, held_torque=None, _held_ns=-1, _fresh=False,
        pub_announce=object(),
    )
    node.pub_command = types.SimpleNamespace(publish=node.sent.append)
    node.warn = lambda text, level=None: node.warnings.append(text)
    for name in ("on_state", "on_reference", "compute", "new_episode", "law_failed", "_held_at",
                 "_period_ns"):
        setattr(node, name, getattr(ModuleController, name).__get__(node))
    node.get_logger = lambda: types.SimpleNamespace(info=lambda *_: None)
    return node


def _state(k: int, q: float, gamma: float) -> bytes:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * H_NS, 10**9)
    m.name = ["joint1", "joint1_motor"]
    m.position = [q, q * gamma + 1e-3 * k]  # a little torsion that changes step by step
    m.velocity = [0.01 * k, 0.01 * k * gamma]
    return serialize_message(m)


def _chunk(steps: int) -> bytes:
    m = JointTrajectory()
    m.joint_names = ["joint1"]
    for j in range(steps):
        p = JointTrajectoryPoint()
        p.positions, p.velocities, p.accelerations = [0.1 + 1e-3 * j], [0.01], [0.0]
        p.time_from_start.sec, p.time_from_start.nanosec = divmod(j * H_NS, 10**9)
        m.points.append(p)
    return serialize_message(m)


def test_a_state_before_its_sample_waits_for_the_chunk_and_gives_the_same_command():
    steps = 5
    first, late = _node(), _node()
    states = [_state(k, 0.1 + 1e-3 * k, first.gamma) for k in range(steps)]
    first.on_reference(_chunk(steps))
    for s in states:
        first.on_state(s)
    for s in states[:3]:
        late.on_state(s)
    assert late.sent == [] and sorted(late._states) == [0, H_NS, 2 * H_NS]
    late.on_reference(_chunk(steps))
    assert len(late.sent) == 3 and late._states == {}
    for s in states[3:]:
        late.on_state(s)
    assert len(first.sent) == steps and late.sent == first.sent
    assert [cdr.decode_joint_state(b)[0] for b in late.sent] == [k * H_NS for k in range(steps)]
    assert len(set(first.sent)) == steps and first.warnings == late.warnings == []
