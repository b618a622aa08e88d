"""
A module controller's ROS parameters: what the module node knows about itself.

The nominal model and the gains are flat ROS parameters (``nominal.k_f0_nm_per_rad``,
``<law>.<gain>``: ``insmc.k1``, ``pid.kp``, ...), the gains from each installed law's declared
:attr:`~reconfig_insmc.core.law.DecentralizedLaw.PARAMETERS`. :func:`module_parameters` builds
them from an arm description (the runner writes them to a ``--params-file``);
:func:`controller_from_parameters` turns them back into the law ``controller`` names. No ROS and
no YAML here, so the module node stays light.
"""

from __future__ import annotations

import math

from reconfig_insmc.core import registry
from reconfig_insmc.core.friction import FrictionParams
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams
from reconfig_insmc.core.law import GainError, NominalModel, Param

NOMINAL_KEYS = (
    "rotor_inertia_kgm2",
    "gear_ratio",
    "k_f0_nm_per_rad",
    "c_f_per_nm",
    "k_w0_nm_per_rad",
    "c_w_per_nm",
    "b_f_nms_per_rad",
    "f_c_nm",
    "f_s_nm",
    "f_tau_s2_per_rad2",
    "torque_limit_nm",
)


class ParameterError(ValueError):
    """
    A parameter is missing or invalid: the message names it.

    The package's one parameter error: a module's parameters here, and the nodes' own ROS
    parameters (``mcap_recorder``, ``mcap_player``, ``module_controller``), which report it in
    one line and exit 2.
    """


def law_parameters() -> dict[str, Param]:
    """
    Return every installed law's declared parameters by ROS name (``<law>.<name>``).

    Raises ParameterError if the laws cannot be listed or loaded (a name registered twice, a
    plug-in that does not import).
    """
    out = {}
    try:
        for law in registry.law_names():
            for p in registry.law_class(law).PARAMETERS:
                out[f"{law}.{p.name}"] = p
    except registry.RegistryError as exc:
        raise ParameterError(str(exc)) from None
    return out


def _ros_value(p: Param, v):
    if p.length:
        return [float(x) for x in v]
    return str(v) if p.choices else float(v)


def module_parameters(module, index: int, controller: str, control_period: float) -> dict:
    """
    Flat ROS parameters of one module (a :class:`config.ModuleSpec`).

    ``controller``: the run's law; the module's own ``law`` of the arm description wins. The
    gains of every installed law are written, so a recording holds them all.
    """
    n = module.nominal
    hd, fr = n.harmonic_drive, n.friction
    p = {
        "module": module.name,
        "type": module.type_name,
        "index": int(index),
        "controller": module.law_for(controller),
        "control_period_s": float(control_period),
        "mount.xyz_m": [float(x) for x in module.mount_xyz],
        "mount.rpy_rad": [float(x) for x in module.mount_rpy],
        "nominal.rotor_inertia_kgm2": n.rotor_inertia,
        "nominal.gear_ratio": n.gear_ratio,
        "nominal.k_f0_nm_per_rad": hd.k_f0,
        "nominal.c_f_per_nm": hd.c_f,
        "nominal.k_w0_nm_per_rad": hd.k_w0,
        "nominal.c_w_per_nm": hd.c_w,
        "nominal.b_f_nms_per_rad": fr.b_f,
        "nominal.f_c_nm": fr.f_c,
        "nominal.f_s_nm": fr.f_s,
        "nominal.f_tau_s2_per_rad2": fr.f_tau,
        "nominal.torque_limit_nm": n.torque_limit,
    }
    for law in registry.law_names():
        declared = {q.name: q for q in registry.law_class(law).PARAMETERS}
        for name, v in module.gains[law].items():
            p[f"{law}.{name}"] = _ros_value(declared[name], v)
    return p


def parameter_defaults() -> dict:
    """Every parameter the module node declares, with a placeholder of the right type."""
    d = {
        "module": "",
        "type": "",
        "index": -1,
        "controller": "insmc",
        "control_period_s": 0.001,
        "mount.xyz_m": [float("nan")] * 3,
        "mount.rpy_rad": [float("nan")] * 3,
        "announce": True,
    }
    for k in NOMINAL_KEYS:
        d[f"nominal.{k}"] = float("nan")
    for name, p in law_parameters().items():
        d[name] = p.ros_default()
    return d


def mounting(p: dict) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """
    Return the module's mounting in the previous flange frame: (xyz (m), rpy (rad)).

    From ``mount.xyz_m`` and ``mount.rpy_rad``. The simulator matches it against its arm
    descriptions.
    """
    out = []
    for key in ("mount.xyz_m", "mount.rpy_rad"):
        v = p.get(key)
        if not isinstance(v, (list, tuple)) or len(v) != 3:
            raise ParameterError(f"parameter {key!r} must be a list of 3 numbers (got {v!r})")
        out.append(tuple(_num({key: x}, key) for x in v))
    return out[0], out[1]  # type: ignore[return-value]


def _num(p: dict, key: str, positive: bool = False, nonneg: bool = False) -> float:
    v = p.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ParameterError(f"parameter {key!r} is missing or not a finite number (got {v!r})")
    v = float(v)
    if positive and v <= 0:
        raise ParameterError(f"parameter {key!r} must be positive (got {v:g})")
    if nonneg and v < 0:
        raise ParameterError(f"parameter {key!r} must be non-negative (got {v:g})")
    return v


def controller_from_parameters(p: dict):
    """Build the module's law (the installed law ``controller`` names) from its parameters."""
    kind = p.get("controller")
    try:
        names = registry.law_names()
    except registry.RegistryError as exc:
        raise ParameterError(str(exc)) from None
    if kind not in names:
        raise ParameterError(
            f"parameter 'controller' must be one of {', '.join(names)} (got {kind!r})"
        )
    gamma = _num(p, "nominal.gear_ratio", positive=True)
    nominal = NominalModel(
        rotor_inertia=_num(p, "nominal.rotor_inertia_kgm2", positive=True),
        gear_ratio=gamma,
        harmonic_drive=HarmonicDriveParams(
            k_f0=_num(p, "nominal.k_f0_nm_per_rad", positive=True),
            c_f=_num(p, "nominal.c_f_per_nm", positive=True),
            k_w0=_num(p, "nominal.k_w0_nm_per_rad", positive=True),
            c_w=_num(p, "nominal.c_w_per_nm", positive=True),
            gamma=gamma,
        ),
        friction=FrictionParams(
            b_f=_num(p, "nominal.b_f_nms_per_rad", nonneg=True),
            f_c=_num(p, "nominal.f_c_nm", nonneg=True),
            f_s=_num(p, "nominal.f_s_nm", nonneg=True),
            f_tau=_num(p, "nominal.f_tau_s2_per_rad2", nonneg=True),
        ),
        torque_limit=_num(p, "nominal.torque_limit_nm", positive=True),
    )
    period = _num(p, "control_period_s", positive=True)
    try:
        law = registry.law_class(kind)
    except registry.RegistryError as exc:
        raise ParameterError(str(exc)) from None
    given = {}
    for q in law.PARAMETERS:
        key = f"{kind}.{q.name}"
        v = p.get(key)
        if q.choices and v in ("", None) and q.absent is not None:
            v = q.absent  # a parameter file or recording from before the parameter existed
        if v is None:
            raise ParameterError(f"parameter {key!r} is missing")
        given[q.name] = v
    try:
        gains = registry.check_law_gains(kind, given)
    except GainError as exc:
        raise ParameterError(f"parameter '{kind}.{exc.key}' {exc.problem}") from None
    return registry.build_law(kind, nominal, gains, period)
