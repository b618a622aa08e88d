"""
Restarts of a law after a hold: bumpless, and without windup (docs/derivation.md, "Restarts").

* Every installed law's first command after a reset with a held torque is that torque, to
  ``BUMPLESS_BOUND_NM``; a law with no state to seed gets the interface's decaying offset, which
  ends after some tens of ``BUMPLESS_TIME_S``.
* INSMC's conditional integration holds v and w only in a clipped step whose increment would
  drive the command further into the limit; in a run that never clips it changes nothing, bit
  for bit (A and B, nominal).
* A fault the old law did not survive (INSMC restarted 0.70 rad off its path after a 2.5 s hold
  overloaded a drive) is survived with the anti-windup on, and aborts with it off.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from reconfig_insmc.analysis.fault_recovery import restart_after_hold
from reconfig_insmc.core import registry
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.controllers import INSMCController
from reconfig_insmc.core.law import BUMPLESS_BOUND_NM, BUMPLESS_TIME_S, JointReference
from reconfig_insmc.core.law import ModuleMeasurement
from reconfig_insmc.core.simulation import clear_shared_tracks, simulate


def _own_laws() -> list[str]:
    return [n for n in registry.law_names()
            if registry.distribution(n) == registry.OWN_DISTRIBUTION]


def _law(cfg, name: str, module: int = 1):
    spec = cfg.modules[module]
    return registry.build_law(name, spec.nominal, spec.gains[name],
                              cfg.simulation.control_period), spec


@pytest.mark.parametrize("name", _own_laws())
def test_the_first_command_after_a_hold_is_the_held_torque(name):
    """From a state 0.1-0.4 rad off the reference, for held torques across the limit's range."""
    cfg = load_arm_config("a")
    rng = np.random.default_rng(3)
    for _ in range(20):
        law, spec = _law(cfg, name)
        g, lim = spec.nominal.gear_ratio, spec.nominal.torque_limit
        q = rng.uniform(-1.0, 1.0)
        off = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.4)
        meas = ModuleMeasurement(q, rng.uniform(-0.5, 0.5), g * (q + 1e-3), g * rng.uniform(-1, 1))
        ref = JointReference(q - off, rng.uniform(-0.3, 0.3), rng.uniform(-2, 2))
        held = rng.uniform(-0.95, 0.95) * lim
        law.reset(meas, ref, 2.0, held)
        u = law.step(meas, ref, 2.0)
        assert abs(u - held) <= BUMPLESS_BOUND_NM, (name, u, held)
        # and without a held torque, the law's own command (far from it, here)
        fresh, _ = _law(cfg, name)
        fresh.reset(meas, ref, 2.0)
        assert fresh.step(meas, ref, 2.0) != pytest.approx(held, abs=1e-6)


def test_the_interfaces_offset_decays_and_ends():
    """SMC (no state to seed): the offset from the held torque falls as exp(-t/T), then ends."""
    cfg = load_arm_config("a")
    law, spec = _law(cfg, "smc")
    g, h = spec.nominal.gear_ratio, cfg.simulation.control_period
    meas = ModuleMeasurement(0.3, 0.0, g * 0.3, 0.0)
    ref = JointReference(0.1, 0.0, 0.0)
    assert law.bumpless == "offset"
    law.reset(meas, ref, 0.0, 0.0)
    assert law.step(meas, ref, 0.0) == 0.0
    k = 1
    while law._transfer is not None:
        law.step(meas, ref, k * h)
        k += 1
    fresh, _ = _law(cfg, "smc")
    fresh.reset(meas, ref, 0.0)
    d0 = abs(fresh.step(meas, ref, 0.0))  # the law's own first command, clipped: the offset
    assert k * h == pytest.approx(BUMPLESS_TIME_S * math.log(d0 / 1e-12), abs=2 * h)


