"""
The plant's compiled parts (numba): eqs. (2), (3), the rigid-body terms, the solve, RK4.

This is the plant's one implementation of its dynamics; there is no second, plain-Python copy.
The laws are compiled from their one spelling in the modules that state them:
:func:`~reconfig_insmc.core.friction.friction_law` (eq. 3),
:func:`~reconfig_insmc.core.harmonic_drive.drive_root` with
:func:`~reconfig_insmc.core.harmonic_drive.torsion_law` (eq. 2's true root),
:func:`~reconfig_insmc.core.harmonic_drive.ripple_law` (the kinematic error of eq. 5) and
:func:`~reconfig_insmc.core.config.ramped_sine` (the wall's motion); the controllers and the
Python helpers call the same functions uncompiled. Here they are combined into the generalized
forces (:func:`forces`), the rigid-body terms (:func:`rigid_body_terms`: M by the CRBA, the
nonlinear effects by the RNEA, the joints' Jacobians, the end effector's parent joint) and the
constrained forward dynamics (:func:`acceleration`), which the tests hold against Pinocchio's
``computeAllTerms`` and ``forwardDynamics`` as independent oracles.

A control period is one call, :func:`period_at`: each RK4 stage forms its state from the
previous stage's derivative and computes the forces there (:func:`stage`), the rigid-body terms
and the solve; :func:`finish` combines the four stages. Every sum here is a plain loop in a
fixed order: no BLAS or LAPACK, whose kernels change with the processor.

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
  the constraint flag and the end effector's support; ``ptr``: the addresses of the seven
  arrays of the rigid-body terms (:func:`terms_arrays`), laid out as Pinocchio's data;
* ``body`` (``Plant._bodies``, :data:`NBODY` columns) the model's joints and bodies, ``rb``
  the terms' scratch (:data:`NRB` columns), ``rep`` the first stage's report.

Few arrays per call: numba unboxes each array argument of a call from Python, 0.07-0.13 us
apiece. The plant's arrays are read by address: the plant steps with :func:`period_at`, whose
one array argument is the :func:`context` of all of them.

Numba caches compiled code on disk, but it checks only the file of each function it compiles,
not the files of the functions inlined into it. So the cache lives in a directory named by a
digest of this file and of the source of every function compiled here
(:func:`cache_directory`): a change to any of the laws, wherever it is written, compiles anew.
:mod:`loop_kernel`, whose compiled loop calls this module's functions, has a directory of its
own, named by a digest of both files and of the laws either compiles.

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


def cache_directory(files: tuple = (), functions: tuple = (), prefix: str = "numba") -> Path:
    """
    Return the directory of the compiled code: named by a digest of every compiled source.

    The digest covers this module's file and the source of each law it compiles, so an edit
    of eq. (2) or (3) in its own module gives a new directory, never a stale cache; and
    ``files`` and ``functions``, for a module whose compiled code calls this one's
    (:mod:`loop_kernel`, its own ``prefix``). Beside this file when it is writable
    (``__pycache__``), else in the user's cache directory.
    """
    h = hashlib.sha256(Path(__file__).read_bytes())
    for path in files:
        h.update(Path(path).read_bytes())
    for fn in _CALLEES + _LAWS + tuple(functions):
        h.update(inspect.getsource(fn).encode())
    name = f"{prefix}-{h.hexdigest()[:16]}"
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


def _prune(directory: Path, prefix: str = "numba") -> None:
    """Remove the caches of earlier sources beside ``directory``, of its prefix (best effort)."""
    try:
        for old in directory.parent.glob(f"{prefix}-*"):
            if old != directory and old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        pass


CACHE = cache_directory()
_prune(CACHE)
for _fn in _CALLEES:  # callable from compiled code, and still the plain function in Python
    register_jitable(_fn)


def njit(*args, directory: Path | None = None, **kwargs):
    """Compile with numba (``cache=True``), the cache in ``directory`` or :data:`CACHE`."""
    def deco(fn):
        with _caching_in(directory or CACHE):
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


_at = _pointer_at(types.float64)  # the plant's arrays (its context)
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
    Solve the constrained forward dynamics at ``w[XS]``, after :func:`rigid_body_terms` there.

    ``ptr`` holds the addresses of the terms (:func:`terms_arrays`): M, the nonlinear effects,
    the joints' Jacobians (world frame), the rotation and the translation of the end
    effector's parent joint, that joint's spatial velocity and velocity-product acceleration
    (local frame); laid out as Pinocchio's (Eigen's, by column), so the matrices are read here
    as their transposes. ``geo`` holds the end effector's offset in that joint's frame (m), the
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


# the body array (Plant._bodies): row 0 the gravity (m/s^2) and the end effector's parent
# joint; row j (joint j of the model, coordinate j - 1) its parent joint, the rotation and
# translation of its placement in the parent's frame, its motion subspace (linear, angular;
# revolute: the unit axis), its mass (kg), centre of mass (m) and inertia about it (kg m^2),
# both in the joint's frame
BP, BR, BT, BS, BM, BC, BI = 0, 1, 10, 13, 19, 20, 23
NBODY = 32
G0, EEJ = 0, 3  # row 0: gravity, the end effector's parent joint
# the scratch array of one evaluation, a row a joint (row 0 the world): world rotation and
# origin, motion subspace S (at the world's origin), velocity, velocity-product acceleration
# with gravity, force, and the composite inertia (mass, first moment, inertia about the origin)
RR, RP, RS, RV, RA, RF, RM, RH, RO = 0, 9, 12, 18, 24, 30, 36, 37, 40
NRB = 49


@njit
def _cross_add(out, o, a0, a1, a2, b0, b1, b2):
    """out[o:o + 3] += a x b."""
    out[o] += a1 * b2 - a2 * b1
    out[o + 1] += a2 * b0 - a0 * b2
    out[o + 2] += a0 * b1 - a1 * b0


@njit
def _inertia_times(r, v, o, f):
    """
    Write f[0:6] = I v, the spatial inertia of row ``r`` times the motion v[o:o + 6].

    The inertia: mass, first moment h, inertia about the world's origin I_o; the motion:
    linear at the origin, angular. Linear m v0 + w x h, angular I_o w + h x v0.
    """
    m = r[RM]
    h0, h1, h2 = r[RH], r[RH + 1], r[RH + 2]
    v0, v1, v2, w0, w1, w2 = v[o], v[o + 1], v[o + 2], v[o + 3], v[o + 4], v[o + 5]
    f[0] = m * v0 + (w1 * h2 - w2 * h1)
    f[1] = m * v1 + (w2 * h0 - w0 * h2)
    f[2] = m * v2 + (w0 * h1 - w1 * h0)
    for k in range(3):
        f[3 + k] = r[RO + 3 * k] * w0 + r[RO + 3 * k + 1] * w1 + r[RO + 3 * k + 2] * w2
    _cross_add(f, 3, h0, h1, h2, v0, v1, v2)


@njit
def _dot6(a, i, b, j):
    """a[i:i + 6] . b[j:j + 6]."""
    s = 0.0
    for k in range(6):
        s += a[i + k] * b[j + k]
    return s


@njit(error_model="numpy")
def rigid_body_terms(xs, nq, body, rb, mt, nle, jt, rt, op, vl, al):
    """
    Compute the rigid-body terms at the state ``xs`` = (q, v): what ``computeAllTerms`` gives.

    Into the arrays :func:`acceleration` reads (laid out as Pinocchio's, by column): the joint
    space inertia M (kg m^2, both triangles; the CRBA), the nonlinear effects C(q, v) v + g
    (N m; the RNEA at zero acceleration), the joints' Jacobian in the world frame (at its
    origin), the rotation and origin of the end effector's parent joint, and that joint's
    spatial velocity and velocity-product acceleration (without gravity) in its own frame.

    Every quantity is formed in the world frame, where the composite inertias add and the
    motions of a chain add: V_j = V_parent + S_j dq_j, A_j = A_parent + V_j x S_j dq_j (A_0 =
    -g), f_j = I_j A_j + V_j x* I_j V_j; nle_j = S_j . (sum of f over j's subtree) and M_ij =
    S_i . (I^c_j S_j) for i an ancestor of j. Joints are ordered parents first (``Plant``'s
    model). Pinocchio's ``computeAllTerms`` is the tests' oracle.
    """
    r0 = rb[0]
    for k in range(NRB):
        r0[k] = 0.0
    r0[RR] = r0[RR + 4] = r0[RR + 8] = 1.0
    for k in range(3):
        r0[RA + k] = -body[0, G0 + k]
    for j in range(1, nq + 1):  # forward: placements, motions, each body's force
        b, r = body[j], rb[j]
        pr = rb[int(b[BP])]
        a0, a1, a2 = b[BS + 3], b[BS + 4], b[BS + 5]
        qj, dqj = xs[j - 1], xs[nq + j - 1]
        c, s = math.cos(qj), math.sin(qj)
        oc = 1.0 - c
        # the joint's rotation exp(q [a]x) (Rodrigues), the placement's before it
        rq = (
            c + oc * a0 * a0, oc * a0 * a1 - s * a2, oc * a0 * a2 + s * a1,
            oc * a1 * a0 + s * a2, c + oc * a1 * a1, oc * a1 * a2 - s * a0,
            oc * a2 * a0 - s * a1, oc * a2 * a1 + s * a0, c + oc * a2 * a2,
        )
        for m in range(3):  # row m of R_parent R_placement, then of it times the joint's
            e0, e1, e2 = pr[RR + 3 * m], pr[RR + 3 * m + 1], pr[RR + 3 * m + 2]
            p0 = e0 * b[BR] + e1 * b[BR + 3] + e2 * b[BR + 6]
            p1 = e0 * b[BR + 1] + e1 * b[BR + 4] + e2 * b[BR + 7]
            p2 = e0 * b[BR + 2] + e1 * b[BR + 5] + e2 * b[BR + 8]
            for n in range(3):
                r[RR + 3 * m + n] = p0 * rq[n] + p1 * rq[3 + n] + p2 * rq[6 + n]
            r[RP + m] = pr[RP + m] + (e0 * b[BT] + e1 * b[BT + 1] + e2 * b[BT + 2])
        # S_j at the world's origin: angular R a, linear p x (R a)
        for m in range(3):
            r[RS + 3 + m] = r[RR + 3 * m] * a0 + r[RR + 3 * m + 1] * a1 + r[RR + 3 * m + 2] * a2
            r[RS + m] = 0.0
        _cross_add(r, RS, r[RP], r[RP + 1], r[RP + 2], r[RS + 3], r[RS + 4], r[RS + 5])
        for k in range(6):
            r[RV + k] = pr[RV + k] + r[RS + k] * dqj
            r[RA + k] = pr[RA + k]
        # A += V x (S dq): linear w x s_lin + v x s_ang, angular w x s_ang
        w0, w1, w2 = r[RV + 3], r[RV + 4], r[RV + 5]
        s0, s1, s2 = r[RS] * dqj, r[RS + 1] * dqj, r[RS + 2] * dqj
        t0, t1, t2 = r[RS + 3] * dqj, r[RS + 4] * dqj, r[RS + 5] * dqj
        _cross_add(r, RA, w0, w1, w2, s0, s1, s2)
        _cross_add(r, RA, r[RV], r[RV + 1], r[RV + 2], t0, t1, t2)
        _cross_add(r, RA + 3, w0, w1, w2, t0, t1, t2)
        # the body's inertia at the world's origin: m, h = m c, I_o = R I_c R^T + m (c.c - c c^T)
        m_ = b[BM]
        cw0 = r[RP] + r[RR] * b[BC] + r[RR + 1] * b[BC + 1] + r[RR + 2] * b[BC + 2]
        cw1 = r[RP + 1] + r[RR + 3] * b[BC] + r[RR + 4] * b[BC + 1] + r[RR + 5] * b[BC + 2]
        cw2 = r[RP + 2] + r[RR + 6] * b[BC] + r[RR + 7] * b[BC + 1] + r[RR + 8] * b[BC + 2]
        r[RM], r[RH], r[RH + 1], r[RH + 2] = m_, m_ * cw0, m_ * cw1, m_ * cw2
        cw = (cw0, cw1, cw2)
        cc = cw0 * cw0 + cw1 * cw1 + cw2 * cw2
        for m in range(3):
            for n in range(3):
                ri = 0.0
                for k in range(3):
                    rk = (r[RR + 3 * m] * b[BI + k] + r[RR + 3 * m + 1] * b[BI + 3 + k]
                          + r[RR + 3 * m + 2] * b[BI + 6 + k])
                    ri += rk * r[RR + 3 * n + k]
                r[RO + 3 * m + n] = ri + m_ * ((cc if m == n else 0.0) - cw[m] * cw[n])
        # f = I A + V x* (I V): with (L, H) = I V, V x* (L, H) = (w x L, w x H + v x L)
        f = r[RF:RF + 6]
        _inertia_times(r, r, RV, f)
        l0, l1, l2, g0, g1, g2 = f[0], f[1], f[2], f[3], f[4], f[5]
        _inertia_times(r, r, RA, f)
        _cross_add(f, 0, w0, w1, w2, l0, l1, l2)
        _cross_add(f, 3, w0, w1, w2, g0, g1, g2)
        _cross_add(f, 3, r[RV], r[RV + 1], r[RV + 2], l0, l1, l2)
    fc = rb[0, RF:RF + 6]  # scratch: I^c_j S_j (row 0's force is not used)
    for j in range(nq, 0, -1):  # backward: the subtree's force and inertia, M's column j
        r = rb[j]
        pj = int(body[j, BP])
        nle[j - 1] = _dot6(r, RS, r, RF)
        _inertia_times(r, r, RS, fc)
        mt[j - 1, j - 1] = _dot6(r, RS, fc, 0)
        i = pj
        while i > 0:
            mt[j - 1, i - 1] = mt[i - 1, j - 1] = _dot6(rb[i], RS, fc, 0)
            i = int(body[i, BP])
        for k in range(6):
            jt[j - 1, k] = r[RS + k]
        if pj > 0:
            pr = rb[pj]
            for k in range(6):
                pr[RF + k] += r[RF + k]
            for k in range(RM, NRB):
                pr[k] += r[k]
    # the end effector's parent joint e: its rotation (by column) and origin; V and A there,
    # in its frame: w_l = R^T w, v_l = R^T (v0 + w x p), likewise A without gravity
    r = rb[int(body[0, EEJ])]
    for m in range(3):
        for n in range(3):
            rt[n, m] = r[RR + 3 * m + n]
        op[m] = r[RP + m]
    _to_local(r, RV, 0.0, body, vl)
    _to_local(r, RA, 1.0, body, al)


@njit
def _to_local(r, o, grav, body, out):
    """Write into out the motion r[o:o + 6] (+ grav times gravity's) in row r's joint frame."""
    w0, w1, w2 = r[o + 3], r[o + 4], r[o + 5]
    u0 = r[o] + grav * body[0, G0] + (w1 * r[RP + 2] - w2 * r[RP + 1])
    u1 = r[o + 1] + grav * body[0, G0 + 1] + (w2 * r[RP] - w0 * r[RP + 2])
    u2 = r[o + 2] + grav * body[0, G0 + 2] + (w0 * r[RP + 1] - w1 * r[RP])
    for n in range(3):
        out[n] = r[RR + n] * u0 + r[RR + 3 + n] * u1 + r[RR + 6 + n] * u2
        out[3 + n] = r[RR + n] * w0 + r[RR + 3 + n] * w1 + r[RR + 6 + n] * w2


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


# the context array (:func:`context`): the addresses of the seven arrays of the rigid-body
# terms (as ``ptr``), then those of the plant's own arrays, then nq and n
CTX_W, CTX_IDX, CTX_PAR, CTX_DRV, CTX_GEO, CTX_LF, CTX_BODY, CTX_RB, CTX_REP = range(7, 16)
CTX_NQ, CTX_N = 16, 17
CTX_SIZE = 18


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
def terms_at(ctx):
    """:func:`rigid_body_terms` of the plant of ``ctx`` at its stage state ``w[XS]``."""
    nq = ctx[CTX_NQ]
    w = carray(_at(ctx[CTX_W]), (WORK_ROWS, 2 * nq))
    body = carray(_at(ctx[CTX_BODY]), (nq + 1, NBODY))
    rb = carray(_at(ctx[CTX_RB]), (nq + 1, NRB))
    rigid_body_terms(
        w[XS], nq, body, rb, carray(_at(ctx[0]), (nq, nq)), carray(_at(ctx[1]), (nq,)),
        carray(_at(ctx[2]), (nq, 6)), carray(_at(ctx[3]), (3, 3)), carray(_at(ctx[4]), (3,)),
        carray(_at(ctx[5]), (6,)), carray(_at(ctx[6]), (6,)),
    )


@njit
def period_at(ctx, t0, h, steps):
    """
    RK4 over one control period, ``steps`` steps of h (s) from t0 (s), the torques held.

    Each of the four evaluations of a step is :func:`rigid_body_terms`, then
    :func:`acceleration` and the next stage's forces (:func:`stage`). The first evaluation's
    report (lambda, phi, phi', p_ee, then each drive's tau_fc: the state and command of t0)
    goes into the context's report array. Returns (0, 0.0, steps), or, on an overload,
    (1 + the module, its torsion (rad), the step it happened in).
    """
    w, idx, par, drv, geo, lf = _plant_arrays(ctx)
    nq, n = ctx[CTX_NQ], ctx[CTX_N]
    rep = carray(_at(ctx[CTX_REP]), (PEE + 3 + n,))
    hh = 0.5 * h
    h6 = h / 6.0
    for j in range(steps):
        t = t0 + j * h
        code, dth = stage(w, 0, 0.0, w[ACC], nq, idx, par, drv)
        if code:
            return code, dth, j
        if j == 0:
            for i in range(n):
                rep[PEE + 3 + i] = drv[i, 0]
        for s in range(1, 4):  # the solve of stage s - 1, at ts, then stage s's forces
            terms_at(ctx)
            code, dth = next_stage(w, s, h if s == 3 else hh, idx, par, drv, geo, ctx,
                                   t if s == 1 else t + hh, lf)
            if j == 0 and s == 1:
                for k in range(PEE + 3):
                    rep[k] = lf[nq, k]
            if code:
                return code, dth, j
        terms_at(ctx)
        last_stage(w, h6, geo, ctx, t + h, lf)
    return 0, 0.0, steps


def context(w, idx, par, drv, geo, lf, ptr, body, rb, rep) -> np.ndarray:
    """
    Return the context array of a plant's arrays: the one argument of the ``*_at`` functions.

    numba unboxes every array argument of a call from Python (0.07-0.13 us apiece); the
    ``*_at`` functions take one array, this one, and find the plant's others at the addresses
    it holds (``ptr``: the seven arrays of the rigid-body terms, :func:`terms_arrays`). The
    arrays must live as long as the context and never be replaced (the plant keeps them as
    its own for its whole life); their dtype, shape and C layout are checked here.
    """
    nq = w.shape[1] // 2
    n = idx.shape[0]
    expect = (
        (w, np.float64, (WORK_ROWS, 2 * nq)), (idx, np.int64, (n, 2)),
        (par, np.float64, (n, NPAR)), (drv, np.float64, (n, 4)),
        (geo, np.float64, (SUPPORT + nq,)), (lf, np.float64, (nq + 1, max(nq, PEE + 3))),
        (ptr, np.int64, (7,)), (body, np.float64, (nq + 1, NBODY)),
        (rb, np.float64, (nq + 1, NRB)), (rep, np.float64, (PEE + 3 + n,)),
    )
    for a, dtype, shape in expect:
        if a.dtype != dtype or a.shape != shape or not a.flags.c_contiguous:
            raise ValueError(
                f"plant_kernel.context: an array of {a.dtype} {a.shape} where a C-contiguous "
                f"{np.dtype(dtype)} {shape} was expected"
            )
    ctx = np.zeros(CTX_SIZE, dtype=np.int64)
    ctx[:7] = ptr
    ctx[CTX_W:CTX_NQ] = [a.ctypes.data for a in (w, idx, par, drv, geo, lf, body, rb, rep)]
    ctx[CTX_NQ], ctx[CTX_N] = nq, n
    return ctx


def terms_arrays(nq: int) -> tuple:
    """
    Return the zeroed arrays of :func:`rigid_body_terms` and their addresses.

    M (nq x nq), the nonlinear effects (nq), the Jacobian by column (nq x 6), the end
    effector's parent joint's rotation by column (3 x 3), origin (3), velocity and acceleration
    (6 each). M's entries of joints on different branches stay zero: they are never written.
    """
    arrays = (np.zeros((nq, nq)), np.zeros(nq), np.zeros((nq, 6)), np.zeros((3, 3)),
              np.zeros(3), np.zeros(6), np.zeros(6))
    return arrays, np.array([a.ctypes.data for a in arrays], dtype=np.int64)


def scratch_arrays(nq: int, n: int) -> tuple:
    """Return a zeroed scratch array of the rigid-body terms and a zeroed report array."""
    return np.zeros((nq + 1, NRB)), np.zeros(PEE + 3 + n)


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


def warm_up(idx, par, drv, geo, body) -> tuple:
    """
    Call the compiled functions once on copies of a plant's arrays.

    numba loads (or compiles) a function at its first call, 0.2-0.5 s even from its on-disk
    cache: at the plant's construction, not in the first step of a run. Return the
    :func:`entry` of :func:`period_at` and :func:`terms_at` for the argument types of these
    calls, which are the plant's.
    """
    nq = geo.shape[0] - SUPPORT
    n = idx.shape[0]
    d = drv.copy()
    stage(work_array(nq), 0, 0.0, np.zeros(nq), nq, idx, par, d)  # Plant._forces's
    w, lf = work_array(nq), factor_array(nq)  # alive while ctx is used
    arrays, ptr = terms_arrays(nq)
    rb, rep = scratch_arrays(nq, n)
    w[X, :nq] = 0.1  # a state where M is positive definite
    ctx = context(w, idx, par, d, geo, lf, ptr, body, rb, rep)
    calls = ((period_at, (ctx, 0.0, 1e-4, 1)), (terms_at, (ctx,)))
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
