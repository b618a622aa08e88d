"""
The schema of arm descriptions: the keys each mapping may have, and the validating reader.

:class:`Node` reads one YAML mapping and checks each value it is asked for (a number, finite,
positive, a unit vector, a list of given length), :func:`load_yaml` reads a file (UTF-8, valid
YAML, no key given twice), the ``KEYS_*`` tuples list the keys each mapping may have (any other
is an error), and the section readers build the drive, friction and gain parameters. Every
problem is a :class:`ConfigError` naming the file, the dotted key and the problem;
:mod:`reconfig_insmc.core.config` assembles the arm description from these.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

import yaml

from reconfig_insmc.core import registry
from reconfig_insmc.core.friction import FrictionParams
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams
from reconfig_insmc.core.law import GainError


class ConfigError(ValueError):
    """A bad arm description: the message names the file, the key and the problem."""

    def __init__(self, path: Path | str, key: str, problem: str):
        self.path, self.key, self.problem = str(path), key, problem
        super().__init__(f"{path}: {key}: {problem}")


# --------------------------------------------------------------------------- reading helpers
class Node:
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

    def known(self, names: tuple[str, ...]) -> Node:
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

    def node(self, name: str, default: Any = ...) -> "Node":
        v = self.raw(name, default)
        return Node(self.path, v, self._k(name))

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


def _check_float(n: Node, name: str, v: Any, positive: bool, nonneg: bool) -> float:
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


def load_yaml(path: Path, ref: tuple[Path, str] | None = None) -> dict:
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
    # numpy (via linalg) takes ~0.14 s, more than all else here; launch_plan, runner need not
    from reconfig_insmc.core.linalg import symmetric_eigenvalues_3x3

    ixx, iyy, izz, ixy, ixz, iyz = i6
    a, b, c = symmetric_eigenvalues_3x3([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if a <= 0.0:
        return f"inertia must be positive definite, smallest eigenvalue {a:.3g}"
    if c > a + b + 1e-12:
        return "inertia violates the triangle inequality (not a physical body)"
    return None


def check_inertia(n: Node, name: str, i6: tuple[float, ...]) -> None:
    """Raise the ConfigError of key ``name`` of ``n`` if ``i6`` is no physical inertia."""
    problem = inertia_problem(i6)
    if problem:
        raise n.err(name, problem)


# --------------------------------------------------------------------------- keys, sections
# The keys each mapping may have: anything else is an error (a misspelt optional key would
# otherwise silently keep its default).
KEYS_ARM = (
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
KEYS_MODULE = ("name", "type", "mount", "controller", "law")
KEYS_MOUNT = ("xyz_m", "rpy_rad")
KEYS_EE = ("xyz_m",)
KEYS_CONSTRAINT = (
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
KEYS_TASK = (
    "direction",
    "centre_m",
    "amplitude_m",
    "omega_rad_s",
    "phase_rad",
    "ramp_s",
    "redundancy",
    "elbow_guess_rad",
)
KEYS_RULE = ("weights", "value_rad")
KEYS_SIMULATION = ("control_period_s", "plant_step_s", "duration_s")
KEYS_CATALOGUE = ("module_types",)
KEYS_TYPE = (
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
KEYS_LINK = ("mass_kg", "com_m", "inertia_kgm2")
KEYS_ROTOR = ("mass_kg", "inertia_kgm2", "transverse_inertia_kgm2")
KEYS_HD = ("k_f0_nm_per_rad", "c_f_per_nm", "k_w0_nm_per_rad", "c_w_per_nm")
KEYS_HD_TRUE = KEYS_HD + ("kinematic_error_rad", "kinematic_error_phase_rad")
KEYS_FRICTION = ("b_f_nms_per_rad", "f_c_nm", "f_s_nm", "f_tau_s2_per_rad2")
KEYS_FRICTION_TRUE = KEYS_FRICTION + (
    "f_theta_nm",
    "f_theta_cycles_per_rev",
    "sign_velocity_rad_s",
)
KEYS_MOTOR = ("torque_limit_nm",)
KEYS_NOMINAL = (
    "rotor_inertia_kgm2",
    "gear_ratio",
    "harmonic_drive",
    "friction",
    "torque_limit_nm",
)


def harmonic_drive_params(n: Node, gamma: float, with_ripple: bool) -> HarmonicDriveParams:
    """Read a ``harmonic_drive`` section (the true one: ``with_ripple``, its kinematic error)."""
    n.known(KEYS_HD_TRUE if with_ripple else KEYS_HD)
    return HarmonicDriveParams(
        k_f0=n.float("k_f0_nm_per_rad", positive=True),
        c_f=n.float("c_f_per_nm", positive=True),
        k_w0=n.float("k_w0_nm_per_rad", positive=True),
        c_w=n.float("c_w_per_nm", positive=True),
        gamma=gamma,
        kinematic_error=n.float("kinematic_error_rad", nonneg=True) if with_ripple else 0.0,
        kinematic_error_phase=n.float("kinematic_error_phase_rad") if with_ripple else 0.0,
    )


def friction_params(n: Node, true_model: bool) -> FrictionParams:
    """Read a ``friction`` section (the true one: ``true_model``, with its position term)."""
    n.known(KEYS_FRICTION_TRUE if true_model else KEYS_FRICTION)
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


def _law_gains(n: Node, law: str, complete: bool) -> dict:
    """Return the validated gains of ``law`` in the mapping ``n`` (its section ``law``)."""
    given = n.node(law).data if n.has(law) else {}
    try:
        return registry.check_law_gains(law, given, complete)
    except GainError as exc:
        raise n.err(f"{law}.{exc.key}", exc.problem) from None


def _laws(n: Node) -> tuple[str, ...]:
    """Return the installed laws, after rejecting a section of ``n`` that names none of them."""
    names = registry.law_names()
    n.known(names)
    return names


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


def module_gains(
    entry: Node,
    gains: dict,
    gains_key: str,
    path: Path,
    type_name: str = "",
    known_types: tuple[str, ...] = (),
) -> dict:
    """
    Return the module's gains of every installed law: shared, ``module_types.<type>``, its own.

    ``module_types`` of the gains file sets gains per module type (for every arm that uses the
    type); a module's own ``controller:`` overrides come last. A law with a section in the
    shared gains must give all its parameters there; a law without one runs with its declared
    defaults, changed by the overrides. An error in an overridden value names where that value
    was set.
    """
    override = entry.node("controller").data if entry.has("controller") else {}
    gpath = Path(gains.get("__path__", path))
    base = {k: v for k, v in gains.items() if k not in ("__path__", "module_types")}
    per_type = Node(gpath, gains.get("module_types", {}), _dotted(gains_key, "module_types"))
    per_type.known(known_types)  # a misspelt type must not be ignored
    typed = {}
    if per_type.has(type_name):
        tn = per_type.node(type_name)
        _laws(tn)
        typed = tn.data
    if override:
        _laws(entry.node("controller"))
    # the shared gains are a complete set of their own (the fallback of a type without an
    # entry): a bad shared value is an error even where a type overrides it
    bn = Node(gpath, base, gains_key)
    names = _laws(bn)
    for law in names:
        if bn.has(law):
            _law_gains(bn, law, complete=True)
    g = _merge(_merge(base, typed), override)
    gn = Node(gpath, g, gains_key)
    out = {}
    for law in names:
        try:
            out[law] = _law_gains(gn, law, complete=bn.has(law))
        except ConfigError as exc:
            rel = exc.key[len(gains_key) + 1:] if gains_key else exc.key
            if _in_override(override, rel):
                raise entry.err(f"controller.{rel}", exc.problem) from None
            if _in_override(typed, rel):
                raise per_type.err(f"{type_name}.{rel}", exc.problem) from None
            raise
    return out


def _dotted(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name
