"""
``reconfig-insmc replay FILE --verify`` (reconfig_insmc.verify): the regression check.

Fresh recordings are made with ``reconfig-insmc run`` (module-scoped fixtures); copies of them are
edited (an announced gain, one recorded command) by rewriting the MCAP record by record, in file
order. Every command runs as its own process (stopped by PID); ``run`` and ``replay --verify``
take their ROS domain from runner.DomainLease (1..100); the top-level processes get an
environment with LOCALHOST discovery and a ROS_DOMAIN_ID of 225-232 (which they do not use).
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from _ros_procs import Proc, ros_env  # noqa: E402
from reconfig_insmc.analysis.recordings import episodes  # noqa: E402
from reconfig_insmc.bag import message_counts, read_messages  # noqa: E402

pytestmark = pytest.mark.ros
ENV_DOMAIN = 231  # the top-level processes' own ROS_DOMAIN_ID (the runner leases another)
EPISODE_LINE = re.compile(
    r"^episode (\d+) \((\w+), steps (\d+)\.\.(\d+)\): (\d+) steps x (\d+) modules "
    r"\(([\w, ]+)\), (\d+) commands equal; nodes: (.*)$",
    re.M,
)
OK_LINE = re.compile(
    r"^verify: OK: (\d+) steps, (\d+) modules \(([\w, ]+)\), (\d+) commands equal", re.M
)
DIVERGENCE = re.compile(
    r"divergence at step k=(\d+) \(t=([\d.]+) s, episode (\d+)\), module (\w+): "
    r"recorded u=(\S+) N m, replayed u=(\S+) N m"
)


def cli(tmp: Path, name: str, *args: str, timeout: float = 300) -> Proc:
    """Run ``python -m reconfig_insmc.cli ARGS`` to its end; the finished Proc (stdout, stderr)."""
    proc = Proc(
        name, [sys.executable, "-m", "reconfig_insmc.cli", *args], ros_env(ENV_DOMAIN), tmp
    )
    try:
        proc.wait(timeout)
    finally:
        proc.stop()
    return proc


def record(tmp_path_factory, name: str, *args: str) -> Path:
    out = tmp_path_factory.mktemp(f"verify_{name}")
    p = cli(
        out,
        "run",
        "run",
        "--controller",
        "insmc",
        "--duration",
        "0.5",
        *args,
        "--out",
        str(out / "rec"),
    )
    assert p.popen.returncode == 0, p.logs()
    return out / "rec" / "run.mcap"


def verify(tmp: Path, bag: Path, *extra: str, name: str = "verify") -> Proc:
    return cli(tmp, name, "replay", str(bag), "--verify", *extra)


@pytest.fixture(scope="module")
def rec_a(tmp_path_factory):
    return record(tmp_path_factory, "a", "--config", "a")


@pytest.fixture(scope="module")
def rec_b(tmp_path_factory):
    # B with SMC: the other controller's code path (the arguments after the fixed ones win)
    return record(tmp_path_factory, "b", "--config", "b", "--controller", "smc")


@pytest.fixture(scope="module")
def rec_c3(tmp_path_factory):
    return record(
        tmp_path_factory, "c3", "--config", "a", "--duration", "0.6", "--schedule", "0.2:c3,0.4:a"
    )


@pytest.fixture(scope="module")
def rec_ab(tmp_path_factory):
    return record(tmp_path_factory, "ab", "--config", "a", "--schedule", "0.3:b")


# --------------------------------------------------------------------------- helpers
def rewrite_mcap(src: Path, dst: Path, edit, meta_edit=None) -> None:
    """
    Copy every schema, channel, metadata record and message of ``src`` to ``dst`` in file order.

    ``edit(topic, data)`` returns the message's new bytes (or None to drop it);
    ``meta_edit(name, metadata)`` the new metadata of a record.
    """
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        summary = reader.get_summary()
        w = Writer(fout)
        w.start(profile="ros2", library="test_verify")
        schema_ids = {
            sid: w.register_schema(s.name, s.encoding, s.data)
            for sid, s in summary.schemas.items()
        }
        channel_ids = {
            cid: w.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
            for cid, c in summary.channels.items()
        }
        for record_ in reader.iter_metadata():
            meta = dict(record_.metadata)
            w.add_metadata(record_.name, meta_edit(record_.name, meta) if meta_edit else meta)
        for _, channel, m in reader.iter_messages(log_time_order=False):
            data = edit(channel.topic, bytes(m.data))
            if data is not None:
                w.add_message(
                    channel_ids[m.channel_id], m.log_time, data, m.publish_time, m.sequence
                )
        w.finish()


def _as_version_1(name: str, meta: dict) -> dict:
    """Make a run description say nothing of its interface version, as version 1 did."""
    from reconfig_insmc.core.interfaces import INTERFACE_VERSION_KEY, RUN_META_RECORD

    if name != RUN_META_RECORD:
        return meta
    run = json.loads(meta["json"])
    run.pop(INTERFACE_VERSION_KEY)
    return {**meta, "json": json.dumps(run)}


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def recorded_commands(bag: Path, module: str) -> dict:
    return {
        stamp_ns(msg) // 1_000_000: list(msg.effort)
        for _, _, _, msg in read_messages(bag, topics=[f"/{module}/command"])
    }


def announced_params(bag: Path, module: str) -> dict:
    (last,) = [
        msg for _, _, _, msg in read_messages(bag, topics=["/modules"]) if msg.name == module
    ][-1:]
    return {kv.key[6:]: json.loads(kv.value) for kv in last.values if kv.key.startswith("param:")}


def offline_commands(bag: Path, module: str, params: dict) -> dict:
    """
    Compute what module_controller computes from the recorded inputs with ``params``.

    One episode, in this process: the oracle of the divergence step.
    """
    from reconfig_insmc.core.controllers import JointReference, ModuleMeasurement
    from reconfig_insmc.core.module_params import controller_from_parameters

    st, rf = {}, {}
    for topic, _, _, msg in read_messages(
        bag, topics=[f"/{module}/state", f"/{module}/reference"]
    ):
        if topic.endswith("state"):
            st[stamp_ns(msg)] = msg
            continue
        for pt in msg.points:  # a chunk: sample time = header.stamp + time_from_start
            d = pt.time_from_start
            rf[stamp_ns(msg) + d.sec * 1_000_000_000 + d.nanosec] = pt
    ctrl = controller_from_parameters(params)
    out = {}
    for k_ns in sorted(st):
        s, p = st[k_ns], rf[k_ns]
        meas = ModuleMeasurement(s.position[0], s.velocity[0], s.position[1], s.velocity[1])
        r = JointReference(p.positions[0], p.velocities[0], p.accelerations[0])
        out[k_ns // 1_000_000] = ctrl.step(meas, r, k_ns * 1e-9)
    return out


def expected_total(bag: Path) -> tuple[int, int]:
    """Return (steps, commands) of the recording: /run_status's episodes, the message counts."""
    eps = episodes(bag)
    counts = message_counts(bag)
    modules = {m for e in eps for m in e["modules"]}
    return sum(e["steps"] for e in eps), sum(counts[f"/{m}/command"] for m in modules)


