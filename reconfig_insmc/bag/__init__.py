"""
Record, read, inspect, recover and replay ROS 2 MCAP recordings the way rosbag2 (Jazzy) does.

This package's one public face: import from ``reconfig_insmc.bag`` only. The names below (and
``__all__``) are the public API; the modules of the package are its implementation, each with
one job, and may change:

* writing: :class:`Rosbag2McapWriter` (``writer``; the file layout is described there, its
  fast message path in ``fast_writer``, its file sink in ``sink``), :func:`add_run_meta`
  (``run_meta``), :func:`qos_profiles_to_yaml` (``qos_yaml``), ``ROS_DISTRO``,
  ``BAG_METADATA_VERSION`` (``bag_info``: what ``metadata.yaml`` holds);
* reading: :func:`read_messages`, :func:`message_counts` (``reader``); :func:`read_run_meta`,
  :func:`json_of`, ``RUN_META_RECORD``, ``RUN_META_KEY`` (``run_meta``);
* decoding, the one way a recorded message is decoded: :class:`MessageDecoder`,
  :func:`decode_message`, :func:`header_stamp_ns` (``decode``);
* message types: :func:`message_class`, :func:`message_definition`,
  :func:`type_description_hash` (``msg_types``);
* ``reconfig-insmc info``: :func:`inspect_recording`, :func:`cut_short_line` (``info``, over
  the pass of ``scan``), :func:`format_info` (``tool_text``);
* ``reconfig-insmc recover``: :func:`recover_recording`, :func:`recover_mcap` (``recover``),
  :func:`format_recover` (``tool_text``);
* replay: :class:`Player`, :func:`replay_topics`, :func:`qos_from_offered`,
  :class:`ReplayTopic`, ``MIN_REPLAY_DEPTH`` (``replay``);
* files and errors: :class:`McapIOError`, the package's one error class (a recording cannot be
  written, read, inspected, recovered or replayed; the message names the file),
  :func:`resolve_input`, :func:`resolve_output`, :func:`unreadable`, ``READ_ERRORS`` (what mcap
  and the file system raise on a damaged file), ``METADATA_FILE``, ``PathLike``
  (``mcap_common``).

Importing the package loads ``mcap``, ``yaml`` and ``ament_index_python``, not rclpy: what needs
rclpy (decoding, QoS objects) imports it when called.
"""

from __future__ import annotations

from reconfig_insmc.bag.bag_info import BAG_METADATA_VERSION, ROS_DISTRO
from reconfig_insmc.bag.decode import decode_message, header_stamp_ns, MessageDecoder
from reconfig_insmc.bag.info import cut_short_line, inspect_recording
from reconfig_insmc.bag.mcap_common import (
    McapIOError,
    METADATA_FILE,
    PathLike,
    READ_ERRORS,
    resolve_input,
    resolve_output,
    unreadable,
)
from reconfig_insmc.bag.msg_types import message_class, message_definition, type_description_hash
from reconfig_insmc.bag.qos_yaml import qos_profiles_to_yaml
from reconfig_insmc.bag.reader import message_counts, read_messages
from reconfig_insmc.bag.recover import recover_mcap, recover_recording
from reconfig_insmc.bag.replay import (
    MIN_REPLAY_DEPTH,
    Player,
    qos_from_offered,
    replay_topics,
    ReplayTopic,
)
from reconfig_insmc.bag.run_meta import (
    add_run_meta,
    json_of,
    read_run_meta,
    RUN_META_KEY,
    RUN_META_RECORD,
)
from reconfig_insmc.bag.tool_text import format_info, format_recover
from reconfig_insmc.bag.writer import Rosbag2McapWriter

__all__ = [
    "BAG_METADATA_VERSION",
    "McapIOError",
    "MessageDecoder",
    "METADATA_FILE",
    "MIN_REPLAY_DEPTH",
    "PathLike",
    "Player",
    "READ_ERRORS",
    "ReplayTopic",
    "ROS_DISTRO",
    "Rosbag2McapWriter",
    "RUN_META_KEY",
    "RUN_META_RECORD",
    "add_run_meta",
    "cut_short_line",
    "decode_message",
    "format_info",
    "format_recover",
    "header_stamp_ns",
    "inspect_recording",
    "json_of",
    "message_class",
    "message_counts",
    "message_definition",
    "qos_from_offered",
    "qos_profiles_to_yaml",
    "read_messages",
    "read_run_meta",
    "recover_mcap",
    "recover_recording",
    "replay_topics",
    "resolve_input",
    "resolve_output",
    "type_description_hash",
    "unreadable",
]
