"""
The distributed system end to end: ``runner.run`` and ``reconfig-insmc run`` against in-process.

Every run gets a ROS domain of its own, a ROS_DOMAIN_ID in 110-139 that is neither leased (the
runner's lock files) nor used by a live node process, so that two sessions of this file do not
meet. The pytest process never initialises rclpy (the graph is probed from
``_ros_graph_probe.py``, messages are decoded with rosbags). Runs are shared between tests
through module-scoped fixtures. After each run the test checks, by scanning ``/proc/*/environ``,
that no ``reconfig_insmc.ros`` process of that domain started by this session (marked by the
environment variable ``RECONFIG_INSMC_TEST_SESSION``, inherited by every child) is left, and
kills any it finds, by PID, so that one failure does not leak into the next test.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("mcap")
pytest.importorskip("rosbags")

from mcap.reader import make_reader  # noqa: E402
from rosbags.rosbag2 import Reader as BagReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

import _ros_procs  # noqa: E402
from _ros_procs import ROOT, SESSION_VAR, TEST_DIR, assert_arrays_equal  # noqa: E402
from reconfig_insmc.core import interfaces  # noqa: E402
from reconfig_insmc.core.config import load_arm_config  # noqa: E402
from reconfig_insmc.analysis.experiments import metrics_for  # noqa: E402
from reconfig_insmc.analysis.recordings import arrays_from_mcap  # noqa: E402
from reconfig_insmc.runner import (  # noqa: E402
    DomainLease,
    Supervisor,
    run,
    run_meta_for,  # noqa: E402
    ros_environment,
    write_module_params,
)
from reconfig_insmc.core.simulation import load_timeseries, simulate  # noqa: E402

pytestmark = pytest.mark.ros

DOMAIN_POOL = range(110, 140)  # ROS_DOMAIN_IDs of this file
SESSION = f"{os.getpid()}-{time.time_ns()}"
_ROTATE = itertools.count(os.getpid() % len(DOMAIN_POOL))

DURATION = 1.0
STEPS = 1000  # DURATION / 1 ms control period
#: metrics.json keys a ROS run adds to the in-process metrics
ROS_EXTRA_KEYS = {"backend", "mode", "domain_id", "run_wall_time_s", "ros", "status", "lost"}
STORE = get_typestore(Stores.ROS2_JAZZY)


# --------------------------------------------------------------------------- processes
def node_processes(domain_id: int, session: str | None = SESSION) -> list[tuple[int, str]]:
    return _ros_procs.node_processes(domain_id, session)


def leftovers_killed(domain_id: int) -> list[tuple[int, str]]:
    """Return the node processes of the domain still alive; each is then SIGKILLed, by PID."""
    return _ros_procs.kill_leftovers(domain_id, SESSION)


def lease_domain() -> DomainLease:
    """Return a held lease on a ROS_DOMAIN_ID of the pool that no live node process uses."""
    return _ros_procs.lease_domain(
        DOMAIN_POOL, next(_ROTATE)
    )  # successive runs, successive domains


def free_domain() -> int:
    """Return a ROS_DOMAIN_ID for runner.run or the CLI, which lease it themselves."""
    lease = lease_domain()
    lease.release()
    return lease.domain_id


@pytest.fixture(scope="module", autouse=True)
def session_mark():
    """Mark every process this module starts (children inherit the environment)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(SESSION_VAR, SESSION)
        yield


def wait_until(
    cond, timeout: float, what: str, proc: subprocess.Popen | None = None, logs=lambda: ""
) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(
                f"process exited ({proc.returncode}) while waiting for {what}\n{logs()}"
            )
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}\n{logs()}")
        time.sleep(0.05)


def read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def cli_env() -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    env.pop("ROS_DOMAIN_ID", None)
    return env


# --------------------------------------------------------------------------- shared runs
@functools.lru_cache(maxsize=None)
def reference(config: str, kind: str, duration: float):
    """Return the in-process run: (arrays, events as dicts, counters)."""
    arrays, events, counters = simulate(load_arm_config(config), kind, duration)
    return arrays, [e.as_dict() for e in events], counters


