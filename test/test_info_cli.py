"""
``reconfig-insmc info``, ``recover`` and ``replay`` (reconfig_insmc.bag, cli).

Recordings are made here with the project's writer (reconfig_insmc.bag.Rosbag2McapWriter)
from known messages, so every count, QoS and message can be checked against what was written.
Cut-short files come from truncating a complete file inside a chunk, and from SIGKILL of a
writer process.
The two replay tests start ROS processes, each in its own ROS_DOMAIN_ID (200-209).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.records import Chunk, Message  # noqa: E402
from mcap.stream_reader import StreamReader, breakup_chunk  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from _ros_procs import ROOT, Proc, counter_cmd, ros_env  # noqa: E402
from _run_data import PERIOD_NS, module_values, run_meta  # noqa: E402
from reconfig_insmc import cli  # noqa: E402
from reconfig_insmc.core import interfaces  # noqa: E402
from reconfig_insmc.ros import common as ros_common  # noqa: E402
from reconfig_insmc.bag import (  # noqa: E402
    add_run_meta,
    cut_short_line,
    Rosbag2McapWriter,
    RUN_META_RECORD,
)

STEPS = 200
EVENT_STEP, WARN_STEP = 30, 40
EVENTS = [
    {
        "t": EVENT_STEP * 1e-3,
        "t_end": 0.045,
        "kind": "torque_limit",
        "module": "joint1",
        "detail": "motor torque limit",
        "count": 4,
    }
]
EPISODES = [
    {"episode": 0, "config": "a", "modules": ["joint1"], "start_step": 0, "steps": 120},
    {"episode": 1, "config": "b", "modules": ["joint1", "joint2"], "start_step": 120, "steps": 80},
]
TOPICS = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/joint1/state": "sensor_msgs/msg/JointState",
    "/end_effector/actual": "geometry_msgs/msg/PointStamped",
    "/modules": "diagnostic_msgs/msg/DiagnosticStatus",
    "/run_status": "diagnostic_msgs/msg/DiagnosticStatus",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
#: (reliability, durability, depth) offered per topic
QOS = {
    "/clock": ("reliable", "volatile", 3000),
    "/joint1/state": ("reliable", "volatile", 3000),
    "/end_effector/actual": ("best_effort", "volatile", 5),
    "/modules": ("reliable", "transient_local", 1),
    "/run_status": ("reliable", "transient_local", 1),
    "/diagnostics": ("reliable", "volatile", 3000),
}


def _stamp(ns, msg):
    interfaces.ns_to_stamp(ns, msg)
    return msg


def make_recording(
    path, steps=STEPS, episodes=True, chunk_size=1500, compression="zstd", announce_extra=None
):
    """
    Write a synthetic run; return (mcap file, [(topic, log_time, publish_time, data)]).

    The messages in write order. ``announce_extra`` ({topic: n}): the final /run_status
    announces n more messages than were written.
    """
    written = []
    meta = json.dumps(run_meta(steps))
    qos = {
        "/end_effector/actual": qos_profile_sensor_data,
        "/modules": ros_common.LATCHED_QOS,
        "/run_status": ros_common.LATCHED_QOS,
    }
    with Rosbag2McapWriter(
        path, chunk_size=chunk_size, compression=compression, custom_data={RUN_META_RECORD: meta}
    ) as w:
        add_run_meta(w, meta)
        ch = {
            t: w.add_topic(t, typ, [qos.get(t, ros_common.STEP_QOS)]) for t, typ in TOPICS.items()
        }

        def put(topic, msg, ns):
            data = serialize_message(msg)
            w.write(ch[topic], data, ns, ns + 7)
            written.append((topic, ns, ns + 7, data))

        put(
            "/modules",
            DiagnosticStatus(
                name="joint1", hardware_id="m", values=[KeyValue(key="index", value="0")]
            ),
            0,
        )
        put("/run_status", DiagnosticStatus(name="plant_simulator", message="waiting"), 0)
        for k in range(steps):
            ns = k * PERIOD_NS
            v = module_values(k, 0)
            put("/clock", Clock(clock=_stamp(ns, Clock().clock)), ns)
            js = JointState(
                name=["joint1", "joint1_motor"],
                position=[v["q"], v["theta_m"]],
                velocity=[v["dq"], v["dtheta_m"]],
            )
            _stamp(ns, js.header.stamp)
            put("/joint1/state", js, ns)
            if k % 2 == 0:
                p = PointStamped()
                _stamp(ns, p.header.stamp)
                p.point.x = v["q"]
                put("/end_effector/actual", p, ns)
            statuses = []
            if k % 50 == 0:
                statuses.append(
                    DiagnosticStatus(
                        level=DiagnosticStatus.OK, name="plant_simulator/plant", message="running"
                    )
                )
            if k == EVENT_STEP:
                statuses.append(
                    DiagnosticStatus(
                        level=DiagnosticStatus.WARN,
                        name="plant_simulator/torque_limit",
                        hardware_id="joint1",
                        message="motor torque limit",
                    )
                )
            if k == WARN_STEP:
                statuses.append(
                    DiagnosticStatus(
                        level=DiagnosticStatus.WARN,
                        name="joint1/controller",
                        hardware_id="m",
                        message="command saturated",
                    )
                )
            if statuses:
                arr = DiagnosticArray(status=statuses)
                _stamp(ns, arr.header.stamp)
                put("/diagnostics", arr, ns)
        counts = {}
        for topic, *_ in written:
            counts[topic] = counts.get(topic, 0) + 1
        counts["/run_status"] += 1
        for t, extra in (announce_extra or {}).items():
            counts[t] += extra
        values = {
            "steps": str(steps),
            "mode": "lockstep",
            "config": "a",
            "events": json.dumps(EVENTS),
            "controllers": json.dumps({"joint1": "insmc"}),
            **{f"count:{t}": str(n) for t, n in counts.items()},
        }
        if episodes:
            values["episodes"] = json.dumps(EPISODES)
        put(
            "/run_status",
            DiagnosticStatus(
                name="plant_simulator",
                message="finished",
                values=[KeyValue(key=k, value=v) for k, v in values.items()],
            ),
            (steps - 1) * PERIOD_NS,
        )
    return w.path, written


def chunk_table(file):
    """Return [(start, end, [(topic, log_time, publish_time, data)])] of every chunk."""
    data = file.read_bytes()
    with open(file, "rb") as stream:
        summary = make_reader(stream).get_summary()
    topic_of = {cid: c.topic for cid, c in summary.channels.items()}
    table = []
    for index in summary.chunk_indexes:
        start, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
        record = next(
            StreamReader(io.BytesIO(data[start:end]), skip_magic=True, emit_chunks=True).records
        )
        assert isinstance(record, Chunk)
        msgs = [
            (topic_of[r.channel_id], r.log_time, r.publish_time, bytes(r.data))
            for r in breakup_chunk(record)
            if isinstance(r, Message)
        ]
        table.append((start, end, msgs))
    return table


def file_messages(file):
    """Return [(topic, log_time, publish_time, data)] in file order, read with the mcap reader."""
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None
        return [
            (c.topic, m.log_time, m.publish_time, bytes(m.data))
            for _, c, m in reader.iter_messages(log_time_order=False)
        ]


def counts_of(messages):
    out = {t: 0 for t in TOPICS}
    for topic, *_ in messages:
        out[topic] += 1
    return out


def run_cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def run_proc(*argv, env=None, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.cli", *map(str, argv)],
        cwd=ROOT,
        env=env or ros_env(209),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    bag = tmp_path_factory.mktemp("info") / "bag"
    file, written = make_recording(bag)
    return bag, file, written


# ------------------------------------------------------------------ info of a complete recording


def test_info_json_matches_what_was_written(recording, capsys):
    bag, file, written = recording
    code, out, err = run_cli(capsys, "info", "--json", bag)
    assert code == 0, err
    info = json.loads(out)
    assert info["file"] == str(file) and info["size_bytes"] == file.stat().st_size
    assert info["complete"] is True and info["cut_short"] is False and "cut short" not in out + err
    assert info["message_count"] == len(written)
    assert {t: v["count"] for t, v in info["topics"].items()} == counts_of(written)
    assert {t: v["type"] for t, v in info["topics"].items()} == TOPICS
    for topic, (rel, dur, depth) in QOS.items():
        (q,) = info["topics"][topic]["qos"]
        assert (q["reliability"], q["durability"], q["depth"]) == (rel, dur, depth), topic
    assert info["start_ns"] == 0 and info["end_ns"] == (STEPS - 1) * PERIOD_NS
    assert info["duration_s"] == pytest.approx((STEPS - 1) * PERIOD_NS * 1e-9)
    assert info["chunk_count"] == len(chunk_table(file)) > 5
    assert info["run"] == run_meta(STEPS)
    assert info["status"]["state"] == "finished" and info["status"]["values"]["steps"] == str(
        STEPS
    )
    assert info["controllers"] == {"joint1": "insmc"}
    assert info["events"] == EVENTS and info["events_source"] == "/run_status"
    assert info["episodes"] == EPISODES
    diag = [(d["kind"], d["module"], d["detail"], round(d["t"], 6)) for d in info["diagnostics"]]
    assert diag == [
        ("torque_limit", "joint1", "motor torque limit", EVENT_STEP * 1e-3),
        ("controller", "joint1", "command saturated", WARN_STEP * 1e-3),
    ]
    assert info["short_topics"] == {} and info["warnings"] == []


def test_info_text(recording, capsys):
    bag, file, written = recording
    code, out, err = run_cli(capsys, "info", file)
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert lines[0] == f"file:       {file}"
    assert f"messages:   {len(written)} in " in out
    n = counts_of(written)
    for topic, typ in TOPICS.items():
        (line,) = [ln for ln in lines if ln.split()[:1] == [topic]]
        rel, dur, depth = QOS[topic]
        assert (
            typ in line
            and f" {n[topic]} msgs" in line
            and f"qos {rel}, {dur}, depth {depth}" in line
        ), line
    assert "run:        configuration a, controller insmc, mode lockstep" in out
    assert "status:     finished (steps 200, mode lockstep, config a)" in out
    assert "controllers: joint1=insmc" in out
    assert "events:     1 (from /run_status)" in out
    assert "  t=0.030 s torque_limit (joint1): motor torque limit (x4, until 0.045 s)" in lines
    assert "  t=0.040 s controller (joint1): command saturated" in lines
    assert "episodes:   2" in out
    assert "  episode 1: configuration b, modules joint1, joint2, from step 120, 80 steps" in lines
    assert "cut short" not in out


def test_info_without_episodes_and_short_topics(tmp_path, capsys):
    file, written = make_recording(
        tmp_path / "noep", steps=20, episodes=False, announce_extra={"/clock": 3}
    )
    code, out, _ = run_cli(capsys, "info", file)
    assert code == 0 and "episodes:" not in out
    assert "short:      /clock: 20 of the 23 messages announced in /run_status" in out.splitlines()
    code, out, _ = run_cli(capsys, "info", "--json", file)
    info = json.loads(out)
    assert info["episodes"] is None and info["short_topics"] == {"/clock": [20, 23]}


# ------------------------------------------------------------------ cut short and recovery


def _cut(file, written_dir, offset):
    written_dir.mkdir(parents=True, exist_ok=True)
    target = written_dir / "run.mcap"
    target.write_bytes(file.read_bytes()[:offset])
    return target


def test_info_of_a_file_cut_inside_a_chunk(recording, tmp_path, capsys):
    _, file, written = recording
    table = chunk_table(file)
    k = len(table) // 2
    start, end, _ = table[k]
    cut = _cut(file, tmp_path / "cut", (start + end) // 2)  # in the middle of chunk k
    kept = [m for _, _, msgs in table[:k] for m in msgs]
    assert 0 < len(kept) < len(written)
    assert any(
        t == "/diagnostics" and lt == EVENT_STEP * PERIOD_NS for t, lt, _, _ in kept
    ), "cut too early"

    code, out, err = run_cli(capsys, "info", "--json", cut)
    assert code == 0
    info = json.loads(out)
    assert info["cut_short"] is True and info["complete"] is False
    assert info["message_count"] == len(kept) and info["chunk_count"] == k
    assert {t: v["count"] for t, v in info["topics"].items()} == counts_of(kept)
    for topic, (rel, dur, depth) in QOS.items():
        (q,) = info["topics"][topic]["qos"]
        assert (q["reliability"], q["durability"], q["depth"]) == (rel, dur, depth), topic
    assert info["end_ns"] == max(lt for _, lt, _, _ in kept)
    assert info["readable_bytes"] == start  # everything before the broken chunk
    assert info["run"] == run_meta(STEPS)  # the metadata record precedes the chunks
    assert info["status"]["state"] == "waiting"  # the final /run_status was lost
    # without the final /run_status, the plant events come from /diagnostics
    assert info["events_source"] == "/diagnostics"
    assert [(e["kind"], e["module"]) for e in info["events"]] == [("torque_limit", "joint1")]
    assert "warning:" in err and "cut short" in err

    code, out, err = run_cli(capsys, "info", cut)
    assert code == 0
    assert cut_short_line(str(cut)) in out.splitlines()
    assert f"messages:   {len(kept)} in {k} chunks (complete chunks only)" in out
    assert "warning:" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "where", ["first_chunk", "middle", "last_chunk", "summary", "magic_only", "3_bytes"]
)
def test_recover_gives_back_every_message_of_the_complete_chunks(
    recording, tmp_path, capsys, where
):
    _, file, written = recording
    table = chunk_table(file)
    size = file.stat().st_size
    offset, k = {
        "first_chunk": (table[0][0] + 10, 0),
        "middle": (table[3][1] + 5, 4),  # just inside chunk 4
        "last_chunk": (table[-1][1] - 1, len(table) - 1),
        "summary": (size - 40, len(table)),  # all chunks, the footer missing
        "magic_only": (8, 0),
        "3_bytes": (3, 0),
    }[where]
    cut = _cut(file, tmp_path / "bag", offset)
    cut_bytes = cut.read_bytes()
    kept = [m for _, _, msgs in table[:k] for m in msgs]

    code, out, err = run_cli(capsys, "recover", cut)
    assert code == 0, err
    backup = cut.with_name("run.cut.mcap")
    assert backup.read_bytes() == cut_bytes  # the original is kept, byte for byte
    assert f"recovered {cut}: {len(kept)} messages saved from {k} complete chunk" in out
    assert f"kept as {backup}" in out
    # the recovered file opens with the plain reader and holds exactly the complete chunks'
    # messages
    assert file_messages(cut) == kept
    with open(cut, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary.statistics.message_count == len(kept)
    assert not list(cut.parent.glob(".*recovering*"))
    meta = (cut.parent / "metadata.yaml").read_text()
    assert "run.mcap" in meta and "run.cut.mcap" not in meta

    code, out, _ = run_cli(
        capsys, "info", "--json", cut.parent
    )  # the bag directory still resolves
    info = json.loads(out)
    assert code == 0 and info["cut_short"] is False and info["message_count"] == len(kept)
    if where != "3_bytes" and where != "magic_only":
        assert info["run"] == run_meta(STEPS)  # metadata records survive recovery
    if where == "summary":
        assert info["episodes"] == EPISODES and info["events"] == EVENTS

    # a second recover: intact, nothing changes
    before = cut.read_bytes()
    code, out, _ = run_cli(capsys, "recover", cut)
    assert code == 0 and "is intact" in out and "nothing changed" in out
    assert cut.read_bytes() == before and not cut.with_name("run.cut.1.mcap").exists()


def test_recover_to_out_leaves_the_original(recording, tmp_path, capsys):
    _, file, written = recording
    table = chunk_table(file)
    cut = _cut(file, tmp_path / "in", table[2][1] + 3)
    cut_bytes = cut.read_bytes()
    out_dir = tmp_path / "fixed"
    code, out, err = run_cli(capsys, "recover", cut, "--out", out_dir)
    assert code == 0, err
    assert cut.read_bytes() == cut_bytes and not list(cut.parent.glob("*.cut*"))
    fixed = out_dir / "fixed_0.mcap"
    assert f"recovered {fixed}" in out and "was left as it was" in out
    assert file_messages(fixed) == [m for _, _, msgs in table[:3] for m in msgs]
    # never overwrite
    code, _, err = run_cli(capsys, "recover", cut, "--out", out_dir)
    assert code == 2 and err.startswith("error: ") and "already exists" in err


def test_recover_in_place_keeps_another_recordings_metadata_yaml(recording, tmp_path, capsys):
    bag, file, _ = recording
    table = chunk_table(file)
    other = (bag / "metadata.yaml").read_bytes()  # names bag_0.mcap, not the file recovered here
    (tmp_path / "metadata.yaml").write_bytes(other)
    cut = tmp_path / "loose.mcap"
    cut.write_bytes(file.read_bytes()[: table[1][1] + 2])
    code, out, err = run_cli(capsys, "recover", cut)
    assert code == 0, err
    assert "describes another recording and was left as it was" in out
    assert (tmp_path / "metadata.yaml").read_bytes() == other
    assert file_messages(cut) == [m for _, _, msgs in table[:2] for m in msgs]


def test_recover_of_an_intact_file_changes_nothing(recording, tmp_path, capsys):
    _, file, written = recording
    copy = tmp_path / "whole.mcap"
    copy.write_bytes(file.read_bytes())
    code, out, _ = run_cli(capsys, "recover", copy)
    assert code == 0 and f"{copy} is intact ({len(written)} messages" in out
    assert copy.read_bytes() == file.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "whole.mcap"
    ]  # no backup, no metadata.yaml


def test_info_recover_recovers_then_describes(recording, tmp_path, capsys):
    _, file, written = recording
    table = chunk_table(file)
    cut = _cut(file, tmp_path / "bag", table[5][0] + 20)
    kept = [m for _, _, msgs in table[:5] for m in msgs]
    code, out, err = run_cli(capsys, "info", "--recover", cut)
    assert code == 0, err
    assert out.startswith(f"recovered {cut}: {len(kept)} messages")
    assert f"messages:   {len(kept)} in 1 chunk\n" in out and "cut short" not in out
    code, out, err = run_cli(
        capsys, "info", "--recover", "--json", cut
    )  # now intact; JSON stays clean
    assert code == 0 and "is intact" in err
    assert json.loads(out)["message_count"] == len(kept)


_KILL_SCRIPT = r"""
import json, sys
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from reconfig_insmc.bag import add_run_meta, Rosbag2McapWriter
w = Rosbag2McapWriter(sys.argv[1], chunk_size=1 << 30)  # chunks end only on flush()
add_run_meta(w, json.dumps({"config": "a", "controller": "smc"}))
ch = w.add_topic("/joint1/state", "sensor_msgs/msg/JointState")
i = 0
while True:
    w.write(ch, serialize_message(JointState(name=["joint1"], position=[float(i)])), i * 1000000)
    i += 1
    if i % 250 == 0:
        w.flush()
        if i == 1000:
            print(i, flush=True)  # 1000 messages in 4 finished chunks, then more in an open one
    if i == 1100:
        sys.stdout.flush()
        import time
        time.sleep(600)  # wait for SIGKILL
