"""
The launch files' side of the run description, and the one-module command.

``launch/arm.launch.py`` and ``launch/module.launch.py`` read their string arguments through
here (:func:`arm_launch_nodes`, :func:`module_plan_from_arguments`) into the plan of
:mod:`reconfig_insmc.run_description`, the one ``reconfig-insmc run`` starts too, so the runner
and the launch files cannot drift apart. ``python -m reconfig_insmc.launch_plan`` prints the
``ros2 run`` line that adds one module node. No rclpy and no launch import here: the plan is
plain data, tested without ROS. The names of the run description are importable from here too.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Sequence

import yaml

from reconfig_insmc.core.config import ConfigError
from reconfig_insmc.run_description import (  # noqa: F401 (the plan's names, from here too)
    arm_config,
    arm_plan,
    AUTOSTART,
    host_plan,
    host_schedule,
    MODES,
    MODULE,
    MODULE_NODE_NAME,
    module_node,
    module_params_doc,
    NodeSpec,
    PACKAGE,
    PlanError,
    RECORDER,
    SIMULATOR,
    write_params_file,
)


# --------------------------------------------------------------------------- launch files
#: arguments of launch/arm.launch.py: name -> (default, description)
ARM_ARGUMENTS = {
    "config": ("a", "the arm: a, b, c3 or the path of an arm description"),
    "controller": ("insmc", "an installed law (reconfig-insmc controllers); a module's own "
                   "law in the arm description wins"),
    "mode": ("lockstep", "lockstep or realtime"),
    "duration": ("0", "sim time of the run (s); 0: the configuration's"),
    "record": ("true", "true: record every topic to <output>/run.mcap; false: no recorder"),
    "output": ("", "the run's directory (run.mcap, params/); empty: runs/<config>_<time>"),
    "processes": (
        "per-node",
        "per-node: one process per node; one: every node in one arm_host process (faster)",
    ),
}
#: arguments of launch/module.launch.py
MODULE_ARGUMENTS = {
    "config": ("a", "the arm the module belongs to: a, b, c3 or a path"),
    "module": ("", "the module's name in that arm (joint1, ...); required"),
    "controller": ("insmc", "an installed law (reconfig-insmc controllers)"),
    "output": ("runs/launch", "its parameter file goes to <output>/params/<module>.yaml"),
}


def _bool_argument(name: str, text: str) -> bool:
    value = str(text).strip().lower()
    if value not in ("true", "false"):
        raise PlanError(f"{name} must be true or false, got {text!r}")
    return value == "true"


def _duration_argument(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        raise PlanError(f"duration must be a number of seconds, got {text!r}") from None
    if not value == value or value < 0:
        raise PlanError(f"duration must be >= 0 s (0: the configuration's), got {text!r}")
    return None if value == 0 else value


def default_output(config: str, controller: str, now: float | None = None) -> str:
    """Return a new run directory ``runs/<config>_<controller>_<UTC time>``: never replaced."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
    return f"runs/{Path(config).stem.lower()}_{controller}_{stamp}"


def arm_plan_from_arguments(values: dict, now: float | None = None) -> list[NodeSpec]:
    """
    Return :func:`arm_plan` for the string arguments of ``arm.launch.py`` (ARM_ARGUMENTS).

    An empty ``output`` becomes :func:`default_output` at time ``now`` (default: the clock).
    """
    v = {k: str(values.get(k, default)) for k, (default, _) in ARM_ARGUMENTS.items()}
    if not v["output"]:
        v["output"] = default_output(v["config"], v["controller"], now)
    return arm_plan(
        v["config"],
        v["controller"],
        v["mode"],
        _duration_argument(v["duration"]),
        record=_bool_argument("record", v["record"]),
        output=v["output"],
    )


def module_plan_from_arguments(values: dict) -> list[NodeSpec]:
    """Return the one node of ``module.launch.py`` for its string arguments (MODULE_ARGUMENTS)."""
    v = {k: str(values.get(k, default)) for k, (default, _) in MODULE_ARGUMENTS.items()}
    if not v["module"]:
        raise PlanError("module:=NAME is required (a module of the configuration)")
    cfg = arm_config(v["config"])
    path = Path(v["output"]) / "params" / f"{v['module']}.yaml"
    return [module_node(cfg, v["module"], v["controller"], path)]