def _clipped_insmc(anti_windup: str):
    cfg = load_arm_config("a")
    spec = cfg.modules[1]
    gains = dict(spec.gains["insmc"], anti_windup=anti_windup)
    law = INSMCController(spec.nominal, gains, cfg.simulation.control_period)
    g = spec.nominal.gear_ratio
    return law, g, spec.nominal.torque_limit


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_conditional_integration_holds_v_and_w_only_into_the_limit(sign):
    """
    Check that clipped steps hold v and w only while they would drive further into the limit.

    With ``off`` v and w integrate on; ``conditional`` holds them while their increment drives
    the command further into the limit, and lets them integrate out of it.
    """
    out = {}
    for mode in ("off", "conditional"):
        law, g, lim = _clipped_insmc(mode)
        meas = ModuleMeasurement(-0.3 * sign, 0.0, g * -0.3 * sign, 0.0)  # 0.3 rad off: clipped
        ref = JointReference(0.0, 0.0, 0.0)
        law.reset(meas, ref, 0.0)
        vs = []
        for k in range(50):
            u = law.step(meas, ref, k * 1e-3)
            assert law.saturated and u == sign * lim
            vs.append((law.v, tuple(law.w)))
        out[mode] = vs
    assert out["off"][-1][0] != out["off"][0][0]  # v winds up without the anti-windup
    assert all(v == out["conditional"][0] for v in out["conditional"])  # held from step 1 on
    assert out["conditional"][0][0] == 0.0 and out["conditional"][0][1] == (0.0,) * 4
    # out of the limit's direction: an error of the other sign at a clipped command integrates
    law, g, lim = _clipped_insmc("conditional")
    law.reset(ModuleMeasurement(0.0, 0.0, 0.0, 0.0), JointReference(0.0, 0.0, 0.0), 0.0)
    law.v = sign * -1e6  # a command far beyond the limit whose s2 integrates v back toward 0
    meas = ModuleMeasurement(0.3 * sign, 0.0, g * 0.3 * sign, 0.0)
    law.step(meas, JointReference(0.0, 0.0, 0.0), 0.0)
    assert law.saturated and law.v != sign * -1e6


@pytest.mark.parametrize("config", ["a", "b"])
def test_the_anti_windup_changes_nothing_in_a_run_that_never_clips(config):
    """A and B nominal, INSMC: conditional and off give the same numbers bit for bit."""
    cfg = load_arm_config(config)
    runs = {}
    for mode in ("conditional", "off"):
        mods = tuple(
            dataclasses.replace(m, gains={**m.gains, "insmc": {**m.gains["insmc"],
                                                               "anti_windup": mode}})
            for m in cfg.modules
        )
        clear_shared_tracks()
        arrays, events, counters = simulate(dataclasses.replace(cfg, modules=mods), "insmc")
        assert counters["aborted"] is None
        assert not [e for e in events if e.kind == "command_saturated"]  # it never clips
        runs[mode] = arrays
    for key, val in runs["off"].items():
        assert np.array_equal(val, runs["conditional"][key], equal_nan=True), key


def test_a_restart_that_overloaded_a_drive_is_survived_with_the_anti_windup():
    """Joint2 of A held 2.5 s from 2.0 s (0.70 rad off), INSMC restarted: no overload now."""
    cfg = load_arm_config("a")
    outcomes = {}
    for mode in ("off", "conditional"):
        mods = list(cfg.modules)
        mods[1] = dataclasses.replace(
            mods[1], gains={**mods[1].gains, "insmc": {**mods[1].gains["insmc"],
                                                       "anti_windup": mode}})
        run = restart_after_hold(dataclasses.replace(cfg, modules=tuple(mods)), "insmc", 1,
                                 2000, 4500, "insmc", 7000)
        outcomes[mode] = run
        assert abs(run.error[4500]) > 0.6
    assert outcomes["off"].aborted is not None and outcomes["off"].aborted.kind == "hd_overload"
    assert outcomes["conditional"].aborted is None
