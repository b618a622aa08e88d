"""
Test the joint references from the task.

They satisfy the constraint and the path, and their rates are the time derivatives of the
positions (central differences).
"""

import math

import numpy as np
import pytest

from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.trajectory import ReferenceGenerator


@pytest.mark.parametrize("name", ["a", "b", "c3"])
def test_references_meet_the_task_and_are_consistent(name):
    cfg = load_arm_config(name)
    gen = ReferenceGenerator(cfg)
    h = 1e-3
    ts = np.arange(0.0, 3.0, h)
    out = [gen(t) for t in ts]
    q = np.array([o[0] for o in out])
    dq = np.array([o[1] for o in out])
    ddq = np.array([o[2] for o in out])
    n = np.asarray(cfg.constraint.normal)
    u = np.asarray(cfg.task.direction)
    for k in range(0, len(ts), 250):
        p = gen.end_effector(q[k])
        assert n @ p == pytest.approx(cfg.constraint.wall(ts[k])[0], abs=1e-12)
        assert u @ p == pytest.approx(cfg.task.path(ts[k])[0], abs=1e-12)
        for w, r in cfg.task.redundancy:
            assert np.dot(w, q[k]) == pytest.approx(r, abs=1e-12)
    fd_v = (q[2:] - q[:-2]) / (2 * h)
    fd_a = (dq[2:] - dq[:-2]) / (2 * h)
    # central differences are O(h^2) except where the ramp-in ends (t = 1 s): there the jerk
    # of the quintic smoothstep jumps, so those few samples are left out
    keep = np.abs(ts[1:-1] - cfg.task.ramp) > 5 * h
    np.testing.assert_allclose(dq[1:-1][keep], fd_v[keep], rtol=0, atol=1e-5)
    np.testing.assert_allclose(ddq[1:-1][keep], fd_a[keep], rtol=0, atol=1e-4)
    # the motion starts from rest (smooth ramp-in)
    assert np.max(np.abs(dq[0])) < 1e-12 and np.max(np.abs(ddq[0])) < 1e-12
    assert np.max(np.abs(dq)) > 0.05


@pytest.mark.parametrize("name", ["a", "b", "c6"])
def test_the_end_effector_view_is_the_frame_placement_pinocchio_computes(name):
    """The generator's end effector (read by its view of the data): a fresh data's FK."""
    import pinocchio as pin

    gen = ReferenceGenerator(load_arm_config(name))
    assert gen._p is not None  # this Pinocchio exposes the placement as a view
    data = gen.model.createData()
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-1.5, 1.5, gen.model.nq)
        pin.framesForwardKinematics(gen.model, data, q)
        assert np.array_equal(gen.end_effector(q), data.oMf[gen.arm.ee_frame].translation)
        val = gen.targets(0.37)[0]
        F, A = gen._residual(q, val)
        J = pin.computeFrameJacobian(gen.model, data, q, gen.arm.ee_frame,
                                     pin.LOCAL_WORLD_ALIGNED)[:3]
        p = data.oMf[gen.arm.ee_frame].translation
        assert np.array_equal(F[:2], gen.rows @ p - val[:2])
        assert np.array_equal(A[:2], gen.rows @ J)


@pytest.mark.parametrize("name", ["a", "b", "c3", "c6"])
def test_the_interval_checks_residual_and_the_prediction_are_the_newton_ones(name):
    """
    position_residual (the interval check's) equals _residual's first, bit for bit.

    And task_values is targets' first, the Newton start the numpy expression of
    q0 + dt dq0 + dt^2/2 ddq0: written in floats, the same bits.
    """
    gen = ReferenceGenerator(load_arm_config(name))
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = rng.uniform(-2.0, 2.0, gen.model.nq)
        t = float(rng.uniform(0.0, 5.0))
        val = gen.task_values(t)
        assert np.array_equal(val, gen.targets(t)[0])
        assert np.array_equal(gen.position_residual(q, val), gen._residual(q, val)[0])
        q0, dq0, ddq0 = (rng.normal(size=gen.n) for _ in range(3))
        gen._last = (t, q0, dq0, ddq0)
        t1 = t + float(rng.uniform(0.0, 0.02))
        dt = t1 - t
        assert np.array_equal(gen._predict(t1), q0 + dt * dq0 + (0.5 * dt * dt) * ddq0)


