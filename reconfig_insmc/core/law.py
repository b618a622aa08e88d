"""
The interface of a decentralized joint law, and the declaration of its parameters.

A law (:class:`DecentralizedLaw`) controls one module. It sees only what that module knows:
its own :class:`ModuleMeasurement`, its own :class:`JointReference`, the time, its
:class:`NominalModel` and the control period. Nothing of another module. It is built from gains
that :func:`validate_gains` has checked against the law's :attr:`DecentralizedLaw.PARAMETERS`,
is :meth:`~DecentralizedLaw.reset` at every start or restart and maps each control period's
measurement to a motor torque with :meth:`~DecentralizedLaw.step` (docs/controllers.md).

The parameters are declared once (:class:`Param`): the arm description's validation, the module
node's ROS parameters, the per-module parameter files and the table of docs/parameters.md all
come from that declaration. Plain Python, no ROS and no numpy, so that a module node stays light.
"""

from __future__ import annotations

import difflib
import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

from reconfig_insmc.core.friction import FrictionParams
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams


# --------------------------------------------------------------------------- what a law sees
@dataclass(frozen=True)
class NominalModel:
    """What a module's controller believes about its own module."""

    rotor_inertia: float  # I_m (kg m^2)
    gear_ratio: float  # gamma (-)
    harmonic_drive: HarmonicDriveParams
    friction: FrictionParams  # true sign, no position term
    torque_limit: float  # N m (motor side)

    @property
    def b(self) -> float:
        """Input gain b = 1/(I_m gamma) of eq. (4) (1/(kg m^2))."""
        return 1.0 / (self.rotor_inertia * self.gear_ratio)


class ModuleMeasurement(NamedTuple):
    """
    One module's encoders.

    Link angle q (rad) and rate (rad/s), motor angle theta_m (rad, motor side, before the gear)
    and rate (rad/s). A named tuple, as :class:`JointReference`: immutable like a frozen
    dataclass, and built in about a third of its time (a loop builds one a module and step).
    """

    q: float
    dq: float
    theta_m: float
    dtheta_m: float


class JointReference(NamedTuple):
    """The module's own reference y_r (rad), dy_r/dt (rad/s), d2y_r/dt2 (rad/s^2)."""

    position: float
    velocity: float
    acceleration: float


class MeasurementError(ValueError):
    """A measurement or reference the controller cannot use (non-finite, wrong size)."""


@dataclass
class ControllerEvent:
    """Something a law reports about itself (saturation, a model out of its domain), at t (s)."""

    t: float
    kind: str
    detail: str


# --------------------------------------------------------------------------- parameters
class GainError(ValueError):
    """A bad gain of a law: ``key`` is the parameter's name, ``problem`` what is wrong with it."""

    def __init__(self, key: str, problem: str):
        self.key, self.problem = key, problem
        super().__init__(f"{key}: {problem}")


