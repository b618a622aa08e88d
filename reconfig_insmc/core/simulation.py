"""
In-process reference simulation: plant, reference generator and one controller per module.

The distributed ROS 2 run calls the same functions in the same order (:class:`ClosedLoop`), so
the two can be compared number for number:

1. at step k (t_k = k h): the plant's measurements and the task's references for every module;
2. each module's controller maps its own measurement and reference to a motor torque u_k;
3. the plant integrates from t_k to t_{k+1} with u_k held.

Why one file of this length: the loop's parts (the reference track, the recorder, the
closed loop and :func:`simulate`) are the one sequence that both the in-process run and the
ROS simulator step through; they change together.
"""

from __future__ import annotations

from contextlib import contextmanager
from functools import partial
import gc
import json
import math
import struct
import time
from pathlib import Path
from typing import Callable

import numpy as np

from reconfig_insmc.core import registry
from reconfig_insmc.core.config import ArmConfig, ModuleSpec
from reconfig_insmc.core.loop_kernel import QuietSteps
from reconfig_insmc.core.law import (
    DecentralizedLaw,
    JointReference,
    LawFailure,
    ModuleMeasurement,
    checked_torque,
)
from reconfig_insmc.core.plant import Plant, PlantEvent, SimulationAborted
from reconfig_insmc.core.step_clock import StepClock, wall_clock
from reconfig_insmc.core.trajectory import KnotReference, ReferenceGenerator

TIMESERIES_FORMAT = "reconfig_insmc.timeseries/1"


#: ModuleMeasurement from a 4-tuple: tuple.__new__, which the named tuple's own constructor
#: calls after taking its four arguments (a third of the cost of making one, a module and step)
_measurement = partial(tuple.__new__, ModuleMeasurement)


def measurements(plant: Plant) -> list[ModuleMeasurement]:
    """Each module's encoder readings at the plant's current state."""
    return list(map(_measurement, plant.module_states()))


def references(yr, dyr, ddyr) -> list[JointReference]:
    """Each module's reference (position, rate, acceleration) from the task's joint arrays."""
    return [
        JointReference(a, b, c)
        for a, b, c in zip(
            np.asarray(yr, dtype=float).tolist(),
            np.asarray(dyr, dtype=float).tolist(),
            np.asarray(ddyr, dtype=float).tolist(),
        )
    ]


SERIES = {  # the recorded time series and the shape of one row (n: one value per module)
    "t": (),
    "q": ("n",),
    "dq": ("n",),
    "theta_m": ("n",),
    "dtheta_m": ("n",),
    "q_ref": ("n",),
    "dq_ref": ("n",),
    "ddq_ref": ("n",),
    "u": ("n",),
    "tau_fc": ("n",),
    "lambda": (),
    "phi": (),
    "dphi": (),
    "ee": (3,),
    "ee_ref": (3,),
}


def flat_row(r: dict) -> list:
    """
    Return one step's row as a flat list, in the columns of :data:`SERIES`.

    The keys written out in SERIES's order: a loop over the keys took twice as long (about
    7 us a step of A, in a loop that takes 100).
    """
    return [
        r["t"], *r["q"], *r["dq"], *r["theta_m"], *r["dtheta_m"], *r["q_ref"], *r["dq_ref"],
        *r["ddq_ref"], *r["u"], *r["tau_fc"], r["lambda"], r["phi"], r["dphi"], *r["ee"],
        *r["ee_ref"],
    ]


