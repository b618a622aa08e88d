"""
Every node of a run in one process (``arm_host``, ``run --processes one``).

The nodes stay the nodes of the per-node run (names, namespaces, parameters, topics), so the
same checks apply: a lockstep run equals the in-process simulation bit for bit, and each module
node subscribes only to its own namespace and ``/clock``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

import test_ros_system as system  # noqa: E402
from _ros_procs import TEST_DIR, assert_arrays_equal  # noqa: E402
from reconfig_insmc.analysis.experiments import metrics_for  # noqa: E402
from reconfig_insmc.analysis.recordings import arrays_from_mcap  # noqa: E402
from reconfig_insmc.core.config import load_arm_config  # noqa: E402
from reconfig_insmc.launch_plan import arm_plan, host_plan, write_params_file  # noqa: E402
from reconfig_insmc.runner import Supervisor, ros_environment, run  # noqa: E402

pytestmark = pytest.mark.ros


def _write_plan(out, config, mode, duration, simulator_args=(), **plan_kwargs):
    """Write the arm_host plan of ``config`` (params files, then ``out/plan.json``); its path."""
    specs = arm_plan(config, "insmc", mode, duration, output=out, **plan_kwargs)
    for s in specs:
        write_params_file(s)
    plan = host_plan(specs)
    sim = next(n for n in plan["nodes"] if n["role"] == "simulator")
    sim["ros_args"] += list(simulator_args)
    path = out / "plan.json"
    path.write_text(json.dumps(plan))
    return path


@pytest.mark.parametrize("config,kind", [("a", "insmc"), ("b", "smc")])
def test_one_process_lockstep_run_equals_inprocess_run(tmp_path, config, kind):
    did = system.free_domain()
    try:
        metrics = run(
            config, kind, system.DURATION, "lockstep", tmp_path, domain_id=did, quiet=True,
            processes="one",
        )
    finally:
        left = system.leftovers_killed(did)
    assert left == [], f"processes left in domain {did}: {left}"
    plan = json.loads((tmp_path / "host_plan.json").read_text())
    assert sorted(n["role"] for n in plan["nodes"]) == sorted(
        ["recorder", "simulator"] + ["module"] * len(load_arm_config(config).modules)
    )
    ref, events, counters = system.reference(config, kind, system.DURATION)
    arrays, meta, rec_events = arrays_from_mcap(tmp_path / "run.mcap")
    assert meta["controller"] == kind and meta["mode"] == "lockstep"
    assert_arrays_equal(arrays, ref, "run.mcap", system.STEPS)
    assert rec_events == events
    expect = json.loads(
        json.dumps(metrics_for(load_arm_config(config), kind, ref, events, system.DURATION))
    )
    got = {k: metrics[k] for k in expect}
    assert got["constraint"].pop("max_violation_m") == pytest.approx(
        expect["constraint"].pop("max_violation_m"), rel=0, abs=1e-12
    )
    assert got == expect
    assert metrics["ros"]["state"] == "finished"


def test_one_process_realtime_run_applies_the_commands(tmp_path):
    did = system.free_domain()
    try:
        m = run("a", "insmc", 0.5, "realtime", tmp_path, domain_id=did, quiet=True,
                processes="one")
    finally:
        left = system.leftovers_killed(did)
    assert left == []
    ros = m["ros"]
    assert m["steps"] == 500 and ros["state"] == "finished"
    for key in ("latency_p50_us", "latency_p99_us", "missed_deadlines", "overruns"):
        assert isinstance(ros[key], (int, float)) and math.isfinite(ros[key]), (key, ros)
    # the rate counts the stepping: not the 50 ms lead-in nor the >= 20 ms drain at the end
    off = ros["off_schedule_wall_time_s"]
    assert 0.07 <= off < ros["wall_time_s"], ros
    stepping = ros["wall_time_s"] - ros["pause_wall_time_s"] - off
    assert ros["steps_per_s"] == pytest.approx(500 / stepping, rel=1e-9), ros
    arrays, _, _ = arrays_from_mcap(tmp_path / "run.mcap")
    u = arrays["u"]
    assert u.shape == (500, 2) and (u != 0).any(axis=0).all()  # both modules' torques applied


def test_one_process_realtime_takes_only_the_commands_made_by_the_deadline(tmp_path):
    """
    With every node in one process, a command computed after its deadline is missed.

    realtime_deadline_fraction = 0 puts the deadline at the tick, before any module has seen
    its state: every command is late, so every step counts as missed for both modules and
    integrates with the module's previous command (the torque applied at step k is an earlier
    command, never the one stamped k). Before, the commands the modules computed while the
    simulator drained its queue after the deadline counted as on time and were applied.
    """
    from reconfig_insmc.analysis.recordings import run_status
    from reconfig_insmc.bag import read_messages

    steps = 300
    plan = _write_plan(tmp_path, "a", "realtime", steps * 1e-3,
                       ["-p", "realtime_deadline_fraction:=0.0"], record=True)
    did = system.free_domain()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "reconfig_insmc.ros.arm_host", str(plan)],
            env=ros_environment(did), capture_output=True, text=True, timeout=120,
            stdin=subprocess.DEVNULL,
        )
    finally:
        left = system.leftovers_killed(did)
    assert left == [] and p.returncode == 0, p.stderr[-2000:]
    status = run_status(tmp_path / "run.mcap")
    assert int(status["missed_deadlines"]) == 2 * steps, status
    arrays, _, _ = arrays_from_mcap(tmp_path / "run.mcap")
    for i, name in enumerate(("joint1", "joint2")):
        cmd = {
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m.effort[0]
            for _, _, _, m in read_messages(tmp_path / "run.mcap", topics=[f"/{name}/command"])
        }
        c = [cmd[k * 10**6] for k in range(steps)]
        u = arrays["u"][:, i]
        assert u[0] == 0.0 and len(c) == steps and len(set(c)) > steps // 2  # they change
        # never the step's own command, always an earlier one (how much earlier depends on
        # the machine's load: the modules compute in the time the simulator leaves them)
        assert all(u[k] != c[k] and u[k] in c[:k] for k in range(1, steps))


@pytest.fixture(scope="module")
def host_graph(tmp_path_factory):
    """Start arm_host for a long run of A and probe the ROS graph while it steps."""
    out = tmp_path_factory.mktemp("host_graph")
    cfg = load_arm_config("a").with_duration(60.0)
    _write_plan(out, cfg, "lockstep", 60.0, record=True, progress=True)
    lease = system.lease_domain()
    did = lease.domain_id
    env = ros_environment(did)
    sup = Supervisor(env, out / "logs")
    stepping = threading.Event()
    try:
        host = sup.start(
            "arm_host", "simulator", "arm_host", [], on_line=lambda line: stepping.set(),
            target=["-m", "reconfig_insmc.ros.arm_host", str(out / "plan.json")],
        )
        deadline = time.monotonic() + 120
        while not stepping.wait(0.1):
            assert host.popen.poll() is None, system.read(host.log)
            assert time.monotonic() < deadline, f"no stepping\n{system.read(host.log)}"
        spec = {
            "nodes": [["controller", f"/{m.name}"] for m in cfg.modules]
            + [["plant_simulator", "/"], ["mcap_recorder", "/"]],
            "min_subscriptions": 3,
            "timeout_s": 60,
            "stable_s": 1.0,
        }
        probe = subprocess.run(
            [sys.executable, str(TEST_DIR / "_ros_graph_probe.py"), json.dumps(spec)],
            env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=90,
        )
        assert probe.returncode == 0, f"graph probe failed: {probe.stdout}\n{probe.stderr}"
        assert host.popen.poll() is None, system.read(host.log)  # still stepping when probed
        graph = json.loads(probe.stdout.strip().splitlines()[-1])
        pids = {host.pid}
    finally:
        sup.stop_all()
        left = system.leftovers_killed(did)
        lease.release()
    return graph, [m.name for m in cfg.modules], pids, left


def test_one_process_module_nodes_subscribe_only_to_their_namespace(host_graph):
    g, modules, _, left = host_graph
    assert left == []
    assert set(g["all_nodes"]) == {
        "/graph_probe",
        "/mcap_recorder",
        "/plant_simulator",
        *(f"/{m}/controller" for m in modules),
    }
    for m in modules:
        assert g["nodes"][f"/{m}/controller"]["subscribers"] == {
            f"/{m}/state": ["sensor_msgs/msg/JointState"],
            f"/{m}/reference": ["trajectory_msgs/msg/JointTrajectory"],
            "/clock": ["rosgraph_msgs/msg/Clock"],
        }


def test_the_runner_starts_its_own_nodes_whatever_the_working_directory_holds(
    tmp_path, monkeypatch
):
    """
    A node process runs this package's node, not one of a checkout in the working directory.

    ``python -m`` puts the working directory first on ``sys.path``: a run started inside
    another version's checkout would run that version's nodes (an A/B of two trees then
    measures one of them twice). The runner starts them with ``-P``.
    """
    decoy = tmp_path / "reconfig_insmc" / "ros"
    decoy.mkdir(parents=True)
    for d in (decoy.parent, decoy):
        (d / "__init__.py").write_text("")
    (decoy / "arm_host.py").write_text("print('the decoy ran')\n")
    monkeypatch.chdir(tmp_path)
    sup = Supervisor(ros_environment(system.free_domain()), tmp_path / "logs")
    try:
        proc = sup.start("arm_host", "simulator", "arm_host", [])
        assert proc.popen.wait(timeout=60) == 2  # the real arm_host: a usage error, no plan
    finally:
        sup.stop_all()
    for th in proc.threads:
        th.join(timeout=10)
    log = proc.log.read_text()
    assert "the decoy ran" not in log and "usage: arm_host" in log, log


def _host(args, tmp_path):
    env = ros_environment(system.free_domain())
    return subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.ros.arm_host", *args],
        env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )


@pytest.mark.parametrize(
    "plan,needle",
    [
        (None, "cannot read plan"),
        ("{not json", "is not JSON"),
        ('{"nodes": []}', "'nodes' must be a non-empty list"),
        ('{"nodes": [{"role": "robot", "ros_args": []}]}', "'role' must be one of"),
        (
            '{"nodes": [{"role": "simulator", "ros_args": []}, '
            '{"role": "simulator", "ros_args": []}]}',
            "exactly one simulator",
        ),
    ],
)
def test_bad_plan_is_one_error_line(tmp_path, plan, needle):
    path = tmp_path / "plan.json"
    if plan is not None:
        path.write_text(plan)
    p = _host([str(path)], tmp_path)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert lines[0].startswith("arm_host: error:") and needle in lines[0], lines
    assert "Traceback" not in p.stderr


def test_bad_node_parameter_names_the_node(tmp_path):
    plan = _write_plan(tmp_path, "a", "lockstep", 0.1, ["-p", "mode:=sideways"], record=False)
    p = _host([str(plan)], tmp_path)
    assert p.returncode == 2, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
    assert any(
        ln.startswith("arm_host: error: plant_simulator") and "mode" in ln for ln in errors
    ), p.stderr
    assert "Traceback" not in p.stderr


def test_cli_refuses_a_schedule_in_one_process(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.cli", "run", "--config", "a", "--controller",
         "insmc", "--processes", "one", "--schedule", "0.5:c3", "--out", str(tmp_path / "r")],
        env=system.cli_env(), capture_output=True, text=True, timeout=60,
    )
    assert p.returncode == 2, p.stderr
    assert "--schedule" in p.stderr and "--processes per-node" in p.stderr
    assert "Traceback" not in p.stderr


def test_interrupted_host_keeps_a_readable_recording(tmp_path):
    """SIGINT while stepping: exit 130, the recording complete up to there."""
    import signal

    from reconfig_insmc.bag import message_counts

    plan = _write_plan(tmp_path, "a", "lockstep", 60.0, record=True, progress=True)
    env = ros_environment(system.free_domain())
    p = subprocess.Popen(
        [sys.executable, "-m", "reconfig_insmc.ros.arm_host", str(plan)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 90
        for line in p.stdout:  # progress lines: it is stepping
            if line.startswith("progress ") or time.monotonic() > deadline:
                break
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    counts = message_counts(tmp_path / "run.mcap")
    assert counts["/joint1/state"] > 0 and counts["/joint1/command"] > 0, counts
    # what was sent before the stop was written: the commands trail the states by one at most
    assert counts["/joint1/state"] - counts["/joint1/command"] in (0, 1), counts


class _Sub:
    """A subscription with messages waiting: take_message hands them out one by one."""

    def __init__(self, name, n, cost_s=0.0):
        self.msg_type, self.raw, self.cost_s = object, True, cost_s
        self.waiting = [f"{name}{i}".encode() for i in range(n)]
        self.got, self.handle = [], self

    def take_message(self, msg_type, raw):
        assert msg_type is self.msg_type and raw is True
        end = time.perf_counter() + self.cost_s
        while time.perf_counter() < end:
            pass
        return (self.waiting.pop(0), {}) if self.waiting else None

    def callback(self, data):
        self.got.append(data)


def test_the_recorder_records_what_has_arrived_and_stops_at_the_deadline():
    """``record_arrived(None)`` takes every waiting message; a deadline stops it."""
    import types

    from reconfig_insmc.ros.mcap_recorder import McapRecorder

    ticks = []
    rec = types.SimpleNamespace(
        _subs=[_Sub("a", 3), _Sub("b", 2)], _next_periodic=0.0,
        periodic=lambda: ticks.append(time.monotonic()),
    )
    record = McapRecorder.record_arrived.__get__(rec)
    assert record(None) is True
    assert rec._subs[0].got == [b"a0", b"a1", b"a2"] and rec._subs[1].got == [b"b0", b"b1"]
    assert record(None) is False and len(ticks) == 1  # the periodic check: once per 0.1 s
    rec._next_periodic = 0.0
    assert record(None) is False and len(ticks) == 2
    slow = _Sub("c", 100, cost_s=2e-3)
    rec._subs.append(slow)
    t0 = time.perf_counter()
    assert record(t0 + 0.01) is True
    assert time.perf_counter() - t0 < 0.01 + 2 * slow.cost_s
    assert 0 < len(slow.got) <= 6 and slow.waiting  # what is left waits for the next turn
    assert record(time.perf_counter() - 1.0) is False
    assert record(None) is True and len(slow.got) == 100 and not slow.waiting


def test_the_host_hands_the_simulator_its_modules_state_subscriptions(monkeypatch):
    """
    ``run_host``: the simulator gets each module node's ``state`` subscription, not the recorder's.

    A realtime step then runs the modules on their states from its own thread (finding 17);
    the modules stay in the executor for the rest (their reference chunks, the clock).
    """
    from reconfig_insmc.ros import arm_host
    from reconfig_insmc.ros import common as rc

    seen = {}

    class _Node:
        def __init__(self, cli_args, use_global_arguments):
            self.label = cli_args[-1]

        def destroy_node(self):
            pass

    class _Module(_Node):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.sub_state = _Sub(self.label, 2)

    class _Recorder(_Node):
        def record_arrived(self, deadline):
            return False

        def run_process(self, stop, executor):
            return 0

        def close_process(self, code):
            return code

    class _Simulator(_Node):
        def run_process(self, stop, executor):
            seen["executor"] = [n.label for n in executor.nodes]
            seen["took"] = [rc.take_arrived(sub) for sub in self.local_state_subs]
            return 0

        def close_process(self, code):
            return code

        def idle(self, deadline):
            return False

    class _Executor:
        def __init__(self):
            self.nodes = []

        def add_node(self, node):
            self.nodes.append(node)

        def remove_node(self, node):
            self.nodes.remove(node)

        def shutdown(self, timeout_sec=None):
            pass

    monkeypatch.setattr(
        arm_host, "_node_classes",
        lambda: {"recorder": _Recorder, "module": _Module, "simulator": _Simulator},
    )
    monkeypatch.setattr(rc, "events_executor", _Executor)
    plan = [
        {"role": "recorder", "ros_args": ["rec"]},
        {"role": "module", "ros_args": ["m1"]},
        {"role": "module", "ros_args": ["m2"]},
        {"role": "simulator", "ros_args": ["sim"]},
    ]
    assert arm_host.run_host(plan, []) == rc.EXIT_OK
    assert seen == {"executor": ["m1", "m2"], "took": [2, 2]}
