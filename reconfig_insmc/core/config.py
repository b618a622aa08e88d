"""
Loading and validation of arm descriptions (``config/*.yaml``).

An arm description names a module catalogue (true and nominal parameters per module type), the
ordered list of modules with their mounting, the end-effector constraint, the task and the
controller gains. :func:`load_arm_config` validates every value and raises :class:`ConfigError`
naming the file, the key and the problem.
"""

from __future__ import annotations

import difflib
import math
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from reconfig_insmc.core.controllers import (
    INITIALIZATIONS,
    INSMCGains,
    NominalModel,
    SMCGains,
    VGSTAGains,
)
from reconfig_insmc.core.friction import FrictionParams
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams
from reconfig_insmc.core.module_params import INSMC_SCALARS, INSMC_VECTORS

BUILTIN = {
    "a": "config_a.yaml",
    "b": "config_b.yaml",
    "c3": "config_c3.yaml",
    "c6": "config_c6.yaml",
}


class ConfigError(ValueError):
    """A bad arm description: the message names the file, the key and the problem."""

    def __init__(self, path: Path | str, key: str, problem: str):
        self.path, self.key, self.problem = str(path), key, problem
        super().__init__(f"{path}: {key}: {problem}")


def config_dir() -> Path:
    """
    Return the directory of the shipped configurations.

    In the source tree that is ``config/``; once installed (colcon or pip) it is
    ``<prefix>/share/reconfig_insmc/config``, found on ``AMENT_PREFIX_PATH`` as the ament index
    does (without importing it: the core imports no ROS package), or under ``sys.prefix``.
    """
    here = Path(__file__).resolve().parents[2] / "config"
    if (here / "modules.yaml").is_file():
        return here
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in [*prefixes, sys.prefix]:
        share = Path(prefix) / "share" / "reconfig_insmc" / "config"
        if (share / "modules.yaml").is_file():
            return share
    return Path(sys.prefix) / "share" / "reconfig_insmc" / "config"


def resolve_config_path(name_or_path: str) -> Path:
    """Map ``a``, ``b``, ``c3``, ``c6`` to the shipped files; anything else is a path."""
    key = str(name_or_path).lower()
    if key in BUILTIN:
        return config_dir() / BUILTIN[key]
    return Path(name_or_path)


# --------------------------------------------------------------------------- data model
def ramped_sine(
    t: float, centre: float, amplitude: float, omega: float, phase: float, ramp: float
) -> tuple[float, float, float]:
    """
    Return centre + w(t) amplitude (sin(omega t + phase) - sin(phase)), its rate, its acceleration.

    w(t) is the quintic smoothstep 10 r^3 - 15 r^4 + 6 r^5, r = t/ramp (w = 1 after ``ramp`` s), so
    the motion starts from rest at ``centre`` (docs/model.md, deviation D8). ramp = 0: no ramp.
    """
    if ramp > 0.0 and t < ramp:
        r = t / ramp
        w = r * r * r * (10.0 + r * (-15.0 + 6.0 * r))
        dw = 30.0 * r * r * (1.0 - r) * (1.0 - r) / ramp
        ddw = 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (ramp * ramp)
    else:
        w, dw, ddw = 1.0, 0.0, 0.0
    sn = math.sin(omega * t + phase)
    cs = math.cos(omega * t + phase)
    f = sn - math.sin(phase)
    df = omega * cs
    ddf = -omega * omega * sn
    a = amplitude
    return (centre + a * w * f, a * (dw * f + w * df), a * (ddw * f + 2.0 * dw * df + w * ddf))


@dataclass(frozen=True)
class ModuleSpec:
    """One joint module: its type's true parameters, its mounting and its controller's view."""

    name: str
    type_name: str
    mount_xyz: tuple[float, float, float]
    mount_rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    flange_xyz: tuple[float, float, float]
    link_mass: float
    link_com: tuple[float, float, float]
    link_inertia: tuple[float, float, float, float, float, float]
    rotor_mass: float
    rotor_inertia: float
    rotor_transverse_inertia: float
    gear_ratio: float
    harmonic_drive: HarmonicDriveParams
    friction: FrictionParams
    torque_limit: float
    nominal: NominalModel
    insmc: INSMCGains
    smc: SMCGains


