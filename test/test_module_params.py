"""The module node's flat ROS parameters rebuild exactly the controller of the arm description."""

import dataclasses
import math
import shutil

import pytest
import yaml

from conftest import ROOT
from reconfig_insmc.core.controllers import INSMCGains, SMCGains
from reconfig_insmc.core.config import ConfigError, load_arm_config
from reconfig_insmc.core.controllers import JointReference, ModuleMeasurement, INSMCController
from reconfig_insmc.core.simulation import module_law
from reconfig_insmc.core.module_params import (
    ParameterError,
    controller_from_parameters,
    module_parameters,
    parameter_defaults,
)


def _insmc(m):
    """Return the INSMC gains of module ``m`` of an arm description."""
    return INSMCGains.from_params(m.gains["insmc"])


def _smc(m):
    """Return the SMC gains of module ``m`` of an arm description."""
    return SMCGains.from_params(m.gains["smc"])


@pytest.mark.parametrize("kind", ["insmc", "smc"])
def test_parameters_round_trip_to_the_same_commands(cfg_b, kind):
    for i, m in enumerate(cfg_b.modules):
        p = module_parameters(m, i, kind, 1e-3)
        assert set(p) <= set(parameter_defaults())
        a = controller_from_parameters(p)
        b = module_law(m, kind, 1e-3)
        for k in range(50):
            meas = ModuleMeasurement(
                0.1 + 1e-4 * k, 0.2, 100 * (0.1 + 1.2e-4 * k), 21.0 + math.sin(k)
            )
            ref = JointReference(0.1 + 1e-4 * k, 0.1, 0.0)
            assert a.step(meas, ref, k * 1e-3) == b.step(meas, ref, k * 1e-3)


def test_a_missing_parameter_is_named(cfg_a):
    p = module_parameters(cfg_a.modules[0], 0, "insmc", 1e-3)
    p["insmc.k1"] = float("nan")
    with pytest.raises(ParameterError, match="insmc.k1"):
        controller_from_parameters(p)
    p = module_parameters(cfg_a.modules[0], 0, "nosuchlaw", 1e-3)
    with pytest.raises(ParameterError, match="controller"):
        controller_from_parameters(p)


def _run(p: dict, steps: int = 30) -> list[float]:
    c = controller_from_parameters(p)
    out = []
    for k in range(steps):
        meas = ModuleMeasurement(0.1, 0.05, 100 * (0.1 + 3e-4), 100 * 0.05)
        out.append(c.step(meas, JointReference(0.1 + 5e-5 * k, 0.05, 0.0), k * 1e-3))
    return out


def test_initialization_flows_through_the_parameters(cfg_a):
    """insmc.initialization is announced and rebuilt; the two choices command differently."""
    m = cfg_a.modules[0]
    p = module_parameters(m, 0, "insmc", 1e-3)
    assert p["insmc.initialization"] == "converging"
    paper = dict(p, **{"insmc.initialization": "paper"})
    direct = INSMCController(
        m.nominal, dataclasses.replace(_insmc(m), initialization="paper"), 1e-3
    )
    expect = []
    for k in range(30):
        meas = ModuleMeasurement(0.1, 0.05, 100 * (0.1 + 3e-4), 100 * 0.05)
        expect.append(direct.step(meas, JointReference(0.1 + 5e-5 * k, 0.05, 0.0), k * 1e-3))
    assert _run(paper) == expect
    assert _run(p) != expect


def test_a_recording_without_the_initialization_ran_the_papers(cfg_a):
    """Nodes recorded before the parameter existed announce none: they ran z(0) = -e(0)."""
    p = module_parameters(cfg_a.modules[0], 0, "insmc", 1e-3)
    legacy = {k: v for k, v in p.items() if k != "insmc.initialization"}
    placeholder = parameter_defaults()["insmc.initialization"]
    legacy_default = dict(p, **{"insmc.initialization": placeholder})
    paper = dict(p, **{"insmc.initialization": "paper"})
    assert _run(legacy) == _run(paper) == _run(legacy_default)


def test_a_bad_initialization_is_named(cfg_a):
    p = module_parameters(cfg_a.modules[0], 0, "insmc", 1e-3)
    p["insmc.initialization"] = "zero"
    with pytest.raises(ParameterError, match="insmc.initialization"):
        controller_from_parameters(p)


def test_gains_per_module_type_reach_each_module_node(cfg_b):
    """Check controllers.yaml's module_types: shoulder and elbow nodes get their own K, Gamma."""
    p = {m.type_name: module_parameters(m, i, "smc", 1e-3) for i, m in enumerate(cfg_b.modules)}
    shoulder, elbow = p["hd25_shoulder"], p["hd17_elbow"]
    assert shoulder["smc.gain_nm"] != elbow["smc.gain_nm"]
    assert shoulder["insmc.adaptation_gain"] != elbow["insmc.adaptation_gain"]
    for m in cfg_b.modules:
        assert p[m.type_name]["smc.gain_nm"] == _smc(m).gain_nm


def _gains_copy(tmp_path, edit):
    """Copy config/ to tmp_path, apply ``edit`` to controllers.yaml's mapping, return A's path."""
    src = ROOT / "config"
    for f in src.glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    g = yaml.safe_load((tmp_path / "controllers.yaml").read_text())
    edit(g)
    (tmp_path / "controllers.yaml").write_text(yaml.safe_dump(g, sort_keys=False))
    return tmp_path / "config_a.yaml"


def test_module_types_override_order(tmp_path):
    """Shared gains, then module_types.<type>, then the module's own controller: entry."""

    def edit(g):
        g["insmc"]["k3"] = 4.0
        g["module_types"]["hd17_elbow"]["insmc"]["k3"] = 6.0

    cfg = load_arm_config(_gains_copy(tmp_path, edit))
    assert [_insmc(m).k3 for m in cfg.modules] == [4.0, 6.0]


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda g: g["module_types"].update(hd99_wrist={"smc": {"gain_nm": 0.1}}), "hd99_wrist"),
        (
            lambda g: g["module_types"]["hd25_shoulder"]["smc"].update(gain_nm=-1.0),
            "module_types.hd25_shoulder.smc.gain_nm",
        ),
        (
            lambda g: g["module_types"]["hd17_elbow"].update(lqr={"kp": 1.0}),
            "module_types.hd17_elbow.lqr",
        ),
        (lambda g: g["insmc"].update(initialization="zero"), "insmc.initialization"),
    ],
)
def test_bad_gains_per_type_are_named(tmp_path, edit, key):
    with pytest.raises(ConfigError) as exc:
        load_arm_config(_gains_copy(tmp_path, edit))
    assert key in str(exc.value) and "controllers.yaml" in str(exc.value)
