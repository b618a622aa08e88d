"""
The plant's compiled parts (numba): eqs. (2) and (3), the RK4 bookkeeping, the constrained solve.

This is the plant's one implementation of its dynamics; there is no second, plain-Python copy.
The laws are compiled from their one spelling in the modules that state them:
:func:`~reconfig_insmc.core.friction.friction_law` (eq. 3),
:func:`~reconfig_insmc.core.harmonic_drive.drive_root` with
:func:`~reconfig_insmc.core.harmonic_drive.torsion_law` (eq. 2's true root),
:func:`~reconfig_insmc.core.harmonic_drive.ripple_law` (the kinematic error of eq. 5) and
:func:`~reconfig_insmc.core.config.ramped_sine` (the wall's motion); the controllers and the
Python helpers call the same functions uncompiled. Here they are combined into the generalized
forces (:func:`forces`) and the constrained forward dynamics (:func:`acceleration`), which the
tests hold against Pinocchio's ``forwardDynamics`` and RNEA as independent oracles.

One call per evaluation of the dynamics: :func:`stage` forms the RK4 stage state from the
previous stage's derivative and computes the generalized forces of the drives, friction and
motors at it; :func:`finish` combines the four stages. Pinocchio's one call stays in Python
between them. After the plant's one ``computeAllTerms`` of the stage state,
:func:`acceleration` reads Pinocchio's data by address and solves for the accelerations and
lambda, so an evaluation is one Pinocchio call and one compiled call. Every sum here is a plain
loop in a fixed order: no BLAS or LAPACK, whose kernels change with the processor.

Layout of the arrays (one row per module):

* ``idx``: link index, rotor index;
* ``par``: gamma, 1/gamma, kinematic-error amplitude and phase; friction b_f, f_c, f_s, f_tau,
  f_theta, cycles, v_s; the drive's constants of :func:`harmonic_drive.drive_constants` (cf, k,
  cfk, c_w, wg, wg_slope, limit) (:data:`NPAR` columns);
* ``drv``: the drive's last root tau, its torsion, and the inverse's first two derivatives
  (the warm start of :func:`harmonic_drive.drive_root`);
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
argument is the :func:`context` of all of them.

Numba caches compiled code on disk, but it checks only the file of each function it compiles,
not the files of the functions inlined into it. So the cache lives in a directory named by a
digest of the source of every function compiled here (:func:`cache_directory`): a change to
any of the laws, wherever it is written, compiles anew.

Why one file of this length: numba compiles what one module defines together, and the
compiled cache is keyed by this file's digest; the stages share one work-array layout.
"""

from __future__ import annotations

from contextlib import contextmanager
import hashlib
import inspect
import math
import os
from pathlib import Path
import shutil

import numba
from numba import carray, typeof, types
from numba.extending import intrinsic, register_jitable
import numpy as np

from reconfig_insmc.core import config as _config, friction as _friction_mod
from reconfig_insmc.core import harmonic_drive as _hd
from reconfig_insmc.core import linalg as _linalg

#: the laws compiled here, where they are written (callees registered first)
_CALLEES = (_hd.offset_law, _hd.torsion_law)
_LAWS = (_friction_mod.friction_law, _hd.drive_root, _hd.ripple_law, _config.ramped_sine,
         _linalg.combine, _linalg.lu_factor, _linalg.lu_solve, _linalg.lu_det)


def cache_directory() -> Path:
    """
    Return the directory of the compiled code: named by a digest of every compiled source.

    The digest covers this module's file and the source of each law it compiles, so an edit
    of eq. (2) or (3) in its own module gives a new directory, never a stale cache. Beside this
    file when it is writable (``__pycache__``), else in the user's cache directory.
    """
    h = hashlib.sha256(Path(__file__).read_bytes())
    for fn in _CALLEES + _LAWS:
        h.update(inspect.getsource(fn).encode())
    name = f"numba-{h.hexdigest()[:16]}"
    local = Path(__file__).resolve().parent / "__pycache__"
    if os.access(local if local.exists() else local.parent, os.W_OK):
        return local / name
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "reconfig_insmc" / name


