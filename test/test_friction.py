"""Eq. (3) and the regressor Y of eq. (25)."""

import math
import random

import pytest

from reconfig_insmc.core.friction import (
    FrictionParams,
    friction_law,
    friction_regressor,
    friction_torque,
    nominal_friction,
    sgn,
)


def test_eq3_at_a_hand_computed_point():
    p = FrictionParams(
        b_f=0.02, f_c=0.03, f_s=0.015, f_tau=400.0, f_theta=0.004, f_theta_cycles=200.0
    )
    th, w = 0.1234, -0.05
    expected = (
        0.02 * w
        + (0.03 + 0.015 * math.exp(-400.0 * w * w)) * -1.0
        + 0.004 * math.sin(200.0 * th) * -1.0
    )
    assert friction_torque(th, w, p) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("w", [-0.9, -0.05, -0.003, 0.002, 0.04, 0.7])
def test_Y_is_the_gradient_of_f_in_its_parameters(w):
    par = [0.016, 0.025, 0.012, 330.0]  # b_f, f_c, f_s, f_tau

    def f(x):
        return nominal_friction(w, *x)

    Y = friction_regressor(w, par[2], par[3])
    for n in range(4):
        h = 1e-6 * max(1.0, abs(par[n]))
        up, dn = list(par), list(par)
        up[n] += h
        dn[n] -= h
        fd = (f(up) - f(dn)) / (2 * h)
        assert Y[n] == pytest.approx(fd, rel=1e-6, abs=1e-12), f"component {n}"


def test_smooth_sign_tends_to_the_sign():
    for v_s in (1e-2, 1e-3, 1e-5):
        p = FrictionParams(b_f=0.0, f_c=1.0, f_s=0.0, f_tau=0.0, sign_velocity=v_s)
        assert friction_torque(0.0, 0.05, p) == pytest.approx(
            1.0, abs=2 * math.exp(-2 * 0.05 / v_s)
        )
    assert sgn(0.0) == 0.0 and sgn(-3.0) == -1.0


@pytest.mark.parametrize(
    "p",
    [
        FrictionParams(0.02, 0.03, 0.015, 400.0, 0.004, 200.0, 2e-3),  # the plant's smooth sign
        FrictionParams(0.02, 0.03, 0.015, 400.0, 0.0, 0.0, 2e-3),  # no position term
        FrictionParams(0.016, 0.025, 0.012, 330.0, 0.004, 200.0, 0.0),  # the true sign
        FrictionParams(0.016, 0.025, 0.012, 330.0),
    ],
)
def test_the_plants_compiled_friction_is_the_one_law_bit_for_bit(p):
    """
    The kernel compiles friction_law itself, and its numbers are the Python call's, bit for bit.

    Each value is also held against eq. (3) written out here (the smooth sign where v_s > 0).
    """
    from reconfig_insmc.core import plant_kernel

    assert plant_kernel._friction_law.py_func is friction_law
    args = (p.b_f, p.f_c, p.f_s, p.f_tau, p.f_theta, p.f_theta_cycles, p.sign_velocity)
    rng = random.Random(11)
    for _ in range(2000):
        th = rng.uniform(-4.0, 4.0)
        w = rng.choice([rng.uniform(-1.0, 1.0), rng.uniform(-1e-2, 1e-2), rng.gauss(0.0, 1e-4)])
        assert plant_kernel._friction_law(th, w, *args) == friction_torque(th, w, p)
        s = math.tanh(w / p.sign_velocity) if p.sign_velocity > 0 else sgn(w)
        by_hand = (p.b_f * w + (p.f_c + p.f_s * math.exp(-p.f_tau * w * w)) * s
                   + p.f_theta * math.sin(p.f_theta_cycles * th) * s)
        assert friction_torque(th, w, p) == pytest.approx(by_hand, rel=1e-13, abs=1e-16)
    assert plant_kernel._friction_law(0.3, 0.0, *args) == friction_torque(0.3, 0.0, p) == 0.0


def test_the_controllers_nominal_friction_is_the_plants_law_with_nominal_values():
    """nominal_friction is friction_law with the true sign and no position term, bit for bit."""
    rng = random.Random(5)
    for _ in range(500):
        w = rng.uniform(-1.0, 1.0)
        par = (0.016, 0.025, 0.012, 330.0)
        assert nominal_friction(w, *par) == friction_law(rng.uniform(-4, 4), w, *par, 0.0, 0.0,
                                                         0.0)
        p = FrictionParams(*par)
        assert nominal_friction(w, *par) == friction_torque(0.0, w, p)
