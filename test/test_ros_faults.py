"""
Faults in the distributed system.

A module that stops answering (lockstep timeout policy), and a non-finite state sent to a
module node.
"""

import json
import sys

import numpy as np
import pytest

from _ros_procs import TEST_DIR, Proc, module_cmd, recorder_cmd, ros_env
from reconfig_insmc.core import interfaces
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.bag import read_messages
from reconfig_insmc.runner import run_meta_for, write_module_params

pytestmark = pytest.mark.ros
STEPS, ANSWERED, EFFORT = 40, 5, 0.05


def _fake_module_run(
    tmp_path,
    policy,
    domain_id,
    effort=EFFORT,
    answered=ANSWERED,
    config="a",
    steps=STEPS,
    expect_sim=0,
):
    """
    Run joint1's real node and a fake joint2 that answers ``answered`` states, then is silent.

    The fake answers with ``effort``. Return (events, joint2's applied torques, last
    /run_status values).
    """
    cfg = load_arm_config(config).with_duration(steps * 1e-3)
    env = ros_env(domain_id)
    params = tmp_path / "joint1.yaml"
    write_module_params(cfg, "insmc", params, only="joint1")
    bag = tmp_path / "run.mcap"
    procs = []
    try:
        procs.append(
            Proc(
                "recorder",
                recorder_cmd(
                    bag,
                    ["joint1", "joint2"],
                    run_meta_for(cfg, "insmc", cfg.simulation.duration, "lockstep"),
                ),
                env,
                tmp_path,
            )
        )
        procs.append(
            Proc(
                "joint1",
                module_cmd(params, "joint1"),
                env,
                tmp_path,
            )
        )
        procs.append(
            Proc(
                "joint2",
                [
                    sys.executable,
                    str(TEST_DIR / "_fake_peer.py"),
                    "module",
                    "joint2",
                    "1",
                    "hd17_elbow",
                    str(answered),
                    str(effort),
                ],
                env,
                tmp_path,
            )
        )
        sim = Proc(
            "sim",
            [
                sys.executable,
                "-m",
                "reconfig_insmc.ros.plant_simulator",
                "--ros-args",
                "-p",
                f"config:={cfg.path}",
                "-p",
                f"duration_s:={cfg.simulation.duration}",
                "-p",
                "step_timeout_s:=0.05",
                "-p",
                f"timeout_policy:={policy}",
                "-p",
                "startup_timeout_s:=60.0",
            ],
            env,
            tmp_path,
        )
        procs.append(sim)
        assert sim.wait(120) == expect_sim, sim.logs()
        assert procs[0].wait(60) == 0, procs[0].logs()
    finally:
        for p in procs:
            p.stop()
    status = [m for _, _, _, m in read_messages(bag, topics=[interfaces.RUN_STATUS])][-1]
    values = {kv.key: kv.value for kv in status.values}
    values["state"] = status.message
    events = json.loads(values["events"])
    applied = np.array(
        [list(m.effort)[3] for _, _, _, m in read_messages(bag, topics=[interfaces.JOINT_STATES])]
    )
    if expect_sim:
        values["stderr"] = sim.stderr()
    return events, applied, values


def _silent_module_run(tmp_path, policy, domain_id):
    events, applied, _ = _fake_module_run(tmp_path, policy, domain_id)
    return events, applied


def test_a_non_finite_command_is_refused_by_the_simulator(tmp_path):
    events, applied, values = _fake_module_run(tmp_path, "hold", 146, effort=float("nan"))
    bad = [e for e in events if e["kind"] == "malformed_command"]
    assert len(bad) == ANSWERED and all(
        e["module"] == "joint2" and "nan" in e["detail"] for e in bad
    ), events
    assert [e["kind"] for e in events if e["module"] == "joint2"].count("module_lost") == 1
    assert len(applied) == STEPS and np.all(applied == 0.0)  # never applied: held 0 N m throughout
    assert values["state"] == "finished"