"""


def test_sigkilled_writer(tmp_path, capsys):
    bag = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILL_SCRIPT, str(bag)], stdout=subprocess.PIPE, env=env, text=True
    )
    try:
        line = proc.stdout.readline()
        time.sleep(0.5)  # let it write the 100 messages of the open chunk (kept in memory)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert line.strip() == "1000", "writer subprocess did not get going"
    file = bag / "killed_0.mcap"
    assert not (bag / "metadata.yaml").exists()
    code, out, err = run_cli(capsys, "info", "--json", bag)
    info = json.loads(out)
    assert code == 0 and info["cut_short"] is True and "cut short" in err
    assert info["message_count"] == 1000 and info["chunk_count"] == 4
    assert info["run"] == {"config": "a", "controller": "smc"}
    code, out, err = run_cli(capsys, "recover", bag)
    assert code == 0 and "1000 messages saved from 4 complete chunks" in out
    from rclpy.serialization import deserialize_message

    got = [
        (t, lt, pt, list(deserialize_message(d, JointState).position))
        for t, lt, pt, d in file_messages(file)
    ]
    # (CDR padding bytes are not initialised by the serializer: compare the values, not the bytes)
    assert got == [("/joint1/state", i * 1000000, i * 1000000, [float(i)]) for i in range(1000)]
    assert (bag / "killed_0.cut.mcap").exists()


# ------------------------------------------------------------------ bad input


def _bad_inputs(tmp):
    (tmp / "junk.mcap").write_bytes(b"definitely not an mcap file")
    (tmp / "empty_dir").mkdir()
    two = tmp / "two"
    two.mkdir()
    (two / "a.mcap").write_bytes(b"")
    (two / "b.mcap").write_bytes(b"")
    cut = tmp / "cutbag"
    file, _ = make_recording(cut, steps=50)
    file.write_bytes(file.read_bytes()[:3000])
    whole = tmp / "whole"
    make_recording(whole, steps=20)
    (tmp / "exists.mcap").write_bytes(b"x")
    return {
        "info_missing": (["info", tmp / "nope.mcap"], "no such MCAP file"),
        "info_junk": (["info", tmp / "junk.mcap"], "not an MCAP file"),
        "info_empty_dir": (["info", tmp / "empty_dir"], "expected exactly one .mcap file"),
        "info_two_files": (["info", "--json", two], "expected exactly one .mcap file"),
        "recover_missing": (["recover", tmp / "nope"], "no such MCAP file"),
        "recover_junk": (["recover", tmp / "junk.mcap"], "not an MCAP file"),
        "recover_out_exists": (["recover", cut, "--out", tmp / "exists.mcap"], "already exists"),
        "replay_missing": (["replay", tmp / "nope.mcap"], "no such MCAP file"),
        "replay_junk": (["replay", tmp / "junk.mcap"], "unreadable MCAP"),
        "replay_cut": (["replay", cut], "reconfig-insmc recover"),
        "replay_rate_negative": (["replay", whole, "--rate", "-1"], "--rate must be >= 0"),
        "replay_rate_text": (["replay", whole, "--rate", "fast"], "--rate: not a number"),
        "replay_rate_nan": (["replay", whole, "--rate", "nan"], "--rate must be"),
        "replay_domain": (["replay", whole, "--domain-id", "300"], "--domain-id must be"),
        "replay_topic": (["replay", whole, "--topics", "/nope"], "not in the recording: /nope"),
        "replay_wait": (
            ["replay", whole, "--wait-for-subscribers", "-2"],
            "--wait-for-subscribers must be",
        ),
    }


def test_bad_input_exits_2_with_one_line(tmp_path):
    cases = _bad_inputs(tmp_path)
    failures = []
    for name, (argv, needle) in cases.items():
        res = run_proc(*argv, timeout=60)
        lines = res.stderr.splitlines()
        ok = (
            res.returncode == 2
            and len(lines) == 1
            and lines[0].startswith("error: ")
            and needle in lines[0]
            and "Traceback" not in res.stderr
            and res.stdout == ""
        )
        if not ok:
            failures.append(
                f"{name}: exit {res.returncode}, stdout {res.stdout!r}, stderr {res.stderr!r}"
            )
    assert not failures, "\n".join(failures)
    assert (tmp_path / "exists.mcap").read_bytes() == b"x"


def test_unreadable_file(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root reads every file")
    file, _ = make_recording(tmp_path / "bag", steps=5)
    file.chmod(0)
    res = run_proc("info", file)
    assert (
        res.returncode == 2 and res.stderr.startswith("error: ") and "Traceback" not in res.stderr
    )


def test_replay_verify_is_declared_and_lazily_dispatched(tmp_path, capsys, monkeypatch):
    import types

    file, _ = make_recording(tmp_path / "bag", steps=5)
    monkeypatch.setitem(
        sys.modules, "reconfig_insmc.verify", None
    )  # as if verify.py did not exist
    code, out, err = run_cli(capsys, "replay", file, "--verify")
    assert (code, out, err) == (2, "", "error: --verify is not available\n")
    calls = []
    fake = types.ModuleType("reconfig_insmc.verify")
    fake.verify_recording = (
        lambda path, args: calls.append((path, args.verify, args.domain_id)) or 7
    )
    monkeypatch.setitem(sys.modules, "reconfig_insmc.verify", fake)
    code, _, _ = run_cli(capsys, "replay", file, "--verify", "--domain-id", "203")
    assert code == 7 and calls == [(file, True, "203")]


# ------------------------------------------------------------------ replay through ROS


def _digest(messages, topic):
    h = sorted(hashlib.sha1(d).hexdigest() for t, _, _, d in messages if t == topic)
    return hashlib.sha1("".join(h).encode()).hexdigest()


@pytest.mark.ros
def test_replay_selected_topics_as_fast_as_possible(recording, tmp_path):
    bag, file, written = recording
    n = counts_of(written)
    procs = []
    try:
        counter = Proc(
            "counter",
            counter_cmd(
                {
                    "topics": {
                        t: TOPICS[t] for t in ("/joint1/state", "/clock", "/end_effector/actual")
                    },
                    "expected": {"/joint1/state": n["/joint1/state"], "/clock": n["/clock"]},
                    "timeout_s": 90,
                }
            ),
            ros_env(200),
            tmp_path,
        )
        procs.append(counter)
        counter.wait_for_output("READY", 60)
        # the environment says domain 201: --domain-id must win, or nothing reaches the counter
        replay = Proc(
            "replay",
            [
                sys.executable,
                "-m",
                "reconfig_insmc.cli",
                "replay",
                str(bag),
                "--rate",
                "0",
                "--topics",
                "/joint1/state",
                "--domain-id",
                "200",
                "--wait-for-subscribers",
                "1",
                "--wait-timeout",
                "60",
            ],
            ros_env(201),
            tmp_path,
        )
        procs.append(replay)
        assert replay.wait(120) == 0, replay.logs()
        assert counter.wait(120) == 0, counter.logs()
        got = counter.json_line()
    finally:
        for p in procs:
            p.stop()
    assert got["counts"] == {
        "/joint1/state": n["/joint1/state"],
        "/clock": n["/clock"],
        "/end_effector/actual": 0,
    }
    assert got["digests"]["/joint1/state"] == _digest(written, "/joint1/state")  # byte for byte
    assert got["digests"]["/clock"] == _digest(written, "/clock")
    err = replay.stderr()
    assert "Traceback" not in err
    assert f"published {n['/joint1/state'] + n['/clock']} messages" in err


@pytest.mark.ros
def test_replay_loop_until_sigint(tmp_path):
    file, written = make_recording(tmp_path / "small", steps=60)
    n = counts_of(written)["/joint1/state"]
    want = 3 * n + 1  # more than the file holds: only a loop gets there
    procs = []
    try:
        counter = Proc(
            "counter",
            counter_cmd(
                {
                    "topics": {t: TOPICS[t] for t in ("/joint1/state", "/clock")},
                    "expected": {"/joint1/state": want},
                    "timeout_s": 90,
                }
            ),
            ros_env(202),
            tmp_path,
        )
        procs.append(counter)
        counter.wait_for_output("READY", 60)
        replay = Proc(
            "replay",
            [
                sys.executable,
                "-m",
                "reconfig_insmc.cli",
                "replay",
                str(file),
                "--loop",
                "--rate",
                "1",
                "--topics",
                "/joint1/state",
                "--wait-for-subscribers",
                "1",
                "--wait-timeout",
                "60",
            ],
            ros_env(202),
            tmp_path,
        )
        procs.append(replay)
        assert counter.wait(120) == 0, counter.logs() + replay.logs()
        got = counter.json_line()
        assert replay.popen.poll() is None, replay.logs()  # still looping
        replay.popen.send_signal(signal.SIGINT)
        assert replay.wait(30) == 0, replay.logs()
    finally:
        for p in procs:
            p.stop()
    assert got["counts"]["/joint1/state"] >= want > n
    err = replay.stderr()
    assert "Traceback" not in err and "SIGINT: replay stopped early" in err
    published = int(err.split("published ")[1].split()[0])
    assert published > len(written)
    assert "passes)" in err