@dataclass(frozen=True)
class PlaneConstraint:
    """phi(p, t) = n . p - (offset + amplitude sin(omega t + phase)) = 0 (m)."""

    normal: tuple[float, float, float]
    offset: float
    amplitude: float
    omega: float
    phase: float
    baumgarte_alpha: float
    baumgarte_beta: float
    ramp: float = 0.0

    def wall(self, t: float) -> tuple[float, float, float]:
        """Return the wall's offset d(t) (m), its rate (m/s) and its acceleration (m/s^2)."""
        return ramped_sine(t, self.offset, self.amplitude, self.omega, self.phase, self.ramp)


@dataclass(frozen=True)
class TaskSpec:
    """Desired end-effector path on the constraint, plus joint-space rules for redundancy."""

    direction: tuple[float, float, float]
    centre: float
    amplitude: float
    omega: float
    phase: float
    ik_guess: tuple[float, ...]
    redundancy: tuple[tuple[tuple[float, ...], float], ...] = ()
    ramp: float = 0.0

    def path(self, t: float) -> tuple[float, float, float]:
        """s_d(t) = u . p_d (m), its rate and acceleration."""
        return ramped_sine(t, self.centre, self.amplitude, self.omega, self.phase, self.ramp)


@dataclass(frozen=True)
class SimulationSpec:
    control_period: float
    plant_step: float
    duration: float

    @property
    def substeps(self) -> int:
        return int(round(self.control_period / self.plant_step))


@dataclass(frozen=True)
class ArmConfig:
    name: str
    path: str
    gravity: tuple[float, float, float]
    modules: tuple[ModuleSpec, ...]
    ee_xyz: tuple[float, float, float]
    constraint: PlaneConstraint
    task: TaskSpec
    simulation: SimulationSpec
    catalogue_path: str = ""
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def n(self) -> int:
        return len(self.modules)

    def with_duration(self, duration: float) -> "ArmConfig":
        if not (math.isfinite(duration) and duration > 0):
            raise ConfigError(
                self.path, "simulation.duration_s", f"must be a positive number, got {duration!r}"
            )
        if duration < self.simulation.control_period:
            raise ConfigError(
                self.path,
                "simulation.duration_s",
                f"a run of {duration:g} s is shorter than one "
                f"control period ({self.simulation.control_period:g} s)",
            )
        return replace(self, simulation=replace(self.simulation, duration=float(duration)))


# --------------------------------------------------------------------------- reading helpers
class _Node:
    """A mapping in a YAML file, with the dotted key path used in error messages."""

    def __init__(self, path: Path, data: Any, key: str = ""):
        self.path, self.key = path, key
        if not isinstance(data, dict):
            raise ConfigError(
                path, key or "<top level>", f"must be a mapping, got {type(data).__name__}"
            )
        self.data = data

    def _k(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def err(self, name: str, problem: str) -> ConfigError:
        return ConfigError(self.path, self._k(name), problem)

    def known(self, names: tuple[str, ...]) -> _Node:
        """Reject keys other than ``names`` (a typo must not silently fall back to a default)."""
        for k in self.data:
            if k not in names:
                close = difflib.get_close_matches(str(k), names, n=1, cutoff=0.6)
                hint = (
                    f"did you mean {close[0]!r}?"
                    if close
                    else f"expected one of {', '.join(names)}"
                )
                raise self.err(str(k), f"unknown key {k!r}; {hint}")
        return self

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ...):
        if name not in self.data:
            if default is ...:
                raise self.err(name, "missing key")
            return default
        return self.data[name]

    def node(self, name: str, default: Any = ...) -> "_Node":
        v = self.raw(name, default)
        return _Node(self.path, v, self._k(name))

    def str(self, name: str, default: Any = ...) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str) or not v:
            raise self.err(name, f"must be a non-empty string, got {v!r}")
        return v

    def float(
        self, name: str, default: Any = ..., *, positive: bool = False, nonneg: bool = False
    ) -> float:
        v = self.raw(name, default)
        return _check_float(self, name, v, positive, nonneg)

    def floats(
        self,
        name: str,
        length: int | None = None,
        default: Any = ...,
        *,
        nonneg: bool = False,
        positive: bool = False,
    ) -> tuple[float, ...]:
        v = self.raw(name, default)
        if not isinstance(v, (list, tuple)):
            raise self.err(name, f"must be a list of numbers, got {v!r}")
        if length is not None and len(v) != length:
            raise self.err(name, f"must have {length} entries, got {len(v)}")
        return tuple(
            _check_float(self, f"{name}[{i}]", x, positive, nonneg) for i, x in enumerate(v)
        )

    def unit3(self, name: str) -> tuple[float, float, float]:
        v = self.floats(name, 3)
        norm = math.sqrt(sum(x * x for x in v))
        if abs(norm - 1.0) > 1e-9:
            raise self.err(name, f"must be a unit vector, got norm {norm:.6g}")
        return v  # type: ignore[return-value]


