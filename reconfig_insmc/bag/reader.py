"""
Read the messages of a complete recording into ROS 2 message objects.

A recording is a ``.mcap`` file or its bag directory (:func:`resolve_input`). A cut-short file
(no summary) is refused with the hint to recover it first
(:func:`reconfig_insmc.bag.recover.recover_mcap`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, Optional, Tuple

from mcap.reader import make_reader
from mcap.summary import Summary

from reconfig_insmc.bag.decode import MessageDecoder
from reconfig_insmc.bag.mcap_common import (
    McapIOError,
    PathLike,
    READ_ERRORS,
    resolve_input,
    unreadable,
)

__all__ = ["message_counts", "read_messages", "read_raw_messages", "read_summary"]


def read_messages(
    path: PathLike, topics: Optional[Iterable[str]] = None, *, log_time_order: bool = True
) -> Iterator[Tuple[str, str, int, Any]]:
    """
    Yield ``(topic, msg_type, log_time_ns, message)`` in log-time order (else in file order).

    ``path`` is a ``.mcap`` file or a bag directory; ``topics`` optionally restricts the topics.
    Messages are decoded the one way recordings are
    (:class:`~reconfig_insmc.bag.decode.MessageDecoder`: rclpy's deserializer, the generated
    Python classes). A truncated file or an undecodable message raises :class:`McapIOError`.
    """
    file = resolve_input(path)
    wanted = None if topics is None else list(topics)
    decoder = MessageDecoder(file)
    with open(file, "rb") as stream:
        try:
            reader = make_reader(stream)
            iterator = reader.iter_messages(topics=wanted, log_time_order=log_time_order)
        except READ_ERRORS as exc:
            raise McapIOError(unreadable(file, exc)) from exc
        while True:
            try:
                item = next(iterator, None)
            except READ_ERRORS as exc:
                raise McapIOError(unreadable(file, exc)) from exc
            if item is None:
                return
            schema, channel, message = item
            msg = decoder.decode(schema, channel, message.data, message.log_time)
            yield channel.topic, schema.name, message.log_time, msg


def read_raw_messages(path: PathLike, topics: Iterable[str]) -> Iterator[Tuple[str, int, bytes]]:
    """Yield ``(topic, log_time_ns, cdr_bytes)`` of ``topics`` in log-time order."""
    file = resolve_input(path)
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        for _, channel, message in reader.iter_messages(topics=list(topics), log_time_order=True):
            yield channel.topic, message.log_time, bytes(message.data)


def read_summary(path: PathLike) -> Tuple[Path, Summary]:
    """
    Return the file and the summary of a complete recording.

    Raises :class:`McapIOError` for a file that is unreadable or has no summary (cut short).
    """
    file = resolve_input(path)
    try:
        with open(file, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except (*READ_ERRORS, ValueError) as exc:
        raise McapIOError(unreadable(file, exc)) from None
    if summary is None:
        raise McapIOError(
            f"{file}: MCAP file without summary (cut short?); run "
            f"'reconfig-insmc recover {file}' (reconfig_insmc.bag.recover_mcap) on it"
        )
    return file, summary


def message_counts(path: PathLike) -> Dict[str, int]:
    """
    Return the messages per topic from the file's summary statistics (``{topic: count}``).

    Channels without messages are listed with 0. Falls back to counting when a (complete)
    file has no statistics; a truncated file raises :class:`McapIOError`.
    """
    file = resolve_input(path)
    with open(file, "rb") as stream:
        try:
            reader = make_reader(stream)
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                counts: Dict[str, int] = {c.topic: 0 for c in summary.channels.values()}
                for channel_id, count in summary.statistics.channel_message_counts.items():
                    channel = summary.channels.get(channel_id)
                    topic = channel.topic if channel is not None else f"<channel {channel_id}>"
                    counts[topic] = counts.get(topic, 0) + count
                return counts
            counts = {}
            for _, channel, _ in reader.iter_messages(log_time_order=False):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
            return counts
        except READ_ERRORS as exc:
            raise McapIOError(unreadable(file, exc)) from exc
