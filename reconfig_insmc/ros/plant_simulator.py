"""
``plant_simulator``: the arm's plant, stepped in lockstep with the module nodes or in real time.

It waits for the modules to announce themselves on ``/modules``, assembles the arm from those
modules (types from the announcements, true parameters from the catalogue in ``config/``,
mounting, constraint and task from the arm description), then runs
:class:`reconfig_insmc.core.simulation.SimulationCore` -- the same object the in-process simulation
uses -- sending each module its reference ahead in chunks and its state each step, and
applying each module's command. The parts: :mod:`~reconfig_insmc.ros.sim_assembly` (the arm from
the announcements), :mod:`~reconfig_insmc.ros.sim_stepping` (lockstep, and what both
modes share), :mod:`~reconfig_insmc.ros.sim_realtime` (realtime),
:mod:`~reconfig_insmc.ros.sim_reference` (the reference ahead),
:mod:`~reconfig_insmc.ros.sim_outputs` (output topics), :mod:`~reconfig_insmc.ros.sim_episodes`
(episodes, events). Interface: docs/interfaces.md.

    plant_simulator --ros-args -p config:=a -p mode:=lockstep -p duration_s:=10.0

Why one file of this length: it is the node, the ROS entities (parameters, publishers,
subscriptions, services) and the state its callbacks share; what the node does with them is
in the ``sim_*`` modules named above, and splitting the class would only spread that state.
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.duration import Duration as RclDuration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from reconfig_insmc.core import interfaces
from reconfig_insmc.core.config import ConfigError, load_arm_config
from reconfig_insmc.core.plant import PlantEvent
from reconfig_insmc.core.simulation import SimulationCore
from reconfig_insmc.core.urdf import urdf_from_config
from reconfig_insmc.ros import cdr
from reconfig_insmc.ros import common as rc
from reconfig_insmc.ros.sim_assembly import (  # noqa: F401 - match_arrangement: public API
    ModuleSet,
    ReconfigurationError,
    RecorderMatching,
    StartupError,
    assemble,
    check_layout,
    match_arrangement,
)
from reconfig_insmc.ros.sim_episodes import Episodes
from reconfig_insmc.ros.sim_outputs import Outputs
from reconfig_insmc.ros.sim_realtime import Realtime
from reconfig_insmc.ros.sim_reference import ReferenceAhead, ReferenceChunks
from reconfig_insmc.ros.sim_stepping import Lockstep

NODE_NAME = "plant_simulator"
_P = rc.Param
#: every parameter of the node
PARAMETERS = {
    "config": _P("a", "a, b, c3 or a path: the arm at the start (mounting, constraint, task)"),
    "configs": _P(["a", "b", "c3"], "further arm descriptions the simulator may re-assemble"),
    "mode": _P("lockstep", "lockstep (wait for every command) or realtime (wall clock)"),
    "duration_s": _P(
        0.0, "sim time of the run, all episodes; 0: the configuration's", range=(0.0, 1e6)
    ),
    "step_timeout_s": _P(
        2.0, "wall-clock wait for one step's commands, then the module is lost", range=(0.0, 1e4)
    ),
    "timeout_policy": _P("hold", "a lost module's motor: hold (last command) or brake (0)"),
    "startup_timeout_s": _P(
        60.0, "wall time for the modules to announce and every publisher to match",
        range=(0.0, 1e5),
    ),
    "reconfigure_timeout_s": _P(
        60.0, "a pause: wait this long for modules that form a known arm", range=(0.0, 1e5)
    ),
    "settle_s": _P(
        0.5, "a pause: the module set must be unchanged this long (wall)", range=(0.0, 1e3)
    ),
    "pause_at_s": _P(Parameter.Type.DOUBLE_ARRAY, "sim times of planned re-assemblies (s)"),
    "expected_recorders": _P(
        1, "subscribers besides the modules that must match before step 0", range=(0, 100)
    ),
    "clock_rate_hz": _P(
        100.0, "/clock publication rate in sim time; 0: every step", range=(0.0, 1e6)
    ),
    "marker_rate_hz": _P(25.0, "/arm_markers publication rate in sim time", range=(1e-3, 1e6)),
    "diagnostics_rate_hz": _P(
        10.0, "plant status rate on /diagnostics in sim time", range=(1e-3, 1e6)
    ),
    "realtime_deadline_fraction": _P(
        0.5, "realtime: wait this fraction of a period for the commands", range=(0.0, 1.0)
    ),
    "realtime_overrun_policy": _P(
        "reanchor",
        "realtime: a step that starts more than a period late: reanchor (the schedule starts "
        "again from it), skip (drop the ticks that passed) or catch_up (keep the schedule)",
    ),
    "realtime_priority": _P(
        0,
        "SCHED_FIFO priority and locked memory for this process (1-99; 0: normal scheduling); "
        "where not permitted, a warning says so and the run goes on normally",
        range=(0, 99),
    ),
    "progress": _P(False, "print 'progress <t> <duration>' lines on stdout"),
}
_CHOICES = {
    "mode": ("lockstep", "realtime"),
    "timeout_policy": ("hold", "brake"),
    "realtime_overrun_policy": Realtime.POLICIES,
}


def _nothing(_deadline) -> bool:
    return False


class PlantSimulator(Node):
    """
    The plant node: module I/O, start-up, pauses and the run; the parts live in ``sim_*``.

    :class:`~reconfig_insmc.ros.sim_assembly.ModuleSet` keeps the announcements,
    :class:`~reconfig_insmc.ros.sim_outputs.Outputs` publishes the arm's output topics,
    :class:`~reconfig_insmc.ros.sim_stepping.Lockstep` and
    :class:`~reconfig_insmc.ros.sim_realtime.Realtime` step the plant,
    :class:`~reconfig_insmc.ros.sim_episodes.Episodes` keeps the episodes and the events.
    """

    def __init__(self, **node_kwargs):
        """
        Make the node; ``node_kwargs`` go to ``rclpy.node.Node``.

        ``cli_args`` and ``use_global_arguments=False`` give each node of a shared process
        (``arm_host``) its own ``--ros-args``.
        """
        # this node is the clock's source: it stamps everything with sim time itself and does
        # not subscribe to its own /clock
        super().__init__(
            NODE_NAME,
            parameter_overrides=[Parameter("use_sim_time", value=False)],
            **node_kwargs,
        )
        self.p = self._read_parameters()
        self.pauses = sorted(self.p["pause_at_s"])
        self.layout = load_arm_config(self.p["config"])
        self.catalogue = [self.layout]
        for c in self.p["configs"]:
            cfg = load_arm_config(c)
            if all(cfg.path != k.path for k in self.catalogue):
                self.catalogue.append(cfg)
        self.names = [m.name for m in self.layout.modules]
        self.ex = None
        self._held_events: list[PlantEvent] = []  # events before a /diagnostics reader matched
        self.shares_executor = False  # True: arm_host's executor, with the process's other nodes
        #: the callbacks of the process's nodes that wait for the step loop's spare time (on
        #: an executor of their own): ``idle(deadline)`` (perf_counter; None: until none is
        #: due) runs them and returns whether any ran
        self.idle: Callable[[float | None], bool] = _nothing
        #: the ``state`` subscriptions of this process's module nodes (arm_host): a step of
        #: ``spin_until(direct=True)`` takes them with rcl's take, which runs the module's
        #: callback on each state
        self.local_state_subs: list = []
        self.stop: list = []  # a signal's name once SIGINT or SIGTERM arrived
        #: ``on_pause(t)`` at a scheduled pause, after the runner's cue: where the module
        #: nodes share this process (arm_host), it moves them through their transitions
        self.on_pause: Callable[[float], bool] = lambda t: False
        self.pauses_done: list[dict] = []  # per re-assembly: its wall time, and in parts
        self.k_now = 0  # the step the run is at (for the time of events between steps)
        self.modules = ModuleSet(self.get_logger(), self.refuse_module)
        self.recorder_matching = RecorderMatching()
        #: the arm's own news: the modules' announcements and the recorder's matches. A
        #: realtime step per node takes them directly before its tick (:meth:`take_arm_news`)
        self.news_subs = (
            self.create_subscription(
                DiagnosticStatus, interfaces.MODULES, self.modules.on_announce,
                rc.RECORDER_LATCHED_QOS,
            ),
            self.create_subscription(
                DiagnosticStatus, interfaces.RECORDER_MATCHED, self.on_recorder_matched,
                rc.LATCHED_QOS,
            ),
        )
        self.pub_status = self.create_publisher(
            DiagnosticStatus, interfaces.RUN_STATUS, rc.LATCHED_QOS
        )
        self.pub_clock = self.create_publisher(Clock, interfaces.CLOCK, rc.STEP_QOS)
        self.pub_description = self.create_publisher(
            String, interfaces.ROBOT_DESCRIPTION, rc.LATCHED_QOS
        )
        self.outputs = Outputs(
            self, self.count, self.p["marker_rate_hz"], self.p["diagnostics_rate_hz"]
        )
        self.episodes = Episodes(self.publish_event)
        self._module_io: dict[str, tuple] = {}  # module -> (state publisher, reference publisher)
        self._command_subs: dict = {}  # module -> its command subscription
        self._episode_command_subs: list = []  # those of this episode's modules
        self._slot: dict[str, int] = {}  # module -> its index in this episode
        self.counts: dict[str, int] = {}
        self.controllers: dict[str, str] = {}
        self.lost_stamp: dict[str, int] = {}  # a lost module's last command stamp
        self.held_u: dict[str, float] = {}  # realtime: a lost module's motor torque (policy)
        self.stepper = Lockstep(self) if self.p["mode"] == "lockstep" else Realtime(self)
        rc.realtime_scheduling(self, self.p["realtime_priority"])
        self.set_modules(self.names)
        self.status("waiting")

    def _read_parameters(self) -> dict:
        p = rc.declare_parameters(self, PARAMETERS, StartupError)
        for name, choices in _CHOICES.items():
            if p[name] not in choices:
                raise StartupError(
                    f"parameter {name} must be {' or '.join(map(repr, choices))}, got {p[name]!r}"
                )
        p["pause_at_s"] = [float(t) for t in p["pause_at_s"] or []]
        p["configs"] = list(p["configs"] or [])
        if any(not (math.isfinite(t) and t > 0) for t in p["pause_at_s"]):
            raise StartupError(
                f"parameter pause_at_s must hold positive times, got {sorted(p['pause_at_s'])}"
            )
        return p

    # ------------------------------------------------------------------ module I/O
    def command_topic(self, name: str) -> str:
        """Return the absolute command topic of module ``name``."""
        return interfaces.module_topics(name)["command"]

    def set_modules(self, names: list[str]) -> None:
        """Set this episode's modules: their topics (created once per module) and slots."""
        self.names = list(names)
        for name in names:
            if name not in self._module_io:
                t = interfaces.module_topics(name)
                self._module_io[name] = (
                    self.create_publisher(JointState, t["state"], rc.STEP_QOS),
                    self.create_publisher(JointTrajectory, t["reference"], rc.STEP_QOS),
                )
                self._command_subs[name] = self.create_subscription(
                    JointState, t["command"], self._command_cb(name), rc.STEP_QOS, raw=True
                )
        self._episode_command_subs = [self._command_subs[n] for n in names]
        self.pub_state = [self._module_io[n][0] for n in names]
        self.pub_ref = [self._module_io[n][1] for n in names]
        self._slot = {n: i for i, n in enumerate(names)}
        self.cmd_stamp = [-1] * len(names)
        self.cmd_u = [0.0] * len(names)
        self.cmd_prev_u = [0.0] * len(names)  # the command before cmd_u (a late one's step)
        self.cmd_wall = [0.0] * len(names)  # perf_counter time cmd_u was taken (s)
        self._drain = 4 * len(names) + 4  # callbacks taken per missed deadline
        self.taken_directly = 0  # by spin_until(direct=True): their events are still queued

    def refuse_module(self, name: str, version: str, instance: str) -> None:
        """
        Refuse a module node of another interface version: an event and a log line, at once.

        Its announcement is not kept (:class:`ModuleSet`), so it is never part of the arm; a
        run that needed it fails to start, naming the refusal.
        """
        h = self.layout.simulation.control_period
        text = (
            f"module {name} (instance {instance or '?'}) speaks interface version {version}; "
            f"this simulator speaks version {interfaces.INTERFACE_VERSION}: refused"
        )
        self.get_logger().error(text)
        self.episodes.events.append(PlantEvent(self.k_now * h, "module_refused", name, text))
        self.episodes.flush()

    def on_recorder_matched(self, msg: DiagnosticStatus) -> None:
        """Take the recorder's list of the publishers each of its readers matched."""
        self.recorder_matching.update(
            {
                kv.key[len("matched:"):]: int(kv.value)
                for kv in msg.values
                if kv.key.startswith("matched:")
            }
        )

    def _command_cb(self, name: str):
        topic = self.command_topic(name)
        on_command = getattr(self.stepper, "on_command", None)

        def cb(data: bytes) -> None:
            self.count(topic)  # every command the module published reaches the recorder too
            i = self._slot.get(name)
            try:
                stamp, _, _, effort = cdr.decode_joint_state(data)
            except cdr.CdrError as exc:
                stamp, effort = -1, [f"undecodable ({exc})"]
            if len(effort) != 1 or not math.isfinite(effort[0]):
                text = f"malformed command ignored: effort {effort!r} stamped {stamp} ns"
                self.get_logger().error(f"{name}: {text}")
                self.episodes.events.append(
                    PlantEvent(stamp * 1e-9, "malformed_command", name, text)
                )
                return
            if i is None:
                return  # a module that is not part of this episode's arm
            now = time.perf_counter()
            if stamp < self.cmd_stamp[i]:
                return  # an older step's command, overtaken: never go back
            if stamp != self.cmd_stamp[i]:
                self.cmd_prev_u[i] = self.cmd_u[i]
            self.cmd_stamp[i] = stamp
            self.cmd_u[i] = effort[0]
            self.cmd_wall[i] = now
            if on_command is not None:
                on_command(name, stamp, now)

        return cb

    # ------------------------------------------------------------------ start-up
    def spin_until(
        self, done, deadline: float, clock=time.monotonic, step: bool = False,
        direct: bool = False,
    ) -> bool:
        """
        Process callbacks until ``done()`` or the deadline (on ``clock``); return whether done.

        The executor runs in this thread: EventsExecutor cannot spin in a background thread
        (rclpy 7.1.6), and one thread also keeps the GIL out of the step's critical path.
        ``step``: a step's wait for its commands, which leaves :attr:`idle` out; any other
        wait runs it too. ``direct`` (a realtime step, every node in this process): before the
        first executor turn and after each, the states that have arrived at this process's
        modules and then the commands that have arrived here are taken at once with rcl's
        take (:meth:`take_arrived_directly`) instead of waiting for the executor's turns for
        them, which come one dispatch each (docs/benchmarks.md, findings 16 and 17). Their
        events stay in the executor's queue and find nothing to take; :attr:`taken_directly`
        counts them for the caller.
        """
        ex = self.ex
        if self.stop:
            raise KeyboardInterrupt(self.stop[0])
        if interfaces.supervisor_gone():
            raise KeyboardInterrupt("the runner that started this node is gone")
        idle = None if step or self.idle is _nothing else self.idle
        wait = 0.05 if idle is None else 0.001
        if direct:
            self.taken_directly += self.take_arrived_directly()
        while not done():
            if idle is not None:
                idle(None)
            left = deadline - clock()
            if left <= 0:
                # past the deadline: still take what has already arrived, without waiting; in
                # one process (a shared executor) the modules' callbacks that are due run too, so
                # that what a step left undone does not queue up before the next step's states
                if step and not self.shares_executor:
                    self.take_arrived_commands()
                else:
                    for _ in range(self._drain):
                        if done():
                            break
                        ex.spin_once(timeout_sec=0.0)
                return done()
            ex.spin_once(timeout_sec=min(left, wait))
            if direct:
                self.taken_directly += self.take_arrived_directly()
        return True

    def take_arrived_directly(self) -> int:
        """
        Take the states arrived at this process's modules, then the commands arrived here.

        The modules' callbacks run on their states (:attr:`local_state_subs`), which
        publish their commands; then :meth:`take_arrived_commands`. Return how many
        messages were taken.
        """
        took = sum(rc.take_arrived(sub) for sub in self.local_state_subs)
        return took + self.take_arrived_commands()

    def take_arm_news(self) -> int:
        """
        Take the announcements and the recorder's reports that have arrived, at once.

        With rcl's take, as :meth:`take_arrived_commands`; a realtime step per node does it
        once, before its tick, late or not. Such a step turns the executor only while it waits
        for its commands, and past the deadline it takes them directly (finding 12): the events
        of those commands stay queued before any other, and on a loaded machine an
        announcement then waited for the executor until the run's end (a restarted node, 13 s).
        Return how many messages were taken.
        """
        return sum(rc.take_arrived(sub) for sub in self.news_subs)

    def take_arrived_commands(self) -> int:
        """
        Take the commands that have arrived in this process, at once; run their callback.

        With rcl's take, from this episode's command subscriptions: what a step's deadline
        still counts. An executor's ``spin_once`` would not do: one that finds nothing waits,
        at least 20 us even with a timeout of 0, and up to 115 us with the default timer slack
        (docs/benchmarks.md, finding 12). The executor later finds nothing left to take for
        these. Return how many were taken.
        """
        return sum(rc.take_arrived(sub) for sub in self._episode_command_subs)

    def wait_for_modules(self, deadline: float) -> None:
        """Wait until the modules of the first arm have announced themselves; assemble it."""
        names = self.names
        if not self.spin_until(lambda: all(n in self.modules.present() for n in names), deadline):
            missing = [n for n in names if n not in self.modules.present()]
            refused = self.modules.refused
            raise StartupError(
                f"modules not announced within {self.p['startup_timeout_s']:g} s: "
                + ", ".join(f"{n} ({refused[n]})" if n in refused else n for n in missing)
                + " (is a module_controller of this version running for each?)"
            )
        check_layout(self.modules.present(), self.layout)
        self.assemble(self.layout)

    def assemble(self, layout) -> None:
        """Assemble the arm of ``layout`` with the module types the modules announced."""
        present = self.modules.present()
        self.cfg = assemble(layout, present)
        self.set_modules([m.name for m in layout.modules])
        self.controllers.update({n: present[n].get("controller", "?") for n in self.names})

    def _unmatched(self) -> list[str]:
        """Name every writer or reader of this episode that has not matched its peers yet."""
        rec = int(self.p["expected_recorders"])
        live = [i for i, n in enumerate(self.names) if n not in self.modules.lost]
        need = []
        for i in live:
            need += [
                (self.pub_state[i], 1 + rec, f"{self.names[i]}/state"),
                (self.pub_ref[i], 1 + rec, f"{self.names[i]}/reference"),
            ]
        outputs = {interfaces.CLOCK: self.pub_clock, **self.outputs.publishers()}
        outputs[interfaces.RUN_STATUS] = self.pub_status
        outputs[interfaces.ROBOT_DESCRIPTION] = self.pub_description
        need += [(p, rec, topic) for topic, p in outputs.items()]
        short = [
            f"{n} ({p.get_subscription_count()}/{k})"
            for p, k, n in need
            if p.get_subscription_count() < k
        ]
        for i in live:
            name = self.names[i]
            if self.count_publishers(self.command_topic(name)) < 1:
                short.append(f"{name}/command")
            # the module's writer must have matched this node and the recorders (it says so)
            readers = self.modules.command_subscribers(name)
            if readers is not None and readers < 1 + rec:
                short.append(f"{name}/command->({readers}/{1 + rec})")
        if rec > 0:  # the recorder's readers must have matched every publisher, or steps are lost
            topics = interfaces.recorded_topics(self.names)
            counts = self.recorder_matching.counts
            short += [f"recorder<-{t}" for t in topics if counts.get(t, 0) < 1]
        return short

    def wait_for_matching(self, deadline: float, timeout_name: str = "startup_timeout_s") -> None:
        """Wait until every writer and reader of this episode has matched its peers."""
        while True:
            short = self._unmatched()
            if not short:
                return
            if time.monotonic() >= deadline:
                raise StartupError(
                    "subscribers/publishers not matched within "
                    f"{self.p[timeout_name]:g} s: {', '.join(short)}"
                )
            self.spin_until(lambda: False, time.monotonic() + 0.02)

    # ------------------------------------------------------------------ reconfiguration
    def reconfigure(self, k: int, reason: str) -> None:
        """
        Pause before step k and re-assemble the arm the modules present form.

        Wait until they form a known arm, assemble it and start a new episode at step k from
        that arm's consistent initial state.
        """
        t = k * self.core.h
        modules = self.modules
        serial0 = modules.serial
        scheduled = reason == "scheduled"
        self.status(
            "paused",
            {"t": f"{t:.6f}", "reason": reason, "episode": len(self.episodes.episodes) - 1},
        )
        self.get_logger().info(
            f"paused at t = {t:.4f} s ({reason}): waiting for the modules to form an arm"
        )
        print(f"paused {t:.6f}", flush=True)  # the runner's cue for a scheduled change
        t0 = time.perf_counter()
        timeout = float(self.p["reconfigure_timeout_s"])
        settle = float(self.p["settle_s"])
        # arm_host: its module nodes' transitions for the change, done when it returns, so
        # the set of modules is final once their announcements are in: nothing to settle
        if scheduled and self.on_pause(t):
            settle = 0.0
        deadline = time.monotonic() + timeout

        def ready():
            if scheduled and modules.serial == serial0:
                return False
            return (
                time.monotonic() - modules.last_change >= settle
                and match_arrangement(modules.present(), self.catalogue) is not None
            )

        if not self.spin_until(ready, deadline):
            have = ", ".join(
                f"{n}@{a.get('index')} mount {a.get('mount')}"
                for n, a in sorted(modules.present().items())
            )
            raise ReconfigurationError(
                f"paused at t = {t:.4f} s: within {timeout:g} s the modules present "
                f"({have or 'none'}) formed none of the known arms "
                f"({', '.join(c.name for c in self.catalogue)})"
            )
        t_formed = time.perf_counter()
        layout = match_arrangement(modules.present(), self.catalogue)
        old = list(self.names)
        modules.forget_absent_lost()
        try:
            self.assemble(layout)
            self.prepare()
            t_plant = time.perf_counter()
            self.wait_for_matching(time.monotonic() + timeout, "reconfigure_timeout_s")
            t_matched = time.perf_counter()
        except ReconfigurationError:
            raise
        except StartupError as exc:  # mid-run: end the run as a failed re-assembly, recorded whole
            raise ReconfigurationError(f"paused at t = {t:.4f} s: {exc}") from None
        self.begin_episode(
            k,
            f"re-assembled as {self.cfg.name} ({', '.join(self.names)}; was {', '.join(old)}): "
            f"{reason}",
        )
        t_end = time.perf_counter()
        part = {
            "t": t,
            "wall_s": t_end - t0,
            "arm_formed_s": t_formed - t0,  # the modules' announcements (and settle_s)
            "plant_s": t_plant - t_formed,  # the new plant and its message layouts
            "matched_s": t_matched - t_plant,  # every writer and reader matched
            "episode_s": t_end - t_matched,  # the first chunks out and acknowledged
        }
        self.pauses_done.append(part)
        self.get_logger().info(
            f"re-assembled in {part['wall_s'] * 1e3:.0f} ms (arm formed "
            f"{part['arm_formed_s'] * 1e3:.0f}, plant {part['plant_s'] * 1e3:.0f}, matched "
            f"{part['matched_s'] * 1e3:.0f}, chunks acknowledged {part['episode_s'] * 1e3:.0f} ms)"
        )

    def take_module(self, name: str) -> None:
        """
        Take module ``name``'s node, as it is now, into the arm (an episode's start, a rejoin).

        Its instance is the one running, and the recorder's match of its command topic is
        watched anew, for the writer of a node restarted later.
        """
        self.modules.take(name)
        self.recorder_matching.watch(self.command_topic(name))

    def hold_state(self, i: int, u: float) -> None:
        """
        Send module i's states with the torque held in its place, ``effort = [u]`` (N m).

        From the next step until it rejoins (:meth:`release_state`) or the episode ends: a
        node that starts or is activated again can start its law from that torque (a bumpless
        start). It is the torque the plant applies: ``u`` within the motor's limit.
        """
        lim = self.core.plant.limit[i]
        self._state_layouts[i] = HeldState(self.names[i], min(max(u, -lim), lim))

    def release_state(self, i: int) -> None:
        """Send module i's states without a held torque again (it rejoined)."""
        self._state_layouts[i] = self._plain_layouts[i]

    # ------------------------------------------------ the stepping's interface (stepping_port)
    def record_loss(self, i: int, held_u: float) -> None:
        """
        Mark module i lost, as the stepper found it: its motor gets ``held_u`` (N m).

        The node now lost and its last command's stamp are noted (a restarted node rejoins
        with a later one), its states carry the held torque (:meth:`hold_state`), and its
        command topic is no longer counted, until it rejoins (:meth:`record_rejoin`).
        """
        name = self.names[i]
        self.modules.lost[name] = self.modules.answering(name)
        self.lost_stamp[name] = self.cmd_stamp[i]
        self.held_u[name] = held_u
        self.hold_state(i, held_u)
        self.modules.uncounted.add(self.command_topic(name))

    def record_rejoin(self, i: int) -> None:
        """Take lost module i back into the arm, its node as it is now (:meth:`take_module`)."""
        name = self.names[i]
        del self.modules.lost[name]
        self.take_module(name)
        self.release_state(i)

    def add_event(self, ev: PlantEvent) -> None:
        """Add an event of the run (run time): the stepper's losses, rejoins and overruns."""
        self.episodes.events.append(ev)

    def take_directly_counted(self) -> int:
        """
        Return :attr:`taken_directly` and start it again from 0.

        The executor events of the messages :meth:`spin_until` took directly since the last
        call: they are still queued, and the realtime stepper owes them executor turns.
        """
        n, self.taken_directly = self.taken_directly, 0
        return n

    def begin_episode(self, k: int, why: str) -> None:
        """Start an episode at step k with the arm just assembled and prepared."""
        ep = self.episodes.begin(k, self.cfg, self.names, self.core.period_ns, self.core.h, why)
        self._episode_serial = self.modules.serial
        self.modules.running = {}
        for n in self.names:
            self.take_module(n)
        self.publish_description()
        self.chunks = ReferenceChunks(
            self.ahead, self.names, self.total_steps - k, self.core.period_ns
        )
        self.ahead.ahead(min(2 * self.chunks.n, self.chunks.steps))
        self.send_chunks(0)
        if k > 0:  # a node kept from the episode before still holds its samples
            self._wait_acked(self.pub_ref, float(self.p["step_timeout_s"]))
        types = ", ".join(f"{n}:{m.type_name}" for n, m in zip(self.names, self.cfg.modules))
        self.get_logger().info(
            f"episode {ep['episode']} at t = {k * self.core.h:.4f} s: configuration "
            f"{self.cfg.name} ({types})"
        )
        self.status(
            "running",
            {
                "steps": self.total_steps,
                "mode": self.p["mode"],
                "episode": ep["episode"],
                "config": self.cfg.name,
            },
        )

    # ------------------------------------------------------------------ publishing
    def status(self, state: str, values: dict | None = None) -> None:
        """Publish the run's state on the latched ``/run_status``."""
        level = {"failed": DiagnosticStatus.ERROR, "degraded": DiagnosticStatus.WARN}
        s = DiagnosticStatus(
            level=level.get(state, DiagnosticStatus.OK),
            name=NODE_NAME,
            hardware_id=self.p.get("config", ""),
            message=state,
        )
        s.values = [KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()]
        self.pub_status.publish(s)

    def publish_description(self) -> None:
        """Publish the URDF of the arm just assembled on the latched ``/robot_description``."""
        self.pub_description.publish(String(data=urdf_from_config(self.cfg)))

    def count(self, topic: str, n: int = 1) -> None:
        """Count ``n`` messages sent on ``topic`` (``/run_status`` announces the counts)."""
        self.counts[topic] = self.counts.get(topic, 0) + n

    def publish_step(
        self, k_ns: int, meas, refs, ahead: bool = True, clock: bool = True
    ) -> None:
        """
        Publish step k's states and clock; then compute and send the reference ahead.

        The states go out serialized (:mod:`reconfig_insmc.ros.cdr`): one message per module.
        The reference chunks due go first only when step k's own sample has not gone out yet
        (an episode's first step); otherwise after the states (:meth:`send_ahead`), while the
        modules compute, or not at all if not ``ahead`` (the caller sends them later). Not
        ``clock``: the caller publishes the clock later (:meth:`publish_clock`).
        """
        k = k_ns // self.core.period_ns
        j = k - self.episodes.k0
        first = self.chunks.sent <= j
        if first:
            self.send_ahead(j)
        layouts, pubs = self._state_layouts, self.pub_state
        for i, m in enumerate(meas):
            pubs[i].publish(layouts[i].pack(k_ns, m.q, m.theta_m, m.dq, m.dtheta_m))
        for t in self._state_topics:
            self.count(t)
        if clock:  # after the states: a module's clock callback (its TimeSource) then comes
            self.publish_clock(k_ns)  # after its state's, not before
        if ahead and not first:
            self.send_ahead(j)

    def publish_clock(self, k_ns: int) -> bool:
        """Publish ``/clock`` = t_k if step k is one of ``clock_rate_hz``'s; return whether."""
        if (k_ns // self.core.period_ns) % self._clock_every:
            return False
        self.pub_clock.publish(self._clock.pack(k_ns))
        self.count(interfaces.CLOCK)
        return True

    def send_ahead(self, j: int) -> int:
        """
        Compute the reference up to two chunks past step j of the episode; send what is due.

        Return the number of chunk messages sent.
        """
        self.ahead.ahead(min(j + 2 * self.chunks.n, self.chunks.steps))
        if j % self.chunks.n == 0:
            return self.send_chunks(j)
        return 0

    def reference_in_spare_time(self, j: int) -> bool:
        """
        Compute the reference toward three chunks past step j, one knot interval of it.

        For the spare time before a tick: a row that starts a knot interval solves the IK (a
        few hundred microseconds); computed here ahead of :meth:`send_ahead`'s two chunks, it
        is not computed in a step. Return whether rows are left.
        """
        end = min(j + 3 * self.chunks.n, self.chunks.steps)
        self.ahead.ahead(end, intervals=1)
        return self.ahead.behind(end)

    def send_chunks(self, j: int) -> int:
        """Send every module the reference chunks due before step j; return how many went."""
        sent = 0
        for j0, j1 in self.chunks.due(j):
            for i in range(len(self.names)):
                self._send_chunk(i, j0, j1)
                sent += 1
        return sent

    def restart_reference(self, i: int, j: int) -> None:
        """Start module i's reference again at step j of the episode, and send it from there."""
        for j0, j1 in self.chunks.restart(i, j):
            self._send_chunk(i, j0, j1)

    def _send_chunk(self, i: int, j0: int, j1: int) -> None:
        """Publish module i's chunk of steps j0..j1-1 of this episode, and count it."""
        start_ns = self.episodes.k0 * self.core.period_ns
        self.pub_ref[i].publish(self.chunks.chunk(i, start_ns, j0, j1))
        self.count(self._ref_topics[i])

    def publish_outputs(self, k: int, k_ns: int, row: dict, later=None) -> None:
        """Publish step k's output topics (not read by the modules); ``later``: see Outputs."""
        self.outputs.publish(k, k_ns, row, lambda: self.plant_status(k, row), later)

    def plant_status(self, k: int, row: dict) -> tuple:
        """Return (level, message, values) of the plant's status on ``/diagnostics``."""
        lost = [n for n in self.names if n in self.modules.lost]
        values = {
            "sim_time_s": f"{k * self.core.h:.3f}",
            "episode": str(len(self.episodes.episodes) - 1),
            "episode_time_s": f"{row['t']:.3f}",
            "constraint_force_n": f"{row['lambda']:.4f}",
            "constraint_violation_m": f"{row['phi']:.3e}",
            "events": str(self.episodes.count()),
            "lost_modules": ",".join(lost),
            "mode": self.p["mode"],
        }
        if lost:
            return DiagnosticStatus.ERROR, f"running without {', '.join(lost)}", values
        return DiagnosticStatus.OK, "running", values

    def publish_event(self, ev: PlantEvent) -> None:
        """
        Publish one event of the run on ``/diagnostics`` (before the first plant: too).

        Before the first plant (a module refused at start-up) the topic may have no reader yet:
        ``/diagnostics`` is volatile, so the event would reach no recorder. It is then held
        until :meth:`send_held_events`, which the start of the run and a failed start call.
        """
        core = getattr(self, "core", None)
        if core is not None:
            self.outputs.publish_event(ev, core.period_ns, core.h)
        elif self.outputs.pub_diag.get_subscription_count() == 0:
            self._held_events.append(ev)
        else:
            self._publish_before_plant(ev)

    def _publish_before_plant(self, ev: PlantEvent) -> None:
        """Publish an event from before the first plant, its time on the layout's period."""
        h = self.layout.simulation.control_period
        self.outputs.publish_event(ev, int(round(h * 1e9)), h)

    def send_held_events(self, wait_s: float) -> None:
        """Publish the events held before a reader of ``/diagnostics`` matched (wait wait_s)."""
        if not self._held_events:
            return
        if wait_s > 0 and self.ex is not None and not self.stop:
            pub = self.outputs.pub_diag
            self.spin_until(lambda: pub.get_subscription_count() > 0, time.monotonic() + wait_s)
        held, self._held_events = self._held_events, []
        for ev in held:
            self._publish_before_plant(ev)

    # ------------------------------------------------------------------ the run
    def prepare(self) -> None:
        """Make a new plant (:class:`SimulationCore`) for ``self.cfg`` and its message layouts."""
        # rows kept from the step being applied on: sent ahead, and forgotten once applied
        self.core = SimulationCore(self.cfg, share_reference=True, forget_reference=True)
        self.ahead = ReferenceAhead(self.core)
        self.episodes.add_plant(self.core.plant.events)
        self._clock = cdr.clock_layout()
        self._plain_layouts = [
            cdr.joint_state_layout([n, n + "_motor"], 2, 2, 0) for n in self.names
        ]
        self._state_layouts = list(self._plain_layouts)
        self._state_topics = [interfaces.module_topics(n)["state"] for n in self.names]
        self._ref_topics = [interfaces.module_topics(n)["reference"] for n in self.names]
        h = self.cfg.simulation.control_period
        rate = float(self.p["clock_rate_hz"])
        self._clock_every = 1 if rate <= 0 else max(1, int(round(1.0 / (rate * h))))
        self.outputs.prepare(self.cfg, self.names)

    def run(self) -> dict:
        """Run every episode until the end, an abort or a failed re-assembly; return results."""
        h = self.core.h
        steps = self.total_steps
        t0 = time.perf_counter()
        result = {"aborted": None}
        k = 0
        paused = 0.0  # wall time spent re-assembling the arm
        while True:
            k, reason, aborted, stats = self.stepper.run(k, steps)
            result.update(stats)
            self.episodes.end(k)
            if aborted is not None:
                result["aborted"] = aborted.as_dict()
                break
            if k >= steps:
                break
            t_pause = time.perf_counter()
            try:
                self.reconfigure(k, reason)
                paused += time.perf_counter() - t_pause
            except ReconfigurationError as exc:
                present = ",".join(sorted(self.modules.present()))
                ev = PlantEvent(k * h, "reconfiguration_failed", present, str(exc))
                self.episodes.events.append(ev)
                self.episodes.flush()
                result["aborted"] = ev.as_dict()
                break
        self.episodes.flush()
        result["steps_done"] = k
        result["wall_time_s"] = time.perf_counter() - t0
        result["pause_wall_time_s"] = paused
        if self.pauses_done:  # JSON in /run_status: each re-assembly's pause and its parts (s)
            result["pauses"] = json.dumps(self.pauses_done)
        # realtime: neither the lead-in before an episode's first tick nor the wait for the
        # last commands after its last step is stepping
        stepping = result["wall_time_s"] - paused - result.get("off_schedule_wall_time_s", 0.0)
        result["steps_per_s"] = result["steps_done"] / max(stepping, 1e-9)
        return result

    def progress(self, k: int, steps: int, last: list) -> None:
        """Print a progress line for the runner, at most every 0.1 s."""
        self.k_now = k
        if self.p["progress"] and time.monotonic() - last[0] > 0.1:
            last[0] = time.monotonic()
            print(f"progress {k * self.core.h:.3f} {steps * self.core.h:.3f}", flush=True)

    def pause_due(self, k: int) -> str | None:
        """Say why the arm pauses before step k: a planned re-assembly, or modules came or went."""
        if self.pauses and k * self.core.h >= self.pauses[0] - 1e-9:
            while self.pauses and k * self.core.h >= self.pauses[0] - 1e-9:
                self.pauses.pop(0)
            return "scheduled"
        if self.modules.serial != self._episode_serial:
            return "modules changed"
        return None

    def _wait_acked(self, pubs, timeout_s: float) -> None:
        """
        Wait until the modules have a later episode's first chunks, before its first state.

        A module node kept across the re-assembly still holds samples of the episode before for
        the new one's first steps (sent two chunks ahead); the new chunk drops them. The chunks
        and the states travel on different topics, whose order of arrival DDS does not
        guarantee: a state that came first would be computed with the old sample. An episode
        at step 0 has no such samples, and a state that comes before its sample waits in the
        module for it; its wait is left out (each lasts until the writer's next heartbeat,
        2-3 s with one process per node).
        """
        for p in pubs:
            p.wait_for_all_acked(RclDuration(seconds=timeout_s))

    def flush_publishers(self, timeout_s: float) -> None:
        """
        Wait until every subscriber has acknowledged every message (reliable QoS).

        So no message of the run dies with this process.
        """
        end = time.monotonic() + timeout_s
        pubs = [self.pub_clock, *self.outputs.publishers().values(), self.outputs.pub_diag]
        pubs += [self.pub_status, self.pub_description]
        pubs += [p for io in self._module_io.values() for p in io]
        for p in pubs:
            left = max(0.0, end - time.monotonic())
            if not p.wait_for_all_acked(RclDuration(seconds=left)):
                self.get_logger().warning(
                    f"{p.topic_name}: not every message acknowledged within {timeout_s:g} s"
                )

    def finish(self, result: dict) -> None:
        """Publish the final ``/run_status``: results, events, episodes and message counts."""
        events = [e.as_dict() for e in self.episodes.all_events()]
        values = {
            "steps": result["steps_done"],
            "mode": self.p["mode"],
            "config": self.episodes.episodes[0]["config"],
            "events": json.dumps(events),
            "episodes": json.dumps(self.episodes.episodes),
        }
        values.update({k: v for k, v in result.items() if k not in ("steps_done", "aborted")})
        if result.get("aborted"):
            values["aborted"] = json.dumps(result["aborted"])
        uncounted = self.modules.uncounted
        values.update(
            {interfaces.COUNT_PREFIX + t: c for t, c in self.counts.items() if t not in uncounted}
        )
        values["controllers"] = json.dumps(self.controllers)
        values["lost_modules"] = ",".join(sorted(self.modules.lost))
        lost = self.episodes.lost_intervals()
        values["lost"] = json.dumps(lost)
        self.status(final_state(result, lost), values)

    # ------------------------------------------------------------------ the process
    def run_process(self, stop: list, executor=None) -> int:
        """
        Start up, run and finish (the node's whole life); return the exit code.

        ``executor``: one that already holds the other nodes of this process (``arm_host``);
        they are then spun with this node, in this thread. None: a new one, for this node.
        """
        self.stop = stop
        self.ex = executor if executor is not None else rc.events_executor()
        self.shares_executor = executor is not None
        self.ex.add_node(self)
        deadline = time.monotonic() + float(self.p["startup_timeout_s"])
        self.wait_for_modules(deadline)
        self.prepare()
        self.wait_for_matching(deadline)
        self.send_held_events(0.0)  # the recorder has matched by now, if there is one
        duration = float(self.p["duration_s"]) or self.cfg.simulation.duration
        self.total_steps = int(round(duration / self.core.h))
        self.get_logger().info(f"mode {self.p['mode']}, {duration:g} s")
        self.begin_episode(0, "start")
        # what start-up made stays: the collector no longer walks it (its full passes were
        # the longest stalls of a realtime step)
        gc.collect()
        gc.freeze()
        result = self.run()
        self.finish(result)
        extra = ""
        if "overruns" in result:
            extra = (
                f" (realtime: latency p50 {result['latency_p50_us']:.0f} us, p99 "
                f"{result['latency_p99_us']:.0f} us, {result['missed_deadlines']} missed "
                f"deadlines, {result['overruns']} overruns)"
            )
        self.get_logger().info(
            f"finished {result['steps_done']} steps at {result['steps_per_s']:.0f} steps/s{extra}"
        )
        code = rc.EXIT_OK
        a = result.get("aborted")
        if a:
            print(
                f"{NODE_NAME}: error: simulation aborted: {a['kind']} ({a['module']}) at "
                f"t = {a['t']:.4f} s: {a['detail']}",
                file=sys.stderr,
            )
            code = rc.EXIT_FAILED
        elif final_state(result, self.episodes.lost_intervals()) == "degraded":
            for g in self.episodes.lost_intervals():
                if _open(g):
                    print(
                        f"{NODE_NAME}: warning: degraded: module {g['module']} lost at "
                        f"t = {g['t_lost']:.4f} s and not rejoined",
                        file=sys.stderr,
                    )
            code = rc.EXIT_DEGRADED
        self.flush_publishers(timeout_s=10.0)  # every message acknowledged before we exit
        return code

    def on_usage_error(self, exc: Exception) -> None:
        """Tell ``/run_status`` that the run cannot start, and let the message go out."""
        self.send_held_events(2.0)  # a refusal at start-up: into the recording too
        self.status("failed", {"error": str(exc)})
        if self.ex is not None and not self.stop:
            self.spin_until(lambda: False, time.monotonic() + 0.2)

    def close_process(self, code: int) -> int:
        """Shut the executor down; return ``code``."""
        if self.ex is not None and not self.shares_executor:
            self.ex.shutdown(timeout_sec=1.0)
        return code


class HeldState:
    """The layout of a module's state while the simulator holds its torque: effort = [u]."""

    def __init__(self, name: str, u: float):
        self.layout = cdr.joint_state_layout([name, name + "_motor"], 2, 2, 1)
        self.u = float(u)

    def pack(self, k_ns: int, q: float, theta_m: float, dq: float, dtheta_m: float) -> bytes:
        """Return the state's bytes, its effort the held torque (N m, motor side)."""
        return self.layout.pack(k_ns, q, theta_m, dq, dtheta_m, self.u)


def final_state(result: dict, lost: list[dict]) -> str:
    """
    Return the run's last ``/run_status``: ``failed``, ``degraded`` or ``finished``.

    ``failed``: the run stopped early (``result["aborted"]``); ``degraded``: it ran every step,
    but a module lost on the way never rejoined, and no re-assembly took it off the arm
    (``lost``: :meth:`Episodes.lost_intervals`).
    """
    if result.get("aborted"):
        return "failed"
    return "degraded" if any(_open(g) for g in lost) else "finished"


def _open(loss: dict) -> bool:
    """Tell whether a loss of :meth:`Episodes.lost_intervals` lasted to the end of the run."""
    return loss["t_rejoined"] is None and loss.get("t_left") is None


def main(args=None) -> int:
    """Run the simulator (``--ros-args`` in ``args``); return the exit code."""
    errors = (StartupError, ConfigError)
    return rc.run_node(NODE_NAME, PlantSimulator, args, errors, rc.EXIT_INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
