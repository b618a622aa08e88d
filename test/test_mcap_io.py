"""
Tests of reconfig_insmc.bag: rosbag2-compatible MCAP recording, reading and recovery.

Needs AMENT_PREFIX_PATH pointing at the venv (the .msg files live in <venv>/share/<pkg>/msg).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import Point, WrenchStamped  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import breakup_chunk  # noqa: E402
from mcap.records import Chunk, Message  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import ColorRGBA  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from reconfig_insmc import bag  # noqa: E402
from reconfig_insmc.bag import (  # noqa: E402
    McapIOError,
    Rosbag2McapWriter,
    message_counts,
    read_messages,
    recover_mcap,
)

REPO = Path(__file__).resolve().parents[1]
BASE_NS = 1_700_000_000_000_000_000
N = 23  # messages per topic


def _stamp(t_ns: int) -> Time:
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def make_joint_state(i: int, t_ns: int) -> JointState:
    msg = JointState()
    msg.header.stamp = _stamp(t_ns)
    msg.header.frame_id = "base_link"
    msg.name = ["joint_1", "joint_2"]
    msg.position = [0.1 * i, -0.25 * i]
    msg.velocity = [1.5 + i, 2.5 - i]
    msg.effort = [3.0 * i, -0.5]
    return msg


def make_clock(i: int, t_ns: int) -> Clock:
    return Clock(clock=_stamp(t_ns))


def make_wrench(i: int, t_ns: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = _stamp(t_ns)
    msg.header.frame_id = "tool0"
    msg.wrench.force.x = float(i)
    msg.wrench.force.y = 0.5 * i
    msg.wrench.torque.z = -float(i)
    return msg


def make_markers(i: int, t_ns: int) -> MarkerArray:
    markers = []
    for k in range(2):
        marker = Marker()
        marker.header.stamp = _stamp(t_ns)
        marker.header.frame_id = "world"
        marker.ns = f"links_{k}"
        marker.id = 10 * i + k
        marker.type = Marker.LINE_STRIP
        marker.pose.position.x = 0.01 * i
        marker.pose.orientation.w = 1.0
        marker.scale.x = 0.02
        marker.color = ColorRGBA(r=1.0, g=0.5, b=0.0, a=1.0)
        marker.points = [Point(x=float(j), y=float(i), z=0.0) for j in range(3)]
        marker.text = f"marker {i}/{k}"
        markers.append(marker)
    return MarkerArray(markers=markers)


def make_diagnostics(i: int, t_ns: int) -> DiagnosticArray:
    status = DiagnosticStatus(
        level=DiagnosticStatus.WARN if i % 2 else DiagnosticStatus.OK,
        name="joint_module_1",
        message=f"step {i}",
        hardware_id="hd-1",
        values=[KeyValue(key="temperature", value=f"{40 + i}")],
    )
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = _stamp(t_ns)
    return msg


RELIABLE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
BEST_EFFORT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

# topic, type, factory, qos passed, (reliability, durability) expected per profile
TOPICS = [
    (
        "/joint_states",
        "sensor_msgs/msg/JointState",
        make_joint_state,
        [RELIABLE],
        [("reliable", "volatile")],
    ),
    (
        "/clock",
        "rosgraph_msgs/msg/Clock",
        make_clock,
        [BEST_EFFORT],
        [("best_effort", "volatile")],
    ),
    (
        "/wrench",
        "geometry_msgs/msg/WrenchStamped",
        make_wrench,
        [qos_profile_sensor_data, RELIABLE],
        [("best_effort", "volatile"), ("reliable", "volatile")],
    ),
    (
        "/markers",
        "visualization_msgs/msg/MarkerArray",
        make_markers,
        [LATCHED],
        [("reliable", "transient_local")],
    ),
    ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", make_diagnostics, None, []),
]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Record N messages on each topic in a bag directory; return (bagdir, file, expected)."""
    bagdir = tmp_path_factory.mktemp("rec") / "bag"
    expected = {topic: [] for topic, *_ in TOPICS}  # topic -> [(log_time, publish_time, msg)]
    with Rosbag2McapWriter(bagdir, chunk_size=4096, custom_data={"run": "test 1"}) as writer:
        ids = {topic: writer.add_topic(topic, typ, qos) for topic, typ, _, qos, _ in TOPICS}
        for i in range(N):
            for k, (topic, _, factory, _, _) in enumerate(TOPICS):
                # log times interleave, and /clock runs slightly behind the others (non-monotonic)
                log_ns = BASE_NS + i * 10_000_000 + (-3_000_000 if topic == "/clock" else k)
                pub_ns = log_ns - 1000
                msg = factory(i, log_ns)
                writer.write(ids[topic], serialize_message(msg), log_ns, pub_ns)
                expected[topic].append((log_ns, pub_ns, msg))
        assert writer.message_count == N * len(TOPICS)
    return bagdir, writer.path, expected


