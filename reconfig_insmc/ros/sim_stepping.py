"""
How the simulator steps the plant: in lockstep with the modules, or against the wall clock.

:class:`Lockstep` waits for every module's command of step k before it integrates, so a run is
deterministic and equals the in-process simulation bit for bit. :class:`Realtime` steps at the
control rate on the wall clock and integrates each step with the commands that arrived by its
deadline. Both return ``(next step, why they stopped, abort event, statistics)``; why: "end",
"aborted", or the reason of a pause ("scheduled", "modules changed").
"""

from __future__ import annotations

import gc
import os
import time
from array import array
from collections import deque

import numpy as np

from reconfig_insmc.core.plant import PlantEvent, SimulationAborted
from reconfig_insmc.core.simulation import collector_paused


class Stepper:
    """What both modes share: losing a module that does not answer, and its rejoining."""

    #: how far behind step k a restarted node's command may be for it to rejoin (steps; each
    #: mode sets its own)
    REJOIN_BEHIND: int

    def __init__(self, sim):
        self.sim = sim

    def lose(self, i: int, t: float, why: str) -> None:
        """Mark module i lost at t: its motor gets the timeout policy's torque."""
        sim = self.sim
        name = sim.names[i]
        policy = sim.p["timeout_policy"]
        failure = sim.modules.announced.get(name, {}).get("failure")
        if failure:  # the module's law failed: its node said why
            why = f"{why}: {failure}"
        sim.modules.lost[name] = sim.modules.answering(name)
        sim.lost_stamp[name] = sim.cmd_stamp[i]
        sim.held_u[name] = 0.0 if policy == "brake" else sim.cmd_u[i]
        sim.modules.uncounted.add(sim.command_topic(name))
        sim.episodes.events.append(
            PlantEvent(t, "module_lost", name, f"{why}; policy {policy} until it answers again")
        )
        sim.get_logger().error(f"module {name} lost at t = {t:.4f} s: {why}")
        if sim.modules.restarted(name):  # announced itself before the old one was found lost
            sim.get_logger().info(
                f"module {name} restarted (instance {sim.modules.instance(name)}): rejoining"
            )

    def rejoin_check(self, i: int, k_ns: int, t: float) -> bool:
        """
        Take back a lost module that answered; return whether its command is step k's.

        It answered this step, or its restarted node answered a step since it was lost, one at
        most :attr:`REJOIN_BEHIND` steps before step k: a new node still working through the
        states it got while it started (the run went on without it) rejoins once it has caught
        up, not while the next step's wait would time out (lockstep) or while its commands
        answer states long past (realtime).
        A restarted node rejoins only once its command writer has matched us and the
        recorders and the recorder says its reader matched that writer
        (:meth:`recorder_matched`): else its first commands would be applied, not recorded.

        Unless its reference started again at this step or starts at the next (a restarted
        node awaited in lockstep, :meth:`Lockstep.await_restarted`), its reference starts
        again at the next step: its node computed states whose commands the plant did not
        apply, and its controller, which integrated them open loop, starts afresh.
        """
        sim = self.sim
        name = sim.names[i]
        s = sim.cmd_stamp[i]
        restarted = sim.modules.restarted(name)
        if restarted and not (self.command_matched(name) and self.recorder_matched(name)):
            return False  # its command writer and the recorder's reader have not matched yet
        recent = s >= k_ns - self.REJOIN_BEHIND * sim.core.period_ns
        if s == k_ns or (restarted and s > sim.lost_stamp[name] and recent):
            del sim.modules.lost[name]
            sim.take_module(name)
            j = k_ns // sim.core.period_ns - sim.episodes.k0
            if sim.chunks.first.get(i, -1) < j:
                sim.restart_reference(i, j + 1)
            sim.episodes.events.append(
                PlantEvent(
                    t,
                    "module_rejoined",
                    name,
                    "answers again" + (" (restarted node)" if restarted else ""),
                )
            )
            sim.get_logger().info(f"module {name} rejoined at t = {t:.4f} s")
            return s == k_ns
        return False

    def command_matched(self, name: str) -> bool:
        """Tell whether module ``name``'s command writer says it matched us and the recorders."""
        sim = self.sim
        return (sim.modules.command_subscribers(name) or 0) >= 1 + int(
            sim.p["expected_recorders"]
        )

    def recorder_matched(self, name: str) -> bool:
        """
        Tell whether the recorder's ``command`` reader of ``name`` matched a new writer.

        Its count rose above its lowest since the arm began to take the module's commands from
        the node now lost (or no recorder is expected): a reader gets nothing published before
        it matched the writer, so a restarted node's commands count from then on.
        """
        sim = self.sim
        return int(sim.p["expected_recorders"]) == 0 or sim.recorder_matching.matched_anew(
            sim.command_topic(name)
        )

    def restart_matched(self, name: str) -> bool:
        """
        Tell whether the restarted node of ``name`` and the recorders have matched each other.

        The node says its command writer matched us and the recorders, and its ``state`` and
        ``reference`` readers matched our writers (counts a node does not announce are not
        waited for); the recorder says its ``command`` reader matched a new writer since the
        arm began to take the module's commands from the node now lost. Else the node's first
        commands could be lost to the recording: a reader gets nothing published before it
        matched the writer.
        """
        mods = self.sim.modules
        keys = ("state_publishers", "reference_publishers")
        writers = [mods.matched_count(name, key) for key in keys]
        return (
            self.command_matched(name)
            and all(c is None or c >= 1 for c in writers)
            and self.recorder_matched(name)
        )