def assert_verified(p: Proc, bag: Path) -> list:
    """Exit 0, every step and every recorded command compared; the episode lines."""
    assert p.popen.returncode == 0, p.logs()
    assert "Traceback" not in p.stderr()
    steps, commands = expected_total(bag)
    ok = OK_LINE.search(p.stdout())
    assert ok, p.logs()
    assert int(ok.group(1)) == steps and int(ok.group(4)) == commands, p.logs()
    eps = EPISODE_LINE.findall(p.stdout())
    recorded = episodes(bag)
    assert len(eps) == len(recorded)
    for line, ep in zip(eps, recorded):
        assert (
            int(line[0]) == ep["episode"]
            and int(line[2]) == ep["start_step"]
            and int(line[4]) == ep["steps"]
        )
        assert line[6].split(", ") == ep["modules"]
        assert int(line[7]) == ep["steps"] * len(ep["modules"])  # steps x modules, each compared
    return eps


# --------------------------------------------------------------------------- (1) A and B pass
def test_verify_passes_on_a_fresh_recording_of_a(tmp_path, rec_a):
    p = verify(tmp_path, rec_a)
    eps = assert_verified(p, rec_a)
    assert eps[0][4:8] == ("500", "2", "joint1, joint2", "1000")
    assert "1000 commands equal bitwise" in p.stdout()


