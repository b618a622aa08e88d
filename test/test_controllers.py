"""INSMC and SMC against the paper's own identities (eq. 36, the s2 dynamics) and basic laws."""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from reconfig_insmc.core.controllers import INSMCGains, SMCGains
from reconfig_insmc.core.controllers import (
    INSMCController,
    JointReference,
    MeasurementError,
    ModuleMeasurement,
    SMCController,
    VGSTAGains,
    sat,
    vgsta_gains,
    vgsta_phi,
)
from reconfig_insmc.core.friction import nominal_friction
from reconfig_insmc.core.plant import Plant


def _insmc(m):
    """Return the INSMC gains of module ``m`` of an arm description."""
    return INSMCGains.from_params(m.gains["insmc"])


def _smc(m):
    """Return the SMC gains of module ``m`` of an arm description."""
    return SMCGains.from_params(m.gains["smc"])


def test_vgsta_gains_with_the_derivation_notes_numbers():
    k1, k2 = vgsta_gains(VGSTAGains(rho_v=1, epsilon2=1, zeta1=1, zeta2=1, phi=1, kappa3=1))
    assert (k1, k2) == pytest.approx((21.25, 47.5), rel=1e-15)


def test_vgsta_gains_by_hand():
    # eps2 = 0.5, rho_v = 2, zeta1 = 3, zeta2 = 1, phi = 0.1:
    # kappa1 = 1/2 {(1.5*2... ) } = 1/2 {(3 + 1)^2 / 2 + 1 + 0.5 + 4 * 3} + 0.1 = 10.85
    # kappa2 = 2 + 1 + 2 * 0.5 * 10.85 = 13.85
    k1, k2 = vgsta_gains(VGSTAGains(rho_v=2, epsilon2=0.5, zeta1=3, zeta2=1, phi=0.1, kappa3=1))
    assert k1 == pytest.approx(10.85, rel=1e-14)
    assert k2 == pytest.approx(13.85, rel=1e-14)


def test_vgsta_phi_is_eq33():
    s, k3 = -0.04, 2.0
    p1, p2 = vgsta_phi(s, k3)
    assert p1 == pytest.approx(-0.2 - 0.08)
    assert p2 == pytest.approx(-0.5 - 1.5 * 2 * 0.2 - 4 * 0.04)
    # phi2 = phi1' * phi1 (Moreno's construction)
    dphi1 = 0.5 / math.sqrt(abs(s)) + k3
    assert p2 == pytest.approx(dphi1 * p1)


def _one_module(cfg_a):
    """
    Build module 1 of configuration A alone on a fixed base, with h = 0 in eq. (4).

    Truth = nominal, no ripple, no position-dependent friction, no wave-generator term, no
    gravity.
    """
    m = cfg_a.modules[0]
    nom = m.nominal
    hd = dataclasses.replace(
        nom.harmonic_drive, k_w0=1e12, kinematic_error=0.0, kinematic_error_phase=0.0
    )
    fr = dataclasses.replace(nom.friction, f_theta=0.0, f_theta_cycles=0.0, sign_velocity=1e-6)
    nominal = dataclasses.replace(nom, harmonic_drive=dataclasses.replace(hd, kinematic_error=0.0))
    # no robust/adaptive friction terms; gentle reaching and super-twisting gains so that a
    # known disturbance moves s2 well away from zero; eps1 = 50 keeps the first command, which
    # carries (sigma1 - sigma2) eps1 dy_r(0) with this reference already moving, below the
    # torque limit (the identity holds only for the unclipped command)
    gains = dataclasses.replace(
        _insmc(m),
        epsilon1=50.0,
        uncertainty_bound_nm=0.0,
        rho_n=(0.0,) * 4,
        adaptation_gain=(0.0,) * 4,
        k3=0.5,
        vgsta=VGSTAGains(rho_v=1, epsilon2=0.1, zeta1=0, zeta2=0, phi=0.5, kappa3=1),
    )
    mod = dataclasses.replace(
        m,
        rotor_inertia=nom.rotor_inertia,
        harmonic_drive=hd,
        friction=fr,
        nominal=nominal,
        gains={**m.gains, "insmc": gains.to_params()},
        link_inertia=m.link_inertia,
    )
    h = 2e-5
    cfg = dataclasses.replace(
        cfg_a,
        modules=(mod,),
        gravity=(0.0, 0.0, 0.0),
        simulation=dataclasses.replace(cfg_a.simulation, control_period=h, plant_step=h),
    )
    return cfg, mod, h