def test_file_layout_and_rosbag2_metadata(recorded):
    bagdir, file, expected = recorded
    assert file == bagdir / "bag_0.mcap"
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        assert header.profile == "ros2"
        assert "reconfig_insmc" in header.library
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {typ for _, typ, *_ in TOPICS}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(expected)
        from rosbags.typesys import Stores, get_typestore

        typestore = get_typestore(Stores.ROS2_JAZZY)
        for topic, typ, _, _, qos_expected in TOPICS:
            channel = channels[topic]
            assert channel.message_encoding == "cdr"
            assert summary.schemas[channel.schema_id].name == typ
            profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert isinstance(profiles, list)
            assert [(p["reliability"], p["durability"]) for p in profiles] == qos_expected
            for p in profiles:
                assert set(p) == {
                    "history",
                    "depth",
                    "reliability",
                    "durability",
                    "deadline",
                    "lifespan",
                    "liveliness",
                    "liveliness_lease_duration",
                    "avoid_ros_namespace_conventions",
                }
                assert p["history"] == "keep_last"
                assert set(p["deadline"]) == {"sec", "nsec"}
            # type hash of the installed type support == the hash rosbags computes itself
            assert channel.metadata["topic_type_hash"] == typestore.hash_rihs01(typ)
        stats = summary.statistics
        assert stats.message_count == N * len(TOPICS)
        for channel_id, channel in summary.channels.items():
            assert stats.channel_message_counts[channel_id] == N
        all_times = [t for msgs in expected.values() for t, _, _ in msgs]
        assert stats.message_start_time == min(all_times)
        assert stats.message_end_time == max(all_times)
        assert stats.chunk_count > 3  # small chunks: the file really is chunked

        got = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, message.sequence)
            )
        for topic, msgs in expected.items():
            assert [(t, p) for t, p, _ in got[topic]] == [(t, p) for t, p, _ in msgs]
            assert [s for _, _, s in got[topic]] == list(range(1, N + 1))

        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 2  # on open and on close, like rosbag2
        final = yaml.safe_load(records[-1].metadata["serialized_metadata"])

    doc = yaml.safe_load((bagdir / "metadata.yaml").read_text())
    assert list(doc) == ["rosbag2_bagfile_information"]
    meta = doc["rosbag2_bagfile_information"]
    assert meta == final
    # the keys in the order rosbag2 Jazzy writes them (rosbag2_storage metadata_io)
    assert list(meta) == [
        "version",
        "storage_identifier",
        "duration",
        "starting_time",
        "message_count",
        "topics_with_message_count",
        "compression_format",
        "compression_mode",
        "relative_file_paths",
        "files",
        "custom_data",
        "ros_distro",
    ]
    for entry in meta["topics_with_message_count"]:
        assert list(entry) == ["topic_metadata", "message_count"]
        assert list(entry["topic_metadata"]) == [
            "name",
            "type",
            "serialization_format",
            "offered_qos_profiles",
            "type_description_hash",
        ]
        # version 9: a list of maps here, the same list as YAML text in the channel metadata
        assert entry["topic_metadata"]["offered_qos_profiles"] == yaml.safe_load(
            channels[entry["topic_metadata"]["name"]].metadata["offered_qos_profiles"]
        )
    assert [list(f) for f in meta["files"]] == [
        ["path", "starting_time", "duration", "message_count"]
    ]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["bag_0.mcap"]
    assert meta["message_count"] == N * len(TOPICS)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == min(all_times)
    assert meta["duration"]["nanoseconds"] == max(all_times) - min(all_times)
    assert meta["compression_format"] == "" and meta["compression_mode"] == ""
    assert meta["custom_data"] == {"run": "test 1"}
    assert meta["files"] == [
        {
            "path": "bag_0.mcap",
            "starting_time": {"nanoseconds_since_epoch": min(all_times)},
            "duration": {"nanoseconds": max(all_times) - min(all_times)},
            "message_count": N * len(TOPICS),
        }
    ]
    by_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    for topic, typ, _, _, qos_expected in TOPICS:
        entry = by_topic[topic]
        assert entry["message_count"] == N
        tm = entry["topic_metadata"]
        assert tm["type"] == typ and tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"].startswith("RIHS01_")
        got_qos = [(p["reliability"], p["durability"]) for p in tm["offered_qos_profiles"]]
        assert got_qos == qos_expected


