"""
Small dense linear algebra in a fixed order of operations, without BLAS or LAPACK.

numpy's ``@``, ``dot``, ``linalg.solve``, ``det`` and ``inv`` go through OpenBLAS, which picks
its kernels for the processor it runs on (``OPENBLAS_CORETYPE`` overrides the choice). Kernels
differ in how they order and fuse the multiply-adds, so the same product or solve can differ
in its last bits from one machine to another, and a switching law (SMC) amplifies that
round-off into visibly different runs. Everything the simulation loop, its outputs and its
metrics compute with vectors of at most a few dozen entries goes through this module instead:

* the solve and the determinant by Gaussian elimination with partial pivoting, in plain loops
  on arrays that the plant's kernel compiles (:func:`lu_factor`, :func:`lu_solve`), and
  products of Python floats (lists), each sum taken left to right;
* on numpy arrays, products written as elementwise multiplies and adds in a fixed order
  (:func:`rows_dot`, :func:`combine`): IEEE rounds each elementwise operation exactly,
  whatever SIMD width numpy's loops use, and numpy never fuses a multiply with an add.

The matrices here are the task Jacobian of the inverse kinematics (n x n, n = 2..6) and the
interpolation basis of :class:`~reconfig_insmc.core.trajectory.KnotReference`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def lu_factor(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """
    Return (LU, perm, sign): Gaussian elimination with partial pivoting of the square ``a``.

    ``LU`` holds U on and above its diagonal and the multipliers of L (unit diagonal) below it,
    for the rows of ``a`` in the order ``perm``; ``sign`` is the permutation's sign (+-1). The
    pivot of a column is its first entry of largest magnitude. ``sign`` is 0.0 when a pivot is
    zero or not finite (the matrix is singular or not finite: :func:`lu_solve` must not be
    called then). Plain loops on arrays: the plant's kernel compiles this very function
    (``plant_kernel.lu_factor``) for the inverse kinematics.
    """
    n = a.shape[0]
    lu = a.copy()
    perm = np.arange(n)
    sign = 1.0
    for k in range(n):
        p, best = k, abs(lu[k, k])
        for i in range(k + 1, n):
            v = abs(lu[i, k])
            if v > best:
                p, best = i, v
        piv = lu[p, k]
        if piv == 0.0 or not math.isfinite(piv):
            return lu, perm, 0.0
        if p != k:
            for j in range(n):
                lu[k, j], lu[p, j] = lu[p, j], lu[k, j]
            perm[k], perm[p] = perm[p], perm[k]
            sign = -sign
        for i in range(k + 1, n):
            m = lu[i, k] / piv
            lu[i, k] = m
            for j in range(k + 1, n):
                lu[i, j] = lu[i, j] - m * lu[k, j]
    return lu, perm, sign


def lu_solve(lu: np.ndarray, perm: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Solve ``a x = b`` from :func:`lu_factor` of ``a``: forward, then back substitution.

    Each sum is taken left to right. Compiled as ``plant_kernel.lu_solve``.
    """
    n = lu.shape[0]
    x = np.empty(n)
    for i in range(n):
        x[i] = b[perm[i]]
    for i in range(n):  # L z = P b
        s = x[i]
        for j in range(i):
            s = s - lu[i, j] * x[j]
        x[i] = s
    for i in range(n - 1, -1, -1):  # U x = z
        s = x[i]
        for j in range(i + 1, n):
            s = s - lu[i, j] * x[j]
        x[i] = s / lu[i, i]
    return x


def lu_det(lu: np.ndarray, sign: float) -> float:
    """Return the determinant from :func:`lu_factor`: the permutation's sign times the pivots."""
    out = sign
    for i in range(lu.shape[0]):
        out *= lu[i, i]
    return out


def matvec(a: Sequence[Sequence[float]], x: Sequence[float]) -> list[float]:
    """Return ``a x`` (a as rows), each entry summed left to right."""
    out = []
    for row in a:
        s = 0.0
        for r, v in zip(row, x):
            s += r * v
        out.append(s)
    return out


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    """Return the inner product of two sequences of floats, summed left to right."""
    s = 0.0
    for x, y in zip(a, b):
        s += x * y
    return s


