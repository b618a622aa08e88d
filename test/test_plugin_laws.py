"""
A law of a user's own package: found through its entry point, run everywhere a law is taken.

The example package ``examples/pd_law`` (and two small packages written here) are installed
with pip, as real distributions with their metadata, into a directory put on the path: pip
builds them with the flit_core of this environment (``--no-build-isolation``), so no network is
needed. Nothing monkeypatches the registry.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import ROOT
from reconfig_insmc.core import registry
from reconfig_insmc.core.config import config_dir, load_arm_config

CLI = [sys.executable, "-m", "reconfig_insmc.cli"]
DOMAIN_POOL = range(230, 240)  # ROS_DOMAIN_IDs of this file

FAULTY = '''
from reconfig_insmc.core.law import DecentralizedLaw, Param


class Raiser(DecentralizedLaw):
    """Holds 0 N m, then raises at fail_at_s."""

    PARAMETERS = (Param("fail_at_s", "s", 0.1, "when the step raises", low=0.0),)

    def step(self, meas, ref, t):
        if t >= self.gains["fail_at_s"]:
            raise RuntimeError("the user's law broke")
        return 0.0


class NotANumber(Raiser):
    """Holds 0 N m, then returns NaN at fail_at_s."""

    def step(self, meas, ref, t):
        return float("nan") if t >= self.gains["fail_at_s"] else 0.0


class Slow(Raiser):
    """Holds 0 N m, computing for 1.5 control periods of processor time at each step."""

    def step(self, meas, ref, t):
        import time

        end = time.thread_time() + 1.5 * self.h
        while time.thread_time() < end:
            pass
        return 0.0


class WrongType(Raiser):
    """Holds 0 N m, then returns None at fail_at_s."""

    def step(self, meas, ref, t):
        return None if t >= self.gains["fail_at_s"] else 0.0
'''


def _package(root: Path, dist: str, module: str, source: str, entries: dict) -> Path:
    """Write a flit package ``dist`` with one module and these law entry points."""
    d = root / dist
    (d / module).mkdir(parents=True)
    (d / module / "__init__.py").write_text(f'"""{dist} test laws."""\n' + source)
    eps = "\n".join(f'{k} = "{v}"' for k, v in entries.items())
    (d / "pyproject.toml").write_text(
        textwrap.dedent(
            f"""\
            [build-system]
            requires = ["flit_core>=3.4"]
            build-backend = "flit_core.buildapi"

            [project]
            name = "{dist}"
            version = "0.1.0"
            description = "test laws"

            [tool.flit.module]
            name = "{module}"

            [project.entry-points."reconfig_insmc.controllers"]
            """
        )
        + eps
        + "\n"
    )
    return d


def _install(src: Path, target: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--no-index", "--target", str(target), str(src)],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """Install pd-law and faulty-laws in a directory on sys.path for this module."""
    target = tmp_path_factory.mktemp("site")
    build = tmp_path_factory.mktemp("build")
    shutil.copytree(ROOT / "examples" / "pd_law", build / "pd_law")
    _install(build / "pd_law", target)
    faulty = _package(
        build, "faulty-laws", "faulty_laws", FAULTY,
        {
            "raiser": "faulty_laws:Raiser",
            "nanlaw": "faulty_laws:NotANumber",
            "nonelaw": "faulty_laws:WrongType",
            "slowlaw": "faulty_laws:Slow",
        },
    )
    _install(faulty, target)
    sys.path.insert(0, str(target))
    registry.refresh()
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(target), old) if p)
    yield target
    sys.path.remove(str(target))
    if old is None:
        del os.environ["PYTHONPATH"]
    else:
        os.environ["PYTHONPATH"] = old
    registry.refresh()


def _cli(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=600, env=env or dict(os.environ)
    )


def _arm(tmp_path: Path, laws: dict | None = None, gains: dict | None = None) -> Path:
    """Copy config A: ``laws`` module name -> its own law; ``gains`` law -> shared section."""
    for f in config_dir().glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    arm = yaml.safe_load((tmp_path / "config_a.yaml").read_text())
    for m in arm["modules"]:
        if laws and m["name"] in laws:
            m["law"] = laws[m["name"]]
    (tmp_path / "config_a.yaml").write_text(yaml.safe_dump(arm, sort_keys=False))
    if gains:
        g = yaml.safe_load((tmp_path / "controllers.yaml").read_text())
        g.update(gains)
        (tmp_path / "controllers.yaml").write_text(yaml.safe_dump(g, sort_keys=False))
    return tmp_path / "config_a.yaml"


def _pd_commands(cfg, arrays, i: int, kp=3025.0, kd=110.0) -> np.ndarray:
    """Return the PD law of examples/pd_law on module i's recorded measurements (an oracle)."""
    m = cfg.modules[i]
    g = m.nominal.gear_ratio
    e = arrays["theta_m"][:, i] / g - arrays["q_ref"][:, i]
    de = arrays["dtheta_m"][:, i] / g - arrays["dq_ref"][:, i]
    u = (arrays["ddq_ref"][:, i] - kd * de - kp * e) * (m.nominal.rotor_inertia * g)
    return np.clip(u, -m.nominal.torque_limit, m.nominal.torque_limit)


