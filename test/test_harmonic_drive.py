"""Eq. (2), its inverse, the true drive's implicit form, its energy, the kinematic error."""

import math

import numpy as np
import pytest

from reconfig_insmc.core.harmonic_drive import torque_estimate_clamped
from reconfig_insmc.core.harmonic_drive import (
    HarmonicDriveOverload,
    HarmonicDriveParams,
    TrueDrive,
    kinematic_error,
    kinematic_error_derivative,
    torque_estimate,
    torque_true,
    torque_true_energy,
    torsion_from_torque,
    torsion_limit,
    torsion_true,
    wave_generator_offset,
)

P = HarmonicDriveParams(
    k_f0=1.3e4,
    c_f=0.016,
    k_w0=3.5,
    c_w=10.0,
    gamma=100.0,
    kinematic_error=1e-4,
    kinematic_error_phase=0.3,
)
rng = np.random.default_rng(7)


def test_eq2_matches_the_printed_formula_at_a_hand_computed_point():
    # tau = (1/c_f) tan(c_f k_f0 (d - sgn(tw)(1 - exp(-c_w|tw|))/(gamma c_w k_w0))), by hand:
    d, tw = 2.0e-3, 0.2
    off = (1.0 - math.exp(-10.0 * 0.2)) / (100.0 * 10.0 * 3.5)  # 2.4704e-4 rad
    expected = math.tan(0.016 * 1.3e4 * (d - off)) / 0.016
    assert torque_estimate(d, tw, P) == pytest.approx(expected, rel=1e-14)
    assert wave_generator_offset(-tw, P) == pytest.approx(-off, rel=1e-14)


@pytest.mark.parametrize("trial", range(50))
def test_eq2_and_its_inverse_round_trip(trial):
    tw = rng.uniform(-0.5, 0.5)
    tau = rng.uniform(-150.0, 150.0)
    d = torsion_from_torque(tau, tw, P)
    assert torque_estimate(d, tw, P) == pytest.approx(tau, rel=1e-10, abs=1e-9)
    lim = torsion_limit(P, tw)
    dd = rng.uniform(-0.99, 0.99) * (lim - abs(wave_generator_offset(tw, P)))
    assert torsion_from_torque(torque_estimate(dd, tw, P), tw, P) == pytest.approx(
        dd, rel=1e-10, abs=1e-15
    )


def test_small_torsion_is_the_linear_spring():
    # c_f -> 0 and no wave-generator term: tau = k_f0 dtheta
    lin = HarmonicDriveParams(k_f0=1.3e4, c_f=1e-9, k_w0=1e12, c_w=10.0, gamma=100.0)
    for d in (-1e-3, 1e-5, 2e-3):
        assert torque_estimate(d, 0.0, lin) == pytest.approx(1.3e4 * d, rel=1e-9)


@pytest.mark.parametrize("d", [-7e-3, -1e-3, -1e-7, 0.0, 3e-9, 5e-4, 4e-3, 7.5e-3])
def test_true_torque_is_eq2_at_its_own_wave_generator_torque(d):
    tau = torque_true(d, P)
    # the fixed point: eq. (2) evaluated with tau_w = tau/gamma returns tau
    assert torque_estimate(d, tau / P.gamma, P) == pytest.approx(tau, rel=1e-9, abs=1e-9)
    assert torsion_true(tau, P) == pytest.approx(d, abs=1e-17)


def test_true_torque_does_not_depend_on_the_guess():
    for guess in (-500.0, 0.0, 3.0, 1e4):
        assert torque_true(3e-3, P, guess) == pytest.approx(torque_true(3e-3, P), rel=1e-12)


def test_overload_is_a_named_error_never_nan():
    lim = math.pi / 2 / (P.c_f * P.k_f0) + 1 / (P.gamma * P.c_w * P.k_w0)
    with pytest.raises(HarmonicDriveOverload, match="overload"):
        torque_true(1.0001 * lim, P)
    with pytest.raises(HarmonicDriveOverload):
        torque_true(float("nan"), P)
    with pytest.raises(HarmonicDriveOverload):
        torque_estimate(0.02, 0.0, P)
    tau, out = torque_estimate_clamped(0.02, 0.0, P)
    assert out and math.isfinite(tau) and tau > 0


def test_energy_is_the_integral_of_the_torque():
    # dU/d(dtheta) = tau: central differences of the closed form against the Newton torque
    for d in (-5e-3, -2e-4, 1e-4, 3e-3, 6e-3):
        h = 1e-8
        dU = (torque_true_energy(d + h, P) - torque_true_energy(d - h, P)) / (2 * h)
        assert dU == pytest.approx(torque_true(d, P), rel=1e-5)
    assert torque_true_energy(0.0, P) == 0.0
    # and against a quadrature of tau(dtheta)
    x = np.linspace(0.0, 4e-3, 4001)
    taus = np.array([torque_true(v, P) for v in x])
    assert np.trapezoid(taus, x) == pytest.approx(torque_true_energy(4e-3, P), rel=1e-6)


def test_kinematic_error_derivative():
    for th in (0.0, 1.3, -20.0):
        h = 1e-6
        fd = (kinematic_error(th + h, P) - kinematic_error(th - h, P)) / (2 * h)
        assert kinematic_error_derivative(th, P) == pytest.approx(fd, rel=1e-6)
    # two cycles per wave-generator revolution
    assert kinematic_error(0.1 + math.pi, P) == pytest.approx(kinematic_error(0.1, P), abs=1e-18)


def test_warm_started_drive_follows_a_path_of_torsions():
    # the plant's TrueDrive, called along a path (small steps, jumps, sign changes, near the
    # range), against the explicit inverse torsion_true and the cold-started torque_true
    drive = TrueDrive(P)
    lim = math.pi / 2 / (P.c_f * P.k_f0) + 1 / (P.gamma * P.c_w * P.k_w0)  # the true drive's range
    path = np.concatenate(
        [
            np.cumsum(rng.normal(0.0, 2e-6, 400)),
            rng.uniform(-0.99, 0.99, 100) * lim,
            np.linspace(-0.995 * lim, 0.995 * lim, 50),
            [0.0, 1e-12, -1e-12, 0.0],
        ]
    )
    for d in path:
        tau = drive.torque(float(d))
        assert torsion_true(tau, P) == pytest.approx(d, abs=1e-17, rel=1e-12)
        assert tau == pytest.approx(torque_true(float(d), P), rel=1e-12, abs=1e-12)
    with pytest.raises(HarmonicDriveOverload):
        drive.torque(1.0001 * lim)


@pytest.mark.parametrize("d0", [-5e-3, -3e-4, 2e-5, 1e-3, 6e-3])
def test_the_warm_start_prediction_is_second_order(d0):
    # after a root at d0, the prediction tau + D (d1 + d2 D) of the root at d0 + D has an error
    # of order D^3 (d1, d2: the inverse's first two Taylor coefficients); halving D divides it
    # by 8 (a wrong curvature would leave an O(D^2) error: a factor 4)
    drive = TrueDrive(P)
    drive.torque(d0)
    errs = []
    for D in (4e-5, 2e-5, 1e-5):
        if d0 < 0.0 < d0 + D:
            D = -D  # stay on one side of tau = 0, where the drive's curvature jumps
        pred = drive.tau + D * (drive.d1 + drive.d2 * D)
        errs.append(abs(pred - torque_true(d0 + D, P)))
    assert errs[0] > 1e-10  # the third-order term is measurable at these steps
    assert 6.0 < errs[0] / errs[1] < 10.0 and 6.0 < errs[1] / errs[2] < 10.0
