"""
Live reconfiguration and module faults, through the real nodes.

* planned: ``run --schedule`` re-assembles A -> C3 -> A (2 -> 3 -> 2 modules) and A -> B (the same
  modules re-mounted). Every episode must equal a fresh in-process run of its configuration, bit
  for bit: that holds only if the simulator restarts the plant from the configuration's
  consistent initial state and every module's integral states restart from z(0) = -e(0);
* live: a module node started for a new place while the run goes on, then stopped (SIGINT);
* a fault: a module SIGKILLed mid-run is lost (timeout policy, event, diagnostics), the run
  finishes with a complete recording, and a node restarted for that place rejoins, its
  controller starting afresh at the step it rejoins at.

The pure parts (matching announcements to arm descriptions, schedules, which nodes change) are
tested without ROS at the end.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from mcap.reader import make_reader  # noqa: E402

from _ros_procs import ROOT, SESSION_VAR, assert_arrays_equal, module_cmd  # noqa: E402
from test_ros_system import (  # noqa: E402
    SESSION,
    cli_env,
    free_domain,
    leftovers_killed,
    node_processes,
    read,
    wait_until,
)
from reconfig_insmc.core import interfaces  # noqa: E402
from reconfig_insmc.core.config import load_arm_config  # noqa: E402
from reconfig_insmc.analysis.recordings import arrays_from_mcap, episodes  # noqa: E402
from reconfig_insmc.bag import read_messages  # noqa: E402
from reconfig_insmc.runner import (  # noqa: E402
    ScheduleError,
    module_changes,
    parse_schedule,
    run,
    write_module_params,
)
from reconfig_insmc.core.simulation import simulate  # noqa: E402

pytestmark = pytest.mark.ros
EPISODE = 0.3  # s of sim time per episode


@pytest.fixture(scope="module", autouse=True)
def session_mark():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(SESSION_VAR, SESSION)
        yield


def _run_schedule(out, schedule: str, duration: float) -> dict:
    did = free_domain()
    try:
        return run(
            "a",
            "insmc",
            duration,
            "lockstep",
            out,
            domain_id=did,
            quiet=True,
            schedule=schedule,
            step_timeout=10.0,
        )
    finally:
        assert leftovers_killed(did) == []


def _assert_episode_equals_fresh_run(bag, i: int, config: str, t0: float) -> None:
    got, meta, _ = arrays_from_mcap(bag, episode=i)
    ref, _, counters = simulate(load_arm_config(config), "insmc", EPISODE)
    steps = counters["control_steps"]
    assert meta["config"] == load_arm_config(config).name
    assert_arrays_equal(got, ref, f"episode {i} ({config})", steps, t_offset=t0)


@pytest.fixture(scope="module")
def two_three_two(tmp_path_factory):
    out = tmp_path_factory.mktemp("a_c3_a")
    metrics = _run_schedule(out, f"{EPISODE}:c3,{2 * EPISODE}:a", 3 * EPISODE)
    return out, metrics


def test_schedule_two_three_two_gives_three_episodes(two_three_two):
    out, metrics = two_three_two
    eps = episodes(out / "run.mcap")
    assert [e["config"] for e in eps] == ["A", "C3", "A"]
    assert [e["start_step"] for e in eps] == [0, 300, 600] and [e["steps"] for e in eps] == [
        300,
        300,
        300,
    ]
    assert [e["modules"] for e in eps] == [
        ["joint1", "joint2"],
        ["joint1", "joint2", "joint3"],
        ["joint1", "joint2"],
    ]
    recon = [e for e in metrics["events"] if e["kind"] == "reconfigured"]
    assert [round(e["t"], 6) for e in recon] == [EPISODE, 2 * EPISODE]
    assert [m["config"] for m in metrics["episodes"]] == ["A", "C3", "A"]
    assert (out / "fig_reconfiguration.png").stat().st_size > 10_000


def test_each_episode_publishes_the_urdf_of_its_arm(two_three_two):
    from reconfig_insmc.core.urdf import urdf_from_config

    out, _ = two_three_two
    got = [
        m.data
        for _, _, _, m in read_messages(out / "run.mcap", topics=[interfaces.ROBOT_DESCRIPTION])
    ]
    assert got == [urdf_from_config(load_arm_config(c)) for c in ("a", "c3", "a")]


@pytest.mark.parametrize("i,config", [(0, "a"), (1, "c3"), (2, "a")])
def test_each_episode_equals_a_fresh_run_of_its_configuration(two_three_two, i, config):
    out, _ = two_three_two
    _assert_episode_equals_fresh_run(out / "run.mcap", i, config, i * EPISODE)


def test_the_added_module_is_recorded_in_its_episode_only_and_leaves(two_three_two):
    out, _ = two_three_two
    bag = out / "run.mcap"
    stamps = [
        interfaces.stamp_to_ns(m.header.stamp)
        for _, _, _, m in read_messages(bag, topics=["/joint3/state"])
    ]
    assert len(stamps) == 300 and min(stamps) == 300_000_000 and max(stamps) == 599_000_000
    cmds = [
        interfaces.stamp_to_ns(m.header.stamp)
        for _, _, _, m in read_messages(bag, topics=["/joint3/command"])
    ]
    assert cmds == stamps
    ann = [(m.name, m.message) for _, _, _, m in read_messages(bag, topics=[interfaces.MODULES])]
    assert ("joint3", "leaving") in ann
    # every announcement carries the node's parameters: the recording says what each module ran
    last = [
        m for _, _, _, m in read_messages(bag, topics=[interfaces.MODULES]) if m.name == "joint3"
    ][-1]
    params = {
        kv.key[len("param:"):]: json.loads(kv.value)
        for kv in last.values
        if kv.key.startswith("param:")
    }
    assert params["index"] == 2 and params["insmc.k1"] == 60.0


def test_a_to_b_remounts_the_same_modules(tmp_path):
    out = tmp_path / "a_b"
    metrics = _run_schedule(out, f"{EPISODE}:b", 2 * EPISODE)
    assert [m["config"] for m in metrics["episodes"]] == ["A", "B"]
    _assert_episode_equals_fresh_run(out / "run.mcap", 1, "b", EPISODE)
    logs = {p.name for p in (out / "logs").glob("*.log")}
    assert {
        "module_joint1@B.log",
        "module_joint2@B.log",
    } <= logs, logs  # both nodes were restarted
    left = [
        (m.name, m.message)
        for _, _, _, m in read_messages(out / "run.mcap", topics=[interfaces.MODULES])
    ]
    assert ("joint1", "leaving") in left and ("joint2", "leaving") in left


def test_realtime_runs_are_re_assembled_too(tmp_path):
    """
    Re-assemble a realtime run: its episodes, the added module's topics, an uncounted pause.

    Wall-clock pacing is not bit-for-bit (the latest command is held).
    """
    did = free_domain()
    try:
        m = run(
            "a",
            "insmc",
            2 * EPISODE,
            "realtime",
            tmp_path / "rt",
            domain_id=did,
            quiet=True,
            schedule=f"{EPISODE}:c3",
        )
    finally:
        assert leftovers_killed(did) == []
    eps = episodes(tmp_path / "rt" / "run.mcap")
    assert [(e["config"], e["start_step"], e["steps"]) for e in eps] == [
        ("A", 0, 300),
        ("C3", 300, 300),
    ]
    got, meta, _ = arrays_from_mcap(tmp_path / "rt" / "run.mcap", episode=1)
    assert got["q"].shape == (300, 3) and np.all(np.isfinite(got["u"]))
    assert m["ros"]["pause_wall_time_s"] > 0.5  # the nodes took a while to start: not a step


# --------------------------------------------------------------------------- live, by hand
#: a module node's process with its imports done, started once a line comes on its stdin
_PRIMED = (
    "import sys\n"
    "from reconfig_insmc.ros import module_controller\n"
    "print('primed', flush=True)\n"
    "sys.stdin.readline()\n"
    "sys.exit(module_controller.main())\n"
)


def _start_module(params, name: str, did: int, log, primed: bool = False) -> subprocess.Popen:
    """
    Start a module node by hand in domain ``did`` (as a user would), output to ``log``.

    ``primed``: the process imports the node's code and prints ``primed``, then waits for a
    line on its stdin before it starts the node (:func:`_go`): a restart that costs only the
    node's own start-up and discovery, not the interpreter's and its imports' (1-3 s on a
    loaded 2-core machine, in which a lockstep run goes on without the module).
    """
    cmd = module_cmd(params, name)
    if primed:
        cmd = [cmd[0], "-c", _PRIMED, *cmd[3:]]
    with open(log, "w") as out:
        return subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=_node_env(did),
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.PIPE if primed else subprocess.DEVNULL,
        )


def _go(p: subprocess.Popen) -> None:
    """Start the node of a primed module process (:func:`_start_module`)."""
    p.stdin.write(b"go\n")
    p.stdin.flush()


def _node_env(did: int) -> dict:
    env = cli_env()
    env.update(ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop(interfaces.SUPERVISOR_ENV, None)
    return env


class _Cli:
    def __init__(self, tmp_path, args: list[str]):
        self.out = tmp_path / "run"
        self.so, self.se = tmp_path / "cli.out", tmp_path / "cli.err"
        with open(self.so, "w") as fo, open(self.se, "w") as fe:
            self.p = subprocess.Popen(
                [sys.executable, "-m", "reconfig_insmc.cli", "run", *args, "--out", str(self.out)],
                cwd=ROOT,
                env=cli_env(),
                stdout=fo,
                stderr=fe,
                stdin=subprocess.DEVNULL,
            )

    def sim_log(self) -> str:
        return read(self.out / "logs" / "plant_simulator.log")

    def logs(self) -> str:
        return f"--- cli stdout:\n{read(self.so)}\n--- cli stderr:\n{read(self.se)}\n" + "\n".join(
            f"--- {p.name}:\n{read(p)}" for p in sorted((self.out / "logs").glob("*.log"))
        )

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout=10)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def test_starting_and_stopping_a_module_node_reconfigures_the_running_arm(tmp_path):
    did = free_domain()
    params = tmp_path / "joint3.yaml"
    write_module_params(load_arm_config("c3"), "insmc", params, only="joint3")
    cli = _Cli(
        tmp_path,
        ["--config", "a", "--controller", "insmc", "--duration", "8", "--domain-id", str(did)],
    )
    extra = None
    try:
        wait_until(
            lambda: "episode 0 at" in cli.sim_log(), 120, "the first episode", cli.p, cli.logs
        )
        extra = _start_module(params, "joint3", did, tmp_path / "joint3.log")
        wait_until(
            lambda: "episode 1 at" in cli.sim_log(),
            120,
            "the arm re-assembled with joint3",
            cli.p,
            cli.logs,
        )
        time.sleep(1.0)
        _stop(extra)  # SIGINT: the node announces 'leaving' and exits 0
        assert extra.returncode == 0, read(tmp_path / "joint3.log")
        wait_until(
            lambda: "episode 2 at" in cli.sim_log(),
            120,
            "the arm re-assembled without joint3",
            cli.p,
            cli.logs,
        )
        code = cli.p.wait(timeout=300)
    finally:
        if extra is not None:
            _stop(extra)
        cli.stop()
        left = leftovers_killed(did)
    assert code == 0, cli.logs()
    assert left == []
    bag = cli.out / "run.mcap"
    eps = episodes(bag)
    assert [e["config"] for e in eps] == ["A", "C3", "A"], eps
    metrics = json.loads((cli.out / "metrics.json").read_text())
    recon = [e for e in metrics["events"] if e["kind"] == "reconfigured"]
    assert len(recon) == 2 and all("modules changed" in e["detail"] for e in recon)
    # the recorder was told of joint1 and joint2 only: it picked joint3 up from its announcement
    j3 = [
        interfaces.stamp_to_ns(m.header.stamp)
        for _, _, _, m in read_messages(bag, topics=["/joint3/state"])
    ]
    start, steps = eps[1]["start_step"], eps[1]["steps"]
    assert len(j3) == steps and j3[0] == start * 1_000_000 and steps > 100


# --------------------------------------------------------------------------- a killed module
def _kill_and_restart_joint2(
    tmp_path, mode: str, after_loss: bool = False, step_timeout: float = 0.5
):
    """
    Run A in ``mode``, SIGKILL joint2's node 1 s into the run, start a new node for it.

    The new node's process has its imports done before the run starts, so that the restart
    costs the node's start-up and discovery alone (on a loaded machine the imports took longer
    than the whole run, and the kill came after its end). It is given the parameter file the
    runner writes for joint2. Its node starts at once, or (``after_loss``) once the simulator
    has found the old one lost. Returns (exit code, stderr, the killed pid, the run's folder,
    the logs).
    """
    did = free_domain()
    params2 = tmp_path / "joint2.yaml"
    write_module_params(load_arm_config("a").with_duration(10.0), "insmc", params2, only="joint2")
    log2 = tmp_path / "joint2.log"
    restarted = _start_module(params2, "joint2", did, log2, True)
    cli = killed = None
    try:
        wait_until(lambda: "primed" in read(log2), 120, "the new node's imports", restarted)
        cli = _Cli(
            tmp_path,
            [
                "--config",
                "a",
                "--controller",
                "insmc",
                "--mode",
                mode,
                "--duration",
                # wall time for the restarted node to start and be discovered, while the
                # simulator runs on (a 5 s run sometimes ended first)
                "10",
                "--step-timeout",
                str(step_timeout),
                "--domain-id",
                str(did),
            ],
        )
        wait_until(
            lambda: "episode 0 at" in cli.sim_log(), 120, "the first episode", cli.p, cli.logs
        )
        time.sleep(1.0)
        assert (params2.read_text() == (cli.out / "params" / "joint2.yaml").read_text()), (
            "the restarted node has the runner's parameters"
        )
        target = [
            pid
            for pid, c in node_processes(did)
            if "reconfig_insmc.ros.module_controller" in c and "__ns:=/joint2" in c
        ]
        assert len(target) == 1, node_processes(did)
        killed = target[0]
        os.kill(killed, signal.SIGKILL)
        assert "finished" not in cli.sim_log(), ("joint2 was killed during the run", cli.logs())
        # until the simulator hears the new node, it runs on with joint2's torque held; a node
        # started at once may announce itself before or after the simulator has noticed the
        # loss (0.5 s): either way it is a restart
        if not after_loss:
            _go(restarted)
        wait_until(
            lambda: "module joint2 lost" in cli.sim_log(),
            60,
            "the simulator to notice",
            cli.p,
            cli.logs,
        )
        if after_loss:
            _go(restarted)
        code = cli.p.wait(timeout=300)
    finally:
        _stop(restarted)
        if cli is not None:
            cli.stop()
        left = leftovers_killed(did)
    assert left == []
    return code, read(cli.se), killed, cli.out, cli.logs()


def _assert_lost_held_and_rejoined(code, err, killed, out, logs, may_abort: bool) -> tuple:
    """
    Check what a killed and restarted joint2 leaves; return (bag, events, k_lost, k_back, js).

    The run ended with a fault that names the module, its signal and its pid, and no
    traceback; the recording is closed; the run's last ``/run_status`` says joint2 was lost
    and rejoined (and, ``may_abort``, that the plant may have stopped after the rejoin, else
    that it ran all 10 000 steps); a state of joint2 went out for every step run (the step the
    plant stopped in included), and a ``/joint_states`` for every step applied; the plant
    applied the held torque from the loss to the rejoin; ``/diagnostics`` carried the loss.
    ``js``: (step, joint2's applied torque) per step applied.
    """
    from diagnostic_msgs.msg import DiagnosticStatus

    from reconfig_insmc.analysis.recordings import run_status

    assert code == 1, logs  # a fault (or, may_abort, the plant's abort after it)
    assert "Traceback" not in err, err
    assert "joint2" in err and "SIGKILL" in err and f"pid {killed}" in err, err
    bag = out / "run.mcap"
    with open(bag, "rb") as f:
        assert make_reader(f).get_summary() is not None  # closed, not salvaged
    status = run_status(bag)  # the run's last word: its steps and events
    steps, events = int(status["steps"]), json.loads(status["events"])
    kinds = [(e["kind"], e["module"]) for e in events]
    plant = ("hd_overload", "torque_limit", "non_finite_state")
    aborts = [e for e in events if e["kind"] in plant]
    assert ("module_lost", "joint2") in kinds, kinds
    if ("module_rejoined", "joint2") not in kinds:
        raise AssertionError(f"joint2 did not rejoin; events {kinds}; plant {aborts}\n{logs}")
    lost = next(e["t"] for e in events if e["kind"] == "module_lost")
    back = next(e["t"] for e in events if e["kind"] == "module_rejoined")
    assert lost < back
    assert (may_abort or not aborts) and all(e["t"] > back for e in aborts), (aborts, back)
    # the step the plant stopped in is not counted (the abort's time is that of an RK4 stage)
    assert steps == (10000 if not aborts else math.floor(aborts[0]["t"] * 1000 + 1e-6)), steps
    states = [
        interfaces.stamp_to_ns(m.header.stamp)
        for _, _, _, m in read_messages(bag, topics=["/joint2/state"])
    ]
    # the states of the step the plant stopped in went out before it stopped
    assert states == [k * 1_000_000 for k in range(steps + 1 if aborts else steps)]
    js = [
        (interfaces.stamp_to_ns(m.header.stamp) // 1_000_000, m.effort[3])
        for _, _, _, m in read_messages(bag, topics=[interfaces.JOINT_STATES])
    ]
    assert [k for k, _ in js] == list(range(steps))
    applied = dict(js)
    k_lost, k_back = int(round(lost * 1000)), int(round(back * 1000))
    held = [applied[k] for k in range(k_lost, k_back)]
    assert held and held == [applied[k_lost - 1]] * len(
        held
    ), "the hold policy keeps the last torque while the module is lost"
    diags = [
        s for _, _, _, m in read_messages(bag, topics=[interfaces.DIAGNOSTICS]) for s in m.status
    ]
    assert any(
        s.name == "plant_simulator/module_lost"
        and s.hardware_id == "joint2"
        and s.level == DiagnosticStatus.ERROR
        for s in diags
    ), [s.name for s in diags]
    return bag, events, k_lost, k_back, js


def test_a_killed_module_is_lost_then_rejoins_and_the_recording_is_complete(tmp_path):
    code, err, killed, out, logs = _kill_and_restart_joint2(tmp_path, "lockstep")
    bag, events, k_lost, k_back, js = _assert_lost_held_and_rejoined(
        code, err, killed, out, logs, may_abort=False
    )
    # lost by its silence (a lockstep timeout), or at once when its restarted node announced
    # itself before that (the rejoin race closed: it rejoins through the check either way)
    lost_by = [e for e in events if e["kind"] in ("lockstep_timeout", "module_lost")]
    assert ("lockstep_timeout", "joint2") in [(e["kind"], e["module"]) for e in lost_by] or (
        "replaced by a restarted one" in lost_by[0]["detail"]
    ), lost_by
    assert (out / "metrics.json").exists(), err[-4000:]  # the run's own analysis
    cmds = {
        interfaces.stamp_to_ns(m.header.stamp) // 1_000_000: m.effort[0]
        for _, _, _, m in read_messages(bag, topics=["/joint2/command"])
    }
    after = [(k, u) for k, u in js if k >= k_back]
    assert after and all(
        cmds.get(k) == u for k, u in after
    ), "from the rejoin on the plant applies joint2's commands"
    # the new node's controller starts at the rejoin, the first step it is applied at: a fresh
    # controller fed the recorded states and reference from there answers as it did, bit for
    # bit (one that had run open loop on the states before would have wound up)
    assert _fresh_controller_commands(bag, "joint2", killed, k_back, 300) == [
        cmds.get(k) for k in range(k_back, k_back + 300)
    ]
    # before the kill, joint2's commands are those of the in-process run
    lost = next(e["t"] for e in events if e["kind"] == "module_lost")
    ref, _, _ = simulate(load_arm_config("a"), "insmc", lost)
    # (the last command before the kill may have reached the simulator and not the recorder)
    before = [cmds.get(k) for k in range(k_lost)]
    if before and before[-1] is None:
        before[-1] = float(ref["u"][k_lost - 1, 1])
    assert before == list(ref["u"][:k_lost, 1])


def test_a_killed_module_of_a_realtime_run_is_lost_then_rejoins_with_recent_commands(tmp_path):
    """
    Realtime: the clock does not wait for the killed module; its torque is held meanwhile.

    The loss is found by the wall time without a command (``step_timeout_s``). The new node
    first works through the states it got while it started: it rejoins only once it answers
    one of the last 10 steps, so that the plant never applies a command computed for a state
    long past. What the arm does after seconds of a held torque is the controller's affair:
    INSMC, started afresh at an error of tenths of a radian, may not recover, and the plant
    may stop with an ``hd_overload`` (docs/model.md, "Recovery from a large error"). The run
    then ends there, and everything up to that step is recorded.
    """
    # its new node starts once the loss is found: one whose commands came within the 0.5 s
    # would make the loss a late command instead, which is not this test's case
    code, err, killed, out, logs = _kill_and_restart_joint2(tmp_path, "realtime", after_loss=True)
    bag, events, _, k_back, js = _assert_lost_held_and_rejoined(
        code, err, killed, out, logs, may_abort=True
    )
    assert ("lockstep_timeout", "joint2") not in [(e["kind"], e["module"]) for e in events]
    _assert_applied_commands_are_the_new_nodes(bag, k_back, js)


def _assert_applied_commands_are_the_new_nodes(bag, k_back: int, js) -> None:
    """
    From the rejoin on, each step applies a command the new node sent by then.

    For a step at most 10 before the rejoin, or later: none computed for the states it worked
    through.
    """
    stamps_of: dict = {}
    for _, _, _, m in read_messages(bag, topics=["/joint2/command"]):
        k = interfaces.stamp_to_ns(m.header.stamp) // 1_000_000
        if k >= k_back - 10:
            stamps_of.setdefault(m.effort[0], []).append(k)
    after = [(k, u) for k, u in js if k >= k_back]
    assert after
    for k, u in after:
        assert any(c <= k for c in stamps_of.get(u, ())), (
            f"step {k} applied {u} N m, which the new node sent for no step from "
            f"{k_back - 10} to {k}"
        )


# realtime with one process per node on 2 cores is bound by the machine's minute (finding 2 of
# docs/benchmarks.md): a run can lag so far that the 10 s end before the respawn is heard; a
# second try gets another minute, the assertions unchanged
@pytest.mark.flaky(reruns=2, reruns_delay=2)
def test_a_realtime_node_respawned_before_the_old_one_is_found_lost_rejoins_through_the_check(
    tmp_path,
):
    """
    The rejoin race, forced: the respawn takes less than ``step_timeout_s`` (8 s here).

    The new node announces itself, and sends commands, before the old one could be found lost
    by its silence. Its announcement loses the old node at once (the torque held), and the new
    one rejoins through the rejoin check: with commands for one of the last 10 steps, once the
    recorder has matched its writer, as any restarted node.
    """
    code, err, killed, out, logs = _kill_and_restart_joint2(tmp_path, "realtime", step_timeout=8.0)
    bag, events, k_lost, k_back, js = _assert_lost_held_and_rejoined(
        code, err, killed, out, logs, may_abort=True
    )
    lost = [e for e in events if e["kind"] == "module_lost"]
    assert len(lost) == 1 and "replaced by a restarted one" in lost[0]["detail"], lost
    # found lost by the announcement, well before 8 s of silence (the kill was at about 1 s)
    assert lost[0]["t"] < 7.0, lost
    _assert_applied_commands_are_the_new_nodes(bag, k_back, js)


def _fresh_controller_commands(bag, module: str, killed_pid: int, k0: int, steps: int):
    """
    Return the commands a fresh controller computes for steps k0.. from the recording.

    With the parameters the restarted node (not the killed one, pid ``killed_pid``) announced,
    its recorded states, and the reference samples it was sent (the latest for each step).
    """
    from reconfig_insmc.core.controllers import JointReference, ModuleMeasurement
    from reconfig_insmc.core.module_params import controller_from_parameters

    params, states, refs = None, {}, {}
    topics = [interfaces.MODULES, f"/{module}/state", f"/{module}/reference"]
    for topic, _, _, m in read_messages(bag, topics=topics):
        if topic == interfaces.MODULES:
            values = {kv.key: kv.value for kv in m.values}
            if m.name == module and not values.get("instance", "").startswith(f"{killed_pid}-"):
                params = {
                    k[len(interfaces.PARAM_PREFIX):]: json.loads(v)
                    for k, v in values.items()
                    if k.startswith(interfaces.PARAM_PREFIX)
                }
        elif topic.endswith("/state"):
            states[interfaces.stamp_to_ns(m.header.stamp)] = m
        else:
            start = interfaces.stamp_to_ns(m.header.stamp)
            for p in m.points:
                t = start + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
                refs[t] = (p.positions[0], p.velocities[0], p.accelerations[0])
    assert params is not None, "the restarted node's announcement is recorded"
    ctl = controller_from_parameters(params)
    # the torque the simulator held for the module: the effort of the last state that carried
    # one, up to the rejoin step (the node resets its law with it: a bumpless restart)
    held = next((float(states[t].effort[0]) for t in sorted(states, reverse=True)
                 if t <= k0 * 1_000_000 and len(states[t].effort)), None)
    out = []
    for k in range(k0, k0 + steps):
        m = states[k * 1_000_000]
        meas = ModuleMeasurement(m.position[0], m.velocity[0], m.position[1], m.velocity[1])
        ref, t = JointReference(*refs[k * 1_000_000]), (k * 1_000_000) * 1e-9  # the node's t
        if k == k0:
            ctl.reset(meas, ref, t, held)
        out.append(ctl.step(meas, ref, t))
    return out


# --------------------------------------------------------------------------- pure parts
def _announce(cfg):
    return {
        m.name: {
            "index": str(i),
            "mount": json.dumps({"xyz_m": list(m.mount_xyz), "rpy_rad": list(m.mount_rpy)}),
            "type": m.type_name,
            "state": "module announcement",
        }
        for i, m in enumerate(cfg.modules)
    }


def test_announcements_pick_the_arm_description():
    from reconfig_insmc.ros.plant_simulator import match_arrangement

    cat = [load_arm_config(c) for c in ("a", "b", "c3")]
    for cfg in cat:
        assert match_arrangement(_announce(cfg), cat) is cfg
    mixed = _announce(cat[0])
    mixed["joint1"] = _announce(cat[1])["joint1"]  # joint1 re-mounted as in B, joint2 not yet
    assert match_arrangement(mixed, cat) is None
    only_one = {"joint1": _announce(cat[0])["joint1"]}
    assert match_arrangement(only_one, cat) is None
    wrong_place = _announce(cat[0])
    wrong_place["joint2"] = dict(wrong_place["joint2"], index="0")
    assert match_arrangement(wrong_place, cat) is None


def test_which_nodes_change():
    a, b, c3 = (load_arm_config(c) for c in ("a", "b", "c3"))
    assert module_changes(a, c3, "insmc") == ([], ["joint3"])
    assert module_changes(c3, a, "insmc") == (["joint3"], [])
    assert module_changes(a, b, "insmc") == (["joint1", "joint2"], ["joint1", "joint2"])


@pytest.mark.parametrize(
    "text,needle",
    [
        ("4", "expected TIME:CONFIG"),
        ("x:c3", "not a time"),
        ("0:c3", "times must increase"),
        ("12:c3", "inside the run"),
        ("4:c3,3:a", "times must increase"),
        ("4:nope", "nope"),
        ("4:a", "already A"),
        ("4.0005:c3", "multiple of the control period"),
    ],
)
def test_bad_schedules_name_the_entry(text, needle):
    with pytest.raises(ScheduleError, match=needle):
        parse_schedule(text, load_arm_config("a"), 10.0)


def test_schedule_parses():
    ch = parse_schedule("4:c3, 8:a", load_arm_config("a"), 10.0)
    assert [(c.t, c.cfg.name) for c in ch] == [(4.0, "C3"), (8.0, "A")]