def _check_float(n: _Node, name: str, v: Any, positive: bool, nonneg: bool) -> float:
    if isinstance(v, str):
        # PyYAML (YAML 1.1) reads exponents without a sign, like 1.3e4, as strings
        try:
            v = float(v)
        except ValueError:
            raise n.err(name, f"must be a number, got {v!r}") from None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise n.err(name, f"must be a number, got {v!r}")
    try:
        x = float(v)
    except OverflowError:
        raise n.err(name, f"must be finite, got an integer of {len(str(v))} digits") from None
    if not math.isfinite(x):
        raise n.err(name, f"must be finite, got {v!r}")
    if positive and not x > 0.0:
        raise n.err(name, f"must be positive, got {x:g}")
    if nonneg and x < 0.0:
        raise n.err(name, f"must be non-negative, got {x:g}")
    return x


class _Loader(yaml.SafeLoader):
    """yaml.SafeLoader that rejects a key given twice in one mapping (PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _value in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # unhashable: the base class reports it
                    continue
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"duplicate key {key!r} (first at line {first.line + 1})",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep)


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def _load_yaml(path: Path, ref: tuple[Path, str] | None = None) -> dict:
    """Read the mapping in ``path``; ``ref``: the (file, key) naming ``path`` if it is missing."""

    def unreadable(problem: str) -> ConfigError:
        if ref is not None:
            return ConfigError(ref[0], ref[1], f"{problem}: {path}")
        return ConfigError(path, "<file>", problem)

    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise unreadable("file not found") from None
    except IsADirectoryError:
        raise unreadable("is a directory, not a file") from None
    except OSError as exc:
        raise unreadable(f"cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            path,
            "<file>",
            f"not a UTF-8 text file: byte 0x{raw[exc.start]:02x} at line {line} "
            f"(offset {exc.start}) is not valid UTF-8",
        ) from None
    try:
        data = yaml.load(text, Loader=_Loader)  # a SafeLoader
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        code = exc.character if isinstance(exc.character, int) else ord(exc.character)
        raise ConfigError(
            path,
            "<file>",
            f"invalid YAML at line {line}: character #x{code:04x} is not " "allowed in YAML",
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or exc
        raise ConfigError(path, "<file>", f"invalid YAML{where}: {_one_line(problem)}") from None
    if not isinstance(data, dict):
        what = "the file is empty" if data is None else f"got {type(data).__name__}"
        raise ConfigError(path, "<top level>", f"must be a mapping of keys, {what}")
    return data


def inertia_problem(i6: tuple[float, ...]) -> str | None:
    """
    Return what makes a rigid body's inertia (ixx, iyy, izz, ixy, ixz, iyz) unphysical, or None.

    It must be positive definite, and its principal moments must meet the triangle inequality
    (each at most the sum of the other two, to 1e-12 kg m^2). The eigenvalues in closed form
    (:func:`linalg.symmetric_eigenvalues_3x3`), so a decision never depends on LAPACK's kernel.
    """
    from reconfig_insmc.core.linalg import symmetric_eigenvalues_3x3

    ixx, iyy, izz, ixy, ixz, iyz = i6
    a, b, c = symmetric_eigenvalues_3x3([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if a <= 0.0:
        return f"inertia must be positive definite, smallest eigenvalue {a:.3g}"
    if c > a + b + 1e-12:
        return "inertia violates the triangle inequality (not a physical body)"
    return None


def _inertia_positive(n: _Node, name: str, i6: tuple[float, ...]) -> None:
    problem = inertia_problem(i6)
    if problem:
        raise n.err(name, problem)


# --------------------------------------------------------------------------- parsing
# The keys each mapping may have: anything else is an error (a misspelt optional key would
# otherwise silently keep its default).
_KEYS_ARM = (
    "name",
    "catalogue",
    "gravity_m_s2",
    "modules",
    "end_effector",
    "constraint",
    "task",
    "simulation",
    "controller",
)
_KEYS_MODULE = ("name", "type", "mount", "controller")
_KEYS_MOUNT = ("xyz_m", "rpy_rad")
_KEYS_EE = ("xyz_m",)
_KEYS_CONSTRAINT = (
    "type",
    "normal",
    "offset_m",
    "amplitude_m",
    "omega_rad_s",
    "phase_rad",
    "baumgarte_alpha_per_s",
    "baumgarte_beta_per_s",
    "ramp_s",
)
_KEYS_TASK = (
    "direction",
    "centre_m",
    "amplitude_m",
    "omega_rad_s",
    "phase_rad",
    "ramp_s",
    "redundancy",
    "elbow_guess_rad",
)
_KEYS_RULE = ("weights", "value_rad")
_KEYS_SIMULATION = ("control_period_s", "plant_step_s", "duration_s")
_KEYS_CATALOGUE = ("module_types",)
_KEYS_TYPE = (
    "description",
    "axis",
    "flange_xyz_m",
    "link",
    "rotor",
    "gear_ratio",
    "harmonic_drive",
    "friction",
    "motor",
    "nominal",
)
_KEYS_LINK = ("mass_kg", "com_m", "inertia_kgm2")
_KEYS_ROTOR = ("mass_kg", "inertia_kgm2", "transverse_inertia_kgm2")
_KEYS_HD = ("k_f0_nm_per_rad", "c_f_per_nm", "k_w0_nm_per_rad", "c_w_per_nm")
_KEYS_HD_TRUE = _KEYS_HD + ("kinematic_error_rad", "kinematic_error_phase_rad")
_KEYS_FRICTION = ("b_f_nms_per_rad", "f_c_nm", "f_s_nm", "f_tau_s2_per_rad2")
_KEYS_FRICTION_TRUE = _KEYS_FRICTION + (
    "f_theta_nm",
    "f_theta_cycles_per_rev",
    "sign_velocity_rad_s",
)
_KEYS_MOTOR = ("torque_limit_nm",)
_KEYS_NOMINAL = (
    "rotor_inertia_kgm2",
    "gear_ratio",
    "harmonic_drive",
    "friction",
    "torque_limit_nm",
)
_KEYS_GAINS = ("insmc", "smc", "module_types")
_KEYS_INSMC = (*INSMC_SCALARS, *INSMC_VECTORS, "vgsta", "initialization")
_KEYS_VGSTA = ("rho_v", "epsilon2", "zeta1", "zeta2", "phi", "kappa3")
_KEYS_SMC = ("lambda", "gain_nm")


def _hd(n: _Node, gamma: float, with_ripple: bool) -> HarmonicDriveParams:
    n.known(_KEYS_HD_TRUE if with_ripple else _KEYS_HD)
    return HarmonicDriveParams(
        k_f0=n.float("k_f0_nm_per_rad", positive=True),
        c_f=n.float("c_f_per_nm", positive=True),
        k_w0=n.float("k_w0_nm_per_rad", positive=True),
        c_w=n.float("c_w_per_nm", positive=True),
        gamma=gamma,
        kinematic_error=n.float("kinematic_error_rad", nonneg=True) if with_ripple else 0.0,
        kinematic_error_phase=n.float("kinematic_error_phase_rad") if with_ripple else 0.0,
    )


def _friction(n: _Node, true_model: bool) -> FrictionParams:
    n.known(_KEYS_FRICTION_TRUE if true_model else _KEYS_FRICTION)
    common = dict(
        b_f=n.float("b_f_nms_per_rad", nonneg=True),
        f_c=n.float("f_c_nm", nonneg=True),
        f_s=n.float("f_s_nm", nonneg=True),
        f_tau=n.float("f_tau_s2_per_rad2", nonneg=True),
    )
    if not true_model:
        return FrictionParams(**common)
    return FrictionParams(
        **common,
        f_theta=n.float("f_theta_nm", nonneg=True),
        f_theta_cycles=n.float("f_theta_cycles_per_rev", nonneg=True),
        sign_velocity=n.float("sign_velocity_rad_s", positive=True),
    )


def _insmc(n: _Node) -> INSMCGains:
    n.known(_KEYS_INSMC)
    v = n.node("vgsta").known(_KEYS_VGSTA)
    g = INSMCGains(
        k1=n.float("k1", positive=True),
        k2=n.float("k2", nonneg=True),
        sigma1=n.float("sigma1", positive=True),
        sigma2=n.float("sigma2", nonneg=True),
        epsilon1=n.float("epsilon1", positive=True),
        k3=n.float("k3", nonneg=True),
        epsilon_s=n.float("epsilon_s", positive=True),
        uncertainty_bound_nm=n.float("uncertainty_bound_nm", nonneg=True),
        rho_n=n.floats("rho_n", 4, nonneg=True),  # type: ignore[arg-type]
        epsilon_boundary=n.float("epsilon_boundary", positive=True),
        epsilon_pn=n.floats("epsilon_pn", 4, positive=True),  # type: ignore[arg-type]
        adaptation_gain=n.floats("adaptation_gain", 4, nonneg=True),  # type: ignore[arg-type]
        vgsta=VGSTAGains(
            rho_v=v.float("rho_v", positive=True),
            epsilon2=v.float("epsilon2", positive=True),
            zeta1=v.float("zeta1", nonneg=True),
            zeta2=v.float("zeta2", nonneg=True),
            phi=v.float("phi", positive=True),
            kappa3=v.float("kappa3", positive=True),
        ),
        initialization=n.str("initialization", "converging"),
    )
    if g.initialization not in INITIALIZATIONS:
        raise n.err(
            "initialization",
            f"must be one of {', '.join(INITIALIZATIONS)}, got {g.initialization!r}",
        )
    if g.k2 >= g.k1:
        raise n.err(
            "k2", f"must be smaller than k1 ({g.k1:g}): k1 - k2 sets the tracking bandwidth"
        )
    return g


def _smc(n: _Node) -> SMCGains:
    n.known(_KEYS_SMC)
    return SMCGains(lam=n.float("lambda", positive=True), gain_nm=n.float("gain_nm", nonneg=True))


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for k, v in override.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _in_override(override: dict, key: str) -> bool:
    """Whether the dotted gain ``key`` (``insmc.rho_n[2]``) is set by a module's own override."""
    d: Any = override
    for part in key.split("."):
        part = part.split("[", 1)[0]
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


