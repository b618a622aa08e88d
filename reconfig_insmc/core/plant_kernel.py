"""
The plant's compiled parts (numba): eqs. (2) and (3), the RK4 bookkeeping, the constrained solve.

One call per evaluation of the dynamics: :func:`stage` forms the RK4 stage state from the
previous stage's derivative and computes the generalized forces of the drives, friction and
motors at it (the same arithmetic, in the same order, as :meth:`Plant._generalized_forces`,
:meth:`TrueDrive.torque` and :func:`friction_function`, so the numbers agree bit for bit);
:func:`finish` combines the four stages. Pinocchio's one call stays in Python between them.

The constrained dynamics follow in the same call (:func:`next_stage`, :func:`last_stage`):
after the plant's one ``computeAllTerms`` of the stage state, :func:`acceleration` reads
Pinocchio's data by address and solves for the accelerations and lambda, so an evaluation is
one Pinocchio call and one compiled call. Its numbers agree with the plain path's Pinocchio
frame functions and ``forwardDynamics`` to round-off, not bit for bit.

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
  torques (first n), :data:`ACC` the accelerations, and three rows of the solve (first nq);
* ``lf`` (:func:`factor_array`): M's Cholesky factor, and in its last row lambda, phi, phi'
  and p_ee;
* ``geo`` (``Plant._geometry``): the end effector's offset, the wall normal, alpha, beta^2,
  the constraint flag and the end effector's support; ``ptr``: the addresses of Pinocchio's
  data (``Plant._data_addresses``).

Few arrays per call: numba unboxes each array argument of a call from Python, 0.07-0.13 us
apiece, and the plant makes 10 calls a period. Pinocchio's seven arrays are read by address
instead of passed as views, and so are the plant's own: the plant steps with
:func:`first_stage_at`, :func:`next_stage_at` and :func:`last_stage_at`, whose one array
argument is the :func:`context` of all of them (a call of :func:`next_stage` 1.48 us, of
:func:`next_stage_at` 0.84 us, for A).
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray, njit, typeof, types
from numba.extending import intrinsic

from reconfig_insmc.core.config import ramped_sine

_wall = njit(cache=True)(ramped_sine)  # the very function of PlaneConstraint.wall, compiled

NPAR = 18
GAM, INV_GAM, KA, KPH = 0, 1, 2, 3
B, FC, FS, FT, FTH, CYC, VS = 4, 5, 6, 7, 8, 9, 10
CF, K, A, WG, WGS, CFK, LIM = 11, 12, 13, 14, 15, 16, 17
X, K1, XS, GEN, TAU = 0, 1, 4, 5, 6  # rows of the work array w
ACC, AFREE, MJN, JN = 7, 8, 9, 10  # ... and its rows of the constrained dynamics (first nq)
WORK_ROWS = 11
LAM, PHI, DPHI, PEE = 0, 1, 2, 3  # the report row of the factor array (p_ee: 3 entries)
TF, NRM, ALPHA, BB, CONSTRAINED = 0, 3, 6, 7, 8  # the geometry array: constants,
WALL = 9  # the wall's offset, amplitude, omega, phase and ramp (config.ramped_sine),
SUPPORT = 14  # and the support mask (nq entries)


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


def _pointer_at(item):
    """Return an intrinsic giving the pointer to ``item`` (a numba type) at an integer address."""

    def at(typingctx, address):
        sig = types.CPointer(item)(types.int64)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return intrinsic(at)


_at = _pointer_at(types.float64)  # Pinocchio's data (Plant._data_addresses), the plant's arrays
_at_int = _pointer_at(types.int64)  # the plant's idx


@njit(cache=True, error_model="numpy")
def _cholesky_solve(lf, nq, x):
    """Solve L L^T x = b in place (b given in x; L: the lower factor in ``lf``)."""
    for i in range(nq):  # forward substitution: L z = b
        s = x[i]
        for k in range(i):
            s -= lf[i, k] * x[k]
        x[i] = s / lf[i, i]
    for i in range(nq - 1, -1, -1):  # back substitution: L^T x = z
        s = x[i]
        for k in range(i + 1, nq):
            s -= lf[k, i] * x[k]
        x[i] = s / lf[i, i]


@njit(cache=True, error_model="numpy")
def acceleration(w, geo, ptr, t, lf):
    """
    Solve the constrained forward dynamics at ``w[XS]``, after a computeAllTerms there.

    ``ptr`` holds the addresses of Pinocchio's data (:func:`pinocchio_views`): M, the
    nonlinear effects, the joints' Jacobians (world frame), the rotation and the translation of
    the end effector's parent joint, that joint's spatial velocity and velocity-product
    acceleration (local frame); Eigen stores the matrices by column, so they are read here as
    their transposes. ``geo`` holds the end effector's offset in that joint's frame (m), the
    wall normal, alpha (1/s), beta^2 (1/s^2), the constraint flag, the wall's motion and the
    mask of the Jacobian's columns that move the end effector (its support); ``t`` is the
    stage's time (s), at which the wall (``PlaneConstraint.wall``) is d, d', d''. Solves, with
    a Cholesky factor of M in ``lf``,

        M a = Q - nle + Jn^T lambda,   Jn a = d'' - 2 alpha phi' - beta^2 phi - n . (Jdot v)

    (the system Pinocchio's ``forwardDynamics`` solves on the plain path) into ``w[ACC]``;
    lambda (N), phi (m), phi' (m/s) and p_ee (m) go into the last row of ``lf``. Without the
    constraint, ``M a = Q - nle``.
    """
    nq = w.shape[1] // 2
    mt = carray(_at(ptr[0]), (nq, nq))  # mt[j, i] = M[i, j]
    nle = carray(_at(ptr[1]), (nq,))
    jt = carray(_at(ptr[2]), (nq, 6))  # jt[j, r] = J[r, j]
    rt = carray(_at(ptr[3]), (3, 3))  # rt[c, r] = R[r, c]
    op = carray(_at(ptr[4]), (3,))
    vl = carray(_at(ptr[5]), (6,))
    al = carray(_at(ptr[6]), (6,))
    v = w[XS, nq:]
    gen, acc, af, y, jn = w[GEN], w[ACC], w[AFREE], w[MJN], w[JN]
    # Cholesky factor L (lower) of M, from M's upper triangle
    for j in range(nq):
        s = mt[j, j]
        for k in range(j):
            s -= lf[j, k] * lf[j, k]
        d = math.sqrt(s)
        lf[j, j] = d
        for i in range(j + 1, nq):
            s = mt[i, j]
            for k in range(j):
                s -= lf[i, k] * lf[j, k]
            lf[i, j] = s / d
    for i in range(nq):
        af[i] = gen[i] - nle[i]
    _cholesky_solve(lf, nq, af)  # M a_free = Q - nle
    if geo[CONSTRAINED] == 0.0:
        for i in range(nq):
            acc[i] = af[i]
        return
    t0, t1, t2 = geo[TF], geo[TF + 1], geo[TF + 2]
    n0, n1, n2 = geo[NRM], geo[NRM + 1], geo[NRM + 2]
    # the end effector's position (world), and in the parent's frame its velocity u and its
    # classical acceleration c: a_lin + alpha x t + omega x u
    p0 = op[0] + rt[0, 0] * t0 + rt[1, 0] * t1 + rt[2, 0] * t2
    p1 = op[1] + rt[0, 1] * t0 + rt[1, 1] * t1 + rt[2, 1] * t2
    p2 = op[2] + rt[0, 2] * t0 + rt[1, 2] * t1 + rt[2, 2] * t2
    w0, w1, w2 = vl[3], vl[4], vl[5]
    u0 = vl[0] + w1 * t2 - w2 * t1
    u1 = vl[1] + w2 * t0 - w0 * t2
    u2 = vl[2] + w0 * t1 - w1 * t0
    c0 = al[0] + al[4] * t2 - al[5] * t1 + w1 * u2 - w2 * u1
    c1 = al[1] + al[5] * t0 - al[3] * t2 + w2 * u0 - w0 * u2
    c2 = al[2] + al[3] * t1 - al[4] * t0 + w0 * u1 - w1 * u0
    # n . (Jdot v) = (R^T n) . c
    ndrift = (
        (rt[0, 0] * n0 + rt[0, 1] * n1 + rt[0, 2] * n2) * c0
        + (rt[1, 0] * n0 + rt[1, 1] * n1 + rt[1, 2] * n2) * c1
        + (rt[2, 0] * n0 + rt[2, 1] * n1 + rt[2, 2] * n2) * c2
    )
    # Jn = n . (J_lin + J_ang x p) on the support = n . J_lin + (p x n) . J_ang
    m0, m1, m2 = p1 * n2 - p2 * n1, p2 * n0 - p0 * n2, p0 * n1 - p1 * n0
    dphi = 0.0
    for j in range(nq):
        r = jt[j]
        jn[j] = geo[SUPPORT + j] * (
            n0 * r[0] + n1 * r[1] + n2 * r[2] + m0 * r[3] + m1 * r[4] + m2 * r[5]
        )
        dphi += jn[j] * v[j]
    d, dd, ddd = _wall(t, geo[WALL], geo[WALL + 1], geo[WALL + 2], geo[WALL + 3], geo[WALL + 4])
    phi = n0 * p0 + n1 * p1 + n2 * p2 - d
    dphi -= dd
    b = ddd - 2.0 * geo[ALPHA] * dphi - geo[BB] * phi - ndrift
    for i in range(nq):
        y[i] = jn[i]
    _cholesky_solve(lf, nq, y)  # M y = Jn^T
    jy = ja = 0.0
    for i in range(nq):
        jy += jn[i] * y[i]
        ja += jn[i] * af[i]
    lam = (b - ja) / jy
    for i in range(nq):
        acc[i] = af[i] + lam * y[i]
    rep = lf[nq]
    rep[LAM], rep[PHI], rep[DPHI] = lam, phi, dphi
    rep[PEE], rep[PEE + 1], rep[PEE + 2] = p0, p1, p2


@njit(cache=True)
def next_stage(w, s, c, idx, par, drv, geo, ptr, t, lf):
    """:func:`acceleration` of stage s - 1 (at time t), then :func:`stage` s: one call each."""
    acceleration(w, geo, ptr, t, lf)
    return stage(w, s, c, w[ACC], w.shape[1] // 2, idx, par, drv)


@njit(cache=True)
def last_stage(w, h6, geo, ptr, t, lf):
    """:func:`acceleration` of stage 3 (at t), then :func:`finish`: the end state in ``w[X]``."""
    acceleration(w, geo, ptr, t, lf)
    finish(w, w[ACC], w.shape[1] // 2, h6)


# the context array (:func:`context`): the addresses of Pinocchio's seven arrays (as ``ptr``),
# then those of the plant's own arrays, then nq and n
CTX_W, CTX_IDX, CTX_PAR, CTX_DRV, CTX_GEO, CTX_LF, CTX_NQ, CTX_N = range(7, 15)
CTX_SIZE = 15


@njit(cache=True)
def _plant_arrays(ctx):
    """Return (w, idx, par, drv, geo, lf) of the plant whose :func:`context` ``ctx`` is."""
    nq, n = ctx[CTX_NQ], ctx[CTX_N]
    w = carray(_at(ctx[CTX_W]), (WORK_ROWS, 2 * nq))
    idx = carray(_at_int(ctx[CTX_IDX]), (n, 3))
    par = carray(_at(ctx[CTX_PAR]), (n, NPAR))
    drv = carray(_at(ctx[CTX_DRV]), (n, 4))
    geo = carray(_at(ctx[CTX_GEO]), (SUPPORT + nq,))
    lf = carray(_at(ctx[CTX_LF]), (nq + 1, max(nq, PEE + 3)))
    return w, idx, par, drv, geo, lf


@njit(cache=True)
def first_stage_at(ctx):
    """:func:`stage` 0 of the plant of ``ctx``: the forces at the step's start state."""
    w, idx, par, drv, geo, lf = _plant_arrays(ctx)
    return stage(w, 0, 0.0, w[ACC], w.shape[1] // 2, idx, par, drv)


@njit(cache=True)
def next_stage_at(ctx, s, c, t):
    """:func:`next_stage` of the plant of ``ctx``."""
    w, idx, par, drv, geo, lf = _plant_arrays(ctx)
    return next_stage(w, s, c, idx, par, drv, geo, ctx, t, lf)


@njit(cache=True)
def last_stage_at(ctx, h6, t):
    """:func:`last_stage` of the plant of ``ctx``."""
    w, idx, par, drv, geo, lf = _plant_arrays(ctx)
    last_stage(w, h6, geo, ctx, t, lf)


def context(w, idx, par, drv, geo, lf, ptr) -> np.ndarray:
    """
    Return the context array of a plant's arrays: one argument for the ``*_at`` functions.

    numba unboxes every array argument of a call from Python (0.07-0.13 us apiece); the
    ``*_at`` functions take one array, this one, and find the plant's others at the addresses
    it holds, as :func:`acceleration` finds Pinocchio's (``ptr``, its first seven entries).
    The arrays must live as long as the context and never be replaced (the plant keeps them
    as its own for its whole life); their dtype, shape and C layout are checked here.
    """
    nq = w.shape[1] // 2
    n = idx.shape[0]
    expect = (
        (w, np.float64, (WORK_ROWS, 2 * nq)), (idx, np.int64, (n, 3)),
        (par, np.float64, (n, NPAR)), (drv, np.float64, (n, 4)),
        (geo, np.float64, (SUPPORT + nq,)), (lf, np.float64, (nq + 1, max(nq, PEE + 3))),
        (ptr, np.int64, (7,)),
    )
    for a, dtype, shape in expect:
        if a.dtype != dtype or a.shape != shape or not a.flags.c_contiguous:
            raise ValueError(
                f"plant_kernel.context: an array of {a.dtype} {a.shape} where a C-contiguous "
                f"{np.dtype(dtype)} {shape} was expected"
            )
    ctx = np.zeros(CTX_SIZE, dtype=np.int64)
    ctx[:7] = ptr
    ctx[CTX_W:CTX_NQ] = [a.ctypes.data for a in (w, idx, par, drv, geo, lf)]
    ctx[CTX_NQ], ctx[CTX_N] = nq, n
    return ctx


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


def factor_array(nq: int) -> np.ndarray:
    """Return the array :func:`acceleration` keeps M's factor in (nq rows) and reports in."""
    return np.zeros((nq + 1, max(nq, PEE + 3)))


def warm_up(idx, par, drv, geo, ptr) -> tuple:
    """
    Call the compiled functions once on copies of a plant's arrays (``ptr``: its data's).

    numba loads (or compiles) a function at its first call, 0.2-0.5 s even from its on-disk
    cache: at the plant's construction, not in the first step of a run. The plant's data must
    hold a ``computeAllTerms`` of some state (M positive definite).

    Return the :func:`entry` of :func:`first_stage_at`, :func:`next_stage_at` and
    :func:`last_stage_at` for the argument types of these calls, which are the plant's.
    """
    nq = geo.shape[0] - SUPPORT
    d = drv.copy()
    stage(work_array(nq), 0, 0.0, np.zeros(nq), nq, idx, par, d)  # Plant._compiled_forces's
    w, lf = work_array(nq), factor_array(nq)  # alive while ctx is used
    ctx = context(w, idx, par, d, geo, lf, ptr)
    calls = ((first_stage_at, (ctx,)), (next_stage_at, (ctx, 1, 0.0, 0.0)),
             (last_stage_at, (ctx, 0.0, 0.0)))
    for fn, args in calls:
        fn(*args)
    return tuple(entry(fn, args) for fn, args in calls)


def entry(fn, args: tuple):
    """
    Return the machine code's entry of ``fn`` for the types of ``args``; ``fn`` if it has none.

    A call of a numba function first resolves its arguments' types to one of its compiled
    versions: about 0.5 us of the 2.0 us a call of :func:`next_stage` takes here, ten of them
    a control period. The entry skips that resolution and converts the arguments as the
    compiled version's types say, unchecked: a caller passes arguments of the types of
    ``args`` only (the plant: its own arrays, whose dtype, shape and layout never change, and
    Python ints and floats where ``args`` has them).
    """
    compiled = fn.overloads.get(tuple(typeof(a) for a in args))
    return fn if compiled is None else compiled.entry_point