def test_a_placement_that_is_a_copy_is_not_taken_for_a_view():
    """A binding that returned copies of oMf: the check says so, and the lookup is used."""
    import pinocchio as pin

    from reconfig_insmc.core.trajectory import frame_translation_view

    gen = ReferenceGenerator(load_arm_config("a"))

    class CopyData(pin.Data):
        @property
        def oMf(self):
            return [pin.SE3(x) for x in pin.Data.oMf.__get__(self)]

    frame = gen.arm.ee_frame
    assert frame_translation_view(gen.model, CopyData(gen.model), frame) is None
    view = frame_translation_view(gen.model, gen.model.createData(), frame)
    assert view is not None and not view.flags.owndata
    slow = ReferenceGenerator(load_arm_config("a"))
    slow._p = None  # the lookup each time: the same numbers
    for t in (0.0, 0.5, 1.3, 2.0):
        assert all(np.array_equal(x, y) for x, y in zip(gen(t), slow(t)))
        assert np.array_equal(gen.end_effector(gen.q), slow.end_effector(slow.q))


def test_the_fixed_order_linear_algebra_solves_and_factors():
    """
    Check linalg's LU solve and determinant: closed forms and their defining identities.

    A x = b to round-off, det of a product of a permutation, a unit lower and an upper
    triangular factor (their known determinants), Cramer's rule for 2 x 2; the compiled
    functions (the IK's) give the very numbers of the Python source they are compiled from.
    """
    from reconfig_insmc.core import linalg, plant_kernel as kn

    def solve(a, b, lib):
        lu, perm, sign = lib.lu_factor(np.asarray(a, dtype=float))
        assert sign != 0.0
        return lib.lu_solve(lu, perm, np.asarray(b, dtype=float))

    def det(m, lib):
        lu, _, sign = lib.lu_factor(np.asarray(m, dtype=float))
        return lib.lu_det(lu, sign)

    rng = np.random.default_rng(7)
    for n in (2, 3, 6):
        for _ in range(20):
            a = rng.normal(size=(n, n))
            b = rng.normal(size=n)
            x = solve(a, b, kn)
            assert np.array_equal(x, solve(a, b, linalg))
            np.testing.assert_allclose(a @ x, b, rtol=0, atol=1e-11 * np.abs(a).sum())
            lower = np.tril(rng.normal(size=(n, n)), -1) + np.eye(n)
            upper = np.triu(rng.normal(size=(n, n)))
            perm = np.eye(n)[rng.permutation(n)]
            sign = round(float(np.linalg.det(perm)))  # +-1 exactly
            m = perm @ lower @ upper
            want = sign * float(np.prod(np.diag(upper)))
            assert det(m, kn) == pytest.approx(want, rel=1e-9) and det(m, kn) == det(m, linalg)
    a, b, c, d = 3.0, -2.0, 5.0, 7.0
    assert det([[a, b], [c, d]], kn) == pytest.approx(a * d - b * c, rel=1e-15)
    assert solve([[a, b], [c, d]], [1.0, 2.0], kn) == pytest.approx(
        [(d - 2.0 * b) / (a * d - b * c), (2.0 * a - c) / (a * d - b * c)], rel=1e-14)
    for bad in ([[1.0, 1.0], [1.0, 1.0]], [[math.nan, 0.0], [0.0, 1.0]]):  # singular, not finite
        assert kn.lu_factor(np.array(bad))[2] == 0.0 == linalg.lu_factor(np.array(bad))[2]


