"""
The run description: which nodes a run starts, with which names, parameters and metadata.

One pure function, :func:`arm_plan`, decides it for ``reconfig-insmc run`` (the runner starts each
node as a process, :mod:`reconfig_insmc.runner`) and for ``launch/arm.launch.py`` (``ros2
launch`` starts the same nodes, :mod:`reconfig_insmc.launch_plan`); :func:`module_node` is the
one module node that ``launch/module.launch.py`` adds to a running arm, and that the runner
starts at a re-assembly; :func:`host_plan` and :func:`host_schedule` are the plan of a
one-process run (``arm_host``). The parameter files (:func:`module_params_doc`,
:func:`params_file`) and the recorder's run metadata (:func:`run_meta_for`) are made here
too. So the runner and the launch files cannot drift apart. No rclpy and no launch import:
the plan is plain data, tested without ROS.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from reconfig_insmc.core.config import ArmConfig, load_arm_config
from reconfig_insmc.core.interfaces import AUTOSTART, INTERFACE_VERSION, INTERFACE_VERSION_KEY
from reconfig_insmc.core.module_params import module_parameters
from reconfig_insmc.core.registry import law_names
from reconfig_insmc.ros.arm_host import PlanError
from reconfig_insmc.schedule import module_changes

__all__ = [
    "AUTOSTART", "MODES", "MODULE", "MODULE_NODE_NAME", "NodeSpec", "PACKAGE", "PlanError",
    "RECORDER",
    "SIMULATOR", "arm_config", "arm_plan", "host_plan", "host_schedule", "module_node",
    "module_params_doc",
    "params_file", "run_meta_for", "write_module_params", "write_params_file",
]

PACKAGE = "reconfig_insmc"
SIMULATOR, MODULE, RECORDER = "plant_simulator", "module_controller", "mcap_recorder"
MODULE_NODE_NAME = "controller"  #: a module node is /<module>/controller


def _check_law(controller: str) -> None:
    """Raise PlanError unless ``controller`` is an installed law."""
    names = law_names()
    if controller not in names:
        raise PlanError(f"controller must be one of {', '.join(names)}, got {controller!r}")


MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class NodeSpec:
    """
    One node to start.

    ``executable`` is the console script in ``lib/reconfig_insmc`` (what ``ros2 run`` and launch
    start) and the module ``reconfig_insmc.ros.<executable>`` (what the runner starts with
    ``python -m``). ``parameters`` are ``-p`` overrides in order; ``params_file`` is a ROS
    parameter file to write (with :func:`write_params_file`) before the node starts, with
    ``params_doc`` as its content.
    """

    role: str  # simulator | module | recorder
    label: str  # the runner's log name: logs/<label>.log
    executable: str
    name: str
    namespace: str = ""
    parameters: dict = field(default_factory=dict)
    params_file: str | None = None
    params_doc: dict | None = field(default=None, compare=False)
    package: str = PACKAGE

    def ros_args(self) -> list[str]:
        """Return the arguments after ``--ros-args`` that start this node as planned."""
        args: list[str] = []
        if self.namespace:
            args += ["-r", f"__ns:={self.namespace}"]
        if self.name != self.executable:
            args += ["-r", f"__node:={self.name}"]
        if self.params_file is not None:
            args += ["--params-file", str(self.params_file)]
        for key, value in self.parameters.items():
            args += ["-p", f"{key}:={_yaml_value(value)}"]
        return args


def _yaml_quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _yaml_value(value: Any, in_list: bool = False) -> str:
    """
    Format a parameter value for ``-p name:=value`` (rcl parses it as YAML).

    Strings stay bare when YAML reads them back unchanged (a path, ``lockstep``) and are
    single-quoted otherwise (JSON, ``true``, ``1.0``) and always inside a list.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_yaml_value(v, in_list=True) for v in value) + "]"
    text = str(value)
    if in_list:
        return _yaml_quote(text)
    try:
        plain = yaml.safe_load(text) == text and "\n" not in text
    except yaml.YAMLError:
        plain = False
    return text if plain else _yaml_quote(text)


def module_params_doc(cfg: ArmConfig, controller: str, only: str | None = None) -> dict:
    """ROS parameter document with a section ``/<module>/controller`` per module (or ``only``)."""
    doc = {}
    for i, m in enumerate(cfg.modules):
        if only is not None and m.name != only:
            continue
        doc[f"/{m.name}/{MODULE_NODE_NAME}"] = {
            "ros__parameters": module_parameters(m, i, controller, cfg.simulation.control_period)
        }
    return doc


