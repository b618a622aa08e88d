"""The comparison of a replayed command with the recorded one, and the check's tally."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import List, Optional

from reconfig_insmc.bag import decode_message


def recorded_effort(data: bytes) -> List[float]:
    return [float(x) for x in decode_message(data, "sensor_msgs/msg/JointState").effort]


def equal(a: List[float], b: List[float], tolerance: float) -> bool:
    if len(a) != len(b):
        return False
    if tolerance == 0.0:
        return all(struct.pack("<d", x) == struct.pack("<d", y) for x, y in zip(a, b))
    return all(x == y or abs(x - y) <= tolerance for x, y in zip(a, b))


def shown(v: List[float]) -> str:
    return repr(v[0]) if len(v) == 1 else repr(v)


@dataclass
class Result:
    compared: int = 0  # commands compared and equal
    steps: int = 0  # steps fully checked
    silent: int = 0  # steps recorded without a command that stayed silent
    per_episode: List[dict] = field(default_factory=list)
    divergence: Optional[str] = None  # the one line for stderr
    wall_s: float = 0.0
