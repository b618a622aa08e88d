"""
rosbag2's bag information (ROS 2 Jazzy, version 9), as a recording stores it.

It is what ``metadata.yaml`` and the ``rosbag2`` metadata record of a recording hold.
:func:`bag_info_dict` builds it in the key order rosbag2 writes, :func:`topic_entry` one topic
of it, :func:`write_metadata_file` the ``metadata.yaml`` beside the ``.mcap`` file (reading it
back: :func:`reconfig_insmc.bag.mcap_common.read_bag_info`). Imports no ROS.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List, Mapping

from reconfig_insmc.bag.mcap_common import BAG_INFO_KEY, dump_yaml, METADATA_FILE, QOS_KEY

__all__ = ["bag_info_dict", "topic_entry", "write_metadata_file"]

ROS_DISTRO = "jazzy"
BAG_METADATA_VERSION = 9  #: rosbag2 bag information format of Jazzy
STORAGE_IDENTIFIER = "mcap"
METADATA_RECORD_NAME = "rosbag2"  #: the MCAP metadata record holding the bag information
METADATA_RECORD_KEY = "serialized_metadata"
NO_MESSAGE_TIME = 2**63 - 1  #: rosbag2's starting time of a bag without messages


def bag_info_dict(
    file_name: str,
    count: int,
    start: int,
    duration: int,
    topics: List[Dict[str, Any]],
    custom: Mapping[str, str],
) -> Dict[str, Any]:
    """
    Return rosbag2's BagMetadata (version 9) as a dict in the key order that rosbag2 writes.

    ``topics`` are :func:`topic_entry` dicts (rosbag2's ``topics_with_message_count``).
    """
    return {
        "version": BAG_METADATA_VERSION,
        "storage_identifier": STORAGE_IDENTIFIER,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": topics,
        "compression_format": "",  # chunk compression is internal to the MCAP file
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }
        ],
        "custom_data": dict(custom) or None,
        "ros_distro": ROS_DISTRO,
    }


def topic_entry(
    name: str, msg_type: str, fmt: str, qos: Any, type_hash: str, count: int
) -> Dict[str, Any]:
    """Return one ``topics_with_message_count`` entry of the bag information."""
    return {
        "topic_metadata": {
            "name": name,
            "type": msg_type,
            "serialization_format": fmt,
            QOS_KEY: qos,
            "type_description_hash": type_hash,
        },
        "message_count": count,
    }


def write_metadata_file(directory: Path, info: Mapping[str, Any]) -> Path:
    """Atomically write ``directory/metadata.yaml`` with ``rosbag2_bagfile_information``."""
    path = directory / METADATA_FILE
    tmp = directory / (METADATA_FILE + ".tmp")
    tmp.write_text(dump_yaml({BAG_INFO_KEY: info}) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