class Recorder:
    """
    Time series of a run, a row a step, in one preallocated float64 table.

    :meth:`add_row` packs a step's row (:func:`flat_row`) into the table's next row with one
    ``struct.pack_into``; :meth:`arrays` cuts the table into the arrays of :data:`SERIES`, of
    shape (steps, n), (steps, 3) or (steps,). The same numbers as stacking the rows at the end,
    which took about 0.1 s after a 10 s run: ten thousand small Python lists, scattered over
    the heap, for each of the 15 series. Assigning the row to the table's row instead cost
    about 5 us a step of A (numpy takes a list through its generic sequence conversion);
    ``pack_into`` converts the floats in C. The row's values are best Python floats: a numpy
    scalar is packed too, at several times the cost.
    """

    def __init__(self, n: int, steps: int):
        self.n, self.steps, self.k = n, steps, 0
        self._layout = []  # (key, first column, shape of one row)
        col = 0
        for key, shape in SERIES.items():
            shape = tuple(n if d == "n" else d for d in shape)
            self._layout.append((key, col, shape))
            col += math.prod(shape)
        self._table = np.empty((steps, col))
        self._row = struct.Struct(f"={col}d")  # native doubles, as the table's, no padding
        self._pack = self._row.pack_into

    def add(self, **row) -> None:
        """Append one step's row: a value per key of :data:`SERIES` (a float or a sequence)."""
        self.add_row(row)

    def add_row(self, row: dict) -> None:
        """
        :meth:`add` with the row as a dict (what :meth:`SimulationCore.apply` returns).

        Raises ValueError for a row of the wrong size or beyond the table's ``steps`` rows.
        """
        k = self.k
        if k >= self.steps:
            raise ValueError(f"the recorder holds {self.steps} rows; a row more was added")
        try:
            self._pack(self._table, k * self._row.size, *flat_row(row))
        except struct.error as exc:
            raise ValueError(f"step {k}'s row does not fit the series of {self.n} modules: "
                             f"{exc}") from None
        self.k = k + 1

    def arrays(self) -> dict:
        """Return {key: array} of the rows added so far."""
        k = self.k
        out = {}
        for key, col, shape in self._layout:
            width = math.prod(shape)
            out[key] = self._table[:k, col:col + width].reshape((k,) + shape).copy()
        return out


REFERENCE_KNOT_STEPS = 10  # steps between exact IK solves (trajectory.KnotReference)
#: simulate() computes the reference rows this many steps at a time, ahead of the loop's use
REFERENCE_AHEAD_STEPS = 250


class ReferenceTrack:
    """
    The task's references at t_k = k h, k = 0, 1, 2, ..., in order, from one generator.

    Row k is (y_r, dy_r, d2y_r, desired end-effector position, the modules' references) at
    t_k, the first four as lists of floats. The IK is solved exactly every ``knot_steps``
    steps and interpolated between
    (:class:`~reconfig_insmc.core.trajectory.KnotReference`); the generator warm-starts each
    solve from the one before, so row k depends on the rows before it having been computed by
    the same generator: a track computes them in that order, once. ``keep=True`` keeps every
    row (for :func:`shared_track`) until :meth:`forget_before` drops the old ones; otherwise
    only the last.
    """

    def __init__(self, cfg: ArmConfig, keep: bool = False,
                 knot_steps: int = REFERENCE_KNOT_STEPS):
        self.generator = ReferenceGenerator(cfg)
        self.h = cfg.simulation.control_period
        self.knots = KnotReference(self.generator, self.h, knot_steps)
        self.keep = keep
        self.rows: list[tuple] = []
        self.next = 0  # the index of the next row the generator computes
        self.base = 0  # the index of rows[0] when rows are kept (those before were forgotten)
        self._pending: list[tuple] = []  # the current block's rows not handed out, reversed
        self._table: np.ndarray | None = None  # :meth:`table`'s rows

    def row(self, k: int) -> tuple:
        """Row k (computing the rows before it first, if they are not done yet)."""
        if k < self.next:
            if self.keep and k >= self.base:
                return self.rows[k - self.base]
            if not self.keep and k == self.next - 1:
                return self.rows[-1]
            raise ValueError(
                f"reference row {k} was not kept (the track keeps rows {self.base} to "
                f"{self.next - 1})"
            )
        rows, pending = self.rows, self._pending
        ee = self.generator.end_effector
        while self.next <= k:
            if not pending:
                pending += reversed(self._block_rows(self.next))
            y, yl, dl, al = pending.pop()  # the row's own work here, not the block's
            r = (yl, dl, al, ee(y).tolist(), tuple(map(JointReference, yl, dl, al)))
            if self.keep:
                rows.append(r)
            else:
                rows[:] = [r]
            self.next += 1
        return rows[-1]

    def table(self, steps: int) -> np.ndarray:
        """
        Return rows 0 to steps - 1 as one array: y_r, dy_r, d2y_r (a column a module), p_ee.

        For the loop's compiled kernel (:mod:`reconfig_insmc.core.loop_kernel`): the very
        numbers of :meth:`row`, computed once for every run of the track (a kept track only).
        """
        if not self.keep or self.base > 0:
            raise ValueError("only a kept track from its first row has a table")
        have = self._table
        if have is None or len(have) < steps:
            self.row(steps - 1)
            have = self._table = np.array(
                [r[0] + r[1] + r[2] + r[3] for r in self.rows[:steps]], dtype=float
            )
        return have[:steps]

    def next_starts_interval(self) -> bool:
        """Whether the next row computed starts a knot interval (an IK solve, a few hundred us)."""
        return not self._pending

    def _block_rows(self, k0: int) -> list[tuple]:
        """
        Return the knot interval from step k0 on: y_r as an array, and (y_r, dy_r, d2y_r) as lists.

        A row's end effector and JointReferences are made as the row is handed out, so that
        the interval's first row does not pay for all of them.
        """
        Y, D, A = self.knots.block(k0)
        return list(zip(Y, Y.tolist(), D.tolist(), A.tolist()))

    def forget_before(self, k: int) -> None:
        """
        Drop the kept rows before step k.

        A long run (the ROS simulator in realtime mode) keeps only the rows it may still ask
        for: about 1 kB a step otherwise, 3.6 GB an hour at 1 kHz.
        """
        drop = min(k, self.next) - self.base
        if self.keep and drop > 0:
            del self.rows[:drop]
            self.base += drop
            self._table = None