def write_params_file(spec: NodeSpec) -> None:
    """Write the node's parameter file (nothing for a node without one)."""
    if spec.params_file is None or spec.params_doc is None:
        return
    path = Path(spec.params_file)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        "# generated by reconfig_insmc: the module's nominal model and gains\n"
        + yaml.safe_dump(spec.params_doc, sort_keys=False)
    )


def host_plan(specs: Sequence[NodeSpec], schedule: Sequence[dict] = ()) -> dict:
    """
    Return the ``arm_host`` plan of ``specs``: each node's role, label and ``--ros-args``.

    ``arm_host`` runs these nodes in one process (:mod:`reconfig_insmc.ros.arm_host`); their
    parameter files must have been written (:func:`write_params_file`). ``schedule``: the
    planned re-assemblies, ``{"t": s, "stop": [labels], "start": [labels]}`` each: at the
    simulator's pause at t, the module nodes ``stop`` shut down and the nodes ``start``
    (planned with ``autostart: false``) are configured and activated (:func:`host_schedule`).
    """
    plan: dict = {
        "nodes": [{"role": s.role, "label": s.label, "ros_args": s.ros_args()} for s in specs]
    }
    if schedule:
        plan["schedule"] = [dict(e) for e in schedule]
    return plan


def host_schedule(
    first: ArmConfig,
    changes: Sequence[tuple[float, ArmConfig]],
    controller: str,
    params_file,
) -> tuple[list[NodeSpec], list[dict]]:
    """
    Return the module nodes a one-process run adds for ``changes``, and its schedule.

    The nodes of :func:`arm_plan` run the first arm; each change stops the nodes of the
    modules that leave or are re-mounted and starts a node, planned unconfigured
    (``autostart: false``), for each module that comes or is re-mounted
    (:func:`~reconfig_insmc.schedule.module_changes`). ``params_file(module, cfg)``: the
    parameter file of a module node of the arm ``cfg``. Returns (the added nodes,
    :func:`host_plan`'s ``schedule``).
    """
    running = {m.name: f"module_{m.name}" for m in first.modules}  # arm_plan's labels
    used = set(running.values())
    added: list[NodeSpec] = []
    schedule: list[dict] = []
    current = first
    for t, cfg in changes:
        stop, begin = module_changes(current, cfg, controller)
        entry = {"t": float(t), "stop": [running.pop(n) for n in stop], "start": []}
        for name in begin:
            tag, j = f"@{cfg.name}", 1
            while f"module_{name}{tag}" in used:  # the same arm again: a node of its own
                j += 1
                tag = f"@{cfg.name}.{j}"
            spec = module_node(cfg, name, controller, params_file(name, cfg), tag)
            spec.parameters[AUTOSTART] = False
            used.add(spec.label)
            running[name] = spec.label
            entry["start"].append(spec.label)
            added.append(spec)
        schedule.append(entry)
        current = cfg
    return added, schedule


def module_node(
    cfg: ArmConfig, module: str, controller: str, params_file: str | Path, tag: str = ""
) -> NodeSpec:
    """Return the node of ``module`` of the arm ``cfg``: ``/<module>/controller``, own params."""
    _check_law(controller)
    names = [m.name for m in cfg.modules]
    if module not in names:
        raise PlanError(
            f"configuration {cfg.name} has no module {module!r}; its modules: {', '.join(names)}"
        )
    return NodeSpec(
        role="module",
        label=f"module_{module}{tag}",
        executable=MODULE,
        name=MODULE_NODE_NAME,
        namespace=f"/{module}",
        params_file=str(params_file),
        params_doc=module_params_doc(cfg, controller, only=module),
    )


def arm_config(config: str | ArmConfig) -> ArmConfig:
    """Return ``config``: an ArmConfig as it is, a name or path loaded. Raises ConfigError."""
    return config if isinstance(config, ArmConfig) else load_arm_config(config)


