"""
The mcap_recorder node and mcap_analysis against a synthetic run published with the contract's QoS.

Every ROS process runs in its own process with its own ROS_DOMAIN_ID (150-169); the test process
itself never initialises rclpy (it only serializes/deserializes messages).
"""

from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from _ros_procs import Proc, publisher_cmd, record_run, recorder_cmd, ros_env  # noqa: E402
from _run_data import (  # noqa: E402
    DIAGNOSTICS_EVERY,
    MARKER_EVERY,
    MODULES,
    NORMAL,
    PERIOD_NS,
    module_values,
    plant_values,
    run_meta,
)
from reconfig_insmc.core import interfaces  # noqa: E402
from reconfig_insmc.ros import common as ros_common  # noqa: E402
from reconfig_insmc.core.config import ramped_sine  # noqa: E402
from reconfig_insmc.analysis.recordings import arrays_from_mcap, plot_mcap  # noqa: E402
from reconfig_insmc.bag import (  # noqa: E402
    add_run_meta,
    RUN_META_KEY,
    RUN_META_RECORD,
    Rosbag2McapWriter,
    message_counts,
    read_messages,
    recover_mcap,
)

pytestmark = pytest.mark.ros
STEPS = 400


def expected_counts(steps: int) -> dict:
    n = {t: steps for t in interfaces.recorded_topics(MODULES)}
    n[interfaces.MARKERS] = len(range(0, steps, MARKER_EVERY))
    n[interfaces.DIAGNOSTICS] = len(range(0, steps, DIAGNOSTICS_EVERY))
    n[interfaces.MODULES] = len(MODULES)
    n[interfaces.RUN_STATUS] = 2  # waiting, finished
    n[interfaces.ROBOT_DESCRIPTION] = 1
    return n


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recorded")
    bag, sent, rc, rec, pub = record_run(tmp, 151, STEPS)
    assert rc == 0, rec.logs()
    return bag, sent, rec


def test_recorder_exits_0_and_counts_match(recording):
    bag, sent, rec = recording
    assert sent == expected_counts(STEPS)  # the helper sent what the test expects
    assert message_counts(bag) == sent  # no loss, no duplicates
    err = rec.stderr()
    assert "Traceback" not in err
    n = len(interfaces.recorded_topics(MODULES))
    assert f"recording {n} topics to" in err and "closed" in err
    assert "/joint1/command: 400" in err


