"""
``module_controller``: one joint module's decentralized loop, with any installed law.

Runs in the module's namespace (``-r __ns:=/joint1``) and subscribes only to its own relative
topics ``state`` and ``reference`` (plus ``/clock``, through ``use_sim_time``). The reference
comes ahead in chunks (one sample per step, for the step at ``header.stamp +
time_from_start``); for every state stamped t_k it calls the core controller's ``step`` with
that state and the sample of the same stamp, and publishes ``command`` with the stamp echoed.
States and commands travel serialized (:mod:`reconfig_insmc.ros.cdr`). It announces itself on
the latched ``/modules`` topic and sends a heartbeat on ``/diagnostics`` every second.
Interface: docs/interfaces.md.

    module_controller --ros-args -r __ns:=/joint1 -r __node:=controller --params-file joint1.yaml

Episodes: a sample's ``time_from_start`` is the task time since the start of the current
episode. A sample whose ``time_from_start`` is not after the last one starts a new episode
(the simulator re-assembled the arm): the controller is rebuilt from its parameters, so its
integral states start again from the error at the first step of the episode.

Managed node: a ``rclpy.lifecycle.LifecycleNode`` (configure, activate, deactivate, cleanup,
shutdown through ``~/change_state``; docs/interfaces.md, "Managed module nodes"). With the
``autostart`` parameter (default true) the process configures and activates it at start.

Leaving: on SIGINT or SIGTERM the node shuts down: it publishes a last announcement with
message ``leaving`` (the simulator takes the module out of the arm and re-assembles it), then
exits 0.

Why one file of this length: it is one lifecycle node, its transitions, its callbacks and the
state they share; the law itself is the core's (:mod:`reconfig_insmc.core.law`).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from reconfig_insmc.core import interfaces
from reconfig_insmc.ros import cdr
from reconfig_insmc.ros import common as rc
from reconfig_insmc.core.law import (
    JointReference,
    LawFailure,
    MeasurementError,
    ModuleMeasurement,
    checked_torque,
)
from reconfig_insmc.core.module_params import (
    ParameterError,
    controller_from_parameters,
    law_parameters,
    mounting,
    parameter_defaults,
)
from reconfig_insmc.core.step_clock import StepClock, wall_clock

NODE_NAME = "module_controller"
ANNOUNCED = "module announcement"  #: message of an announcement of a module that is running
INACTIVE = interfaces.INACTIVE  #: message of an announcement of a module deactivated
VERSION_KEY = interfaces.INTERFACE_VERSION_KEY  #: the announcement's interface version


def _describe(name: str) -> str:
    if name.startswith("nominal."):
        return f"nominal model: {name[len('nominal.'):]} (the unit ends the name)"
    return _DESCRIPTIONS[name]


_DESCRIPTIONS = {
    "module": "module name; empty: the last part of the node's namespace",
    "type": "module type from the catalogue (config/modules), announced to the simulator",
    "index": "the module's place in the chain, 0 at the base",
    "controller": "the law this module runs: an installed one (reconfig-insmc controllers)",
    "control_period_s": "control period h (s)",
    "mount.xyz_m": "mounting in the previous flange frame: translation (m)",
    "mount.rpy_rad": "mounting in the previous flange frame: roll, pitch, yaw (rad)",
    "announce": "announce the module on the latched /modules topic",
    "heartbeat_rate_hz": "status on /diagnostics per second of wall time (0: none)",
    interfaces.AUTOSTART: "configure and activate the node at start (false: wait for "
    "~/change_state)",
}


def _typed(default):
    """Return the parameter type of a NaN placeholder, or the default itself."""
    if isinstance(default, float) and math.isnan(default):
        return Parameter.Type.DOUBLE
    if isinstance(default, list) and default and all(isinstance(x, float) for x in default):
        return Parameter.Type.DOUBLE_ARRAY
    if default == -1:
        return Parameter.Type.INTEGER
    return default


def node_parameters() -> dict:
    """
    Return every parameter of the node (name -> ``common.Param``).

    Those without a default are given by the --params-file the runner writes
    (reconfig_insmc.core.module_params.module_parameters); the gains of every installed law come
    from its declaration, with its bounds as the descriptor's range.
    """
    laws = law_parameters()
    spec = {
        name: rc.Param(
            _typed(default),
            _describe(name),
            range=(1e-6, 1.0) if name == "control_period_s" else None,
        )
        for name, default in parameter_defaults().items()
        if name not in laws
    }
    spec.update(
        {
            name: rc.Param(
                p.ros_default(),
                f"{p.description} ({p.unit}; {p.bounds_text()})",
                read_only=p.read_only,
                range=p.ros_range(),
            )
            for name, p in laws.items()
        }
    )
    spec[interfaces.AUTOSTART] = rc.Param(True, _DESCRIPTIONS[interfaces.AUTOSTART])
    spec["heartbeat_rate_hz"] = rc.Param(
        1.0, _DESCRIPTIONS["heartbeat_rate_hz"], range=(0.0, 100.0)
    )
    spec["realtime_priority"] = rc.Param(
        0,
        "SCHED_FIFO priority and locked memory for this process (1-99; 0: normal scheduling); "
        "where not permitted, a warning says so and the module runs normally",
        range=(0, 99),
    )
    return spec


class ModuleController(LifecycleNode):
    """
    The module node: a thin shell around the core's law (``controller`` names it).

    A managed (lifecycle) node (docs/interfaces.md, "Managed module nodes"): ``configure``
    validates the parameters and builds the law and the node's topics, ``activate`` announces
    the module and joins the arm (a new ``instance``: the simulator takes it through its rejoin
    check), ``deactivate`` announces it ``inactive`` and stops answering (the simulator holds
    its torque), ``cleanup`` and ``shutdown`` announce ``leaving`` and release the topics.
    With ``autostart`` (the default) the process configures and activates it at start.
    """

    def __init__(self, **node_kwargs):
        """
        Make the node and declare its parameters; ``node_kwargs`` go to ``rclpy.node.Node``.

        ``cli_args`` and ``use_global_arguments=False`` give each node of a shared process
        (``arm_host``) its own ``--ros-args``. The node is unconfigured: :meth:`start` (or
        ``~/change_state``) configures and activates it.
        """
        super().__init__(
            "controller",
            parameter_overrides=[Parameter("use_sim_time", value=True)],
            **node_kwargs,
        )
        self._declared = rc.declare_parameters(self, node_parameters(), ParameterError)
        self.module = self._declared["module"] or self.get_namespace().strip("/").split("/")[-1]
        self.configure_error: ParameterError | None = None  # why the last configure failed
        self.activate_error = ""  # why the last activate failed
        self.active = False  # answering states (the lifecycle state ``active``)
        self.instance = ""  # one per activation: the simulator tells a rejoin by it
        self.held_torque: float | None = None  # see on_state
        self._held_ns = -1
        self._timers: list = []
        self._starting = False

    # ------------------------------------------------------------------ lifecycle
    def start(self, force: bool = False) -> None:
        """Configure and activate the node (``autostart``, or ``force``); raise its error."""
        if not (force or self._declared[interfaces.AUTOSTART]):
            return
        self._starting = True  # its error is the process's one line, not a log line too
        try:
            ok = self.trigger_configure() == TransitionCallbackReturn.SUCCESS
        finally:
            self._starting = False
        if not ok:
            raise self.configure_error or ParameterError("configure failed")
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            why = f": {self.activate_error}" if self.activate_error else ""
            raise ParameterError(f"module {self.module}: activate failed{why}")

    def on_configure(self, state) -> TransitionCallbackReturn:
        """Validate the parameters, build the law, and make the topics and the timers."""
        try:
            self._configure()
        except ParameterError as exc:
            self.configure_error = exc
            if not self._starting:  # asked through ~/change_state: the operator's log line
                self.get_logger().error(f"configure: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.configure_error = None
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        params = dict(self._declared)
        if not self.module:
            raise ParameterError("parameter 'module' is empty and the node has no namespace")
        params["module"] = self.module
        self.params = params
        self.controller = controller_from_parameters(params)
        self._needs_reset = True  # the law is reset at the first step of each episode
        self.failure = ""  # why the law failed (the module then sends no more commands)
        self._overrun = 0  # steps slower than the control period (processor time)
        self._step_clock = StepClock(self.controller.h)
        self.mount = mounting(params)
        self._last_tau_ns = -1
        self._fresh = False  # the law starts afresh at the next step (activated again)
        self.episodes = 0
        self.torque_limit = float(params["nominal.torque_limit_nm"])
        self.kind = params["controller"]
        if params["index"] is None or params["index"] < 0:
            raise ParameterError(f"parameter 'index' must be >= 0 (got {params['index']!r})")
        self.index = int(params["index"])
        self.type_name = params["type"]
        self.gamma = float(params["nominal.gear_ratio"])
        self._states: dict[int, ModuleMeasurement] = {}  # states waiting for their reference
        #: sample time (ns) -> (task time ns, y_r, dy_r, d2y_r); a JointReference is made when
        #: the sample is used, not for every sample of a chunk at its arrival
        self._refs: dict[int, tuple] = {}
        self._episode_start = -1  # header.stamp of the current reference chunks (ns)
        self._last_k_ns = -1
        self._last_u = math.nan
        self._last_level = DiagnosticStatus.OK
        self._last_text = ""
        self._command = cdr.joint_state_layout([self.module + "_motor"], 0, 0, 1)
        self.pub_command = self.create_publisher(JointState, interfaces.COMMAND, rc.STEP_QOS)
        #: this command writer, named in the announcement: a node activated again keeps it,
        #: so the simulator knows the recorder's reader still has it
        self.writer = f"{os.getpid()}-{time.time_ns()}"
        self.pub_diag = self.create_publisher(DiagnosticArray, interfaces.DIAGNOSTICS, rc.STEP_QOS)
        if getattr(self, "sub_state", None) is None:  # kept across a cleanup (_release)
            self.sub_state = self.create_subscription(
                JointState, interfaces.STATE, self.on_state, rc.STEP_QOS, raw=True
            )
            self.sub_reference = self.create_subscription(
                JointTrajectory, interfaces.REFERENCE, self.on_reference, rc.STEP_QOS, raw=True
            )
        self.pub_announce = self.create_publisher(
            DiagnosticStatus, interfaces.MODULES, rc.LATCHED_QOS
        )
        self._events_sent = 0
        self._matched = (0, 0, 0)  # command readers, state writers, reference writers matched
        rc.realtime_scheduling(self, params["realtime_priority"])
        self._announce_on = bool(params["announce"])
        self._state_text = INACTIVE
        # the periodic work, on the steady clock: it goes on while the sim clock is paused
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timers = [self.create_timer(0.1, self.check_matched, clock=steady)]
        if params["heartbeat_rate_hz"]:
            self._timers.append(
                self.create_timer(1.0 / params["heartbeat_rate_hz"], self.heartbeat, clock=steady)
            )

    def on_activate(self, state) -> TransitionCallbackReturn:
        """Activate (:meth:`_activate`); a failure is kept in ``activate_error`` and logged."""
        try:
            return self._activate()
        except Exception as exc:  # rclpy would turn it into ERROR without a word
            self.activate_error = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"activate: {self.activate_error}")
            return TransitionCallbackReturn.FAILURE

    def _activate(self) -> TransitionCallbackReturn:
        """
        Join the arm: announce the module as a new instance, and answer states from now on.

        The simulator takes a node activated again (or restarted) through its rejoin check:
        its reference starts again at the step it rejoins at (or the next), where the law
        starts afresh (:meth:`new_episode`), from the measured state and the torque the
        simulator held for the module (:attr:`held_torque`).
        """
        self.instance = f"{os.getpid()}-{time.time_ns()}"
        self._states = {}
        self._fresh = self.episodes > 0 or self._last_k_ns >= 0  # activated again: start afresh
        self.active = True
        self._state_text = ANNOUNCED
        if self._announce_on:
            self.announce()
        if self._declared["heartbeat_rate_hz"]:
            self.heartbeat()
        self.get_logger().info(
            f"module {self.module} (type {self.type_name}, index {self.index}) active: "
            f"{self.kind.upper()} at {1.0 / self.controller.h:g} Hz"
        )
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """
        Leave the arm's loop: announce ``inactive`` and answer no more states.

        It drops the reference samples it holds and takes no more until it is active again: the
        simulator starts its reference again when it rejoins, and a sample kept from before
        could be used for the rejoin's first step (its state can come before the new chunk).
        """
        self.active = False
        self._refs, self._states = {}, {}
        self._state_text = INACTIVE
        if self._announce_on:
            self.announce(INACTIVE)
        self.get_logger().info(
            f"module {self.module} inactive: the simulator holds its torque"
        )
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Take the module off the arm (``leaving``) and release its publishers and timers."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """As cleanup, from any state: the module leaves the arm."""
        self.active = False
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        if getattr(self, "pub_announce", None) is None:
            return  # never configured
        self.leave()
        for t in self._timers:
            self.destroy_timer(t)
        self._timers = []
        # the subscriptions stay until the node is destroyed (their callbacks do nothing now):
        # in arm_host the simulator's thread takes the state subscription itself
        for pub in (self.pub_command, self.pub_diag, self.pub_announce):
            self.destroy_publisher(pub)
        self.pub_announce = None

    def announce(self, message: str = ANNOUNCED) -> None:
        """
        Announce the module on the latched ``/modules``.

        Who this module is, where it is mounted, and every parameter it runs with
        (``param:<name>``, JSON), so a recording holds them.
        """
        s = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name=self.module,
            hardware_id=self.type_name,
            message=message,
        )
        s.values = [
            KeyValue(key=VERSION_KEY, value=str(interfaces.INTERFACE_VERSION)),
            KeyValue(key="index", value=str(self.index)),
            KeyValue(key="type", value=self.type_name),
            KeyValue(key="controller", value=self.kind),
            KeyValue(key="node", value=self.get_fully_qualified_name()),
            KeyValue(
                key="mount",
                value=json.dumps({"xyz_m": list(self.mount[0]), "rpy_rad": list(self.mount[1])}),
            ),
            KeyValue(key="instance", value=self.instance),
            KeyValue(key="failure", value=self.failure),
            KeyValue(key="writer", value=self.writer),
            KeyValue(key="command_subscribers", value=str(self._matched[0])),
            KeyValue(key="state_publishers", value=str(self._matched[1])),
            KeyValue(key="reference_publishers", value=str(self._matched[2])),
        ]
        s.values += [
            KeyValue(key=interfaces.PARAM_PREFIX + k, value=json.dumps(v))
            for k, v in self.params.items()
        ]
        self.pub_announce.publish(s)

    def check_matched(self) -> None:
        """
        Announce again when the peers matched by ``command``, ``state`` or ``reference`` change.

        A reader can match a writer before the writer matches the reader, and what is published
        in between is lost to that reader (or comes only with the writer's next heartbeat), so
        the simulator waits until every module reports its own side of the matching.
        """
        if self.pub_announce is None:
            return  # released (cleanup, shutdown): a timer event still queued
        n = (
            self.pub_command.get_subscription_count(),
            self.sub_state.get_publisher_count(),
            self.sub_reference.get_publisher_count(),
        )
        if n != self._matched:
            self._matched = n
            if self._announce_on and self.instance:  # announced since its first activation
                self.announce(self._state_text)

    def leave(self, timeout_s: float = 1.0) -> None:
        """Tell the simulator this module is being taken off the arm, and wait until it heard."""
        self.pub_command.wait_for_all_acked(Duration(seconds=timeout_s))
        self.announce(interfaces.LEAVING)
        self.pub_announce.wait_for_all_acked(Duration(seconds=timeout_s))

    # ------------------------------------------------------------------ callbacks
    def on_state(self, data: bytes) -> None:
        """Take step k's state (serialized); compute once step k's reference sample is here."""
        if not self.active:
            return  # inactive: the simulator holds the module's torque
        try:
            k, pos, vel, held = cdr.decode_joint_state(data)
        except cdr.CdrError as exc:
            self.warn(f"refused a state: {exc}", level=DiagnosticStatus.ERROR)
            return
        if held:  # the torque the simulator holds in the module's place (N m, motor side)
            self.held_torque, self._held_ns = held[0], k
        if len(pos) != 2 or len(vel) != 2:
            self.warn(
                f"refused step at {k * 1e-9:.4f} s: state must carry 2 positions and 2 "
                f"velocities (link, motor), got {len(pos)} and {len(vel)}",
                level=DiagnosticStatus.ERROR,
            )
            return
        meas = ModuleMeasurement(pos[0], vel[0], pos[1], vel[1])
        ref = self._refs.pop(k, None)
        if ref is None:
            self._states[k] = meas
        else:
            self.compute(k, meas, *ref)

    def on_reference(self, data: bytes) -> None:
        """
        Take a chunk of reference samples (serialized; docs/interfaces.md, "Reference").

        ``header.stamp`` is the start of the episode the chunk belongs to; sample j is for the
        step at ``header.stamp + points[j].time_from_start``. A chunk of a later episode drops
        the samples of the earlier one from its start on; a chunk of an earlier one is stale.
        """
        if not self.active:
            return  # inactive (or released): its reference starts again when it rejoins
        try:
            start, _, points = cdr.decode_joint_trajectory(data)
        except cdr.CdrError as exc:
            self.warn(f"refused a reference chunk: {exc}", level=DiagnosticStatus.ERROR)
            return
        if start < self._episode_start:
            return  # sent ahead before the arm was re-assembled: superseded
        if any(len(p) != 1 or len(v) != 1 or len(a) != 1 for p, v, a, _, _ in points):
            self.warn(
                "refused a reference chunk: every point must carry one position, velocity "
                f"and acceleration (chunk of the episode starting at {start * 1e-9:.4f} s)",
                level=DiagnosticStatus.ERROR,
            )
            return
        if start > self._episode_start:
            self._refs = {t: v for t, v in self._refs.items() if t < start}
            self._episode_start = start
        self._refs.update({start + tau: (tau, p[0], v[0], a[0]) for p, v, a, _, tau in points})
        for k in sorted(t for t in self._states if t in self._refs):
            self.compute(k, self._states.pop(k), *self._refs.pop(k))

    def compute(
        self, k_ns: int, meas: ModuleMeasurement, tau_ns: int, y: float, dy: float, d2y: float
    ) -> None:
        """Compute and publish the command of step k (eq. 29 for INSMC), stamped t_k."""
        if k_ns <= self._last_k_ns:
            self.warn(
                f"ignored a state stamped {k_ns} ns: not after the last step "
                f"({self._last_k_ns} ns)"
            )
            return
        if self.failure:
            return  # the law failed: the module is lost to the arm, its reason announced
        ref, t = JointReference(y, dy, d2y), k_ns * 1e-9
        if tau_ns <= self._last_tau_ns or self._fresh:
            self._fresh = False
            self.new_episode(k_ns)
        law = self.controller
        try:
            if self._needs_reset:  # bumpless after a hold: the held torque (docs/controllers.md)
                law.reset(meas, ref, t, self._held_at(k_ns))
                self._needs_reset = False
            self._step_clock.tick()
            w0 = wall_clock()
            u = law.step(meas, ref, t)
            took = self._step_clock.overran(w0, wall_clock())
            u = checked_torque(self.kind, u)
        except MeasurementError as exc:
            self.warn(f"refused step at {k_ns * 1e-9:.4f} s: {exc}", level=DiagnosticStatus.ERROR)
            return
        except LawFailure as exc:
            self.law_failed(t, exc.problem)
            return
        except Exception as exc:  # a law is the user's code: its failure is an event
            self.law_failed(t, f"{type(exc).__name__}: {exc}")
            return
        if took is not None:
            self._overrun += 1
            if self._overrun == 1:
                self.warn(
                    f"controller_overrun at {t:.4f} s: law {self.kind!r}: a step took "
                    f"{took * 1e3:.3g} ms of processor time, longer than the control period "
                    f"({law.h * 1e3:g} ms)"
                )
        if not (math.isfinite(u) and abs(u) <= self.torque_limit):
            # the core clips to the limit; this guard keeps a defect of it off the motor
            self.warn(
                f"refused to publish the command {u!r} N m at {k_ns * 1e-9:.4f} s: not finite or "
                f"beyond the torque limit {self.torque_limit:g} N m",
                level=DiagnosticStatus.ERROR,
            )
            return
        self._last_k_ns = k_ns
        self._last_tau_ns = tau_ns
        self.pub_command.publish(self._command.pack(k_ns, u))
        self._last_u = u
        ev = self.controller.events
        while self._events_sent < len(ev):
            e = ev[self._events_sent]
            self._events_sent += 1
            self.warn(f"{e.kind} at {e.t:.4f} s: {e.detail}")
        # drop the states and samples of steps that are past
        if len(self._states) > 100 or len(self._refs) > 4 * interfaces.REFERENCE_CHUNK_STEPS:
            self._states = {t: m for t, m in self._states.items() if t > k_ns}
            self._refs = {t: v for t, v in self._refs.items() if t > k_ns}

    def law_failed(self, t: float, problem: str) -> None:
        """
        Stop commanding and say why: the law raised or returned no usable torque at t (s).

        The event ``controller_failed`` goes to ``/diagnostics`` and into the announcement's
        ``failure`` value; the simulator finds the module lost (no command) with that reason.
        """
        self.failure = f"controller_failed at {t:.4f} s: law {self.kind!r}: {problem}"
        self.warn(self.failure, level=DiagnosticStatus.ERROR)
        if self._announce_on:
            self.announce()

    def _held_at(self, k_ns: int) -> float | None:
        """
        Return the torque (N m) the simulator held for the module, if recent, else None.

        The ``effort`` of its last state that carried one, within the last ``HELD_FOR_STEPS``
        steps: what a law restarted after a hold (a rejoin) starts from, bumplessly.
        """
        held = self.held_torque
        if held is not None and k_ns - self._held_ns > HELD_FOR_STEPS * self._period_ns():
            return None  # from a hold long past
        return held

    def new_episode(self, k_ns: int) -> None:
        """
        Start a new episode (arm re-assembled, or the module rejoined): a fresh controller.

        It is reset at the episode's first step, from the measured state, the reference sample
        and (after a hold) the held torque (:meth:`_held_at`): its integral states start from
        the error it finds, z1(0) = -e1(0) (eq. 8), and its first command is the held torque.
        """
        self.controller = controller_from_parameters(self.params)
        self._needs_reset = True
        held = self._held_at(k_ns)
        self._events_sent = 0
        self.episodes += 1
        self.get_logger().info(
            f"new episode at {k_ns * 1e-9:.4f} s: controller reset"
            + (f" (held torque {held:.6g} N m)" if held is not None else "")
        )

    def _period_ns(self) -> int:
        return int(round(self.controller.h * 1e9))

    def warn(self, text: str, level=DiagnosticStatus.WARN) -> None:
        """Log ``text`` and publish it as an event on ``/diagnostics`` at once."""
        self.get_logger().warning(text)
        if level >= self._last_level:
            self._last_level, self._last_text = level, text
        self._publish_status(level, text)

    def heartbeat(self) -> None:
        """
        Publish the module's status on ``/diagnostics`` (each second, for diagnostic_aggregator).

        Level: the worst of the events since the last heartbeat (OK if none), with the last of
        them as message; values: the last command, its step, the episode, the controller.
        """
        if self.pub_announce is None:
            return  # released (cleanup, shutdown): a timer event still queued
        level, text = self._last_level, self._last_text or "running"
        self._last_level, self._last_text = DiagnosticStatus.OK, ""
        k = self._last_k_ns
        self._publish_status(
            level,
            text,
            {
                "last_command_nm": repr(self._last_u),
                "last_step_s": f"{k * 1e-9:.6f}" if k >= 0 else "none",
                "episode": str(self.episodes),
                "controller": self.kind,
                "type": self.type_name,
                "index": str(self.index),
            },
        )

    def _publish_status(self, level, text: str, values: dict | None = None) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        s = DiagnosticStatus(
            level=level, name=f"{self.module}/controller", hardware_id=self.type_name, message=text
        )
        s.values = [KeyValue(key=k, value=v) for k, v in (values or {}).items()]
        arr.status = [s]
        self.pub_diag.publish(arr)

    def run_process(self, stop: list) -> int:
        """
        Start (``autostart``), take states and references until a signal; return exit code 0.

        At a signal the node shuts down: it leaves the arm (:meth:`on_shutdown`).
        """
        self.start()
        executor = rc.events_executor()
        executor.add_node(self)
        # spin_once in a loop, not spin(): rclpy 7.1.6's EventsExecutor.spin() delivers no
        # callbacks to a node with use_sim_time (seen here); spin_once does.
        while rclpy.ok() and not stop and not interfaces.supervisor_gone():
            executor.spin_once(timeout_sec=0.1)
        executor.remove_node(self)
        executor.shutdown(timeout_sec=1.0)
        if stop:
            self.get_logger().info(f"{stop[0]}: module {self.module} leaves the arm")
            self.trigger_shutdown()
        return rc.EXIT_OK


#: a held torque counts for a new episode this many steps after the state that carried it
HELD_FOR_STEPS = 1000


def main(args=None) -> int:
    """Run one module node (``--ros-args`` in ``args``); return the exit code."""
    return rc.run_node(NODE_NAME, ModuleController, args, (ParameterError,))


if __name__ == "__main__":
    sys.exit(main())