_TRACKS: dict = {}
TRACKS_KEPT = 2  # arms/tasks whose references a process keeps (most recently used)


def reference_key(cfg: ArmConfig) -> tuple:
    """
    Return what the references of ``cfg`` depend on: kinematics, task, constraint, period.

    Masses, inertias, drives, friction and gains do not enter the inverse kinematics, so the
    plants of a Monte-Carlo share one key.
    """
    kin = tuple((m.mount_xyz, m.mount_rpy, m.axis, m.flange_xyz) for m in cfg.modules)
    return (kin, cfg.ee_xyz, cfg.constraint, cfg.task, cfg.simulation.control_period)


def shared_track(cfg: ArmConfig) -> ReferenceTrack:
    """
    Return the process's kept :class:`ReferenceTrack` for the references of ``cfg``.

    Runs of the same arm and task in one process (both controllers, Monte-Carlo samples,
    repeated runs) then compute the inverse kinematics once; the rows are the very numbers a
    fresh generator gives, since they are computed in the same order by one.
    """
    key = reference_key(cfg)
    track = _TRACKS.pop(key, None)
    if track is None or track.base > 0:  # a track that forgot its first rows starts afresh
        track = ReferenceTrack(cfg, keep=True)
    _TRACKS[key] = track  # most recently used last
    while len(_TRACKS) > TRACKS_KEPT:
        del _TRACKS[next(iter(_TRACKS))]
    return track


def clear_shared_tracks() -> None:
    """Forget the kept references (a benchmark's cold start)."""
    _TRACKS.clear()


class SimulationCore:
    """
    Plant and task of ``cfg``, stepped by whoever computes the commands.

    The in-process :func:`simulate` and the ROS ``plant_simulator`` node both drive this object:
    ``observe(k)`` gives every module's measurement and reference at t_k, ``apply(k, u)``
    records the step and integrates to t_{k+1} with u held. Same calls, same numbers.
    ``share_reference=True`` takes the references from the process's :func:`shared_track`
    (the same numbers, computed once per arm and task); ``forget_reference=True`` drops each
    reference row once its step is applied, so that a run of any length keeps only the rows
    ahead of it.
    """

    def __init__(
        self, cfg: ArmConfig, share_reference: bool = False, forget_reference: bool = False
    ):
        self.cfg = cfg
        self.h = cfg.simulation.control_period
        self.period_ns = int(round(self.h * 1e9))
        self.plant = Plant(cfg)
        self.track = shared_track(cfg) if share_reference else ReferenceTrack(cfg)
        self.forget_reference = forget_reference
        self.reference = self.track.generator
        yr, dyr = self.track.row(0)[:2]
        self.plant.consistent_initial_state(yr, dyr)
        self._last_ref = None

    def time(self, k: int) -> float:
        """t_k = k h (s)."""
        return k * self.h

    def observe(self, k: int) -> tuple[float, list[ModuleMeasurement], list[JointReference]]:
        """Measurements and references of every module at step k."""
        r = self._last_ref = self.track.row(k)
        return self.time(k), measurements(self.plant), list(r[4])

    def apply(self, k: int, u, meas: list[ModuleMeasurement]) -> dict:
        """
        Record step k (state, command, constraint force) and integrate to t_{k+1}.

        Raises SimulationAborted (with the event already in ``plant.events``).
        """
        t = self.time(k)
        yr, dyr, ddyr, ee_ref, _ = self._last_ref
        plant = self.plant
        try:
            s = plant.step(u, t, self.time(k + 1))
            q, dq, theta_m, dtheta_m = zip(*meas)  # tuples, one value a module
            row = {
                "t": t,
                "q": q,
                "dq": dq,
                "theta_m": theta_m,
                "dtheta_m": dtheta_m,
                "q_ref": yr,
                "dq_ref": dyr,
                "ddq_ref": ddyr,
                "u": s.tau_applied,
                "tau_fc": s.tau_fc,
                "lambda": s.constraint_force,
                "phi": s.phi,
                "dphi": s.dphi,
                "ee": s.ee,
                "ee_ref": ee_ref,
            }
        except SimulationAborted as exc:
            if exc.event not in plant.events:
                plant.events.append(exc.event)
            raise
        if self.forget_reference:
            self.track.forget_before(k + 1)
        return row


