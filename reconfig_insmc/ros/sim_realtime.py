"""
The realtime stepping: the plant stepped at the control rate on the wall clock.

Each step integrates with the commands that arrived by its deadline; a step that starts more
than a period late is an overrun, and the overrun policy says what the clock does then
(:class:`Realtime`). Its statistics: the state-to-command latencies, the missed deadlines, the
overruns, how late the steps started and the machine's steal time
(:class:`~reconfig_insmc.core.steal_time.StealMeter`).
"""

from __future__ import annotations

import time
from array import array
from collections import deque

import numpy as np

from reconfig_insmc.core.plant import PlantEvent, SimulationAborted
from reconfig_insmc.core.simulation import collector_paused
from reconfig_insmc.core.steal_time import StealMeter
from reconfig_insmc.ros.sim_stepping import Stepper
from reconfig_insmc.ros.spare_time_gc import collect_if_due

#: realtime: the first tick of an episode is this far ahead of its start (s)
LEAD_IN_S = 0.05
#: the spare time before a tick that a piece of deferred work needs to start (s)
_LATER_NEEDS_S = 3e-4
#: ... that a knot interval of the reference (an IK solve, 0.2-0.4 ms) needs to start (s)
_KNOT_NEEDS_S = 6e-4
#: realtime in one process: steps without spare time after which the callbacks left for
#: ``idle`` (the recorder's) run anyway, late as the step then is (about 12 messages a step)
_IDLE_AT_LEAST_EVERY = 10
#: realtime in one process: the executor's turns a step may leave for the spare time before a
#: later tick (the events of the messages taken directly, which find nothing, and the modules'
#: callbacks of the clock and of the reference chunks); past it they run after the outputs
_OWED_AT_MOST = 32