def _gains(
    entry: _Node,
    gains: dict,
    gains_key: str,
    path: Path,
    type_name: str = "",
    known_types: tuple[str, ...] = (),
) -> tuple[INSMCGains, SMCGains]:
    """
    Return the module's gains: the shared ones, then ``module_types.<type>``, then its own.

    ``module_types`` of the gains file sets gains per module type (for every arm that uses the
    type); a module's own ``controller:`` overrides come last. An error in an overridden value
    names where that value was set.
    """
    override = entry.node("controller").data if entry.has("controller") else {}
    gpath = Path(gains.get("__path__", path))
    base = {k: v for k, v in gains.items() if k not in ("__path__", "module_types")}
    per_type = _Node(gpath, gains.get("module_types", {}), _dotted(gains_key, "module_types"))
    per_type.known(known_types)  # a misspelt type must not be ignored
    typed = per_type.node(type_name).known(_KEYS_GAINS[:2]).data if per_type.has(type_name) else {}
    # the shared gains are a complete set of their own (the fallback of a type without an
    # entry): a bad shared value is an error even where a type overrides it
    bn = _Node(gpath, base, gains_key).known(_KEYS_GAINS[:2])
    _insmc(bn.node("insmc")), _smc(bn.node("smc"))
    g = _merge(_merge(base, typed), override)
    gn = _Node(gpath, g, gains_key)
    try:
        gn.known(_KEYS_GAINS[:2])
        return _insmc(gn.node("insmc")), _smc(gn.node("smc"))
    except ConfigError as exc:
        rel = exc.key[len(gains_key) + 1:] if gains_key else exc.key
        if _in_override(override, rel):
            raise entry.err(f"controller.{rel}", exc.problem) from None
        if _in_override(typed, rel):
            raise per_type.err(f"{type_name}.{rel}", exc.problem) from None
        raise