def test_closed_loop_s2_dynamics_are_the_super_twisting_form(cfg_a):
    """
    Check ds2/dt = b d - k3 sat - kappa1 phi1 - int kappa2 phi2 with truth = nominal.

    No coupling; d is a known disturbance torque added at the motor (derivation note).
    """
    cfg, mod, h = _one_module(cfg_a)
    plant = Plant(cfg, constrained=False)
    ctrl = INSMCController(mod.nominal, _insmc(mod), h)
    gam, b = mod.gear_ratio, mod.nominal.b

    def yr(t):
        return (
            0.3 * t + 0.05 * math.sin(3 * t),
            0.3 + 0.15 * math.cos(3 * t),
            -0.45 * math.sin(3 * t),
        )

    dist = lambda t: 0.05 * math.sin(25 * t)  # noqa: E731
    plant.set_state([0.0], [0.3], [0.0], [gam * 0.3 + 0.2])  # start off the reference rate
    s2, expected = [], []
    for k in range(10000):
        t = k * h
        q, dq = plant.link_state()
        th, dth = plant.motor_state()
        u = ctrl.step(ModuleMeasurement(q[0], dq[0], th[0], dth[0]), JointReference(*yr(t)), t)
        T = ctrl.terms
        s2.append(T["s2"])
        expected.append(b * dist(t) - T["reach"] - T["st_prop"] - T["st_int"])
        plant.advance([u + dist(t)], t, t + h)
    s2, expected = np.array(s2), np.array(expected)
    ds2 = np.diff(s2) / h
    mid = 0.5 * (expected[1:] + expected[:-1])
    assert np.max(np.abs(s2)) > 0.05  # the disturbance really excites s2
    # agreement up to the O(h) error of holding u over a control period (halves with h)
    err = np.abs(ds2 - mid)[10:]
    assert np.max(err) < 0.02 * np.max(np.abs(mid))


def test_smc_switches_by_twice_its_gain(cfg_a):
    m = cfg_a.modules[0]
    c = SMCController(m.nominal, _smc(m), 1e-3)
    ref = JointReference(0.1, 0.0, 0.0)
    th = 100 * 0.1
    u_pos = c.step(ModuleMeasurement(0.1, 0.0, th + 1e-9, 0.0), ref, 0.0)  # s > 0
    c.reset()
    u_neg = c.step(ModuleMeasurement(0.1, 0.0, th - 1e-9, 0.0), ref, 0.0)  # s < 0
    # the equivalent-control part is continuous: the jump is the switching gain, twice
    assert u_neg - u_pos == pytest.approx(2 * _smc(m).gain_nm, rel=1e-4)


def test_insmc_paper_initialization_starts_on_its_surfaces(cfg_a):
    m = cfg_a.modules[0]
    g = dataclasses.replace(_insmc(m), initialization="paper")
    c = INSMCController(m.nominal, g, 1e-3)
    c.step(ModuleMeasurement(0.1, 0.0, 100 * 0.11, 3.0), JointReference(0.1, 0.02, 0.0), 0.0)
    assert c.terms["s1"] == 0.0 and c.terms["s2"] == 0.0  # z1(0) = -e1(0), z2(0) = -e2(0)


def test_insmc_converging_initialization_starts_off_s2_by_the_held_offset(cfg_a):
    """
    Check D13: z2(0) = -k2 e1(0), so s2(0) = dtheta(0) + (k1 - k2) e1(0).

    That is the constant which the paper's z2(0) = -e2(0) would hold on s2 = 0 (docs/model.md).
    """
    m = cfg_a.modules[0]
    g = _insmc(m)
    assert g.initialization == "converging"  # the shipped default
    c = INSMCController(m.nominal, g, 1e-3)
    c.step(ModuleMeasurement(0.1, 0.0, 100 * 0.11, 3.0), JointReference(0.1, 0.02, 0.0), 0.0)
    assert c.terms["s1"] == 0.0
    assert c.terms["s2"] == pytest.approx(0.03 + (g.k1 - g.k2) * 0.01, rel=1e-12)
    # a reset starts over from the new error, not from the old integral states
    for k in range(1, 20):
        c.step(ModuleMeasurement(0.1, 0.0, 100 * 0.11, 3.0), JointReference(0.1, 0.02, 0.0), k)
    c.reset()
    c.step(ModuleMeasurement(0.2, 0.0, 100 * 0.195, 0.0), JointReference(0.2, 0.0, 0.0), 20.0)
    assert c.terms["s1"] == 0.0
    assert c.terms["s2"] == pytest.approx((g.k1 - g.k2) * -0.005, rel=1e-12)


def test_unknown_initialization_is_refused(cfg_a):
    m = cfg_a.modules[0]
    with pytest.raises(ValueError, match="initialization"):
        INSMCController(m.nominal, dataclasses.replace(_insmc(m), initialization="zero"), 1e-3)