def test_verify_passes_on_a_fresh_recording_of_b_with_smc(tmp_path, rec_b):
    assert announced_params(rec_b, "joint1")["controller"] == "smc"
    assert_verified(verify(tmp_path, rec_b), rec_b)


# --------------------------------------------------------------------------- (2) changed gains
def test_changed_announced_gain_is_a_divergence_at_the_first_differing_step(tmp_path, rec_a):
    params = announced_params(rec_a, "joint1")
    k1 = params["insmc.k1"]
    new_k1 = k1 * 1.25

    def edit(topic, data):
        if topic != "/modules":
            return data
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.serialization import deserialize_message, serialize_message

        msg = deserialize_message(data, DiagnosticStatus)
        if msg.name == "joint1":
            for kv in msg.values:
                if kv.key == "param:insmc.k1":
                    kv.value = json.dumps(new_k1)
        return serialize_message(msg)

    bag = tmp_path / "k1" / "run.mcap"
    rewrite_mcap(rec_a, bag, edit)
    assert announced_params(bag, "joint1")["insmc.k1"] == new_k1

    recorded = recorded_commands(rec_a, "joint1")
    # the oracle: the controller in this process reproduces the recording with the recorded
    # gains...
    same = offline_commands(rec_a, "joint1", params)
    assert all(same[k] == recorded[k][0] for k in recorded)
    # ...and with the changed gain first differs at step k_first
    changed = offline_commands(rec_a, "joint1", dict(params, **{"insmc.k1": new_k1}))
    k_first = min(k for k in recorded if changed[k] != recorded[k][0])

    p = verify(tmp_path, bag)
    assert p.popen.returncode == 1, p.logs()
    assert "Traceback" not in p.stderr()
    m = DIVERGENCE.search(p.stderr())
    assert m, p.logs()
    k, _t, _ep, module, rec_u, rep_u = m.groups()
    assert module == "joint1" and int(k) == k_first, p.logs()
    assert float(rec_u) == recorded[k_first][0] and float(rep_u) == changed[k_first] != float(
        rec_u
    )
    assert len([ln for ln in p.stderr().splitlines() if ln.strip()]) == 1, p.stderr()
    assert "FAILED" in p.stdout()


