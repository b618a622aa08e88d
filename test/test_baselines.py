"""
The baseline laws against closed forms: PID (eq. P1) and linear ADRC (eq. A1, A2).

Each law runs in closed loop with a plant for which its design is exact (the nominal double
integrator of eq. 4, friction and drive torque as the law models them), and the result is
compared with the solution of the design's own linear ODE, or with its steady state.
"""

from __future__ import annotations

import math

import pytest

from reconfig_insmc.core.baselines import ADRCController, PIDController
from reconfig_insmc.core.friction import nominal_friction
from reconfig_insmc.core.harmonic_drive import wave_generator_offset
from reconfig_insmc.core.law import JointReference, ModuleMeasurement
from reconfig_insmc.core.registry import check_law_gains


def _nominal(cfg):
    return cfg.modules[0].nominal


def _meas(nom, theta, dtheta, tau_w):
    """Return the encoders at link-side theta, dtheta, with eq. (2)'s estimate made 0."""
    hd = nom.harmonic_drive
    q = theta - wave_generator_offset(tau_w, hd)
    g = nom.gear_ratio
    return ModuleMeasurement(q, dtheta, g * theta, g * dtheta)


def _pid_loop(cfg, gains, e0, h, t_end, ref_of=lambda t: (0.0, 0.0, 0.0)):
    """Run PID on theta'' = b (u - f_hat(theta')): its feed-forward is exact there."""
    nom = _nominal(cfg)
    law = PIDController(nom, check_law_gains("pid", gains), h)
    fr = nom.friction
    theta, dtheta = ref_of(0.0)[0] + e0, ref_of(0.0)[1]
    law.reset(_meas(nom, theta, dtheta, 0.0), JointReference(*ref_of(0.0)), 0.0)
    out = []
    for k in range(int(round(t_end / h))):
        t = k * h
        ref = JointReference(*ref_of(t))
        u = law.step(_meas(nom, theta, dtheta, law.last_u), ref, t)
        out.append((t, theta - ref.position, u, law.z))
        a = nom.b * (u - nominal_friction(dtheta, fr.b_f, fr.f_c, fr.f_s, fr.f_tau))
        theta += h * dtheta  # explicit Euler, as the law's integral: the design's ODE at h -> 0
        dtheta += h * a
    return law, out


def test_pid_error_follows_the_triple_pole_at_minus_omega(cfg_a):
    """With kp, ki, kd = 3w^2, w^3, 3w: e(t) = e0 (1 + w t - w^2 t^2) exp(-w t) (z(0) = 0)."""
    w, e0, h = 55.0, 1e-3, 2e-6
    gains = {"kp": 3 * w * w, "ki": w**3, "kd": 3 * w}
    _, out = _pid_loop(cfg_a, gains, e0, h, 0.1)
    for t, e, _, _ in out[::2500]:
        expect = e0 * (1 + w * t - w * w * t * t) * math.exp(-w * t)
        assert e == pytest.approx(expect, abs=2e-3 * e0), t


def test_pid_integral_removes_a_constant_disturbance(cfg_a):
    """A constant torque the feed-forward misses: only the integral brings e back to 0."""
    nom = _nominal(cfg_a)
    h, w = 1e-4, 55.0
    law = PIDController(nom, check_law_gains("pid", {"kp": 3 * w * w, "ki": w**3, "kd": 3 * w}), h)
    fr = nom.friction
    d = 0.2 * nom.torque_limit  # N m, motor side
    theta = dtheta = 0.0
    ref = JointReference(0.0, 0.0, 0.0)
    law.reset(_meas(nom, theta, dtheta, 0.0), ref, 0.0)
    for k in range(5000):
        u = law.step(_meas(nom, theta, dtheta, law.last_u), ref, k * h)
        a = nom.b * (u - d - nominal_friction(dtheta, fr.b_f, fr.f_c, fr.f_s, fr.f_tau))
        theta += h * dtheta
        dtheta += h * a
    assert abs(theta) < 1e-9
    # at rest the integral holds the disturbance: -ki z / b = d (f_hat(0) = 0)
    assert -law.ki * law.z / nom.b == pytest.approx(d, rel=1e-6)


def test_pid_integrates_conditionally_when_the_command_is_clipped(cfg_a):
    nom = _nominal(cfg_a)
    h = 1e-3
    law = PIDController(nom, check_law_gains("pid", {}, complete=False), h)
    ref = JointReference(0.0, 0.0, 0.0)
    big = 10.0  # rad of error: far beyond the torque limit
    m = _meas(nom, big, 0.0, 0.0)
    law.reset(m, ref, 0.0)
    law.step(m, ref, 0.0)  # e > 0 drives u_raw < 0, into the lower limit: e u_raw < 0
    assert law.saturated and law.terms["u_raw"] < -nom.torque_limit
    assert law.z == 0.0  # not integrated
    law.reset(m, ref, 0.0)
    law.z = -1.0  # an integral that pushes u far up (-ki z / b): clipped at +limit ...
    m = _meas(nom, 1e-4, 0.0, 0.0)  # ... and an error e > 0 that would bring it down
    law.step(m, ref, 0.0)
    assert law.saturated and law.terms["u_raw"] > nom.torque_limit
    assert law.z == -1.0 + h * 1e-4  # integrated: e u_raw > 0 unwinds it
    law.reset(m, ref, 0.0)
    law.step(m, ref, 0.0)  # not clipped: integrated
    assert not law.saturated and law.z == h * 1e-4


