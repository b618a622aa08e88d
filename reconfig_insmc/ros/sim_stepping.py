"""
How the simulator steps the plant: in lockstep with the modules, or against the wall clock.

:class:`Lockstep` waits for every module's command of step k before it integrates, so a run is
deterministic and equals the in-process simulation bit for bit.
:class:`~reconfig_insmc.ros.sim_realtime.Realtime` steps at the control rate on the wall clock
and integrates each step with the commands that arrived by its deadline. Both return ``(next
step, why they stopped, abort event, statistics)``; why: "end", "aborted", or the reason of a
pause ("scheduled", "modules changed"). :class:`Stepper` is what both share: losing a module
that does not answer, and its rejoining.
"""

from __future__ import annotations

import time

from reconfig_insmc.core.plant import PlantEvent, SimulationAborted
from reconfig_insmc.ros.stepping_port import SimulatorPort


class Stepper:
    """
    What both modes share: losing a module that does not answer, and its rejoining.

    ``sim``: the simulator, through :class:`~reconfig_insmc.ros.stepping_port.SimulatorPort`
    only (its attributes read, its state changed by its methods).
    """

    #: how far behind step k a restarted node's command may be for it to rejoin (steps; each
    #: mode sets its own)
    REJOIN_BEHIND: int

    def __init__(self, sim: SimulatorPort):
        self.sim = sim
        self._activity = 0  # ModuleSet.activity when replaced() last looked

    def replaced(self, t: float) -> list[int]:
        """
        Lose at once each module whose node was replaced by a restarted one; return their slots.

        A node restarted for a module whose old node has not been found lost yet (its commands
        stopped less than ``step_timeout_s`` ago) announces itself with a new instance. Its
        commands, which may arrive before the old one is found lost, would be taken as the old
        node's, with no rejoin check: so the old one is lost now (the timeout policy holds the
        module's torque), and the new one rejoins through :meth:`rejoin_check`. Looks only
        when an announcement changed since the last look (one comparison a step).
        """
        sim = self.sim
        mods = sim.modules
        if mods.activity == self._activity:
            return []
        self._activity = mods.activity
        out = []
        for name in mods.replaced(sim.names):
            i = sim.names.index(name)
            if mods.inactive(name) and mods.instance(name) == mods.answering(name):
                why = f"its node (instance {mods.instance(name)}) was deactivated"
            else:
                why = (
                    f"its node (instance {mods.answering(name)}) was replaced by a restarted "
                    f"one (instance {mods.instance(name)})"
                )
            self.lose(i, t, why)
            out.append(i)
        return out

    #: the torques the plant applied at the last step, per slot (each mode keeps it)
    applied: list | None = None

    def lose(self, i: int, t: float, why: str) -> None:
        """
        Mark module i lost at t: its motor gets the timeout policy's torque.

        ``hold``: the torque the plant applied at the last step (:attr:`applied`; before the
        first step, the last command); the simulator holds it (:meth:`SimulatorPort.record_loss`,
        its states carry it).
        """
        sim = self.sim
        name = sim.names[i]
        policy = sim.p["timeout_policy"]
        failure = sim.modules.announced.get(name, {}).get("failure")
        if failure:  # the module's law failed: its node said why
            why = f"{why}: {failure}"
        last = self.applied[i] if self.applied is not None else sim.cmd_u[i]
        sim.record_loss(i, 0.0 if policy == "brake" else last)
        sim.add_event(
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
        A node deactivated rejoins only once it has announced itself active again (as a new
        instance): its first commands after that can arrive before its announcement.

        Unless its reference started again at this step or starts at the next (a restarted
        node awaited in lockstep, :meth:`Lockstep.await_restarted`), its reference starts
        again at the next step: its node computed states whose commands the plant did not
        apply, and its controller, which integrated them open loop, starts afresh.
        """
        sim = self.sim
        name = sim.names[i]
        s = sim.cmd_stamp[i]
        if sim.modules.inactive(name):
            return False  # deactivated: it rejoins once it announces itself active again
        restarted = sim.modules.restarted(name)
        if restarted and not (self.command_matched(name) and self.recorder_matched(name)):
            return False  # its command writer and the recorder's reader have not matched yet
        recent = s >= k_ns - self.REJOIN_BEHIND * sim.core.period_ns
        if s == k_ns or (restarted and s > sim.lost_stamp[name] and recent):
            sim.record_rejoin(i)
            j = k_ns // sim.core.period_ns - sim.episodes.k0
            if sim.chunks.first.get(i, -1) < j:
                sim.restart_reference(i, j + 1)
            sim.add_event(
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
        it matched the writer, so a restarted node's commands count from then on. A node
        activated again that announces the writer the arm took has it matched already.
        """
        sim = self.sim
        return (
            int(sim.p["expected_recorders"]) == 0
            or sim.recorder_matching.matched_anew(sim.command_topic(name))
            or sim.modules.same_writer(name)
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

    def _wait_step(self, awaited: list, k_ns: int, wait_s: float, t: float, slices: bool):
        """
        Wait up to ``wait_s`` for the commands stamped ``k_ns`` of the modules ``awaited``.

        A change of the announcements ends the wait early, to lose at once a module whose node
        was replaced (:meth:`Stepper.replaced`); the others are then waited for until the
        same deadline. ``slices``: a long wait, in slices (a signal still stops the run).
        Return the slots of the modules lost as replaced.
        """
        sim = self.sim
        stamps, mods = sim.cmd_stamp, sim.modules
        end = time.monotonic() + wait_s
        gone: list = []
        while True:
            # a module whose node announced it is leaving is not waited for (nor lost): the
            # arm pauses after this step to be re-assembled without it (pause_due)
            present = mods.present()
            want = [i for i in awaited if i not in gone and sim.names[i] in present]
            if len(want) == len(stamps):

                def done():
                    return all(s == k_ns for s in stamps) or mods.activity != self._activity

            else:

                def done():
                    return (
                        all(stamps[i] == k_ns for i in want) or mods.activity != self._activity
                    )

            if slices:
                self._spin_in_slices(done, end - time.monotonic(), step=True)
            else:
                sim.spin_until(done, end, step=True)
            gone += self.replaced(t)
            present = mods.present()
            if (
                all(stamps[i] == k_ns for i in want if i not in gone and sim.names[i] in present)
                or time.monotonic() >= end
            ):
                return gone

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
        last_u = self.applied = [self.last_u.get(nm, 0.0) for nm in names]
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
            self.replaced(t)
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
            # replaced while this step waited: its command may be the new node's, which is
            # awaited from the next step on (await_restarted), like any restarted node's
            gone = self._wait_step(awaited, k_ns, wait_s, t, slices=bool(rejoining))
            got = [s == k_ns for s in stamps]
            present = sim.modules.present()
            late = [
                i for i in awaited if not got[i] and i not in gone and names[i] in present
            ]
            for i in rejoining:
                del self.rejoin_at[names[i]]
                if not got[i]:
                    sim.get_logger().warning(
                        f"restarted module {names[i]} did not answer step k={k} within "
                        f"{wait_s:g} s (startup_timeout_s): it rejoins once it has caught up"
                    )
            if late:
                sim.add_event(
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
                        ahead = self.rejoin_at.get(names[i], k) > k or i in gone
                        got[i] = i not in late and not ahead and self.rejoin_check(i, k_ns, t)
            u = [sim.cmd_u[i] if got[i] else (0.0 if brake else last_u[i]) for i in range(n)]
            last_u = self.applied = u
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
