"""
The plant's scalar parts compiled (numba): eq. (2) and (3) per module and the RK4 bookkeeping.

One call per evaluation of the dynamics: :func:`stage` forms the RK4 stage state from the
previous stage's derivative and computes the generalized forces of the drives, friction and
motors at it (the same arithmetic, in the same order, as :meth:`Plant._generalized_forces`,
:meth:`TrueDrive.torque` and :func:`friction_function`, so the numbers agree bit for bit);
:func:`finish` combines the four stages. Pinocchio's calls stay in Python between them.

Layout of the arrays (one row per module):

* ``idx``: link index, rotor index, friction form (0: smooth sign and f_theta, 1: smooth sign,
  2: true sign);
* ``par``: gamma, 1/gamma, kinematic-error amplitude and phase; friction b_f, f_c, f_s, f_tau,
  f_theta, cycles, v_s; drive cf, k, a, wg, wg_slope, cfk, limit (:data:`NPAR` columns);
* ``drv``: the drive's last root tau, its torsion, and the inverse's first two derivatives
  (the warm start of :class:`TrueDrive`);
* ``w``, the work array of one RK4 step (:data:`WORK_ROWS` rows of 2 nq): row :data:`X` the
  step's start state, rows :data:`K1` to K1 + 2 the first three stage derivatives, :data:`XS`
  the stage state, :data:`GEN` the generalized forces (first nq), :data:`TAU` the motor
  torques (first n). One array instead of seven: numba unboxes each array argument of a call
  from Python, about 0.07 us apiece, and the plant calls :func:`stage` 8 times a period.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NPAR = 18
GAM, INV_GAM, KA, KPH = 0, 1, 2, 3
B, FC, FS, FT, FTH, CYC, VS = 4, 5, 6, 7, 8, 9, 10
CF, K, A, WG, WGS, CFK, LIM = 11, 12, 13, 14, 15, 16, 17
X, K1, XS, GEN, TAU = 0, 1, 4, 5, 6  # rows of the work array w
WORK_ROWS = 7


@njit(cache=True)
def _safeguarded(p, dtheta, tau, r):
    """Safeguarded Newton iteration of eq. (2) (:meth:`TrueDrive._safeguarded`)."""
    cf, k, a, wg, wg_slope, cfk = p[CF], p[K], p[A], p[WG], p[WGS], p[CFK]
    lo, hi = -math.inf, math.inf
    e = ct = g = slope = 0.0
    for _ in range(80):
        e = math.exp(-a * abs(tau))
        off = wg * (1.0 - e)
        ct = cf * tau
        r = math.atan(ct) / cfk + (off if tau >= 0.0 else -off) - dtheta
        g = 1.0 + ct * ct
        slope = 1.0 / (k * g) + e * wg_slope
        if r == 0.0:
            return tau, tau, e, ct, g, slope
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
            return new, tau, e, ct, g, slope
        tau = new
    return tau, tau, e, ct, g, slope


@njit(cache=True)
def _drive_torque(p, d, dtheta):
    """Eq. (2)'s root at torsion dtheta, warm-started from ``d`` (:meth:`TrueDrive.torque`)."""
    cf, k, a, wg_slope = p[CF], p[K], p[A], p[WGS]
    step = dtheta - d[1]
    tau = d[0] + step * (d[2] + d[3] * step)
    e = math.exp(-a * abs(tau))
    ct = cf * tau
    g = 1.0 + ct * ct
    r = math.atan(ct) / p[CFK] + (p[WG] * (1.0 - e) if tau >= 0.0 else p[WG] * (e - 1.0))
    r -= dtheta
    slope = 1.0 / (k * g) + e * wg_slope
    new = tau - r / slope
    if abs(new - tau) > 1e-9 * (1.0 + abs(tau)):
        new, tau, e, ct, g, slope = _safeguarded(p, dtheta, tau, r)
    ewa = a * e * wg_slope
    curv = -2.0 * cf * ct / (k * g * g) - (ewa if tau >= 0.0 else -ewa)
    d1 = 1.0 / slope
    d[0], d[1], d[2], d[3] = new, dtheta, d1, -0.5 * curv * d1 * d1 * d1
    return new


@njit(cache=True)
def _friction(p, form, theta, dtheta):
    """Eq. (3) of one joint (:func:`friction_function`, its three forms)."""
    b, fc, fs, ft = p[B], p[FC], p[FS], p[FT]
    if form == 0:
        s = math.tanh(dtheta / p[VS])
        f = b * dtheta + (fc + fs * math.exp(-ft * dtheta * dtheta)) * s
        return f + p[FTH] * math.sin(p[CYC] * theta) * s
    if form == 1:
        s = math.tanh(dtheta / p[VS])
        return b * dtheta + (fc + fs * math.exp(-ft * dtheta * dtheta)) * s
    s = 1.0 if dtheta > 0.0 else (-1.0 if dtheta < 0.0 else 0.0)
    out = b * dtheta + (fc + fs * math.exp(-ft * dtheta * dtheta)) * s
    if p[FTH] != 0.0:
        out += p[FTH] * math.sin(p[CYC] * theta) * s
    return out