def _assert_same_values(decoded, original, path="msg"):
    """Compare a decoded object (mcap_ros2 / rosbags) field by field with a ROS message."""
    if hasattr(original, "get_fields_and_field_types"):
        for field in original.get_fields_and_field_types():
            _assert_same_values(
                getattr(decoded, field), getattr(original, field), f"{path}.{field}"
            )
    elif isinstance(original, (list, tuple)) or type(original).__name__ == "array":
        assert len(decoded) == len(original), path
        for k, (d, o) in enumerate(zip(decoded, original)):
            _assert_same_values(d, o, f"{path}[{k}]")
    elif isinstance(original, bytes):  # `byte` fields (DiagnosticStatus.level)
        assert bytes(decoded) == original or decoded == original[0], path
    elif isinstance(original, float):
        assert float(decoded) == original, path
    else:
        assert decoded == original, path


def test_decode_with_mcap_ros2(recorded):
    from mcap_ros2.decoder import DecoderFactory

    bagdir, file, expected = recorded
    got = {}
    with open(file, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append((message.log_time, decoded))
    for topic, msgs in expected.items():
        assert len(got[topic]) == N
        for (t, decoded), (t_exp, _, original) in zip(got[topic], msgs):
            assert t == t_exp
            _assert_same_values(decoded, original, topic)


def test_read_with_rosbags(recorded):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bagdir, file, expected = recorded
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bagdir) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(expected)
        for topic, typ, _, _, qos_expected in TOPICS:
            assert conns[topic].msgtype == typ
            assert conns[topic].msgcount == N
            got_qos = [
                (q.reliability.name.lower(), q.durability.name.lower())
                for q in conns[topic].ext.offered_qos_profiles
            ]
            assert got_qos == qos_expected
        assert reader.message_count == N * len(TOPICS)
        got = {}
        for conn, timestamp, raw in reader.messages():
            got.setdefault(conn.topic, []).append(
                (timestamp, typestore.deserialize_cdr(raw, conn.msgtype))
            )
    for topic, msgs in expected.items():
        assert sorted(t for t, _ in got[topic]) == [t for t, _, _ in msgs]
        by_time = dict(got[topic])
        for t, _, original in msgs:
            _assert_same_values(by_time[t], original, topic)


def test_own_readers(recorded):
    bagdir, file, expected = recorded
    for source in (bagdir, file):
        assert message_counts(source) == {topic: N for topic in expected}
    got = {}
    times = []
    for topic, typ, t, msg in read_messages(bagdir):
        got.setdefault(topic, []).append((t, typ, msg))
        times.append(t)
    assert times == sorted(times)  # log-time order
    types = {topic: typ for topic, typ, *_ in TOPICS}
    for topic, msgs in expected.items():
        assert [(t, m) for t, _, m in got[topic]] == [(t, m) for t, _, m in msgs]
        assert {typ for _, typ, _ in got[topic]} == {types[topic]}
    only = list(read_messages(file, topics=["/clock"]))
    assert [m for *_, m in only] == [m for _, _, m in expected["/clock"]]


def test_read_messages_in_file_order(tmp_path):
    """``log_time_order=False`` gives the messages in the order they were written."""
    with Rosbag2McapWriter(tmp_path / "order") as w:
        ch = w.add_topic("/j", "sensor_msgs/msg/JointState")
        written = [5, 1, 4, 2, 3]  # log times out of order, each message names its own
        for t in written:
            w.write(ch, serialize_message(JointState(name=[f"m{t}"])), t)
    in_file = [(t, list(m.name)) for _, _, t, m in read_messages(w.path, log_time_order=False)]
    assert in_file == [(t, [f"m{t}"]) for t in written]
    by_time = [t for _, _, t, _ in read_messages(w.path)]
    assert by_time == sorted(written)


