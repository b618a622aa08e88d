"""
The plant: coupled dynamics of the constrained arm with harmonic-drive joints (the truth).

State ``x = (q_pin, v_pin)`` of the Pinocchio model of :mod:`reconfig_insmc.core.arm` (link
angles q and motor angles theta_m interleaved). Generalized forces (docs/model.md):

* link joint i:   ``tau_fc,i`` -- the true harmonic-drive torque, eq. (2) with the true
  wave-generator torque, at the effective torsion ``theta_m/gamma - q - e_k(theta_m)``, where
  ``e_k`` is the kinematic error (torque ripple tau_u of eq. 5);
* rotor joint i:  ``tau_i - f_i(theta, dtheta) - tau_fc,i (1/gamma - e_k'(theta_m))`` with f the
  friction of eq. (3) and tau_i the motor torque, held over each control period;
* the holonomic constraint ``phi(p, t) = n . p_ee - d(t) = 0`` through its multiplier lambda (N),
  with Baumgarte stabilisation ``phi'' + 2 alpha phi' + beta^2 phi = 0``.

The rotor coupling of eq. (1) comes out of the mass matrix, since rotors are bodies on the
previous link. A control period is one call of the compiled kernel
(:mod:`reconfig_insmc.core.plant_kernel`), the plant's one implementation of its dynamics: at
every evaluation the generalized forces of eqs. (2), (3) and the ripple, the rigid-body terms
of the Pinocchio model's bodies (M by the CRBA, the nonlinear effects by the RNEA, the
Jacobians, the end effector's velocity-product acceleration) and the constrained forward
dynamics (a Cholesky factorization of M and the 1 x 1 Schur complement of the constraint).
Pinocchio builds the model; its ``computeAllTerms``, ``forwardDynamics`` and RNEA are the
tests' independent oracles. Integration: classical RK4 at ``plant_step`` (finer than the
control period).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import itemgetter

import numpy as np
import pinocchio as pin

from reconfig_insmc.core import linalg, plant_kernel as kn
from reconfig_insmc.core.arm import ArmModel, build_arm_model
from reconfig_insmc.core.config import ArmConfig
from reconfig_insmc.core.harmonic_drive import (
    HarmonicDriveOverload,
    kinematic_error,
    kinematic_error_derivative,
    torque_true_energy,
    torsion_true,
)

WORLD = pin.LOCAL_WORLD_ALIGNED


@dataclass
class PlantEvent:
    """A named event of the simulation (JSON-friendly)."""

    t: float
    kind: str
    module: str
    detail: str
    count: int = 1
    t_end: float | None = None

    def as_dict(self) -> dict:
        return {
            "t": self.t,
            "t_end": self.t_end,
            "kind": self.kind,
            "module": self.module,
            "detail": self.detail,
            "count": self.count,
        }


class SimulationAborted(RuntimeError):
    """The plant cannot go on: a harmonic-drive overload or a non-finite state."""

    def __init__(self, event: PlantEvent):
        self.event = event
        super().__init__(f"t = {event.t:.4f} s: {event.kind} ({event.module}): {event.detail}")


@dataclass
class PlantSample:
    """What the plant reports at a control instant, for the torque held over the next period."""

    constraint_force: float  # lambda (N), along the constraint normal
    tau_fc: list  # true harmonic-drive torques (N m), a float a module
    ee: list  # end-effector position (m), three floats
    phi: float  # constraint value (m)
    dphi: float  # constraint rate (m/s)
    tau_applied: list  # motor torques applied, after the limits (N m)


class Plant:
    """Integrates the arm of ``cfg``. ``constrained=False`` drops the end-effector constraint."""

    def __init__(self, cfg: ArmConfig, constrained: bool = True, arm: ArmModel | None = None):
        self.cfg = cfg
        self.arm = arm or build_arm_model(cfg)
        self.model = self.arm.model
        self.data = self.model.createData()
        self.n = cfg.n
        self.nq = self.model.nq
        self.constrained = constrained
        self.li = [int(i) for i in self.arm.link_q]
        self.ri = [int(i) for i in self.arm.rotor_q]
        #: module i's (q, dq, theta_m, dtheta_m) out of the state as a list, in one call
        self._module_getters = [
            itemgetter(li, self.nq + li, ri, self.nq + ri) for li, ri in zip(self.li, self.ri)
        ]
        self.hd = [m.harmonic_drive for m in cfg.modules]
        self.fr = [m.friction for m in cfg.modules]
        self.gamma = [m.gear_ratio for m in cfg.modules]
        self.limit = [m.torque_limit for m in cfg.modules]
        self.names = [m.name for m in cfg.modules]
        self.normal = np.asarray(cfg.constraint.normal, dtype=float)
        self._n3 = [float(c) for c in self.normal]
        self.alpha = cfg.constraint.baumgarte_alpha
        self.beta = cfg.constraint.baumgarte_beta
        self.dt = cfg.simulation.plant_step
        self.substeps = cfg.simulation.substeps
        self.x = np.zeros(2 * self.nq)
        self.t = 0.0
        self.events: list[PlantEvent] = []
        self._open_sat: dict[int, PlantEvent] = {}
        self._zeros = np.zeros(self.nq)
        self.plant_steps = 0
        # the kernel's arrays: per-module constants and drive states, the RK4 work array, the
        # factor and report array, the geometry, the bodies, the rigid-body terms (and their
        # addresses), their scratch and the first stage's report
        self._idx, self._par, self._drv = kn.pack(self.li, self.ri, self.hd, self.fr)
        self._w = kn.work_array(self.nq)
        self._xs = self._w[kn.XS]  # views of the work array: the stage state and the
        self._gen = self._w[kn.GEN, :self.nq]  # generalized forces there
        self._lf = kn.factor_array(self.nq)
        self._geo = self._geometry()
        self._body = self._bodies()
        self._terms, self._ptr = kn.terms_arrays(self.nq)  # M, nle, J, ... (the kernel's)
        self._rb, self._rep = kn.scratch_arrays(self.nq, self.n)
        self._period, self._terms_at = kn.warm_up(self._idx, self._par, self._drv, self._geo,
                                                  self._body)
        # the addresses of the arrays above, for the kernel's one argument: they are the
        # plant's for its whole life and never replaced (only written in place)
        self._ctx = kn.context(self._w, self._idx, self._par, self._drv, self._geo, self._lf,
                               self._ptr, self._body, self._rb, self._rep)

    # ------------------------------------------------------------------ state
    def set_state(self, q_link, dq_link, theta_m, dtheta_m) -> None:
        x = np.zeros(2 * self.nq)
        x[self.li] = q_link
        x[self.ri] = theta_m
        x[self.nq + np.asarray(self.li)] = dq_link
        x[self.nq + np.asarray(self.ri)] = dtheta_m
        self.x = x

    def consistent_initial_state(self, q_link, dq_link) -> None:
        """
        Start at link angles/rates q, dq (meeting the constraint), the drives holding gravity.

        The motor angles are such that the drives hold the static gravity load, with torsion
        rate zero, so the run starts without a transient.
        """
        q_link = np.asarray(q_link, dtype=float)
        dq_link = np.asarray(dq_link, dtype=float)
        qfull = np.zeros(self.nq)
        qfull[self.li] = q_link
        g = self._rigid_body_terms(qfull, np.zeros(self.nq))[1]  # nle at rest: gravity
        theta_m, dtheta_m = np.zeros(self.n), np.zeros(self.n)
        for i in range(self.n):
            p, gam = self.hd[i], self.gamma[i]
            torsion = torsion_true(float(g[self.li[i]]), p)
            th = gam * (q_link[i] + torsion)
            for _ in range(50):  # theta_m = gamma (q + torsion + e_k(theta_m)), a contraction
                th_new = gam * (q_link[i] + torsion + kinematic_error(th, p))
                if abs(th_new - th) < 1e-14 * max(1.0, abs(th)):
                    th = th_new
                    break
                th = th_new
            theta_m[i] = th
            dtheta_m[i] = gam * dq_link[i] / (1.0 - gam * kinematic_error_derivative(th, p))
        self.set_state(q_link, dq_link, theta_m, dtheta_m)

    def link_state(self) -> tuple[np.ndarray, np.ndarray]:
        x = self.x
        return x[self.li].copy(), x[self.nq + np.asarray(self.li)].copy()

    def motor_state(self) -> tuple[np.ndarray, np.ndarray]:
        x = self.x
        return x[self.ri].copy(), x[self.nq + np.asarray(self.ri)].copy()

    def module_states(self) -> list[tuple[float, float, float, float]]:
        """Each module's (q, dq, theta_m, dtheta_m) at the current state, as plain floats."""
        x = self.x.tolist()
        return [get(x) for get in self._module_getters]

    # ------------------------------------------------------------------ the kernel's data
    def _geometry(self) -> np.ndarray:
        """Return the constants of plant_kernel.acceleration (the end effector's offset, ...)."""
        if self.model.nq != self.model.nv:  # every joint revolute: q and v index alike
            raise RuntimeError("the compiled plant needs nq == nv (revolute joints only)")
        frame = self.model.frames[self.arm.ee_frame]
        geo = np.zeros(kn.SUPPORT + self.nq)
        geo[kn.TF:kn.TF + 3] = frame.placement.translation
        geo[kn.NRM:kn.NRM + 3] = self.normal
        geo[kn.ALPHA], geo[kn.BB] = self.alpha, self.beta * self.beta
        geo[kn.CONSTRAINED] = 1.0 if self.constrained else 0.0
        c = self.cfg.constraint
        geo[kn.WALL:kn.WALL + 5] = c.offset, c.amplitude, c.omega, c.phase, c.ramp
        for j in self.model.supports[frame.parentJoint]:
            if j > 0:
                geo[kn.SUPPORT + self.model.joints[j].idx_v] = 1.0
        return geo

    def _bodies(self) -> np.ndarray:
        """
        Return the model's bodies as plant_kernel.rigid_body_terms reads them (kn.NBODY columns).

        Row 0: gravity and the end effector's parent joint; row j: joint j's parent, placement,
        motion subspace (its velocity at a unit rate, read off Pinocchio's forward kinematics),
        mass, centre of mass and inertia. Refused unless every joint is a revolute joint of
        one coordinate, numbered parents first.
        """
        model, nq = self.model, self.nq
        if model.njoints != nq + 1:
            raise RuntimeError("the compiled plant needs one coordinate a joint")
        body = np.zeros((nq + 1, kn.NBODY))
        body[0, kn.G0:kn.G0 + 3] = model.gravity.linear
        body[0, kn.EEJ] = model.frames[self.arm.ee_frame].parentJoint
        data = model.createData()
        for j in range(1, nq + 1):
            parent = model.parents[j]
            if model.joints[j].idx_q != j - 1 or parent >= j:
                raise RuntimeError("the compiled plant needs the joints numbered parents first")
            v = np.zeros(nq)
            v[j - 1] = 1.0
            pin.forwardKinematics(model, data, np.zeros(nq), v)
            sub = data.v[j].vector
            if np.abs(sub[:3]).max() > 1e-14 or abs(np.linalg.norm(sub[3:]) - 1.0) > 1e-12:
                raise RuntimeError("the compiled plant needs revolute joints")
            place, inertia = model.jointPlacements[j], model.inertias[j]
            body[j, kn.BP] = parent
            body[j, kn.BR:kn.BR + 9] = place.rotation.ravel()
            body[j, kn.BT:kn.BT + 3] = place.translation
            body[j, kn.BS:kn.BS + 6] = (0.0, 0.0, 0.0, *sub[3:])
            body[j, kn.BM] = inertia.mass
            body[j, kn.BC:kn.BC + 3] = inertia.lever
            body[j, kn.BI:kn.BI + 9] = inertia.inertia.ravel()
        return body

    def _rigid_body_terms(self, q: np.ndarray, v: np.ndarray) -> tuple:
        """M, nle, the world Jacobian (6 x nq) at (q, v) by the kernel (copies; tests, set-up)."""
        nq = self.nq
        self._xs[:nq], self._xs[nq:] = q, v
        self._terms_at(self._ctx)
        m, nle, jt = self._terms[:3]
        return m.T.copy(), nle.copy(), jt.T.copy()

    def __reduce__(self):
        """Refuse to be pickled or copied: the kernel holds addresses of its data."""
        raise TypeError("a Plant cannot be copied or pickled; build a new one from its config")

    # ------------------------------------------------------------------ dynamics
    def _forces(self, q: np.ndarray, v: np.ndarray, tau_motor) -> tuple[np.ndarray, list]:
        """Generalized forces (N m) from drives, friction and motors, and the drive torques."""
        self._load(np.concatenate((q, v)), tau_motor)
        code, dtheta = kn.stage(self._w, 0, 0.0, self._zeros, self.nq, self._idx, self._par,
                                self._drv)
        if code:
            self._overload(code, dtheta)
        return self._gen.copy(), self._taus()

    def _load(self, x: np.ndarray, tau_motor) -> None:
        """Put the state x and the motor torques into the kernel's work array."""
        w = self._w
        w[kn.X] = x
        w[kn.TAU, :self.n] = tau_motor

    def _overload(self, code: int, dtheta: float) -> None:
        """Raise the named hd_overload of module code - 1 at torsion dtheta (rad)."""
        i = code - 1
        exc = HarmonicDriveOverload(dtheta, float(self._par[i, kn.LIM]), "true drive")
        raise SimulationAborted(PlantEvent(self.t, "hd_overload", self.names[i], str(exc)))

    def _evaluate(self, t: float, q: np.ndarray, v: np.ndarray, tau_motor) -> tuple:
        """
        Accelerations at time t (s), state (q, v) and motor torques; the constraint's quantities.

        Returns (a (rad/s^2), lambda (N), tau_fc list (N m), p_ee (m), phi (m), phi' (m/s));
        without the constraint lambda = 0 and the last three are None.
        :func:`plant_kernel.rigid_body_terms` gives M, the nonlinear effects, the frame Jacobian
        and the velocity-product acceleration n . (Jdot v) of the end effector;
        :func:`plant_kernel.acceleration` then solves, with one Cholesky factorization of M,

            [M  -Jn^T] [a     ]   [Q - nle                                   ]
            [Jn   0  ] [lambda] = [d'' - 2 alpha phi' - beta^2 phi - n . Jdot v]

        (Baumgarte stabilisation of the constraint phi = n . p_ee - d(t) = 0).
        """
        nq = self.nq
        self._forces(q, v, tau_motor)
        self._terms_at(self._ctx)
        kn.acceleration(self._w, self._geo, self._ptr, t, self._lf)
        return (self._w[kn.ACC, :nq].copy(), *self._report(self._taus()))

    def _report(self, taus: list, rep: list | None = None) -> tuple:
        """
        (lambda, taus, p_ee, phi, phi') of a report row: plant_kernel.acceleration's last solve.

        ``rep``: the row as floats (the first stage's, from period_at); default the last solve's.
        """
        if not self.constrained:
            return 0.0, taus, None, None, None
        if rep is None:
            rep = self._lf[self.nq].tolist()  # the report row as floats, in one conversion
        return rep[kn.LAM], taus, rep[kn.PEE:kn.PEE + 3], rep[kn.PHI], rep[kn.DPHI]

    def _taus(self) -> list:
        """Return the drive torques tau_fc (N m) of the last evaluation."""
        return self._drv[:, 0].tolist()

    def accelerations(self, t: float, x: np.ndarray, tau_motor) -> tuple[np.ndarray, float, list]:
        """
        State derivative pieces: (a (rad/s^2), lambda (N), tau_fc list) at time t (s).

        The constrained forward dynamics of :meth:`_evaluate`; lambda is the multiplier that
        makes ``phi'' = -2 alpha phi' - beta^2 phi``.
        """
        nq = self.nq
        return self._evaluate(t, x[:nq], x[nq:], tau_motor)[:3]

    # ------------------------------------------------------------------ stepping
    def saturate(self, tau_cmd, t: float) -> list[float]:
        """Clip commands to the true motor torque limits and record named events."""
        out = []
        for i, u in enumerate(tau_cmd):
            u = float(u)
            if not math.isfinite(u):
                ev = PlantEvent(
                    t, "non_finite_command", self.names[i], f"motor torque command {u!r}"
                )
                self.events.append(ev)
                raise SimulationAborted(ev)
            lim = self.limit[i]
            if abs(u) > lim:
                ev = self._open_sat.get(i)
                if ev is None:
                    ev = PlantEvent(
                        t,
                        "torque_limit",
                        self.names[i],
                        f"command {u:.4g} N m beyond the motor limit {lim:g} N m; clipped",
                        0,
                        t,
                    )
                    self.events.append(ev)
                    self._open_sat[i] = ev
                ev.count += 1
                ev.t_end = t
                u = lim if u > 0 else -lim
            else:
                self._open_sat.pop(i, None)
            out.append(u)
        return out

    def kinematics(self) -> tuple[np.ndarray, float, float]:
        """End-effector position (m), constraint value phi (m) and rate (m/s) at the state."""
        q = self.x[:self.nq]
        v = self.x[self.nq:]
        J = pin.computeFrameJacobian(self.model, self.data, q, self.arm.ee_frame, WORLD)
        ee = self.data.oMf[self.arm.ee_frame].translation.copy()
        d, dd, _ = self.cfg.constraint.wall(self.t)
        n = self._n3
        phi = linalg.dot(n, ee.tolist()) - d
        dphi = linalg.dot(n, linalg.matvec(J[:3].tolist(), v.tolist())) - dd
        return ee, phi, dphi

    def step(self, tau_cmd, t0: float, t1: float) -> PlantSample:
        """
        One control period: clip the commands, integrate from t0 to t1 (s) with them held.

        Returns what the plant reports at t0 for those commands: the constraint force, drive
        torques and end-effector kinematics of the first RK4 stage (state and command of t0).
        """
        self.t = t0
        tau = self.saturate(tau_cmd, t0)
        if not self.constrained:  # the kinematics are not part of the unconstrained dynamics
            ee, phi, dphi = self.kinematics()
            lam, taus = self._integrate(tau, t0, t1)[:2]
            return PlantSample(lam, taus, ee.tolist(), phi, dphi, tau)
        return PlantSample(*self._integrate(tau, t0, t1), tau)

    def advance(self, tau_cmd, t0: float, t1: float) -> None:
        """Integrate from t0 to t1 (s) with the motor torques held (zero-order hold)."""
        self._integrate(self.saturate(tau_cmd, t0), t0, t1)

    def _integrate(self, tau, t0: float, t1: float) -> tuple:
        """
        Classical RK4 at the plant step from t0 to t1 (s) with the motor torques ``tau`` held.

        One kernel call (plant_kernel.period_at): every evaluation of the period is the
        rigid-body terms, the constrained solve and the next stage's forces. Returns the first
        stage's (lambda, tau_fc, p_ee, phi, phi') (state and command of t0).
        """
        n = self.substeps
        h = (t1 - t0) / n
        self._load(self.x, tau)
        code, dth, done = self._period(self._ctx, t0, h, n)
        self.plant_steps += done
        if code:
            self._overload_in_period(code, dth, t0, t1, done)
        rep = self._rep.tolist()
        first = self._report(rep[kn.PEE + 3:], rep)
        self._accept(self._w[kn.X].copy(), t1)
        return first

    def _overload_in_period(self, code: int, dth: float, t0: float, t1: float, done: int):
        """Raise period_at's overload: at the start of RK4 step ``done`` of the period t0..t1."""
        self.t = t0 + done * ((t1 - t0) / self.substeps)
        self._overload(code, dth)

    def _accept(self, x: np.ndarray, t1: float) -> None:
        """Take the integrated state x at t1 (s); raise SimulationAborted if it is not finite."""
        if not math.isfinite(sum(x.tolist())):  # a NaN or an infinity anywhere in x
            ev = PlantEvent(t1, "non_finite_state", "arm", "the integrated state is not finite")
            self.events.append(ev)
            raise SimulationAborted(ev)
        self.x = x
        self.t = t1

    # ------------------------------------------------------------------ energy (tests, checks)
    def energy(self) -> float:
        """Return the total mechanical energy in J: kinetic, gravity, the drives' elastic one."""
        q = self.x[:self.nq]
        v = self.x[self.nq:]
        ke = pin.computeKineticEnergy(self.model, self.data, q, v)
        pe = pin.computePotentialEnergy(self.model, self.data, q)
        el = 0.0
        for i in range(self.n):
            p = self.hd[i]
            th_m = q[self.ri[i]]
            dth = th_m / self.gamma[i] - q[self.li[i]] - kinematic_error(th_m, p)
            el += torque_true_energy(dth, p)
        return float(ke + pe + el)
