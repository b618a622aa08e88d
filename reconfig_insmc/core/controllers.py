"""
Decentralized joint controllers: INSMC (eqs. 7-37, as read in the derivation note) and SMC.

A controller object sees only its own module: link-side and motor-side angle and velocity, its
own reference, its own last command and the time. It keeps its integral states itself. Its
:meth:`step` is what the ROS module node calls each control period. This module imports only
``math``, ``numpy``-free helpers of this package and the standard library, so that the module
node stays light.

Sign convention (derivation note): with theta = theta_m/gamma, eq. (4) reads
``d2theta = Fr + Psi + h + b u`` with ``b = 1/(I_m gamma)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from reconfig_insmc.core.friction import FrictionParams, friction_regressor, nominal_friction, sgn
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams, torque_estimate_clamped


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class NominalModel:
    """What a module's controller believes about its own module."""

    rotor_inertia: float  # I_m (kg m^2)
    gear_ratio: float  # gamma (-)
    harmonic_drive: HarmonicDriveParams
    friction: FrictionParams  # true sign, no position term
    torque_limit: float  # N m (motor side)

    @property
    def b(self) -> float:
        """Input gain b = 1/(I_m gamma) of eq. (4) (1/(kg m^2))."""
        return 1.0 / (self.rotor_inertia * self.gear_ratio)


@dataclass(frozen=True)
class VGSTAGains:
    """Design constants of the variable-gain super-twisting term (eq. 33, 36)."""

    rho_v: float
    epsilon2: float
    zeta1: float
    zeta2: float
    phi: float
    kappa3: float


@dataclass(frozen=True)
class INSMCGains:
    """INSMC gains (derivation note names). adaptation_gain is Gamma (the print's k3 of eq. 28)."""

    k1: float
    k2: float
    sigma1: float
    sigma2: float
    epsilon1: float
    k3: float
    epsilon_s: float
    uncertainty_bound_nm: float
    rho_n: tuple[float, float, float, float]
    epsilon_boundary: float
    epsilon_pn: tuple[float, float, float, float]
    adaptation_gain: tuple[float, float, float, float]
    vgsta: VGSTAGains
    initialization: str = "converging"  # z(0): "converging" (D13) or "paper" (eq. 8, 10)


@dataclass(frozen=True)
class SMCGains:
    """Conventional SMC: s = de + lam e; u = ... - gain_nm sgn(s)."""

    lam: float
    gain_nm: float


class ModuleMeasurement(NamedTuple):
    """
    One module's encoders.

    Link angle q (rad) and rate (rad/s), motor angle theta_m (rad, motor side, before the gear)
    and rate (rad/s). A named tuple, as :class:`JointReference`: immutable like a frozen
    dataclass, and built in about a third of its time (a loop builds one a module and step).
    """

    q: float
    dq: float
    theta_m: float
    dtheta_m: float


class JointReference(NamedTuple):
    """The module's own reference y_r (rad), dy_r/dt (rad/s), d2y_r/dt2 (rad/s^2)."""

    position: float
    velocity: float
    acceleration: float


class MeasurementError(ValueError):
    """A measurement or reference the controller cannot use (non-finite, wrong size)."""


# --------------------------------------------------------------------------- small laws
def sat(x: float) -> float:
    """Saturate at 1: sgn(x) for |x| > 1, x otherwise (eq. 30 with the boundary folded in)."""
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


def vgsta_gains(
    g: VGSTAGains, zeta1: float | None = None, zeta2: float | None = None
) -> tuple[float, float]:
    """
    Eq. (36): variable gains (kappa1, kappa2) of the super-twisting term.

    ``zeta1``/``zeta2`` are the bounds of eq. (32) at the current time (default: the constants
    in ``g``). Units follow the s2 channel (rad/s, rad/s^2).
    """
    e2, rv = g.epsilon2, g.rho_v
    z1 = g.zeta1 if zeta1 is None else zeta1
    z2 = g.zeta2 if zeta2 is None else zeta2
    k1 = (1.0 / rv) * (
        (2.0 * e2 * z1 + z2) ** 2 / (4.0 * e2)
        + 2.0 * e2 * z2
        + e2
        + (2.0 * e2 + z1) * (rv + 4.0 * e2 * e2)
    ) + g.phi
    k2 = rv + 4.0 * e2 * e2 + 2.0 * e2 * k1
    return k1, k2


def vgsta_phi(s: float, kappa3: float) -> tuple[float, float]:
    """Eq. (33): (phi1(s), phi2(s)) of the super-twisting algorithm."""
    r = math.sqrt(abs(s))
    sg = sgn(s)
    phi1 = r * sg + kappa3 * s
    phi2 = 0.5 * sg + 1.5 * kappa3 * r * sg + kappa3 * kappa3 * s
    return phi1, phi2


@dataclass
class ControllerEvent:
    t: float
    kind: str
    detail: str


