"""
Which steps of a law took longer than the control period in this thread's processor time.

A step that takes longer than the period in wall time may have run too long (an overrun), or
may have waited while the thread was preempted (no overrun). Telling them apart needs the
thread's processor clock, and reading it is a system call: some 30 µs on a sandboxed or
virtualized host, a third of a 10x-realtime in-process step. So the caller times its steps on
the wall clock (``time.perf_counter``, no system call) and asks :meth:`StepClock.overran` only
of a step whose wall time is longer than the period; :meth:`StepClock.tick` reads the
processor clock every ``MARK_EVERY`` steps.

What :meth:`~StepClock.overran` gives is a lower bound: the step's wall time less the time the
thread did not run since the last reading of the processor clock (taken before the step). A
preempted step is never called an overrun; a step that overran while the thread had also been
preempted since the last reading may be missed. With the reading refreshed at each suspect
step and every ``MARK_EVERY`` steps, the bound is the step's own processor time when the
thread was not preempted since.
"""

from __future__ import annotations

import time

MARK_EVERY = 256  # steps between two readings of the processor clock

wall_clock = time.perf_counter  # what the caller times its steps with (s)


class StepClock:
    """
    Tell a step that overran ``period_s`` (s) in processor time from one that was preempted.

    Call :meth:`tick` once a step (or once a round of steps), before the step's start time is
    taken with :data:`wall_clock`; call :meth:`overran` with a step's start and end (s) when
    it took longer than the period in wall time.
    """

    def __init__(self, period_s: float):
        self.period_s = float(period_s)
        self._n = 0
        self._mark()

    def _mark(self) -> None:
        self._mark_w = wall_clock()  # the wall clock first: the bound errs on the safe side
        self._mark_c = time.thread_time()

    def tick(self) -> None:
        """Count a step; every ``MARK_EVERY`` steps, read the processor clock."""
        self._n += 1
        if self._n >= MARK_EVERY:
            self._n = 0
            self._mark()

    def overran(self, w0: float, w1: float) -> float | None:
        """
        Return the processor time (s) of the step from ``w0`` to ``w1`` (s) if over the period.

        None if the step took no longer than the period, or if the thread did not run for
        long enough of it (preempted). The processor clock is read again here.
        """
        took = w1 - w0
        if took <= self.period_s:
            return None
        c1 = time.thread_time()
        not_running = max(0.0, (w1 - self._mark_w) - (c1 - self._mark_c))
        self._mark_w, self._mark_c = w1, c1
        cpu = took - not_running
        return cpu if cpu > self.period_s else None