def _single_joint_run(
    cfg_a, initialization: str, e0: float, duration: float, amp: float = 0.0
):
    """
    Run module 1 of configuration A alone on a fixed base; return (t, e1), e1 = theta - y_r.

    The project's plant (flexible drive, true != nominal, gravity, ripple), started at rest
    under gravity with its motor-side angle ``e0`` rad off the reference
    y_r = theta(0) - e0 + amp sin t.
    """
    m = cfg_a.modules[0]
    cfg = dataclasses.replace(cfg_a, modules=(m,))
    h = cfg.simulation.control_period
    plant = Plant(cfg, constrained=False)
    q0 = -0.6
    plant.consistent_initial_state([q0], [0.0])
    theta0 = plant.motor_state()[0][0] / m.gear_ratio
    g = dataclasses.replace(_insmc(m), initialization=initialization)
    ctrl = INSMCController(m.nominal, g, h)
    base = theta0 - e0

    def ref(t):
        return JointReference(base + amp * math.sin(t), amp * math.cos(t), -amp * math.sin(t))

    ts, es = [], []
    for k in range(int(round(duration / h))):
        t = k * h
        q, dq = plant.link_state()
        th, dth = plant.motor_state()
        r = ref(t)
        u = ctrl.step(ModuleMeasurement(q[0], dq[0], th[0], dth[0]), r, t)
        ts.append(t)
        es.append(th[0] / m.gear_ratio - r.position)
        plant.advance([u], t, t + h)
    return np.array(ts), np.array(es)


def test_insmc_converges_from_a_large_initial_error(cfg_a):
    """The issue's acceptance test: 0.01 rad initial error, |e1| < 1e-4 rad within 2 s."""
    t, e = _single_joint_run(cfg_a, "converging", 0.01, 3.0)
    assert e[0] == pytest.approx(0.01, rel=1e-9)
    assert np.max(np.abs(e[t >= 2.0])) < 1e-4


def test_insmc_paper_initialization_holds_the_initial_error(cfg_a):
    """The print's z(0) = -e(0), from rest: on s2 = 0, e1 settles at e1(0), not at 0."""
    t, e = _single_joint_run(cfg_a, "paper", 0.01, 3.0)
    assert np.mean(e[t >= 2.0]) == pytest.approx(0.01, rel=0.02)


def test_insmc_converges_while_tracking_a_moving_reference(cfg_a):
    """
    Check the same 0.01 rad start on a moving reference (0.1 sin t rad).

    The initial error is gone within 0.2 s; what is left is the tracking error (the paper's
    start would keep 0.01 rad).
    """
    t, e = _single_joint_run(cfg_a, "converging", 0.01, 1.5, amp=0.1)
    assert np.max(np.abs(e[t >= 0.2])) < 2e-4
    assert abs(np.mean(e[t >= 0.2])) < 5e-5


@pytest.mark.parametrize("cls", [INSMCController, SMCController])
def test_non_finite_input_is_refused_by_name(cfg_a, cls):
    m = cfg_a.modules[0]
    c = cls(m.nominal, _insmc(m) if cls is INSMCController else _smc(m), 1e-3)
    with pytest.raises(MeasurementError, match="dtheta_m"):
        c.step(ModuleMeasurement(0.0, 0.0, 0.0, float("nan")), JointReference(0.0, 0.0, 0.0), 0.0)
    assert c.last_u == 0.0


def test_command_is_limited_and_reported(cfg_a):
    m = cfg_a.modules[0]
    c = SMCController(m.nominal, _smc(m), 1e-3)
    u = c.step(ModuleMeasurement(-0.5, 0.0, -100 * 0.5, 0.0), JointReference(0.0, 0.0, 1e4), 0.0)
    assert u == m.nominal.torque_limit
    assert c.events and c.events[0].kind == "command_saturated"


@pytest.mark.parametrize("cls", [INSMCController, SMCController])
def test_command_limit_is_numpys_clip_on_both_sides(cfg_a, cls):
    """The limit clips like ``np.clip`` at +-torque_limit and keeps a command within it."""
    m = cfg_a.modules[0]
    c = cls(m.nominal, _insmc(m) if cls is INSMCController else _smc(m), 1e-3)
    lim = m.nominal.torque_limit
    for u in (-1e3 * lim, -lim * (1 + 1e-12), -lim, -0.3 * lim, -0.0, 0.0, 0.7 * lim, lim,
              5 * lim):
        got = c._limit(u, 0.0)
        assert got == np.clip(u, -lim, lim) and c.saturated == (abs(u) > lim), u
    u = []
    for x in (1e4, -1e4):  # a reference far beyond what the motor gives, each way
        c.reset()
        u.append(c.step(ModuleMeasurement(0.0, 0.0, 0.0, 0.0), JointReference(0.0, x, x), 0.0))
    assert abs(u[0]) == lim and u[1] == -u[0]  # the law is odd in the reference at rest