def test_the_live_recording_is_written_in_small_chunks(recording):
    """
    Finish a chunk at chunk_size_bytes (64 KiB by default), not at rosbag2's 768 KiB.

    A chunk's finish (compression, CRC, index) runs on the recorder's thread: at 768 KiB it
    takes 5-20 ms, longer than a control period (docs/benchmarks.md, "MCAP chunks").
    """
    from mcap.reader import make_reader

    from reconfig_insmc.ros.mcap_recorder import RECORDER_CHUNK_SIZE

    bag, _, _ = recording
    with open(bag / "bag_0.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    total = sum(c.uncompressed_size for c in chunks)
    assert total > 4 * RECORDER_CHUNK_SIZE, total  # enough data for several chunks
    # a chunk is finished by the first message that takes it past the size (< 1 KiB here)
    assert all(c.uncompressed_size < RECORDER_CHUNK_SIZE + 1024 for c in chunks[:-1])
    assert len(chunks) >= total // (RECORDER_CHUNK_SIZE + 1024)


def test_bag_opens_with_rosbags_and_mcap(recording):
    bag, sent, _ = recording
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    counts = {}
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == interfaces.recorded_topics(
            MODULES
        )
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == "/joint1/state" and counts[conn.topic] == 8:
                msg = store.deserialize_cdr(raw, conn.msgtype)
                assert list(msg.position) == [
                    module_values(7, 0)["q"],
                    module_values(7, 0)["theta_m"],
                ]
    assert counts == sent
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == sum(sent.values())
    assert json.loads(info["custom_data"][RUN_META_RECORD]) == run_meta(STEPS)


def test_log_time_is_the_stamp_and_qos_is_the_offered_one(recording):
    bag, sent, _ = recording
    steps_ns = {k * PERIOD_NS for k in range(STEPS)}
    (file,) = sorted(bag.glob("*.mcap"))
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        qos = {
            c.topic: yaml.safe_load(c.metadata["offered_qos_profiles"])
            for c in summary.channels.values()
        }
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        from reconfig_insmc.bag import message_class

        seen = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            msg = deserialize_message(message.data, message_class(schema.name))
            if hasattr(msg, "header"):
                stamp = interfaces.stamp_to_ns(msg.header.stamp)
            elif channel.topic == interfaces.CLOCK:
                stamp = interfaces.stamp_to_ns(msg.clock)
            elif channel.topic == interfaces.MARKERS:
                stamp = interfaces.stamp_to_ns(msg.markers[0].header.stamp)
            else:  # no stamp: the announcements, the status, the URDF
                assert channel.topic in interfaces.LATCHED_TOPICS, channel.topic
                assert message.log_time in steps_ns  # the latest /clock at arrival
                continue
            assert message.log_time == stamp, channel.topic
            assert stamp in steps_ns
            seen += 1
    assert seen == sum(sent.values()) - sum(sent[t] for t in interfaces.LATCHED_TOPICS)
    for topic in interfaces.recorded_topics(MODULES):
        (p,) = qos[topic]
        latched = topic in interfaces.LATCHED_TOPICS
        offered = ros_common.LATCHED_QOS if latched else ros_common.STEP_QOS
        assert (p["reliability"], p["durability"], p["history"], p["depth"]) == (
            "reliable",
            "transient_local" if latched else "volatile",
            "keep_last",
            offered.depth,
        )
    assert json.loads(records[RUN_META_RECORD][RUN_META_KEY]) == run_meta(STEPS)


def test_arrays_from_mcap_gives_back_the_published_values(recording, tmp_path):
    bag, _, _ = recording
    arrays, meta, events = arrays_from_mcap(bag)
    assert meta == run_meta(STEPS)
    assert events == [{"t": 0.0, "kind": "test_event", "module": "joint1", "detail": "x"}]
    n = len(MODULES)
    ks = np.arange(STEPS)
    assert arrays["t"].shape == (STEPS,) and np.array_equal(arrays["t"], ks * PERIOD_NS / 1e9)
    for key in ("q", "dq", "theta_m", "dtheta_m", "q_ref", "dq_ref", "ddq_ref", "u", "tau_fc"):
        want = np.array([[module_values(k, i)[key] for i in range(n)] for k in ks])
        assert arrays[key].shape == (STEPS, n)
        assert np.array_equal(arrays[key], want), key
    plant = [plant_values(k) for k in ks]
    lam = np.array([p["lambda"] for p in plant])
    assert np.array_equal(
        arrays["lambda"], (lam[:, None] * np.asarray(NORMAL)) @ np.asarray(NORMAL)
    )
    assert np.array_equal(arrays["ee"], np.array([p["ee"] for p in plant]))
    assert np.array_equal(arrays["ee_ref"], np.array([p["ee_ref"] for p in plant]))
    c = meta["constraint"]
    d = [
        ramped_sine(k * 1e-3, c["offset"], c["amplitude"], c["omega"], c["phase"], c["ramp"])[0]
        for k in ks
    ]
    assert np.allclose(
        arrays["phi"], np.array([p["ee"][2] for p in plant]) - d, rtol=0, atol=1e-15
    )
    assert arrays["dphi"].shape == (STEPS,) and np.isnan(arrays["dphi"]).all()

    metrics = plot_mcap(bag, tmp_path / "plots")
    for name in ("fig_error_torque.png", "fig_constraint.png", "metrics.json"):
        assert (tmp_path / "plots" / name).stat().st_size > 0
    on_disk = json.loads((tmp_path / "plots" / "metrics.json").read_text())
    assert on_disk == metrics and metrics["steps"] == STEPS and metrics["controller"] == "insmc"
    err = arrays["q"][:, 0] - arrays["q_ref"][:, 0]
    assert math.isclose(
        metrics["joints"][0]["rms_error_rad"], float(np.sqrt(np.mean(err**2))), rel_tol=1e-12
    )


@pytest.mark.parametrize("sig,domain", [(signal.SIGTERM, 152), (signal.SIGINT, 153)])
def test_signal_mid_run_leaves_a_readable_bag(tmp_path, sig, domain):
    env = ros_env(domain)
    bag = tmp_path / "bag"
    procs = []
    try:
        rec = Proc("recorder", recorder_cmd(bag, MODULES, run_meta(STEPS)), env, tmp_path)
        procs.append(rec)
        pub = Proc("publisher", publisher_cmd({"steps": STEPS, "pause_after": 199}), env, tmp_path)
        procs.append(pub)
        pub.wait_for_output("PAUSED", 120)
        rec.popen.send_signal(sig)
        assert rec.wait(30) == 0, rec.logs()
        assert "Traceback" not in rec.stderr()
        assert f"{sig.name}: closing the recording early" in rec.stderr()
    finally:
        for p in procs:
            p.stop()
    recovered = recover_mcap(bag)  # a complete file is left as it is
    counts = message_counts(bag)
    assert recovered == sum(counts.values())
    assert set(counts) == set(interfaces.recorded_topics(MODULES))
    assert 0 < counts[interfaces.CLOCK] <= 200 and all(n <= 200 for n in counts.values())
    assert sum(1 for _ in read_messages(bag)) == sum(counts.values())
    assert (bag / "metadata.yaml").exists()
    # what was recorded up to the signal is the published data
    arrays, meta, _ = arrays_from_mcap(bag, strict=False)
    k = np.arange(len(arrays["t"]))
    assert np.array_equal(arrays["q"][:, 0], [module_values(i, 0)["q"] for i in k])


def test_sigkill_leaves_the_written_chunks_readable_and_info_and_recover_say_so(tmp_path):
    """
    Kill the recorder (SIGKILL): it cannot close its file, the chunks it wrote stay readable.

    ``reconfig-insmc info`` says the file was cut short, and ``recover`` rewrites it whole with
    every message of those chunks, each equal to what was published.
    """
    import subprocess
    import sys

    env = ros_env(156)
    bag = tmp_path / "bag"
    steps = 4000  # about 4 MB: several 768 kB chunks are written before the kill
    procs = []
    try:
        rec = Proc("recorder", recorder_cmd(bag, MODULES, run_meta(steps)), env, tmp_path)
        procs.append(rec)
        pub = Proc(
            "publisher", publisher_cmd({"steps": steps, "pause_after": steps - 1}), env, tmp_path
        )
        procs.append(pub)
        pub.wait_for_output("PAUSED", 180)
        import time

        time.sleep(1.0)  # let the recorder take what was sent
        rec.popen.send_signal(signal.SIGKILL)
        assert rec.wait(30) == -signal.SIGKILL
    finally:
        for p in procs:
            p.stop()
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as f:
        with pytest.raises(Exception):  # no summary: not closed
            make_reader(f).get_summary()

    def cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "reconfig_insmc.cli", *args],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )

    info = cli("info", str(files[0]), "--json")
    assert info.returncode == 0 and "Traceback" not in info.stderr, info.stderr
    described = json.loads(info.stdout)
    assert "cut short" in cli("info", str(files[0])).stdout
    fixed = cli("recover", str(files[0]))
    assert fixed.returncode == 0 and "Traceback" not in fixed.stderr, fixed.stderr
    with open(files[0], "rb") as f:
        assert make_reader(f).get_summary() is not None
    counts = message_counts(bag)
    total = sum(counts.values())
    assert total > 10_000, counts  # several chunks survived
    assert total == sum(1 for _ in read_messages(bag))
    assert described and "Traceback" not in info.stdout
    # what survived is the published data, step by step from the start
    arrays, meta, _ = arrays_from_mcap(bag, strict=False)
    k = np.arange(len(arrays["t"]))
    assert len(k) > 500
    assert np.array_equal(arrays["q"][:, 0], [module_values(i, 0)["q"] for i in k])