def _check_finite(meas: ModuleMeasurement, ref: JointReference, t: float) -> None:
    """Raise MeasurementError naming every non-finite input (one sum when all are finite)."""
    vals = (
        meas.q,
        meas.dq,
        meas.theta_m,
        meas.dtheta_m,
        ref.position,
        ref.velocity,
        ref.acceleration,
        t,
    )
    if math.isfinite(sum(vals)):  # all finite (a sum that overflows is checked one by one)
        return
    names = (
        "q",
        "dq",
        "theta_m",
        "dtheta_m",
        "ref.position",
        "ref.velocity",
        "ref.acceleration",
        "t",
    )
    bad = [n for n, v in zip(names, vals) if not math.isfinite(v)]
    if bad:
        raise MeasurementError(f"non-finite input: {', '.join(bad)}")


class _Base:
    kind = "base"
    TERM_NAMES: tuple[str, ...] = ()  # the names of :attr:`terms`, in the order a step keeps them

    def __init__(self, nominal: NominalModel, period: float):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"control period must be positive, got {period!r}")
        self.nominal = nominal
        self.h = float(period)
        self.events: list[ControllerEvent] = []
        self.reset()

    def reset(self) -> None:
        self.last_u = 0.0
        self.saturated = False
        self._term_values: tuple[float, ...] = ()
        self._hd_out = False
        self._sat_on = False

    @property
    def terms(self) -> dict[str, float]:
        """
        Return the last step's terms by name (errors in rad, rad/s; torques in N m), {} before one.

        A step keeps their values as a tuple; the dict is built only when asked for.
        """
        return dict(zip(self.TERM_NAMES, self._term_values))

    def _tau_hat(self, meas: ModuleMeasurement, theta: float, t: float) -> float:
        tau, out = torque_estimate_clamped(
            theta - meas.q, self.last_u, self.nominal.harmonic_drive
        )
        if out and not self._hd_out:
            self.events.append(
                ControllerEvent(
                    t,
                    "hd_model_out_of_domain",
                    f"torsion {theta - meas.q:.4g} rad outside eq. (2)'s tan domain; "
                    "estimate clamped",
                )
            )
        self._hd_out = out
        return tau

    def _limit(self, u: float, t: float) -> float:
        lim = self.nominal.torque_limit
        self.saturated = abs(u) > lim
        if self.saturated and not self._sat_on:
            self.events.append(
                ControllerEvent(
                    t, "command_saturated", f"command {u:.4g} N m clipped to +-{lim:g} N m"
                )
            )
        self._sat_on = self.saturated
        u = u if u < lim else lim  # min(lim, u), then max(-lim, u): the builtins cost more here
        return u if u > -lim else -lim


INITIALIZATIONS = ("converging", "paper")


def initial_integral_states(
    g: INSMCGains, e1: float, theta_rate: float
) -> tuple[float, float]:
    """
    Return the integral states (z1(0), z2(0)) at the first step after a reset.

    z1(0) = -e1(0) (eq. 8) in both cases, so s1(0) = 0. ``paper``: z2(0) = -e2(0) (eq. 10), so
    s2(0) = 0; integrating (15) and (22) then gives, on s2 = 0,
    ``de1 + (k1 - k2) e1 = -dy_r - (sigma1 - sigma2) tanh(eps1 s1) + de1(0) + dy_r(0)
    + (k1 - k2) e1(0)``: the initial error is held. ``converging`` (docs/model.md, D13):
    z2(0) = -k2 e1(0) - sigma2 tanh(eps1 s1(0)) removes that constant, so s2 = 0 implies
    e1 -> 0, at the price of s2(0) = dtheta(0) + (k1 - k2) e1(0), a reaching phase.
    """
    z1 = -e1
    if g.initialization == "paper":
        return z1, -(theta_rate + g.k1 * e1)  # -e2(0), with s1(0) = 0
    return z1, -g.k2 * e1  # sigma2 tanh(eps1 s1(0)) = 0 since s1(0) = 0