def test_the_fixed_order_products_are_the_matrix_products():
    """rows_dot, combine and vecmat equal numpy's products to round-off, in every shape."""
    from reconfig_insmc.core import linalg

    rng = np.random.default_rng(3)
    x, v = rng.normal(size=(40, 3)), rng.normal(size=3)
    np.testing.assert_allclose(linalg.rows_dot(x, v), x @ v, rtol=1e-14, atol=1e-15)
    basis, coef = rng.normal(size=(60, 6)), rng.normal(size=(6, 4))
    out = np.empty((60, 4))
    linalg.combine(basis, coef, out)
    np.testing.assert_allclose(out, basis @ coef, rtol=1e-13, atol=1e-14)
    from reconfig_insmc.core import plant_kernel

    compiled = np.empty((60, 4))
    plant_kernel.combine(basis, coef, compiled)
    assert np.array_equal(compiled, out)  # the kernel's compiled combine: the same bits
    assert linalg.vecmat([1.0, 2.0], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]) == [9.0, 12.0, 15.0]
    assert linalg.matvec([[1.0, 2.0], [3.0, 4.0]], [5.0, 6.0]) == [17.0, 39.0]
    assert linalg.norm([3.0, 4.0]) == 5.0
    with pytest.raises(ValueError, match="rows of 3 entries against a vector of 2"):
        linalg.rows_dot(x, [1.0, 2.0])


def test_a_singular_newton_step_is_an_ik_error(monkeypatch):
    """A singular task Jacobian in the Newton iteration raises IKError, as before."""
    from reconfig_insmc.core.trajectory import IKError

    gen = ReferenceGenerator(load_arm_config("a"))
    residual = gen._residual

    def singular(q, val):
        F, A = residual(q, val)
        return F + 1.0, np.zeros_like(A)

    monkeypatch.setattr(gen, "_residual", singular)
    with pytest.raises(IKError, match="singular task Jacobian"):
        gen(0.0)
    with pytest.raises(IKError, match="singular task Jacobian"):
        gen.solve_position(0.0)


def test_non_finite_numbers_in_the_ik_are_ik_errors(monkeypatch):
    """
    Check that non-finite numbers in the IK are IKErrors, named.

    A non-finite residual (an invalid operation inside it, a Newton step that overflowed) and a
    non-finite task Jacobian at the end of a solve: IKError each time.
    """
    from reconfig_insmc.core.trajectory import IKError

    gen = ReferenceGenerator(load_arm_config("a"))
    residual = gen._residual

    def overflowed(q, val):
        F, A = residual(q, val)
        inf = np.full_like(F, np.inf)
        with np.errstate(invalid="ignore"):
            return F + (inf - inf), A  # an invalid operation inside the residual

    monkeypatch.setattr(gen, "_residual", overflowed)
    with pytest.raises(IKError, match="non-finite task residual"):
        gen(0.0)
    monkeypatch.undo()
    gen = ReferenceGenerator(load_arm_config("a"))
    solve = gen._solve

    def nan_jacobian(t, val):
        q, A = solve(t, val)
        return q, np.full_like(A, np.nan)

    monkeypatch.setattr(gen, "_solve", nan_jacobian)
    with pytest.raises(IKError, match="near-singular"):
        gen(0.0)