class Lockstep(Stepper):
    """Step k waits for every module's command stamped t_k."""

    REJOIN_BEHIND = 1  # a lost module is not waited for: its command may come after the check

    def __init__(self, sim):
        super().__init__(sim)
        self.last_u: dict[str, float] = {}  # the commands of the last step, across episodes
        self._awaited: set[str] = set()  # the restarted node instances waited for once
        #: lost module -> the step from which its matched restarted node is waited for
        self.rejoin_at: dict[str, int] = {}

    def await_restarted(self, k: int) -> None:
        """
        Wait for the restarted node of a lost module to match, once per node instance.

        A node restarted for a lost module announces itself before its discovery is complete.
        Lockstep time runs at the modules' pace, so the arm waits for it (up to
        ``startup_timeout_s``) instead of running on with the timeout policy's torque for the
        wall time its matching takes. Once it has matched, its reference starts again at step
        k+1, as an episode of its own (:meth:`ReferenceChunks.restart`), and step k+1 waits
        for its command: its controller starts afresh at the step its commands are applied
        from. A controller that had run on states whose commands the plant did not apply (the
        node's readers can match before it is heard) would have integrated its error open
        loop and wound up.
        """
        sim = self.sim
        mods = sim.modules
        fresh = [
            nm for nm in mods.lost if mods.restarted(nm) and mods.instance(nm) not in self._awaited
        ]
        if not fresh:
            return
        self._awaited.update(mods.instance(nm) for nm in fresh)
        timeout = float(sim.p["startup_timeout_s"])
        self._spin_in_slices(  # or taken off the arm meanwhile
            lambda: all(self.restart_matched(nm) or nm not in mods.present() for nm in fresh),
            timeout,
        )
        present = mods.present()
        late = []
        for nm in fresh:
            if nm not in present or nm not in mods.lost:
                continue
            if not self.restart_matched(nm):
                late.append(nm)
                continue
            sim.restart_reference(sim.names.index(nm), k + 1 - sim.episodes.k0)
            self.rejoin_at[nm] = k + 1
        if late:
            sim.get_logger().warning(
                f"restarted module(s) {', '.join(late)} not matched within {timeout:g} s "
                "(startup_timeout_s): the arm runs on without them"
            )

    def _spin_in_slices(self, done, timeout_s: float, step: bool = False) -> bool:
        """Spin until ``done()`` or ``timeout_s``, in slices so a signal still stops the run."""
        end = time.monotonic() + timeout_s
        ok = False
        while not ok and time.monotonic() < end:
            ok = self.sim.spin_until(done, min(end, time.monotonic() + 0.25), step=step)
        return ok

    def run(self, k: int, steps: int):
        """
        Run steps k.. of this episode until its end, a pause or an abort.

        Each step waits for every module's command stamped t_k, integrates, and publishes step
        k+1 at once, so that the modules compute while this node publishes step k's outputs.
        """
        sim = self.sim
        core, n = sim.core, len(sim.names)
        period_ns, k0 = core.period_ns, sim.episodes.k0
        timeout = float(sim.p["step_timeout_s"])
        policy = sim.p["timeout_policy"]
        brake = policy == "brake"
        names = sim.names
        last_u = [self.last_u.get(nm, 0.0) for nm in names]
        last = [0.0]
        stamps = sim.cmd_stamp
        lost = sim.modules.lost
        # a module awaited at a step it did not reach was taken off the arm meanwhile
        # (forget_absent_lost); within an episode a module rejoins at its awaited step, whose
        # wait then ends its entry
        for nm in [nm for nm in self.rejoin_at if nm not in lost]:
            del self.rejoin_at[nm]
        if k >= steps:
            return k, "end", None, {}
        _, meas, refs = core.observe(k - k0)
        sim.publish_step(k * period_ns, meas, refs)
        while k < steps:
            k_ns = k * period_ns
            t = k * core.h
            if lost:
                self.await_restarted(k)
            present = sim.modules.present()
            awaited = [
                i
                for i in range(n)
                if names[i] in present
                and (names[i] not in lost or self.rejoin_at.get(names[i], k + 1) <= k)
            ]
            rejoining = [i for i in awaited if names[i] in lost]
            wait_s = timeout
            if rejoining:
                # a restarted node's first answer: however well it announced its matching, a
                # reliable reader that matched a long-running writer got its first samples
                # 1-12 s late here (Fast DDS), so it gets startup_timeout_s
                wait_s = float(sim.p["startup_timeout_s"])
                self._spin_in_slices(
                    lambda: all(stamps[i] == k_ns for i in awaited), wait_s, step=True
                )
            elif len(awaited) == n:
                sim.spin_until(
                    lambda: all(s == k_ns for s in stamps), time.monotonic() + timeout, step=True
                )
            else:
                sim.spin_until(
                    lambda: all(stamps[i] == k_ns for i in awaited),
                    time.monotonic() + timeout,
                    step=True,
                )
            got = [s == k_ns for s in stamps]
            late = [i for i in awaited if not got[i]]
            for i in rejoining:
                del self.rejoin_at[names[i]]
                if not got[i]:
                    sim.get_logger().warning(
                        f"restarted module {names[i]} did not answer step k={k} within "
                        f"{wait_s:g} s (startup_timeout_s): it rejoins once it has caught up"
                    )
            if late:
                sim.episodes.events.append(
                    PlantEvent(
                        t,
                        "lockstep_timeout",
                        ",".join(names[i] for i in late),
                        f"no command within {wait_s:g} s; policy {policy}",
                    )
                )
                for i in late:
                    if names[i] not in lost:
                        self.lose(i, t, f"no command for step k={k} within {wait_s:g} s")
            if lost:
                for i in range(n):
                    if names[i] in lost:
                        # a lost module's command counts only once it has rejoined, and a
                        # restarted node awaited at a later step rejoins there, not before: its
                        # earlier commands come from a controller that has not started again,
                        # and may have gone out before the recorder matched its writer
                        ahead = self.rejoin_at.get(names[i], k) > k
                        got[i] = i not in late and not ahead and self.rejoin_check(i, k_ns, t)
            u = [sim.cmd_u[i] if got[i] else (0.0 if brake else last_u[i]) for i in range(n)]
            last_u = u
            try:
                row = core.apply(k - k0, u, meas)
            except SimulationAborted as exc:
                sim.episodes.flush()
                return k, "aborted", exc.event, {}
            k += 1
            reason = sim.pause_due(k) if k < steps else None
            if reason is None and k < steps:
                _, meas, refs = core.observe(k - k0)
                sim.publish_step(k * period_ns, meas, refs)
            sim.publish_outputs(k - 1, k_ns, row)
            sim.idle(None)
            sim.episodes.flush()
            sim.progress(k - 1, steps, last)
            if reason is not None:
                self.last_u.update(zip(names, last_u))
                return k, reason, None, {}
        return k, "end", None, {}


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
            self.sim.episodes.events.append(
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
        with collector_paused(), self.steal:  # it collects in the time to spare (_collect)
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
            now = time.perf_counter()
            if now < tick:
                _collect(tick - now)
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
            owed += sim.taken_directly
            sim.taken_directly = 0
            if shared and sim.publish_clock(k_ns):  # after the commands: the modules' clock
                owed += n  # callbacks, queued after their states, would run before them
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


def _collect(spare_s: float) -> None:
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


_GC_YOUNG, _GC_MIDDLE = gc.get_threshold()[:2]
#: the spare time before a tick that a collection of the middle generation waits for (s)
_GC_MIDDLE_NEEDS_S = 6e-4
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


_NCPU = os.cpu_count() or 1
_USER_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_steal_s() -> float | None:
    """
    Return the steal time of all CPUs since boot (s), from /proc/stat; None where there is none.

    Steal is time a virtual machine's CPUs were ready to run but the hypervisor ran something
    else: a step that loses it looks like a stall of the step's own code (CPU time equal to
    wall time inside the guest). A realtime run reports it beside its overruns.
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


def latency_stats(prefix: str, latencies, missed: int) -> dict:
    """Return p50/p99/max state-to-command latency (us) and missed deadlines, keys prefixed."""
    lat = np.array(latencies) * 1e6 if latencies else np.array([np.nan])
    return {
        f"{prefix}latency_p50_us": float(np.percentile(lat, 50)),
        f"{prefix}latency_p99_us": float(np.percentile(lat, 99)),
        f"{prefix}latency_max_us": float(np.max(lat)),
        f"{prefix}missed_deadlines": missed,
    }
