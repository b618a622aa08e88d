"""
The in-process closed loop's compiled kernel: the quiet steps of a run in one call.

A study runs thousands of closed loops in one process (:func:`simulation.simulate` with
``check_overruns=False``). Stepped in Python, a step of arm A costs three times the plant's
compiled period: the laws' steps, the measurements, the recorder's row. Here the steps of a run
are one compiled loop that calls, for every module, the law's own step function
(:func:`controllers.smc_law`, :func:`controllers.insmc_law`, the functions the module node
calls as they are), then the plant's period (:func:`plant_kernel.period_at`), and writes the
recorder's row: the same functions on the same numbers in the same order, so a run is the
same bits stepped either way (``test/test_loop_kernel.py``).

The kernel takes only **quiet** steps: a step where nothing has to be named or decided in
Python. Before it commits a step it checks every module's command: finite, within the law's
nominal limit and the plant's true one (no clipping, no ``command_saturated`` or
``torque_limit``), eq. (2)'s estimate within its domain (no ``hd_model_out_of_domain``), and the
inputs finite. The first step that is not quiet is handed back uncommitted (the laws ran on
copies of their states), and :func:`simulation.simulate` takes it in Python, with every event
named there; the kernel resumes once the laws and the plant are quiet again
(:meth:`QuietSteps.ready`). A plant overload or a state that is not finite ends the run with
the plant's own event, as in Python.

Which laws: a module's law takes part when it is exactly :class:`~controllers.SMCController`
or :class:`~controllers.INSMCController` (:data:`KERNELS`); an arm with any other law (PID,
ADRC, a plugin, a subclass) steps in Python. The kernel's compiled code has a cache directory of
its own (:data:`CACHE`), named by a digest of this file, the plant kernel's and the sources of
every function either compiles.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numba import carray
from numba.extending import register_jitable

from reconfig_insmc.core import controllers as ctl, friction as fr, harmonic_drive as hd
from reconfig_insmc.core import plant_kernel as kn
from reconfig_insmc.core.plant import SimulationAborted

#: what the laws' step functions call: registered here, callable from compiled code, and still
#: the plain functions everywhere else
LAW_CALLEES = (fr.sgn, fr.friction_law, fr.nominal_friction, fr.friction_regressor,
               hd.torque_law, ctl.sat, ctl.vgsta_phi, ctl.initial_integral_states,
               ctl.nominal_terms)
#: the laws' step functions, compiled here
LAW_STEPS = (ctl.smc_law, ctl.insmc_law)
#: this module's compiled code: a directory of its own (a controller's edit leaves the plant's
#: cache alone), named by a digest of this file, the plant kernel's and every law compiled
CACHE = kn.cache_directory((Path(__file__),), LAW_CALLEES + LAW_STEPS, prefix="loop")
kn._prune(CACHE, "loop")
for _fn in LAW_CALLEES:
    register_jitable(_fn)

_smc = kn.njit(directory=CACHE, error_model="numpy")(ctl.smc_law)
_insmc = kn.njit(directory=CACHE, error_model="numpy")(ctl.insmc_law)

#: the laws the kernel steps: class -> its code in the kernel
KERNELS = {ctl.SMCController: 0, ctl.INSMCController: 1}
DONE, HANDED_BACK, OVERLOAD, NON_FINITE = 0, 1, 2, 3
#: the series a quiet step writes into the recorder's row: the keys of simulation.SERIES, each
#: at the first column the recorder gives it (QuietSteps passes them, as ``col``)
ROW = ("t", "q", "dq", "theta_m", "dtheta_m", "q_ref", "dq_ref", "ddq_ref", "u", "tau_fc",
       "lambda", "phi", "dphi", "ee", "ee_ref")
(C_T, C_Q, C_DQ, C_TH, C_DTH, C_QR, C_DQR, C_DDQR, C_U, C_TAU, C_LAM, C_PHI, C_DPHI, C_EE,
 C_EER) = range(len(ROW))


@kn.njit(directory=CACHE, error_model="numpy")
def quiet_steps(ctx, kinds, c, st, last_u, plant_limit, ref, table, col, x0, k0, k1, h,
                substeps):
    """
    Run steps k0 to k1 - 1 while they are quiet; return (status, k, code, dth, done).

    ``ctx``: the plant's context (its state in ``w[X]``); per module ``kinds`` (:data:`KERNELS`),
    the law's constants ``c`` and states ``st`` (rows), its last command ``last_u`` (N m) and
    the plant's torque limit (N m); ``ref``: a row a step of y_r, dy_r, d2y_r (a module each)
    and the desired end-effector position; ``table``: the recorder's table, ``col`` the first
    column of each series of :data:`ROW` in it; ``x0``: the state at the start of the last step
    taken.
    ``h``: the control period (s), ``substeps`` RK4 steps a period. Status :data:`DONE` (k =
    k1), :data:`HANDED_BACK` (step k is not quiet, nothing of it committed), :data:`OVERLOAD`
    (the plant's code and torsion of :func:`plant_kernel.period_at`, ``done`` RK4 steps of
    step k taken) or :data:`NON_FINITE` (the state after step k).
    """
    nq, n = ctx[kn.CTX_NQ], ctx[kn.CTX_N]
    w = carray(kn._at(ctx[kn.CTX_W]), (kn.WORK_ROWS, 2 * nq))
    idx = carray(kn._at_int(ctx[kn.CTX_IDX]), (n, 2))
    rep = carray(kn._at(ctx[kn.CTX_REP]), (kn.PEE + 3 + n,))
    x, tau = w[kn.X], w[kn.TAU]
    new = np.empty_like(st)
    u = np.empty(n)
    for k in range(k0, k1):
        t = k * h
        for i in range(n):  # every module's law, on a copy of its states
            li, ri = idx[i, 0], idx[i, 1]
            q, dq, th_m, dth_m = x[li], x[nq + li], x[ri], x[nq + ri]
            y, dy, d2y = ref[k, i], ref[k, n + i], ref[k, 2 * n + i]
            if not math.isfinite(q + dq + th_m + dth_m + y + dy + d2y + t):
                return HANDED_BACK, k, 0, 0.0, 0
            for j in range(st.shape[1]):
                new[i, j] = st[i, j]
            if kinds[i] == 0:  # (the terms differ in number: one name each)
                u_raw, out, _smc_terms = _smc(new[i], c[i], q, th_m, dth_m, y, dy, d2y,
                                              last_u[i])
            else:
                u_raw, out, _insmc_terms = _insmc(new[i], c[i], q, th_m, dth_m, y, dy, d2y,
                                                  last_u[i])
            lim = min(c[i, ctl.LIM], plant_limit[i])
            if out or not abs(u_raw) <= lim:  # an event, a clipped command, or not finite
                return HANDED_BACK, k, 0, 0.0, 0
            u[i] = u_raw
        row = table[k]  # the step is quiet: its row, what the Python step records
        row[col[C_T]] = t
        for i in range(n):
            li, ri = idx[i, 0], idx[i, 1]
            row[col[C_Q] + i], row[col[C_DQ] + i] = x[li], x[nq + li]
            row[col[C_TH] + i], row[col[C_DTH] + i] = x[ri], x[nq + ri]
            row[col[C_QR] + i] = ref[k, i]
            row[col[C_DQR] + i] = ref[k, n + i]
            row[col[C_DDQR] + i] = ref[k, 2 * n + i]
            row[col[C_U] + i] = u[i]
            for j in range(st.shape[1]):
                st[i, j] = new[i, j]
            last_u[i] = u[i]
            tau[i] = u[i]
        for j in range(2 * nq):
            x0[j] = x[j]
        code, dth, done = kn.period_at(ctx, t, ((k + 1) * h - t) / substeps, substeps)
        if code:
            return OVERLOAD, k, code, dth, done
        s = 0.0  # the sum Plant._accept checks, in its order
        for j in range(2 * nq):
            s += x[j]
        if not math.isfinite(s):
            return NON_FINITE, k, 0, 0.0, done
        for i in range(n):
            row[col[C_TAU] + i] = rep[kn.PEE + 3 + i]
        row[col[C_LAM]], row[col[C_PHI]] = rep[kn.LAM], rep[kn.PHI]
        row[col[C_DPHI]] = rep[kn.DPHI]
        for m in range(3):
            row[col[C_EE] + m] = rep[kn.PEE + m]
            row[col[C_EER] + m] = ref[k, 3 * n + m]
    return DONE, k1, 0, 0.0, 0


class QuietSteps:
    """
    The kernel's side of one in-process run: the closed loop's arrays, and their hand-over.

    ``QuietSteps.of(loop, rec, steps)`` is None when the run cannot use the kernel (a law it
    does not step, an unconstrained plant). :meth:`ready` tells whether step k may start in the
    kernel; :meth:`run` takes the quiet steps from k and hands the laws, the plant and the
    recorder back as the Python steps would have left them.
    """

    def __init__(self, loop, rec, steps: int, kinds: list[int]):
        self.loop, self.rec, self.steps = loop, rec, steps
        plant = loop.plant
        laws = loop.controllers
        self.kinds = np.array(kinds, dtype=np.int64)
        self.c = np.array([law._c + (0.0,) * (ctl.NINSMC - len(law._c)) for law in laws])
        self.width = ctl.NSTATE_INSMC  # the most states a law of KERNELS keeps
        self.limit = np.array(plant.limit, dtype=float)
        self.ref = loop.track.table(steps)
        self.x0 = np.zeros(2 * plant.nq)
        layout = {key: first for key, first, _ in rec._layout}
        if set(layout) != set(ROW):  # a series the kernel would not write, or one it lacks
            raise ValueError(f"the recorder's series {sorted(layout)} are not the kernel's")
        self.col = np.array([layout[key] for key in ROW], dtype=np.int64)

    @classmethod
    def of(cls, loop, rec, steps: int) -> "QuietSteps | None":
        kinds = [KERNELS.get(type(law)) for law in loop.controllers]
        if None in kinds or not loop.plant.constrained:
            return None
        return cls(loop, rec, steps, kinds)

    def ready(self) -> bool:
        """
        Tell whether the next step may start in the kernel.

        True when the laws and the plant have nothing open: no clipping, bumpless offset or
        out-of-domain estimate carried into the next step.
        """
        if self.loop.plant._open_sat:
            return False
        for law in self.loop.controllers:
            if law._transfer is not None or law._sat_on or law._hd_out:
                return False
        return True

    def run(self, k: int) -> int:
        """
        Take the quiet steps from k; return the first step left to Python (``steps``: none).

        Raises SimulationAborted (its event in the plant's events) on an overload or a state
        that is not finite, as the Python step does.
        """
        loop, plant, laws = self.loop, self.loop.plant, self.loop.controllers
        st = np.zeros((len(laws), self.width))
        for i, law in enumerate(laws):
            st[i, :len(law._st)] = law._st
        last_u = np.array([law.last_u for law in laws], dtype=float)
        plant._w[kn.X] = plant.x
        status, k1, code, dth, done = quiet_steps(
            plant._ctx, self.kinds, self.c, st, last_u, self.limit, self.ref,
            self.rec._table, self.col, self.x0, k, self.steps, loop.h, plant.substeps,
        )
        for i, law in enumerate(laws):  # the laws as their own steps would leave them
            law._st[:] = st[i, :len(law._st)].tolist()
            law.last_u = float(last_u[i])
            law.saturated = False
        taken = k1 - k  # steps whose period completed
        plant.plant_steps += plant.substeps * taken
        self.rec.k = k1
        if status == OVERLOAD:
            plant.x = self.x0.copy()
            plant.plant_steps += done
            try:
                plant._overload_in_period(code, dth, loop.time(k1), loop.time(k1 + 1), done)
            except SimulationAborted as exc:
                plant.events.append(exc.event)
                raise
        if status == NON_FINITE:
            plant.plant_steps += plant.substeps
            plant._accept(plant._w[kn.X].copy(), loop.time(k1 + 1))
        plant.x = plant._w[kn.X].copy()
        plant.t = loop.time(k1)
        return k1
