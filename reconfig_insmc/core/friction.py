"""
Joint friction, eq. (3), and its regressor Y, eq. (25).

Friction is a motor-side torque (N m) written, as in the paper, as a function of the motor angle
referred to the link side, theta = theta_m/gamma (rad), and its rate (rad/s)::

    f(theta, dtheta) = b_f dtheta + (f_c + f_s exp(-f_tau dtheta^2)) sgn(dtheta)
                       + f_theta(theta, dtheta)

The plant replaces sgn by a smooth sign ``tanh(dtheta / v_s)`` (docs/model.md, deviation D6); the
controllers use the true sign, as printed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FrictionParams:
    """
    Parameters of eq. (3).

    b_f: viscous coefficient (N m s/rad).  f_c: Coulomb level (N m).  f_s: static excess (N m).
    f_tau: Stribeck shape (s^2/rad^2).  f_theta: amplitude of the position-dependent part (N m).
    f_theta_cycles: its spatial frequency (cycles per revolution of theta).
    sign_velocity: velocity scale of the smooth sign used by the plant (rad/s); 0 = true sign.
    """

    b_f: float
    f_c: float
    f_s: float
    f_tau: float
    f_theta: float = 0.0
    f_theta_cycles: float = 0.0
    sign_velocity: float = 0.0


def sgn(x: float) -> float:
    """Return the sign function of the paper: -1, 0 or +1."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def friction_law(
    theta: float,
    dtheta: float,
    b_f: float,
    f_c: float,
    f_s: float,
    f_tau: float,
    f_theta: float,
    cycles: float,
    sign_velocity: float,
) -> float:
    """
    Eq. (3), the one spelling of it: friction torque (N m) at theta (rad) and dtheta (rad/s).

    ``b_f dtheta + (f_c + f_s exp(-f_tau dtheta^2)) s + f_theta sin(cycles theta) s`` with
    ``s = tanh(dtheta / sign_velocity)`` for ``sign_velocity > 0`` (the plant, D6) and the true
    sign otherwise (the controllers, as printed); the position term only where ``f_theta != 0``.
    Units as in :class:`FrictionParams`. Plain floats and ``math`` only: the plant's compiled
    kernel compiles this very function (:mod:`reconfig_insmc.core.plant_kernel`), and the
    Python callers (:func:`friction_torque`, :func:`nominal_friction`) call it as it is.
    """
    if sign_velocity > 0.0:
        s = math.tanh(dtheta / sign_velocity)
    else:  # sgn(dtheta), written out: the kernel compiles this function alone
        s = 1.0 if dtheta > 0.0 else (-1.0 if dtheta < 0.0 else 0.0)
    f = b_f * dtheta + (f_c + f_s * math.exp(-f_tau * dtheta * dtheta)) * s
    if f_theta != 0.0:
        f += f_theta * math.sin(cycles * theta) * s
    return f


def friction_torque(theta: float, dtheta: float, p: FrictionParams) -> float:
    """Eq. (3) with the parameters ``p``: friction torque (N m) at theta (rad), dtheta (rad/s)."""
    return friction_law(
        theta, dtheta, p.b_f, p.f_c, p.f_s, p.f_tau, p.f_theta, p.f_theta_cycles,
        p.sign_velocity,
    )


def nominal_friction(dtheta: float, b_f: float, f_c: float, f_s: float, f_tau: float) -> float:
    """
    Return the nominal friction f_hat of eq. (24) (N m): eq. (3), true sign, no position term.

    :func:`friction_law` with the controller's nominal parameters, ``f_theta = 0`` and
    ``sign_velocity = 0``: the plant's function with nominal values.
    """
    return friction_law(0.0, dtheta, b_f, f_c, f_s, f_tau, 0.0, 0.0, 0.0)


def friction_regressor(
    dtheta: float, f_s: float, f_tau: float
) -> tuple[float, float, float, float]:
    """
    Eq. (25): Y(dtheta), the gradient of the nominal friction in (b_f, f_c, f_s, f_tau).

    ``[dtheta, sgn, exp(-f_tau dtheta^2) sgn, -f_s dtheta^2 exp(-f_tau dtheta^2) sgn]``, evaluated
    at the nominal f_s and f_tau.
    """
    s = sgn(dtheta)
    e = math.exp(-f_tau * dtheta * dtheta)
    return (dtheta, s, e * s, -f_s * dtheta * dtheta * e * s)