def _dotted(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _module(
    path: Path,
    entry: _Node,
    types: dict,
    cat_path: Path,
    gains: dict,
    gains_key: str,
    type_override: dict | None = None,
) -> ModuleSpec:
    entry.known(_KEYS_MODULE)
    name = entry.str("name")
    type_name = entry.str("type")
    if type_override and name in type_override:
        type_name = type_override[name]
    if type_name not in types:
        raise entry.err(
            "type",
            f"unknown module type {type_name!r}; the catalogue {cat_path} has "
            f"{', '.join(sorted(map(str, types))) or 'none'}",
        )
    t = _Node(cat_path, types[type_name], f"module_types.{type_name}").known(_KEYS_TYPE)
    mount = entry.node("mount").known(_KEYS_MOUNT)
    gamma = t.float("gear_ratio", positive=True)
    link, rotor = t.node("link").known(_KEYS_LINK), t.node("rotor").known(_KEYS_ROTOR)
    inertia = link.floats("inertia_kgm2", 6)
    _inertia_positive(link, "inertia_kgm2", inertia)
    nom = t.node("nominal").known(_KEYS_NOMINAL)
    nom_gamma = nom.float("gear_ratio", positive=True)
    nominal = NominalModel(
        rotor_inertia=nom.float("rotor_inertia_kgm2", positive=True),
        gear_ratio=nom_gamma,
        harmonic_drive=_hd(nom.node("harmonic_drive"), nom_gamma, with_ripple=False),
        friction=_friction(nom.node("friction"), true_model=False),
        torque_limit=nom.float("torque_limit_nm", positive=True),
    )
    # per module type (module_types.<type> of the gains), then per module (modules[i].controller)
    insmc, smc = _gains(entry, gains, gains_key, path, type_name, tuple(map(str, types)))
    return ModuleSpec(
        name=name,
        type_name=type_name,
        mount_xyz=mount.floats("xyz_m", 3),
        mount_rpy=mount.floats("rpy_rad", 3),  # type: ignore[arg-type]
        axis=t.unit3("axis"),
        flange_xyz=t.floats("flange_xyz_m", 3),  # type: ignore[arg-type]
        link_mass=link.float("mass_kg", positive=True),
        link_com=link.floats("com_m", 3),  # type: ignore[arg-type]
        link_inertia=inertia,  # type: ignore[arg-type]
        rotor_mass=rotor.float("mass_kg", positive=True),
        rotor_inertia=rotor.float("inertia_kgm2", positive=True),
        rotor_transverse_inertia=rotor.float("transverse_inertia_kgm2", positive=True),
        gear_ratio=gamma,
        harmonic_drive=_hd(t.node("harmonic_drive"), gamma, with_ripple=True),
        friction=_friction(t.node("friction"), true_model=True),
        torque_limit=t.node("motor").known(_KEYS_MOTOR).float("torque_limit_nm", positive=True),
        nominal=nominal,
        insmc=insmc,
        smc=smc,
    )


def load_arm_config(
    name_or_path: str | Path, module_types: dict[str, str] | None = None
) -> ArmConfig:
    """
    Load and validate an arm description (``a``, ``b``, ``c3``, ``c6`` or a path).

    Raises ConfigError.

    ``module_types`` maps module names to catalogue types that replace the description's own
    (the simulator assembles the arm from the module types that the running modules announce).
    """
    path = resolve_config_path(str(name_or_path))
    top = _Node(path, _load_yaml(path)).known(_KEYS_ARM)
    cat_path = (path.parent / top.str("catalogue")).resolve()
    cat = _Node(cat_path, _load_yaml(cat_path, (path, "catalogue"))).known(_KEYS_CATALOGUE)
    types = cat.node("module_types").data
    gains_ref = top.raw("controller")
    if isinstance(gains_ref, str) and gains_ref:
        gpath = (path.parent / gains_ref).resolve()
        gains = dict(_load_yaml(gpath, (path, "controller")))
        gains["__path__"] = str(gpath)
        gains_key = ""
    elif isinstance(gains_ref, dict):
        gains, gains_key = dict(gains_ref), "controller"  # inline: errors name controller.insmc...
    else:
        raise top.err("controller", "must be a file name or a mapping of gains")
    mods_raw = top.raw("modules")
    if not isinstance(mods_raw, list) or not mods_raw:
        raise top.err("modules", "must be a non-empty list of modules")
    modules = tuple(
        _module(
            path, _Node(path, m, f"modules[{i}]"), types, cat_path, gains, gains_key, module_types
        )
        for i, m in enumerate(mods_raw)
    )
    names = [m.name for m in modules]
    if len(set(names)) != len(names):
        raise top.err("modules", f"module names must be unique, got {names}")
    c = top.node("constraint").known(_KEYS_CONSTRAINT)
    if c.str("type") != "moving_plane":
        raise c.err("type", f"unknown constraint type {c.raw('type')!r}; supported: moving_plane")
    constraint = PlaneConstraint(
        normal=c.unit3("normal"),
        offset=c.float("offset_m"),
        amplitude=c.float("amplitude_m", nonneg=True),
        omega=c.float("omega_rad_s", nonneg=True),
        phase=c.float("phase_rad", 0.0),
        baumgarte_alpha=c.float("baumgarte_alpha_per_s", positive=True),
        baumgarte_beta=c.float("baumgarte_beta_per_s", positive=True),
        ramp=c.float("ramp_s", 0.0, nonneg=True),
    )
    tk = top.node("task").known(_KEYS_TASK)
    direction = tk.unit3("direction")
    if abs(sum(a * b for a, b in zip(direction, constraint.normal))) > 1e-9:
        raise tk.err(
            "direction",
            "must be perpendicular to constraint.normal (the path lies on the constraint)",
        )
    n = len(modules)
    red_raw = tk.raw("redundancy", [])
    if not isinstance(red_raw, list):
        raise tk.err("redundancy", "must be a list of {weights, value_rad}")
    redundancy = []
    for i, r in enumerate(red_raw):
        rn = _Node(path, r, f"task.redundancy[{i}]").known(_KEYS_RULE)
        redundancy.append((rn.floats("weights", n), rn.float("value_rad")))
    if 2 + len(redundancy) != n:
        raise tk.err(
            "redundancy",
            f"{n} modules need {n - 2} joint-space rule(s) besides the constraint "
            f"and the path, got {len(redundancy)}",
        )
    task = TaskSpec(
        direction=direction,
        centre=tk.float("centre_m"),
        amplitude=tk.float("amplitude_m", nonneg=True),
        omega=tk.float("omega_rad_s", nonneg=True),
        phase=tk.float("phase_rad", 0.0),
        ik_guess=tk.floats("elbow_guess_rad", n),
        redundancy=tuple(redundancy),
        ramp=tk.float("ramp_s", 0.0, nonneg=True),
    )
    s = top.node("simulation").known(_KEYS_SIMULATION)
    sim = SimulationSpec(
        control_period=s.float("control_period_s", positive=True),
        plant_step=s.float("plant_step_s", positive=True),
        duration=s.float("duration_s", positive=True),
    )
    ratio = sim.control_period / sim.plant_step
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise s.err(
            "plant_step_s",
            f"must divide control_period_s ({sim.control_period:g}) into a whole number "
            f"of steps, got ratio {ratio:.6g}",
        )
    if sim.duration < sim.control_period:
        raise s.err(
            "duration_s",
            f"must be at least one control period ({sim.control_period:g} s), "
            f"got {sim.duration:g}",
        )
    ee = top.node("end_effector").known(_KEYS_EE)
    return ArmConfig(
        name=top.str("name"),
        path=str(path),
        gravity=top.floats("gravity_m_s2", 3),  # type: ignore[arg-type]
        modules=modules,
        ee_xyz=ee.floats("xyz_m", 3),
        constraint=constraint,  # type: ignore[arg-type]
        task=task,
        simulation=sim,
        catalogue_path=str(cat_path),
    )
