"""
An independent plant for the tests: the same model, integrated with Pinocchio's own solvers.

The package's plant computes its forces and constrained dynamics in one compiled kernel
(``core/plant_kernel.py``). This oracle computes them another way: the drives and friction by
the Python functions of eqs. (2) and (3) (``TrueDrive``, ``friction_torque``), the
accelerations by Pinocchio's frame functions and its constrained ``forwardDynamics`` (ABA
without the constraint), and RK4 on numpy vectors. It is a test fixture, not a second
implementation of the package: nothing in ``reconfig_insmc`` imports it.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from reconfig_insmc.core.friction import friction_torque
from reconfig_insmc.core.harmonic_drive import HarmonicDriveOverload, TrueDrive, ripple_law
from reconfig_insmc.core.plant import Plant, PlantEvent, SimulationAborted

WORLD = pin.LOCAL_WORLD_ALIGNED


class OraclePlant(Plant):
    """A :class:`Plant` whose forces and dynamics are Pinocchio's and the Python laws'."""

    def __init__(self, cfg, constrained: bool = True, arm=None):
        super().__init__(cfg, constrained, arm)
        self.drives = [TrueDrive(p) for p in self.hd]
        self.oracle_data = self.model.createData()

    def _forces(self, q, v, tau_motor):
        """Generalized forces (N m) and drive torques, by the Python functions of the laws."""
        ql, vl = q.tolist(), v.tolist()
        gen = [0.0] * self.nq
        for i, (li, ri, hd, fr, gam) in enumerate(zip(self.li, self.ri, self.hd, self.fr,
                                                      self.gamma)):
            th_m = ql[ri]
            theta = th_m / gam
            ek, dek = ripple_law(th_m, hd.kinematic_error, hd.kinematic_error_phase)
            try:
                tau = self.drives[i].torque(theta - ql[li] - ek)
            except HarmonicDriveOverload as exc:
                raise SimulationAborted(
                    PlantEvent(self.t, "hd_overload", self.names[i], str(exc))
                ) from None
            gen[li] = tau
            gen[ri] = tau_motor[i] - friction_torque(theta, vl[ri] / gam, fr) - tau * (
                1.0 / gam - dek)
        return np.array(gen), [d.tau for d in self.drives]

    def _evaluate(self, t, q, v, tau_motor):
        """Return (a, lambda, taus, p_ee, phi, phi') by Pinocchio's forwardDynamics (or ABA)."""
        gen, taus = self._forces(q, v, tau_motor)
        model, data, ee = self.model, self.oracle_data, self.arm.ee_frame
        if not self.constrained:
            return pin.aba(model, data, q, v, gen), 0.0, taus, None, None, None
        pin.computeAllTerms(model, data, q, v)
        J = pin.getFrameJacobian(model, data, ee, WORLD)
        p = pin.updateFramePlacement(model, data, ee).translation.copy()
        drift = pin.getFrameClassicalAcceleration(model, data, ee, WORLD).linear
        n = np.asarray(self.cfg.constraint.normal, dtype=float)
        d, dd, ddd = self.cfg.constraint.wall(t)
        Jn = (n @ J[:3])[None, :]
        phi = float(n @ p) - d
        dphi = float(Jn[0] @ v) - dd
        alpha, bb = self.alpha, self.beta * self.beta
        rhs = np.array([float(n @ drift) - (ddd - 2.0 * alpha * dphi - bb * phi)])
        a = pin.forwardDynamics(model, data, gen, Jn, rhs)
        return a.copy(), float(data.lambda_c[0]), taus, p.tolist(), phi, dphi

    def accelerations(self, t, x, tau_motor):
        nq = self.nq
        return self._evaluate(t, x[:nq], x[nq:], tau_motor)[:3]

    def _integrate(self, tau, t0, t1):
        """Classical RK4 on numpy vectors; the first stage's report."""
        n = self.substeps
        h = (t1 - t0) / n
        x, nq = self.x, self.nq
        first = None
        for j in range(n):
            t = t0 + j * h
            self.t = t
            a1, lam, taus, p, phi, dphi = self._evaluate(t, x[:nq], x[nq:], tau)
            if first is None:
                first = (lam, taus, p, phi, dphi)
            k1 = np.concatenate((x[nq:], a1))
            x2 = x + 0.5 * h * k1
            k2 = np.concatenate((x2[nq:], self._evaluate(t + 0.5 * h, x2[:nq], x2[nq:], tau)[0]))
            x3 = x + 0.5 * h * k2
            k3 = np.concatenate((x3[nq:], self._evaluate(t + 0.5 * h, x3[:nq], x3[nq:], tau)[0]))
            x4 = x + h * k3
            k4 = np.concatenate((x4[nq:], self._evaluate(t + h, x4[:nq], x4[nq:], tau)[0]))
            x = x + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
            self.plant_steps += 1
        self._accept(x, t1)
        return first


def finite(x) -> bool:
    """Return whether every entry of x is finite."""
    return all(math.isfinite(v) for v in np.asarray(x, dtype=float).ravel())
