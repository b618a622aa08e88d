"""
The launch plan: the nodes the runner starts are those the launch files describe.

``reconfig_insmc.launch_plan.arm_plan`` is compared with what ``runner.run`` really starts (its
Supervisor replaced by one that records each start), with the command lines the runner has
always used (docs/interfaces.md, "Several hosts"), with the recorder's own argument builder and,
in a ROS process, with the parameters rcl reads from those arguments. The launch files are loaded
with stand-ins for ``launch`` and ``launch_ros`` (not on PyPI), and with the real packages when
they can be imported.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml

from reconfig_insmc import launch_plan, runner
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.launch_plan import (
    PlanError,
    arm_plan,
    arm_plan_from_arguments,
    host_plan,
    module_node,
    module_plan_from_arguments,
)

ROOT = Path(__file__).resolve().parent.parent
LAUNCH_DIR = ROOT / "launch"
DOMAIN_POOL = range(150, 160)  # ROS_DOMAIN_IDs of this file


class _Captured(Exception):
    """Raised by the fake supervisor once the simulator would have started."""


def _capture_runner(monkeypatch, tmp_path, **kwargs):
    """Return what ``runner.run`` starts: [(label, role, module, ros_args)], starting nothing."""
    started = []

    class FakeSupervisor:
        def __init__(self, env, logdir):
            self.procs = []

        def start(self, label, role, module, ros_args, on_line=None, target=None, extra_env=None):
            started.append((label, role, module, list(ros_args)))
            if role == "simulator":
                raise _Captured()
            return types.SimpleNamespace(expected_exit=False)

        def stop_all(self):
            pass

    monkeypatch.setattr(runner, "Supervisor", FakeSupervisor)
    out = tmp_path / "run"
    with pytest.raises(_Captured):
        runner.run(out=out, quiet=True, **kwargs)
    return out, started


def _p_values(args: list[str]) -> dict:
    """Return the ``-p name:=value`` pairs of an argument list, read as YAML (as rcl does)."""
    out = {}
    for flag, item in zip(args, args[1:]):
        if flag == "-p":
            name, _, value = item.partition(":=")
            out[name] = yaml.safe_load(value)
    return out


def test_runner_starts_the_nodes_of_the_plan(monkeypatch, tmp_path):
    out, started = _capture_runner(
        monkeypatch,
        tmp_path,
        config="a",
        controller="smc",
        duration=0.2,
        mode="realtime",
        schedule="0.1:c3",
        step_timeout=3.0,
        timeout_policy="brake",
    )
    a, c3 = load_arm_config("a"), load_arm_config("c3")
    meta = runner.run_meta_for(a.with_duration(0.2), "smc", 0.2, "realtime")
    meta["schedule"] = [{"t": 0.1, "config": "C3", "config_path": c3.path}]
    plan = arm_plan(
        a,
        "smc",
        "realtime",
        0.2,
        record=True,
        output=out,
        step_timeout_s=3.0,
        startup_timeout_s=90.0,
        timeout_policy="brake",
        changes=[(0.1, c3)],
        run_meta=meta,
        progress=True,
    )
    assert started == [(s.label, s.role, s.executable, s.ros_args()) for s in plan]
    roles = [s[1] for s in started]
    assert roles == ["recorder", "module", "module", "simulator"]

    # the module command lines are those the runner has always used (docs/interfaces.md)
    for (label, _, module, args), name in zip(started[1:3], ("joint1", "joint2")):
        assert (label, module) == (f"module_{name}", "module_controller")
        assert args == [
            "-r",
            f"__ns:=/{name}",
            "-r",
            "__node:=controller",
            "--params-file",
            str(out / "params" / f"{name}.yaml"),
        ]
    # the simulator's parameters, as rcl reads them
    assert _p_values(started[3][3]) == {
        "config": a.path,
        "mode": "realtime",
        "duration_s": 0.2,
        "step_timeout_s": 3.0,
        "startup_timeout_s": 90.0,
        "progress": True,
        "timeout_policy": "brake",
        "configs": [c3.path],
        "pause_at_s": [0.1],
    }
    # the recorder records the modules of every arm of the schedule, with the run description
    rec = _p_values(started[0][3])
    assert rec["output"] == str(out / "run.mcap")
    assert rec["modules"] == ["joint1", "joint2", "joint3"]
    assert json.loads(rec["run_meta"]) == meta


def test_recorder_arguments_mean_what_the_recorders_own_builder_says(tmp_path):
    pytest.importorskip("rclpy", reason="the recorder's argument builder imports rclpy")
    from reconfig_insmc.ros.mcap_recorder import ros_args

    meta = {"config": "it's", "path": "/x y/z.yaml", "nested": {"a": [1, 2.5]}}
    spec = arm_plan("b", output=tmp_path, run_meta=meta)[0]
    assert spec.role == "recorder"
    theirs = ros_args(str(tmp_path / "run.mcap"), ["joint1", "joint2"], meta)
    assert theirs[0] == "--ros-args"
    assert _p_values(spec.ros_args()) == _p_values(theirs[1:])


def test_module_parameter_files_are_those_the_runner_writes(monkeypatch, tmp_path):
    out, _ = _capture_runner(
        monkeypatch,
        tmp_path,
        config="a",
        controller="insmc",
        duration=0.2,
        mode="lockstep",
        schedule="0.1:c3",
    )
    a, c3 = load_arm_config("a"), load_arm_config("c3")
    for cfg, suffix in ((a, ""), (c3, "@C3")):
        for m in cfg.modules:
            path = out / "params" / f"{m.name}{suffix}.yaml"
            written = yaml.safe_load(path.read_text())
            spec = module_node(cfg, m.name, "insmc", path)
            assert written == spec.params_doc
            assert list(written) == [f"/{m.name}/controller"]  # nothing of the other modules


def test_plan_without_recording_has_no_recorder_and_waits_for_none(tmp_path):
    plan = arm_plan("c3", "insmc", "lockstep", None, record=False, output=tmp_path)
    assert [s.role for s in plan] == ["module"] * 3 + ["simulator"]
    sim = plan[-1].parameters
    assert sim["expected_recorders"] == 0
    assert sim["duration_s"] == load_arm_config("c3").simulation.duration
    with_rec = arm_plan("c3", "insmc", "lockstep", None, record=True, output=tmp_path)
    assert "expected_recorders" not in with_rec[-1].parameters


@pytest.mark.parametrize(
    "values, text",
    [
        ({"controller": "lqr"}, "controller must be one of"),
        ({"mode": "fast"}, "mode must be one of"),
        ({"record": "yes"}, "record must be true or false"),
        ({"duration": "-1"}, "duration must be >= 0"),
        ({"duration": "ten"}, "duration must be a number"),
    ],
)
def test_bad_launch_arguments_are_named(values, text):
    with pytest.raises(PlanError, match=text):
        arm_plan_from_arguments(values)


def test_empty_output_is_a_new_run_directory():
    now = 1_800_000_000.0  # 2027-01-15 08:00:00 UTC
    plan = arm_plan_from_arguments({"config": "b", "controller": "smc", "output": ""}, now=now)
    assert plan[0].parameters["output"] == "runs/b_smc_20270115-080000/run.mcap"
    assert plan[1].params_file == "runs/b_smc_20270115-080000/params/joint1.yaml"
    later = arm_plan_from_arguments({"config": "b", "controller": "smc"}, now=now + 1)
    assert later[0].parameters["output"] != plan[0].parameters["output"]


def test_module_plan_needs_a_module_of_the_configuration(tmp_path):
    with pytest.raises(PlanError, match="required"):
        module_plan_from_arguments({"config": "a"})
    with pytest.raises(PlanError, match="has no module 'joint3'"):
        module_plan_from_arguments({"config": "a", "module": "joint3"})
    (spec,) = module_plan_from_arguments(
        {"config": "c3", "module": "joint3", "output": str(tmp_path)}
    )
    assert spec.namespace == "/joint3" and spec.name == "controller"
    assert spec.params_file == str(tmp_path / "params" / "joint3.yaml")


# --------------------------------------------------------------------------- launch files
def _stub_launch(monkeypatch) -> None:
    """Stand-ins for the launch and launch_ros modules the launch files import."""

    class LaunchDescription:
        def __init__(self, entities):
            self.entities = list(entities)

    class DeclareLaunchArgument:
        def __init__(self, name, default_value=None, description=""):
            self.name, self.default_value, self.description = name, default_value, description

    class OpaqueFunction:
        def __init__(self, function):
            self.function = function

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    class Node:
        def __init__(self, **kwargs):
            self.kwargs = kwargs

    class LifecycleNode(Node):
        def __init__(self, *, name, namespace, **kwargs):  # launch_ros: namespace required
            super().__init__(name=name, namespace=namespace, **kwargs)

    class EmitEvent:
        def __init__(self, *, event):
            self.event = event

    class RegisterEventHandler:
        def __init__(self, event_handler):
            self.event_handler = event_handler

    class OnStateTransition:
        def __init__(self, *, target_lifecycle_node, start_state=None, goal_state=None,
                     entities=()):
            self.target, self.start_state, self.goal_state = (
                target_lifecycle_node, start_state, goal_state)
            self.entities = list(entities)

    class ChangeState:
        def __init__(self, *, lifecycle_node_matcher, transition_id):
            self.matcher, self.transition_id = lifecycle_node_matcher, transition_id

    mods = {
        "launch": types.ModuleType("launch"),
        "launch.actions": types.ModuleType("launch.actions"),
        "launch.events": types.ModuleType("launch.events"),
        "launch.substitutions": types.ModuleType("launch.substitutions"),
        "launch_ros": types.ModuleType("launch_ros"),
        "launch_ros.actions": types.ModuleType("launch_ros.actions"),
        "launch_ros.event_handlers": types.ModuleType("launch_ros.event_handlers"),
        "launch_ros.events": types.ModuleType("launch_ros.events"),
        "launch_ros.events.lifecycle": types.ModuleType("launch_ros.events.lifecycle"),
    }
    mods["launch"].LaunchDescription = LaunchDescription
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument
    mods["launch.actions"].OpaqueFunction = OpaqueFunction
    mods["launch.actions"].EmitEvent = EmitEvent
    mods["launch.actions"].RegisterEventHandler = RegisterEventHandler
    mods["launch.events"].matches_action = lambda action: (lambda a: a is action)
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = Node
    mods["launch_ros.actions"].LifecycleNode = LifecycleNode
    mods["launch_ros.event_handlers"].OnStateTransition = OnStateTransition
    mods["launch_ros.events.lifecycle"].ChangeState = ChangeState
    try:
        import lifecycle_msgs.msg  # noqa: F401 (with the pinned ROS wheels: the real ids)
    except ImportError:
        mods["lifecycle_msgs"] = types.ModuleType("lifecycle_msgs")
        mods["lifecycle_msgs.msg"] = types.ModuleType("lifecycle_msgs.msg")
        mods["lifecycle_msgs.msg"].Transition = types.SimpleNamespace(
            TRANSITION_CONFIGURE=1, TRANSITION_ACTIVATE=3
        )
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    # the launch files' actions, imported afresh on the stand-ins (and dropped after the test)
    spec = importlib.util.find_spec("reconfig_insmc.launch_actions")
    actions = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, actions)
    spec.loader.exec_module(actions)


def _load_launch_file(name: str):
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), LAUNCH_DIR / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _node_parameters(kwargs: dict) -> dict:
    """Return the parameters a node gets from its files, as rcl matches the sections."""
    fqn = (kwargs.get("namespace", "") + "/" + kwargs["name"]).replace("//", "/")
    params = {}
    for path in kwargs["parameters"]:
        doc = yaml.safe_load(Path(path).read_text())
        for key, section in doc.items():
            if key in ("/**", fqn):
                params.update(section["ros__parameters"])
    return params


def _actions(launch_file: str, values: dict) -> tuple[list, list]:
    """Return (the declared arguments, the actions the launch file gives for ``values``)."""
    ld = _load_launch_file(launch_file).generate_launch_description()
    declared = {e.name: e.default_value for e in ld.entities if hasattr(e, "default_value")}
    context = {**declared, **values}
    (opaque,) = [e for e in ld.entities if hasattr(e, "function")]
    return list(declared), opaque.function(context)


def _described(launch_file: str, values: dict) -> tuple[list, list]:
    """Return (the declared arguments, the Node arguments of every node launched)."""
    declared, actions = _actions(launch_file, values)
    return declared, [a.kwargs for a in actions if hasattr(a, "kwargs")]


def _planned_parameters(spec) -> dict:
    """Return the parameters the plan gives a node under launch (a module: no autostart)."""
    expected = dict(spec.parameters)
    if spec.params_doc:
        expected.update(spec.params_doc[f"{spec.namespace}/{spec.name}"]["ros__parameters"])
    if spec.role == "module":
        expected["autostart"] = False
    return expected


def test_arm_launch_file_describes_the_plan(monkeypatch, tmp_path):
    _stub_launch(monkeypatch)
    values = {"config": "c3", "controller": "smc", "duration": "2.5", "output": str(tmp_path)}
    declared, nodes = _described("arm.launch.py", values)
    assert declared == [
        "config", "controller", "mode", "duration", "record", "output", "processes"
    ]
    plan = arm_plan("c3", "smc", "lockstep", 2.5, record=True, output=tmp_path)
    assert [(n["package"], n["executable"], n["name"], n.get("namespace", "")) for n in nodes] == [
        ("reconfig_insmc", s.executable, s.name, s.namespace) for s in plan
    ]
    for node, spec in zip(nodes, plan):
        assert _node_parameters(node) == _planned_parameters(spec)
    # the JSON run description stays a string (inline, launch_ros would read it as YAML)
    assert isinstance(_node_parameters(nodes[0])["run_meta"], str)
    _, no_rec = _described("arm.launch.py", {**values, "record": "false"})
    assert [n["executable"] for n in no_rec] == ["module_controller"] * 3 + ["plant_simulator"]
    assert _node_parameters(no_rec[-1])["expected_recorders"] == 0
    # without output:=, a new directory under runs/, every file of the run in it
    monkeypatch.chdir(tmp_path)
    _, default = _described("arm.launch.py", {"config": "a"})
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert _node_parameters(default[0])["output"] == f"runs/{run_dir.name}/run.mcap"
    files = {Path(f).resolve().parent for n in default for f in n["parameters"]}
    assert files == {run_dir / "params"}


def test_arm_launch_file_in_one_process_starts_arm_host_with_the_plan(monkeypatch, tmp_path):
    _stub_launch(monkeypatch)
    values = {"config": "c3", "controller": "smc", "duration": "2.5", "output": str(tmp_path),
              "processes": "one"}
    _, nodes = _described("arm.launch.py", values)
    (node,) = nodes
    assert (node["package"], node["executable"]) == ("reconfig_insmc", "arm_host")
    (path,) = node["arguments"]
    plan = arm_plan("c3", "smc", "lockstep", 2.5, record=True, output=tmp_path)
    assert json.loads(Path(path).read_text()) == json.loads(json.dumps(host_plan(plan)))
    for spec in plan:  # the modules' parameter files the plan names exist
        assert spec.params_file is None or Path(spec.params_file).is_file()
    with pytest.raises(PlanError, match="processes must be per-node or one"):
        _described("arm.launch.py", {**values, "processes": "two"})


def test_module_launch_file_adds_one_module_node(monkeypatch, tmp_path):
    _stub_launch(monkeypatch)
    declared, nodes = _described(
        "module.launch.py", {"config": "c3", "module": "joint3", "output": str(tmp_path)}
    )
    assert declared == ["config", "module", "controller", "output"]
    (node,) = nodes
    assert (node["executable"], node["namespace"], node["name"]) == (
        "module_controller",
        "/joint3",
        "controller",
    )
    c3 = load_arm_config("c3")
    assert _node_parameters(node) == _planned_parameters(
        module_node(c3, "joint3", "insmc", "unused")
    )


def _assert_managed(actions: list, executable_of) -> int:
    """
    Check that each module node is a LifecycleNode that launch configures, then activates.

    Its actions: the node, a handler of its transition from ``configuring`` to ``inactive``
    that asks it to activate, and the request to configure it; any other node is a Node alone.
    Returns how many module nodes there were.
    """
    from lifecycle_msgs.msg import Transition

    launch_ros = sys.modules["launch_ros.actions"]
    i, modules = 0, 0
    while i < len(actions):
        node = actions[i]
        if executable_of(node) != "module_controller":
            assert type(node) is launch_ros.Node
            i += 1
            continue
        assert isinstance(node, launch_ros.LifecycleNode)
        handler, configure = actions[i + 1].event_handler, actions[i + 2].event
        assert handler.target is node
        assert (handler.start_state, handler.goal_state) == ("configuring", "inactive")
        (activate,) = handler.entities
        for event, transition in ((configure, Transition.TRANSITION_CONFIGURE),
                                  (activate.event, Transition.TRANSITION_ACTIVATE)):
            assert event.transition_id == transition
            others = [a for a in actions if a is not node]
            assert event.matcher(node) and not any(event.matcher(a) for a in others)
        i, modules = i + 3, modules + 1
    return modules


def test_launch_files_start_module_nodes_managed_and_drive_their_transitions(
    monkeypatch, tmp_path
):
    _stub_launch(monkeypatch)

    def exe(action):
        return action.kwargs["executable"]

    _, arm = _actions("arm.launch.py", {"config": "c3", "output": str(tmp_path)})
    assert _assert_managed(arm, exe) == 3
    assert [exe(a) for a in arm if hasattr(a, "kwargs")] == [
        s.executable for s in arm_plan("c3", output=tmp_path)
    ]
    _, one = _actions("module.launch.py", {"config": "c3", "module": "joint3",
                                           "output": str(tmp_path)})
    assert _assert_managed(one, exe) == 1
    # in one process, arm_host moves its module nodes through their transitions itself
    _, host = _actions("arm.launch.py", {"config": "c3", "output": str(tmp_path),
                                         "processes": "one"})
    assert _assert_managed(host, exe) == 0 and [exe(a) for a in host] == ["arm_host"]


def test_launch_files_load_with_launch_ros(tmp_path):
    try:
        import launch  # noqa: F401
        import launch_ros  # noqa: F401
    except ImportError:
        pytest.skip(
            "launch_ros is not importable (it is not on PyPI; it comes with a ROS 2 install): "
            "the launch files were checked with stand-ins above"
        )
    from launch import LaunchContext

    for name, values, count in (
        ("arm.launch.py", {"config": "a", "output": str(tmp_path)}, 4),
        ("module.launch.py", {"config": "c3", "module": "joint3", "output": str(tmp_path)}, 1),
    ):
        ld = _load_launch_file(name).generate_launch_description()
        context = LaunchContext()
        for entity in ld.entities:
            if hasattr(entity, "default_value") and entity.name not in values:
                values[entity.name] = entity.default_value[0].text
        context.launch_configurations.update(values)
        (opaque,) = [e for e in ld.entities if type(e).__name__ == "OpaqueFunction"]
        nodes = [a for a in opaque.execute(context) if hasattr(a, "node_package")]
        assert len(nodes) == count
        assert {n.node_package for n in nodes} == {"reconfig_insmc"}


# --------------------------------------------------------------------------- rcl and the CLI
@pytest.mark.ros
def test_rcl_reads_the_planned_parameters(tmp_path):
    """A ROS process given the plan's arguments holds the planned values, with their types."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _ros_procs import lease_domain, ros_env

    plan = arm_plan("a", output=tmp_path / "it's here", changes=[(0.5, load_arm_config("b"))])
    probe = (
        "import json, sys, rclpy\n"
        "from rclpy.node import Node\n"
        "rclpy.init(args=sys.argv)\n"
        "n = Node(sys.argv[1], automatically_declare_parameters_from_overrides=True)\n"
        "print(json.dumps({k: p.value for k, p in n.get_parameters_by_prefix('').items()}))\n"
        "n.destroy_node()\n"
        "rclpy.shutdown()\n"
    )
    with lease_domain(DOMAIN_POOL, os.getpid() % len(DOMAIN_POOL)) as lease:
        for spec in (plan[0], plan[-1]):
            p = subprocess.run(
                [sys.executable, "-c", probe, spec.name, "--ros-args", *spec.ros_args()],
                env=ros_env(lease.domain_id),
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert p.returncode == 0, p.stderr
            got = json.loads(p.stdout.strip().splitlines()[-1])
            for own in ("use_sim_time", "start_type_description_service"):  # rclpy's
                got.pop(own, None)
            expected = dict(spec.parameters)
            assert got == expected
            for key, value in expected.items():
                assert type(got[key]) is type(value), key


def test_module_helper_writes_the_file_and_prints_the_ros2_run_line(tmp_path):
    cmd = [sys.executable, "-m", "reconfig_insmc.launch_plan", "--config", "c3"]
    out = tmp_path / "joint3.yaml"
    p = subprocess.run(
        cmd + ["--module", "joint3", "--out", str(out)], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == (
        "ros2 run reconfig_insmc module_controller --ros-args -r __ns:=/joint3 "
        f"-r __node:=controller --params-file {out}"
    ).split()
    c3 = load_arm_config("c3")
    assert yaml.safe_load(out.read_text()) == launch_plan.module_params_doc(c3, "insmc", "joint3")
    p = subprocess.run(
        cmd + ["--module", "joint9", "--out", str(out)], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