@njit(cache=True)
def forces(xs, nq, tau_motor, idx, par, drv, gen):
    """
    Generalized forces at the state ``xs`` into ``gen``; 0, or 1 + the overloaded module.

    On an overload, ``drv[i, 1]`` is left as it was and ``gen`` is incomplete.
    """
    for i in range(idx.shape[0]):
        li, ri = idx[i, 0], idx[i, 1]
        p = par[i]
        d = drv[i]
        th_m = xs[ri]
        gam = p[GAM]
        theta = th_m / gam
        ka = p[KA]
        if ka != 0.0:
            arg = 2.0 * th_m + p[KPH]
            ek = ka * math.sin(arg)
            dek = 2.0 * ka * math.cos(arg)
        else:
            ek = dek = 0.0
        dtheta = theta - xs[li] - ek
        lim = p[LIM]
        if not -lim < dtheta < lim:
            return i + 1, dtheta
        tau = _drive_torque(p, d, dtheta)
        gen[li] = tau
        gen[ri] = (
            tau_motor[i] - _friction(p, idx[i, 2], theta, xs[nq + ri] / gam)
            - tau * (p[INV_GAM] - dek)
        )
    return 0, 0.0


@njit(cache=True)
def stage(w, s, c, a, nq, idx, par, drv):
    """
    Form RK4 stage s in ``w[XS]`` and compute the forces there into ``w[GEN]`` (:func:`forces`).

    For s = 1..3, k_s = (v of the stage state, a) goes into ``w[K1 + s - 1]`` and the stage
    state becomes x + c k_s; for s = 0, it is x = ``w[X]``.

    Returns what :func:`forces` returns.
    """
    x, xs = w[X], w[XS]
    m = x.shape[0]
    if s == 0:
        for i in range(m):
            xs[i] = x[i]
        return forces(xs, nq, w[TAU], idx, par, drv, w[GEN])
    ks = w[K1 + s - 1]
    for i in range(nq):
        ks[i] = xs[nq + i]
        ks[nq + i] = a[i]
    for i in range(m):
        xs[i] = x[i] + c * ks[i]
    return forces(xs, nq, w[TAU], idx, par, drv, w[GEN])


@njit(cache=True)
def finish(w, a, nq, h6):
    """Finish the RK4 step in place: k_4 = (v of w[XS], a), x += h6 (k1 + 2 (k2 + k3) + k4)."""
    x, xs, k1, k2, k3 = w[X], w[XS], w[K1], w[K1 + 1], w[K1 + 2]
    for i in range(x.shape[0]):
        k4 = xs[i + nq] if i < nq else a[i - nq]
        x[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4)


def work_array(nq: int) -> np.ndarray:
    """Return a zeroed work array of one RK4 step for nq coordinates (the layout above)."""
    return np.zeros((WORK_ROWS, 2 * nq))


def pack(mods: list, frictions: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (idx, par, drv) of the plant's modules (the layout above).

    ``mods``: the plant's (link index, rotor index, TrueDrive, gamma, 1/gamma, friction
    function, kinematic-error amplitude, phase) per module; ``frictions``: their FrictionParams.
    """
    n = len(mods)
    idx = np.zeros((n, 3), dtype=np.int64)
    par = np.zeros((n, NPAR))
    drv = np.zeros((n, 4))
    for i, ((li, ri, dr, gam, inv_gam, _, ka, kph), fr) in enumerate(zip(mods, frictions)):
        form = (0 if fr.f_theta != 0.0 else 1) if fr.sign_velocity > 0.0 else 2
        idx[i] = (li, ri, form)
        par[i] = (
            gam, inv_gam, ka, kph,
            fr.b_f, fr.f_c, fr.f_s, fr.f_tau, fr.f_theta, fr.f_theta_cycles, fr.sign_velocity,
            dr.cf, dr.k, dr.a, dr.wg, dr.wg_slope, dr.cfk, dr.limit,
        )
        drv[i] = (dr.tau, dr.dtheta, dr.d1, dr.d2)
    return idx, par, drv


def warm_up(idx: np.ndarray, par: np.ndarray, drv: np.ndarray, nq: int) -> None:
    """
    Call the compiled functions once on copies of a plant's arrays (at the plant's state 0).

    numba loads (or compiles) a function at its first call, 0.2-0.5 s even from its on-disk
    cache: at the plant's construction, not in the first step of a run.
    """
    w, a = work_array(nq), np.zeros(nq)
    d = drv.copy()
    for s in range(4):
        stage(w, s, 0.0, a, nq, idx, par, d)
    finish(w, a, nq, 0.0)
