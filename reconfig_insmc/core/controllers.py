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
from typing import Any, Mapping

from reconfig_insmc.core.friction import friction_regressor, nominal_friction, sgn
from reconfig_insmc.core.harmonic_drive import estimate_constants, torque_law
from reconfig_insmc.core.law import (  # noqa: F401 (the names a law sees, re-exported)
    ControllerEvent,
    DecentralizedLaw,
    GainError,
    JointReference,
    MeasurementError,
    ModuleMeasurement,
    NominalModel,
    Param,
    check_finite,
)


# --------------------------------------------------------------------------- parameters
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
    anti_windup: str = "conditional"  # "conditional" integration of v and w, or "off"

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> "INSMCGains":
        """Return the gains of :attr:`INSMCController.PARAMETERS`' validated values."""
        return cls(
            **{k: float(p[k]) for k in INSMC_SCALARS},
            **{k: tuple(float(x) for x in p[k]) for k in INSMC_VECTORS},  # type: ignore[arg-type]
            vgsta=VGSTAGains(**{k: float(p[f"vgsta.{k}"]) for k in VGSTA_KEYS}),
            initialization=str(p["initialization"]),
            anti_windup=str(p.get("anti_windup", "conditional")),
        )

    def to_params(self) -> dict:
        """Return the gains by parameter name (the inverse of :meth:`from_params`)."""
        p: dict = {k: getattr(self, k) for k in (*INSMC_SCALARS, *INSMC_VECTORS)}
        p.update({f"vgsta.{k}": getattr(self.vgsta, k) for k in VGSTA_KEYS})
        p["initialization"] = self.initialization
        p["anti_windup"] = self.anti_windup
        return p


INSMC_SCALARS = (
    "k1",
    "k2",
    "sigma1",
    "sigma2",
    "epsilon1",
    "k3",
    "epsilon_s",
    "uncertainty_bound_nm",
    "epsilon_boundary",
)
INSMC_VECTORS = ("rho_n", "epsilon_pn", "adaptation_gain")
VGSTA_KEYS = ("rho_v", "epsilon2", "zeta1", "zeta2", "phi", "kappa3")


@dataclass(frozen=True)
class SMCGains:
    """Conventional SMC: s = de + lam e; u = ... - gain_nm sgn(s)."""

    lam: float
    gain_nm: float

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> "SMCGains":
        """Return the gains of :attr:`SMCController.PARAMETERS`' validated values."""
        return cls(lam=float(p["lambda"]), gain_nm=float(p["gain_nm"]))

    def to_params(self) -> dict:
        """Return the gains by parameter name."""
        return {"lambda": self.lam, "gain_nm": self.gain_nm}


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


# the nominal constants of a model-based law (:func:`nominal_constants`), the first entries of
# its constants array: gamma, 1/b = I_m gamma, eq. (24)'s b_f, f_c, f_s, f_tau, eq. (2)'s
# estimate constants (harmonic_drive.estimate_constants), the nominal torque limit, the period
GAMMA, BINV, BF, FC, FS, FTAU, CF, CFK, CW, WG, MARGIN, LIM, H = range(13)
NNOM = 13


def nominal_constants(nominal: NominalModel, period: float) -> tuple[float, ...]:
    """Return the :data:`NNOM` nominal constants of a model-based law (the layout above)."""
    fr = nominal.friction
    return (
        float(nominal.gear_ratio), nominal.rotor_inertia * nominal.gear_ratio,
        fr.b_f, fr.f_c, fr.f_s, fr.f_tau, *estimate_constants(nominal.harmonic_drive),
        float(nominal.torque_limit), float(period),
    )