# --------------------------------------------------------------------------- discovery
def test_an_installed_distribution_is_found_through_its_entry_point(site):
    from importlib import metadata

    dist = metadata.distribution("pd-law")  # real metadata, written by pip
    assert [ep.name for ep in dist.entry_points if ep.group == registry.GROUP] == ["pd"]
    assert registry.distribution("pd") == "pd-law"
    assert registry.distribution("insmc") == "reconfig_insmc"  # the built-ins, the same way
    r = _cli("controllers")
    assert r.returncode == 0, r.stderr
    assert "pd  (pd_law.PDController, from pd-law)" in r.stdout
    assert "    pd.kp [1/s^2] default 3025, >= 0:" in r.stdout


def test_a_name_registered_twice_is_an_error_naming_both_distributions(tmp_path):
    target = tmp_path / "site"
    _install(_package(tmp_path, "dup-law", "dup_law", "", {"pid": "dup_law:X"}), target)
    env = dict(os.environ, PYTHONPATH=str(target))
    r = _cli("controllers", env=env)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "'pid' is registered twice" in r.stderr
    assert "reconfig_insmc" in r.stderr and "dup-law" in r.stderr
    for args in (["validate", "--config", "a"], ["simulate", "--config", "a", "--controller",
                 "insmc", "--out", str(tmp_path / "out")]):
        r = _cli(*args, env=env)  # every command that takes a law says so, in one line
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "'pid' is registered twice" in r.stderr and "Traceback" not in r.stderr


# --------------------------------------------------------------------------- declarations
def _own_laws() -> dict:
    return {
        n: registry.law_class(n)
        for n in registry.law_names()
        if registry.distribution(n) == registry.OWN_DISTRIBUTION
    }


def test_the_parameter_table_in_the_docs_is_current():
    from reconfig_insmc.core.law import parameter_table

    text = (ROOT / "docs" / "parameters.md").read_text()
    begin = text.index("-->\n", text.index("<!-- BEGIN parameter table")) + 4
    end = text.index("<!-- END parameter table -->")
    assert text[begin:end] == parameter_table(_own_laws()), (
        "docs/parameters.md: regenerate the table with reconfig-insmc controllers --markdown"
    )
    for name, cls in _own_laws().items():  # every parameter of every built-in law is in it
        for p in cls.PARAMETERS:
            assert f"| `{name}.{p.name}` | {p.unit} |" in text[begin:end]


def test_the_baselines_gains_follow_their_rules_from_the_nominal_model(cfg_a):
    """docs/parameters.md: PID poles at -w three times, ADRC w_c = w, w_o = 4 w_c, b0 = b."""
    from reconfig_insmc.core.simulation import module_law

    for m in cfg_a.modules:
        ins = m.gains["insmc"]
        w = ins["k1"] - ins["k2"]
        pid, adrc = m.gains["pid"], m.gains["adrc"]
        # the error polynomial s^3 + kd s^2 + kp s + ki is (s + w)^3
        assert np.allclose(np.poly([-w, -w, -w])[1:], [pid["kd"], pid["kp"], pid["ki"]])
        assert adrc["omega_c"] == w and adrc["omega_o"] == 4 * adrc["omega_c"]
        assert adrc["b_scale"] == 1.0
        law = module_law(m, "adrc", cfg_a.simulation.control_period)
        assert law.b0 == pytest.approx(1.0 / (m.nominal.rotor_inertia * m.nominal.gear_ratio))