def test_the_quintic_hermite_basis_reproduces_every_quintic():
    """
    Any polynomial of degree <= 5 is its own quintic Hermite interpolant (closed form).

    The basis is checked on a random quintic against its values, rates and accelerations at
    the samples of one interval, so a wrong coefficient in any of the 18 basis polynomials fails.
    """
    from reconfig_insmc.core.trajectory import quintic_hermite_basis

    rng = np.random.default_rng(3)
    c = rng.normal(size=6)
    p = np.polynomial.Polynomial(c)
    dp, ddp = p.deriv(), p.deriv(2)
    t0, T, m = 0.37, 0.01, 10
    b0, b1, b2 = quintic_hermite_basis(m)
    knots = np.array([p(t0), T * dp(t0), T * T * ddp(t0),
                      p(t0 + T), T * dp(t0 + T), T * T * ddp(t0 + T)])
    ts = t0 + T * np.arange(m) / m
    np.testing.assert_allclose(b0 @ knots, p(ts), rtol=0, atol=1e-13)
    np.testing.assert_allclose(b1 @ knots / T, dp(ts), rtol=0, atol=1e-11)
    np.testing.assert_allclose(b2 @ knots / T ** 2, ddp(ts), rtol=0, atol=1e-8)
    # the rows at s = 0 pick the first knot alone
    np.testing.assert_array_equal(b0[0], [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(b1[0], [0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(b2[0], [0, 0, 1, 0, 0, 0])


def _exact_and_knots(cfg, seconds, knot_steps):
    from reconfig_insmc.core.trajectory import KnotReference

    h = cfg.simulation.control_period
    steps = int(round(seconds / h))
    exact = ReferenceGenerator(cfg)
    ex = [exact(k * h) for k in range(steps)]
    knots = KnotReference(ReferenceGenerator(cfg), h, knot_steps)
    blocks = [knots.block(k0) for k0 in range(0, steps, knot_steps)]
    got = [np.vstack([b[i] for b in blocks])[:steps] for i in range(3)]
    want = [np.array([e[i] for e in ex]) for i in range(3)]
    return got, want, knots


@pytest.mark.parametrize("name", ["a", "b", "c3", "c6"])
def test_interpolated_references_equal_the_exact_ik_to_its_tolerance(name):
    """
    The references solved every 10 steps and interpolated between equal a solve at every step.

    Against a generator that solves every sample (3 s: the ramp-in, its end at 1 s and the
    steady motion): positions to 1e-12 rad (the Newton tolerance is 1e-13), rates to 1e-9
    rad/s, accelerations to 1e-6 rad/s^2 (the largest is about 1.5 rad/s^2); no interval
    needed the exact fallback. docs/model.md ("Task") gives the measured errors.
    """
    cfg = load_arm_config(name)
    (q, dq, ddq), (q0, dq0, ddq0), knots = _exact_and_knots(cfg, 3.0, 10)
    np.testing.assert_allclose(q, q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dq, dq0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ddq, ddq0, rtol=0, atol=1e-6)
    assert knots.exact_intervals == 0
    assert np.abs(ddq0).max() > 0.5  # the comparison is of a real motion


def test_an_interval_the_interpolation_cannot_meet_is_solved_at_every_step():
    """
    Intervals that a fast task's interpolation cannot meet are solved at every step.

    A task 20 times faster than A's fails the mid-interval residual check: those intervals are
    solved exactly, so the references still equal the exact IK's; with the check switched off
    they would not (the check is what keeps them).
    """
    from dataclasses import replace

    cfg = load_arm_config("a")
    fast = replace(cfg, task=replace(cfg.task, omega=20 * cfg.task.omega))
    (q, dq, ddq), (q0, dq0, ddq0), knots = _exact_and_knots(fast, 1.5, 10)
    assert knots.exact_intervals > 10
    np.testing.assert_allclose(q, q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ddq, ddq0, rtol=0, atol=1e-6)
    from reconfig_insmc.core.trajectory import KnotReference

    loose = KnotReference(ReferenceGenerator(fast), fast.simulation.control_period, 10,
                          check_tol=np.inf)
    Y = np.vstack([loose.block(k0)[0] for k0 in range(0, 1500, 10)])
    assert np.abs(Y - q0).max() > 1e-10 and loose.exact_intervals == 0


def test_the_knots_are_the_ik_solutions_to_the_bit():
    """
    Each block's first sample is its knot: the generator's own solution, not the interpolant.

    A fresh generator solving only the knot times, in order, gives the same numbers bit for bit
    (the interpolant at s = 0 would differ in the last bits of the rates and accelerations).
    """
    from reconfig_insmc.core.trajectory import KnotReference

    cfg = load_arm_config("a")
    h = cfg.simulation.control_period
    knots = KnotReference(ReferenceGenerator(cfg), h, 10)
    alone = ReferenceGenerator(cfg)
    for k0 in range(0, 600, 10):
        Y, D, A = knots.block(k0)
        y, d, a = alone(k0 * h)
        assert Y[0].tolist() == y.tolist() and D[0].tolist() == d.tolist()
        assert A[0].tolist() == a.tolist()


def test_knot_blocks_are_asked_for_in_order():
    from reconfig_insmc.core.trajectory import KnotReference

    cfg = load_arm_config("a")
    knots = KnotReference(ReferenceGenerator(cfg), cfg.simulation.control_period, 10)
    knots.block(0)
    with pytest.raises(ValueError, match="block 30 asked for out of order: the next is 10"):
        knots.block(30)
    with pytest.raises(ValueError, match="knot_steps must be >= 1"):
        KnotReference(ReferenceGenerator(cfg), cfg.simulation.control_period, 0)