@dataclass
class RunResult:
    out: Path
    metrics: dict
    domain_id: int
    leftovers: list


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    """Give a function of (config, kind, duration): one runner.run per key for the module."""
    cache: dict = {}

    def get(config: str, kind: str, duration: float = DURATION) -> RunResult:
        key = (config, kind, duration)
        if key not in cache:
            did = free_domain()
            out = tmp_path_factory.mktemp(f"run_{config}_{kind}")
            try:
                metrics = run(config, kind, duration, "lockstep", out, domain_id=did, quiet=True)
                assert metrics["domain_id"] == did
                cache[key] = RunResult(out, metrics, did, leftovers_killed(did))
            except Exception as exc:  # noqa: BLE001 - every test of this run reports it
                leftovers_killed(did)
                cache[key] = exc
        r = cache[key]
        if isinstance(r, Exception):
            raise AssertionError(
                f"run({config!r}, {kind!r}, {duration}, 'lockstep') failed: "
                f"{type(r).__name__}: {r}"
            ) from r
        return r

    return get


# --------------------------------------------------------------------------- 1. equivalence
@pytest.mark.parametrize(
    "config,kind", [("a", "insmc"), ("a", "smc"), ("b", "insmc"), ("b", "smc")]
)
def test_lockstep_run_equals_inprocess_run(lockstep, config, kind):
    r = lockstep(config, kind)
    assert r.leftovers == [], f"node processes left in domain {r.domain_id}: {r.leftovers}"
    ref, events, counters = reference(config, kind, DURATION)
    assert counters["aborted"] is None and counters["control_steps"] == STEPS
    arrays, meta, rec_events = arrays_from_mcap(r.out / "run.mcap")
    assert meta["controller"] == kind and meta["mode"] == "lockstep"
    assert_arrays_equal(arrays, ref, "run.mcap", STEPS)
    ts, _ = load_timeseries(r.out / "timeseries.npz")
    assert_arrays_equal(ts, ref, "timeseries.npz", STEPS)
    assert rec_events == events

    metrics = json.loads((r.out / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(r.metrics))  # run() returns what it wrote
    expect = metrics_for(load_arm_config(config), kind, ref, events, DURATION)
    assert set(metrics) - set(expect) == ROS_EXTRA_KEYS, sorted(set(metrics) ^ set(expect))
    assert set(expect) <= set(metrics)
    assert (
        metrics["backend"] == "ros"
        and metrics["mode"] == "lockstep"
        and metrics["domain_id"] == r.domain_id
    )
    assert metrics["status"] == "finished" and metrics["lost"] == []  # every module throughout
    got = {k: metrics[k] for k in expect}
    expect = json.loads(json.dumps(expect))
    # the only metric computed from phi (reconstructed, see above)
    assert got["constraint"].pop("max_violation_m") == pytest.approx(
        expect["constraint"].pop("max_violation_m"), rel=0, abs=1e-12
    )
    assert got == expect


# --------------------------------------------------------------------------- 2. decentralization
@dataclass
class GraphRun:
    graph: dict
    modules: list
    cmdlines: dict  # module -> command line of its process, read from /proc while running
    leftovers: list


@pytest.fixture(scope="module")
def graph_run(tmp_path_factory):
    """Start the runner's processes as runner.run does; probe them while the run is stepping."""
    out = tmp_path_factory.mktemp("graph")
    cfg = load_arm_config("a").with_duration(60.0)  # far longer than the test: stopped below
    names = [m.name for m in cfg.modules]
    params = out / "params" / "modules.yaml"
    write_module_params(cfg, "insmc", params)
    lease = lease_domain()  # held, as runner.run holds its domain, until the processes are gone
    did = lease.domain_id
    env = ros_environment(did)
    sup = Supervisor(env, out / "logs")
    stepping = threading.Event()
    try:
        from reconfig_insmc.ros.mcap_recorder import ros_args as recorder_args

        sup.start(
            "mcap_recorder",
            "recorder",
            "mcap_recorder",
            recorder_args(
                str(out / "run.mcap"), names, run_meta_for(cfg, "insmc", 60.0, "lockstep")
            )[1:],
        )
        mods = {
            m.name: sup.start(
                f"module_{m.name}",
                "module",
                "module_controller",
                [
                    "-r",
                    f"__ns:=/{m.name}",
                    "-r",
                    "__node:=controller",
                    "--params-file",
                    str(params),
                ],
            )
            for m in cfg.modules
        }
        sup.start(
            "plant_simulator",
            "simulator",
            "plant_simulator",
            [
                "-p",
                f"config:={cfg.path}",
                "-p",
                "mode:=lockstep",
                "-p",
                "duration_s:=60.0",
                "-p",
                "startup_timeout_s:=90.0",
                "-p",
                "progress:=true",
            ],
            on_line=lambda line: stepping.set(),
        )

        def logs():
            return "\n".join(f"--- {p.label}:\n{read(p.log)}" for p in sup.procs)

        deadline = time.monotonic() + 120
        while not stepping.wait(0.1):
            bad = sup.first_failure()
            assert bad is None, f"{bad.label} exited with {bad.popen.returncode}\n{logs()}"
            assert time.monotonic() < deadline, f"the run did not start stepping\n{logs()}"
        cmdlines = {
            m: (Path("/proc") / str(p.pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            for m, p in mods.items()
        }
        spec = {
            "nodes": [["controller", f"/{m}"] for m in names]
            + [["plant_simulator", "/"], ["mcap_recorder", "/"]],
            "min_subscriptions": 3,
            "timeout_s": 60,
            "stable_s": 1.0,
        }
        probe = subprocess.Popen(
            [sys.executable, str(TEST_DIR / "_ros_graph_probe.py"), json.dumps(spec)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            stdin=subprocess.DEVNULL,
        )
        try:
            pout, perr = probe.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            probe.kill()
            pout, perr = probe.communicate(timeout=10)
            raise AssertionError(f"graph probe hung\n{perr}") from None
        assert probe.returncode == 0, f"graph probe failed ({probe.returncode}): {pout}\n{perr}"
        assert sup.first_failure() is None, logs()  # still stepping while probed
        graph = json.loads(pout.strip().splitlines()[-1])
    finally:
        sup.stop_all()
        left = leftovers_killed(did)
        lease.release()
    return GraphRun(graph, names, cmdlines, left)


def test_module_nodes_subscribe_only_to_their_namespace_and_clock(graph_run):
    g = graph_run.graph
    assert graph_run.leftovers == []
    assert set(g["all_nodes"]) == {
        "/graph_probe",
        "/mcap_recorder",
        "/plant_simulator",
        *(f"/{m}/controller" for m in graph_run.modules),
    }
    allowed_outside = {"/clock"}  # use_sim_time's subscription; rclpy subscribes to nothing else
    for m in graph_run.modules:
        subs = g["nodes"][f"/{m}/controller"]["subscribers"]
        outside = sorted(
            t for t in subs if not t.startswith(f"/{m}/") and t not in allowed_outside
        )
        assert outside == [], f"/{m}/controller subscribes outside /{m}/: {outside}"
        assert subs == {
            f"/{m}/state": ["sensor_msgs/msg/JointState"],
            f"/{m}/reference": ["trajectory_msgs/msg/JointTrajectory"],
            "/clock": ["rosgraph_msgs/msg/Clock"],
        }


def test_module_nodes_publish_their_command(graph_run):
    g = graph_run.graph
    for m in graph_run.modules:
        pubs = g["nodes"][f"/{m}/controller"]["publishers"]
        assert pubs.get(f"/{m}/command") == ["sensor_msgs/msg/JointState"], pubs
        allowed = {
            f"/{m}/command",
            interfaces.MODULES,
            interfaces.DIAGNOSTICS,
            "/parameter_events",
            "/rosout",
            f"/{m}/controller/transition_event",
        }  # the last three: every rclpy node, every managed (lifecycle) node
        assert set(pubs) <= allowed, sorted(set(pubs) - allowed)
    # and the simulator is who listens to the commands
    sim_subs = g["nodes"]["/plant_simulator"]["subscribers"]
    assert all(f"/{m}/command" in sim_subs for m in graph_run.modules)


def _others(me: str, modules: list) -> list:
    return [o for o in modules if o != me]


def test_module_process_command_lines_name_no_other_module(graph_run, lockstep):
    for m, cmd in graph_run.cmdlines.items():
        assert f"__ns:=/{m}" in cmd and "module_controller" in cmd, cmd
        for other in _others(m, graph_run.modules):
            assert other not in cmd, f"{m}'s process command line names {other}: {cmd}"
    # the same for the command lines runner.run itself used (first line of each module log)
    r = lockstep("a", "insmc")
    for m in graph_run.modules:
        cmd = read(r.out / "logs" / f"module_{m}.log").splitlines()[0]
        assert cmd.startswith("$ ") and f"__ns:=/{m}" in cmd, cmd
        for other in _others(m, graph_run.modules):
            assert other not in cmd, f"runner: {m}'s command line names {other}: {cmd}"


def test_module_parameter_files_name_no_other_module(lockstep):
    """The parameter file runner.run hands each module process holds that module's section only."""
    r = lockstep("a", "insmc")
    modules = [m.name for m in load_arm_config("a").modules]
    for m in modules:
        cmd = read(r.out / "logs" / f"module_{m}.log").splitlines()[0]
        files = re.findall(r"--params-file (\S+)", cmd)
        assert files, f"no --params-file in {cmd}"
        for f in files:
            text = Path(f).read_text()
            doc = yaml.safe_load(text)
            assert list(doc) == [
                f"/{m}/controller"
            ], f"{m}'s parameter file {f} has sections {list(doc)}: every module's model and gains"
            for other in _others(m, modules):
                assert other not in text, f"{m}'s parameter file {f} names {other}"


# --------------------------------------------------------------------------- 3. recording
LATCHED = set(interfaces.LATCHED_TOPICS)
PER_STEP_PLANT = (
    interfaces.JOINT_STATES,
    interfaces.CONSTRAINT_FORCE,
    interfaces.EE_ACTUAL,
    interfaces.EE_DESIRED,
)
CLOCK_EVERY = 10  # /clock at the simulator's default 100 Hz of sim time, 1 kHz steps


def _stamp_ns(topic: str, msg) -> int:
    s = msg.clock if topic == interfaces.CLOCK else msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


@pytest.fixture(scope="module")
def recording(lockstep):
    """
    Read the A/INSMC run's bag with rosbags.

    Give (run, topics->type, messages[topic] = [(log_time, msg)]).
    """
    r = lockstep("a", "insmc")
    msgs: dict = {}
    with BagReader(r.out) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        conn_counts = {c.topic: c.msgcount for c in reader.connections}
        for conn, t, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((t, STORE.deserialize_cdr(raw, conn.msgtype)))
    return r, topics, conn_counts, msgs


def documented_qos() -> dict:
    """
    Read docs/interfaces.md's QoS table.

    Give {"step" | "latched": (reliability, durability, history, depth)}.
    """
    rows = {}
    for line in (ROOT / "docs" / "interfaces.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4:
            continue
        kind = (
            "step"
            if cells[0].startswith("step data")
            else "latched" if cells[0].startswith("`/modules`, `/run_status`") else None
        )
        m = re.match(r"keep last (\d+)", cells[3])
        if kind and m:
            rows[kind] = (cells[1], cells[2].replace(" ", "_"), "keep_last", int(m.group(1)))
    assert set(rows) == {
        "step",
        "latched",
    }, f"QoS table of docs/interfaces.md not understood: {rows}"
    return rows


def test_recording_is_a_rosbag2_mcap(lockstep):
    r = lockstep("a", "insmc")
    modules = [m.name for m in load_arm_config("a").modules]
    expected_types = interfaces.recorded_topics(modules)
    documented = documented_qos()
    assert documented["latched"][:2] == ("reliable", "transient_local")
    assert documented["step"][:2] == ("reliable", "volatile")
    with open(r.out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(expected_types)
        for topic, ch in channels.items():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "ros2msg" and schema.name == expected_types[topic], (
                topic,
                schema.name,
            )
            assert schema.data, topic
            assert ch.message_encoding == "cdr", topic
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert isinstance(qos, list) and qos, (topic, qos)
            want = documented[("latched" if topic in LATCHED else "step")]
            for p in qos:
                assert (p["reliability"], p["durability"], p["history"], p["depth"]) == want, (
                    topic,
                    p,
                )
        st = summary.statistics
        by_topic = {summary.channels[cid].topic: n for cid, n in st.channel_message_counts.items()}
        assert st.message_count == sum(by_topic.values())
        counted: dict = {}
        for _, ch, _ in reader.iter_messages():
            counted[ch.topic] = counted.get(ch.topic, 0) + 1
        assert counted == by_topic
        assert st.message_start_time == 0 and st.message_end_time == (STEPS - 1) * 1_000_000


def test_recording_has_one_message_per_step_and_topic(recording):
    r, topics, conn_counts, msgs = recording
    modules = [m.name for m in load_arm_config("a").modules]
    assert topics == interfaces.recorded_topics(modules)
    counts = {t: len(v) for t, v in msgs.items()}
    assert counts == {t: n for t, n in conn_counts.items() if n}
    steps = [k * 1_000_000 for k in range(STEPS)]
    per_step = [
        *PER_STEP_PLANT,
        *(interfaces.module_topics(m)[w] for m in modules for w in ("state", "command")),
    ]
    clock = sorted(_stamp_ns(interfaces.CLOCK, msg) for _, msg in msgs[interfaces.CLOCK])
    assert clock == steps[::CLOCK_EVERY]
    for topic in per_step:
        stamps = sorted(_stamp_ns(topic, msg) for _, msg in msgs[topic])
        assert stamps == steps, f"{topic}: {len(stamps)} messages, not one per step"
        assert all(
            t == _stamp_ns(topic, msg) for t, msg in msgs[topic]
        ), f"{topic}: log_time != stamp"
    # the reference goes ahead in chunks of REFERENCE_CHUNK_STEPS samples: header.stamp is the
    # episode's start, and the sample times are every step once
    chunk = interfaces.REFERENCE_CHUNK_STEPS
    for m in modules:
        topic = interfaces.module_topics(m)["reference"]
        chunks = [msg for _, msg in msgs[topic]]
        assert len(chunks) == -(-STEPS // chunk), topic
        assert all(_stamp_ns(topic, c) == 0 and list(c.joint_names) == [m] for c in chunks)
        assert sorted(t for c in chunks for t, _ in _samples(c)) == steps, topic
    # a module announces itself again when its command writer matches more readers, and once
    # more, 'leaving', when it is stopped: one node instance per module
    ann = [msg for _, msg in msgs[interfaces.MODULES]]
    assert sorted({a.name for a in ann}) == modules
    for a in ann:
        kv = {v.key: v.value for v in a.values}
        assert kv["index"] == str(modules.index(a.name)) and kv["controller"] == "insmc"
        assert kv["node"] == f"/{a.name}/controller"
        assert json.loads(kv["param:index"]) == modules.index(a.name)
    assert len({(a.name, {v.key: v.value for v in a.values}["instance"]) for a in ann}) == len(
        modules
    )
    # the announcements report the readers the command writer matched: the simulator and the
    # recorder, before the first step
    for m in modules:
        seen = [
            int({v.key: v.value for v in a.values}["command_subscribers"])
            for a in ann
            if a.name == m
        ]
        assert max(seen) >= 2, (m, seen)
    # /run_status is latched with depth 1, so only its latest value is sure to reach a reader:
    # "waiting" is sometimes replaced by "running" before the recorder's reader has it (seen here)
    status = [msg.message for _, msg in msgs[interfaces.RUN_STATUS]]
    order = ["waiting", "running", "finished"]
    assert status[-1] == "finished" and all(s in order for s in status), status
    assert [order.index(s) for s in status] == sorted({order.index(s) for s in status}), status
    # the simulator's announced counts (what the recorder waits for) match the recording; it
    # announces every topic but the latched ones; for /diagnostics, which the modules publish
    # too, its own count is a lower bound
    final = {v.key: v.value for v in msgs[interfaces.RUN_STATUS][-1][1].values}
    announced = {
        k.removeprefix("count:"): int(v) for k, v in final.items() if k.startswith("count:")
    }
    diag = announced.pop(interfaces.DIAGNOSTICS)
    assert 0 < diag <= counts[interfaces.DIAGNOSTICS]
    assert announced == {
        t: n for t, n in counts.items() if t not in LATCHED and t != interfaces.DIAGNOSTICS
    }


def test_recorded_messages_decode_to_the_inprocess_values(recording):
    r, _, _, msgs = recording
    cfg = load_arm_config("a")
    modules = [m.name for m in cfg.modules]
    ref, _, _ = reference("a", "insmc", DURATION)
    normal = np.asarray(cfg.constraint.normal, dtype=float)

    def at(topic: str) -> dict:
        return {_stamp_ns(topic, m): m for _, m in msgs[topic]}

    by = {
        t: at(t)
        for t in msgs
        if t not in LATCHED and t not in (interfaces.MARKERS, interfaces.DIAGNOSTICS)
    }
    samples = {
        interfaces.module_topics(m)["reference"]: dict(
            s for _, c in msgs[interfaces.module_topics(m)["reference"]] for s in _samples(c)
        )
        for m in modules
    }
    sample = sorted({0, 1, 2, 3, 17, 99, 100, 250, 499, 500, 777, 998, 999})
    for k in sample:
        ns = k * 1_000_000
        if k % CLOCK_EVERY == 0:
            assert (
                by[interfaces.CLOCK][ns].clock.sec * 10**9 + by[interfaces.CLOCK][ns].clock.nanosec
                == ns
            )
        for i, m in enumerate(modules):
            t = interfaces.module_topics(m)
            st = by[t["state"]][ns]
            assert list(st.name) == [m, m + "_motor"]
            assert list(st.position) == [ref["q"][k, i], ref["theta_m"][k, i]], (k, m)
            assert list(st.velocity) == [ref["dq"][k, i], ref["dtheta_m"][k, i]], (k, m)
            pt = samples[t["reference"]][ns]
            assert (list(pt.positions), list(pt.velocities), list(pt.accelerations)) == (
                [ref["q_ref"][k, i]],
                [ref["dq_ref"][k, i]],
                [ref["ddq_ref"][k, i]],
            ), (k, m)
            cmd = by[t["command"]][ns]
            assert list(cmd.name) == [m + "_motor"] and list(cmd.effort) == [ref["u"][k, i]], (
                k,
                m,
            )
        js = by[interfaces.JOINT_STATES][ns]
        assert list(js.name) == modules + [m + "_motor" for m in modules]
        assert list(js.effort) == list(ref["tau_fc"][k]) + list(ref["u"][k])
        w = by[interfaces.CONSTRAINT_FORCE][ns]
        assert w.header.frame_id == "world"
        assert [w.wrench.force.x, w.wrench.force.y, w.wrench.force.z] == list(
            ref["lambda"][k] * normal
        ), k
        assert [w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z] == [0.0, 0.0, 0.0]
        for topic, key in ((interfaces.EE_ACTUAL, "ee"), (interfaces.EE_DESIRED, "ee_ref")):
            p = by[topic][ns].point
            assert [p.x, p.y, p.z] == list(ref[key][k]), (topic, k)


def test_robot_description_is_the_urdf_of_the_arm_latched_and_recorded(recording):
    from reconfig_insmc.core.urdf import urdf_from_config

    _, _, _, msgs = recording
    (desc,) = [m.data for _, m in msgs[interfaces.ROBOT_DESCRIPTION]]  # one episode, one URDF
    assert desc == urdf_from_config(load_arm_config("a"))


def test_each_module_sends_a_heartbeat_with_its_last_command(recording):
    """
    Check the modules' 1 Hz status on /diagnostics against the recorded commands.

    Each module's heartbeat names it (``<module>/controller``), is OK in this run without
    events, and its last command is the command the module recorded for the step it names.
    """
    _, _, _, msgs = recording
    modules = [m.name for m in load_arm_config("a").modules]
    beats = {m: [] for m in modules}
    for _, arr in msgs[interfaces.DIAGNOSTICS]:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name.endswith("/controller") and "last_command_nm" in values:
                beats[st.name.split("/")[0]].append((st, values))
    for m in modules:
        assert beats[m], f"no heartbeat of {m}"
        commands = {
            interfaces.stamp_to_ns(c.header.stamp): c.effort[0]
            for _, c in msgs[interfaces.module_topics(m)["command"]]
        }
        for st, values in beats[m]:
            assert st.level == 0 and st.message == "running", (m, st)
            assert values["episode"] == "0" and values["controller"] == "insmc"
            if values["last_step_s"] != "none":
                k_ns = round(float(values["last_step_s"]) * 1e9)
                assert float(values["last_command_nm"]) == commands[k_ns], (m, values)


def _samples(chunk):
    """Return (sample time in ns, point) of each point of a reference chunk."""
    start = interfaces.stamp_to_ns(chunk.header.stamp)
    return [(start + interfaces.duration_to_ns(p.time_from_start), p) for p in chunk.points]


# --------------------------------------------------------------------------- 4. failures
def test_cli_bad_config_path_is_one_error_line(tmp_path):
    did = free_domain()
    cmd = [
        sys.executable,
        "-m",
        "reconfig_insmc.cli",
        "run",
        "--config",
        "/nonexistent.yaml",
        "--controller",
        "insmc",
        "--duration",
        "0.1",
        "--domain-id",
        str(did),
        "--out",
        str(tmp_path / "out"),
    ]
    p = subprocess.run(
        cmd,
        cwd=ROOT,
        env=cli_env(),
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert (
        len(lines) == 1 and lines[0].startswith("error:") and "/nonexistent.yaml" in lines[0]
    ), p.stderr
    assert "Traceback" not in p.stderr + p.stdout
    assert node_processes(did) == []


# a killed module: test_reconfiguration.py (it is lost, the run goes on, a restarted node rejoins)


# --------------------------------------------------------------------------- 5. realtime
@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("realtime")
    did = free_domain()
    try:
        metrics = run("a", "insmc", 0.5, "realtime", out, domain_id=did, quiet=True)
    except Exception as exc:  # noqa: BLE001 - both tests report it
        metrics = exc
    finally:
        left = leftovers_killed(did)
    return out, metrics, left


def _realtime(realtime_run):
    out, metrics, left = realtime_run
    if isinstance(metrics, Exception):
        raise AssertionError(
            f"run('a', 'insmc', 0.5, 'realtime') raised {type(metrics).__name__}: " f"{metrics}"
        ) from metrics
    return out, metrics, left


def test_realtime_run_reports_latency(realtime_run):
    out, metrics, left = _realtime(realtime_run)
    assert left == []
    m = json.loads((out / "metrics.json").read_text())
    assert m == json.loads(json.dumps(metrics))
    assert m["mode"] == "realtime" and m["steps"] == 500
    ros = m["ros"]
    for key in ("latency_p50_us", "latency_p99_us", "missed_deadlines"):
        assert key in ros, sorted(ros)
        assert isinstance(ros[key], (int, float)) and math.isfinite(ros[key]), (key, ros[key], ros)


def test_realtime_commands_reach_the_plant(realtime_run):
    """The motor torque the plant applied (/joint_states motor efforts) is not zero throughout."""
    out, _, _ = _realtime(realtime_run)
    n = len(load_arm_config("a").modules)
    with BagReader(out) as reader:
        applied = np.array(
            [
                list(STORE.deserialize_cdr(raw, c.msgtype).effort)[n:]
                for c, _, raw in reader.messages()
                if c.topic == interfaces.JOINT_STATES
            ]
        )
        commanded = np.array(
            [
                STORE.deserialize_cdr(raw, c.msgtype).effort[0]
                for c, _, raw in reader.messages()
                if c.topic == "/joint1/command"
            ]
        )
    assert applied.shape == (500, n) and len(commanded) == 500
    assert np.any(commanded != 0)  # the modules did command torque
    assert np.any(applied != 0), "the plant applied zero motor torque for the whole realtime run"


# --------------------------------------------------------------------------- 6. reconfiguration
def test_three_module_configuration(lockstep):
    r = lockstep("c3", "insmc", 0.5)
    assert r.leftovers == []
    modules = ["joint1", "joint2", "joint3"]
    assert [m.name for m in load_arm_config("c3").modules] == modules
    assert sorted(p.name for p in (r.out / "logs").glob("module_*.log")) == [
        f"module_{m}.log" for m in modules
    ]
    for m in modules:
        assert f"module {m} " in read(r.out / "logs" / f"module_{m}.log")
    with BagReader(r.out) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        ann = [
            STORE.deserialize_cdr(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == interfaces.MODULES
        ]
        counts: dict = {}
        for c, _, _ in reader.messages():
            counts[c.topic] = counts.get(c.topic, 0) + 1
    assert topics == interfaces.recorded_topics(modules)
    assert sorted({(a.name, {v.key: v.value for v in a.values}["index"]) for a in ann}) == [
        (m, str(i)) for i, m in enumerate(modules)
    ]
    for m in modules:
        for what, topic in interfaces.module_topics(m).items():
            n = -(-500 // interfaces.REFERENCE_CHUNK_STEPS) if what == "reference" else 500
            assert counts.get(topic) == n, (topic, counts.get(topic))
    ref, events, counters = reference("c3", "insmc", 0.5)
    assert counters["aborted"] is None
    arrays, _, rec_events = arrays_from_mcap(r.out / "run.mcap")
    assert arrays["q"].shape == (500, 3)
    assert_arrays_equal(arrays, ref, "c3 run.mcap", 500)
    assert rec_events == events
