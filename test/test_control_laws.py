"""
Every term of the INSMC and SMC laws against the paper's closed-loop identities.

The laws are built so that, on the exact model of eq. (4) (``d2theta = b (u - f - tau_fc/gamma)``
with the controller's own friction f_hat of eq. (3)/(24) and torque estimate of eq. (2), no
coupling), the surfaces obey closed forms that do not contain the control law:

* eq. (16):  ds1/dt = -sigma1 tanh(eps1 s1) - dy_r;
* the s2 dynamics (derivation note):  ds2/dt = b (u0^1 + Y (u0^2 + u0^3)) - k3 sat(s2/eps_s)
  - kappa1 phi1(s2) - int kappa2 phi2(s2) dt;
* SMC:  ds/dt = -b K sgn(s).

The tests measure ds/dt by finite differences of the surfaces the controller reports, one exact
model step of 1 us after each command, and compare with those closed forms, computed here from
the paper (eqs. 2, 3, 25, 28, 30, 33, 36) and not from the package. The differences' O(h) terms
(the curvature of y_r and of tanh) are known from the surfaces' definitions and taken out, so
the remaining error is O(h^2), about 1e-7 of a ds2/dt of order 1e3. The gains are chosen so
that every term is far above the tolerance (checked), so dropping or flipping any one of them
fails. Closed loops through the multibody plant then check eq. (16), the s2 identity and SMC's
reaching time and exponential decay with the real integrator.
"""

import copy
import dataclasses
import math

import numpy as np
import pytest

from reconfig_insmc.core.controllers import INSMCGains, SMCGains
from reconfig_insmc.core.controllers import (
    INSMCController,
    JointReference,
    ModuleMeasurement,
    SMCController,
)
from reconfig_insmc.core.plant import Plant

H_FD = 1e-6  # control period of the finite-difference checks (s)


