"""
Replay (reconfig_insmc.bag.Player, node mcap_player) of a recording made by mcap_recorder.

A counting subscriber process receives the replay; each run has its own ROS_DOMAIN_ID (170-189).
"""

from __future__ import annotations

import hashlib
import subprocess

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402

from _ros_procs import Proc, counter_cmd, player_cmd, record_run, ros_env  # noqa: E402
from _run_data import MODULES  # noqa: E402
from reconfig_insmc.core import interfaces  # noqa: E402
from reconfig_insmc.bag import (  # noqa: E402
    McapIOError,
    message_counts,
    qos_from_offered,
    replay_topics,
)

pytestmark = pytest.mark.ros
STEPS = 300


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay_src")
    bag, sent, rc, rec, _ = record_run(tmp, 170, STEPS)
    assert rc == 0, rec.logs()
    assert message_counts(bag) == sent
    return bag


def digests(bag, topics):
    """Per topic: sha1 of the sorted sha1s of the recorded messages (as _ros_counter computes)."""
    hashes = {t: [] for t in topics}
    (file,) = sorted(bag.glob("*.mcap"))
    with open(file, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            if channel.topic in hashes:
                hashes[channel.topic].append(hashlib.sha1(message.data).hexdigest())
    return {t: hashlib.sha1("".join(sorted(h)).encode()).hexdigest() for t, h in hashes.items()}


def replay_and_count(tmp_path, bag, domain, expected, player_params):
    env = ros_env(domain)
    topics = interfaces.recorded_topics(MODULES)
    procs = []
    try:
        counter = Proc(
            "counter",
            counter_cmd({"topics": topics, "expected": expected, "timeout_s": 90}),
            env,
            tmp_path,
        )
        procs.append(counter)
        counter.wait_for_output("READY", 60)
        player = Proc(
            "player",
            player_cmd(
                bag, "-p", "wait_for_subscribers:=1", "-p", "wait_timeout_s:=60.0", *player_params
            ),
            env,
            tmp_path,
        )
        procs.append(player)
        assert player.wait(120) == 0, player.logs()
        assert counter.wait(120) == 0, counter.logs()
        assert "Traceback" not in player.stderr()
        return counter.json_line(), player
    finally:
        for p in procs:
            p.stop()


def test_replay_all_topics_as_fast_as_possible(tmp_path, bag):
    recorded = message_counts(bag)
    got, player = replay_and_count(tmp_path, bag, 171, recorded, ["-p", "rate:=0.0"])
    assert got["counts"] == recorded  # every message, once
    assert got["digests"] == digests(bag, recorded)  # byte for byte
    assert f"published {sum(recorded.values())} messages" in player.stderr()


def test_replay_of_selected_topics_in_real_time(tmp_path, bag):
    recorded = message_counts(bag)
    want = {
        "/joint1/state": recorded["/joint1/state"],
        interfaces.CLOCK: recorded[interfaces.CLOCK],
    }
    got, _ = replay_and_count(
        tmp_path, bag, 172, want, ["-p", "rate:=1.0", "-p", "topics:=[/joint1/state]"]
    )
    assert {t: n for t, n in got["counts"].items() if n} == want  # the filter, plus /clock
    assert got["digests"]["/joint1/state"] == digests(bag, want)["/joint1/state"]


def test_replay_topics_and_qos_from_the_recording(bag):
    topics = replay_topics(bag)
    assert {t: r.msg_type for t, r in topics.items()} == interfaces.recorded_topics(MODULES)
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    st, status = topics["/joint1/state"].qos, topics[interfaces.RUN_STATUS].qos
    assert (
        st.reliability == ReliabilityPolicy.RELIABLE and st.durability == DurabilityPolicy.VOLATILE
    )
    assert st.depth >= 100
    assert status.durability == DurabilityPolicy.TRANSIENT_LOCAL and status.depth == 1
    assert qos_from_offered("") is None
    assert list(replay_topics(bag, ["/joint1/command"])) == ["/joint1/command", interfaces.CLOCK]
    with pytest.raises(McapIOError, match="not in the recording: /nope"):
        replay_topics(bag, ["/nope"])


def test_player_bad_input_exits_2(tmp_path):
    res = subprocess.run(
        player_cmd(tmp_path / "missing"),
        env=ros_env(173),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "mcap_player: error:" in res.stderr and "no such MCAP file" in res.stderr