def test_sat():
    assert [sat(x) for x in (-3.0, -0.5, 0.0, 0.25, 7.0)] == [-1.0, -0.5, 0.0, 0.25, 1.0]


def test_controller_module_stays_light():
    """The module controller imports neither Pinocchio, nor YAML, nor matplotlib."""
    code = (
        "import sys, reconfig_insmc.core.controllers; "
        "bad = [m for m in ('pinocchio', 'yaml', 'matplotlib', 'scipy') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("cls", [INSMCController, SMCController])
def test_finite_inputs_whose_sum_overflows_are_accepted(cfg_a, cls):
    """The finite check sums the inputs first: a sum that overflows is checked one by one."""
    m = cfg_a.modules[0]
    c = cls(m.nominal, _insmc(m) if cls is INSMCController else _smc(m), 1e-3)
    big = 1.5e308
    c.step(ModuleMeasurement(big, big, 0.0, 0.0), JointReference(big, 0.0, 0.0), 0.0)
    assert math.isfinite(c.last_u)
    with pytest.raises(MeasurementError, match=r"non-finite input: dq, ref.velocity$"):
        c.step(ModuleMeasurement(0.0, math.inf, 0.0, 0.0), JointReference(0, -math.inf, 0), 0.0)


def test_the_terms_are_named_as_the_step_computed_them(cfg_a):
    """``terms`` names each value of the step: s2 = e2 + z2, u_raw = u0 + u1 + u2, {} before."""
    m = cfg_a.modules[0]
    c = INSMCController(m.nominal, _insmc(m), 1e-3)
    assert c.terms == {}
    gam = m.nominal.gear_ratio
    c.step(ModuleMeasurement(0.01, 0.0, 0.02 * gam, 0.1 * gam), JointReference(0, 0, 0), 0.0)
    c.step(ModuleMeasurement(0.01, 0.0, 0.03 * gam, 0.2 * gam), JointReference(0, 0.1, 0), 1e-3)
    T = c.terms
    assert set(T) == set(INSMCController.TERM_NAMES) and len(T) == 18
    assert T["e1"] == pytest.approx(0.03, abs=1e-15)
    assert T["de1"] == pytest.approx(0.1, abs=1e-15)
    assert T["s1"] == T["e1"] + T["z1"] and T["s2"] == T["e2"] + T["z2"]
    assert T["u_raw"] == T["u0"] + T["u1"] + T["u2"]
    assert T["u0"] == T["fhat"] + T["u01"] + T["yu0"]
    # the terms that those sums cannot tell apart, each from its own law (eqs. 24, 29, 33)
    g, fr = _insmc(m), m.nominal.friction
    dtheta = (0.2 * gam) / gam  # the step's own theta rate
    assert T["fhat"] == nominal_friction(dtheta, fr.b_f, fr.f_c, fr.f_s, fr.f_tau)
    assert T["u01"] == -g.uncertainty_bound_nm * sat(T["s2"] / g.epsilon_boundary)
    assert T["reach"] == g.k3 * sat(T["s2"] / g.epsilon_s)
    assert T["st_prop"] == c.kappa1 * vgsta_phi(T["s2"], g.vgsta.kappa3)[0]
    phi2 = vgsta_phi(T["s2"], g.vgsta.kappa3)[1]  # the integral before this step's update
    assert T["st_int"] == pytest.approx(c.v - c.h * c.kappa2 * phi2, rel=1e-12, abs=1e-15)
    c.reset()
    assert c.terms == {}


def test_the_smc_terms_are_named_as_the_step_computed_them(cfg_a):
    """The SMC terms: s = de + lam e, f_hat of eq. (24), u_raw their sum (derivation note)."""
    m = cfg_a.modules[0]
    c = SMCController(m.nominal, _smc(m), 1e-3)
    assert c.terms == {}
    gam, fr = m.nominal.gear_ratio, m.nominal.friction
    c.step(ModuleMeasurement(0.01, 0.0, 0.03 * gam, 0.2 * gam), JointReference(0, 0.1, 0.5), 0.0)
    T = c.terms
    assert list(T) == list(SMCController.TERM_NAMES) and len(T) == 6
    dtheta = (0.2 * gam) / gam
    assert T["e1"] == pytest.approx(0.03, abs=1e-15)
    assert T["s"] == T["de1"] + _smc(m).lam * T["e1"]
    assert T["fhat"] == nominal_friction(dtheta, fr.b_f, fr.f_c, fr.f_s, fr.f_tau)
    binv = m.nominal.rotor_inertia * gam
    assert T["u_raw"] == (
        T["fhat"] + T["tau_fc_hat"] / gam + binv * (0.5 - _smc(m).lam * T["de1"])
        - _smc(m).gain_nm * math.copysign(1.0, T["s"])
    )
