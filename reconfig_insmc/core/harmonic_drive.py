"""
Harmonic-drive transmission torque, eq. (2) of the paper, and its kinematic-error ripple.

Conventions (docs/model.md):

* ``dtheta`` is the torsion of the drive, motor-side angle referred to the link side minus the
  link angle, ``theta_m / gamma - q`` (rad, link side);
* ``tau_fc`` is the torque the flexspline puts on the link (N m, link side);
* ``tau_w`` is the wave-generator torque (N m, motor side).

Eq. (2) gives ``tau_fc`` from ``dtheta`` and ``tau_w``::

    tau_fc = (1/c_f) tan(c_f k_f0 (dtheta - sgn(tau_w)(1 - exp(-c_w |tau_w|)) / (gamma c_w k_w0)))

Its inverse in ``dtheta`` is explicit (:func:`torsion_from_torque`). The controller evaluates
eq. (2) with ``tau_w`` = its last command (:func:`torque_estimate`); the plant uses the true
wave-generator torque ``tau_w = tau_fc / gamma`` (:func:`torque_true`), which makes
``dtheta(tau_fc)`` strictly increasing, so the plant torque is the unique root of the inverse.

All functions take plain floats: they sit in the plant's inner loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

HALF_PI = 0.5 * math.pi


class HarmonicDriveOverload(ArithmeticError):
    """The argument of tan() in eq. (2) left (-pi/2, pi/2): the torsion exceeds the range."""

    def __init__(self, dtheta: float, limit: float, where: str = ""):
        self.dtheta = dtheta
        self.limit = limit
        super().__init__(
            f"harmonic-drive overload{(' in ' + where) if where else ''}: torsion "
            f"{dtheta:.6g} rad is outside the model's range |dtheta| < {limit:.6g} rad "
            "(eq. 2, tan argument past pi/2)"
        )


@dataclass(frozen=True)
class HarmonicDriveParams:
    """
    Parameters of eq. (2).

    k_f0: low-torque torsional stiffness (N m/rad, link side).
    c_f: stiffening coefficient (1/(N m)); tangent stiffness is ``k_f0 (1 + c_f^2 tau^2)``.
    k_w0: wave-generator compliance scale (N m/rad).
    c_w: wave-generator saturation rate (1/(N m), of the motor-side tau_w).
    gamma: gear ratio (-).
    kinematic_error: amplitude of the kinematic error (rad, link side), true plant only.
    kinematic_error_phase: its phase (rad).
    """

    k_f0: float
    c_f: float
    k_w0: float
    c_w: float
    gamma: float
    kinematic_error: float = 0.0
    kinematic_error_phase: float = 0.0


# ----------------------------------------------------------------------------- the laws
# Eq. (2), its inverse and the kinematic error, each written once, on plain floats and ``math``:
# the plant's compiled kernel (:mod:`reconfig_insmc.core.plant_kernel`) compiles these very
# functions, and every Python caller (the controllers' estimate, the functions below) calls them.


def offset_law(tau_w: float, c_w: float, wg: float) -> tuple[float, float]:
    """
    Wave-generator offset of eq. (2) (rad, link side), and ``exp(-c_w |tau_w|)``.

    ``sgn(tau_w) (1 - exp(-c_w |tau_w|)) wg`` with ``wg = 1/(gamma c_w k_w0)`` (rad), its bound;
    tau_w (N m, motor side), c_w (1/(N m)).
    """
    e = math.exp(-c_w * abs(tau_w))
    off = wg * (1.0 - e)
    return (off if tau_w >= 0.0 else -off), e


def torque_law(dtheta: float, tau_w: float, cf: float, cfk: float, c_w: float, wg: float,
               margin: float) -> tuple[float, bool]:
    """
    Eq. (2): ``tau_fc = (1/c_f) tan(c_f k_f0 (dtheta - offset(tau_w)))`` (N m), and a flag.

    dtheta (rad), tau_w (N m); cf = c_f (1/(N m)), cfk = c_f k_f0 (1/rad), c_w and wg as in
    :func:`offset_law`. Where the tan() argument leaves (-(pi/2 - margin), pi/2 - margin) it
    is held at that bound and the flag is True (the caller decides: an error, or a named event).
    """
    arg = cfk * (dtheta - offset_law(tau_w, c_w, wg)[0])
    lim = HALF_PI - margin
    if -lim < arg < lim:
        return math.tan(arg) / cf, False
    arg = lim if arg > 0 else -lim
    return math.tan(arg) / cf, True


def torsion_law(tau_fc: float, tau_w: float, cf: float, cfk: float, c_w: float,
                wg: float) -> tuple[float, float]:
    """
    Inverse of eq. (2) in the torsion: dtheta (rad) giving tau_fc (N m) at tau_w (N m).

    ``atan(c_f tau_fc) / (c_f k_f0) + offset(tau_w)``; also returns ``exp(-c_w |tau_w|)``.
    """
    off, e = offset_law(tau_w, c_w, wg)
    return math.atan(cf * tau_fc) / cfk + off, e


def ripple_law(theta_m: float, amplitude: float, phase: float) -> tuple[float, float]:
    """
    Kinematic error of the drive (rad, link side) and its derivative in theta_m (rad/rad).

    ``A sin(2 theta_m + phase)``, two cycles per wave-generator revolution; theta_m (rad) is
    the motor (wave-generator) angle. It shifts the effective torsion to
    ``theta_m/gamma - q - e_k``, which gives the torque ripple tau_u of eq. (5).
    """
    if amplitude == 0.0:
        return 0.0, 0.0
    arg = 2.0 * theta_m + phase
    return amplitude * math.sin(arg), 2.0 * amplitude * math.cos(arg)


def drive_constants(p: HarmonicDriveParams) -> tuple[float, ...]:
    """
    Return the true drive's constants (cf, k, cfk, c_w, 1/gamma, wg, wg_slope, limit).

    cf = c_f (1/(N m)), k = k_f0 (N m/rad), cfk = c_f k_f0 (1/rad), c_w (1/(N m)), wg =
    1/(gamma c_w k_w0) (rad), wg_slope = 1/(gamma^2 k_w0) (rad/(N m)) and the range limit
    pi/(2 cfk) + wg (rad): what :func:`drive_root` and the plant's kernel take.
    """
    gam = p.gamma
    cfk = p.c_f * p.k_f0
    wg = 1.0 / (gam * p.c_w * p.k_w0)
    return (p.c_f, p.k_f0, cfk, p.c_w, 1.0 / gam, wg, 1.0 / (gam * gam * p.k_w0),
            HALF_PI / cfk + wg)


# ----------------------------------------------------------------------------- with params
def wave_generator_offset(tau_w: float, p: HarmonicDriveParams) -> float:
    """
    Torsion offset of the wave generator in eq. (2) (rad, link side): :func:`offset_law`.

    ``sgn(tau_w) (1 - exp(-c_w |tau_w|)) / (gamma c_w k_w0)``; bounded by ``1/(gamma c_w k_w0)``.
    """
    return offset_law(tau_w, p.c_w, 1.0 / (p.gamma * p.c_w * p.k_w0))[0]


def estimate_constants(p: HarmonicDriveParams, margin: float = 1e-3) -> tuple:
    """Return :func:`torque_law`'s constants (cf, cfk, c_w, wg, margin) of the drive ``p``."""
    return p.c_f, p.c_f * p.k_f0, p.c_w, 1.0 / (p.gamma * p.c_w * p.k_w0), margin