def module_law(m: ModuleSpec, run_law: str, period: float) -> DecentralizedLaw:
    """Build the law module ``m`` runs in a run of ``run_law`` (its own ``law``, if it has one)."""
    name = m.law_for(run_law)
    return registry.build_law(name, m.nominal, m.gains[name], period)


class ClosedLoop(SimulationCore):
    """
    The closed loop of ``cfg`` in-process, each module with the law ``kind`` or its own.

    :meth:`commands` steps every module's law and turns a law that fails (raises, returns no
    finite float) into a :class:`SimulationAborted` with the event ``controller_failed``, and
    a step whose processor time exceeds the control period into the event
    ``controller_overrun``; both name the module and the law. ``check_overruns=False`` leaves
    that check out (a study: its outputs must not depend on the machine's timing).
    """

    def __init__(
        self, cfg: ArmConfig, kind: str, share_reference: bool = False,
        check_overruns: bool = True,
    ):
        super().__init__(cfg, share_reference)
        self.kind = kind
        self.controllers = [module_law(m, kind, self.h) for m in cfg.modules]
        self.law_names = [c.kind for c in self.controllers]
        self.overruns: list[PlantEvent | None] = [None] * cfg.n
        self.clock = StepClock(self.h)
        #: the wall time (s) past which a step is asked of the clock; inf: never
        self.suspect_s = self.h if check_overruns else math.inf

    def reset_laws(self, meas: list[ModuleMeasurement], refs: list[JointReference], t: float):
        """Start every module's law (:meth:`DecentralizedLaw.reset`) at t (s)."""
        for i, (c, m, r) in enumerate(zip(self.controllers, meas, refs)):
            try:
                c.reset(m, r, t)
            except Exception as exc:  # a law is the user's code: its failure is an event
                self._failed(i, t, f"reset raised {type(exc).__name__}: {exc}")

    def _failed(self, i: int, t: float, problem: str):
        name = self.cfg.modules[i].name
        ev = PlantEvent(t, "controller_failed", name, f"law {self.law_names[i]!r}: {problem}")
        self.plant.events.append(ev)
        raise SimulationAborted(ev)

    def commands(
        self, meas: list[ModuleMeasurement], refs: list[JointReference], t: float
    ) -> list[float]:
        """
        Return every module's torque (N m) at t (s); raise SimulationAborted if a law fails.

        A step that took longer than the period in this thread's processor time (a preempted
        step is no overrun: :class:`~reconfig_insmc.core.step_clock.StepClock`) gives
        ``controller_overrun``.
        """
        out = []
        clock, suspect = self.clock, self.suspect_s
        clock.tick()
        w0 = wall_clock()
        for c, m, r in zip(self.controllers, meas, refs):  # module i = len(out)
            try:
                u = c.step(m, r, t)
            except Exception as exc:  # MeasurementError too: a non-finite input is named
                self._failed(len(out), t, f"step raised {type(exc).__name__}: {exc}")
            if u.__class__ is not float or u - u != 0.0:
                try:
                    u = checked_torque(self.law_names[len(out)], u)
                except LawFailure as exc:
                    self._failed(len(out), t, exc.problem)
            w1 = wall_clock()
            if w1 - w0 > suspect:
                took = clock.overran(w0, w1)
                if took is not None:
                    self._overrun(len(out), t, took)
            w0 = w1
            out.append(u)
        return out

    def _overrun(self, i: int, t: float, took: float) -> None:
        ev = self.overruns[i]
        if ev is None:
            ev = self.overruns[i] = PlantEvent(
                t,
                "controller_overrun",
                self.cfg.modules[i].name,
                f"law {self.law_names[i]!r}: a step took {took * 1e3:.3g} ms of processor time, "
                f"longer than the control period ({self.h * 1e3:g} ms)",
            )
            self.plant.events.append(ev)
        else:
            ev.count += 1
            ev.t_end = t

    def events(self) -> list[PlantEvent]:
        ev = list(self.plant.events)
        for m, c in zip(self.cfg.modules, self.controllers):
            ev += [PlantEvent(e.t, e.kind, m.name, e.detail) for e in c.events]
        return sorted(ev, key=lambda e: e.t)