# --------------------------------------------------------------------------- (3) altered command
@pytest.fixture(scope="module")
def altered_37(rec_a, tmp_path_factory):
    """Make a copy of A whose joint2 command of step 37 is one ulp larger."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    original = recorded_commands(rec_a, "joint2")[37][0]

    def edit(topic, data):
        if topic != "/joint2/command":
            return data
        msg = deserialize_message(data, JointState)
        if stamp_ns(msg) == 37 * 1_000_000:
            msg.effort = [math.nextafter(msg.effort[0], math.inf)]
            return serialize_message(msg)
        return data

    bag = tmp_path_factory.mktemp("verify_altered") / "run.mcap"
    rewrite_mcap(rec_a, bag, edit)
    assert recorded_commands(bag, "joint2")[37][0] == math.nextafter(original, math.inf)
    return bag, original


def test_altered_command_at_step_37_of_joint2(tmp_path, altered_37):
    bag, original = altered_37
    p = verify(tmp_path, bag)
    assert p.popen.returncode == 1, p.logs()
    m = DIVERGENCE.search(p.stderr())
    assert m, p.logs()
    k, t, _ep, module, rec_u, rep_u = m.groups()
    assert (int(k), module) == (37, "joint2") and float(t) == pytest.approx(0.037)
    assert float(rec_u) == math.nextafter(original, math.inf) and float(rep_u) == original
    assert "Traceback" not in p.stderr()
    assert re.search(
        r"verify: FAILED: 37 of 500 steps equal before the divergence \(75 commands", p.stdout()
    ), p.stdout()  # steps 0..36 of both modules and joint1 of step 37


def test_tolerance_and_verify_steps(tmp_path, altered_37):
    bag, _ = altered_37
    p = verify(tmp_path, bag, "--tolerance", "1e-9", name="tolerance")
    assert p.popen.returncode == 0, p.logs()
    assert OK_LINE.search(p.stdout()).group(4) == "1000" and "within 1e-09 N m" in p.stdout()
    p = verify(tmp_path, bag, "--verify-steps", "37", name="steps")
    assert p.popen.returncode == 0, p.logs()
    ok = OK_LINE.search(p.stdout())
    assert (ok.group(1), ok.group(4)) == ("37", "74"), p.stdout()


def test_replayed_answer_to_a_step_recorded_without_command(tmp_path, rec_a):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    def edit(topic, data):
        if (
            topic == "/joint1/command"
            and stamp_ns(deserialize_message(data, JointState)) == 50 * 1_000_000
        ):
            return None
        return data

    bag = tmp_path / "dropped" / "run.mcap"
    rewrite_mcap(rec_a, bag, edit)
    p = verify(tmp_path, bag)
    assert p.popen.returncode == 1, p.logs()
    assert re.search(
        r"divergence at step k=50 .* module joint1: recorded no command, replayed u=", p.stderr()
    ), p.logs()


# --------------------------------------------------------------------------- (4) re-assembled runs
def test_two_three_two_reassembly_verifies_every_episode(tmp_path, rec_c3):
    eps = assert_verified(verify(tmp_path, rec_c3), rec_c3)
    assert [e[1] for e in eps] == ["A", "C3", "A"]
    assert [e[6] for e in eps] == ["joint1, joint2", "joint1, joint2, joint3", "joint1, joint2"]
    # joint1 and joint2 ran on through the recording: their replay nodes do too (reset by
    # time_from_start)
    assert (
        eps[1][8] == "joint1 kept, joint2 kept, joint3 new"
        and eps[2][8] == "joint1 kept, joint2 kept"
    )


def test_remount_a_to_b_uses_each_episodes_parameters(tmp_path, rec_ab):
    from reconfig_insmc.core.config import load_arm_config
    from reconfig_insmc.verify import load_recording

    rec = load_recording(rec_ab)
    assert [e.config for e in rec.episodes] == ["A", "B"]
    for m in ("joint1", "joint2"):
        a, b = rec.episodes[0].announcement[m], rec.episodes[1].announcement[m]
        assert a.instance != b.instance  # the runner restarted the node
        for ep, cfg in ((a, "a"), (b, "b")):
            spec = next(s for s in load_arm_config(cfg).modules if s.name == m)
            assert ep.params["mount.rpy_rad"] == pytest.approx(list(spec.mount_rpy))
    eps = assert_verified(verify(tmp_path, rec_ab), rec_ab)
    assert eps[1][8] == "joint1 new, joint2 new"


def test_announcement_choice_by_file_position():
    from reconfig_insmc.verify import Announcement, Episode, VerifyInputError, _announcement_for

    p = {"insmc.k1": 1.0}
    old, new = "1-0", "2-0"
    anns = [
        Announcement(0, "j", "module announcement", old, p),
        Announcement(5, "j", "module announcement", old, p),
        Announcement(50, "j", "leaving", old, p),
        Announcement(51, "j", "module announcement", new, p),
    ]
    ep = Episode(0, "A", ["j"], 0, 10)
    assert _announcement_for(Path("x"), anns, "j", ep, 10).pos == 5
    assert _announcement_for(Path("x"), anns, "j", ep, 60).instance == new
    # the new node's announcement recorded only after the episode's first step: the old one
    # has left
    late = anns[:3] + [Announcement(70, "j", "module announcement", new, p)]
    assert _announcement_for(Path("x"), late, "j", ep, 60).pos == 70
    with pytest.raises(VerifyInputError):
        _announcement_for(Path("x"), anns[:3], "j", ep, 60)
    with pytest.raises(VerifyInputError, match="no parameters"):
        _announcement_for(
            Path("x"), [Announcement(0, "j", "module announcement", old, {})], "j", ep, 10
        )


# --------------------------------------------------------------------------- (5) bad input
def _one_error_line(p: Proc) -> str:
    assert p.popen.returncode == 2, p.logs()
    err = [ln for ln in p.stderr().splitlines() if ln.strip()]
    assert (
        len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in p.stderr()
    ), p.logs()
    return err[0]


def test_bad_input_exits_2_with_one_line(tmp_path, rec_a):
    assert "no such recording" in _one_error_line(
        verify(tmp_path, tmp_path / "missing.mcap", name="missing")
    )
    junk = tmp_path / "junk.mcap"
    junk.write_text("not an mcap file\n" * 10)
    assert "unreadable MCAP" in _one_error_line(verify(tmp_path, junk, name="junk"))
    # an MCAP file that is not a run recording
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 0, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00\x00", 0)
        w.finish()
    assert "not a reconfig_insmc recording" in _one_error_line(
        verify(tmp_path, other, name="other")
    )
    # a run recording without its /modules announcements
    silent = tmp_path / "silent" / "run.mcap"
    rewrite_mcap(rec_a, silent, lambda topic, data: None if topic == "/modules" else data)
    assert "no module announcements" in _one_error_line(verify(tmp_path, silent, name="silent"))
    assert "--tolerance" in _one_error_line(
        verify(tmp_path, rec_a, "--tolerance", "-1", name="tolerance")
    )
    # a recording of an older interface version: refused in one line, still read by info
    old = tmp_path / "old" / "run.mcap"
    rewrite_mcap(rec_a, old, lambda topic, data: data, meta_edit=_as_version_1)
    line = _one_error_line(verify(tmp_path, old, name="old"))
    assert "interface version 1" in line and "version 2 recordings only" in line, line
    info = cli(tmp_path, "info_old", "info", str(old))
    assert info.popen.returncode == 0 and "Traceback" not in info.stderr(), info.logs()
    assert "--verify-steps" in _one_error_line(
        verify(tmp_path, rec_a, "--verify-steps", "x", name="steps")
    )


def test_only_a_chunk_that_starts_a_reference_episode_is_waited_for():
    """
    ``send_chunks`` waits only for a chunk whose ``header.stamp`` is new on its topic.

    Every chunk due goes out first; the waits for acknowledgements come after all of them, and
    only for a chunk that starts a reference episode. Such a chunk drops the old episode's
    samples in a node kept across a re-assembly, and must be in before the episode's first
    state; within an episode the module waits for its sample itself (test_module_node.py), and
    a wait lasts until the writer's next heartbeat (3 s).
    """
    import struct
    import types

    from reconfig_insmc.verify import _Replay

    log = []

    class _Pub:
        def __init__(self, name):
            self.name = name

        def publish(self, data):
            log.append(("publish", self.name, data))

        def wait_for_all_acked(self, timeout):
            log.append(("wait", self.name, None))
            return True

    def chunk(start_ns, tag):
        return b"\x00\x01\x00\x00" + struct.pack("<iI", *divmod(start_ns, 10**9)) + tag

    c0, c1, c2 = chunk(0, b"0"), chunk(0, b"1"), chunk(150 * 10**6, b"2")
    d0 = chunk(0, b"d0")
    sent = set()
    p1, p2 = _Pub("joint1"), _Pub("joint2")
    chunks = [(p1, [(0, c0), (100, c1), (150, c2)], sent), (p2, [(0, d0)], sent)]
    replay = types.SimpleNamespace(reference_starts={}, timeout_s=5.0)
    send = _Replay.send_chunks.__get__(replay)
    send(chunks, 0)
    assert log == [
        ("publish", "joint1", c0), ("publish", "joint2", d0),
        ("wait", "joint1", None), ("wait", "joint2", None),
    ]
    log.clear()
    send(chunks, 120)  # within the episode: no wait
    assert log == [("publish", "joint1", c1)]
    log.clear()
    send(chunks, 150)  # a new reference episode of joint1: waited for
    assert log == [("publish", "joint1", c2), ("wait", "joint1", None)]
    log.clear()
    send(chunks, 151)
    assert log == []