def torque_estimate_clamped(
    dtheta: float, tau_w: float, p: HarmonicDriveParams, margin: float = 1e-3
) -> tuple[float, bool]:
    """
    Eq. (2) as the controller evaluates it, with the tan() argument clamped to its domain.

    Returns (tau_fc_hat (N m), out_of_domain). Out of domain the argument is held at
    +-(pi/2 - margin): the estimate is large but finite, and the caller records a named event.
    The controllers bind :func:`estimate_constants` once and call :func:`torque_law`.
    """
    return torque_law(dtheta, tau_w, *estimate_constants(p, margin))


def torque_estimate(dtheta: float, tau_w: float, p: HarmonicDriveParams) -> float:
    """
    Eq. (2): harmonic-drive output torque tau_fc (N m) from torsion (rad) and tau_w (N m).

    Raises :class:`HarmonicDriveOverload` when the tan() argument is outside (-pi/2, pi/2).
    """
    tau, out = torque_estimate_clamped(dtheta, tau_w, p, 0.0)
    if out:
        raise HarmonicDriveOverload(dtheta, torsion_limit(p, tau_w), "eq. (2) estimate")
    return tau


def torsion_limit(p: HarmonicDriveParams, tau_w: float = 0.0) -> float:
    """Largest torsion (rad) for which eq. (2) is defined, given tau_w (N m)."""
    return HALF_PI / (p.c_f * p.k_f0) + abs(wave_generator_offset(tau_w, p))