def arm_plan(
    config: str | ArmConfig,
    controller: str = "insmc",
    mode: str = "lockstep",
    duration: float | None = None,
    record: bool = True,
    output: str | Path = "runs/launch",
    *,
    step_timeout_s: float | None = None,
    startup_timeout_s: float | None = None,
    timeout_policy: str | None = None,
    changes: Sequence[tuple[float, ArmConfig]] = (),
    run_meta: dict | None = None,
    progress: bool = False,
    realtime_priority: int = 0,
) -> list[NodeSpec]:
    """
    Return the nodes of one run: the recorder (if ``record``), one node per module, the simulator.

    ``output`` is the run's directory: ``run.mcap`` and ``params/<module>.yaml`` (one parameter
    file per module, with its own section only). ``duration`` None: the configuration's.
    ``changes`` are planned re-assemblies ``(t, cfg)`` (``run --schedule``): the recorder also
    records their modules and the simulator pauses at their times. The keyword arguments
    after ``output`` are the simulator parameters the runner sets; None leaves the node's
    default; ``realtime_priority`` (SCHED_FIFO, 0: none) goes to the simulator and the
    modules. Raises PlanError or ConfigError.
    """
    cfg = arm_config(config)
    _check_law(controller)
    if mode not in MODES:
        raise PlanError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    duration = cfg.simulation.duration if duration is None else float(duration)
    cfg = cfg.with_duration(duration)
    out = Path(output)
    nodes = []
    if record:
        later = [m.name for _, c in changes for m in c.modules]
        every = list(dict.fromkeys([m.name for m in cfg.modules] + later))
        if run_meta is None:
            run_meta = run_meta_for(cfg, controller, duration, mode)
        nodes.append(
            NodeSpec(
                role="recorder",
                label=RECORDER,
                executable=RECORDER,
                name=RECORDER,
                parameters={
                    "output": str(out / "run.mcap"),
                    "modules": every,
                    "run_meta": json.dumps(run_meta, separators=(",", ":")),
                },
            )
        )
    for m in cfg.modules:
        node = module_node(cfg, m.name, controller, out / "params" / f"{m.name}.yaml")
        if realtime_priority:
            node.parameters["realtime_priority"] = int(realtime_priority)
        nodes.append(node)
    sim: dict[str, Any] = {"config": str(cfg.path), "mode": mode, "duration_s": duration}
    for key, value in (
        ("step_timeout_s", step_timeout_s),
        ("startup_timeout_s", startup_timeout_s),
    ):
        if value is not None:
            sim[key] = float(value)
    if progress:
        sim["progress"] = True
    if realtime_priority:
        sim["realtime_priority"] = int(realtime_priority)
    if timeout_policy is not None:
        sim["timeout_policy"] = timeout_policy
    if changes:
        sim["configs"] = [str(c.path) for _, c in changes]
        sim["pause_at_s"] = [float(t) for t, _ in changes]
    if not record:
        sim["expected_recorders"] = 0  # nothing to wait for before step 0
    nodes.append(
        NodeSpec(
            role="simulator", label=SIMULATOR, executable=SIMULATOR, name=SIMULATOR, parameters=sim
        )
    )
    return nodes


def write_module_params(
    cfg: ArmConfig, controller: str, path: Path, only: str | None = None
) -> None:
    """
    Write the ROS parameter file with one section per module node (``/<module>/controller``).

    With ``only``, just that module's section (what the runner gives each module: nothing of the
    others).
    """
    doc = module_params_doc(cfg, controller, only)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        "# generated by reconfig-insmc run: each module's nominal model and gains\n"
        + yaml.safe_dump(doc, sort_keys=False)
    )


def run_meta_for(cfg: ArmConfig, controller: str, duration: float, mode: str) -> dict:
    """
    Return the run description the recorder stores (``run_meta`` of the recording).

    The configuration, law, duration (s), ``mode``, interface version and the constraint.
    """
    from reconfig_insmc.analysis.experiments import run_meta  # slow: pinocchio, numba laws

    meta = run_meta(cfg, controller, duration, "ros")
    c = cfg.constraint
    meta.update(
        {
            INTERFACE_VERSION_KEY: INTERFACE_VERSION,
            "mode": mode,
            "constraint": {
                "offset": c.offset,
                "amplitude": c.amplitude,
                "omega": c.omega,
                "phase": c.phase,
                "ramp": c.ramp,
            },
        }
    )
    return meta


def params_file(out: Path, module: str, cfg: ArmConfig | None = None) -> Path:
    """
    Return the parameter file of a module node.

    ``params/<module>.yaml`` for the first arm, ``params/<module>@<config>.yaml`` for an arm of
    the schedule.
    """
    return out / "params" / (f"{module}.yaml" if cfg is None else f"{module}@{cfg.name}.yaml")
