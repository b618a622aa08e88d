"""
Replay of an MCAP recording onto ROS 2 topics, like ``ros2 bag play``.

See docs/interfaces.md, "Replay".

One publisher per recorded topic, with the QoS from the channel's ``offered_qos_profiles``
metadata; the recorded CDR bytes are published as they are (``Publisher.publish(bytes)``), in
log-time order, paced by log_time at ``rate`` times real time (``rate=0``: as fast as possible).
``/clock`` is replayed from its recorded messages, so nodes with ``use_sim_time`` follow the
recording.

Loop (``loop=True``): the recording is played again and again, like ``ros2 bag play --loop``,
until ``stop()`` says so. Each pass starts right after the previous one ended, with the same
pacing; ``/clock`` (the recorded values) therefore jumps back to the recording's first time at
the start of every pass, as it does with ``ros2 bag play --loop --clock``: nodes with
``use_sim_time`` see time go backwards (rclpy/rclcpp time sources accept it; tf2 buffers clear
themselves on such a jump). Latched topics are published again on every pass.

Depth: a reliable, volatile topic is published with a history of at least ``MIN_REPLAY_DEPTH``
so a fast replay does not overwrite samples that a subscriber has not acknowledged yet (depth does
not affect QoS matching). Transient-local topics keep their recorded depth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

from reconfig_insmc.bag.mcap_common import (
    McapIOError,
    MESSAGE_ENCODING,
    PathLike,
    QOS_KEY,
    resolve_input,
)
from reconfig_insmc.bag.msg_types import message_class
from reconfig_insmc.bag.qos_yaml import parse_offered_qos
from reconfig_insmc.bag.reader import read_raw_messages, read_summary
from reconfig_insmc.core.interfaces import CLOCK

MIN_REPLAY_DEPTH = 10000


@dataclass
class ReplayTopic:
    name: str
    msg_type: str
    qos: Any  # rclpy.qos.QoSProfile
    count: int = 0
    publisher: Any = field(default=None, repr=False)


def qos_from_offered(text: str, *, min_depth: int = MIN_REPLAY_DEPTH):
    """
    Return the QoSProfile of an ``offered_qos_profiles`` text (its first profile); None if absent.

    History, depth, reliability and durability are taken over; deadline, lifespan and liveliness
    stay at their defaults.
    """
    # rclpy is slow to import and loads the ROS libraries: only replaying needs QoS objects
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    profiles, _ = parse_offered_qos(text)
    if not profiles:
        return None
    p = profiles[0]
    history = {"keep_all": HistoryPolicy.KEEP_ALL}.get(
        str(p.get("history", "")).lower(), HistoryPolicy.KEEP_LAST
    )
    reliability = {"best_effort": ReliabilityPolicy.BEST_EFFORT}.get(
        str(p.get("reliability", "")).lower(), ReliabilityPolicy.RELIABLE
    )
    durability = {"transient_local": DurabilityPolicy.TRANSIENT_LOCAL}.get(
        str(p.get("durability", "")).lower(), DurabilityPolicy.VOLATILE
    )
    try:
        depth = max(1, int(p.get("depth", 10)))
    except (TypeError, ValueError):
        depth = 10
    if (
        history == HistoryPolicy.KEEP_LAST
        and reliability == ReliabilityPolicy.RELIABLE
        and durability == DurabilityPolicy.VOLATILE
    ):
        depth = max(depth, min_depth)
    return QoSProfile(history=history, depth=depth, reliability=reliability, durability=durability)


def _fallback_qos():
    # rclpy is slow to import: only replaying needs QoS objects
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=MIN_REPLAY_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def replay_topics(
    path: PathLike, topics: Optional[Iterable[str]] = None
) -> Dict[str, ReplayTopic]:
    """
    Return the topics to replay (name -> ReplayTopic with type, QoS and message count).

    ``topics``: replay only these (``/clock`` is always added if recorded); a name that is not in
    the recording raises :class:`McapIOError`.
    """
    file, summary = read_summary(path)
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    found: Dict[str, ReplayTopic] = {}
    for cid, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        if schema is None or channel.message_encoding != MESSAGE_ENCODING:
            continue
        qos = qos_from_offered(channel.metadata.get(QOS_KEY, "")) or _fallback_qos()
        found[channel.topic] = ReplayTopic(
            channel.topic, schema.name, qos, int(counts.get(cid, 0))
        )
    if topics is not None:
        wanted = list(dict.fromkeys(topics))
        unknown = [t for t in wanted if t not in found]
        if unknown:
            raise McapIOError(
                f"{file}: topics not in the recording: {', '.join(unknown)} "
                f"(recorded: {', '.join(sorted(found))})"
            )
        if CLOCK in found and CLOCK not in wanted:
            wanted.append(CLOCK)
        found = {t: found[t] for t in wanted}
    return found


class Player:
    """Replays ``path`` through publishers of ``node``."""

    def __init__(
        self,
        node: Any,
        path: PathLike,
        *,
        rate: float = 1.0,
        topics: Optional[Iterable[str]] = None,
        loop: bool = False,
    ):
        if not (rate >= 0.0):
            raise McapIOError(f"rate must be >= 0 (0 = as fast as possible), got {rate!r}")
        self.node = node
        self.path = resolve_input(path)
        self.rate = float(rate)
        self.loop = bool(loop)
        self.passes = 0  # passes begun through the recording
        self.topics = replay_topics(self.path, topics)
        for t in self.topics.values():
            t.publisher = node.create_publisher(message_class(t.msg_type), t.name, t.qos)
        self.published: Dict[str, int] = {t: 0 for t in self.topics}

    def unmatched(self, minimum: int = 1) -> List[str]:
        """Topics whose publisher has fewer than ``minimum`` matched subscriptions."""
        return [
            t.name for t in self.topics.values() if t.publisher.get_subscription_count() < minimum
        ]

    def wait_for_subscribers(
        self, minimum: int, timeout_s: float, stop: Callable[[], bool] = lambda: False
    ) -> List[str]:
        """
        Wait until every publisher has ``minimum`` subscriptions (or ``stop()``).

        Return the topics that have fewer.
        """
        deadline = time.monotonic() + timeout_s
        missing = self.unmatched(minimum)
        while missing and time.monotonic() < deadline and not stop():
            time.sleep(0.02)
            missing = self.unmatched(minimum)
        return missing

    def play(self, stop: Callable[[], bool] = lambda: False) -> Dict[str, int]:
        """
        Publish the recording (again and again with ``loop``, until ``stop()`` is true).

        Return the messages published per topic (all passes).
        """
        while True:
            self.passes += 1
            sent, stopped = self._play_once(stop)
            if stopped or not self.loop or sent == 0 or stop():
                return self.published

    def _play_once(self, stop: Callable[[], bool]) -> Tuple[int, bool]:
        """One pass: (messages published, whether stop() ended it)."""
        pubs = {name: t.publisher for name, t in self.topics.items()}
        rate = self.rate
        start_wall = None
        start_log = 0
        sleep, now = time.sleep, time.monotonic
        published = self.published
        sent = 0
        for i, (topic, log_time, data) in enumerate(read_raw_messages(self.path, pubs)):
            if rate > 0.0:
                if start_wall is None:
                    start_wall, start_log = now(), log_time
                due = start_wall + (log_time - start_log) / (1e9 * rate)
                delay = due - now()
                while delay > 0.0:
                    if stop():
                        return sent, True
                    sleep(min(delay, 0.1))
                    delay = due - now()
            elif i % 256 == 0 and stop():
                return sent, True
            pubs[topic].publish(data)
            published[topic] += 1
            sent += 1
        return sent, False

    def wait_for_acks(self, timeout_s: float) -> bool:
        """Wait until reliable subscribers acknowledged everything published (True if so)."""
        # rclpy is slow to import: only waiting for acknowledgements needs Duration
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        ok = True
        for t in self.topics.values():
            left = max(0.0, deadline - time.monotonic())
            ok = t.publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        return ok