@dataclass(frozen=True)
class Param:
    """
    One parameter of a law, declared once.

    ``name``: dotted (``vgsta.rho_v`` is ``rho_v`` in the mapping ``vgsta`` of an arm
    description, and the ROS parameter ``<law>.vgsta.rho_v``). ``unit``: SI, ``-`` for none.
    ``default``: a float, a tuple of ``length`` floats or (``choices``) a string. Bounds:
    ``low``/``high`` (None: unbounded), ``low_open``: the value must exceed ``low``.
    ``absent``: for a string parameter, what a parameter file or recording without it meant
    (it was added later); the module node then declares it with the empty string.
    ``required``: False for a parameter a law's section in an arm description may leave out
    (its default then holds).
    """

    name: str
    unit: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    length: int = 0
    choices: tuple[str, ...] = ()
    absent: str | None = None
    read_only: bool = True
    required: bool = True

    @property
    def is_string(self) -> bool:
        return bool(self.choices)

    def bounds_text(self) -> str:
        """Return the bounds as the docs' table states them (``> 0``, ``[0, 1]``, ...)."""
        if self.choices:
            return " or ".join(self.choices)
        lo, hi = self.low, self.high
        if lo is None and hi is None:
            return "any"
        if hi is None:
            return f"{'>' if self.low_open else '>='} {lo:g}"
        left = "(" if self.low_open else "["
        return f"{left}{'-inf' if lo is None else format(lo, 'g')}, {hi:g}]"

    def check_number(self, x: Any) -> float:
        """Return ``x`` as a float within the bounds; raise ValueError naming the problem."""
        if isinstance(x, str):
            # PyYAML (YAML 1.1) reads exponents without a sign, like 1.3e4, as strings
            try:
                x = float(x)
            except ValueError:
                raise ValueError(f"must be a number, got {x!r}") from None
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ValueError(f"must be a number, got {x!r}")
        try:
            v = float(x)
        except OverflowError:
            raise ValueError(f"must be finite, got an integer of {len(str(x))} digits") from None
        if not math.isfinite(v):
            raise ValueError(f"must be finite, got {x!r}")
        lo, hi = self.low, self.high
        if lo == 0.0 and hi is None:  # the common cases, in the words used everywhere
            if self.low_open and not v > 0.0:
                raise ValueError(f"must be positive, got {v:g}")
            if not self.low_open and v < 0.0:
                raise ValueError(f"must be non-negative, got {v:g}")
            return v
        below = lo is not None and (v <= lo if self.low_open else v < lo)
        if below or (hi is not None and v > hi):
            raise ValueError(f"must be in {self.bounds_text()}, got {v:g}")
        return v

    def check(self, value: Any) -> Any:
        """
        Return ``value`` validated (float, tuple of floats or string).

        Raises GainError naming the parameter (with ``[i]`` for an entry of a list).
        """
        if self.choices:
            if value not in self.choices:
                raise GainError(
                    self.name, f"must be one of {', '.join(self.choices)}, got {value!r}"
                )
            return value
        if self.length:
            if not isinstance(value, (list, tuple)):
                raise GainError(self.name, f"must be a list of numbers, got {value!r}")
            if len(value) != self.length:
                raise GainError(self.name, f"must have {self.length} entries, got {len(value)}")
            out = []
            for i, x in enumerate(value):
                try:
                    out.append(self.check_number(x))
                except ValueError as exc:
                    raise GainError(f"{self.name}[{i}]", str(exc)) from None
            return tuple(out)
        try:
            return self.check_number(value)
        except ValueError as exc:
            raise GainError(self.name, str(exc)) from None

    def ros_default(self) -> Any:
        """Return the module node's declared default (a list for a vector, '' if ``absent``)."""
        if self.choices:
            return "" if self.absent is not None else self.default
        if self.length:
            return [float(x) for x in self.default]
        return float(self.default)

    def ros_range(self) -> tuple[float, float] | None:
        """Return the (low, high) the ROS descriptor enforces (closed; None: no bound)."""
        if self.choices or (self.low is None and self.high is None):
            return None
        lo = -math.inf if self.low is None else self.low
        hi = math.inf if self.high is None else self.high
        return (lo, hi)


def flatten(mapping: Mapping, prefix: str = "") -> dict:
    """Return a nested mapping's leaves by dotted name: ``{'vgsta': {'phi': 1}}`` -> vgsta.phi."""
    out = {}
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def validate_gains(law: type, given: Mapping, complete: bool = True) -> dict:
    """
    Return the gains of ``law`` (by dotted name) from ``given``, validated.

    ``given`` may be nested (as in an arm description) or flat. An unknown name is an error with
    the closest declared name; ``complete``: every ``required`` parameter must be given; the
    declared default fills the others. Then the law's own :meth:`check_gains` (relations
    between gains). Raises GainError.
    """
    flat = flatten(given)
    params = {p.name: p for p in law.PARAMETERS}
    for k in flat:
        if k not in params and any(n.startswith(k + ".") for n in params):
            raise GainError(k, f"must be a mapping, got {flat[k]!r}")
        if k not in params:
            close = difflib.get_close_matches(k, list(params), n=1, cutoff=0.6)
            hint = (
                f"did you mean {close[0]!r}?" if close else f"expected one of {', '.join(params)}"
            )
            raise GainError(k, f"unknown key {k.rsplit('.', 1)[-1]!r}; {hint}")
    out = {}
    for name, p in params.items():
        if name not in flat:
            if complete and p.required:
                raise GainError(name, "missing key")
            out[name] = p.default
        else:
            out[name] = p.check(flat[name])
    law.check_gains(out)
    return out


