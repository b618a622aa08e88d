"""
The in-process loop's compiled kernel (loop_kernel): the same bits as the loop stepped in Python.

``simulate(check_overruns=False)`` takes the quiet steps of a run in the kernel and hands the
others to the Python step. Each run here is made both ways, the second with the kernel
switched off (``QuietSteps.of`` returning None, so every step is the Python one): the time
series must be equal bit for bit, and the events and counters equal. The cases cover both
laws the kernel steps, the shipped arms, drawn plants, and soft drives whose runs clip
commands, leave eq. (2)'s domain (the hand-back and resumption) and overload (the abort).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from reconfig_insmc.analysis.montecarlo import draw_plant
from reconfig_insmc.core import loop_kernel, simulation
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.simulation import ClosedLoop, simulate


def _soft(cfg, k_scale, c_scale):
    """Return cfg with module 1's true drive softened (k_f0 scaled) and c_f scaled."""
    m = cfg.modules[1]
    hd = dataclasses.replace(m.harmonic_drive, k_f0=m.harmonic_drive.k_f0 * k_scale,
                             c_f=m.harmonic_drive.c_f * c_scale)
    soft = dataclasses.replace(m, harmonic_drive=hd)
    return dataclasses.replace(cfg, modules=(cfg.modules[0], soft))


def _narrow(cfg, fraction):
    """Return cfg with module 1's eq. (2) estimate's domain at ``fraction`` of A's torsion."""
    m = cfg.modules[1]
    hd = m.nominal.harmonic_drive
    c_f = (math.pi / 2) / (fraction * 4.5856e-4 * hd.k_f0)  # A's largest |torsion|, 3 s
    nominal = dataclasses.replace(m.nominal, harmonic_drive=dataclasses.replace(hd, c_f=c_f))
    narrow = dataclasses.replace(m, nominal=nominal)
    return dataclasses.replace(cfg, modules=(cfg.modules[0], narrow))


def _weak_motor(cfg, fraction):
    """Return cfg with module 0's true motor limit at ``fraction`` of its nominal one."""
    m = cfg.modules[0]
    return dataclasses.replace(
        cfg, modules=(dataclasses.replace(m, torque_limit=fraction * m.torque_limit),
                      *cfg.modules[1:]))


def _unlimited(cfg, limit):
    """Return cfg with every motor's limit, true and nominal, at ``limit`` (N m): no clipping."""
    mods = tuple(
        dataclasses.replace(m, torque_limit=limit,
                            nominal=dataclasses.replace(m.nominal, torque_limit=limit))
        for m in cfg.modules
    )
    return dataclasses.replace(cfg, modules=mods)


CASES = {
    "a smc": (lambda: load_arm_config("a"), "smc", 2.0),
    "a insmc": (lambda: load_arm_config("a"), "insmc", 2.0),
    "b smc": (lambda: load_arm_config("b"), "smc", 1.0),
    "c6 insmc": (lambda: load_arm_config("c6"), "insmc", 0.5),
    "a drawn, clipped (smc)": (lambda: draw_plant(load_arm_config("a"), 1004, 0.3)[0], "smc", 3.0),
    "true limit below the commands (smc)": (lambda: _weak_motor(load_arm_config("a"), 0.2),
                                            "smc", 1.0),
    "a drawn (insmc)": (lambda: draw_plant(load_arm_config("a"), 1001, 0.3)[0], "insmc", 3.0),
    "narrow estimate, out of eq. 2's domain (smc)": (
        lambda: _narrow(load_arm_config("a"), 0.7), "smc", 1.0),
    "out of eq. 2's domain, never clipped (smc)": (
        lambda: _unlimited(_narrow(load_arm_config("a"), 0.9), 1e3), "smc", 1.0),
    "soft drive, overload (insmc)": (lambda: _soft(load_arm_config("a"), 0.05, 50), "insmc", 3.0),
    "soft drive, clipped then overload (insmc)": (
        lambda: _soft(load_arm_config("a"), 0.1, 10), "insmc", 3.0),
}


def _python_steps_only(monkeypatch):
    monkeypatch.setattr(loop_kernel.QuietSteps, "of", classmethod(lambda cls, *a: None))


