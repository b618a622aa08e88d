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
and one constrained forward dynamics (a Cholesky factorization of M and the 1 x 1 Schur
complement of the constraint): Pinocchio's frame functions and ``forwardDynamics`` on the plain
path, :func:`plant_kernel.acceleration` on Pinocchio's data on the compiled one. Integration:
classical RK4 at ``plant_step`` (finer than the control period), the state in one numpy vector,
the generalized forces in plain floats.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from operator import itemgetter

import numpy as np
import pinocchio as pin

from reconfig_insmc.core.arm import ArmModel, build_arm_model
from reconfig_insmc.core.config import ArmConfig
from reconfig_insmc.core.friction import friction_function
from reconfig_insmc.core.harmonic_drive import (
    HarmonicDriveOverload,
    kinematic_error,
    kinematic_error_derivative,
    torque_true_energy,
    torsion_true,
    TrueDrive,
)

WORLD = pin.LOCAL_WORLD_ALIGNED
TERMS = pin.computeAllTerms
_kernel = None  # reconfig_insmc.core.plant_kernel once imported (numba), False if it cannot be


def kernel():
    """Return the compiled scalar parts (module plant_kernel, numba), or None without numba."""
    global _kernel
    if _kernel is None:
        try:
            from reconfig_insmc.core import plant_kernel
        except ImportError:  # pragma: no cover - numba is in requirements.txt
            plant_kernel = False
        _kernel = plant_kernel
    return _kernel or None


def compiled_default() -> bool:
    """
    Return whether plants use the compiled scalar parts: numba present and not switched off.

    ``RECONFIG_INSMC_COMPILED=0`` in the environment selects the plain-Python path (and numba
    is then not even imported); both paths give the same numbers.
    """
    return os.environ.get("RECONFIG_INSMC_COMPILED", "1") != "0" and kernel() is not None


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


class WallCache:
    """``wall(t)`` = (d, d', d'') of the constraint (m, m/s, m/s^2), the last two times kept."""

    def __init__(self, wall):
        self.wall = wall
        self.t = [math.nan, math.nan]
        self.v = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]

    def __call__(self, t: float) -> tuple[float, float, float]:
        """Return d(t), d'(t), d''(t); RK4 asks for the same time twice in a row."""
        wt, wv = self.t, self.v
        if t == wt[0]:
            return wv[0]
        if t == wt[1]:
            return wv[1]
        w = self.wall(t)
        wt[1], wv[1] = wt[0], wv[0]
        wt[0], wv[0] = t, w
        return w