def default_gains(law: type) -> dict:
    """Return the declared default of every parameter of ``law``."""
    return {p.name: p.default for p in law.PARAMETERS}


# --------------------------------------------------------------------------- the interface
#: time constant (s) of the interface's bumpless transfer, for a law with no state to seed
BUMPLESS_TIME_S = 0.02
#: how far (N m) the first command after a restart may be from the held torque (round-off)
BUMPLESS_BOUND_NM = 1e-9


class DecentralizedLaw:
    """
    One module's decentralized control law: the interface every law implements.

    Subclasses set :attr:`PARAMETERS` (their gains, declared once), :attr:`TERM_NAMES` (the
    names of :attr:`terms`) and implement :meth:`step`; they override :meth:`reset` to clear
    their states, calling this one. :meth:`check_gains` checks relations between gains.

    The caller builds the law with gains from :func:`validate_gains`, calls :meth:`reset` once
    before the first step and again at each restart, then :meth:`step` once per control period
    (``period`` s). A law reports what happens to it in :attr:`events` (named
    :class:`ControllerEvent`).

    Bumpless restarts (docs/derivation.md, "Restarts"). A reset with ``held_torque`` (a restart
    after the simulator held the module's torque) makes the first command equal that torque to
    within :data:`BUMPLESS_BOUND_NM`, clipped to the limit. A law with an integral state seeds it
    (:attr:`bumpless` ``"state"``: it reads :attr:`seed` in its first step and sets it to None);
    for any other law (``"offset"``), :meth:`limit` adds the difference between the held torque
    and the law's first clipped command, decaying as ``exp(-(t - t0)/BUMPLESS_TIME_S)``. A law
    ends its step with ``return self.limit(u_raw, t)``.
    """

    #: the gains, declared once (docs/controllers.md)
    PARAMETERS: tuple[Param, ...] = ()
    #: the names of :attr:`terms`, in the order a step keeps them
    TERM_NAMES: tuple[str, ...] = ()
    #: the name the law is registered under (set by the registry when it loads the law)
    kind = "law"
    #: how a restart with a held torque is made bumpless: "state" (the law seeds an integral
    #: state from :attr:`seed` in its first step) or "offset" (the interface's decaying offset)
    bumpless = "offset"

    def __init__(self, nominal: NominalModel, gains: Mapping[str, Any], period: float):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"control period must be positive, got {period!r}")
        self.nominal = nominal
        self.gains = dict(gains)
        self.h = float(period)
        self.events: list[ControllerEvent] = []
        self.held_torque: float | None = None
        self.reset_time: float | None = None
        self.last_u = 0.0
        self.saturated = False
        self._term_values: tuple[float, ...] = ()
        self._sat_on = False
        self.seed: float | None = None  # the held torque a "state" law seeds from, once
        self._transfer: list | None = None  # the offset's [t0 or None, held torque or d0]

    @classmethod
    def check_gains(cls, gains: dict) -> None:
        """Check relations between validated gains; raise GainError naming the parameter."""

    def reset(
        self,
        meas: ModuleMeasurement,
        ref: JointReference,
        t: float,
        held_torque: float | None = None,
    ) -> None:
        """
        Start or restart at time t (s) from the measured state ``meas`` and reference ``ref``.

        ``held_torque``: the motor torque (N m) held until now, where there is one (a restart
        after a loss); it is kept in :attr:`held_torque`, and the first command is made equal
        to it (the class's doc, "Bumpless restarts").
        """
        self.held_torque = held_torque
        self.reset_time = t
        self.last_u = 0.0
        self.saturated = False
        self._term_values = ()
        self._sat_on = False
        self.seed = self._transfer = None
        if held_torque is not None:
            held = float(held_torque)
            if self.bumpless == "state":
                self.seed = held
            else:
                self._transfer = [None, held]

    def step(self, meas: ModuleMeasurement, ref: JointReference, t: float) -> float:
        """Return the motor torque command (N m) of the control period starting at t (s)."""
        raise NotImplementedError

    @property
    def terms(self) -> dict[str, float]:
        """
        Return the last step's terms by name (errors in rad, rad/s; torques in N m), {} before one.

        A step keeps their values as a tuple; the dict is built only when asked for.
        """
        return dict(zip(self.TERM_NAMES, self._term_values))

    def limit(self, u: float, t: float) -> float:
        """
        Return u (N m) clipped to the nominal torque limit; a named event when it starts.

        After a restart with a held torque, an ``"offset"`` law's clipped command then gets the
        bumpless transfer's offset, and is clipped again (the class's doc).
        """
        lim = self.nominal.torque_limit
        self.saturated = abs(u) > lim
        if self.saturated and not self._sat_on:
            self.events.append(
                ControllerEvent(
                    t, "command_saturated", f"command {u:.4g} N m clipped to +-{lim:g} N m"
                )
            )
        self._sat_on = self.saturated
        u = clip(u, lim)
        if self._transfer is None:
            return u
        return clip(self._bumpless_offset(u, t), lim)  # the held torque, then the law

    def _bumpless_offset(self, u: float, t: float) -> float:
        """
        Return u plus the decaying offset of the bumpless transfer (N m).

        At the first step after the restart (time t0) the offset is the held torque minus the
        law's clipped command, so the command is the held torque; then it decays with
        :data:`BUMPLESS_TIME_S`, and ends once below 1e-12 N m.
        """
        tr = self._transfer
        if tr[0] is None:
            tr[0], tr[1] = t, tr[1] - u
            return u + tr[1]
        d = tr[1] * math.exp(-(t - tr[0]) / BUMPLESS_TIME_S)
        if abs(d) < 1e-12:
            self._transfer = None
        return u + d


