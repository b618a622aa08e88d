"""
The machine's steal time: the CPU time a hypervisor took from this virtual machine.

Steal is time a virtual machine's CPUs were ready to run but the hypervisor ran something
else: a step that loses it looks like a stall of the step's own code (CPU time equal to wall
time inside the guest). A realtime run reports it beside its overruns
(:class:`~reconfig_insmc.ros.sim_realtime.Realtime`), and the benchmarks beside their rates.
"""

from __future__ import annotations

import os
import time

_NCPU = os.cpu_count() or 1
_USER_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_steal_s() -> float | None:
    """
    Return the steal time of all CPUs since boot (s), from /proc/stat; None where there is none.

    The 8th number of /proc/stat's ``cpu`` line, in USER_HZ ticks.
    """
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != b"cpu":
        return None
    return int(fields[8]) / _USER_HZ


class StealMeter:
    """
    The machine's steal time over one or more ``with`` blocks, as a share of its CPUs' time.

    ``steal_s`` and ``wall_s`` add up over the blocks; ``pct`` (%) is None until a block was
    measured, and on a machine without /proc/stat steal (:func:`cpu_steal_s`).
    """

    def __init__(self):
        self.steal_s = 0.0
        self.wall_s = 0.0

    def __enter__(self):
        self._s0, self._t0 = cpu_steal_s(), time.monotonic()
        return self

    def __exit__(self, *exc):
        s1 = cpu_steal_s()
        if self._s0 is not None and s1 is not None:
            self.steal_s += s1 - self._s0
            self.wall_s += time.monotonic() - self._t0
        return False

    @property
    def pct(self) -> float | None:
        """Return the steal time as a share of the CPUs' time in the blocks (%), or None."""
        if not self.wall_s > 0:
            return None
        return 100.0 * self.steal_s / (self.wall_s * _NCPU)
