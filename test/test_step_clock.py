"""
The step clock: a step that computes past its period is an overrun, one that waits is not.

The reference is the thread's processor clock itself, read around each step here (what the
clock avoids doing on every step).
"""

from __future__ import annotations

import time

from reconfig_insmc.core.step_clock import MARK_EVERY, StepClock, wall_clock


def _spin(seconds: float) -> None:
    c0 = time.thread_time()
    while time.thread_time() - c0 < seconds:
        pass


def test_a_step_that_computes_past_the_period_overran_by_its_processor_time():
    clock = StepClock(2e-3)
    clock.tick()
    w0, c0 = wall_clock(), time.thread_time()
    _spin(6e-3)
    took = clock.overran(w0, wall_clock())
    cpu = time.thread_time() - c0
    assert took is not None and 2e-3 < took <= cpu + 1e-4


def test_a_step_that_waits_past_the_period_did_not_overrun():
    clock = StepClock(2e-3)
    for _ in range(3):
        clock.tick()
        w0 = wall_clock()
        time.sleep(10e-3)  # the thread does not run: wall time without processor time
        assert clock.overran(w0, wall_clock()) is None


def test_a_step_within_the_period_is_none_and_the_clock_reads_itself_every_mark():
    clock = StepClock(1.0)
    assert clock.overran(0.0, 0.5) is None
    marks = []
    for _ in range(2 * MARK_EVERY + 1):
        clock.tick()
        marks.append(clock._mark_w)
    assert len(set(marks)) == 3  # the first reading, then one every MARK_EVERY steps