def test_timeout_when_announced_counts_are_not_reached(tmp_path):
    bag, sent, rc, rec, pub = record_run(
        tmp_path, 154, 50, {"extra_count": {"/joint1/state": 3}}, finish_timeout_s=1.0
    )
    assert rc == 1, rec.logs()
    err = rec.stderr()
    assert "short topics: /joint1/state 50/53" in err and "Traceback" not in err
    assert message_counts(bag) == sent  # closed and complete anyway


@pytest.mark.parametrize(
    "params,needle",
    [
        (["-p", "output:=OUT", "-p", "run_meta:='{not json'"], "'run_meta' is not valid JSON"),
        (["-p", "output:=OUT", "-p", "run_meta:='[1, 2]'"], "'run_meta' must be a JSON object"),
        (["-p", "output:=OUT", "-p", 'run_meta:={"a": 1}'], "bad arguments"),  # not YAML-quoted
        (["-p", "run_meta:='{}'"], "'output' (bag directory) is required"),
        (
            ["-p", "output:=OUT", "-p", "finish_timeout_s:=-1.0"],
            "'finish_timeout_s' must be a positive",
        ),
        (
            ["-p", "output:=OUT", "-p", "chunk_size_bytes:=100"],
            "'chunk_size_bytes' must be an integer >= 1024",
        ),
    ],
)
def test_bad_parameters_exit_2_without_traceback(tmp_path, params, needle):
    import subprocess
    import sys

    params = [p.replace("OUT", str(tmp_path / "bag")) for p in params]
    res = subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.ros.mcap_recorder", "--ros-args", *params],
        env=ros_env(155),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("mcap_recorder: error:")]
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert not (tmp_path / "bag").exists()