def test_a_module_law_that_is_not_installed_is_named(tmp_path):
    arm = _arm(tmp_path, laws={"joint2": "pdd"})
    r = _cli("validate", "--config", str(arm))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert r.stderr.startswith(f"error: {arm}: modules[1].law: unknown controller 'pdd'; ")


def test_every_law_stands_beside_the_others_in_the_metrics_table():
    from reconfig_insmc.analysis.experiments import metrics_for
    from reconfig_insmc.analysis.report_tables import metrics_table
    from reconfig_insmc.core.simulation import simulate

    cfg_a = load_arm_config("a")  # with the gains of every law installed now
    laws = registry.law_names()
    res = {}
    for law in laws:
        arrays, events, _ = simulate(cfg_a, law, 0.05)
        res[law] = metrics_for(cfg_a, law, arrays, [e.as_dict() for e in events], 0.05)
    table = metrics_table({"A": res})
    for law in laws:
        ee = res[law]["end_effector"]["rms_error_m"]
        assert f"| A | {law.upper()} | {ee:.3e} |" in table


# --------------------------------------------------------------------------- in process
def test_the_plugin_law_runs_in_simulate_and_commands_its_formula(site, tmp_path):
    r = _cli("simulate", "--config", "a", "--controller", "pd", "--duration", "0.5",
             "--out", str(tmp_path / "pd"))
    assert r.returncode == 0, r.stderr
    from reconfig_insmc.core.simulation import load_timeseries

    arrays, meta = load_timeseries(tmp_path / "pd" / "timeseries.npz")
    assert meta["controller"] == "pd"
    cfg = load_arm_config("a")
    for i in range(cfg.n):
        np.testing.assert_allclose(arrays["u"][:, i], _pd_commands(cfg, arrays, i),
                                   rtol=1e-12, atol=1e-12)


def test_bad_gains_for_a_plugin_law_exit_2_with_one_line(site, tmp_path):
    arm = _arm(tmp_path, gains={"pd": {"kp": -1.0, "kd": 110.0}})
    r = _cli("validate", "--config", str(arm))
    assert r.returncode == 2
    ctl = tmp_path / "controllers.yaml"
    assert r.stderr == f"error: {ctl}: pd.kp: must be non-negative, got -1\n"
    arm = _arm(tmp_path, gains={"pd": {"kp": 1.0, "kdd": 110.0}})
    r = _cli("validate", "--config", str(arm))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "pd.kdd: unknown key 'kdd'; did you mean 'kd'?" in r.stderr


@pytest.mark.parametrize(
    "law, what",
    [
        ("raiser", "RuntimeError: the user's law broke"),
        ("nanlaw", "non-finite torque nan"),
        ("nonelaw", "step returned NoneType None, not a float (N m)"),
    ],
)
def test_a_failing_law_is_a_named_event_and_the_run_is_kept(site, tmp_path, law, what):
    arm = _arm(tmp_path, laws={"joint2": law})
    out = tmp_path / "run"
    r = _cli("simulate", "--config", str(arm), "--controller", "insmc", "--duration", "0.3",
             "--out", str(out))
    assert r.returncode == 1, r.stderr  # aborted, as a plant overload is
    assert "Traceback" not in r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    ev = [e for e in metrics["events"] if e["kind"] == "controller_failed"]
    assert len(ev) == 1 and ev[0]["module"] == "joint2"
    assert f"law {law!r}" in ev[0]["detail"] and what in ev[0]["detail"]
    assert ev[0]["t"] == pytest.approx(0.1)
    from reconfig_insmc.core.simulation import load_timeseries

    arrays, _ = load_timeseries(out / "timeseries.npz")
    assert len(arrays["t"]) == 100  # every step before the failure is recorded