class INSMCController(_Base):
    """
    Decentralized integral nested sliding-mode controller for one module (eq. 7-37).

    ``step`` returns the motor torque command (N m). Integral states (z1, z2, the adaptive
    integral of eq. 28 and the super-twisting integral of eq. 35) are integrated by forward
    Euler over the control period.
    """

    kind = "insmc"
    TERM_NAMES = (
        "e1", "de1", "s1", "s2", "e2", "z1", "z2", "u0", "u1", "u2", "u01", "yu0", "fhat",
        "tau_fc_hat", "reach", "st_prop", "st_int", "u_raw",
    )

    def __init__(self, nominal: NominalModel, gains: INSMCGains, period: float):
        if gains.initialization not in INITIALIZATIONS:
            raise ValueError(
                f"initialization must be one of {', '.join(INITIALIZATIONS)}, "
                f"got {gains.initialization!r}"
            )
        self.g = gains
        self.kappa1, self.kappa2 = vgsta_gains(gains.vgsta)
        super().__init__(nominal, period)

    def reset(self) -> None:
        super().reset()
        self.started = False
        self.z1 = 0.0
        self.z2 = 0.0
        self.w = [0.0, 0.0, 0.0, 0.0]  # integral of Y^T s2 (eq. 28)
        self.v = 0.0  # integral of kappa2 phi2 (eq. 35)

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        _check_finite(meas, ref, t)
        g, nom, h = self.g, self.nominal, self.h
        gamma = nom.gear_ratio
        binv = nom.rotor_inertia * gamma  # 1/b
        theta = meas.theta_m / gamma
        dtheta = meas.dtheta_m / gamma
        # surfaces, eq. (7)-(18)
        e1 = theta - ref.position
        de1 = dtheta - ref.velocity
        if not self.started:  # the first step after a reset (D13)
            self.z1, self.z2 = initial_integral_states(g, e1, dtheta)
            self.started = True
        s1 = e1 + self.z1
        th = math.tanh(g.epsilon1 * s1)
        sech2 = 1.0 - th * th
        yr2 = -g.k1 * e1 - g.sigma1 * th
        e2 = dtheta - yr2
        s2 = e2 + self.z2
        # u0: friction compensation, eq. (24)-(28)
        fr = nom.friction
        fhat = nominal_friction(dtheta, fr.b_f, fr.f_c, fr.f_s, fr.f_tau)
        Y = friction_regressor(dtheta, fr.f_s, fr.f_tau)
        u01 = -g.uncertainty_bound_nm * sat(s2 / g.epsilon_boundary)
        yu = 0.0
        for n in range(4):
            u02 = -g.adaptation_gain[n] * self.w[n]
            u03 = -g.rho_n[n] * sat(Y[n] * s2 / g.epsilon_pn[n])
            yu += Y[n] * (u02 + u03)
        u0 = fhat + u01 + yu
        # u1: harmonic-drive torque and surface terms, eq. (29) corrected
        tau_hat = self._tau_hat(meas, theta, t)
        drive = (g.sigma1 - g.sigma2) * g.epsilon1 * sech2 * (g.sigma1 * th + ref.velocity)
        reach = g.k3 * sat(s2 / g.epsilon_s)
        u1 = tau_hat / gamma + binv * (-(g.k1 - g.k2) * de1 + drive - reach)
        # u2: variable-gain super twisting, eq. (33)-(36)
        phi1, phi2 = vgsta_phi(s2, g.vgsta.kappa3)
        u2 = -binv * (self.kappa1 * phi1 + self.v)
        u_raw = u0 + u1 + u2
        u = self._limit(u_raw, t)
        self._term_values = (
            e1, de1, s1, s2, e2, self.z1, self.z2, u0, u1, u2, u01, yu, fhat, tau_hat, reach,
            self.kappa1 * phi1, self.v, u_raw,
        )
        # integrators, forward Euler over one control period
        self.z1 += h * (-e2 + g.k1 * e1)
        self.z2 += h * (
            -g.k2 * de1 + g.sigma2 * g.epsilon1 * sech2 * (g.sigma1 * th + ref.velocity)
        )
        for n in range(4):
            self.w[n] += h * Y[n] * s2
        self.v += h * self.kappa2 * phi2
        self.last_u = u
        return u


class SMCController(_Base):
    """
    Conventional first-order sliding-mode controller with a true sign (derivation note).

    ``s = de + lam e`` on the motor-side angle; ``u = f_hat + tau_fc_hat/gamma
    + (1/b)(d2y_r - lam de) - K sgn(s)``.
    """

    kind = "smc"
    TERM_NAMES = ("e1", "de1", "s", "fhat", "tau_fc_hat", "u_raw")

    def __init__(self, nominal: NominalModel, gains: SMCGains, period: float):
        self.g = gains
        super().__init__(nominal, period)

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        _check_finite(meas, ref, t)
        nom, g = self.nominal, self.g
        gamma = nom.gear_ratio
        binv = nom.rotor_inertia * gamma
        theta = meas.theta_m / gamma
        dtheta = meas.dtheta_m / gamma
        e = theta - ref.position
        de = dtheta - ref.velocity
        s = de + g.lam * e
        fr = nom.friction
        fhat = nominal_friction(dtheta, fr.b_f, fr.f_c, fr.f_s, fr.f_tau)
        tau_hat = self._tau_hat(meas, theta, t)
        u_raw = (
            fhat + tau_hat / gamma + binv * (ref.acceleration - g.lam * de) - g.gain_nm * sgn(s)
        )
        u = self._limit(u_raw, t)
        self._term_values = (e, de, s, fhat, tau_hat, u_raw)
        self.last_u = u
        return u


CONTROLLERS = ("insmc", "smc")


def make_controller(
    kind: str, nominal: NominalModel, insmc: INSMCGains, smc: SMCGains, period: float
):
    """Build the controller named ``kind`` ('insmc' or 'smc')."""
    if kind == "insmc":
        return INSMCController(nominal, insmc, period)
    if kind == "smc":
        return SMCController(nominal, smc, period)
    raise ValueError(f"unknown controller {kind!r}; choose one of {', '.join(CONTROLLERS)}")