# ------------------------------------------------------------------ mcap_analysis errors (no ROS)
def _synthetic_bag(path, steps, skip=None, meta=True):
    from geometry_msgs.msg import PointStamped, WrenchStamped
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    text = json.dumps(run_meta(steps))
    with Rosbag2McapWriter(path, custom_data={RUN_META_RECORD: text} if meta else None) as w:
        if meta:
            add_run_meta(w, text)
        types = interfaces.recorded_topics(MODULES)
        ch = {t: w.add_topic(t, types[t], [ros_common.STEP_QOS]) for t in types}
        for k in range(steps):
            ns = k * PERIOD_NS
            v, p = module_values(k, 0), plant_values(k)
            msgs = {
                "/joint1/state": JointState(
                    name=["joint1", "joint1_motor"],
                    position=[v["q"], v["theta_m"]],
                    velocity=[v["dq"], v["dtheta_m"]],
                ),
                "/joint1/reference": JointTrajectory(
                    joint_names=["joint1"],
                    points=[
                        JointTrajectoryPoint(
                            positions=[v["q_ref"]],
                            velocities=[v["dq_ref"]],
                            accelerations=[v["ddq_ref"]],
                        )
                    ],
                ),
                "/joint1/command": JointState(name=["joint1_motor"], effort=[v["u"]]),
                "/joint_states": JointState(
                    name=["joint1", "joint1_motor"], effort=[v["tau_fc"], v["u"]]
                ),
                "/constraint_force": WrenchStamped(),
                "/end_effector/actual": PointStamped(),
                "/end_effector/desired": PointStamped(),
            }
            msgs["/constraint_force"].wrench.force.z = p["lambda"]
            for topic, msg in msgs.items():
                if skip == (topic, k):
                    continue
                interfaces.ns_to_stamp(ns, msg.header.stamp)
                w.write(ch[topic], serialize_message(msg), ns)
    return path