def test_a_step_slower_than_its_period_is_a_named_event(site):
    import dataclasses

    from reconfig_insmc.core.simulation import simulate

    cfg = load_arm_config("a")  # after the site fixture: with the gains of the test laws
    slow = dataclasses.replace(cfg.modules[1], law="slowlaw")
    cfg = dataclasses.replace(cfg, modules=(cfg.modules[0], slow))
    _, events, counters = simulate(cfg, "insmc", 0.02)
    assert counters["aborted"] is None and counters["control_steps"] == 20
    over = [e for e in events if e.kind == "controller_overrun"]
    assert len(over) == 1 and over[0].module == "joint2" and over[0].count == 20
    assert "law 'slowlaw'" in over[0].detail and "longer than the control period" in over[0].detail
    assert over[0].t == 0.0 and over[0].t_end == pytest.approx(0.019)
    # a study's run leaves the check out: its rows do not depend on the machine's timing
    from reconfig_insmc.analysis.montecarlo import run_sample

    row = run_sample((0, "insmc", 0, cfg, 0.02, {}))
    assert row["steps"] == 20 and row["aborted"] is None
    assert [e for e in row["events"] if e["kind"] == "controller_overrun"] == []


# --------------------------------------------------------------------------- through ROS
pytest.importorskip("rclpy")


def _run(arm: Path, controller: str, out: Path, duration: float, **kw) -> dict:
    from _ros_procs import kill_leftovers, lease_domain
    from reconfig_insmc.runner import run

    lease = lease_domain(DOMAIN_POOL, os.getpid() % len(DOMAIN_POOL))
    did = lease.domain_id
    lease.release()
    try:
        return run(str(arm), controller, duration, "lockstep", out, domain_id=did, quiet=True,
                   **kw)
    finally:
        assert kill_leftovers(did, session=None) == []


@pytest.mark.ros
def test_a_mixed_arm_with_a_plugin_law_is_lockstep_equal_to_in_process(site, tmp_path):
    """joint1 runs INSMC, joint2 the installed pd law, each in its own module node."""
    from _ros_procs import assert_arrays_equal
    from reconfig_insmc.analysis.recordings import arrays_from_mcap
    from reconfig_insmc.core.simulation import simulate

    arm = _arm(tmp_path, laws={"joint2": "pd"})
    duration, steps = 0.3, 300
    _run(arm, "insmc", tmp_path / "run", duration)
    cfg = load_arm_config(arm)
    ref, events, counters = simulate(cfg, "insmc", duration)
    assert counters["aborted"] is None
    arrays, meta, _ = arrays_from_mcap(tmp_path / "run" / "run.mcap")
    assert_arrays_equal(arrays, ref, "run.mcap", steps)
    np.testing.assert_allclose(ref["u"][:, 1], _pd_commands(cfg, ref, 1), rtol=1e-12, atol=1e-12)
    params = yaml.safe_load((tmp_path / "run" / "params" / "joint2.yaml").read_text())
    assert params["/joint2/controller"]["ros__parameters"]["controller"] == "pd"

    # replay --verify rebuilds each module's law by name from the recorded parameters
    from _ros_procs import kill_leftovers, lease_domain, ros_env

    lease = lease_domain(DOMAIN_POOL, os.getpid() % len(DOMAIN_POOL))
    try:
        env = ros_env(lease.domain_id)  # with this module's PYTHONPATH: the installed laws
        r = _cli("replay", str(tmp_path / "run" / "run.mcap"), "--verify", env=env)
    finally:
        lease.release()
        assert kill_leftovers(lease.domain_id, session=None) == []
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{steps * 2} commands equal bitwise" in r.stdout, r.stdout