def test_the_plant_leaving_its_domain_ends_the_run_with_a_named_event(tmp_path):
    """
    Drive the plant out of eq. (2)'s range: the run stops at that step with a named event.

    A motor limit of 1e6 N m in the catalogue and a module that commands 5 N m (12x the real
    limit): the drive's torsion leaves eq. (2)'s range within a few steps. The simulator stops
    at that step with a named event, exits 1, and the recording is complete and closed.
    """
    import yaml

    for f in ("config_a.yaml", "modules.yaml", "controllers.yaml"):
        (tmp_path / f).write_text((rc_root() / "config" / f).read_text())
    cat = yaml.safe_load((tmp_path / "modules.yaml").read_text())
    cat["module_types"]["hd17_elbow"]["motor"]["torque_limit_nm"] = 1.0e6
    (tmp_path / "modules.yaml").write_text(yaml.safe_dump(cat, sort_keys=False))
    events, applied, values = _fake_module_run(
        tmp_path,
        "hold",
        147,
        effort=5.0,
        answered=10**6,
        config=str(tmp_path / "config_a.yaml"),
        steps=2000,
        expect_sim=1,
    )
    assert values["state"] == "failed"
    aborted = json.loads(values["aborted"])
    assert aborted["kind"] in (
        "hd_overload",
        "non_finite_state",
        "non_finite_acceleration",
    ), aborted
    assert aborted["kind"] in [e["kind"] for e in events]
    steps = int(values["steps"])
    assert 0 < steps < 2000 and len(applied) == steps  # it stopped there, every step recorded
    assert np.all(np.isfinite(applied))
    err = values["stderr"]
    assert "Traceback" not in err and f"simulation aborted: {aborted['kind']}" in err, err


def rc_root():
    from pathlib import Path

    return Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("policy,held", [("hold", EFFORT), ("brake", 0.0)])
def test_a_silent_module_fires_the_timeout_policy_as_an_event(tmp_path, policy, held):
    events, applied = _silent_module_run(tmp_path, policy, 141 if policy == "hold" else 142)
    # the first step without an answer times out and the module is lost: the simulator waits
    # no more for it, and applies the policy until it answers again
    timeouts = [e for e in events if e["kind"] == "lockstep_timeout"]
    lost = [e for e in events if e["kind"] == "module_lost"]
    assert len(timeouts) == 1 and len(lost) == 1, events
    assert timeouts[0]["module"] == "joint2" and policy in timeouts[0]["detail"]
    assert lost[0]["module"] == "joint2" and policy in lost[0]["detail"]
    assert timeouts[0]["t"] == pytest.approx(ANSWERED * 1e-3) and lost[0]["t"] == timeouts[0]["t"]
    assert len(applied) == STEPS
    np.testing.assert_array_equal(
        applied[:ANSWERED], EFFORT
    )  # joint2's motor torque, answered steps
    np.testing.assert_array_equal(applied[ANSWERED:], held)  # then the policy


