"""
Loading of arm descriptions (``config/*.yaml``): the description's types and its assembly.

An arm description names a module catalogue (true and nominal parameters per module type), the
ordered list of modules with their mounting, the end-effector constraint, the task and the
controller gains. :func:`load_arm_config` validates every value and raises :class:`ConfigError`
naming the file, the key and the problem. The keys and the checks of each value are the schema,
in :mod:`reconfig_insmc.core.config_schema`; this module keeps the public names (the
dataclasses, :func:`ramped_sine`, :class:`ConfigError`, :func:`inertia_problem`).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

from reconfig_insmc.core.config_schema import (
    check_inertia,
    ConfigError,
    friction_params,
    harmonic_drive_params,
    KEYS_ARM,
    KEYS_CATALOGUE,
    KEYS_CONSTRAINT,
    KEYS_EE,
    KEYS_LINK,
    KEYS_MODULE,
    KEYS_MOTOR,
    KEYS_MOUNT,
    KEYS_NOMINAL,
    KEYS_ROTOR,
    KEYS_RULE,
    KEYS_SIMULATION,
    KEYS_TASK,
    KEYS_TYPE,
    load_yaml,
    module_gains,
    Node,
)
from reconfig_insmc.core.config_schema import inertia_problem  # noqa: F401 (public API here)
from reconfig_insmc.core.friction import FrictionParams
from reconfig_insmc.core.harmonic_drive import HarmonicDriveParams
from reconfig_insmc.core.law import NominalModel

BUILTIN = {
    "a": "config_a.yaml",
    "b": "config_b.yaml",
    "c3": "config_c3.yaml",
    "c6": "config_c6.yaml",
}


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
    #: the validated gains of every installed law, by law name, then by dotted parameter name
    gains: dict = field(hash=False)
    #: the law this module runs whatever the run's choice (``modules[i].law``); "": the run's
    law: str = ""

    def law_for(self, run_law: str) -> str:
        """Return the law the module runs in a run of ``run_law``: its own, if it names one."""
        return self.law or run_law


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


# --------------------------------------------------------------------------- assembly
def _module(
    path: Path,
    entry: Node,
    types: dict,
    cat_path: Path,
    gains: dict,
    gains_key: str,
    type_override: dict | None = None,
) -> ModuleSpec:
    entry.known(KEYS_MODULE)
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
    t = Node(cat_path, types[type_name], f"module_types.{type_name}").known(KEYS_TYPE)
    mount = entry.node("mount").known(KEYS_MOUNT)
    gamma = t.float("gear_ratio", positive=True)
    link, rotor = t.node("link").known(KEYS_LINK), t.node("rotor").known(KEYS_ROTOR)
    inertia = link.floats("inertia_kgm2", 6)
    check_inertia(link, "inertia_kgm2", inertia)
    nom = t.node("nominal").known(KEYS_NOMINAL)
    nom_gamma = nom.float("gear_ratio", positive=True)
    nominal = NominalModel(
        rotor_inertia=nom.float("rotor_inertia_kgm2", positive=True),
        gear_ratio=nom_gamma,
        harmonic_drive=harmonic_drive_params(
            nom.node("harmonic_drive"), nom_gamma, with_ripple=False
        ),
        friction=friction_params(nom.node("friction"), true_model=False),
        torque_limit=nom.float("torque_limit_nm", positive=True),
    )
    # per module type (module_types.<type> of the gains), then per module (modules[i].controller)
    gains_by_law = module_gains(entry, gains, gains_key, path, type_name, tuple(map(str, types)))
    law = entry.raw("law", "")
    if law != "" and law not in gains_by_law:
        raise entry.err(
            "law", f"unknown controller {law!r}; installed: {', '.join(gains_by_law)}"
        )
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
        harmonic_drive=harmonic_drive_params(t.node("harmonic_drive"), gamma, with_ripple=True),
        friction=friction_params(t.node("friction"), true_model=True),
        torque_limit=t.node("motor").known(KEYS_MOTOR).float("torque_limit_nm", positive=True),
        nominal=nominal,
        gains=gains_by_law,
        law=law,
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
    top = Node(path, load_yaml(path)).known(KEYS_ARM)
    cat_path = (path.parent / top.str("catalogue")).resolve()
    cat = Node(cat_path, load_yaml(cat_path, (path, "catalogue"))).known(KEYS_CATALOGUE)
    types = cat.node("module_types").data
    gains_ref = top.raw("controller")
    if isinstance(gains_ref, str) and gains_ref:
        gpath = (path.parent / gains_ref).resolve()
        gains = dict(load_yaml(gpath, (path, "controller")))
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
            path, Node(path, m, f"modules[{i}]"), types, cat_path, gains, gains_key, module_types
        )
        for i, m in enumerate(mods_raw)
    )
    names = [m.name for m in modules]
    if len(set(names)) != len(names):
        raise top.err("modules", f"module names must be unique, got {names}")
    c = top.node("constraint").known(KEYS_CONSTRAINT)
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
    tk = top.node("task").known(KEYS_TASK)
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
        rn = Node(path, r, f"task.redundancy[{i}]").known(KEYS_RULE)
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
    s = top.node("simulation").known(KEYS_SIMULATION)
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
    ee = top.node("end_effector").known(KEYS_EE)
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
