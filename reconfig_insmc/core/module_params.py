"""
A module controller's ROS parameters: what the module node knows about itself.

The nominal model and the gains are flat ROS parameters (``nominal.k_f0_nm_per_rad``,
``insmc.k1``, ...). :func:`module_parameters` builds them from an arm description (the runner
writes them to a ``--params-file``); :func:`controller_from_parameters` turns them back into the
core's controller. No ROS and no YAML here, so the module node stays light.
"""

from __future__ import annotations

import math

from reconfig_insmc.core.controllers import (
    INITIALIZATIONS,
    INSMCGains,
    NominalModel,
    SMCGains,
    VGSTAGains,
    make_controller,
)
from reconfig_insmc.core.friction import FrictionParams
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams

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
INSMC_SCALARS = (
    "k1",
    "k2",
    "sigma1",
    "sigma2",
    "epsilon1",
    "k3",
    "epsilon_s",
    "uncertainty_bound_nm",
    "epsilon_boundary",
)
INSMC_VECTORS = ("rho_n", "epsilon_pn", "adaptation_gain")
#: ``insmc.initialization``: how the integral states start (docs/model.md, D13). A recording
#: made before this parameter existed announces none: its nodes ran the paper's z(0) = -e(0).
INSMC_INITIALIZATION = "insmc.initialization"
LEGACY_INITIALIZATION = "paper"
VGSTA_KEYS = ("rho_v", "epsilon2", "zeta1", "zeta2", "phi", "kappa3")


class ParameterError(ValueError):
    """
    A parameter is missing or invalid: the message names it.

    The package's one parameter error: a module's parameters here, and the nodes' own ROS
    parameters (``mcap_recorder``, ``mcap_player``, ``module_controller``), which report it in
    one line and exit 2.
    """


def module_parameters(module, index: int, controller: str, control_period: float) -> dict:
    """Flat ROS parameters of one module (a :class:`config.ModuleSpec`)."""
    n = module.nominal
    hd, fr = n.harmonic_drive, n.friction
    p = {
        "module": module.name,
        "type": module.type_name,
        "index": int(index),
        "controller": controller,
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
    g = module.insmc
    for k in INSMC_SCALARS:
        p[f"insmc.{k}"] = float(getattr(g, k))
    for k in INSMC_VECTORS:
        p[f"insmc.{k}"] = [float(x) for x in getattr(g, k)]
    for k in VGSTA_KEYS:
        p[f"insmc.vgsta.{k}"] = float(getattr(g.vgsta, k))
    p[INSMC_INITIALIZATION] = str(g.initialization)
    p["smc.lambda"] = float(module.smc.lam)
    p["smc.gain_nm"] = float(module.smc.gain_nm)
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
    for k in INSMC_SCALARS:
        d[f"insmc.{k}"] = float("nan")
    for k in INSMC_VECTORS:
        d[f"insmc.{k}"] = [float("nan")] * 4
    for k in VGSTA_KEYS:
        d[f"insmc.vgsta.{k}"] = float("nan")
    d[INSMC_INITIALIZATION] = ""  # empty: not given (LEGACY_INITIALIZATION)
    d["smc.lambda"] = float("nan")
    d["smc.gain_nm"] = float("nan")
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


def _vec4(p: dict, key: str, positive: bool = False) -> tuple[float, float, float, float]:
    v = p.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != 4:
        raise ParameterError(f"parameter {key!r} must be a list of 4 numbers (got {v!r})")
    out = tuple(_num({key: x}, key, positive=positive, nonneg=not positive) for x in v)
    return out  # type: ignore[return-value]


def controller_from_parameters(p: dict):
    """Build the module's controller (INSMC or SMC) from its flat parameters."""
    kind = p.get("controller")
    if kind not in ("insmc", "smc"):
        raise ParameterError(f"parameter 'controller' must be 'insmc' or 'smc' (got {kind!r})")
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
    if kind == "insmc":
        init = p.get(INSMC_INITIALIZATION) or LEGACY_INITIALIZATION
        if init not in INITIALIZATIONS:
            raise ParameterError(
                f"parameter {INSMC_INITIALIZATION!r} must be one of "
                f"{', '.join(INITIALIZATIONS)} (got {init!r})"
            )
        g = INSMCGains(
            **{k: _num(p, f"insmc.{k}", nonneg=True) for k in INSMC_SCALARS},
            rho_n=_vec4(p, "insmc.rho_n"),
            epsilon_pn=_vec4(p, "insmc.epsilon_pn", positive=True),
            adaptation_gain=_vec4(p, "insmc.adaptation_gain"),
            vgsta=VGSTAGains(**{k: _num(p, f"insmc.vgsta.{k}", nonneg=True) for k in VGSTA_KEYS}),
            initialization=init,
        )
        return make_controller("insmc", nominal, g, None, period)  # type: ignore[arg-type]
    s = SMCGains(
        lam=_num(p, "smc.lambda", positive=True), gain_nm=_num(p, "smc.gain_nm", nonneg=True)
    )
    return make_controller("smc", nominal, None, s, period)  # type: ignore[arg-type]