def test_the_one_decoder_reads_what_rclpy_serializes():
    """decode_message and header_stamp_ns against the message rclpy serialized, both orders."""
    m = JointState(name=["a", "b"], position=[1.5, -2.0], effort=[0.25])
    m.header.stamp = Time(sec=1_700_000_123, nanosec=456_789)
    m.header.frame_id = "f"
    data = serialize_message(m)
    assert bag.decode_message(data, "sensor_msgs/msg/JointState") == m
    assert bag.header_stamp_ns(data) == 1_700_000_123 * 1_000_000_000 + 456_789
    # big-endian CDR (encapsulation 00 00): the stamp is read in that byte order
    big = b"\x00\x00\x00\x00" + (-3).to_bytes(4, "big", signed=True) + (7).to_bytes(4, "big")
    assert bag.header_stamp_ns(big) == -3 * 1_000_000_000 + 7
    with pytest.raises(McapIOError, match="no/msg/Such"):
        bag.decode_message(data, "no/msg/Such")


def test_the_one_decoder_names_the_file_and_topic_of_what_it_cannot_decode(tmp_path):
    """A channel that is not CDR, and bytes that are not the schema's type, are McapIOErrors."""
    from mcap.writer import Writer

    file = tmp_path / "odd.mcap"
    with open(file, "wb") as stream:
        w = Writer(stream)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", b"")
        json_ch = w.register_channel("/json", "json", sid)
        cut_ch = w.register_channel("/cut", "cdr", sid)
        w.add_message(cut_ch, 1, serialize_message(JointState(name=["a"]))[:7], 1)
        w.add_message(json_ch, 2, b"{}", 2)
        w.finish()
    with pytest.raises(McapIOError, match=f"{re.escape(str(file))}: topic '/cut': cannot "
                       "deserialize sensor_msgs/msg/JointState at log time 1 ns"):
        list(read_messages(file, topics=["/cut"]))
    with pytest.raises(McapIOError, match=f"{re.escape(str(file))}: topic '/json': cannot "
                       "deserialize message encoding 'json'"):
        list(read_messages(file, topics=["/json"]))


# ------------------------------------------------------------------------------ schema text


def _nested_types(msg_class):
    """Non-builtin field types of a message class, by introspection ('pkg/Type')."""
    found = set()
    for field_type in msg_class.get_fields_and_field_types().values():
        base = field_type
        match = re.match(r"^sequence<([^,>]+)(?:,\s*\d+)?>$", base)
        if match:
            base = match.group(1)
        base = re.sub(r"\[\d*\]$", "", base)
        if "/" in base:
            found.add(base)
    return found


def _independent_definition(msg_type):
    """Build the rosbag2 schema text from the Python classes and the .msg files directly."""
    import importlib

    share = Path(os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)[0], "share")

    def cls_of(name):
        pkg, typ = name.split("/")[0], name.split("/")[-1]
        return getattr(importlib.import_module(f"{pkg}.msg"), typ)

    def text_of(name):
        pkg, typ = name.split("/")[0], name.split("/")[-1]
        return (share / pkg / "msg" / f"{typ}.msg").read_text()

    seen = set()

    def build(name):
        out = text_of(name)
        for dep in sorted(_nested_types(cls_of(name))):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + "=" * 80 + "\nMSG: " + dep + "\n" + build(dep)
        return out

    return build(msg_type)


@pytest.mark.parametrize("msg_type", [typ for _, typ, *_ in TOPICS])
def test_schema_text(recorded, msg_type):
    bagdir, file, _ = recorded
    with open(file, "rb") as stream:
        summary = make_reader(stream).get_summary()
    schema = next(s for s in summary.schemas.values() if s.name == msg_type)
    text = schema.data.decode()
    assert text == _independent_definition(msg_type)
    assert text == bag.message_definition(msg_type)[1]
    lines = text.split("\n")
    pkg, _, typ = msg_type.split("/")
    own = (
        Path(os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)[0])
        / "share"
        / pkg
        / "msg"
        / f"{typ}.msg"
    ).read_text()
    assert text.startswith(own)
    msg_lines = [line for line in lines if line.startswith("MSG: ")]
    assert len(msg_lines) == len(set(msg_lines))  # each nested type exactly once
    for k, line in enumerate(lines):
        if line.startswith("MSG: "):
            assert lines[k - 1] == "=" * 80
        if set(line) == {"="}:
            assert len(line) == 80 and lines[k + 1].startswith("MSG: ")
    if msg_type == "visualization_msgs/msg/MarkerArray":
        assert "MSG: visualization_msgs/Marker" in msg_lines
        assert "MSG: std_msgs/Header" in msg_lines
        assert "MSG: builtin_interfaces/Time" in msg_lines
        assert "MSG: geometry_msgs/Pose" in msg_lines