@pytest.mark.ros
def test_a_law_that_fails_in_a_module_node_is_reported_lost_with_its_reason(site, tmp_path):
    from reconfig_insmc.analysis.recordings import arrays_from_mcap

    arm = _arm(tmp_path, laws={"joint2": "raiser"})
    m = _run(arm, "insmc", tmp_path / "run", 0.3, step_timeout=0.5)
    lost = [e for e in m["events"] if e["kind"] == "module_lost"]
    assert lost and lost[0]["module"] == "joint2", m["events"]
    assert "controller_failed" in lost[0]["detail"] and "law 'raiser'" in lost[0]["detail"]
    assert "RuntimeError: the user's law broke" in lost[0]["detail"]
    assert any("controller_failed" in f and "joint2" in f for f in m["faults"])  # run exits 1
    arrays, _, _ = arrays_from_mcap(tmp_path / "run" / "run.mcap")  # the recording reads
    assert len(arrays["t"]) == 300 and math.isfinite(float(arrays["u"][-1, 0]))


@pytest.mark.ros
def test_every_declared_parameter_is_a_ros_parameter_with_its_range(site, tmp_path):
    import rclpy

    from reconfig_insmc.core.module_params import law_parameters, module_parameters
    from reconfig_insmc.ros.module_controller import ModuleController

    cfg = load_arm_config("a")
    given = module_parameters(cfg.modules[0], 0, "pd", cfg.simulation.control_period)
    path = tmp_path / "joint1.yaml"
    path.write_text(yaml.safe_dump({"/joint1/controller": {"ros__parameters": given}}))
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, args=[])
    try:
        node = ModuleController(
            context=ctx,
            namespace="/joint1",
            cli_args=["--ros-args", "--params-file", str(path)],
            use_global_arguments=False,
        )
        assert node.get_parameter("controller").value == "pd"
        declared = law_parameters()
        some = {"pd.kp", "pid.ki", "adrc.omega_o", "insmc.vgsta.kappa3", "raiser.fail_at_s"}
        assert some <= set(declared)
        for name, p in declared.items():
            d = node.describe_parameter(name)
            assert d.read_only == p.read_only, name
            assert p.description in d.description, name
            if p.choices:
                assert not d.floating_point_range, name
                continue
            lo = -math.inf if p.low is None else p.low
            hi = math.inf if p.high is None else p.high
            assert [(r.from_value, r.to_value) for r in d.floating_point_range] == [(lo, hi)], name
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_the_law_of_docs_controllers_md_is_the_example_packages(site, cfg_a):
    """The page's code block, run, commands what examples/pd_law does (the page stays true)."""
    import re

    import pd_law

    from reconfig_insmc.core.law import JointReference, ModuleMeasurement, validate_gains

    text = (ROOT / "docs" / "controllers.md").read_text()
    ns: dict = {}
    exec(re.search(r"```python\n(.*?)```", text, re.S).group(1), ns)  # noqa: S102
    rng = np.random.default_rng(26)
    for m in cfg_a.modules:
        laws = []
        for cls in (ns["PDController"], pd_law.PDController):
            laws.append(cls(m.nominal, validate_gains(cls, {"kp": 2000.0, "kd": 90.0}), 1e-3))
        g = m.nominal.gear_ratio
        for k in range(20):
            q, dq = rng.normal(0.0, 0.01, 2)
            meas = ModuleMeasurement(q, dq, g * (q + 1e-4 * k), g * dq)
            ref = JointReference(*rng.normal(0.0, 0.01, 3))
            if k == 0:
                for law in laws:
                    law.reset(meas, ref, 0.0)
            a, b = (law.step(meas, ref, k * 1e-3) for law in laws)
            assert a == b


@pytest.mark.parametrize(
    "u, ok",
    [(0.25, True), (np.float32(0.25), True), (np.float64(0.25), True), (1, True),
     (None, False), (True, False), (np.array([0.25]), False), ("0.25", False),
     (math.inf, False), (math.nan, False)],
)
def test_a_torque_is_a_finite_real_number(u, ok):
    from reconfig_insmc.core.law import LawFailure, checked_torque

    if ok:
        v = checked_torque("pd", u)
        assert type(v) is float and v == float(u)
    else:
        with pytest.raises(LawFailure, match="law 'pd' failed: step returned"):
            checked_torque("pd", u)