def _counting_python_steps(monkeypatch) -> list:
    """Count the steps the Python loop takes (ClosedLoop.commands' calls)."""
    calls = []
    real = ClosedLoop.commands

    def counted(self, meas, refs, t):
        calls.append(t)
        return real(self, meas, refs, t)

    monkeypatch.setattr(ClosedLoop, "commands", counted)
    return calls


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_run_is_the_same_bits_in_the_kernel_and_in_python(case, monkeypatch):
    make, law, duration = CASES[case]
    cfg = make()
    python_steps = _counting_python_steps(monkeypatch)
    arrays, events, counters = simulate(cfg, law, duration, check_overruns=False)
    in_python = len(python_steps)
    with monkeypatch.context() as m:
        _python_steps_only(m)
        simulation.clear_shared_tracks()
        ref_arrays, ref_events, ref_counters = simulate(cfg, law, duration, check_overruns=False)
    aborted = ref_counters["aborted"] is not None  # the step that aborts ran its laws too
    assert ref_counters["control_steps"] + aborted == len(python_steps) - in_python
    assert in_python < counters["control_steps"]  # the kernel took steps
    assert sorted(arrays) == sorted(ref_arrays)
    for key in arrays:
        assert np.array_equal(arrays[key], ref_arrays[key]), key
    assert [e.as_dict() for e in events] == [e.as_dict() for e in ref_events]
    for key in ("control_steps", "plant_steps", "aborted"):
        assert counters[key] == ref_counters[key], key


def test_the_cases_hand_back_and_abort_as_named(monkeypatch):
    """The cases above reach what they are named for (else the comparison proves less)."""
    python_steps = _counting_python_steps(monkeypatch)
    make, law, duration = CASES["a drawn, clipped (smc)"]
    simulate(make(), law, duration, check_overruns=False)
    handed_back = round(python_steps[1] * 1000)  # the first step after 0 the kernel handed back
    later = int(duration * 1000) - handed_back
    assert 0 < len(python_steps) - 1 < later  # ... and it took steps again after it
    kinds = {}
    for case in ("a drawn, clipped (smc)", "narrow estimate, out of eq. 2's domain (smc)",
                 "true limit below the commands (smc)",
                 "soft drive, overload (insmc)", "soft drive, clipped then overload (insmc)"):
        make, law, duration = CASES[case]
        _, events, counters = simulate(make(), law, duration, check_overruns=False)
        kinds[case] = {e.kind for e in events}, (counters["aborted"] or {}).get("kind")
    assert "command_saturated" in kinds["a drawn, clipped (smc)"][0]
    assert kinds["true limit below the commands (smc)"][0] == {"torque_limit"}
    make, law, duration = CASES["out of eq. 2's domain, never clipped (smc)"]
    _, events, _ = simulate(make(), law, duration, check_overruns=False)
    assert events[0].kind == "hd_model_out_of_domain"  # handed back for the estimate alone
    assert "hd_model_out_of_domain" in kinds["narrow estimate, out of eq. 2's domain (smc)"][0]
    assert kinds["soft drive, overload (insmc)"] == ({"hd_overload"}, "hd_overload")
    clipped, aborted = kinds["soft drive, clipped then overload (insmc)"]
    assert "command_saturated" in clipped and aborted == "hd_overload"


def test_a_quiet_run_takes_its_steps_in_the_kernel(monkeypatch):
    """The nominal run of A: after its first step, Python takes none."""
    python_steps = _counting_python_steps(monkeypatch)
    for law in ("smc", "insmc"):
        del python_steps[:]
        _, events, counters = simulate(load_arm_config("a"), law, 1.0, check_overruns=False)
        assert events == [] and counters["control_steps"] == 1000
        assert python_steps == [0.0]


def test_only_the_laws_the_kernel_steps_take_part(monkeypatch):
    """A run with another law, a subclass of a kernel law, or the overrun check: in Python."""
    cfg = load_arm_config("a")
    rec = simulation.Recorder(cfg.n, 10)
    assert loop_kernel.QuietSteps.of(ClosedLoop(cfg, "pid", True), rec, 10) is None
    loop = ClosedLoop(cfg, "smc", share_reference=True)
    assert loop_kernel.QuietSteps.of(loop, rec, 10) is not None

    class Tuned(type(loop.controllers[0])):
        pass

    loop.controllers[0].__class__ = Tuned
    assert loop_kernel.QuietSteps.of(loop, rec, 10) is None
    python_steps = _counting_python_steps(monkeypatch)
    simulate(cfg, "smc", 0.05)  # the overrun check on: every step in Python
    assert len(python_steps) == 50