# ------------------------------------------------------------------------------ recovery


def _chunk_table(data: bytes, summary):
    """[(end offset, messages in chunk)] of every chunk of a complete file."""
    import io

    from mcap.stream_reader import StreamReader

    table = []
    for index in summary.chunk_indexes:
        start = index.chunk_start_offset
        record = next(
            StreamReader(
                io.BytesIO(data[start:start + index.chunk_length]),
                skip_magic=True,
                emit_chunks=True,
            ).records
        )
        assert isinstance(record, Chunk)
        n = sum(isinstance(r, Message) for r in breakup_chunk(record))
        table.append((start + index.chunk_length, n))
    return table


@pytest.fixture(scope="module", params=["zstd", None])
def long_recording(tmp_path_factory, request):
    bagdir = tmp_path_factory.mktemp("long") / "run"
    written = []
    with Rosbag2McapWriter(bagdir, chunk_size=3000, compression=request.param) as writer:
        js = writer.add_topic("/joint_states", "sensor_msgs/msg/JointState", [RELIABLE])
        clk = writer.add_topic("/clock", "rosgraph_msgs/msg/Clock", [BEST_EFFORT])
        for i in range(300):
            t = BASE_NS + i * 1_000_000
            writer.write(js, serialize_message(make_joint_state(i, t)), t)
            written.append(("/joint_states", t))
            if i % 3 == 0:
                writer.write(clk, serialize_message(make_clock(i, t)), t)
                written.append(("/clock", t))
    data = writer.path.read_bytes()
    with open(writer.path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return writer.path, data, written, _chunk_table(data, summary)


def test_recover_truncated_files(long_recording, tmp_path):
    from rosbags.rosbag2 import Reader

    path, data, written, chunks = long_recording
    assert len(chunks) > 10
    total = len(written)
    offsets = sorted(
        {
            0,
            3,
            8,
            9,
            30,
            200,
            chunks[0][0] - 1,
            chunks[0][0],
            chunks[0][0] + 1,
            chunks[4][0] - 17,
            chunks[4][0] + 5,
            chunks[len(chunks) // 2][0] + 100,
            chunks[-1][0] - 1,
            chunks[-1][0] + 40,
            len(data) // 3,
            len(data) // 2,
            len(data) - 200,
            len(data) - 30,
            len(data) - 1,
        }
    )
    written_set = set(written)
    for offset in offsets:
        bag = tmp_path / f"cut_{offset}"
        bag.mkdir()
        target = bag / path.name
        target.write_bytes(data[:offset])
        with pytest.raises(McapIOError, match="recover_mcap"):
            list(read_messages(target))
        saved = recover_mcap(target)
        complete = sum(n for end, n in chunks if end <= offset)
        assert complete <= saved <= total, offset
        if offset >= len(data) - 200:  # the cut is behind all chunks: nothing lost
            assert saved == total
        assert sum(message_counts(bag).values()) == saved
        got = [(topic, t) for topic, _, t, _ in read_messages(bag)]
        assert len(got) == saved and set(got) <= written_set
        with Reader(bag) as reader:
            assert sum(c.msgcount for c in reader.connections) == saved
            assert sum(1 for _ in reader.messages()) == saved
            if offset > chunks[0][0]:
                assert {c.topic for c in reader.connections} == {"/joint_states", "/clock"}
                qos = {
                    c.topic: [
                        (q.reliability.name, q.durability.name) for q in c.ext.offered_qos_profiles
                    ]
                    for c in reader.connections
                }
                assert qos == {
                    "/joint_states": [("RELIABLE", "VOLATILE")],
                    "/clock": [("BEST_EFFORT", "VOLATILE")],
                }
        if offset > chunks[0][0]:
            with open(target, "rb") as stream:
                summary = make_reader(stream).get_summary()
            for channel in summary.channels.values():
                original = yaml.safe_load(channel.metadata["offered_qos_profiles"])
                assert original[0]["reliability"] == (
                    "reliable" if channel.topic == "/joint_states" else "best_effort"
                )
                assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        assert not list(bag.glob(".*recovering*"))


def test_recover_corrupted_chunk_keeps_only_intact_messages(long_recording, tmp_path):
    path, data, written, chunks = long_recording
    originals = {}
    with open(path, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            originals[(channel.topic, message.log_time)] = message.data
    damaged = bytearray(data)
    middle = len(chunks) // 2
    damaged[chunks[middle][0] - 60] ^= 0xFF  # a byte inside that chunk's records
    target = tmp_path / path.name
    target.write_bytes(bytes(damaged[: chunks[-1][0] + 10]))
    saved = recover_mcap(target)
    assert sum(n for _, n in chunks[:middle]) <= saved < len(written)
    with open(target, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            assert originals[(channel.topic, message.log_time)] == message.data


def test_recover_complete_file_is_untouched(long_recording, tmp_path):
    path, data, written, _ = long_recording
    target = tmp_path / path.name
    target.write_bytes(data)
    assert recover_mcap(tmp_path) == len(written)
    assert target.read_bytes() == data
    assert (tmp_path / "metadata.yaml").exists()  # written because it was missing


def test_recover_to_other_path_and_not_mcap(long_recording, tmp_path):
    path, data, written, _ = long_recording
    src = tmp_path / "in" / path.name
    src.parent.mkdir()
    src.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    saved = recover_mcap(src, out)
    assert src.read_bytes() == data[: len(data) // 2]
    assert sum(message_counts(out).values()) == saved > 0
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not an mcap file")
    with pytest.raises(McapIOError, match="not an MCAP file"):
        recover_mcap(junk)


_KILL_SCRIPT = r"""
import sys, time
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from reconfig_insmc.bag import Rosbag2McapWriter
mode = sys.argv[2]
# "flush": chunks end only on flush(); "auto": tiny chunks (256 B) end by size, no flush()
w = Rosbag2McapWriter(sys.argv[1], chunk_size=(1 << 30) if mode == "flush" else 256)
ch = w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
data = serialize_message(JointState(name=["a"], position=[1.0]))
stats = w._writer._Writer__statistics  # mcap's own chunk counter (test-only peek)
chunks = 0
i = 0
while True:
    w.write(ch, data, i)
    i += 1
    if mode == "flush" and i % 500 == 0:
        w.flush()
    elif mode == "auto" and stats.chunk_count != chunks:
        chunks = stats.chunk_count
    else:
        continue
    # messages 0..i-1 are in finished chunks, the open chunk is empty
    if i >= 3000:
        print(i, flush=True)
        time.sleep(600)  # wait for SIGKILL in exactly this state
"""


@pytest.mark.parametrize("mode", ["flush", "auto"])
def test_sigkill_loses_at_most_the_open_chunk(tmp_path, mode):
    bag = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILL_SCRIPT, str(bag), mode],
        stdout=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        line = proc.stdout.readline()  # blocks until the child is parked (or died)
        done = int(line) if line.strip() else 0
    finally:
        proc.send_signal(signal.SIGKILL)  # no atexit, no finalizers, no Python buffers flushed
        proc.wait()
    assert done >= 3000, "writer subprocess did not get going"
    assert not (bag / "metadata.yaml").exists()
    saved = recover_mcap(bag)
    assert saved == done  # every message of a finished chunk survives the kill
    assert message_counts(bag) == {"/joint_states": saved}
    assert [t for _, _, t, _ in read_messages(bag)] == list(range(saved))


# ------------------------------------------------------------------------------ errors


def test_unknown_types(tmp_path):
    with Rosbag2McapWriter(tmp_path / "bag") as writer:
        with pytest.raises(McapIOError, match="no_such_pkg/msg/Thing"):
            writer.add_topic("/x", "no_such_pkg/msg/Thing")
        with pytest.raises(McapIOError, match="std_msgs/msg/NoSuchType"):
            writer.add_topic("/y", "std_msgs/msg/NoSuchType")
        with pytest.raises(McapIOError, match="not a type"):
            writer.add_topic("/z", "not a type")
        with pytest.raises(McapIOError) as info:
            writer.add_topic("/z", "std_msgs/msg/NoSuchType")
        assert str(writer.path) in str(info.value) and "/z" in str(info.value)
    assert issubclass(McapIOError, ValueError)


def test_usage_errors_and_idempotent_close(tmp_path):
    writer = Rosbag2McapWriter(tmp_path / "bag.mcap", compression=None)
    ch = writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    data = serialize_message(Clock())
    with pytest.raises(McapIOError, match="already added"):
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    with pytest.raises(McapIOError, match="unknown channel"):
        writer.write(ch + 99, data, 0)
    with pytest.raises(McapIOError, match="log_time_ns"):
        writer.write(ch, data, 1.5)
    with pytest.raises(McapIOError, match=r"\[0, 2\*\*64\)"):
        writer.write(ch, data, -1)
    with pytest.raises(McapIOError, match="CDR bytes"):
        writer.write(ch, Clock(), 0)
    with pytest.raises(McapIOError, match="absolute"):
        writer.add_topic("clock2", "rosgraph_msgs/msg/Clock")
    writer.write(ch, data, 5)
    writer.write(ch, data, 2)  # non-monotonic log time is fine
    writer.close()
    writer.close()
    assert writer.closed
    with pytest.raises(McapIOError, match="write after close"):
        writer.write(ch, data, 7)
    assert message_counts(writer.path) == {"/clock": 2}
    with pytest.raises(McapIOError, match="already exists"):
        Rosbag2McapWriter(tmp_path / "bag.mcap")
    with pytest.raises(McapIOError, match="compression"):
        Rosbag2McapWriter(tmp_path / "other.mcap", compression="brotli", overwrite=True)


def test_exception_inside_with_keeps_recording(tmp_path):
    with pytest.raises(RuntimeError):
        with Rosbag2McapWriter(tmp_path / "bag") as writer:
            ch = writer.add_topic("/clock", "rosgraph_msgs/msg/Clock", RELIABLE)
            for i in range(10):
                writer.write(ch, serialize_message(make_clock(i, i)), i)
            raise RuntimeError("controller crashed")
    assert writer.closed
    assert message_counts(tmp_path / "bag") == {"/clock": 10}
    assert [m.clock.nanosec for *_, m in read_messages(tmp_path / "bag")] == list(range(10))


def test_empty_recording_is_valid(tmp_path):
    from rosbags.rosbag2 import Reader

    with Rosbag2McapWriter(tmp_path / "empty") as writer:
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    assert message_counts(tmp_path / "empty") == {"/joint_states": 0}
    with Reader(tmp_path / "empty") as reader:
        assert reader.message_count == 0
        assert [c.topic for c in reader.connections] == ["/joint_states"]


def test_metadata_records_and_custom_data(tmp_path):
    """The writer's public metadata API: own records, the reserved rosbag2 record, custom_data."""
    with Rosbag2McapWriter(tmp_path / "bag", custom_data={"a": "1"}) as writer:
        writer.add_metadata("my.record", {"k": "v", "n": 3})
        with pytest.raises(McapIOError, match="rosbag2"):
            writer.add_metadata("rosbag2", {"serialized_metadata": "x"})
        writer.update_custom_data({"b": "two words: and a colon"})
        assert not writer.has_topic("/clock")
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        assert writer.has_topic("/clock")
    with pytest.raises(McapIOError, match="after close"):
        writer.add_metadata("late", {})
    with open(writer.path, "rb") as stream:
        records = [(m.name, m.metadata) for m in make_reader(stream).iter_metadata()]
    assert ("my.record", {"k": "v", "n": "3"}) in records
    assert [name for name, _ in records].count("rosbag2") == 2
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["custom_data"] == {
        "a": "1",
        "b": "two words: and a colon",
    }


def test_resolve_input_names_what_is_wrong(tmp_path):
    from reconfig_insmc.bag import resolve_input, resolve_output

    with pytest.raises(McapIOError, match="no such MCAP file"):
        resolve_input(tmp_path / "nope.mcap")
    with pytest.raises(McapIOError, match="not a regular file"):
        resolve_input("/dev/null")
    with pytest.raises(McapIOError, match="exactly one .mcap file"):
        resolve_input(tmp_path)
    assert resolve_output(tmp_path / "run") == tmp_path / "run" / "run_0.mcap"
    with Rosbag2McapWriter(tmp_path / "run") as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    (tmp_path / "run" / "stray.mcap").write_bytes(b"")
    # metadata.yaml names the recording among several .mcap files
    assert resolve_input(tmp_path / "run") == writer.path


def test_importing_the_package_loads_no_rclpy():
    """``import reconfig_insmc.bag`` loads no rclpy module (its docstring says so)."""
    code = (
        "import sys, reconfig_insmc.bag\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]", p.stdout
