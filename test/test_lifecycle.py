"""
Module nodes as managed (lifecycle) nodes: an operator deactivates and activates one.

Through ``lifecycle_msgs`` services from rclpy (what ``ros2 lifecycle set /joint2/controller
deactivate`` calls): ``deactivate`` takes joint2 out of the running arm at once (the
simulator holds its torque, and its states carry that torque), ``activate`` brings it back
through the rejoin check, its law started afresh where its commands are applied again. In
lockstep and in realtime, one process per node.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

from _ros_procs import SESSION_VAR, TEST_DIR  # noqa: E402
from test_reconfiguration import _Cli, _node_env  # noqa: E402
from test_ros_system import (  # noqa: E402
    SESSION,
    free_domain,
    leftovers_killed,
    read,
    wait_until,
)
from reconfig_insmc.bag import read_messages  # noqa: E402
from reconfig_insmc.core import interfaces  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module", autouse=True)
def session_mark():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(SESSION_VAR, SESSION)
        yield


def _operate(tmp_path, mode: str, processes: str = "per-node"):
    """Run A in ``mode``; 1 s into it deactivate joint2, 0.3 s later activate it again."""
    did = free_domain()
    cli = _Cli(
        tmp_path,
        ["--config", "a", "--controller", "insmc", "--mode", mode, "--duration", "10",
         "--domain-id", str(did), "--processes", processes],
    )
    if processes == "one":  # the simulator's log is the host's
        cli.sim_log = lambda: read(cli.out / "logs" / "arm_host.log")
    try:
        wait_until(
            lambda: "episode 0 at" in cli.sim_log(), 120, "the first episode", cli.p, cli.logs
        )
        time.sleep(1.0)
        actions = ["get", "deactivate", "get", "sleep:0.3", "activate", "get"]
        client = subprocess.run(
            [sys.executable, str(TEST_DIR / "_lifecycle_client.py"), "/joint2/controller",
             *actions],
            env=_node_env(did), capture_output=True, text=True, timeout=120,
        )
        code = cli.p.wait(timeout=300)
    finally:
        cli.stop()
        left = leftovers_killed(did)
    assert left == []
    assert client.returncode == 0, client.stderr + cli.logs()
    replies = [json.loads(line) for line in client.stdout.splitlines() if line.startswith("{")]
    return code, replies, cli


def _effort_of_states(bag, module: str) -> dict:
    return {
        interfaces.stamp_to_ns(m.header.stamp) // 1_000_000: list(m.effort)
        for _, _, _, m in read_messages(bag, topics=[f"/{module}/state"])
    }


@pytest.mark.parametrize(
    "mode,processes",
    [("lockstep", "per-node"), ("realtime", "per-node"), ("lockstep", "one"), ("realtime", "one")],
)
def test_deactivate_takes_a_module_out_of_the_running_arm_and_activate_brings_it_back(
    tmp_path, mode, processes
):
    """
    Deactivate, then activate joint2 of a running A: in lockstep and realtime, in both layouts.

    In one process (``arm_host``) the node's lifecycle services are served by the process's
    one executor, as its other callbacks are.
    """
    code, replies, cli = _operate(tmp_path, mode, processes)
    logs = cli.logs()
    assert [(r["action"], r.get("state", r.get("success"))) for r in replies] == [
        ("get", "active"), ("deactivate", True), ("get", "inactive"), ("activate", True),
        ("get", "active"),
    ], replies
    assert (cli.out / "metrics.json").exists(), f"exit {code}\n{logs}"
    metrics = json.loads((cli.out / "metrics.json").read_text())
    events = metrics["events"]
    lost = [e for e in events if e["kind"] == "module_lost"]
    back = [e for e in events if e["kind"] == "module_rejoined"]
    assert len(lost) == 1 and lost[0]["module"] == "joint2", events
    assert "deactivated" in lost[0]["detail"], lost
    assert len(back) == 1 and back[0]["module"] == "joint2" and back[0]["t"] > lost[0]["t"]
    assert metrics["lost"] == [
        {"module": "joint2", "t_lost": lost[0]["t"], "t_rejoined": back[0]["t"], "t_left": None}
    ]
    plant = [e for e in events if e["kind"] in ("hd_overload", "torque_limit")]
    if mode == "lockstep" or not plant:
        assert code == 0 and metrics["status"] == "finished", logs  # no process died
    else:  # realtime per node: a plant abort after the hold is the controller's affair
        assert code == 1 and all(e["t"] > back[0]["t"] for e in plant), (plant, logs)
    bag = cli.out / "run.mcap"
    js = {
        interfaces.stamp_to_ns(m.header.stamp) // 1_000_000: m.effort[3]
        for _, _, _, m in read_messages(bag, topics=[interfaces.JOINT_STATES])
    }
    k_lost, k_back = round(lost[0]["t"] * 1000), round(back[0]["t"] * 1000)
    held = js[k_lost - 1]
    # the hold policy: the torque of the last step before, until joint2 rejoins
    assert [js[k] for k in range(k_lost, k_back)] == [held] * (k_back - k_lost)
    # joint2's states carry the held torque while it is held, and only then
    efforts = _effort_of_states(bag, "joint2")
    with_held = sorted(k for k, e in efforts.items() if e)
    assert with_held == list(range(k_lost + 1, k_back + 1)), (k_lost, k_back, with_held[:3])
    assert all(efforts[k] == [held] for k in with_held), [
        (k, efforts[k]) for k in with_held if efforts[k] != [held]
    ][:5] + [("held", held)]
    cmds = {
        interfaces.stamp_to_ns(m.header.stamp) // 1_000_000: m.effort[0]
        for _, _, _, m in read_messages(bag, topics=["/joint2/command"])
    }
    # (while inactive the node answers nothing; but the simulator may hear of the deactivation
    # after the activation has already happened, its announcements late on a loaded machine:
    # what holds whatever the timing is that no command of the node counts before the rejoin,
    # the hold above)
    after = [k for k in js if k >= k_back]
    if mode == "lockstep":
        # back at the step it rejoins at, with its law started afresh there, from the
        # recorded states and reference, and the held torque: its commands are applied
        from reconfig_insmc.core.config import load_arm_config

        lim = load_arm_config("a").modules[1].torque_limit  # the plant's own motor limit
        applied = {k: min(max(cmds[k], -lim), lim) for k in after if k in cmds}
        assert all(js[k] == applied.get(k) for k in after), [
            (k, js[k], cmds.get(k)) for k in after if js[k] != applied.get(k)
        ][:5] + [("k_back", k_back)]
        assert _fresh_law_commands(bag, "joint2", k_back, held, 300) == [
            cmds[k] for k in range(k_back, k_back + 300)
        ]
    else:
        assert after and all(not math.isnan(js[k]) for k in after)


def _fresh_law_commands(bag, module: str, k0: int, held: float, steps: int) -> list:
    """Return the commands of the module's law started afresh at step k0 on the recorded data."""
    from reconfig_insmc.core.controllers import JointReference, ModuleMeasurement
    from reconfig_insmc.core.module_params import controller_from_parameters

    params, states, refs = None, {}, {}
    topics = [interfaces.MODULES, f"/{module}/state", f"/{module}/reference"]
    for topic, _, _, m in read_messages(bag, topics=topics):
        if topic == interfaces.MODULES and m.name == module and params is None:
            params = {
                kv.key[len(interfaces.PARAM_PREFIX):]: json.loads(kv.value)
                for kv in m.values
                if kv.key.startswith(interfaces.PARAM_PREFIX)
            }
        elif topic.endswith("/state"):
            states[interfaces.stamp_to_ns(m.header.stamp)] = m
        elif topic.endswith("/reference"):
            start = interfaces.stamp_to_ns(m.header.stamp)
            for p in m.points:
                t = start + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
                refs[t] = (p.positions[0], p.velocities[0], p.accelerations[0])
    ctl = controller_from_parameters(params)
    out = []
    for k in range(k0, k0 + steps):
        m = states[k * 1_000_000]
        meas = ModuleMeasurement(m.position[0], m.velocity[0], m.position[1], m.velocity[1])
        ref = JointReference(*refs[k * 1_000_000])
        if k == k0:  # every law of the interface takes the held torque (a bumpless restart)
            ctl.reset(meas, ref, (k * 1_000_000) * 1e-9, held_torque=held)
        out.append(ctl.step(meas, ref, (k * 1_000_000) * 1e-9))  # the node's t: k_ns * 1e-9
    return out


