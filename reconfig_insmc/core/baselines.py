"""
Baseline decentralized laws a reviewer of harmonic-drive joint control expects: PID and ADRC.

Both act on the motor-side angle referred to the link, theta = theta_m/gamma, as SMC and INSMC
do, and are tuned by rules from the nominal model alone (docs/parameters.md, "Baseline laws"):

* :class:`PIDController`: motor-side PID with the nominal feed-forward SMC gets (nominal
  friction, eq. (2)'s drive torque estimate and (1/b) d2y_r) and anti-windup by conditional
  integration;
* :class:`ADRCController`: linear ADRC, a third-order extended state observer with bandwidth
  parameterization (Gao 2003), b0 = b of eq. (4).
"""

from __future__ import annotations

from typing import Any, Mapping

from reconfig_insmc.core.controllers import ModelBasedLaw
from reconfig_insmc.core.law import (
    JointReference,
    ModuleMeasurement,
    NominalModel,
    Param,
    check_finite,
)


class PIDController(ModelBasedLaw):
    """
    Motor-side PID with nominal feed-forward and conditional integration.

    With e = theta - y_r, de = dtheta - dy_r and the integral z = int e dt:

    ``u = f_hat + tau_fc_hat/gamma + (1/b)(d2y_r - kd de - kp e - ki z)``           (P1)

    On the nominal model (eq. 4, f_hat and tau_fc_hat exact) the error obeys
    ``e''' + kd e'' + kp e' + ki e = 0``. The shipped gains put its three poles at -omega, with
    omega = 55 1/s the error bandwidth of SMC and INSMC: kd = 3 omega, kp = 3 omega^2,
    ki = omega^3 (docs/parameters.md). Conditional integration: z is not integrated in a step
    whose command is clipped and whose error would drive the command further into the limit
    (e u_raw < 0, since the integral enters with -ki/b).
    """

    PARAMETERS = (
        Param("kp", "1/s^2", 9075.0, "proportional gain (3 omega^2, omega = 55 1/s)", low=0.0),
        Param("ki", "1/s^3", 166375.0, "integral gain (omega^3)", low=0.0),
        Param("kd", "1/s", 165.0, "derivative gain (3 omega)", low=0.0),
    )
    TERM_NAMES = ("e1", "de1", "z", "fhat", "tau_fc_hat", "u_raw")

    def __init__(self, nominal: NominalModel, gains: Mapping[str, Any], period: float):
        self.kp, self.ki, self.kd = (float(gains[k]) for k in ("kp", "ki", "kd"))
        # a bumpless restart seeds the integral z; without one (ki = 0), the decaying offset
        self.bumpless = "state" if self.ki > 0.0 else "offset"
        super().__init__(nominal, gains, period)
        self.reset()

    def reset(self, meas=None, ref=None, t=None, held_torque=None) -> None:
        """Start again: the integral of the error from zero."""
        super().reset(meas, ref, t, held_torque)
        self.z = 0.0

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        check_finite(meas, ref, t)
        nom = self.nominal
        gamma = nom.gear_ratio
        binv = nom.rotor_inertia * gamma
        theta, dtheta, fhat, tau_hat = self._nominal_terms(meas, t)
        e = theta - ref.position
        de = dtheta - ref.velocity
        if self.seed is not None:  # a bumpless restart: z(0) makes u the held torque
            self.z = ((fhat + tau_hat / gamma - self.seed) / binv + ref.acceleration
                      - self.kd * de - self.kp * e) / self.ki
            self.seed = None
        u_raw = fhat + tau_hat / gamma + binv * (
            ref.acceleration - self.kd * de - self.kp * e - self.ki * self.z
        )  # (P1)
        u = self._limit(u_raw, t)
        self._term_values = (e, de, self.z, fhat, tau_hat, u_raw)
        if not (self.saturated and e * u_raw < 0.0):  # conditional integration
            self.z += self.h * e
        self.last_u = u
        return u