def torsion_from_torque(tau_fc: float, tau_w: float, p: HarmonicDriveParams) -> float:
    """Inverse of eq. (2) in the torsion: dtheta (rad) giving tau_fc (N m) at tau_w (N m)."""
    return torsion_law(tau_fc, tau_w, p.c_f, p.c_f * p.k_f0, p.c_w,
                       1.0 / (p.gamma * p.c_w * p.k_w0))[0]


def torsion_true(tau_fc: float, p: HarmonicDriveParams) -> float:
    """
    Torsion (rad) of the true drive, tau_w = tau_fc / gamma (inverse of :func:`torque_true`).

    :func:`torsion_law` with the true drive's constants, as :func:`drive_root` evaluates it.
    """
    cf, _, cfk, c_w, inv_gam, wg, _, _ = drive_constants(p)
    return torsion_law(tau_fc, tau_fc * inv_gam, cf, cfk, c_w, wg)[0]


def torque_true(dtheta: float, p: HarmonicDriveParams, guess: float = 0.0) -> float:
    """
    Return the true harmonic-drive torque (N m): the root of ``torsion_true(tau) = dtheta``.

    Eq. (2) with the true wave-generator torque tau_w = tau_fc/gamma. ``torsion_true`` is strictly
    increasing and bounded, so the root exists and is unique for ``|dtheta| <`` the drive's range;
    it is found by safeguarded Newton iteration from ``guess`` (a bracket is kept, and a step that
    leaves it is replaced by bisection). Raises :class:`HarmonicDriveOverload` outside the range.
    """
    return TrueDrive(p).solve(dtheta, guess)[0]


class TrueDrive:
    """
    One true drive, eq. (2) at tau_w = tau_fc/gamma, as the plant evaluates it many times.

    The constants of the root finding are computed once, and :meth:`torque` starts the Newton
    iteration from a second-order Taylor prediction along the last root it found (torsions in
    the plant's inner loop are a fraction of a millisecond apart), so that one residual
    evaluation usually suffices.
    """

    __slots__ = ("cf", "k", "cfk", "c_w", "inv_gamma", "wg", "wg_slope", "limit", "tau",
                 "dtheta", "d1", "d2")

    def __init__(self, p: HarmonicDriveParams):
        (self.cf, self.k, self.cfk, self.c_w, self.inv_gamma, self.wg, self.wg_slope,
         self.limit) = drive_constants(p)
        # the last root tau (N m) at torsion dtheta (rad), and the first two derivatives of the
        # inverse there: dtau/d(dtheta) and half the second derivative
        self.tau = 0.0
        self.dtheta = 0.0
        self.d1 = 1.0 / (1.0 / self.k + self.wg_slope)
        self.d2 = 0.0

    def solve(self, dtheta: float, guess: float) -> tuple[float, float]:
        """
        Root of ``torsion_true(tau) = dtheta`` (eq. 2) by Newton iteration from ``guess``.

        Returns (tau (N m), d(dtheta)/d(tau) (rad/(N m)) at the last iterate).
        """
        self.tau, self.dtheta, self.d2 = guess, dtheta, 0.0
        tau = self.torque(dtheta)
        return tau, 1.0 / self.d1

    def torque(self, dtheta: float) -> float:
        """
        Return the true torque of eq. (2) (N m) at torsion dtheta (rad), the inverse's root.

        :func:`drive_root` from the prediction along the last root. Raises
        :class:`HarmonicDriveOverload` outside the drive's range.
        """
        limit = self.limit
        if not -limit < dtheta < limit:  # also catches NaN
            raise HarmonicDriveOverload(dtheta, limit, "true drive")
        self.tau, self.d1, self.d2 = drive_root(
            dtheta, self.tau, self.dtheta, self.d1, self.d2, self.cf, self.k, self.cfk,
            self.c_w, self.inv_gamma, self.wg, self.wg_slope,
        )
        self.dtheta = dtheta
        return self.tau


