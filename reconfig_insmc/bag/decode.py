"""
The one way to decode a recorded message: CDR bytes -> the message's generated Python class.

Every reader of recordings decodes through here: :func:`~reconfig_insmc.bag.reader.read_messages`
(and with it ``analysis.recordings``), ``info`` (:mod:`reconfig_insmc.bag.info`) and the replay
check (``verify``). A message is deserialized by rclpy's C deserializer
(``rclpy.serialization.deserialize_message``) into the class that the channel's schema names
(:func:`~reconfig_insmc.bag.msg_types.message_class`, looked up once per channel), so a decoded
message is the same object a subscriber gets. :func:`header_stamp_ns` reads only the stamp of a
message that starts with a ``std_msgs/Header``, without decoding the rest (the replay check
reads it for every state and command).

Not here, on purpose:

* the nodes' codec of their live fixed-shape messages (:mod:`reconfig_insmc.ros.cdr`:
  precompiled layouts and struct decoders of JointState and JointTrajectory, several times
  faster than rclpy's deserializer, for the step loop). It reads topics, not recordings, and
  stays with the nodes;
* ``analysis.foxglove_layout.read_topics``, which reads a recording the way Foxglove does, from
  the schemas stored in the file (``mcap_ros2``): its figure and its test of the layout's user
  scripts stand for what Foxglove shows.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, Dict

from reconfig_insmc.bag.mcap_common import McapIOError, MESSAGE_ENCODING
from reconfig_insmc.bag.msg_types import message_class

__all__ = ["decode_message", "header_stamp_ns", "MessageDecoder"]

_STAMP_LE, _STAMP_BE = struct.Struct("<iI"), struct.Struct(">iI")


def _deserializer():
    # rclpy is slow to import and loads the ROS libraries: only decoding needs it
    from rclpy.serialization import deserialize_message

    return deserialize_message


class MessageDecoder:
    """Decode the messages of one file's channels (mcap ``Schema``, ``Channel``, CDR bytes)."""

    def __init__(self, file: Path):
        """Make a decoder for the messages of ``file`` (named in its errors)."""
        self.file = file
        self._deserialize = _deserializer()
        self._classes: Dict[int, Any] = {}  # channel id -> generated class

    def decode(self, schema: Any, channel: Any, data: bytes, log_time: int) -> Any:
        """
        Return the message object of ``data`` (a message of ``channel`` logged at ``log_time`` ns).

        Raises :class:`McapIOError` for a channel that is not CDR or has no schema, a type
        without a Python class, or bytes that do not deserialize.
        """
        cls = self._classes.get(channel.id)
        if cls is None:
            if channel.message_encoding != MESSAGE_ENCODING or schema is None:
                raise McapIOError(
                    f"{self.file}: topic {channel.topic!r}: cannot deserialize message encoding "
                    f"{channel.message_encoding!r} (schema {getattr(schema, 'name', None)!r})"
                )
            cls = self._classes[channel.id] = message_class(schema.name)
        try:
            return self._deserialize(data, cls)
        except Exception as exc:  # noqa: BLE001 - rclpy raises various types
            raise McapIOError(
                f"{self.file}: topic {channel.topic!r}: cannot deserialize {schema.name} at "
                f"log time {log_time} ns: {exc}"
            ) from exc


def decode_message(data: bytes, msg_type: str) -> Any:
    """
    Return the ``pkg/msg/Type`` message of the CDR bytes ``data``.

    For bytes whose type the caller knows; raises what rclpy's deserializer raises, and
    :class:`McapIOError` for a type without a Python class.
    """
    return _deserializer()(data, message_class(msg_type))


def header_stamp_ns(data: bytes) -> int:
    """Return ``header.stamp`` (ns) of CDR bytes whose first field is a ``std_msgs/Header``."""
    sec, nsec = (_STAMP_LE if data[1] == 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec
