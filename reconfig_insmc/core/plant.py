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

The rotor coupling of eq. (1) comes out of Pinocchio's mass matrix, since rotors are bodies on
the previous link. Each evaluation of the dynamics is one pass of Pinocchio's ``computeAllTerms``
(mass matrix, nonlinear effects, Jacobians, the end effector's velocity-product acceleration)
and one call of the compiled kernel (:mod:`reconfig_insmc.core.plant_kernel`): the generalized
forces of eqs. (2), (3) and the ripple, and the constrained forward dynamics (a Cholesky
factorization of M and the 1 x 1 Schur complement of the constraint) on Pinocchio's data. The
kernel is the plant's one implementation of these; Pinocchio's ``forwardDynamics`` and RNEA
are the tests' independent oracles. Integration: classical RK4 at ``plant_step`` (finer than
the control period).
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
TERMS = pin.computeAllTerms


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
        # factor and report array, the geometry and the addresses of Pinocchio's data
        self._idx, self._par, self._drv = kn.pack(self.li, self.ri, self.hd, self.fr)
        self._w = kn.work_array(self.nq)
        self._xs = self._w[kn.XS]  # views of the work array: the stage state and the
        self._gen = self._w[kn.GEN, :self.nq]  # generalized forces there
        self._lf = kn.factor_array(self.nq)
        self._geo = self._geometry()
        self._ptr, self._views = self._data_addresses()
        self._stages = kn.warm_up(self._idx, self._par, self._drv, self._geo, self._ptr)
        # the addresses of the arrays above, for the stages' one argument: they are the
        # plant's for its whole life and never replaced (only written in place)
        self._ctx = kn.context(self._w, self._idx, self._par, self._drv, self._geo, self._lf,
                               self._ptr)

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
        g = pin.computeGeneralizedGravity(self.model, self.data, qfull)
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

    def _data_addresses(self) -> tuple[np.ndarray, tuple]:
        """
        Return the addresses of the Pinocchio data plant_kernel.acceleration reads, and views.

        eigenpy returns ``data.M`` and the others as views of the data's own memory, which
        does not move while the data lives (the plant keeps the views, and with them the
        data). Checked here: the layout (Eigen's, by column), and that each view follows the
        data through a ``computeAllTerms``, so a binding that returned copies fails loudly.
        """
        data, nq = self.data, self.nq
        par = self.model.frames[self.arm.ee_frame].parentJoint

        def views():
            return (
                data.M, data.nle, data.J, data.oMi[par].rotation, data.oMi[par].translation,
                data.v[par].vector, data.a[par].vector,
            )

        kept = views()
        shapes = ((nq, nq), (nq,), (6, nq), (3, 3), (3,), (6,), (6,))
        for view, shape in zip(kept, shapes):
            if (view.dtype != np.float64 or view.shape != shape or view.flags.owndata
                    or not view.flags.f_contiguous):
                raise RuntimeError(
                    "this Pinocchio does not expose its data as views by column "
                    f"({view.shape}, {view.dtype})"
                )
        rng = np.random.default_rng(0)
        pin.computeAllTerms(self.model, data, rng.uniform(-1, 1, nq), rng.uniform(-1, 1, nq))
        if not all(np.array_equal(a, b) for a, b in zip(kept, views())):
            raise RuntimeError(
                "this Pinocchio returns copies of its data, not views"
            )
        pin.computeAllTerms(self.model, data, np.zeros(nq), np.zeros(nq))
        return np.array([v.ctypes.data for v in kept], dtype=np.int64), kept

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
        without the constraint lambda = 0 and the last three are None. One
        ``computeAllTerms`` gives M, the nonlinear effects, the frame Jacobian and the
        velocity-product acceleration n . (Jdot v) of the end effector;
        :func:`plant_kernel.acceleration` then solves, with one Cholesky factorization of M,

            [M  -Jn^T] [a     ]   [Q - nle                                   ]
            [Jn   0  ] [lambda] = [d'' - 2 alpha phi' - beta^2 phi - n . Jdot v]

        (Baumgarte stabilisation of the constraint phi = n . p_ee - d(t) = 0).
        """
        nq = self.nq
        self._forces(q, v, tau_motor)
        TERMS(self.model, self.data, self._xs[:nq], self._xs[nq:])
        kn.acceleration(self._w, self._geo, self._ptr, t, self._lf)
        return (self._w[kn.ACC, :nq].copy(), *self._report(self._taus()))

    def _report(self, taus: list) -> tuple:
        """(lambda, taus, p_ee, phi, phi') of plant_kernel.acceleration's last solve."""
        if not self.constrained:
            return 0.0, taus, None, None, None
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

        Per evaluation one ``computeAllTerms`` and one kernel call: plant_kernel's
        :func:`next_stage` takes the accelerations of one stage from Pinocchio's data
        (:func:`acceleration`) and forms the next stage and its forces. Returns the first
        stage's (lambda, tau_fc, p_ee, phi, phi') (state and command of t0).
        """
        n = self.substeps
        h = (t1 - t0) / n
        hh = 0.5 * h
        h6 = h / 6.0
        w, nq, model, data = self._w, self.nq, self.model, self.data
        # plant_kernel.entry of first_stage_at, next_stage_at, last_stage_at: one argument,
        # the context of the plant's arrays, instead of seven arrays a call
        (stage, next_stage, last_stage), terms = self._stages, TERMS
        ctx, drv = self._ctx, self._drv
        q, v = self._xs[:nq], self._xs[nq:]  # views of the work array
        self._load(self.x, tau)
        first = None
        for j in range(n):
            t = t0 + j * h
            self.t = t
            code, dth = stage(ctx)
            if code:
                self._overload(code, dth)
            if first is None:
                taus = drv[:, 0].tolist()
            for s, c, ts in ((1, hh, t), (2, hh, t + hh), (3, h, t + hh)):  # solve s - 1 at ts
                terms(model, data, q, v)
                code, dth = next_stage(ctx, s, c, ts)
                if first is None:  # the first evaluation's report, solved in that call
                    first = self._report(taus)
                if code:
                    self._overload(code, dth)
            terms(model, data, q, v)
            last_stage(ctx, h6, t + h)
            self.plant_steps += 1
        self._accept(w[kn.X].copy(), t1)
        return first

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