def test_pid_command_is_eq_p1_term_by_term(cfg_a):
    nom = _nominal(cfg_a)
    gains = check_law_gains("pid", {"kp": 2.0e3, "ki": 3.0e4, "kd": 70.0})
    law = PIDController(nom, gains, 1e-3)
    g = nom.gear_ratio
    meas = ModuleMeasurement(0.1, 0.2, g * 0.1003, g * 0.21)
    ref = JointReference(0.1, 0.2, 1.5)
    law.reset(meas, ref, 0.0)
    law.z = 2e-4
    u = law.step(meas, ref, 0.0)
    T = law.terms
    fr = nom.friction
    fhat = nominal_friction(0.21, fr.b_f, fr.f_c, fr.f_s, fr.f_tau)
    e, de = 0.1003 - 0.1, 0.21 - 0.2
    expect = fhat + T["tau_fc_hat"] / g + (1.5 - 70.0 * de - 2.0e3 * e - 3.0e4 * 2e-4) / nom.b
    assert T["fhat"] == fhat and T["e1"] == e and T["de1"] == pytest.approx(de, abs=1e-15)
    assert u == pytest.approx(expect, rel=1e-12) and not law.saturated


def _adrc_loop(cfg, f0, r, h, t_end, gains=None):
    """Run ADRC on theta'' = f0 + b0 u, a constant f0 (rad/s^2) it must estimate."""
    nom = _nominal(cfg)
    law = ADRCController(nom, check_law_gains("adrc", gains or {}, complete=False), h)
    theta = dtheta = 0.0
    ref = JointReference(r, 0.0, 0.0)
    law.reset(_meas(nom, theta, dtheta, 0.0), ref, 0.0)
    for k in range(int(round(t_end / h))):
        u = law.step(_meas(nom, theta, dtheta, 0.0), ref, k * h)
        a = f0 + law.b0 * u
        theta += h * dtheta
        dtheta += h * a
    return law, theta


def test_adrc_estimates_the_disturbance_and_tracks_without_offset(cfg_a):
    f0, r = 40.0, 2e-3  # rad/s^2, rad: within the torque limit at steady state
    law, theta = _adrc_loop(cfg_a, f0, r, 1e-4, 0.5)
    assert law.z3 == pytest.approx(f0, rel=1e-6)
    assert theta == pytest.approx(r, abs=1e-9)
    assert law.z1 == pytest.approx(r, abs=1e-9) and abs(law.z2) < 1e-7


def test_adrc_first_steps_are_eq_a1_a2(cfg_a):
    """
    From a reset at (y, dy): one Euler step of (A1), then (A2); with a held torque, bumpless.

    Without a held torque the ESO starts at f = 0 and u = 0. With one (a restart), the ESO's
    input is the held torque, z1 and z2 follow (A1), and z3 is seeded so that (A2) gives the held
    torque back: the first command is the held torque (docs/derivation.md, "Restarts").
    """
    nom = _nominal(cfg_a)
    h, wc, wo = 1e-3, 30.0, 90.0
    g = nom.gear_ratio
    y0, dy0, y1 = 0.2, 0.1, 0.2004
    ref = JointReference(0.21, 0.05, 0.3)
    b0 = nom.b
    eo = y1 - y0
    z1 = y0 + h * (dy0 + 3 * wo * eo)
    for u_held in (None, 0.05):
        law = ADRCController(nom, {"omega_c": wc, "omega_o": wo, "b_scale": 1.0}, h)
        law.reset(ModuleMeasurement(0.2, 0.1, g * y0, g * dy0), JointReference(0, 0, 0), 0.0,
                  u_held)
        u = law.step(ModuleMeasurement(0.2, 0.1, g * y1, g * dy0), ref, h)
        z2 = dy0 + h * (0.0 + 3 * wo * wo * eo + b0 * (u_held or 0.0))
        u0 = 0.3 + wc * wc * (0.21 - z1) + 2 * wc * (0.05 - z2)
        if u_held is None:
            z3 = h * wo**3 * eo
            expect = (u0 - z3) / b0
            assert u == pytest.approx(
                max(-nom.torque_limit, min(nom.torque_limit, expect)), rel=1e-12)
        else:
            z3 = u0 - b0 * u_held
            assert abs(u - u_held) <= 1e-9
        assert (law.z1, law.z2, law.z3) == pytest.approx((z1, z2, z3), rel=1e-12)
        assert law.held_torque == u_held
