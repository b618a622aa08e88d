"""
Joint references from the end-effector task on the constraint (inverse kinematics).

The task fixes n equations in the n link angles q (docs/model.md, "Task"):

* the constraint ``n . p(q) = d(t)`` (the end effector stays on the moving plane);
* the path ``u . p(q) = s_d(t)`` along a direction u in the plane;
* for n > 2 modules, joint-space rules ``w_j . q = r_j``.

:class:`ReferenceGenerator` solves them by Newton's method, warm-started from the previous
sample, and returns y_r, dy_r/dt (from ``A dq = rhs``) and d2y_r/dt2 (``A d2q = rhs' - Jdot dq``).
Every module's own reference is one row of that result; the generator itself is the task
planner, not part of any module controller. Its linear algebra is :mod:`linalg`'s, in a fixed
order of operations (no BLAS or LAPACK), so the references are the same numbers on every
machine.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from reconfig_insmc.core import linalg, plant_kernel as kn
from reconfig_insmc.core.arm import build_arm_model
from reconfig_insmc.core.config import ArmConfig

WORLD = pin.LOCAL_WORLD_ALIGNED


def frame_translation_view(model: pin.Model, data: pin.Data, frame: int):
    """
    Return ``data.oMf[frame].translation`` (m, world) as a view that follows the data, or None.

    Looking the frame up costs about 2 us a call (eigenpy wraps the placement each time); the
    view reads the same memory, which does not move while the data lives. Checked here
    through a ``framesForwardKinematics`` at another configuration: a binding that returned a
    copy gives None, and the caller looks the frame up each time instead.
    """
    view = data.oMf[frame].translation
    if view.flags.owndata or view.dtype != np.float64 or view.shape != (3,):
        return None
    rng = np.random.default_rng(0)
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    before = view.copy()
    pin.framesForwardKinematics(model, data, rng.uniform(-1.0, 1.0, model.nq))
    after = data.oMf[frame].translation
    follows = np.array_equal(view, after) and not np.array_equal(before, after)
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    return view if follows else None


class IKError(RuntimeError):
    """The task cannot be met: the path leaves the workspace or crosses a singularity."""


class ReferenceGenerator:
    """Joint-space references (rad, rad/s, rad/s^2) of every module for the task of ``cfg``."""

    def __init__(self, cfg: ArmConfig, tol: float = 1e-13, max_iter: int = 50):
        self.cfg = cfg
        self.arm = build_arm_model(cfg, with_rotors=False)
        self.model = self.arm.model
        self.data = self.model.createData()
        self.n = cfg.n
        self.normal = np.asarray(cfg.constraint.normal, dtype=float)
        self.direction = np.asarray(cfg.task.direction, dtype=float)
        self.rows = np.vstack([self.normal, self.direction])
        self.W = np.array([w for w, _ in cfg.task.redundancy], dtype=float).reshape(-1, self.n)
        self.r = np.array([r for _, r in cfg.task.redundancy], dtype=float)
        self.tol, self.max_iter = tol, max_iter
        self.q = np.asarray(cfg.task.ik_guess, dtype=float).copy()
        self._A = np.zeros((self.n, self.n))
        self._A[2:] = self.W
        self._rows = self.rows.tolist()  # the task's rows as floats (linalg's products)
        self._W_rows = self.W.tolist()
        self._zeros = np.zeros(self.n)
        self._r_list = self.r.tolist()
        self._zero_list = [0.0] * len(self.r)
        self._last = None
        # the end effector's position (m) in the data, as a view that follows it (or None)
        self._p = frame_translation_view(self.model, self.data, self.arm.ee_frame)

    def targets(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Task values, rates and accelerations at t: [d(t), s_d(t), r...]."""
        d, dd, ddd = self.cfg.constraint.wall(t)
        s, ds, dds = self.cfg.task.path(t)
        zero = self._zero_list
        return (np.array([d, s, *self._r_list]), np.array([dd, ds, *zero]),
                np.array([ddd, dds, *zero]))

    def task_values(self, t: float) -> np.ndarray:
        """Return the task values at t, [d(t), s_d(t), r...] (m, m, rad): targets' first."""
        return np.array([self.cfg.constraint.wall(t)[0], self.cfg.task.path(t)[0],
                         *self._r_list])

    def _ee_in_data(self) -> np.ndarray:
        """Return the end effector's position (m) in the data: the view, else the lookup."""
        return self._p if self._p is not None else self.data.oMf[self.arm.ee_frame].translation

    def _task_of(self, q: np.ndarray) -> np.ndarray:
        """Return the task's functions [n . p, u . p, w . q...] at q (its kinematics done)."""
        p = self._ee_in_data().tolist()
        F = [linalg.dot(row, p) for row in self._rows]
        if self._W_rows:
            ql = q.tolist()
            F += [linalg.dot(w, ql) for w in self._W_rows]
        return np.array(F)

    def _residual(self, q: np.ndarray, val: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task residual F(q) (m, rad) and task Jacobian A(q)."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.arm.ee_frame, WORLD)[:3]
        A, J3 = self._A, J.tolist()
        for i, row in enumerate(self._rows):  # A[:2] = rows @ J, without BLAS
            A[i] = linalg.vecmat(row, J3)
        return self._task_of(q) - val, A

    def position_residual(self, q: np.ndarray, val: np.ndarray) -> np.ndarray:
        """
        Return the task residual F(q) - val (m, rad) alone, without the Jacobian.

        The same numbers as :meth:`_residual`'s first: Pinocchio's frame placement after
        ``framesForwardKinematics`` is the very one ``computeFrameJacobian`` leaves (tested).
        """
        pin.framesForwardKinematics(self.model, self.data, q)
        return self._task_of(q) - val

    def solve_position(self, t: float) -> np.ndarray:
        """Link angles (rad) meeting the task at time t (Newton from the last solution)."""
        return self._solve(t, self.task_values(t))[0]

    def _solve(self, t: float, val: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Newton's method on the task at time t; (q, task Jacobian A at q).

        Each step solves ``A dq = F`` by :func:`linalg.lu_factor` and :func:`linalg.lu_solve`,
        compiled (no LAPACK, the same numbers on every machine). A non-finite residual, or a
        singular A, is an :class:`IKError`.
        """
        q = self._predict(t)
        for _ in range(self.max_iter):
            F, A = self._residual(q, val)
            Fl = F.tolist()
            if not math.isfinite(sum(Fl)):
                raise IKError(f"non-finite task residual at t = {t:.4f} s, q = {q}")
            if max(map(abs, Fl)) < self.tol:
                break
            lu, perm, sign = kn.lu_factor(A)
            if sign == 0.0:
                raise IKError(f"singular task Jacobian at t = {t:.4f} s, q = {q}")
            q = q - kn.lu_solve(lu, perm, F)
        else:
            raise IKError(
                f"inverse kinematics did not converge at t = {t:.4f} s "
                f"(residual {np.max(np.abs(F)):.3g})"
            )
        self.q = q
        return q, A

    def _predict(self, t: float) -> np.ndarray:
        """Start of the Newton iteration: the last solution, advanced along its rates."""
        if self._last is None:
            return self.q.copy()
        t0, q0, dq0, ddq0 = self._last
        dt = t - t0
        c = 0.5 * dt * dt  # q0 + dt dq0 + c ddq0 in floats: numpy's elementwise numbers
        return np.array([a + dt * b + c * g
                         for a, b, g in zip(q0.tolist(), dq0.tolist(), ddq0.tolist())])

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_r, dy_r, d2y_r) of all modules at time t (s)."""
        val, rate, acc = self.targets(t)
        q, A = self._solve(t, val)  # A: the task Jacobian of the last Newton iterate, at q
        # a singular task matrix means the path crosses a singularity of the arm
        rows = A.tolist()
        scale = math.prod(math.sqrt(sum(a * a for a in row)) for row in rows)
        lu, perm, sign = kn.lu_factor(A)
        det = abs(kn.lu_det(lu, sign)) if sign != 0.0 else math.nan  # 0.0: a bad pivot
        if not det > 1e-8 * scale:
            raise IKError(
                f"task Jacobian is near-singular at t = {t:.4f} s "
                f"(|det| / row norms = {det / scale:.3g})"
            )
        dq = kn.lu_solve(lu, perm, rate)
        pin.forwardKinematics(self.model, self.data, q, dq, self._zeros)
        drift = pin.getFrameClassicalAcceleration(
            self.model, self.data, self.arm.ee_frame, WORLD
        ).linear.tolist()
        accl = acc.tolist()
        for i, row in enumerate(self._rows):
            accl[i] -= linalg.dot(row, drift)
        ddq = kn.lu_solve(lu, perm, np.array(accl))
        self._last = (t, q, dq, ddq)
        return q, dq, ddq

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (m, world) at link angles q."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self._ee_in_data().copy()


def quintic_hermite_basis(steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the quintic Hermite basis at s = m / steps, m = 0 .. steps-1, and two derivatives.

    Each is a (steps, 6) array whose columns weigh (y0, T y0', T^2 y0'', y1, T y1', T^2 y1'')
    of the knots at s = 0 and s = 1 (T: the knot interval, s). Row m of the first gives y(s_m);
    of the second, T y'(s_m); of the third, T^2 y''(s_m). The quintic matches value, rate and
    acceleration at both knots, as joint_trajectory_controller's quintic spline does.
    """
    s = np.arange(steps, dtype=float) / steps
    s2, s3, s4, s5 = s * s, s ** 3, s ** 4, s ** 5
    value = np.stack([
        1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5,
        s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5,
        0.5 * (s2 - 3.0 * s3 + 3.0 * s4 - s5),
        10.0 * s3 - 15.0 * s4 + 6.0 * s5,
        -4.0 * s3 + 7.0 * s4 - 3.0 * s5,
        0.5 * (s3 - 2.0 * s4 + s5),
    ], axis=1)
    rate = np.stack([
        -30.0 * s2 + 60.0 * s3 - 30.0 * s4,
        1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s4,
        s - 4.5 * s2 + 6.0 * s3 - 2.5 * s4,
        30.0 * s2 - 60.0 * s3 + 30.0 * s4,
        -12.0 * s2 + 28.0 * s3 - 15.0 * s4,
        1.5 * s2 - 4.0 * s3 + 2.5 * s4,
    ], axis=1)
    acc = np.stack([
        -60.0 * s + 180.0 * s2 - 120.0 * s3,
        -36.0 * s + 96.0 * s2 - 60.0 * s3,
        1.0 - 9.0 * s + 18.0 * s2 - 10.0 * s3,
        60.0 * s - 180.0 * s2 + 120.0 * s3,
        -24.0 * s + 84.0 * s2 - 60.0 * s3,
        3.0 * s - 12.0 * s2 + 10.0 * s3,
    ], axis=1)
    return value, rate, acc


class KnotReference:
    """
    The generator's references at t_k = k h, solved exactly every ``knot_steps`` steps.

    Between two knots the samples are the quintic Hermite interpolant of the knots' (y_r,
    dy_r, d2y_r), evaluated as a small matrix product (:func:`linalg.combine`, in a fixed
    order), instead of a Newton solve each: the IK is the costliest part of a step otherwise.
    Each interval is checked: the task residual |F(y_r) - [d, s_d, r]| of its middle sample
    must be below ``check_tol`` (m, rad), and an interval that fails (a fast task, or a kink
    such as the end of a ramp inside it) is solved exactly at every sample instead.
    ``knot_steps = 1`` solves every sample. The interpolation error is measured in
    docs/model.md ("Task").
    """

    def __init__(self, generator: ReferenceGenerator, h: float, knot_steps: int,
                 check_tol: float = 1e-12):
        if knot_steps < 1:
            raise ValueError(f"knot_steps must be >= 1, not {knot_steps}")
        self.gen, self.h, self.m = generator, h, int(knot_steps)
        self.check_tol = check_tol
        self.T = self.m * h
        b0, b1, b2 = quintic_hermite_basis(self.m)
        self._basis = np.vstack([b0, b1 / self.T, b2 / (self.T * self.T)])
        self._knot = None  # (k, y_r, dy_r, d2y_r) of the last knot solved
        self.exact_intervals = 0  # intervals that failed the check and were solved per sample

    def block(self, k0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        (y_r, dy_r, d2y_r) of steps k0 .. k0+knot_steps-1, as (knot_steps, n) arrays.

        Blocks must be asked for in order, k0 = 0, knot_steps, 2 knot_steps, ...
        """
        gen, h, m = self.gen, self.h, self.m
        if self._knot is None or self._knot[0] != k0:
            if k0 != 0 and self._knot is not None:
                raise ValueError(
                    f"reference block {k0} asked for out of order: the next is {self._knot[0]}"
                )
            self._knot = (k0, *gen(k0 * h))
        if m == 1:
            _, y0, d0, a0 = self._knot
            self._knot = (k0 + 1, *gen((k0 + 1) * h))
            return y0[None, :], d0[None, :], a0[None, :]
        _, y0, d0, a0 = self._knot
        y1, d1, a1 = gen((k0 + m) * h)
        T = self.T
        coef = np.stack([y0, T * d0, (T * T) * a0, y1, T * d1, (T * T) * a1])
        out = np.empty((3 * m, coef.shape[1]))
        kn.combine(self._basis, coef, out)  # basis @ coef in a fixed order (linalg.combine)
        Y, D, A = out[:m], out[m:2 * m], out[2 * m:]
        Y[0], D[0], A[0] = y0, d0, a0  # the knot itself, exactly
        mid = m // 2
        F = gen.position_residual(Y[mid], gen.task_values((k0 + mid) * h))
        if not max(map(abs, F.tolist())) < self.check_tol:
            self.exact_intervals += 1
            for j in range(1, m):
                Y[j], D[j], A[j] = gen((k0 + j) * h)
            y1, d1, a1 = gen((k0 + m) * h)  # the next knot again, warm-started from k0+m-1
        self._knot = (k0 + m, y1, d1, a1)
        return Y, D, A