# ----------------------------------------------------------------------- the paper, written here
def sgn(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def _insmc(m):
    """Return the INSMC gains of module ``m`` of an arm description."""
    return INSMCGains.from_params(m.gains["insmc"])


def _smc(m):
    """Return the SMC gains of module ``m`` of an arm description."""
    return SMCGains.from_params(m.gains["smc"])


def sat(x):
    """Eq. (30) with the boundary folded in."""
    return max(-1.0, min(1.0, x))


def eq2(dtheta, tau_w, hd):
    """Eq. (2): drive torque (N m) from the torsion and the wave-generator torque."""
    wg = sgn(tau_w) * (1.0 - math.exp(-hd.c_w * abs(tau_w))) / (hd.gamma * hd.c_w * hd.k_w0)
    return math.tan(hd.c_f * hd.k_f0 * (dtheta - wg)) / hd.c_f


def f_nominal(w, fr):
    """Eq. (3)/(24) without the position term, true sign."""
    return fr.b_f * w + (fr.f_c + fr.f_s * math.exp(-fr.f_tau * w * w)) * sgn(w)


def regressor(w, fr):
    """Eq. (25)."""
    e = math.exp(-fr.f_tau * w * w)
    return np.array([w, sgn(w), e * sgn(w), -fr.f_s * w * w * e * sgn(w)])


def phi12(s, k3):
    """Eq. (33)."""
    r = math.sqrt(abs(s))
    return r * sgn(s) + k3 * s, 0.5 * sgn(s) + 1.5 * k3 * r * sgn(s) + k3 * k3 * s


def kappa12(v):
    """Eq. (36) with constant bounds."""
    e2, rv, z1, z2 = v.epsilon2, v.rho_v, v.zeta1, v.zeta2
    braces = (2 * e2 * z1 + z2) ** 2 / (4 * e2) + 2 * e2 * z2 + e2
    braces += (2 * e2 + z1) * (rv + 4 * e2**2)
    k1 = braces / rv + v.phi
    return k1, rv + 4 * e2**2 + 2 * e2 * k1


# ----------------------------------------------------------------------- test set-up
def _nominal(cfg_a):
    """
    Return module 1's nominal model, reshaped for the identities.

    A large command limit, and a Stribeck term shaped so that every component of the regressor
    Y of eq. (25) is of order 0.1 to 1 at the test's rates.
    """
    nom = cfg_a.modules[0].nominal
    fr = dataclasses.replace(nom.friction, b_f=0.02, f_c=0.03, f_s=0.5, f_tau=2.0)
    return dataclasses.replace(nom, friction=fr, torque_limit=1e3)


def _insmc_gains(cfg_a):
    """Gains with every term of the law switched on, and no two of them equal."""
    g = _insmc(cfg_a.modules[0])
    return dataclasses.replace(
        g,
        k1=60.0,
        k2=7.0,
        sigma1=2.0,
        sigma2=0.4,
        epsilon1=50.0,
        k3=5.0,
        epsilon_s=0.5,
        uncertainty_bound_nm=0.05,
        epsilon_boundary=1.0,
        rho_n=(0.05, 0.04, 0.06, 0.3),
        epsilon_pn=(0.05, 0.5, 0.05, 0.05),
        adaptation_gain=(300.0, 200.0, 400.0, 900.0),
        vgsta=dataclasses.replace(
            g.vgsta, rho_v=1.0, epsilon2=3.0, zeta1=1.0, zeta2=1.0, phi=1.0, kappa3=2.0
        ),
    )


def _reference(t, sign):
    """y_r (rad), dy_r, d2y_r: a sine on a ramp, moving forwards (sign +1) or backwards."""
    return (
        sign * (0.2 * t + 0.3 * math.sin(3 * t)),
        sign * (0.2 + 0.9 * math.cos(3 * t)),
        sign * -2.7 * math.sin(3 * t),
    )


def _path(t, sign):
    """Return a prescribed motor-side angle, rate, link angle and rate off the reference."""
    yr, dyr, _ = _reference(t, sign)
    e, de = 0.01 * math.sin(40 * t) - 0.004, 0.4 * math.cos(40 * t)
    th, dth = yr + e, dyr + de
    torsion, dtorsion = 2e-4 + 1e-4 * math.sin(90 * t), 9e-3 * math.cos(90 * t)
    return th, dth, th - torsion, dth - dtorsion


def _exact_step(nom, th, dth, q, dq, u, u_prev, h):
    """
    One explicit Euler step of h (s) of the exact model of eq. (4) from (th, dth) under u.

    ``d2theta = b (u - f_hat(dtheta) - tau_fc/gamma)``, tau_fc from eq. (2) at the measured
    torsion and tau_w = the previous command (what the controller's estimate assumes). The link
    moves at its rate dq (it does not enter the surfaces). An Euler step makes the one-step
    difference of a surface its derivative along the model up to O(h) terms that do not contain
    d2theta (which is of order 1e3 rad/s^2 here).
    """
    gam = nom.gear_ratio
    b = 1.0 / (nom.rotor_inertia * gam)
    dd = b * (u - f_nominal(dth, nom.friction) - eq2(th - q, u_prev, nom.harmonic_drive) / gam)
    return th + h * dth, dth + h * dd, q + h * dq, dq


def _meas(gam, th, dth, q, dq):
    return ModuleMeasurement(q, dq, gam * th, gam * dth)


def _insmc_fd_run(nom, gains, sign, t0, steps, every):
    """
    Step INSMC along a prescribed path; every ``every`` steps, probe one exact-model step.

    Returns a list of dicts with the measured ds1/dt, ds2/dt and the closed forms of eq. (16)
    and of the s2 dynamics, and each term's contribution to ds2/dt (rad/s^2).
    """
    gam = nom.gear_ratio
    b = 1.0 / (nom.rotor_inertia * gam)
    h = H_FD
    g = gains
    k1v, k2v = kappa12(g.vgsta)
    ctrl = INSMCController(nom, g, h)
    w_int = np.zeros(4)  # int Y^T s2 dt (eq. 28)
    v_int = 0.0  # int kappa2 phi2 dt (eq. 35)
    u_prev = 0.0
    out = []
    for k in range(steps):
        t = t0 + k * h
        th, dth, q, dq = _path(t, sign)
        u = ctrl.step(_meas(gam, th, dth, q, dq), JointReference(*_reference(t, sign)), t)
        s1, s2 = ctrl.terms["s1"], ctrl.terms["s2"]
        Y = regressor(dth, nom.friction)
        if k > 0 and k % every == 0:
            probe = copy.deepcopy(ctrl)
            th1, dth1, q1, dq1 = _exact_step(nom, th, dth, q, dq, u, u_prev, h)
            r1 = JointReference(*_reference(t + h, sign))
            probe.step(_meas(gam, th1, dth1, q1, dq1), r1, t + h)
            p1, p2 = phi12(s2, g.vgsta.kappa3)
            u01 = -g.uncertainty_bound_nm * sat(s2 / g.epsilon_boundary)
            u02 = -np.asarray(g.adaptation_gain) * w_int
            u03 = np.array(
                [-g.rho_n[n] * sat(Y[n] * s2 / g.epsilon_pn[n]) for n in range(4)]
            )
            reach = g.k3 * sat(s2 / g.epsilon_s)
            _, dyr, ddyr = _reference(t, sign)
            th_s = math.tanh(g.epsilon1 * s1)
            sech2 = 1.0 - th_s * th_s
            tau_w0 = eq2(th - q, 0.0, nom.harmonic_drive)
            ds1 = -g.sigma1 * th_s - dyr
            # the O(h) terms of the one-step differences, from the paper's surfaces (eqs. 8,
            # 11, 17): the Euler-integrated states z1, z2 and theta, dtheta step exactly, so
            # they come from the curvature of y_r (in e1) and of tanh (in y_r2)
            c1 = -0.5 * h * ddyr
            c2 = g.k1 * c1 + g.sigma1 * g.epsilon1 * sech2 * c1
            c2 -= g.sigma1 * g.epsilon1**2 * th_s * sech2 * h * ds1 * ds1
            out.append(
                {
                    "s2": s2,
                    "ds1": (probe.terms["s1"] - s1) / h - c1,
                    "ds1_paper": ds1,
                    "ds2": (probe.terms["s2"] - s2) / h - c2,
                    "ds2_paper": b * (u01 + Y @ (u02 + u03)) - reach - k1v * p1 - v_int,
                    # what dropping one term of the law or of an integrator would change
                    "f_hat": b * f_nominal(dth, nom.friction),
                    "tau_fc_hat": b * eq2(th - q, u_prev, nom.harmonic_drive) / gam,
                    "wave_generator": b * (eq2(th - q, u_prev, nom.harmonic_drive) - tau_w0) / gam,
                    "u01": b * u01,
                    **{f"u02[{n}]": b * Y[n] * u02[n] for n in range(4)},
                    **{f"u03[{n}]": b * Y[n] * u03[n] for n in range(4)},
                    "(k1-k2)de1": (g.k1 - g.k2) * (dth - dyr),
                    "k2 de1 (z2')": g.k2 * (dth - dyr),
                    "drive": (g.sigma1 - g.sigma2) * g.epsilon1 * sech2 * (g.sigma1 * th_s + dyr),
                    "sigma2 (z2')": g.sigma2 * g.epsilon1 * sech2 * (g.sigma1 * th_s + dyr),
                    "reach": reach,
                    "kappa1 phi1": k1v * p1,
                    "int kappa2 phi2": v_int,
                }
            )
        w_int += h * Y * s2
        v_int += h * k2v * phi12(s2, g.vgsta.kappa3)[1]
        u_prev = u
    return out


@pytest.fixture(scope="module")
def insmc_probes(cfg_a):
    nom, gains = _nominal(cfg_a), _insmc_gains(cfg_a)
    probes = []
    for sign, t0 in ((1.0, 0.0), (-1.0, 0.0), (1.0, 0.7), (-1.0, 1.9)):
        probes += _insmc_fd_run(nom, gains, sign, t0, steps=3000, every=250)
    return probes


TOL_S1 = 1e-6  # rad/s: ds1/dt is of order 1, the corrected one-step error ~1e-12
TOL_S2 = 1e-3  # rad/s^2: ds2/dt is of order 1e3, the corrected one-step error ~1e-7


def test_insmc_s1_obeys_eq16(insmc_probes):
    """Eq. (16): ds1/dt = -sigma1 tanh(eps1 s1) - dy_r, whatever the plant does (eqs. 15, 17)."""
    for p in insmc_probes:
        assert p["ds1"] == pytest.approx(p["ds1_paper"], abs=TOL_S1)
    # eq. (16) is not trivially met: ds1/dt is of order 1 here
    assert max(abs(p["ds1_paper"]) for p in insmc_probes) > 100 * TOL_S1


def test_insmc_s2_dynamics_on_the_exact_model(insmc_probes):
    """
    The s2 dynamics of the derivation note, eqs. (19)-(37) with the +b u sign of eq. (4).

    ds2/dt = b (u0^1 + Y (u0^2 + u0^3)) - k3 sat(s2/eps_s) - kappa1 phi1 - int kappa2 phi2:
    f_hat, tau_fc_hat/gamma, (k1 - k2) de1 and the sigmoid term cancel exactly, and the
    integrators z2, w and v are the paper's (eqs. 22, 28, 35).
    """
    for p in insmc_probes:
        assert p["ds2"] == pytest.approx(p["ds2_paper"], abs=TOL_S2), p


def test_every_insmc_term_is_far_above_the_tolerance(insmc_probes):
    """The identity above can see each term: dropping any one moves ds2/dt by >> TOL_S2."""
    keys = [k for k in insmc_probes[0] if k not in ("s2", "ds1", "ds1_paper", "ds2", "ds2_paper")]
    for k in keys:
        assert max(abs(p[k]) for p in insmc_probes) > 50 * TOL_S2, k
    # both signs of s2 and of the rate are visited
    assert min(p["s2"] for p in insmc_probes) < -0.02 < 0.02 < max(p["s2"] for p in insmc_probes)


# ----------------------------------------------------------------------- SMC
def _smc_probes(nom, gains, sign, t0, steps, every):
    gam = nom.gear_ratio
    h = H_FD
    ctrl = SMCController(nom, gains, h)
    u_prev, out = 0.0, []
    for k in range(steps):
        t = t0 + k * h
        th, dth, q, dq = _path(t, sign)
        u = ctrl.step(_meas(gam, th, dth, q, dq), JointReference(*_reference(t, sign)), t)
        if k > 0 and k % every == 0:
            yr, dyr, _ = _reference(t, sign)
            s = (dth - dyr) + gains.lam * (th - yr)  # the surface, from its definition
            probe = copy.deepcopy(ctrl)
            th1, dth1, q1, dq1 = _exact_step(nom, th, dth, q, dq, u, u_prev, h)
            r1 = JointReference(*_reference(t + h, sign))
            probe.step(_meas(gam, th1, dth1, q1, dq1), r1, t + h)
            yr1, dyr1, _ = _reference(t + h, sign)
            s1 = (dth1 - dyr1) + gains.lam * (th1 - yr1)
            out.append((s, (s1 - s) / h, ctrl.terms["s"], dth - dyr))
        u_prev = u
    return out


def test_smc_surface_dynamics_on_the_exact_model(cfg_a):
    """
    The SMC surface obeys ds/dt = -b K sgn(s) on the exact model.

    With s = de + lam e, the law's f_hat, tau_fc_hat/gamma and (1/b)(d2y_r - lam de) cancel the
    exact model (derivation note, "Conventional SMC baseline").
    """
    nom = _nominal(cfg_a)
    gains = dataclasses.replace(_smc(cfg_a.modules[0]), lam=40.0, gain_nm=0.3)
    b = 1.0 / (nom.rotor_inertia * nom.gear_ratio)
    probes = []
    for sign, t0 in ((1.0, 0.0), (-1.0, 0.4), (1.0, 1.3)):
        probes += _smc_probes(nom, gains, sign, t0, steps=800, every=40)
    signs = set()
    for s, ds, s_reported, _ in probes:
        assert s_reported == pytest.approx(s, abs=1e-12)
        assert ds == pytest.approx(-b * gains.gain_nm * sgn(s), abs=TOL_S2)
        signs.add(sgn(s))
    assert signs == {-1.0, 1.0}
    # what a dropped or flipped lam de would add is far above the tolerance
    assert max(abs(gains.lam * de) for *_, de in probes) > 50 * TOL_S2


# ----------------------------------------------------------------------- closed loops, plant
def _one_module_exact(cfg_a, h, nominal_friction=None, gravity=False):
    """
    Return module 1 alone on a fixed base, its truth the nominal model.

    No kinematic error, no position-dependent friction, a negligible wave-generator term: h = 0
    in eq. (4) and the controllers' models are exact up to the plant's smooth sign (1 um/s).
    Without gravity unless asked for (it loads the drive; eq. (2) then carries it).
    """
    m = cfg_a.modules[0]
    nom = m.nominal
    hd = dataclasses.replace(nom.harmonic_drive, k_w0=1e12, kinematic_error=0.0)
    fr = nominal_friction or nom.friction
    fr = dataclasses.replace(fr, f_theta=0.0, f_theta_cycles=0.0, sign_velocity=0.0)
    nominal = dataclasses.replace(nom, harmonic_drive=hd, friction=fr, torque_limit=50.0)
    mod = dataclasses.replace(
        m,
        rotor_inertia=nom.rotor_inertia,
        harmonic_drive=hd,
        friction=dataclasses.replace(fr, sign_velocity=1e-6),
        nominal=nominal,
        torque_limit=50.0,
    )
    cfg = dataclasses.replace(
        cfg_a,
        modules=(mod,),
        gravity=cfg_a.gravity if gravity else (0.0, 0.0, 0.0),
        simulation=dataclasses.replace(cfg_a.simulation, control_period=h, plant_step=h),
    )
    return cfg, mod


def _closed_loop(cfg, ctrl, ref, steps, h, q0, dq0):
    """Run ctrl on the one-module plant from link angle q0 and rate dq0, the drive loaded."""
    plant = Plant(cfg, constrained=False)
    gam = cfg.modules[0].gear_ratio
    plant.consistent_initial_state([q0], [dq0])
    rows = []
    for k in range(steps):
        t = k * h
        q, dq = plant.link_state()
        th, dth = plant.motor_state()
        r = JointReference(*ref(t))
        u = ctrl.step(ModuleMeasurement(q[0], dq[0], th[0], dth[0]), r, t)
        rows.append((t, th[0] / gam, dth[0] / gam, r.position, r.velocity, u, dict(ctrl.terms)))
        plant.advance([u], t, t + h)
    return rows


def test_smc_reaches_its_surface_then_the_error_decays_as_exp_minus_lambda_t(cfg_a):
    """
    SMC reaches s = 0 in |s(0)|/(b K), then e decays as exp(-lam t).

    On the exact one-joint plant ds/dt = -b K sgn(s) gives the reaching time; on s = 0,
    de = -lam e. The link hangs under gravity, so the drive carries about 4 N m that the law's
    tau_fc_hat/gamma of eq. (2) must cancel (0.04 N m on the motor side, 20 % of K).
    """
    h = 1e-4
    cfg, mod = _one_module_exact(cfg_a, h, gravity=True)
    gains = dataclasses.replace(_smc(mod), lam=25.0, gain_nm=0.2)
    ctrl = SMCController(mod.nominal, gains, h)
    b = mod.nominal.b

    def ref(t):
        return 0.3 * math.sin(2 * t), 0.6 * math.cos(2 * t), -1.2 * math.sin(2 * t)

    # start 0.05 rad (plus the static torsion) ahead of the reference, at its rate
    rows = _closed_loop(cfg, ctrl, ref, 3000, h, 0.05, 0.6)
    t = np.array([r[0] for r in rows])
    e = np.array([r[1] - r[3] for r in rows])
    s = np.array([(r[2] - r[4]) + gains.lam * (r[1] - r[3]) for r in rows])
    s0 = s[0]
    assert abs(rows[0][-1]["tau_fc_hat"]) > 3.0  # the drive holds the hanging link
    t_reach = abs(s0) / (b * gains.gain_nm)
    reached = t[np.argmax(np.abs(s) < 0.02 * abs(s0))]
    assert reached == pytest.approx(t_reach, rel=0.05)
    # sliding: |s| stays within the discrete chattering band b K h (times a few)
    after = t > 1.2 * t_reach
    assert np.max(np.abs(s[after])) < 5 * b * gains.gain_nm * h
    # e(t) = e(t1) exp(-lam (t - t1)) on the surface: the log-slope is -lam
    win = (t > 1.5 * t_reach) & (t < 1.5 * t_reach + 3.0 / gains.lam)
    slope = np.polyfit(t[win], np.log(np.abs(e[win])), 1)[0]
    assert slope == pytest.approx(-gains.lam, rel=0.05)


def test_insmc_closed_loop_through_the_plant_keeps_eq16_and_the_s2_identity(cfg_a):
    """
    INSMC through the multibody plant keeps eq. (16) and the s2 identity.

    Every robust term on, the exact one-joint plant, a known motor-side disturbance d: s1
    follows the ODE of eq. (16), integrated here, and ds2/dt = b d + b (u0^1 + Y (u0^2 + u0^3))
    - k3 sat - kappa1 phi1 - int kappa2 phi2 (derivation note).
    """
    h = 1e-4
    fr = _nominal(cfg_a).friction
    cfg, mod = _one_module_exact(cfg_a, h, nominal_friction=fr)
    g = dataclasses.replace(
        _insmc_gains(cfg_a),
        adaptation_gain=(3.0, 2.0, 4.0, 9.0),
        vgsta=dataclasses.replace(
            _insmc(mod).vgsta, rho_v=1.0, epsilon2=0.1, zeta1=0.0, zeta2=0.0, phi=0.5, kappa3=1.0
        ),
    )
    ctrl = INSMCController(mod.nominal, g, h)
    gam, b = mod.gear_ratio, mod.nominal.b
    k1v, k2v = kappa12(g.vgsta)

    def ref(t):
        return 0.4 * t + 0.1 * math.sin(3 * t), 0.4 + 0.3 * math.cos(3 * t), -0.9 * math.sin(3 * t)

    def dist(t):
        return 0.3 * math.sin(20 * t)

    plant = Plant(cfg, constrained=False)
    plant.consistent_initial_state([0.0], [0.4])  # 0.3 rad/s off the reference rate, untwisted
    n = 3000
    s1, s2, dth, expected_wo_int = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(n):
        t = k * h
        q, dq = plant.link_state()
        th, w = plant.motor_state()
        u = ctrl.step(ModuleMeasurement(q[0], dq[0], th[0], w[0]), JointReference(*ref(t)), t)
        s1[k], s2[k], dth[k] = ctrl.terms["s1"], ctrl.terms["s2"], w[0] / gam
        Y = regressor(dth[k], fr)
        u0 = -g.uncertainty_bound_nm * sat(s2[k] / g.epsilon_boundary) + sum(
            -Y[i] * g.rho_n[i] * sat(Y[i] * s2[k] / g.epsilon_pn[i]) for i in range(4)
        )
        expected_wo_int[k] = (
            b * (dist(t) + u0) - g.k3 * sat(s2[k] / g.epsilon_s) - k1v * phi12(s2[k], 1.0)[0]
        )
        plant.advance([u + dist(t)], t, t + h)
    # the two integrals, forward Euler from 0 (eqs. 28, 35)
    Ys = np.array([regressor(x, fr) for x in dth])
    w_int = np.vstack([np.zeros(4), np.cumsum(h * Ys * s2[:, None], axis=0)[:-1]])
    phi2 = np.array([phi12(x, 1.0)[1] for x in s2])
    v_int = np.concatenate([[0.0], np.cumsum(h * k2v * phi2)[:-1]])
    expected = expected_wo_int - b * np.sum(Ys * np.asarray(g.adaptation_gain) * w_int, axis=1)
    expected -= v_int
    # integrated: s2(t) - s2(0) = int_0^t (ds2/dt) dt. With the command held over a period, the
    # law cancels the plant's terms at the period's start only; the mismatch within a period is
    # h/2 times their rate, and it telescopes in the sum to h/2 times their change.
    change = s2 - s2[0]
    integral = np.concatenate([[0.0], np.cumsum(h * expected)[:-1]])
    assert np.max(np.abs(change)) > 0.5  # the disturbance moves s2 far
    assert np.max(np.abs(change - integral)) < 2e-2  # observed: 5e-3, either initialization
    # eq. (16): s1 is fixed by s1(0) and the reference alone; RK4 of the ODE at the same step
    x = s1[0]
    s1_ode = [x]
    for k in range(n - 1):
        t = k * h

        def f(s, tt):
            return -g.sigma1 * math.tanh(g.epsilon1 * s) - ref(tt)[1]

        a1 = f(x, t)
        a2 = f(x + 0.5 * h * a1, t + 0.5 * h)
        a3 = f(x + 0.5 * h * a2, t + 0.5 * h)
        a4 = f(x + h * a3, t + h)
        x += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        s1_ode.append(x)
    np.testing.assert_allclose(s1, s1_ode, atol=5e-3 * np.max(np.abs(s1)))
    assert np.max(np.abs(s1)) > 1e-3