class Realtime(Stepper):
    """
    Step k at wall time start + k h, with the commands that arrived by its deadline.

    A step that starts more than a period late is an overrun. The overrun policy says what
    the clock does then: ``reanchor`` starts the schedule again from that step (the run falls
    behind the wall clock by the time lost), ``skip`` drops the ticks that have passed and
    stays on the original grid of ticks, ``catch_up`` keeps the schedule (the next steps run
    back to back until they are on time again). A burst of consecutive overruns is one
    ``realtime_overrun`` event with its count. Step k's output topics go out after step
    k+1's states, while the modules compute.
    """

    POLICIES = ("reanchor", "skip", "catch_up")
    #: a restarted node still works through the states it got while it started: its commands
    #: answer states up to seconds old, and the plant would apply them now (once seen: 2 s old,
    #: and the arm went unstable); it rejoins once it answers a step at most this many before
    REJOIN_BEHIND = 10

    def __init__(self, sim):
        super().__init__(sim)
        self.pub_wall: dict[int, float] = {}  # step stamp -> wall time its state went out
        # per step: its states went out this long after its tick (s); 8 bytes a step
        self.start_late = array("d")
        self.latency_by_name: dict[str, array] = {}  # per module, seconds: 8 bytes a command
        self.missed: dict[str, int] = {}
        self.overruns = 0
        self.policy = sim.p["realtime_overrun_policy"]
        self._burst: list | None = None  # [t of the first overrun, count, t of the last, late]
        self.steal = StealMeter()  # the machine's steal time while stepping
        self.off_schedule_s = 0.0  # wall time of the runs' lead-ins and drains (s)

    def _overrun(self, t: float, late: float) -> None:
        b = self._burst
        if b is None:
            self._burst = [t, 1, t, late]
        else:
            b[1] += 1
            b[2], b[3] = t, max(b[3], late)

    def _end_burst(self) -> None:
        b, self._burst = self._burst, None
        if b is not None:
            self.sim.add_event(
                PlantEvent(
                    b[0],
                    "realtime_overrun",
                    "",
                    f"{b[1]} step(s) started more than a period late (up to "
                    f"{b[3] * 1e3:.2f} ms); policy {self.policy}",
                    count=b[1],
                    t_end=b[2],
                )
            )

    def on_command(self, name: str, stamp: int, now: float) -> None:
        """Note the state-to-command latency of a command (late commands included)."""
        sent = self.pub_wall.get(stamp)
        if sent is not None:
            self.latency_by_name.setdefault(name, array("d")).append(now - sent)

    def run(self, k: int, steps: int):
        """
        Run steps k.. of this episode on the wall clock until its end, a pause or an abort.

        The first tick is 50 ms ahead; after the last step the commands still on their way are
        awaited (at least 20 ms). Neither is stepping: both go into ``off_schedule_s``, which
        the achieved rate leaves out (with them, a run that kept every tick could report no
        more than 0.993 kHz; the floor of 10 s runs gave 0.989-0.990 kHz).
        """
        start = time.perf_counter() + LEAD_IN_S - k * self.sim.core.h
        self.off_schedule_s += LEAD_IN_S
        with collector_paused(), self.steal:  # it collects in the spare time (collect_if_due)
            out = self._run(k, steps, start)
        return (*out, self.stats())

    def _run(self, k: int, steps: int, start: float):
        sim = self.sim
        core, n = sim.core, len(sim.names)
        h, k0 = core.h, sim.episodes.k0
        frac = float(sim.p["realtime_deadline_fraction"])
        timeout = float(sim.p["step_timeout_s"])
        missed = self.missed
        lost = sim.modules.lost
        last = [0.0]
        u = [0.0] * n
        self.applied = None  # until this episode's first step: the last command
        names = sim.names
        last_cmd_wall = [time.perf_counter()] * n
        seen = list(sim.cmd_stamp)
        reason = "end"
        pending = None  # the last step's outputs: (k, k_ns, row)
        reanchor, skip = self.policy == "reanchor", self.policy == "skip"
        # one process for every node (arm_host): nothing runs while this thread waits, so the
        # wait before a tick serves the other nodes' callbacks (the recorder's writes), and a
        # step's outputs go out at once, after its commands: what is queued before the
        # commands delays them
        shared = sim.shares_executor
        spin_once, idle = sim.ex.spin_once, sim.idle
        later: deque = deque()  # shared: work that can wait for spare time (_spare)
        behind = 0  # shared: steps since idle() last ran every callback that was due
        owed = 0  # shared: executor turns left for spare time (_OWED_AT_MOST)
        knots_left = shared  # shared: reference rows that solve the IK are left for spare time
        while k < steps:
            tick = start + k * h
            if not shared:  # every step, whether late or not (take_arm_news)
                sim.take_arm_news()
            now = time.perf_counter()
            if now < tick:
                collect_if_due(tick - now)
                now = time.perf_counter()
            if shared:
                behind += 1
                if behind > _IDLE_AT_LEAST_EVERY:  # no spare time for a while: the recording
                    idle(None)  # goes first, so that the recorder's queues stay short
                    behind = 0
                    now = time.perf_counter()
            if now < tick:
                if shared:
                    while now < tick - 2e-4:
                        if idle(tick - 2e-4):
                            pass  # the recorder wrote what the step sent
                        else:
                            behind = 0
                            if knots_left and tick - now > _KNOT_NEEDS_S:
                                knots_left = sim.reference_in_spare_time(k - k0)
                            elif later and tick - now > _LATER_NEEDS_S:
                                later.popleft()()
                            else:  # an owed turn (queued: at once), or a wait for one
                                spin_once(timeout_sec=tick - now - 2e-4)
                                if owed:
                                    owed -= 1
                        now = time.perf_counter()
                else:
                    time.sleep(max(0.0, tick - now - 2e-4))
                while time.perf_counter() < tick:
                    pass
            if now <= tick + h:
                if self._burst is not None:
                    self._end_burst()
            else:
                self.overruns += 1
                self._overrun(k * h, now - tick)
                if reanchor:
                    start = now - k * h
                    tick = now
                elif skip:
                    passed = int((now - tick) / h)
                    start += passed * h
                    tick += passed * h
            k_ns = k * core.period_ns
            t, meas, refs = core.observe(k - k0)
            self.pub_wall[k_ns] = sent = time.perf_counter()
            self.start_late.append(sent - tick)
            self.pub_wall.pop(k_ns - 1000 * core.period_ns, None)
            sim.publish_step(k_ns, meas, refs, ahead=not shared, clock=not shared)
            if pending is not None:
                sim.publish_outputs(*pending)
                pending = None
            stamps = sim.cmd_stamp
            deadline = tick + frac * h
            sim.spin_until(
                lambda: all(s == k_ns for s in stamps), deadline, time.perf_counter, step=True,
                direct=shared,
            )
            now = time.perf_counter()
            # the events of the states and commands taken directly are still queued; they,
            # and what this step sends the modules, wait for spare time (or _OWED_AT_MOST)
            owed += sim.take_directly_counted()
            if shared and sim.publish_clock(k_ns):  # after the commands: the modules' clock
                owed += n  # callbacks, queued after their states, would run before them
            self.replaced(k * h)  # a restarted node's commands rejoin through the check
            for i in range(n):
                late = shared and stamps[i] == k_ns and sim.cmd_wall[i] > deadline
                if stamps[i] != k_ns or late:  # step k integrates with an older command
                    missed[names[i]] = missed.get(names[i], 0) + 1
                if stamps[i] != seen[i]:
                    seen[i] = stamps[i]
                    last_cmd_wall[i] = now
                    if names[i] in lost:
                        self.rejoin_check(i, k_ns, k * h)
                elif names[i] not in lost and now - last_cmd_wall[i] > timeout:
                    self.lose(i, k * h, f"no command for {timeout:g} s")
                if names[i] in lost:
                    u[i] = sim.held_u[names[i]]
                else:
                    u[i] = sim.cmd_prev_u[i] if late else sim.cmd_u[i]
            try:
                row = core.apply(k - k0, list(u), meas)
                self.applied = u
            except SimulationAborted as exc:
                while later:
                    later.popleft()()
                self._end_burst()
                sim.episodes.flush()
                return k, "aborted", exc.event
            pending = (k, k_ns, row)
            if shared:
                sim.publish_outputs(*pending, later=later.append)
                pending = None
                if k + 1 < steps:  # one row a step, and a chunk every 100: not deferred, or
                    # a backlog makes a step compute many; the rows that solve the IK (every
                    # 10th) are computed ahead in spare time where it allows (knots_left)
                    owed += sim.send_ahead(k + 1 - k0)
                    knots_left = True
                # the next step's states and commands are taken directly, whatever is queued
                # before them (finding 17): the turns run in the spare time before a tick,
                # here only what a run of steps without any left past _OWED_AT_MOST
                while owed > _OWED_AT_MOST:
                    owed -= 1
                    spin_once(timeout_sec=0.0)
            sim.episodes.flush()
            sim.progress(k, steps, last)
            k += 1
            reason = sim.pause_due(k) if k < steps else None
            if reason is not None:
                break
        if pending is not None:
            sim.publish_outputs(*pending)
        while later:
            later.popleft()()
        self._end_burst()
        sim.episodes.flush()
        # late commands of the last steps are still messages of the run: wait for the last one
        drain = time.perf_counter()
        last_ns = (k - 1) * core.period_ns
        live = [i for i in range(n) if names[i] not in lost]
        sim.spin_until(
            lambda: all(sim.cmd_stamp[i] >= last_ns for i in live), time.monotonic() + 2.0
        )
        sim.spin_until(lambda: False, time.monotonic() + 0.02)
        self.off_schedule_s += max(0.0, time.perf_counter() - drain)
        return k, reason or "end", None

    def stats(self) -> dict:
        """Return latency percentiles, missed deadlines and overruns, overall and per module."""
        every = array("d")
        for lat in self.latency_by_name.values():
            every.extend(lat)
        out = latency_stats("", every, sum(self.missed.values()))
        for name, lat in self.latency_by_name.items():
            out.update(latency_stats(f"{name}.", lat, self.missed.get(name, 0)))
        out["overruns"] = self.overruns
        if self.start_late:  # a late start shortens the commands' time to their deadline
            late = np.frombuffer(self.start_late, dtype=float) * 1e6
            out["start_late_p50_us"] = float(np.percentile(late, 50))
            out["start_late_p99_us"] = float(np.percentile(late, 99))
        out["off_schedule_wall_time_s"] = self.off_schedule_s
        if self.steal.pct is not None:  # the CPU time the hypervisor took from this machine
            out["cpu_steal_pct"] = self.steal.pct
        return out


def latency_stats(prefix: str, latencies, missed: int) -> dict:
    """Return p50/p99/max state-to-command latency (us) and missed deadlines, keys prefixed."""
    lat = np.array(latencies) * 1e6 if latencies else np.array([np.nan])
    return {
        f"{prefix}latency_p50_us": float(np.percentile(lat, 50)),
        f"{prefix}latency_p99_us": float(np.percentile(lat, 99)),
        f"{prefix}latency_max_us": float(np.max(lat)),
        f"{prefix}missed_deadlines": missed,
    }
