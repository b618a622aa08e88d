"""
Python's cyclic collector in the realtime stepping: run in the time to spare before a tick.

The realtime stepper switches the collector off for its episodes
(:func:`~reconfig_insmc.core.simulation.collector_paused`) and calls :func:`collect_if_due`
in the wait before each tick, so that a collection does not land inside a step.
"""

from __future__ import annotations

import gc

_GC_YOUNG, _GC_MIDDLE = gc.get_threshold()[:2]
#: the spare time before a tick that a collection of the middle generation waits for (s)
_GC_MIDDLE_NEEDS_S = 6e-4


def collect_if_due(spare_s: float) -> None:
    """
    Collect the young generations if due (the oldest waits until the run is over).

    ``spare_s``: the time to the next tick (s). The middle generation, which takes several
    hundred microseconds in a node process, waits for a gap of ``_GC_MIDDLE_NEEDS_S``, or until
    it is due four times over.
    """
    young, middle, _ = gc.get_count()
    if young >= _GC_YOUNG:
        due = middle >= _GC_MIDDLE and (spare_s >= _GC_MIDDLE_NEEDS_S or middle >= 4 * _GC_MIDDLE)
        gc.collect(1 if due else 0)