def rows_dot(x: np.ndarray, v: Sequence[float]) -> np.ndarray:
    """
    Return ``x @ v`` for x of shape (..., m) and a vector v of m floats, without BLAS.

    The sum ``x[..., 0] v[0] + x[..., 1] v[1] + ...`` is taken left to right, elementwise.
    """
    x = np.asarray(x, dtype=float)
    v = [float(c) for c in v]
    if x.shape[-1] != len(v):
        raise ValueError(f"rows_dot: rows of {x.shape[-1]} entries against a vector of {len(v)}")
    out = x[..., 0] * v[0]
    for j in range(1, len(v)):
        out = out + x[..., j] * v[j]
    return out


def combine(basis: np.ndarray, coef: np.ndarray, out: np.ndarray) -> None:
    """
    Write ``basis @ coef`` (shapes (r, m) and (m, c)) into ``out`` (r, c), summed in order.

    ``out[i, j] = basis[i, 0] coef[0, j] + basis[i, 1] coef[1, j] + ...``, left to right: the
    same numbers on every machine. Plain loops on arrays: the plant's kernel compiles this very
    function (``plant_kernel.combine``) for the references between the IK's knots.
    """
    rows, m = basis.shape
    cols = coef.shape[1]
    for i in range(rows):
        for j in range(cols):
            s = basis[i, 0] * coef[0, j]
            for k in range(1, m):
                s = s + basis[i, k] * coef[k, j]
            out[i, j] = s


def vecmat(v: Sequence[float], a: Sequence[Sequence[float]]) -> list[float]:
    """Return ``v @ a`` (a as rows) as floats, each entry summed left to right."""
    out = [v[0] * x for x in a[0]]
    for vk, row in zip(v[1:], a[1:]):
        out = [o + vk * x for o, x in zip(out, row)]
    return out


def norm(v: Sequence[float]) -> float:
    """Return the Euclidean norm of a vector of floats (:func:`dot` with itself, its root)."""
    v = [float(c) for c in v]
    return math.sqrt(dot(v, v))


def row_norms(x: np.ndarray) -> np.ndarray:
    """Return the Euclidean norm of each row of x (shape (..., m)), summed left to right."""
    x = np.asarray(x, dtype=float)
    s = x[..., 0] * x[..., 0]
    for j in range(1, x.shape[-1]):
        s = s + x[..., j] * x[..., j]
    return np.sqrt(s)


def symmetric_eigenvalues_3x3(m: Sequence[Sequence[float]]) -> tuple[float, float, float]:
    """
    Return the eigenvalues of a real symmetric 3 x 3 matrix, ascending, in closed form.

    The trigonometric solution of the characteristic cubic (O. K. Smith, Comm. ACM 4(4), 1961):
    with q = tr(m)/3, p = sqrt(tr((m - q I)^2)/6) and B = (m - q I)/p, the eigenvalues are
    ``q + 2 p cos(phi + 2 pi k/3)`` for phi = acos(det(B)/2)/3.
    """
    (a11, a12, a13), (_, a22, a23), (_, _, a33) = m
    p1 = a12 * a12 + a13 * a13 + a23 * a23
    if p1 == 0.0:
        return tuple(sorted((float(a11), float(a22), float(a33))))  # type: ignore[return-value]
    q = (a11 + a22 + a33) / 3.0
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p = math.sqrt((b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * p1) / 6.0)
    b11, b22, b33, b12, b13, b23 = b11 / p, b22 / p, b33 / p, a12 / p, a13 / p, a23 / p
    r = 0.5 * (b11 * (b22 * b33 - b23 * b23) - b12 * (b12 * b33 - b23 * b13)
               + b13 * (b12 * b23 - b22 * b13))
    phi = math.acos(min(1.0, max(-1.0, r))) / 3.0
    big = q + 2.0 * p * math.cos(phi)
    small = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return small, 3.0 * q - big - small, big