class Plant:
    """Integrates the arm of ``cfg``. ``constrained=False`` drops the end-effector constraint."""

    def __init__(
        self,
        cfg: ArmConfig,
        constrained: bool = True,
        arm: ArmModel | None = None,
        compiled: bool | None = None,
    ):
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
        # the inner loop's constants: per module (link index, rotor index, drive, gamma,
        # friction, kinematic-error amplitude and phase); eq. (2)'s root is warm-started per drive
        self.drives = [TrueDrive(p) for p in self.hd]
        self._mods = [
            (li, ri, dr, gam, 1.0 / gam, friction_function(fr), p.kinematic_error,
                p.kinematic_error_phase)
            for li, ri, dr, gam, fr, p in zip(
                self.li, self.ri, self.drives, self.gamma, self.fr, self.hd
            )
        ]
        # the constraint normal: a coordinate axis (the shipped arms) selects one row of the
        # frame Jacobian; any other direction is projected
        axes = [k for k in range(3) if self.normal[k] == 1.0 and np.sum(self.normal != 0.0) == 1]
        self._axis = axes[0] if axes else None
        self._nrow = self.normal.reshape(1, 3)
        self._n3 = [float(c) for c in self.normal]
        self._drift = np.zeros(1)
        self._bb = self.beta * self.beta
        self._wall_at = WallCache(cfg.constraint.wall)
        self._constrained_dynamics = self._constraint_dynamics() if constrained else None
        # the compiled path (plant_kernel): per-module constants and drive states in arrays,
        # the RK4 stage state and derivatives in buffers
        self.compiled = compiled_default() if compiled is None else bool(compiled)
        if self.compiled and kernel() is None:
            raise RuntimeError("compiled=True needs numba (requirements.txt)")
        if self.compiled:
            kn = self._kernel = kernel()
            self._idx, self._par, self._drv = kn.pack(self._mods, self.fr)
            self._w = kn.work_array(self.nq)
            self._xs = self._w[kn.XS]  # views of the work array: the stage state and the
            self._gen = self._w[kn.GEN, :self.nq]  # generalized forces there
            self._lf = kn.factor_array(self.nq)
            self._geo = self._geometry()
            self._ptr, self._views = self._data_addresses()
            self._stages = kn.warm_up(self._idx, self._par, self._drv, self._geo, self._ptr)
            # the addresses of the arrays above, for the stages' one argument: they are the
            # plant's for its whole life and never replaced (only written in place)
            self._ctx = kn.context(self._w, self._idx, self._par, self._drv, self._geo,
                                   self._lf, self._ptr)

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

    # ------------------------------------------------------------------ compiled dynamics
    def _geometry(self) -> np.ndarray:
        """Return the constants of plant_kernel.acceleration (the end effector's offset, ...)."""
        kn = self._kernel
        if self.model.nq != self.model.nv:  # every joint revolute: q and v index alike
            raise RuntimeError("the compiled plant needs nq == nv (revolute joints only)")
        frame = self.model.frames[self.arm.ee_frame]
        geo = np.zeros(kn.SUPPORT + self.nq)
        geo[kn.TF:kn.TF + 3] = frame.placement.translation
        geo[kn.NRM:kn.NRM + 3] = self.normal
        geo[kn.ALPHA], geo[kn.BB] = self.alpha, self._bb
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
                    f"({view.shape}, {view.dtype}); run with RECONFIG_INSMC_COMPILED=0"
                )
        rng = np.random.default_rng(0)
        pin.computeAllTerms(self.model, data, rng.uniform(-1, 1, nq), rng.uniform(-1, 1, nq))
        if not all(np.array_equal(a, b) for a, b in zip(kept, views())):
            raise RuntimeError(
                "this Pinocchio returns copies of its data, not views; "
                "run with RECONFIG_INSMC_COMPILED=0"
            )
        pin.computeAllTerms(self.model, data, np.zeros(nq), np.zeros(nq))
        return np.array([v.ctypes.data for v in kept], dtype=np.int64), kept

    def __reduce__(self):
        """Refuse to be pickled or copied: the compiled path holds addresses of its data."""
        raise TypeError("a Plant cannot be copied or pickled; build a new one from its config")

    # ------------------------------------------------------------------ dynamics
    def _forces(self, q: np.ndarray, v: np.ndarray, tau_motor) -> tuple[np.ndarray, list]:
        """Generalized forces (N m) from drives, friction and motors, and the drive torques."""
        if self.compiled:
            self._compiled_forces(np.concatenate((q, v)), tau_motor)
            return self._gen.copy(), self._drv[:, 0].tolist()
        gen = self._generalized_forces(q.tolist(), v.tolist(), tau_motor)
        return np.array(gen), [dr.tau for dr in self.drives]

    def _compiled_forces(self, x: np.ndarray, tau_motor) -> None:
        """:meth:`_generalized_forces` compiled: into ``self._gen``, the state x into _xs."""
        kn, w = self._kernel, self._w
        w[kn.X] = x
        w[kn.TAU, :self.n] = tau_motor
        code, dtheta = kn.stage(w, 0, 0.0, self._zeros, self.nq, self._idx, self._par, self._drv)
        if code:
            self._overload(code, dtheta)

    def _overload(self, code: int, dtheta: float) -> None:
        """Raise the named hd_overload of module code - 1 at torsion dtheta (rad)."""
        i = code - 1
        exc = HarmonicDriveOverload(dtheta, self.drives[i].limit, "true drive")
        raise SimulationAborted(PlantEvent(self.t, "hd_overload", self.names[i], str(exc)))

    def _generalized_forces(self, ql: list, vl: list, tau_motor) -> list:
        """
        Generalized forces (N m) at the state (ql, vl) (plain floats); raises SimulationAborted.

        Link joint i gets the true drive torque of eq. (2), rotor joint i the motor torque minus
        the friction of eq. (3) and the drive's reaction (docs/model.md).
        """
        gen = [0.0] * self.nq
        sin, cos = math.sin, math.cos
        i = 0
        for li, ri, drive, gam, inv_gam, fric, ka, kph in self._mods:
            th_m = ql[ri]
            theta = th_m / gam
            if ka != 0.0:  # kinematic_error and kinematic_error_derivative, inline
                arg = 2.0 * th_m + kph
                ek = ka * sin(arg)
                dek = 2.0 * ka * cos(arg)
            else:
                ek = dek = 0.0
            try:
                tau = drive.torque(theta - ql[li] - ek)
            except HarmonicDriveOverload as exc:
                raise SimulationAborted(
                    PlantEvent(self.t, "hd_overload", self.names[i], str(exc))
                ) from None
            gen[li] = tau
            gen[ri] = tau_motor[i] - fric(theta, vl[ri] / gam) - tau * (inv_gam - dek)
            i += 1
        return gen

    def _evaluate(self, t: float, q: np.ndarray, v: np.ndarray, tau_motor, report: bool) -> tuple:
        """
        Accelerations at time t (s), state (q, v) and motor torques; the constraint's quantities.

        Returns (a (rad/s^2), lambda (N), tau_fc list (N m), p_ee (m), phi (m), phi' (m/s)); the
        last five only if ``report`` (else 0.0 and None), and without the constraint lambda = 0
        and the last three are None. One ``computeAllTerms`` gives M, the nonlinear effects, the
        frame Jacobian and the velocity-product acceleration n . (Jdot v) of the end effector;
        ``forwardDynamics`` then solves, with one Cholesky factorization of M,

            [M  -Jn^T] [a     ]   [Q - nle                                   ]
            [Jn   0  ] [lambda] = [d'' - 2 alpha phi' - beta^2 phi - n . Jdot v]

        (Baumgarte stabilisation of the constraint phi = n . p_ee - d(t) = 0).
        """
        if self.compiled:
            return self._compiled_evaluate(t, q, v, tau_motor, report)
        gen = np.array(self._generalized_forces(q.tolist(), v.tolist(), tau_motor))
        return self._dynamics(t, q, v, gen, report)

    def _compiled_evaluate(self, t: float, q, v, tau_motor, report: bool) -> tuple:
        """:meth:`_evaluate` on the compiled path: plant_kernel's forces and acceleration."""
        kn, nq = self._kernel, self.nq
        self._compiled_forces(np.concatenate((q, v)), tau_motor)
        pin.computeAllTerms(self.model, self.data, self._xs[:nq], self._xs[nq:])
        kn.acceleration(self._w, self._geo, self._ptr, t, self._lf)
        a = self._w[kn.ACC, :nq].copy()
        if not report:
            return a, 0.0, None, None, None, None
        return (a, *self._compiled_report(self._taus()))

    def _compiled_report(self, taus: list) -> tuple:
        """(lambda, taus, p_ee, phi, phi') of plant_kernel.acceleration's last solve."""
        if not self.constrained:
            return 0.0, taus, None, None, None
        kn = self._kernel
        rep = self._lf[self.nq].tolist()  # the report row as floats, in one conversion
        return rep[kn.LAM], taus, rep[kn.PEE:kn.PEE + 3], rep[kn.PHI], rep[kn.DPHI]

    def _taus(self) -> list:
        """Return the drive torques tau_fc (N m) of the last evaluation."""
        if self.compiled:
            return self._drv[:, 0].tolist()
        return [dr.tau for dr in self.drives]

    def _dynamics(self, t: float, q: np.ndarray, v: np.ndarray, gen: np.ndarray, report: bool):
        """:meth:`_evaluate` at the generalized forces ``gen`` (N m)."""
        a, p, phi, dphi = (self._constrained_dynamics or self._free_dynamics)(t, q, v, gen)
        if not report:
            return a, 0.0, None, None, None, None
        if not self.constrained:
            return a, 0.0, self._taus(), None, None, None
        return a, float(self.data.lambda_c[0]), self._taus(), p.copy(), phi, dphi

    def _free_dynamics(self, t: float, q: np.ndarray, v: np.ndarray, gen: np.ndarray) -> tuple:
        """Return the accelerations (rad/s^2) without the constraint (ABA), and three Nones."""
        return pin.aba(self.model, self.data, q, v, gen), None, None, None

    def _constraint_dynamics(self):
        """
        Return ``dynamics(t, q, v, gen)`` = (a, p_ee, phi, phi') of the constrained arm.

        The operations :meth:`_evaluate` describes, with Pinocchio's functions and the
        constants bound once, not looked up in each of the 8 evaluations of a period: the
        plain path's (the compiled one solves the same system in plant_kernel). A wall
        normal to a coordinate axis (the shipped arms) takes one row of the frame Jacobian,
        any other direction is projected. It holds no reference to the plant, so a plant is
        freed when its last reference goes, without
        the cyclic collector.
        """
        all_terms, frame_jacobian, placement, classical, fd = (
            pin.computeAllTerms, pin.getFrameJacobian, pin.updateFramePlacement,
            pin.getFrameClassicalAcceleration, pin.forwardDynamics,
        )
        model, data, ee, k = self.model, self.data, self.arm.ee_frame, self._axis
        wall_at, rhs, alpha, bb = self._wall_at, self._drift, self.alpha, self._bb
        nrow, (n0, n1, n2) = self._nrow, self._n3

        def dynamics(t: float, q: np.ndarray, v: np.ndarray, gen: np.ndarray) -> tuple:
            all_terms(model, data, q, v)
            J = frame_jacobian(model, data, ee, WORLD)
            p = placement(model, data, ee).translation
            drift = classical(model, data, ee, WORLD).linear
            d, dd, ddd = wall_at(t)
            if k is not None:
                Jn = J[k:k + 1]
                phi = float(p[k]) - d
                ndrift = float(drift[k])
            else:
                Jn = nrow @ J[:3]
                p0, p1, p2 = p.tolist()
                phi = n0 * p0 + n1 * p1 + n2 * p2 - d
                d0, d1, d2 = drift.tolist()
                ndrift = n0 * d0 + n1 * d1 + n2 * d2
            dphi = float(Jn[0].dot(v)) - dd
            # forwardDynamics: M a + nle = Q + Jn^T lambda, Jn a = -gamma
            rhs[0] = ndrift - (ddd - 2.0 * alpha * dphi - bb * phi)
            return fd(model, data, gen, Jn, rhs), p, phi, dphi

        return dynamics

    def accelerations(self, t: float, x: np.ndarray, tau_motor) -> tuple[np.ndarray, float, list]:
        """
        State derivative pieces: (a (rad/s^2), lambda (N), tau_fc list) at time t (s).

        The constrained forward dynamics of :meth:`_evaluate`; lambda is the multiplier that
        makes ``phi'' = -2 alpha phi' - beta^2 phi``.
        """
        nq = self.nq
        return self._evaluate(t, x[:nq], x[nq:], tau_motor, True)[:3]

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
        phi = float(self.normal @ ee) - d
        dphi = float(self.normal @ (J[:3] @ v)) - dd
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

        Returns the first stage's (lambda, tau_fc, p_ee, phi, phi') (state and command of t0).
        """
        if self.compiled:
            return self._integrate_compiled(tau, t0, t1)
        n = self.substeps
        h = (t1 - t0) / n
        hh = 0.5 * h
        h6 = h / 6.0
        x = self.x
        nq = self.nq
        ev = self._evaluate
        cat = np.concatenate
        first = None
        for j in range(n):
            t = t0 + j * h
            self.t = t
            q, v = x[:nq], x[nq:]
            a1, lam, taus, p, phi, dphi = ev(t, q, v, tau, first is None)
            if first is None:
                first = (lam, taus, None if p is None else p.tolist(), phi, dphi)
            k1 = cat((v, a1))
            x2 = x + hh * k1
            v2 = x2[nq:]
            k2 = cat((v2, ev(t + hh, x2[:nq], v2, tau, False)[0]))
            x3 = x + hh * k2
            v3 = x3[nq:]
            k3 = cat((v3, ev(t + hh, x3[:nq], v3, tau, False)[0]))
            x4 = x + h * k3
            v4 = x4[nq:]
            k4 = cat((v4, ev(t + h, x4[:nq], v4, tau, False)[0]))
            x = x + h6 * (k1 + 2.0 * (k2 + k3) + k4)
            self.plant_steps += 1
        self._accept(x, t1)
        return first

    def _integrate_compiled(self, tau, t0: float, t1: float) -> tuple:
        """
        :meth:`_integrate` compiled: per evaluation one ``computeAllTerms`` and one kernel call.

        plant_kernel's :func:`next_stage` takes the accelerations of one stage from
        Pinocchio's data (:func:`acceleration`) and forms the next stage and its forces.
        """
        n = self.substeps
        h = (t1 - t0) / n
        hh = 0.5 * h
        h6 = h / 6.0
        kn, w, nq, model, data = self._kernel, self._w, self.nq, self.model, self.data
        # plant_kernel.entry of first_stage_at, next_stage_at, last_stage_at: one argument,
        # the context of the plant's arrays, instead of seven arrays a call
        (stage, next_stage, last_stage), terms = self._stages, TERMS
        ctx, drv = self._ctx, self._drv
        q, v = self._xs[:nq], self._xs[nq:]  # views of the work array
        w[kn.X] = self.x
        w[kn.TAU, :self.n] = tau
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
                    first = self._compiled_report(taus)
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