def drive_root(
    dtheta: float,
    tau0: float,
    dtheta0: float,
    d1: float,
    d2: float,
    cf: float,
    k: float,
    cfk: float,
    c_w: float,
    inv_gamma: float,
    wg: float,
    wg_slope: float,
) -> tuple[float, float, float]:
    """
    Eq. (2)'s true torque at torsion dtheta (rad): the root of ``torsion_true(tau) = dtheta``.

    The one implementation of the root, which the plant's compiled kernel compiles as it is
    (:mod:`reconfig_insmc.core.plant_kernel`) and :class:`TrueDrive` calls. The residual is
    :func:`torsion_law` at tau_w = tau/gamma; its slope, the drive's compliance, is
    ``1/(k_f0 (1 + (c_f tau)^2)) + exp(-c_w |tau|/gamma) wg_slope`` (rad/(N m)). The constants
    are :func:`drive_constants`'. The warm start is the last root tau0 (N m) at torsion
    dtheta0 (rad) and the inverse's first two derivatives there, d1 = dtau/d(dtheta) and d2 =
    half the second; the start is the second-order prediction along them.

    One Newton step is taken; when it is not already below the tolerance, the safeguarded
    iteration takes over (a bracket is kept, and a step that leaves it is replaced by
    bisection; the error after a step is about the step squared). Returns (tau (N m), d1, d2)
    at the root, the next warm start. The caller checks the drive's range first.
    """
    step = dtheta - dtheta0
    tau = tau0 + step * (d1 + d2 * step)
    r, e = torsion_law(tau, tau * inv_gamma, cf, cfk, c_w, wg)
    r -= dtheta
    ct = cf * tau
    g = 1.0 + ct * ct
    slope = 1.0 / (k * g) + e * wg_slope
    new = tau - r / slope
    if abs(new - tau) > 1e-9 * (1.0 + abs(tau)):  # safeguarded Newton iteration from tau
        lo, hi = -math.inf, math.inf
        for _ in range(80):
            r, e = torsion_law(tau, tau * inv_gamma, cf, cfk, c_w, wg)
            r -= dtheta
            ct = cf * tau
            g = 1.0 + ct * ct
            slope = 1.0 / (k * g) + e * wg_slope
            if r == 0.0:
                new = tau
                break
            if r > 0.0:
                hi = tau
            else:
                lo = tau
            new = tau - r / slope
            if not lo < new < hi:
                if lo == -math.inf:
                    new = hi - 2.0 * abs(hi) - 1.0
                elif hi == math.inf:
                    new = lo + 2.0 * abs(lo) + 1.0
                else:
                    new = 0.5 * (lo + hi)
            if abs(new - tau) <= 1e-9 * (1.0 + abs(tau)):
                break
            tau = new
    # the inverse's derivatives at the last iterate tau, for the next prediction:
    # dtau/d(dtheta) = 1/f', and d2tau/d(dtheta)^2 = -f''/f'^3 with f'' the slope's derivative
    ewa = c_w * inv_gamma * e * wg_slope
    curv = -2.0 * cf * ct / (k * g * g) - (ewa if tau >= 0.0 else -ewa)
    d1 = 1.0 / slope
    return new, d1, -0.5 * curv * d1 * d1 * d1


def torque_true_energy(dtheta: float, p: HarmonicDriveParams, tau: float | None = None) -> float:
    """
    Elastic energy stored in the true drive at torsion dtheta (J), closed form.

    ``U = tau*dtheta - integral_0^tau torsion_true(t) dt`` (Legendre transform of the inverse),
    with the integral in closed form.
    """
    if tau is None:
        tau = torque_true(dtheta, p)
    cf, k = p.c_f, p.k_f0
    a = p.c_w / p.gamma
    ct = cf * tau
    int_atan = (tau * math.atan(ct) - math.log1p(ct * ct) / (2.0 * cf)) / (cf * k)
    at = abs(tau)
    int_wg = (at - (1.0 - math.exp(-a * at)) / a) / (p.gamma * p.c_w * p.k_w0)
    return tau * dtheta - int_atan - int_wg


def kinematic_error(theta_m: float, p: HarmonicDriveParams) -> float:
    """Kinematic error (rad, link side) at the motor angle theta_m (rad): :func:`ripple_law`."""
    return ripple_law(theta_m, p.kinematic_error, p.kinematic_error_phase)[0]


def kinematic_error_derivative(theta_m: float, p: HarmonicDriveParams) -> float:
    """d(kinematic_error)/d(theta_m) (rad/rad): :func:`ripple_law`'s second value."""
    return ripple_law(theta_m, p.kinematic_error, p.kinematic_error_phase)[1]