def test_arrays_from_mcap_names_the_missing_step(tmp_path):
    bag = _synthetic_bag(tmp_path / "ok", 20)
    arrays, _, events = arrays_from_mcap(bag)
    assert arrays["u"].shape == (20, 1) and events == []
    # the applied torques come from /joint_states (motor efforts)
    bag = _synthetic_bag(tmp_path / "gap", 20, skip=("/joint_states", 7))
    with pytest.raises(
        ValueError, match=r"gap_0\.mcap: topic /joint_states: 1 of 20 steps missing, first k=7"
    ):
        arrays_from_mcap(bag)
    arrays, _, _ = arrays_from_mcap(bag, strict=False)
    assert np.isnan(arrays["u"][7, 0]) and not np.isnan(arrays["u"][8, 0])
    bag = _synthetic_bag(tmp_path / "base", 20, skip=("/joint1/state", 5))
    with pytest.raises(
        ValueError, match=r"topic /joint1/state: steps missing between k=4 .* and k=6"
    ):
        arrays_from_mcap(bag)


def test_arrays_from_mcap_rejects_foreign_recordings(tmp_path):
    bag = _synthetic_bag(tmp_path / "foreign", 3, meta=False)
    with pytest.raises(ValueError, match=r"foreign_0\.mcap: not a reconfig_insmc recording"):
        arrays_from_mcap(bag)
    with pytest.raises(ValueError, match="no such MCAP file"):
        arrays_from_mcap(tmp_path / "nothing")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="junk.mcap"):
        arrays_from_mcap(tmp_path / "junk.mcap")


def test_the_logged_recorder_command_line_runs_pasted_into_a_shell(tmp_path):
    """
    Run the recorder's command line, as the runner logs it, through ``bash -c``.

    Its ``run_meta`` is JSON in a YAML string: a line joined without shell quoting loses the
    quotes, and rcl refuses the parameter. The recording the shell's recorder writes holds the
    run's metadata unchanged.
    """
    import shutil

    from _ros_procs import lease_domain
    from reconfig_insmc.analysis.recordings import read_run_meta
    from reconfig_insmc.ros.mcap_recorder import ros_args
    from reconfig_insmc.runner import Supervisor, ros_environment

    meta = dict(run_meta(STEPS), note="it's \"quoted\"; $HOME {a: [b]}")
    bag = tmp_path / "run bag"
    with lease_domain(range(150, 170), 8) as lease:
        env = ros_environment(lease.domain_id)
        sup = Supervisor(env, tmp_path / "logs")
        args = ros_args(bag, MODULES, meta)[1:]
        proc = sup.start("mcap_recorder", "recorder", "mcap_recorder", args)
        sup.stop(proc)
        line = proc.log.read_text().splitlines()[0]
        assert line.startswith("$ ")
        shutil.rmtree(bag, ignore_errors=True)
        env.pop(interfaces.SUPERVISOR_ENV)  # started by hand, as docs/interfaces.md says
        shell = Proc("shell_recorder", ["bash", "-c", line[2:]], env, tmp_path)
        try:
            deadline = time.monotonic() + 60
            while "recording " not in shell.stderr():
                assert shell.popen.poll() is None, shell.logs()
                assert time.monotonic() < deadline, shell.logs()
                time.sleep(0.05)
            shell.popen.send_signal(signal.SIGINT)
            assert shell.wait(30) == 0, shell.logs()
        finally:
            shell.stop()
    assert "error" not in shell.stderr().lower(), shell.logs()
    assert read_run_meta(bag) == meta
