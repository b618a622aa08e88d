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

Leaving: on SIGINT or SIGTERM the node publishes a last announcement with message ``leaving``
(the simulator takes the module out of the arm and re-assembles it), then exits 0.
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
from rclpy.node import Node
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

NODE_NAME = "module_controller"
ANNOUNCED = "module announcement"  #: message of an announcement of a module that is running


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


class ModuleController(Node):
    """The module node: a thin shell around the core's law (``controller`` names it)."""

    def __init__(self, **node_kwargs):
        """
        Make the node; ``node_kwargs`` go to ``rclpy.node.Node``.

        ``cli_args`` and ``use_global_arguments=False`` give each node of a shared process
        (``arm_host``) its own ``--ros-args``.
        """
        super().__init__(
            "controller",
            parameter_overrides=[Parameter("use_sim_time", value=True)],
            **node_kwargs,
        )
        params = rc.declare_parameters(self, node_parameters(), ParameterError)
        self.module = params["module"] or self.get_namespace().strip("/").split("/")[-1]
        if not self.module:
            raise ParameterError("parameter 'module' is empty and the node has no namespace")
        params["module"] = self.module
        self.params = params
        self.controller = controller_from_parameters(params)
        self._needs_reset = True  # the law is reset at the first step of each episode
        self.failure = ""  # why the law failed (the module then sends no more commands)
        self._overrun = 0  # steps slower than the control period (processor time)
        self.mount = mounting(params)
        self.instance = f"{os.getpid()}-{time.time_ns()}"
        self._last_tau_ns = -1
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
        self.pub_diag = self.create_publisher(DiagnosticArray, interfaces.DIAGNOSTICS, rc.STEP_QOS)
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
        if self._announce_on:
            self.announce()
        # the periodic work, on the steady clock: it goes on while the sim clock is paused
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self.check_matched, clock=steady)
        if params["heartbeat_rate_hz"]:
            self.heartbeat()
            self.create_timer(1.0 / params["heartbeat_rate_hz"], self.heartbeat, clock=steady)
        self.get_logger().info(
            f"module {self.module} (type {self.type_name}, index {self.index}) running "
            f"{self.kind.upper()} at {1.0 / self.controller.h:g} Hz"
        )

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
        n = (
            self.pub_command.get_subscription_count(),
            self.sub_state.get_publisher_count(),
            self.sub_reference.get_publisher_count(),
        )
        if n != self._matched:
            self._matched = n
            if self._announce_on:
                self.announce()

    def leave(self, timeout_s: float = 1.0) -> None:
        """Tell the simulator this module is being taken off the arm, and wait until it heard."""
        from rclpy.duration import Duration

        self.pub_command.wait_for_all_acked(Duration(seconds=timeout_s))
        self.announce(interfaces.LEAVING)
        self.pub_announce.wait_for_all_acked(Duration(seconds=timeout_s))

    # ------------------------------------------------------------------ callbacks
    def on_state(self, data: bytes) -> None:
        """Take step k's state (serialized); compute once step k's reference sample is here."""
        try:
            k, pos, vel, _ = cdr.decode_joint_state(data)
        except cdr.CdrError as exc:
            self.warn(f"refused a state: {exc}", level=DiagnosticStatus.ERROR)
            return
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
        if tau_ns <= self._last_tau_ns:
            self.new_episode(k_ns)
        ref, t = JointReference(y, dy, d2y), k_ns * 1e-9
        law = self.controller
        try:
            if self._needs_reset:
                law.reset(meas, ref, t)
                self._needs_reset = False
            c0 = time.thread_time()
            u = law.step(meas, ref, t)
            took = time.thread_time() - c0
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
        if took > law.h:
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

    def new_episode(self, k_ns: int) -> None:
        """Start a new episode (arm re-assembled): a fresh controller, z1(0) = -e1(0) (eq. 8)."""
        self.controller = controller_from_parameters(self.params)
        self._needs_reset = True
        self._events_sent = 0
        self.episodes += 1
        self.get_logger().info(f"new episode at {k_ns * 1e-9:.4f} s: controller reset")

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
        """Take states and references until a signal, then leave the arm; return exit code 0."""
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
            self.leave()
        return rc.EXIT_OK


def main(args=None) -> int:
    """Run one module node (``--ros-args`` in ``args``); return the exit code."""
    return rc.run_node(NODE_NAME, ModuleController, args, (ParameterError,))


if __name__ == "__main__":
    sys.exit(main())