@contextmanager
def collector_paused():
    """
    Switch Python's cyclic collector off for a block; back as it was after, also on an error.

    For loops that make no reference cycles (``test_simulation.py``): ``simulate``'s, and the
    realtime stepping of the ROS simulator, which collects in its time to spare instead.
    """
    collecting = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if collecting:
            gc.enable()


def simulate(
    cfg: ArmConfig,
    kind: str,
    duration: float | None = None,
    progress: Callable[[float, float], None] | None = None,
    check_overruns: bool = True,
) -> tuple[dict, list[PlantEvent], dict]:
    """
    Run the closed loop in one process.

    Returns (time series arrays, events, counters). The run stops early, with a named event, on
    a harmonic-drive overload or a non-finite state. ``check_overruns=False``: no
    ``controller_overrun`` events (:class:`ClosedLoop`), whatever the machine's timing; and,
    without ``progress``, the run's quiet steps are taken by the compiled loop
    (:class:`~reconfig_insmc.core.loop_kernel.QuietSteps`, SMC and INSMC arms): the same
    functions on the same numbers, the same bits, every other step the Python one below.

    Python's cyclic garbage collector is off during the loop, which makes no reference cycles
    (``test_simulation.py``): its full passes walk every object of the process (1e5 of them
    once numba and Pinocchio are imported) and took 60-100 ms, about every other 10 s run.

    The reference rows (the track's IK at its knots and the interpolation between them) are
    computed :data:`REFERENCE_AHEAD_STEPS` steps at a time, inside the timed loop, by the one
    generator in the same order, so they are the numbers row by row would give; in one go the
    IK's code and data stay in the processor's caches between the knots.
    """
    duration = cfg.simulation.duration if duration is None else duration
    loop = ClosedLoop(cfg, kind, share_reference=True, check_overruns=check_overruns)
    steps = int(round(duration / loop.h))
    rec = Recorder(cfg.n, steps)
    ahead = REFERENCE_AHEAD_STEPS
    # without the overrun check or a progress report, the quiet steps run compiled
    quiet = None if check_overruns or progress is not None else QuietSteps.of(loop, rec, steps)
    t_wall = time.perf_counter()
    aborted = None
    k = 0
    with collector_paused():
        while k < steps:
            try:
                if quiet is not None and k > 0 and quiet.ready():
                    k = quiet.run(k)
                    if k == steps:
                        break
                if k % ahead == 0:  # the next rows in one go, the same numbers: see the doc
                    loop.track.row(min(k + ahead, steps) - 1)
                t, meas, refs = loop.observe(k)
                if k == 0:
                    loop.reset_laws(meas, refs, t)
                u = loop.commands(meas, refs, t)
                rec.add_row(loop.apply(k, u, meas))
            except SimulationAborted as exc:
                aborted = exc.event
                break
            if progress is not None and k % 250 == 0:
                progress(t, duration)
            k += 1
    wall = time.perf_counter() - t_wall
    counters = {
        "control_steps": rec.k,
        "plant_steps": loop.plant.plant_steps,
        "wall_time_s": wall,
        "aborted": aborted.as_dict() if aborted else None,
    }
    return rec.arrays(), loop.events(), counters


def save_timeseries(path: Path, arrays: dict, meta: dict) -> None:
    """Write the time series as ``timeseries.npz`` (format documented in docs/outputs.md)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp, format=np.array(TIMESERIES_FORMAT), meta=np.array(json.dumps(meta)), **arrays
    )
    tmp.replace(path)


def load_timeseries(path: Path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as z:
        if str(z["format"]) != TIMESERIES_FORMAT:
            raise ValueError(f"{path}: not a {TIMESERIES_FORMAT} file")
        meta = json.loads(str(z["meta"]))
        arrays = {k: z[k] for k in z.files if k not in ("format", "meta")}
    return arrays, meta
