"""
The schedule of episodes of a run: ``run --schedule "4:c3,8:a"``.

:func:`parse_schedule` reads the re-assemblies (:class:`Change`: at sim time t, the arm becomes
that configuration); :func:`module_changes` says which module nodes stop and which start at
one. Plain data, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from reconfig_insmc.core.config import ArmConfig, ConfigError, load_arm_config
from reconfig_insmc.core.module_params import module_parameters


class ScheduleError(ValueError):
    """A bad ``--schedule``: the message names the entry."""


@dataclass(frozen=True)
class Change:
    """At sim time ``t`` (s), the arm is re-assembled as ``cfg``."""

    t: float
    cfg: ArmConfig


def parse_schedule(text: str, first: ArmConfig, duration: float) -> list[Change]:
    """``"4:c3,8:a"`` -> changes at 4 s (to C3) and 8 s (back to A). Raises ScheduleError."""
    changes: list[Change] = []
    if not text.strip():
        return changes
    prev_t, prev_cfg = 0.0, first
    for item in text.split(","):
        t_text, sep, name = item.strip().partition(":")
        if not sep or not name.strip():
            raise ScheduleError(
                f"schedule entry {item.strip()!r}: expected TIME:CONFIG, like 4:c3"
            )
        try:
            t = float(t_text)
        except ValueError:
            raise ScheduleError(
                f"schedule entry {item.strip()!r}: {t_text!r} is not a time in seconds"
            ) from None
        if not (math.isfinite(t) and prev_t < t < duration):
            raise ScheduleError(
                f"schedule entry {item.strip()!r}: times must increase and lie inside the run "
                f"(0, {duration:g}) s"
            )
        try:
            cfg = load_arm_config(name.strip())
        except ConfigError as exc:
            raise ScheduleError(f"schedule entry {item.strip()!r}: {exc}") from None
        if cfg.simulation.control_period != first.simulation.control_period:
            raise ScheduleError(
                f"schedule entry {item.strip()!r}: control period "
                f"{cfg.simulation.control_period:g} s differs from the run's "
                f"{first.simulation.control_period:g} s"
            )
        if cfg.path == prev_cfg.path:
            raise ScheduleError(
                f"schedule entry {item.strip()!r}: the arm is already {cfg.name} then"
            )
        k = t / first.simulation.control_period
        if abs(k - round(k)) > 1e-6:
            raise ScheduleError(
                f"schedule entry {item.strip()!r}: {t:g} s is not a multiple of the control "
                f"period {first.simulation.control_period:g} s"
            )
        changes.append(Change(t, cfg))
        prev_t, prev_cfg = t, cfg
    return changes


def module_changes(old: ArmConfig, new: ArmConfig, controller: str) -> tuple[list[str], list[str]]:
    """
    Return (modules whose nodes stop, modules whose nodes start) to turn ``old`` into ``new``.

    A module that keeps its place, mounting and parameters keeps running (it resets at the new
    episode); one that is re-mounted is restarted with its new parameters.
    """
    h = old.simulation.control_period
    was = {m.name: module_parameters(m, i, controller, h) for i, m in enumerate(old.modules)}
    now = {m.name: module_parameters(m, i, controller, h) for i, m in enumerate(new.modules)}
    stop = [n for n in was if n not in now or was[n] != now[n]]
    start = [n for n in now if n not in was or was[n] != now[n]]
    return stop, start
