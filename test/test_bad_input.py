"""
Bad configuration and bad command-line input, through the real CLI.

Every case runs ``python -m reconfig_insmc.cli`` in a subprocess and expects exit code 2, exactly
one line on stderr, ``error: ...``, naming the problem (the file and the key for a configuration
error), and no traceback anywhere.

Each bad configuration is a copy of the shipped config_a.yaml + modules.yaml + controllers.yaml in
tmp_path with ONE change: either an edit of the loaded YAML (written back with yaml.safe_dump), or
a textual edit of the shipped file (for what a YAML mapping cannot express: syntax errors,
duplicate keys, binary content), or a change to the directory (a file removed). The control tests
at the top prove that the unedited copies are valid, so a failure below is the edit's.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from reconfig_insmc.core.config import config_dir

ARM, CAT, CTL = "config_a.yaml", "modules.yaml", "controllers.yaml"
CLI = [sys.executable, "-m", "reconfig_insmc.cli"]
ENV = {**os.environ, "MPLBACKEND": "Agg", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
ENV.setdefault("AMENT_PREFIX_PATH", sys.prefix)

# The commands that load a configuration ({cfg}: the edited config_a.yaml, {dir}: its directory).
VALIDATE = ("validate", "--config", "{cfg}")
SIMULATE = (
    "simulate",
    "--config",
    "{cfg}",
    "--controller",
    "insmc",
    "--duration",
    "0.01",
    "--out",
    "{dir}/out",
)


def _simulate(**flags: str) -> tuple[str, ...]:
    """SIMULATE with some flags replaced (``duration="-1"``)."""
    argv = list(SIMULATE)
    for flag, value in flags.items():
        argv[argv.index(f"--{flag}") + 1] = value
    return tuple(argv)


def _line_of(name: str, needle: str) -> int:
    """1-based line of the shipped file ``name`` that contains ``needle``."""
    lines = (config_dir() / name).read_text().splitlines()
    return next(i for i, s in enumerate(lines, 1) if needle in s)


# --------------------------------------------------------------------------- the variant
class Variant:
    """A copy of the shipped files in a directory; the edits of one case; then written back."""

    def __init__(self, d: Path):
        self.dir = d
        for name in (ARM, CAT, CTL):
            (d / name).write_bytes((config_dir() / name).read_bytes())
        self._docs: dict[str, Any] = {}
        self._orig: dict[str, Any] = {}

    def doc(self, name: str) -> Any:
        if name not in self._docs:
            self._docs[name] = yaml.safe_load((self.dir / name).read_text())
            self._orig[name] = copy.deepcopy(self._docs[name])
        return self._docs[name]

    def text(self, name: str, fn: Callable[[str], str | bytes]) -> None:
        old = (self.dir / name).read_text()
        new = fn(old)
        assert new != old, f"the edit of {name} changed nothing"
        (self.dir / name).write_bytes(new.encode() if isinstance(new, str) else new)

    def flush(self) -> None:
        for name, doc in self._docs.items():
            # "!=" is False for equal values; NaN != NaN makes a NaN edit count as a change
            assert doc != self._orig[name], f"the edit of {name} changed nothing"
            (self.dir / name).write_text(yaml.safe_dump(doc, sort_keys=False))


def _split(key: str) -> list:
    """``modules[1].mount.xyz_m`` -> ['modules', 1, 'mount', 'xyz_m']."""
    parts: list = []
    for p in key.split("."):
        name, *idx = p.replace("]", "").split("[")
        parts.append(name)
        parts += [int(i) for i in idx]
    return parts


def _parent(doc: Any, key: str) -> tuple[Any, Any]:
    *head, last = _split(key)
    for p in head:
        doc = doc[p]
    return doc, last


def set_(key: str, value: Any) -> Callable[[Any], None]:
    def edit(doc):
        parent, last = _parent(doc, key)
        parent[last] = value

    return edit


def drop(key: str) -> Callable[[Any], None]:
    def edit(doc):
        parent, last = _parent(doc, key)
        del parent[last]

    return edit


def rename(key: str, new: str) -> Callable[[Any], None]:
    """Rename a key in place, keeping the order of the mapping."""

    def edit(doc):
        parent, last = _parent(doc, key)
        items = [((new if k == last else k), v) for k, v in parent.items()]
        parent.clear()
        parent.update(items)

    return edit


def arm(fn):
    return lambda v: fn(v.doc(ARM))


def cat(fn):
    return lambda v: fn(v.doc(CAT))


def ctl(fn):
    return lambda v: fn(v.doc(CTL))


def replace(name: str, old: str, new: str):
    """Replace the first ``old`` by ``new`` in the shipped text of ``name``."""

    def edit(v):
        def fn(t: str) -> str:
            assert old in t, f"{old!r} is not in {name}"
            return t.replace(old, new, 1)

        v.text(name, fn)

    return edit


def overwrite(name: str, data: bytes):
    return lambda v: v.text(name, lambda _t: data)


def remove(name: str):
    return lambda v: (v.dir / name).unlink()


def touch(name: str):
    return lambda v: (v.dir / name).write_text("not a directory\n")


def nothing(_v):
    pass


# --------------------------------------------------------------------------- the table
class NotOneLine(AssertionError):
    """stderr is not exactly one line ``error: ...``."""


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    edit: Callable[[Variant], None]
    expect: tuple[str, ...]  # substrings of the error line; {dir} = the variant's directory
    xfail: tuple[str, type[BaseException]] | None = None  # (reason, the exception expected)


_INLINE_GAINS = yaml.safe_load((config_dir() / CTL).read_text())
_INLINE_GAINS["smc"]["gain_nm"] = -0.05
_L_OFFSET = _line_of(ARM, "offset_m: 0.42")
_L_NAME = _line_of(ARM, "name: A")
_L_KF0 = _line_of(CAT, "k_f0_nm_per_rad: 4.5e+4")

CASES = [
    # ---- missing required keys
    Case(
        "missing-top-level-key",
        VALIDATE,
        arm(drop("simulation")),
        (f"{ARM}: simulation: missing key",),
    ),
    Case(
        "missing-catalogue-reference",
        VALIDATE,
        arm(drop("catalogue")),
        (f"{ARM}: catalogue: missing key",),
    ),
    Case(
        "missing-module-key",
        VALIDATE,
        arm(drop("modules[1].mount")),
        (f"{ARM}: modules[1].mount: missing key",),
    ),
    Case(
        "missing-module-type-key",
        VALIDATE,
        cat(drop("module_types.hd17_elbow.gear_ratio")),
        (f"{CAT}: module_types.hd17_elbow.gear_ratio: missing key",),
    ),
    Case(
        "missing-constraint-key",
        VALIDATE,
        arm(drop("constraint.normal")),
        (f"{ARM}: constraint.normal: missing key",),
    ),
    Case(
        "missing-task-key",
        VALIDATE,
        arm(drop("task.centre_m")),
        (f"{ARM}: task.centre_m: missing key",),
    ),
    Case("missing-gain", VALIDATE, ctl(drop("insmc.k3")), (f"{CTL}: insmc.k3: missing key",)),
    # ---- wrong types and shapes
    Case(
        "string-for-number",
        VALIDATE,
        arm(set_("constraint.offset_m", "0.42 m")),
        (f"{ARM}: constraint.offset_m: must be a number, got '0.42 m'",),
    ),
    Case(
        "bool-for-number",
        VALIDATE,
        arm(set_("task.amplitude_m", True)),
        (f"{ARM}: task.amplitude_m: must be a number, got True",),
    ),
    Case(
        "number-for-list",
        VALIDATE,
        arm(set_("modules[0].mount.xyz_m", 0.0)),
        (f"{ARM}: modules[0].mount.xyz_m: must be a list of numbers, got 0.0",),
    ),
    Case(
        "string-for-mapping",
        VALIDATE,
        arm(set_("modules[0]", "joint1")),
        (f"{ARM}: modules[0]: must be a mapping, got str",),
    ),
    Case(
        "short-gravity",
        VALIDATE,
        arm(set_("gravity_m_s2", [0.0, -9.81])),
        (f"{ARM}: gravity_m_s2: must have 3 entries, got 2",),
    ),
    Case(
        "short-ik-guess",
        VALIDATE,
        arm(set_("task.elbow_guess_rad", [-1.2])),
        (f"{ARM}: task.elbow_guess_rad: must have 2 entries, got 1",),
    ),
    Case(
        "long-gain-list",
        VALIDATE,
        ctl(set_("insmc.rho_n", [0.004, 0.005, 0.003, 0.0, 0.0])),
        (f"{CTL}: insmc.rho_n: must have 4 entries, got 5",),
    ),
    Case(
        "empty-modules",
        VALIDATE,
        arm(set_("modules", [])),
        (f"{ARM}: modules: must be a non-empty list",),
    ),
    Case(
        "top-level-list",
        VALIDATE,
        overwrite(ARM, b"- name: A\n- catalogue: modules.yaml\n"),
        (f"{ARM}: <top level>: must be a mapping of keys, got list",),
    ),
    Case(
        "empty-file",
        VALIDATE,
        overwrite(ARM, b""),
        (f"{ARM}: <top level>: must be a mapping of keys, the file is empty",),
    ),
    # ---- vectors
    Case(
        "non-unit-axis",
        SIMULATE,
        cat(set_("module_types.hd17_elbow.axis", [0.0, 1.0, 1.0])),
        (f"{CAT}: module_types.hd17_elbow.axis: must be a unit vector, got norm 1.41421",),
    ),
    Case(
        "short-axis",
        VALIDATE,
        cat(set_("module_types.hd25_shoulder.axis", [0.0, 0.0, 0.9])),
        (f"{CAT}: module_types.hd25_shoulder.axis: must be a unit vector, got norm 0.9",),
    ),
    Case(
        "zero-axis",
        VALIDATE,
        cat(set_("module_types.hd17_elbow.axis", [0.0, 0.0, 0.0])),
        (f"{CAT}: module_types.hd17_elbow.axis: must be a unit vector, got norm 0",),
    ),
    Case(
        "non-unit-normal",
        VALIDATE,
        arm(set_("constraint.normal", [1.0, 1.0, 0.0])),
        (f"{ARM}: constraint.normal: must be a unit vector, got norm 1.41421",),
    ),
    Case(
        "zero-normal",
        VALIDATE,
        arm(set_("constraint.normal", [0.0, 0.0, 0.0])),
        (f"{ARM}: constraint.normal: must be a unit vector, got norm 0",),
    ),
    Case(
        "non-unit-direction",
        VALIDATE,
        arm(set_("task.direction", [0.0, 0.0, 2.0])),
        (f"{ARM}: task.direction: must be a unit vector, got norm 2",),
    ),
    # ---- names and types
    Case(
        "unknown-module-type",
        VALIDATE,
        arm(set_("modules[1].type", "hd99_wrist")),
        (f"{ARM}: modules[1].type: unknown module type 'hd99_wrist'", "hd17_elbow, hd25_shoulder"),
    ),
    Case(
        "duplicate-module-name",
        VALIDATE,
        arm(set_("modules[1].name", "joint1")),
        (f"{ARM}: modules: module names must be unique", "['joint1', 'joint1']"),
    ),
    Case(
        "unknown-constraint-type",
        VALIDATE,
        arm(set_("constraint.type", "cylinder")),
        (f"{ARM}: constraint.type: unknown constraint type 'cylinder'",),
    ),
    Case(
        "redundancy-rule-count",
        VALIDATE,
        arm(set_("task.redundancy", [{"weights": [1.0, 1.0], "value_rad": 0.0}])),
        (f"{ARM}: task.redundancy: 2 modules need 0 joint-space rule(s)",),
    ),
    Case(
        "duplicate-yaml-key",
        VALIDATE,
        replace(ARM, "  offset_m: 0.42\n", "  offset_m: 0.42\n  offset_m: 0.45\n"),
        (
            f"{ARM}: <file>: invalid YAML at line {_L_OFFSET + 1}",
            f"duplicate key 'offset_m' (first at line {_L_OFFSET})",
        ),
    ),
    # ---- unknown keys: a typo is rejected with a suggestion, not silently ignored
    Case(
        "unknown-top-level-key",
        VALIDATE,
        arm(rename("modules", "modlues")),
        (f"{ARM}: modlues: unknown key 'modlues'; did you mean 'modules'?",),
    ),
    Case(
        "unknown-optional-key",
        VALIDATE,
        arm(rename("constraint.ramp_s", "rmap_s")),
        (f"{ARM}: constraint.rmap_s: unknown key 'rmap_s'; did you mean 'ramp_s'?",),
    ),
    Case(
        "unknown-catalogue-key",
        VALIDATE,
        cat(rename("module_types.hd17_elbow.friction.f_theta_nm", "f_thta_nm")),
        (
            f"{CAT}: module_types.hd17_elbow.friction.f_thta_nm: unknown"
            f" key 'f_thta_nm'; did you mean 'f_theta_nm'?",
        ),
    ),
    Case(
        "unknown-gain-key",
        VALIDATE,
        ctl(rename("smc.gain_nm", "gain")),
        (f"{CTL}: smc.gain: unknown key 'gain'; did you mean 'gain_nm'?",),
    ),
    Case(
        "unknown-key-no-suggestion",
        VALIDATE,
        arm(set_("colour", "red")),
        (f"{ARM}: colour: unknown key 'colour'; expected one of name, catalogue,",),
    ),
    # ---- durations, periods, steps (configuration)
    Case(
        "negative-duration",
        SIMULATE,
        arm(set_("simulation.duration_s", -1.0)),
        (f"{ARM}: simulation.duration_s: must be positive, got -1",),
    ),
    Case(
        "zero-duration",
        VALIDATE,
        arm(set_("simulation.duration_s", 0.0)),
        (f"{ARM}: simulation.duration_s: must be positive, got 0",),
    ),
    Case(
        "duration-below-period",
        SIMULATE,
        arm(set_("simulation.duration_s", 0.0001)),
        (
            f"{ARM}: simulation.duration_s: must be at least one"
            f" control period (0.001 s), got 0.0001",
        ),
    ),
    Case(
        "zero-control-period",
        SIMULATE,
        arm(set_("simulation.control_period_s", 0.0)),
        (f"{ARM}: simulation.control_period_s: must be positive, got 0",),
    ),
    Case(
        "negative-plant-step",
        VALIDATE,
        arm(set_("simulation.plant_step_s", -0.0005)),
        (f"{ARM}: simulation.plant_step_s: must be positive, got -0.0005",),
    ),
    Case(
        "plant-step-not-dividing",
        SIMULATE,
        arm(set_("simulation.plant_step_s", 0.0003)),
        (
            f"{ARM}: simulation.plant_step_s: must divide"
            f" control_period_s (0.001) into a whole number of steps",
            "ratio 3.33333",
        ),
    ),
    Case(
        "plant-step-above-period",
        VALIDATE,
        arm(set_("simulation.plant_step_s", 0.002)),
        (f"{ARM}: simulation.plant_step_s: must divide control_period_s", "ratio 0.5"),
    ),
    # ---- durations (command line)
    Case(
        "flag-duration-negative",
        _simulate(duration="-1"),
        nothing,
        ("--duration", "must be a positive number, got '-1'"),
    ),
    Case(
        "flag-duration-zero",
        _simulate(duration="0"),
        nothing,
        ("--duration", "must be a positive number, got '0'"),
    ),
    Case(
        "flag-duration-nan",
        _simulate(duration="nan"),
        nothing,
        ("--duration", "must be a positive number, got 'nan'"),
    ),
    Case(
        "flag-duration-inf",
        _simulate(duration="inf"),
        nothing,
        ("--duration", "must be a positive number, got 'inf'"),
    ),
    Case(
        "flag-duration-text",
        _simulate(duration="ten"),
        nothing,
        ("--duration", "not a number: 'ten'"),
    ),
    Case(
        "flag-duration-below-period",
        _simulate(duration="1e-9"),
        nothing,
        ("shorter than one control period", "1e-09"),
    ),
    Case(
        "run-flag-duration-below-period",
        (
            "run",
            "--config",
            "{cfg}",
            "--controller",
            "insmc",
            "--duration",
            "1e-9",
            "--out",
            "{dir}/run",
        ),
        nothing,
        (f"{ARM}: simulation.duration_s:", "1e-09 s is shorter than one control period (0.001 s)"),
    ),
    # ---- files
    Case(
        "config-is-directory",
        ("validate", "--config", "{dir}"),
        nothing,
        ("{dir}: <file>: is a directory",),
    ),
    Case(
        "config-binary",
        VALIDATE,
        overwrite(ARM, b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR"),
        (f"{ARM}: <file>: not a UTF-8 text file: byte 0x89 at line 1",),
    ),
    Case(
        "config-nul-character",
        VALIDATE,
        replace(ARM, "name: A\n", "name: A\x00\n"),
        (f"{ARM}: <file>: invalid YAML at line {_L_NAME}: character #x0000 is not allowed",),
    ),
    Case(
        "config-missing",
        ("validate", "--config", "{dir}/nope.yaml"),
        nothing,
        ("{dir}/nope.yaml: <file>: file not found",),
    ),
    Case(
        "invalid-yaml",
        VALIDATE,
        replace(ARM, "  offset_m: 0.42\n", "  offset_m: 0.42: 1\n"),
        (
            f"{ARM}: <file>: invalid YAML at line {_L_OFFSET}, column",
            "mapping values are not allowed here",
        ),
    ),
    Case(
        "invalid-yaml-in-catalogue",
        VALIDATE,
        replace(CAT, "k_f0_nm_per_rad: 4.5e+4", "k_f0_nm_per_rad: [4.5e+4"),
        (f"{CAT}: <file>: invalid YAML at line {_L_KF0 + 1}",),
    ),
    Case(
        "catalogue-missing",
        VALIDATE,
        remove(CAT),
        (f"{ARM}: catalogue: file not found: {{dir}}/{CAT}",),
    ),
    Case(
        "controllers-missing",
        SIMULATE,
        remove(CTL),
        (f"{ARM}: controller: file not found: {{dir}}/{CTL}",),
    ),
    # ---- NaN, inf, overflow
    Case(
        "nan",
        VALIDATE,
        cat(set_("module_types.hd17_elbow.harmonic_drive.k_f0_nm_per_rad", float("nan"))),
        (
            f"{CAT}:"
            f" module_types.hd17_elbow.harmonic_drive.k_f0_nm_per_rad: must be finite, got nan",
        ),
    ),
    Case(
        "nan-plain-text",
        VALIDATE,
        replace(ARM, "offset_m: 0.42", "offset_m: nan"),
        (f"{ARM}: constraint.offset_m: must be finite, got nan",),
    ),
    Case(
        "inf",
        SIMULATE,
        arm(set_("constraint.baumgarte_alpha_per_s", float("inf"))),
        (f"{ARM}: constraint.baumgarte_alpha_per_s: must be finite, got inf",),
    ),
    Case(
        "minus-inf-gain",
        VALIDATE,
        ctl(set_("smc.lambda", float("-inf"))),
        (f"{CTL}: smc.lambda: must be finite, got -inf",),
    ),
    Case(
        "huge-integer",
        VALIDATE,
        replace(ARM, "offset_m: 0.42", "offset_m: 1" + "0" * 400),
        (f"{ARM}: constraint.offset_m: must be finite, got an integer of 401 digits",),
    ),
    # ---- gains and limits
    Case(
        "negative-gain",
        VALIDATE,
        ctl(set_("insmc.k1", -60.0)),
        (f"{CTL}: insmc.k1: must be positive, got -60",),
    ),
    Case(
        "negative-smc-gain",
        SIMULATE,
        ctl(set_("smc.gain_nm", -0.05)),
        (f"{CTL}: smc.gain_nm: must be non-negative, got -0.05",),
    ),
    Case(
        "negative-gain-in-list",
        VALIDATE,
        ctl(set_("insmc.adaptation_gain[1]", -1e-3)),
        (f"{CTL}: insmc.adaptation_gain[1]: must be non-negative, got -0.001",),
    ),
    Case(
        "negative-vgsta-gain",
        VALIDATE,
        ctl(set_("insmc.vgsta.kappa3", -1.0)),
        (f"{CTL}: insmc.vgsta.kappa3: must be positive, got -1",),
    ),
    Case(
        "k2-not-below-k1",
        VALIDATE,
        ctl(set_("insmc.k2", 60.0)),
        (f"{CTL}: insmc.k2: must be smaller than k1 (60)",),
    ),
    Case(
        "negative-gain-per-module-override",
        VALIDATE,
        arm(set_("modules[0].controller", {"insmc": {"k3": -1.0}})),
        (f"{ARM}: modules[0].controller.insmc.k3: must be non-negative, got -1",),
    ),
    Case(
        "negative-gain-inline",
        VALIDATE,
        arm(set_("controller", _INLINE_GAINS)),
        (f"{ARM}: controller.smc.gain_nm: must be non-negative, got -0.05",),
    ),
    Case(
        "zero-torque-limit",
        VALIDATE,
        cat(set_("module_types.hd25_shoulder.motor.torque_limit_nm", 0.0)),
        (f"{CAT}: module_types.hd25_shoulder.motor.torque_limit_nm: must be positive, got 0",),
    ),
    Case(
        "negative-nominal-torque-limit",
        VALIDATE,
        cat(set_("module_types.hd17_elbow.nominal.torque_limit_nm", -0.4)),
        (f"{CAT}: module_types.hd17_elbow.nominal.torque_limit_nm: must be positive, got -0.4",),
    ),
    # ---- other command-line input
    Case(
        "unknown-controller",
        _simulate(controller="lqr"),
        nothing,
        ("argument --controller: invalid choice: 'lqr'", "insmc", "smc"),
    ),
    Case(
        "run-out-is-a-file",
        (
            "run",
            "--config",
            "{cfg}",
            "--controller",
            "insmc",
            "--duration",
            "0.01",
            "--out",
            "{dir}/file",
        ),
        touch("file"),
        ("cannot create output directory {dir}/file", "File exists"),
    ),
    Case(
        "simulate-out-is-a-file",
        _simulate(out="{dir}/file"),
        touch("file"),
        ("cannot create output directory {dir}/file", "File exists"),
    ),
    Case(
        "plot-missing-file",
        ("plot", "{dir}/missing.mcap", "--out", "{dir}/plots"),
        nothing,
        ("no such recording: {dir}/missing.mcap",),
    ),
    Case(
        "plot-not-mcap",
        ("plot", "{cfg}", "--out", "{dir}/plots"),
        nothing,
        (f"{{dir}}/{ARM}: unreadable MCAP", "not a valid MCAP file"),
    ),
    Case(
        "plot-directory-without-mcap",
        ("plot", "{dir}", "--out", "{dir}/plots"),
        nothing,
        ("{dir}: expected exactly one .mcap file",),
    ),
]


def _run(argv: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        CLI + argv, check=False, capture_output=True, text=True, timeout=timeout, env=ENV
    )


def _fill(items, d: Path) -> list[str]:
    return [s.format(dir=d, cfg=d / ARM) for s in items]


# --------------------------------------------------------------------------- controls
def test_control_unedited_copy_validates(tmp_path):
    """The harness itself: a plain copy of the three files is valid."""
    Variant(tmp_path)
    r = _run(_fill(VALIDATE, tmp_path))
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and r.stdout.rstrip().endswith(": ok")


def test_control_rewritten_copy_validates_and_simulates(tmp_path):
    """Loading and re-dumping all three files (what every doc edit does) keeps them valid."""
    v = Variant(tmp_path)
    for name in (ARM, CAT, CTL):
        v.doc(name)
    for name, doc in v._docs.items():
        (tmp_path / name).write_text(yaml.safe_dump(doc, sort_keys=False))
    r = _run(_fill(VALIDATE, tmp_path))
    assert r.returncode == 0, r.stderr
    r = _run(_fill(SIMULATE, tmp_path))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and (tmp_path / "out" / "metrics.json").is_file()


def test_table_is_large_and_ids_unique():
    assert len(CASES) >= 20
    assert len({c.id for c in CASES}) == len(CASES)


# --------------------------------------------------------------------------- the table
def _param(c: Case):
    marks = (
        [pytest.mark.xfail(reason=c.xfail[0], raises=c.xfail[1], strict=True)] if c.xfail else []
    )
    return pytest.param(c, id=c.id, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_bad_input_gives_one_error_line_and_exit_2(tmp_path, case: Case):
    v = Variant(tmp_path)
    case.edit(v)
    v.flush()
    r = _run(_fill(case.argv, tmp_path))
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    assert r.returncode == 2, (r.returncode, r.stderr)
    for want in _fill(case.expect, tmp_path):
        assert want in r.stderr, f"{want!r} not in {r.stderr!r}"
    lines = r.stderr.splitlines()
    if len(lines) != 1 or not lines[0].startswith("error: "):
        raise NotOneLine(f"expected one line 'error: ...' on stderr, got:\n{r.stderr}")