@contextmanager
def _caching_in(directory: Path):
    """Compile the functions decorated in the block with their cache in ``directory``."""
    before = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(directory)
    try:
        yield
    finally:
        numba.config.CACHE_DIR = before


def _prune(directory: Path) -> None:
    """Remove the caches of earlier sources beside ``directory`` (best effort)."""
    try:
        for old in directory.parent.glob("numba-*"):
            if old != directory and old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        pass


CACHE = cache_directory()
_prune(CACHE)
for _fn in _CALLEES:  # callable from compiled code, and still the plain function in Python
    register_jitable(_fn)


def njit(*args, **kwargs):
    """Compile a function with numba (``cache=True``), the cache in :data:`CACHE`."""
    def deco(fn):
        with _caching_in(CACHE):
            return numba.njit(cache=True, **kwargs)(fn)

    if args and callable(args[0]):
        return deco(args[0])
    return deco


_friction_law = njit(_friction_mod.friction_law)  # eq. (3)
_drive_root = njit(_hd.drive_root)  # eq. (2)'s true root
_ripple = njit(_hd.ripple_law)  # the kinematic error and its derivative (eq. 5's ripple)
_wall = njit(_config.ramped_sine)  # the very function of PlaneConstraint.wall
combine = njit(_linalg.combine)  # the references between the IK's knots (KnotReference)
lu_factor = njit(_linalg.lu_factor)  # the IK's solves (InverseKinematics)
lu_solve = njit(_linalg.lu_solve)
lu_det = njit(_linalg.lu_det)

NPAR = 18
GAM, INV_GAM, KA, KPH = 0, 1, 2, 3
B, FC, FS, FT, FTH, CYC, VS = 4, 5, 6, 7, 8, 9, 10
CF, K, CFK, CW, WG, WGS, LIM = 11, 12, 13, 14, 15, 16, 17
X, K1, XS, GEN, TAU = 0, 1, 4, 5, 6  # rows of the work array w
ACC, AFREE, MJN, JN = 7, 8, 9, 10  # ... and its rows of the constrained dynamics (first nq)
WORK_ROWS = 11
LAM, PHI, DPHI, PEE = 0, 1, 2, 3  # the report row of the factor array (p_ee: 3 entries)
TF, NRM, ALPHA, BB, CONSTRAINED = 0, 3, 6, 7, 8  # the geometry array: constants,
WALL = 9  # the wall's offset, amplitude, omega, phase and ramp (config.ramped_sine),
SUPPORT = 14  # and the support mask (nq entries)


@njit
def forces(xs, nq, tau_motor, idx, par, drv, gen):
    """
    Write each joint's generalized force (N m) at the state ``xs`` into ``gen``.

    Returns (0, 0.0), or (1 + the overloaded module, its torsion (rad)).

    Link joint i gets the true drive torque tau_fc of eq. (2) at the effective torsion
    ``theta_m/gamma - q - e_k(theta_m)``; rotor joint i the motor torque minus the friction of
    eq. (3) and the drive's reaction ``tau_fc (1/gamma - e_k'(theta_m))`` (docs/model.md). On an
    overload, ``drv[i]`` is left as it was and ``gen`` is incomplete.
    """
    for i in range(idx.shape[0]):
        li, ri = idx[i, 0], idx[i, 1]
        p = par[i]
        d = drv[i]
        th_m = xs[ri]
        gam = p[GAM]
        theta = th_m / gam
        ek, dek = _ripple(th_m, p[KA], p[KPH])
        dtheta = theta - xs[li] - ek
        lim = p[LIM]
        if not -lim < dtheta < lim:
            return i + 1, dtheta
        tau, d1, d2 = _drive_root(dtheta, d[0], d[1], d[2], d[3], p[CF], p[K], p[CFK], p[CW],
                                  p[INV_GAM], p[WG], p[WGS])
        d[0], d[1], d[2], d[3] = tau, dtheta, d1, d2
        gen[li] = tau
        fric = _friction_law(theta, xs[nq + ri] / gam, p[B], p[FC], p[FS], p[FT],
                             p[FTH], p[CYC], p[VS])
        gen[ri] = tau_motor[i] - fric - tau * (p[INV_GAM] - dek)
    return 0, 0.0


