"""
QoS profiles in the form rosbag2 Jazzy stores them, and back.

rosbag2 Jazzy (``serialize_rclcpp_qos_vector``) stores the QoS that a topic's publishers offer
as a list of maps: enum policies as lower-case strings such as ``reliable``, durations as
``{sec, nsec}``. The MCAP channel metadata ``offered_qos_profiles`` holds that list as YAML
text; ``metadata.yaml`` (bag information version 9) holds the list itself.
"""

from __future__ import annotations

import functools
from typing import Any, Dict, List, Mapping, Optional, Tuple

import yaml

from reconfig_insmc.bag.mcap_common import dump_yaml, McapIOError, QOS_KEY

__all__ = ["normalize_qos_yaml", "parse_offered_qos", "qos_list", "qos_profiles_to_yaml"]


def _policy_names(enum_cls: Any) -> Dict[int, str]:
    return {int(member.value): member.name.lower() for member in enum_cls}


@functools.lru_cache(maxsize=1)
def _qos_enum_names() -> Dict[str, Dict[int, str]]:
    # rclpy is slow to import and loads the ROS libraries: only QoS objects need its enums
    from rclpy.qos import (
        QoSDurabilityPolicy,
        QoSHistoryPolicy,
        QoSLivelinessPolicy,
        QoSReliabilityPolicy,
    )

    return {
        "history": _policy_names(QoSHistoryPolicy),
        "reliability": _policy_names(QoSReliabilityPolicy),
        "durability": _policy_names(QoSDurabilityPolicy),
        "liveliness": _policy_names(QoSLivelinessPolicy),
    }


def _policy_str(kind: str, value: Any) -> str:
    """rmw_qos_*_policy_to_str of an rclpy policy (enum or int); 'unknown' if not known."""
    if isinstance(value, str):
        return value.lower()
    try:
        return _qos_enum_names()[kind].get(int(value), "unknown")
    except (TypeError, ValueError):
        return "unknown"


def _duration_dict(value: Any) -> Dict[str, int]:
    """Convert an rclpy Duration (or int ns, or {sec, nsec}) to {'sec': s, 'nsec': ns}."""
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    nanoseconds = int(getattr(value, "nanoseconds", value))
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _qos_dict(profile: Any) -> Dict[str, Any]:
    """One rclpy QoSProfile (or a mapping in rosbag2 form) -> rosbag2 Jazzy QoS map (ordered)."""
    get = profile.get if isinstance(profile, Mapping) else functools.partial(getattr, profile)
    return {
        "history": _policy_str("history", get("history")),
        "depth": int(get("depth")),
        "reliability": _policy_str("reliability", get("reliability")),
        "durability": _policy_str("durability", get("durability")),
        "deadline": _duration_dict(get("deadline")),
        "lifespan": _duration_dict(get("lifespan")),
        "liveliness": _policy_str("liveliness", get("liveliness")),
        "liveliness_lease_duration": _duration_dict(get("liveliness_lease_duration")),
        "avoid_ros_namespace_conventions": bool(get("avoid_ros_namespace_conventions")),
    }


def qos_list(qos_profiles: Any, where: str) -> List[Dict[str, Any]]:
    """Return the rosbag2 Jazzy maps of a QoSProfile, a list of them, or None (no profile)."""
    if qos_profiles is None:
        return []
    if isinstance(qos_profiles, Mapping) or hasattr(qos_profiles, "reliability"):
        qos_profiles = [qos_profiles]
    try:
        return [_qos_dict(profile) for profile in qos_profiles]
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise McapIOError(
            f"{where}: qos_profiles must be rclpy QoSProfile objects (or None): {exc!r}"
        ) from None


def qos_profiles_to_yaml(qos_profiles: Any) -> str:
    """
    Return the ``offered_qos_profiles`` text rosbag2 Jazzy stores for rclpy QoSProfiles.

    ``None`` or an empty list gives ``"[]"`` (what yaml-cpp dumps for an empty sequence).
    """
    return dump_yaml(qos_list(qos_profiles, QOS_KEY))


def parse_offered_qos(text: str) -> Tuple[List[Dict[str, Any]], Optional[str]]:
    """
    Parse an ``offered_qos_profiles`` text as any rosbag2 version wrote it.

    Return ``(profiles, problem)``: the maps of the list as they are (entries that are not maps
    left out), and None or what is wrong with the text. An empty text is an empty list.
    """
    if not text:
        return [], None
    try:
        profiles = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        return [], f"offered_qos_profiles is not YAML: {exc}"
    if not profiles:
        return [], None
    if not isinstance(profiles, list):
        return [], "offered_qos_profiles is not a list"
    return [p for p in profiles if isinstance(p, dict)], None


def normalize_qos_yaml(text: str) -> Tuple[str, List[Dict[str, Any]]]:
    """Return ``(Jazzy text, profiles)`` of an ``offered_qos_profiles`` text; as it is if bad."""
    profiles, problem = parse_offered_qos(text)
    if problem is not None:
        return text, []
    try:
        profiles = qos_list(profiles, QOS_KEY)
    except McapIOError:
        return text, []
    return dump_yaml(profiles), profiles