def test_a_module_refuses_bad_input_by_name_and_never_commands_beyond_its_limit(tmp_path):
    """
    Feed a module bad input: each is refused and named in /diagnostics, without a command.

    Non-finite and malformed states, a stamp out of order, a non-finite reference; a reference
    far away: the command is clipped.
    """
    from reconfig_insmc.core.module_params import module_parameters

    cfg = load_arm_config("a")
    limit = module_parameters(cfg.modules[0], 0, "insmc", 1e-3)["nominal.torque_limit_nm"]
    env = ros_env(143)
    params = tmp_path / "joint1.yaml"
    write_module_params(cfg, "insmc", params, only="joint1")
    module = Proc(
        "joint1",
        module_cmd(params, "joint1"),
        env,
        tmp_path,
    )
    probe = Proc(
        "probe",
        [sys.executable, str(TEST_DIR / "_fake_peer.py"), "simulator", "joint1"],
        env,
        tmp_path,
    )
    try:
        assert probe.wait(120) == 0, probe.logs() + module.logs()
        out = probe.json_line()
        assert module.popen.poll() is None  # still running
    finally:
        probe.stop()
        module.stop()
    # commands only for the good steps and the far one (k = 1, 4, 5)
    assert [c[0] for c in out["commands"]] == [1_000_000, 4_000_000, 5_000_000], out
    u = [c[1][0] for c in out["commands"]]
    assert all(np.isfinite(u)) and all(abs(x) <= limit for x in u)
    assert abs(u[1]) == pytest.approx(limit)  # the far reference saturates the command
    d = out["diagnostics"]
    for needle in (
        ("non-finite", "dtheta_m"),
        ("2 positions",),
        ("not after the last step",),
        ("non-finite", "ref.acceleration"),
        ("command_saturated",),
    ):
        assert any(all(n in x for n in needle) for x in d), (needle, d)
    assert "Traceback" not in module.stderr()


def _node_pids(domain_id: int) -> list[int]:
    """Return the PIDs of reconfig_insmc node processes running in ROS domain ``domain_id``."""
    from pathlib import Path

    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
            env = (d / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"reconfig_insmc.ros." in cmd and f"ROS_DOMAIN_ID={domain_id}".encode() in env:
            pids.append(int(d.name))
    return pids


def _wait_for(predicate, timeout: float) -> bool:
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


@pytest.mark.parametrize("sig,domain_id", [("SIGTERM", 144), ("SIGKILL", 145)])
def test_stopping_the_runner_stops_every_node_and_keeps_the_recording(tmp_path, sig, domain_id):
    """
    Stop the runner: every node stops, and the recording is kept.

    SIGTERM: the runner stops its processes and exits 130. SIGKILL: the runner cannot clean
    up, so the nodes notice that their supervisor is gone and stop by themselves. Either way
    the recording is closed and readable.
    """
    import os
    import signal
    import subprocess

    from reconfig_insmc.bag import message_counts

    out = tmp_path / "run"
    env = ros_env(domain_id)
    runner = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "reconfig_insmc.cli",
            "run",
            "--config",
            "a",
            "--controller",
            "insmc",
            "--duration",
            "60",
            "--domain-id",
            str(domain_id),
            "--out",
            str(out),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # wait until the run is stepping (the simulator's log shows the assembled arm)
        log = out / "logs" / "plant_simulator.log"
        assert _wait_for(
            lambda: log.exists() and "configuration A" in log.read_text(), 90
        ), "run did not start"
        assert len(_node_pids(domain_id)) == 4
        import time

        time.sleep(3.0)  # a few hundred steps
        runner.send_signal(getattr(signal, sig))
        stdout, stderr = runner.communicate(timeout=60)
        if sig == "SIGTERM":
            assert runner.returncode == 130
            assert "interrupted by SIGTERM" in stderr and "Traceback" not in stderr
        assert _wait_for(
            lambda: not _node_pids(domain_id), 30
        ), f"nodes left: {_node_pids(domain_id)}"
    finally:
        if runner.poll() is None:
            runner.kill()
        for pid in _node_pids(domain_id):
            os.kill(pid, signal.SIGKILL)
    counts = message_counts(out / "run.mcap")
    assert counts["/joint1/state"] > 100 and counts["/joint2/command"] > 100


def test_a_run_never_overwrites_a_recording_unless_told(tmp_path):
    from reconfig_insmc.runner import RunError, run

    (tmp_path / "run.mcap").write_bytes(b"an earlier recording")
    with pytest.raises(RunError, match="run.mcap exists.*--overwrite"):
        run("a", "insmc", 0.1, "lockstep", tmp_path)
    assert (tmp_path / "run.mcap").read_bytes() == b"an earlier recording"
    assert not (tmp_path / "logs").exists()  # nothing was started