_TRANSITIONS = r"""
import json, sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from reconfig_insmc.core import interfaces
from reconfig_insmc.ros import common as rc
rclpy.init(args=["x", "--ros-args", "-r", "__ns:=/joint1", "-r", "__node:=controller",
                 "--params-file", sys.argv[1], "-p", "autostart:=false"])
from reconfig_insmc.ros.module_controller import ModuleController
node = ModuleController()
seen = []
def take(m):
    v = {kv.key: kv.value for kv in m.values}
    seen.append((m.message, v.get("instance"), v.get("writer")))
node.create_subscription(DiagnosticStatus, interfaces.MODULES, take, rc.RECORDER_LATCHED_QOS)
def spin(s=0.3):
    end = time.monotonic() + s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.02)
out = {"start": node._state_machine.current_state[1]}
for name in ("configure", "activate", "deactivate", "activate", "deactivate", "cleanup",
             "configure", "activate", "shutdown"):
    ok = getattr(node, "trigger_" + name)().to_label()
    spin()
    out.setdefault("steps", []).append([name, ok, node._state_machine.current_state[1]])
out["seen"] = seen
print(json.dumps(out))
"""


def test_the_transitions_announce_the_module_as_the_simulator_reads_it(tmp_path):
    """
    The lifecycle of one module node, driven in its own process, and what it announces.

    Unconfigured (``autostart: false``) it announces nothing; each activation announces
    ``module announcement`` with a new instance, each deactivation ``inactive`` with the same
    one; the command writer is kept across activations and made anew by a configure after a
    cleanup; cleanup and shutdown announce ``leaving``.
    """
    from reconfig_insmc.core.config import load_arm_config
    from reconfig_insmc.runner import write_module_params

    params = tmp_path / "joint1.yaml"
    write_module_params(load_arm_config("a"), "insmc", params, only="joint1")
    env = _node_env(free_domain())
    p = subprocess.run(
        [sys.executable, "-c", _TRANSITIONS, str(params)], env=env, capture_output=True,
        text=True, timeout=120,
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["start"] == "unconfigured"
    assert [s[2] for s in out["steps"]] == [
        "inactive", "active", "inactive", "active", "inactive", "unconfigured", "inactive",
        "active", "finalized",
    ] and all(s[1] == "transition_success" for s in out["steps"]), out["steps"]
    # the announcements in order, without the re-announcements of matched counts
    seen = []
    for s in out["seen"]:
        if not seen or seen[-1] != tuple(s):
            seen.append(tuple(s))
    msgs = [m for m, _, _ in seen]
    assert msgs == [
        "module announcement", "inactive", "module announcement", "inactive", "leaving",
        "module announcement", "leaving",
    ], seen
    inst = [i for _, i, _ in seen]
    writers = [w for _, _, w in seen]
    assert inst[0] == inst[1] != inst[2] == inst[3] == inst[4] != inst[5] == inst[6]
    assert writers[0] == writers[4] != writers[5] == writers[6]
