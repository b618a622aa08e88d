"""
``arm_host``: the nodes of one run in one process, spun by one thread.

What a ROS 2 component container does for C++ nodes: the simulator, every module controller
and the recorder stay separate nodes, each with its own name, namespace, parameters and
topics, as when they run as processes (a module still sees only its own topics), but they
share one process, one DDS participant and one thread. Messages between them are delivered
in-process (Fast DDS intra-process delivery), and a step costs no context switch between
processes. The simulator and the modules share one executor; a realtime step takes the
modules' states itself (each module node's ``state`` subscription, handed to the simulator
as ``local_state_subs``, taken with rcl's take), so that a module computes as soon as its
state is published, not at the executor's turn for it. No executor spins the recorder
while the simulator runs: in the time a step leaves to spare (and after each lockstep step) the
simulator's thread takes what has arrived on the recorder's subscriptions and records it
(:meth:`McapRecorder.record_arrived`), so that its writes never come between a state and its
command, and a look that finds nothing does not wait. Once the simulator is done, the
recorder gets an executor of its own to finish the recording. It is the run's fast mode
(``reconfig-insmc run --processes one``); the decentralized run of one process per node is the
default.

    arm_host PLAN.json [--ros-args ...]

``PLAN.json``: ``{"nodes": [{"role": "recorder" | "module" | "simulator", "label": ...,
"ros_args": [...]}, ...]}`` with exactly one simulator, at most one recorder and any number
of modules, as :func:`reconfig_insmc.run_description.host_plan` writes it. The ``ros_args`` of a
node are its own (after ``--ros-args``); the process's own ``--ros-args`` apply to none of
them. Exit code: the simulator's; else the recorder's if it could not complete the recording;
2 for a bad plan or a node's bad parameter (one line ``arm_host: error: ...``).

Re-assembly while running: the plan's ``schedule`` (``run --schedule``) lists, per planned
pause, the module nodes that shut down and those, planned unconfigured (``autostart: false``),
that are configured and activated then (:class:`HostSchedule`).

Its imports of rclpy and of the nodes are inside its functions: the plan's reader
(:class:`PlanError`, :func:`_read`) loads without ROS, for the launch plan and the runner
(``test_layers.py``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

NODE_NAME = "arm_host"
ROLES = ("recorder", "module", "simulator")


class PlanError(ValueError):
    """
    A bad plan, in one line: a bad argument of a run's plan or a plan file that cannot be run.

    The package's one plan error: :mod:`reconfig_insmc.run_description` (unknown controller or
    mode, bad duration) raises it too. That plan loads without ROS: this module's rclpy and
    node imports stay inside its functions (test_layers checks it).
    """


def read_plan(path: str | Path) -> list[dict]:
    """Return the nodes of a host plan file, recorder first, simulator last; raise PlanError."""
    return _read(path)[0]


def read_schedule(path: str | Path) -> list[dict]:
    """Return the schedule of a host plan file (``launch_plan.host_plan``); raise PlanError."""
    return _read(path)[1]


def _read(path: str | Path) -> tuple[list[dict], list[dict]]:
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise PlanError(f"cannot read plan {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise PlanError(f"plan {path} is not JSON: {exc}") from None
    nodes = doc.get("nodes") if isinstance(doc, dict) else None
    if not isinstance(nodes, list) or not nodes:
        raise PlanError(f"plan {path}: 'nodes' must be a non-empty list")
    for i, n in enumerate(nodes):
        if not isinstance(n, dict) or n.get("role") not in ROLES:
            raise PlanError(f"plan {path}: node {i}: 'role' must be one of {', '.join(ROLES)}")
        args = n.get("ros_args")
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise PlanError(f"plan {path}: node {i}: 'ros_args' must be a list of strings")
    labels = {n.get("label") for n in nodes}
    schedule = doc.get("schedule", [])
    if not isinstance(schedule, list) or not all(
        isinstance(e, dict)
        and isinstance(e.get("t"), (int, float))
        and all(
            isinstance(e.get(k), list) and all(x in labels for x in e[k])
            for k in ("stop", "start")
        )
        for e in schedule
    ):
        raise PlanError(
            f"plan {path}: 'schedule' must be a list of {{'t': s, 'stop': [labels], "
            "'start': [labels]}} naming nodes of the plan"
        )
    roles = [n["role"] for n in nodes]
    if roles.count("simulator") != 1 or roles.count("recorder") > 1:
        raise PlanError(
            f"plan {path}: needs exactly one simulator and at most one recorder, got "
            f"{roles.count('simulator')} and {roles.count('recorder')}"
        )
    return sorted(nodes, key=lambda n: ROLES.index(n["role"])), schedule


def _node_classes() -> dict:
    from reconfig_insmc.ros.mcap_recorder import McapRecorder
    from reconfig_insmc.ros.module_controller import ModuleController
    from reconfig_insmc.ros.plant_simulator import PlantSimulator

    return {"recorder": McapRecorder, "module": ModuleController, "simulator": PlantSimulator}


def _usage_errors() -> tuple:
    from reconfig_insmc.core.config import ConfigError
    from reconfig_insmc.core.module_params import ParameterError as ModuleParameterError
    from reconfig_insmc.ros.mcap_recorder import ParameterError as RecorderParameterError
    from reconfig_insmc.ros.sim_assembly import StartupError

    return (ConfigError, ModuleParameterError, RecorderParameterError, StartupError)


class HostSchedule:
    """
    The planned re-assemblies of a one-process run: the module nodes' transitions at a pause.

    At the simulator's scheduled pause at t (:attr:`PlantSimulator.on_pause`) the nodes of the
    entry for t shut down (they announce ``leaving``) and the nodes planned unconfigured are
    configured and activated (they announce themselves); the simulator then re-assembles the
    arm from the announcements, as when processes come and go. The simulator's direct takes
    (``local_state_subs``) follow the module nodes that are active.
    """

    def __init__(self, schedule: list[dict], nodes: dict, sim, executor):
        self.pending = sorted(schedule, key=lambda e: e["t"])
        self.nodes, self.sim, self.executor = nodes, sim, executor
        self.stopped: set = set()

    def active_state_subs(self) -> list:
        """Return the ``state`` subscriptions of the module nodes configured and not stopped."""
        return [
            n.sub_state
            for label, n in self.nodes.items()
            if label not in self.stopped and getattr(n, "pub_announce", None) is not None
        ]

    def __call__(self, t: float) -> bool:
        """Apply the entry of the pause at t (s); return whether there was one."""
        if not self.pending or t < self.pending[0]["t"] - 1e-9:
            return False
        entry = self.pending.pop(0)
        for label in entry["stop"]:
            node = self.nodes[label]
            node.trigger_shutdown()  # leaving: the simulator takes the module off the arm
            self.stopped.add(label)
        for label in entry["start"]:
            self.nodes[label].start(force=True)
        self.sim.local_state_subs = self.active_state_subs()
        return True


def run_host(plan: list[dict], stop: list, schedule: list[dict] = ()) -> int:
    """Make the plan's nodes, run the simulator with all of them, close; return the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from reconfig_insmc.ros import common as rc

    classes, errors = _node_classes(), _usage_errors()
    made: list = []
    sim = recorder = None
    executor = rc.events_executor()
    spare = rc.events_executor()  # the recorder's, once the simulator is done
    in_spare = False
    code = rc.EXIT_OK
    label = ""
    try:
        for spec in plan:
            label = spec.get("label") or spec["role"]
            node = classes[spec["role"]](
                cli_args=["--ros-args", *spec["ros_args"]], use_global_arguments=False
            )
            made.append(node)
            if spec["role"] == "simulator":
                sim = node
            elif spec["role"] == "recorder":
                recorder = node  # in no executor while the simulator runs: sim.idle takes its
            else:  # messages (record_arrived), so that nothing of it waits on the step's thread
                node.start()  # configure and activate (autostart), as its own process does
                executor.add_node(node)
        if recorder is not None:
            sim.idle = recorder.record_arrived
        modules = {
            spec.get("label") or f"module{i}": node
            for i, (spec, node) in enumerate(zip(plan, made))
            if spec["role"] == "module"
        }
        host_schedule = HostSchedule(list(schedule), modules, sim, executor)
        sim.on_pause = host_schedule
        sim.local_state_subs = host_schedule.active_state_subs()
        label = "simulator"
        code = sim.run_process(stop, executor) or rc.EXIT_OK
        if recorder is not None:
            label = "recorder"
            recorder.record_arrived(None)
            spare.add_node(recorder)  # what comes late, and the recorder's own timer
            in_spare = True
            rec_code = recorder.run_process(stop, spare)
            code = code or rec_code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = rc.EXIT_INTERRUPTED
    except errors as exc:
        print(f"{NODE_NAME}: error: {label}: {exc}", file=sys.stderr)
        code = rc.EXIT_USAGE
        if sim is not None:
            sim.on_usage_error(exc)
    finally:
        if sim is not None:
            code = sim.close_process(code)
        if recorder is not None:
            if sim is not None and rclpy.ok():
                sim.idle(None)  # what has arrived is recorded before the bag closes
            code = recorder.close_process(code) or code
        for node in reversed(made):
            if node is recorder:
                if in_spare:
                    spare.remove_node(node)
            elif node is not sim:
                executor.remove_node(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        spare.shutdown(timeout_sec=1.0)
    return code


def main(argv: list[str] | None = None) -> int:
    """Run ``arm_host PLAN.json [--ros-args ...]``; return the exit code."""
    from rclpy.utilities import remove_ros_args

    from reconfig_insmc.ros import common as rc

    argv = list(sys.argv if argv is None else [NODE_NAME, *argv])
    rest = remove_ros_args(argv)[1:]
    if len(rest) != 1 or rest[0].startswith("-"):
        print(f"usage: {NODE_NAME} PLAN.json [--ros-args ...]", file=sys.stderr)
        return rc.EXIT_USAGE
    try:
        plan, schedule = _read(rest[0])
    except PlanError as exc:
        print(f"{NODE_NAME}: error: {exc}", file=sys.stderr)
        return rc.EXIT_USAGE
    import rclpy

    if not rc.init_rclpy(NODE_NAME, argv):
        return rc.EXIT_USAGE
    with rc.stop_signals() as stop:
        try:
            return run_host(plan, stop, schedule)
        finally:
            rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