class ADRCController(ModelBasedLaw):
    """
    Linear active disturbance rejection control (Gao 2003) of one module.

    Model: ``d2theta = f + b0 u`` (eq. 4 with every term but b u lumped in f), b0 = b_scale b.
    Extended state observer (ESO), x3 = f, with observer bandwidth omega_o:

    ``z1' = z2 + 3 omega_o (y - z1)``,
    ``z2' = z3 + 3 omega_o^2 (y - z1) + b0 u``,
    ``z3' = omega_o^3 (y - z1)``                                                     (A1)

    discretized by forward Euler over the period with the innovation of the current sample
    (y = theta_k; a current estimator). Control, controller bandwidth omega_c:

    ``u = (d2y_r + omega_c^2 (y_r - z1) + 2 omega_c (dy_r - z2) - z3) / b0``          (A2)

    Tuning (docs/parameters.md): omega_c = 55 1/s, the error bandwidth of SMC and INSMC, and
    omega_o = 4 omega_c (Gao's 3-5 omega_c). The observer runs on the command as clipped, so
    it does not wind up; after a restart with a held torque, z3 is set so that the first
    command is that torque, and the observer corrects it at its bandwidth.
    """

    PARAMETERS = (
        Param("omega_c", "rad/s", 55.0, "controller bandwidth (critically damped PD)",
              low=0.0, low_open=True),
        Param("omega_o", "rad/s", 220.0, "observer bandwidth of the ESO", low=0.0,
              low_open=True),
        Param("b_scale", "-", 1.0, "b0 / b: the ESO's input gain over the nominal b of eq. (4)",
              low=0.0, low_open=True),
    )
    TERM_NAMES = ("e1", "z1", "z2", "z3", "u_raw")
    bumpless = "state"  # z3, the disturbance estimate, is seeded (docs/derivation.md)

    def __init__(self, nominal: NominalModel, gains: Mapping[str, Any], period: float):
        wc, wo = float(gains["omega_c"]), float(gains["omega_o"])
        self.kp, self.kd = wc * wc, 2.0 * wc
        self.l1, self.l2, self.l3 = 3.0 * wo, 3.0 * wo * wo, wo * wo * wo
        self.b0 = float(gains["b_scale"]) * nominal.b
        super().__init__(nominal, gains, period)
        self.reset()

    def reset(self, meas=None, ref=None, t=None, held_torque=None) -> None:
        """Start the observer at the measured angle and rate, f = 0, u = the held torque."""
        super().reset(meas, ref, t, held_torque)
        gamma = self.nominal.gear_ratio
        self.z1 = 0.0 if meas is None else meas.theta_m / gamma
        self.z2 = 0.0 if meas is None else meas.dtheta_m / gamma
        self.z3 = 0.0
        self.started = meas is not None
        self.last_u = 0.0 if held_torque is None else float(held_torque)

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        check_finite(meas, ref, t)
        h = self.h
        y = meas.theta_m / self.nominal.gear_ratio
        if not self.started:  # built but not reset: start at the first measurement
            self.z1, self.z2, self.started = y, meas.dtheta_m / self.nominal.gear_ratio, True
        eo = y - self.z1
        z1, z2, z3 = self.z1, self.z2, self.z3
        self.z1 = z1 + h * (z2 + self.l1 * eo)  # (A1)
        self.z2 = z2 + h * (z3 + self.l2 * eo + self.b0 * self.last_u)
        self.z3 = z3 + h * self.l3 * eo
        u0 = ref.acceleration + self.kp * (ref.position - self.z1) + self.kd * (
            ref.velocity - self.z2
        )
        if self.seed is not None:  # a bumpless restart: z3 makes u the held torque
            self.z3 = u0 - self.b0 * self.seed
            self.seed = None
        u_raw = (u0 - self.z3) / self.b0  # (A2)
        u = self._limit(u_raw, t)
        self._term_values = (y - ref.position, self.z1, self.z2, self.z3, u_raw)
        self.last_u = u
        return u