def launch_node_arguments(spec: NodeSpec, params_dir: str | Path) -> dict:
    """
    Write the node's parameter file and return the keyword arguments of ``launch_ros``'s Node.

    Every parameter goes through a file (``<params_dir>/<label>.yaml`` for the simulator and
    the recorder): launch_ros would read a string parameter given inline as YAML, which turns
    the recorder's JSON ``run_meta`` into a mapping. A module node gets ``autostart: false``
    there: the launch file configures and activates it (:mod:`reconfig_insmc.launch_actions`).
    """
    if spec.params_file is not None:
        write_params_file(spec)
        files = [str(spec.params_file)]
    else:
        files = []
    parameters = dict(spec.parameters)
    if spec.role == "module":  # launch configures and activates it (launch_actions)
        parameters[AUTOSTART] = False
    if parameters:
        path = Path(params_dir) / f"{spec.label}.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"/**": {"ros__parameters": parameters}}
        path.write_text(
            "# generated by reconfig_insmc for launch\n" + yaml.safe_dump(doc, sort_keys=False)
        )
        files.append(str(path))
    kwargs = {
        "package": spec.package,
        "executable": spec.executable,
        "name": spec.name,
        "parameters": files,
        "output": "screen",
    }
    if spec.namespace:
        kwargs["namespace"] = spec.namespace
    return kwargs


def launch_arguments(specs: Sequence[NodeSpec]) -> list[dict]:
    """
    Write the parameter files of a plan and return the launch_ros Node arguments of each node.

    The files of the simulator and the recorder go beside the modules' (``<output>/params/``).
    """
    params_dir = next(Path(s.params_file).parent for s in specs if s.params_file is not None)
    return [launch_node_arguments(s, params_dir) for s in specs]


def arm_launch_nodes(values: dict, now: float | None = None) -> list[dict]:
    """
    Return the launch_ros Node arguments of ``arm.launch.py`` for its string arguments.

    ``processes:=per-node``: one node per process (:func:`launch_arguments`);
    ``processes:=one``: one ``arm_host`` process that runs the plan's nodes, its plan in
    ``<output>/host_plan.json``. Raises PlanError or ConfigError.
    """
    processes = str(values.get("processes", ARM_ARGUMENTS["processes"][0]))
    if processes not in ("per-node", "one"):
        raise PlanError(f"processes must be per-node or one, got {processes!r}")
    specs = arm_plan_from_arguments(values, now)
    if processes == "per-node":
        return launch_arguments(specs)
    for spec in specs:
        write_params_file(spec)
    out = next(Path(s.params_file).parent.parent for s in specs if s.params_file is not None)
    plan = out / "host_plan.json"
    plan.write_text(json.dumps(host_plan(specs), indent=1) + "\n")
    return [
        {
            "package": PACKAGE,
            "executable": "arm_host",
            "arguments": [str(plan)],
            "output": "screen",
        }
    ]


def main(argv: list[str] | None = None) -> int:
    """
    Print the ``ros2 run`` line that adds one module node; write its parameter file.

    ``python -m reconfig_insmc.launch_plan --config c3 --module joint3 --out joint3.yaml``.
    A bad argument prints one line ``error: ...`` and exits 2.
    """
    class Parser(argparse.ArgumentParser):
        def error(self, message):
            self.exit(2, f"error: {self.prog}: {message}\n")

    parser = Parser(
        prog="python -m reconfig_insmc.launch_plan",
        description="parameter file and ros2 run line of one module node",
    )
    parser.add_argument("--config", required=True, help="a, b, c3 or a path")
    parser.add_argument("--module", required=True, help="a module of that configuration")
    parser.add_argument("--controller", default="insmc", help="an installed law")
    parser.add_argument("--out", required=True, help="the parameter file to write")
    args = parser.parse_args(argv)
    try:
        spec = module_node(arm_config(args.config), args.module, args.controller, args.out)
        write_params_file(spec)
    except (PlanError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
        return 2
    line = ["ros2", "run", spec.package, spec.executable, "--ros-args", *spec.ros_args()]
    print(shlex.join(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