def nominal_terms(c, theta_m: float, dtheta_m: float, q: float, last_u: float) -> tuple:
    """
    Return (theta, dtheta, f_hat, tau_fc_hat, out): what every model-based law starts from.

    ``c``: the law's constants (:func:`nominal_constants` first). The motor-side angle and rate
    referred to the link (rad, rad/s), eq. (24)'s nominal friction and eq. (2)'s drive torque
    estimate at tau_w = the last command (N m; ``out``: the estimate's tan() argument was
    clamped to its domain). Plain floats: the in-process loop's compiled kernel
    (:mod:`reconfig_insmc.core.loop_kernel`) compiles this very function.
    """
    gamma = c[GAMMA]
    theta = theta_m / gamma
    dtheta = dtheta_m / gamma
    fhat = nominal_friction(dtheta, c[BF], c[FC], c[FS], c[FTAU])
    tau, out = torque_law(theta - q, last_u, c[CF], c[CFK], c[CW], c[WG], c[MARGIN])
    return theta, dtheta, fhat, tau, out


class ModelBasedLaw(DecentralizedLaw):
    """
    The model-based laws' common part: the nominal terms (eq. 24's friction, eq. 2's torque).

    SMC and INSMC here, PID and ADRC in :mod:`reconfig_insmc.core.baselines`, build on it.
    A law whose step is one plain function (:attr:`KERNEL` names it: SMC's and INSMC's) keeps
    its constants in ``_c`` and its integral states in the list ``_st``; the in-process loop
    compiles that function and runs it on the same constants and states
    (:mod:`reconfig_insmc.core.loop_kernel`).
    """

    #: the law's step as one plain function (st, c, q, theta_m, dtheta_m, y_r, dy_r, d2y_r,
    #: last_u) -> (u_raw, out, terms), or None
    KERNEL: str | None = None

    def __init__(self, nominal: NominalModel, gains: Mapping[str, Any], period: float):
        super().__init__(nominal, gains, period)
        self._hd_out = False
        self._c: tuple[float, ...] = nominal_constants(nominal, period)
        self._st: list[float] = []

    def reset(
        self,
        meas: ModuleMeasurement | None = None,
        ref: JointReference | None = None,
        t: float | None = None,
        held_torque: float | None = None,
    ) -> None:
        super().reset(meas, ref, t, held_torque)  # type: ignore[arg-type]
        self._hd_out = False

    def _nominal_terms(self, meas: ModuleMeasurement, t: float) -> tuple[float, ...]:
        """(theta, dtheta, f_hat, tau_fc_hat) of :func:`nominal_terms`; the domain's event."""
        theta, dtheta, fhat, tau, out = nominal_terms(
            self._c, meas.theta_m, meas.dtheta_m, meas.q, self.last_u
        )
        if out or self._hd_out:
            self._domain(out, meas, t)
        return theta, dtheta, fhat, tau

    def _domain(self, out: bool, meas: ModuleMeasurement, t: float) -> None:
        """Name eq. (2)'s estimate leaving its tan domain (``out``) when it starts."""
        if out and not self._hd_out:
            torsion = meas.theta_m / self.nominal.gear_ratio - meas.q
            self.events.append(
                ControllerEvent(
                    t,
                    "hd_model_out_of_domain",
                    f"torsion {torsion:.4g} rad outside eq. (2)'s tan domain; estimate clamped",
                )
            )
        self._hd_out = out

    def _kernel_step(self, law, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        """Step with the law's plain function ``law``: its events, the limit, the command."""
        check_finite(meas, ref, t)
        u_raw, out, self._term_values = law(
            self._st, self._c, meas.q, meas.theta_m, meas.dtheta_m, ref.position,
            ref.velocity, ref.acceleration, self.last_u,
        )
        if out or self._hd_out:
            self._domain(out, meas, t)
        u = self._limit(u_raw, t)
        self.last_u = u
        return u

    _limit = DecentralizedLaw.limit


INITIALIZATIONS = ("converging", "paper")


def initial_integral_states(
    paper: bool, k1: float, k2: float, e1: float, theta_rate: float
) -> tuple[float, float]:
    """
    Return the integral states (z1(0), z2(0)) at the first step after a reset.

    z1(0) = -e1(0) (eq. 8) in both cases, so s1(0) = 0. ``paper`` (the ``paper``
    initialization): z2(0) = -e2(0) (eq. 10), so s2(0) = 0; integrating (15) and (22) then
    gives, on s2 = 0, ``de1 + (k1 - k2) e1 = -dy_r - (sigma1 - sigma2) tanh(eps1 s1) + de1(0)
    + dy_r(0) + (k1 - k2) e1(0)``: the initial error is held. ``converging`` (docs/model.md,
    D13): z2(0) = -k2 e1(0) - sigma2 tanh(eps1 s1(0)) removes that constant, so s2 = 0 implies
    e1 -> 0, at the price of s2(0) = dtheta(0) + (k1 - k2) e1(0), a reaching phase.
    """
    z1 = -e1
    if paper:
        return z1, -(theta_rate + k1 * e1)  # -e2(0), with s1(0) = 0
    return z1, -k2 * e1  # sigma2 tanh(eps1 s1(0)) = 0 since s1(0) = 0


# INSMC's constants after the nominal ones (INSMCController._c) and its states (_st)
(K1, K2, SIG1, SIG2, EPS1, K3, EPSS, RHOF, EPSB, RHON, EPSPN, ADAPT, KAP3, KAPPA1, KAPPA2,
 PAPER, CONDITIONAL) = (
    NNOM + i for i in (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 13, 17, 21, 22, 23, 24, 25)
)
NINSMC = NNOM + 26
STARTED, Z1, Z2, W, V = 0, 1, 2, 3, 7
NSTATE_INSMC = 8


def insmc_law(st, c, q, theta_m, dtheta_m, y_r, dy_r, d2y_r, last_u) -> tuple:
    """
    Return INSMC's step (eqs. 7-37): (u_raw (N m), out, the terms of TERM_NAMES).

    ``st``: the states [started, z1, z2, w (4), v], integrated here by forward Euler over the
    period; ``c``: the constants (:func:`insmc_constants`). Measurement (rad, rad/s, motor
    angles motor side), reference (rad, rad/s; d2y_r is not used), the last command (N m).
    Anti-windup by conditional integration: while the command is beyond the limit, the
    increments of v and w that would drive it further in are held. Plain floats, so that the
    module node calls it as it is and the in-process loop compiles it.
    """
    theta, dtheta, fhat, tau_hat, out = nominal_terms(c, theta_m, dtheta_m, q, last_u)
    gamma, binv, h = c[GAMMA], c[BINV], c[H]
    k1, k2, sigma1, sigma2, eps1 = c[K1], c[K2], c[SIG1], c[SIG2], c[EPS1]
    # surfaces, eq. (7)-(18)
    e1 = theta - y_r
    de1 = dtheta - dy_r
    if st[STARTED] == 0.0:  # the first step after a reset (D13)
        st[Z1], st[Z2] = initial_integral_states(c[PAPER] != 0.0, k1, k2, e1, dtheta)
        st[STARTED] = 1.0
    z1, z2, v = st[Z1], st[Z2], st[V]
    s1 = e1 + z1
    th = math.tanh(eps1 * s1)
    sech2 = 1.0 - th * th
    yr2 = -k1 * e1 - sigma1 * th
    e2 = dtheta - yr2
    s2 = e2 + z2
    # u0: friction compensation, eq. (24)-(28)
    Y = friction_regressor(dtheta, c[FS], c[FTAU])
    u01 = -c[RHOF] * sat(s2 / c[EPSB])
    yu = 0.0
    for n in range(4):
        u02 = -c[ADAPT + n] * st[W + n]
        u03 = -c[RHON + n] * sat(Y[n] * s2 / c[EPSPN + n])
        yu += Y[n] * (u02 + u03)
    u0 = fhat + u01 + yu
    # u1: harmonic-drive torque and surface terms, eq. (29) corrected
    drive = (sigma1 - sigma2) * eps1 * sech2 * (sigma1 * th + dy_r)
    reach = c[K3] * sat(s2 / c[EPSS])
    u1 = tau_hat / gamma + binv * (-(k1 - k2) * de1 + drive - reach)
    # u2: variable-gain super twisting, eq. (33)-(36)
    kappa1 = c[KAPPA1]
    phi1, phi2 = vgsta_phi(s2, c[KAP3])
    u2 = -binv * (kappa1 * phi1 + v)
    u_raw = u0 + u1 + u2
    terms = (e1, de1, s1, s2, e2, z1, z2, u0, u1, u2, u01, yu, fhat, tau_hat, reach,
             kappa1 * phi1, v, u_raw)
    # integrators, forward Euler over one control period
    st[Z1] = z1 + h * (-e2 + k1 * e1)
    st[Z2] = z2 + h * (-k2 * de1 + sigma2 * eps1 * sech2 * (sigma1 * th + dy_r))
    # anti-windup, conditional integration: while clipped (the limit's own test), an increment
    # is held if it would drive the command further into the limit
    free = not (abs(u_raw) > c[LIM] and c[CONDITIONAL] != 0.0)
    if free or s2 * u_raw >= 0.0:  # w's increment moves u by -Gamma Y^2 s2 h: toward 0
        for n in range(4):
            st[W + n] += h * Y[n] * s2
    if free or phi2 * u_raw >= 0.0:  # v's moves u by -(1/b) kappa2 phi2 h
        st[V] = v + h * c[KAPPA2] * phi2
    return u_raw, out, terms


def insmc_constants(nominal: NominalModel, g: INSMCGains, period: float) -> tuple:
    """Return INSMC's constants: the nominal ones, then the gains (the layout above)."""
    kappa1, kappa2 = vgsta_gains(g.vgsta)
    return nominal_constants(nominal, period) + (
        g.k1, g.k2, g.sigma1, g.sigma2, g.epsilon1, g.k3, g.epsilon_s, g.uncertainty_bound_nm,
        g.epsilon_boundary, *g.rho_n, *g.epsilon_pn, *g.adaptation_gain, g.vgsta.kappa3,
        kappa1, kappa2, 1.0 if g.initialization == "paper" else 0.0,
        1.0 if g.anti_windup == "conditional" else 0.0,
    )


class INSMCController(ModelBasedLaw):
    """
    Decentralized integral nested sliding-mode controller for one module (eq. 7-37).

    ``step`` returns the motor torque command (N m). Integral states (z1, z2, the adaptive
    integral of eq. 28 and the super-twisting integral of eq. 35) are integrated by forward
    Euler over the control period.

    Anti-windup by conditional integration (``anti_windup: conditional``, the default): while
    the command is clipped, the super-twisting integral v and the adaptive integrals w are not
    integrated in a step whose increment would drive the command further into the limit;
    z1 and z2, which define the surfaces, always are (docs/derivation.md, "Restarts and
    saturation"). A run that never clips is unchanged by it, bit for bit. After a restart with
    a held torque, the first command is that torque (the interface's bumpless offset).
    """

    kind = "insmc"
    # a restart keeps D13's initial states (convergence from any error) and takes the interface's
    # decaying offset for the held torque; seeding v instead is slow (docs/derivation.md)
    bumpless = "offset"
    TERM_NAMES = (
        "e1", "de1", "s1", "s2", "e2", "z1", "z2", "u0", "u1", "u2", "u01", "yu0", "fhat",
        "tau_fc_hat", "reach", "st_prop", "st_int", "u_raw",
    )

    _POS, _NONNEG = dict(low=0.0, low_open=True), dict(low=0.0)
    PARAMETERS = (
        Param("k1", "1/s", 60.0, "first-block proportional gain (eq. 17)", **_POS),
        Param("k2", "1/s", 5.0, "z2 integrator gain (eq. 22); below k1", **_NONNEG),
        Param("sigma1", "rad/s", 2.0, "sigmoid amplitude of y_r2 (eq. 17); > max |dy_r|", **_POS),
        Param("sigma2", "rad/s", 0.01, "sigmoid amplitude of the z2 integrator (eq. 22)",
              **_NONNEG),
        Param("epsilon1", "1/rad", 100.0, "sigmoid slope tanh(epsilon1 s1) (eq. 17)", **_POS),
        Param("k3", "rad/s^2", 5.0, "reaching gain (eq. 29)", **_NONNEG),
        Param("epsilon_s", "rad/s", 0.05, "boundary layer of the reaching sat (eq. 30)", **_POS),
        Param("uncertainty_bound_nm", "N m", 0.02,
              "rho_f: bound on the non-parametric friction error (eq. 28)", **_NONNEG),
        Param("rho_n", "N m per unit of Y_n", (0.004, 0.005, 0.003, 0.0),
              "bounds on the friction parameter errors (eq. 27)", length=4, **_NONNEG),
        Param("epsilon_boundary", "rad/s", 0.05, "boundary layer of u0^1 (eq. 28)", **_POS),
        Param("epsilon_pn", "rad/s per unit of Y_n", (0.05, 0.05, 0.05, 0.05),
              "boundary layers of u0^3 (eq. 27)", length=4, **_POS),
        Param("adaptation_gain", "N m s/(rad unit of Y_n^2)", (1e-3, 1e-3, 1e-3, 0.0),
              "Gamma, adaptation gains of u0^2 (eq. 28)", length=4, **_NONNEG),
        Param("vgsta.rho_v", "-", 1.0, "VGSTA design constant rho (eq. 36)", **_POS),
        Param("vgsta.epsilon2", "-", 1.0, "VGSTA design constant epsilon (eq. 36)", **_POS),
        Param("vgsta.zeta1", "-", 1.0, "VGSTA perturbation bound zeta1 (eq. 32)", **_NONNEG),
        Param("vgsta.zeta2", "-", 1.0, "VGSTA perturbation bound zeta2 (eq. 32)", **_NONNEG),
        Param("vgsta.phi", "-", 1.0, "VGSTA margin phi in kappa1 (eq. 36)", **_POS),
        Param("vgsta.kappa3", "-", 1.0, "VGSTA linear term kappa3 (eq. 33)", **_POS),
        Param("initialization", "-", "converging",
              "z(0): converging (docs/model.md, D13) or paper (eq. 8, 10)",
              choices=("converging", "paper"), absent="paper", required=False),
        Param("anti_windup", "-", "conditional",
              "conditional integration of v and w while the command is clipped, or off",
              choices=("conditional", "off"), absent="off", required=False),
    )
    del _POS, _NONNEG

    @classmethod
    def check_gains(cls, gains: dict) -> None:
        """k2 < k1: k1 - k2 sets the tracking bandwidth (eq. 22)."""
        if gains["k2"] >= gains["k1"]:
            raise GainError(
                "k2",
                f"must be smaller than k1 ({gains['k1']:g}): k1 - k2 sets the tracking bandwidth",
            )

    def __init__(
        self, nominal: NominalModel, gains: Mapping[str, Any] | INSMCGains, period: float
    ):
        """``gains``: by parameter name (:attr:`PARAMETERS`), or as :class:`INSMCGains`."""
        if isinstance(gains, INSMCGains):
            g, gains = gains, gains.to_params()
        else:
            g = INSMCGains.from_params(gains)
        if g.initialization not in INITIALIZATIONS:
            raise ValueError(
                f"initialization must be one of {', '.join(INITIALIZATIONS)}, "
                f"got {g.initialization!r}"
            )
        if g.anti_windup not in ("conditional", "off"):
            raise ValueError(f"anti_windup must be conditional or off, got {g.anti_windup!r}")
        self.g = g
        super().__init__(nominal, gains, period)
        self._c = insmc_constants(nominal, g, period)
        self.reset()

    kappa1 = property(lambda self: self._c[KAPPA1], doc="eq. (36)'s kappa1, of the constants")
    kappa2 = property(lambda self: self._c[KAPPA2], doc="eq. (36)'s kappa2, of the constants")

    def reset(self, meas=None, ref=None, t=None, held_torque=None) -> None:
        """Clear the integral states; z(0) is set at the first step after (D13, eq. 8)."""
        super().reset(meas, ref, t, held_torque)
        self._st = [0.0] * NSTATE_INSMC

    started = property(lambda self: self._st[STARTED] != 0.0, doc="z(0) was set (a step ran)")
    z1 = property(lambda self: self._st[Z1], doc="integral state z1 (eq. 8) (rad)")
    z2 = property(lambda self: self._st[Z2], doc="integral state z2 (eq. 10) (rad/s)")
    w = property(lambda self: self._st[W:W + 4], doc="the integrals of Y^T s2 (eq. 28), a copy")

    @property
    def v(self) -> float:
        """Return the super-twisting integral of kappa2 phi2 (eq. 35) (rad/s^2)."""
        return self._st[V]

    @v.setter
    def v(self, value: float) -> None:
        self._st[V] = float(value)

    KERNEL = "insmc"

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        return self._kernel_step(insmc_law, meas, ref, t)


def smc_law(st, c, q, theta_m, dtheta_m, y_r, dy_r, d2y_r, last_u) -> tuple:
    """
    Return SMC's step: (u_raw (N m), out, the terms of TERM_NAMES); ``st`` is not used.

    ``s = de + lambda e``, ``u = f_hat + tau_fc_hat/gamma + (1/b)(d2y_r - lambda de) - K sgn(s)``
    (derivation note); ``c``: the constants (nominal, then lambda and K). Plain floats, as
    :func:`insmc_law`.
    """
    theta, dtheta, fhat, tau_hat, out = nominal_terms(c, theta_m, dtheta_m, q, last_u)
    lam = c[NNOM]
    e = theta - y_r
    de = dtheta - dy_r
    s = de + lam * e
    u_raw = fhat + tau_hat / c[GAMMA] + c[BINV] * (d2y_r - lam * de) - c[NNOM + 1] * sgn(s)
    return u_raw, out, (e, de, s, fhat, tau_hat, u_raw)


class SMCController(ModelBasedLaw):
    """
    Conventional first-order sliding-mode controller with a true sign (derivation note).

    ``s = de + lam e`` on the motor-side angle; ``u = f_hat + tau_fc_hat/gamma
    + (1/b)(d2y_r - lam de) - K sgn(s)``.
    """

    kind = "smc"
    TERM_NAMES = ("e1", "de1", "s", "fhat", "tau_fc_hat", "u_raw")

    PARAMETERS = (
        Param("lambda", "1/s", 55.0, "surface slope: s = de/dt + lambda e", low=0.0,
              low_open=True),
        Param("gain_nm", "N m", 0.05, "switching gain K of -K sgn(s)", low=0.0),
    )

    def __init__(self, nominal: NominalModel, gains: Mapping[str, Any] | SMCGains, period: float):
        """``gains``: by parameter name (:attr:`PARAMETERS`), or as :class:`SMCGains`."""
        if isinstance(gains, SMCGains):
            self.g, gains = gains, gains.to_params()
        else:
            self.g = SMCGains.from_params(gains)
        super().__init__(nominal, gains, period)
        self._c = nominal_constants(nominal, period) + (self.g.lam, self.g.gain_nm)
        self.reset()

    KERNEL = "smc"

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        return self._kernel_step(smc_law, meas, ref, t)