@njit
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


@njit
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


@njit(error_model="numpy")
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


@njit(error_model="numpy")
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


@njit
def next_stage(w, s, c, idx, par, drv, geo, ptr, t, lf):
    """:func:`acceleration` of stage s - 1 (at time t), then :func:`stage` s: one call each."""
    acceleration(w, geo, ptr, t, lf)
    return stage(w, s, c, w[ACC], w.shape[1] // 2, idx, par, drv)


@njit
def last_stage(w, h6, geo, ptr, t, lf):
    """:func:`acceleration` of stage 3 (at t), then :func:`finish`: the end state in ``w[X]``."""
    acceleration(w, geo, ptr, t, lf)
    finish(w, w[ACC], w.shape[1] // 2, h6)


# the context array (:func:`context`): the addresses of Pinocchio's seven arrays (as ``ptr``),
# then those of the plant's own arrays, then nq and n
CTX_W, CTX_IDX, CTX_PAR, CTX_DRV, CTX_GEO, CTX_LF, CTX_NQ, CTX_N = range(7, 15)
CTX_SIZE = 15


@njit
def _plant_arrays(ctx):
    """Return (w, idx, par, drv, geo, lf) of the plant whose :func:`context` ``ctx`` is."""
    nq, n = ctx[CTX_NQ], ctx[CTX_N]
    w = carray(_at(ctx[CTX_W]), (WORK_ROWS, 2 * nq))
    idx = carray(_at_int(ctx[CTX_IDX]), (n, 2))
    par = carray(_at(ctx[CTX_PAR]), (n, NPAR))
    drv = carray(_at(ctx[CTX_DRV]), (n, 4))
    geo = carray(_at(ctx[CTX_GEO]), (SUPPORT + nq,))
    lf = carray(_at(ctx[CTX_LF]), (nq + 1, max(nq, PEE + 3)))
    return w, idx, par, drv, geo, lf


@njit
def first_stage_at(ctx):
    """:func:`stage` 0 of the plant of ``ctx``: the forces at the step's start state."""
    w, idx, par, drv, geo, lf = _plant_arrays(ctx)
    return stage(w, 0, 0.0, w[ACC], w.shape[1] // 2, idx, par, drv)


@njit
def next_stage_at(ctx, s, c, t):
    """:func:`next_stage` of the plant of ``ctx``."""
    w, idx, par, drv, geo, lf = _plant_arrays(ctx)
    return next_stage(w, s, c, idx, par, drv, geo, ctx, t, lf)


@njit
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
        (w, np.float64, (WORK_ROWS, 2 * nq)), (idx, np.int64, (n, 2)),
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


def pack(links: list, rotors: list, drives: list, frictions: list) -> tuple:
    """
    Return (idx, par, drv) of the plant's modules (the layout above).

    ``links``, ``rotors``: each module's link and rotor coordinate; ``drives``: their
    HarmonicDriveParams (the true drives, ripple included); ``frictions``: their FrictionParams.
    The drive states start at tau = 0, torsion 0 (the warm start of a new drive).
    """
    n = len(links)
    idx = np.zeros((n, 2), dtype=np.int64)
    par = np.zeros((n, NPAR))
    drv = np.zeros((n, 4))
    for i, (li, ri, hd, fr) in enumerate(zip(links, rotors, drives, frictions)):
        cf, k, cfk, c_w, inv_gam, wg, wg_slope, limit = _hd.drive_constants(hd)
        idx[i] = (li, ri)
        par[i] = (
            hd.gamma, inv_gam, hd.kinematic_error, hd.kinematic_error_phase,
            fr.b_f, fr.f_c, fr.f_s, fr.f_tau, fr.f_theta, fr.f_theta_cycles, fr.sign_velocity,
            cf, k, cfk, c_w, wg, wg_slope, limit,
        )
        drv[i] = (0.0, 0.0, 1.0 / (1.0 / k + wg_slope), 0.0)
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