def clip(u: float, lim: float) -> float:
    """Return u (N m) clipped to [-lim, lim]: min(lim, u), then max(-lim, u), as comparisons."""
    u = u if u < lim else lim  # the builtins min and max cost more here
    return u if u > -lim else -lim


def check_finite(meas: ModuleMeasurement, ref: JointReference, t: float) -> None:
    """Raise MeasurementError naming every non-finite input (one sum when all are finite)."""
    vals = (
        meas.q,
        meas.dq,
        meas.theta_m,
        meas.dtheta_m,
        ref.position,
        ref.velocity,
        ref.acceleration,
        t,
    )
    if math.isfinite(sum(vals)):  # all finite (a sum that overflows is checked one by one)
        return
    names = (
        "q",
        "dq",
        "theta_m",
        "dtheta_m",
        "ref.position",
        "ref.velocity",
        "ref.acceleration",
        "t",
    )
    bad = [n for n, v in zip(names, vals) if not math.isfinite(v)]
    if bad:
        raise MeasurementError(f"non-finite input: {', '.join(bad)}")


class LawFailure(Exception):
    """A law's step raised or returned no usable torque: ``kind`` names the event."""

    def __init__(self, law: str, problem: str):
        self.law, self.problem = law, problem
        super().__init__(f"law {law!r} failed: {problem}")


def checked_torque(law_name: str, u: Any) -> float:
    """
    Return the torque a step returned as a float, or raise LawFailure.

    A finite real number (float, int or a numpy scalar such as float32; not bool): anything else
    (NaN, inf, None, an array) is a failure of the law, named.
    """
    if u.__class__ is float and u - u == 0.0:  # the common case: a finite float
        return u
    if isinstance(u, bool) or not isinstance(u, numbers.Real):
        raise LawFailure(law_name, f"step returned {type(u).__name__} {u!r}, not a float (N m)")
    if not math.isfinite(u):
        raise LawFailure(law_name, f"step returned a non-finite torque {u!r}")
    return float(u)


def _shown(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return f"`{v}`" if isinstance(v, str) else f"{v:g}"


def parameter_table(laws: Mapping[str, type]) -> str:
    """
    Return the Markdown table of every law's declared parameters (docs/parameters.md).

    ``laws``: law name -> class. One row a parameter: its ROS name ``<law>.<name>``, unit,
    default, bounds and description.
    """
    lines = [
        "| parameter | unit | default | bounds | description |",
        "|---|---|---|---|---|",
    ]
    for name, cls in laws.items():
        for p in cls.PARAMETERS:
            lines.append(
                f"| `{name}.{p.name}` | {p.unit} | {_shown(p.default)} | {p.bounds_text()} | "
                f"{p.description} |"
            )
    return "\n".join(lines) + "\n"
