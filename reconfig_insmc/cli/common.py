"""
What the verbs of ``reconfig-insmc`` share.

The user-error class and exit code, the parser class, argument types (numbers, laws), and the
checks of an arm description, a duration, an output directory, a study's executor and the node
environment. Imported by every verb module and by ``main``, so it imports only the standard
library at its top: the few package modules the checks need are imported inside them, each with
its reason.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

#: exit code of a usage or configuration error
EXIT_USAGE = 2


class UserError(Exception):
    """An error of the user's input: printed without a traceback, exit code 2."""


class Parser(argparse.ArgumentParser):
    """argparse with errors in the package's format: one line ``error: ...``, exit 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def positive_float(text: str) -> float:
    """Argument type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def whole_number(low: int):
    """Return an argument type: a whole number >= ``low``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text!r}")
        return v

    return parse


def spread(text: str) -> float:
    """Argument type: a relative half-width F, 0 <= F < 1."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v < 1.0):
        raise argparse.ArgumentTypeError(f"must be >= 0 and < 1, got {text!r}")
    return v


def installed_laws() -> tuple[str, ...]:
    """Return the names of the installed laws (an argument error if the registry is broken)."""
    # the registry reads the entry points and imports numpy: only when a law is parsed
    from reconfig_insmc.core.registry import RegistryError, law_names

    try:
        return law_names()
    except RegistryError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def law(text: str) -> str:
    """Argument type: the name of an installed law."""
    names = installed_laws()
    if text not in names:
        raise argparse.ArgumentTypeError(
            f"invalid choice: {text!r} (choose from {', '.join(names)})"
        )
    return text


def laws(text: str) -> tuple[str, ...]:
    """Argument type: installed laws, comma-separated, each once."""
    named = tuple(x.strip() for x in text.split(","))
    for one in named:
        law(one)
    if len(set(named)) != len(named):
        raise argparse.ArgumentTypeError(f"a law is named twice in {text!r}")
    return named


def controllers_argument(p, text: str) -> None:
    """Add ``--controllers A,B,...`` (installed laws, default None: every one) to ``p``."""
    p.add_argument("--controllers", type=laws, default=None, metavar="A,B,...", help=text)


def progress_printer(label: str):
    """Return a progress callback ``show(t, total)`` that draws a bar on a terminal's stderr."""
    def show(t: float, total: float) -> None:
        if sys.stderr.isatty():
            width = 30
            done = int(width * min(t / total, 1.0))
            sys.stderr.write(
                f"\r{label} [{'#' * done}{'.' * (width - done)}] {t:6.2f}/{total:.2f} s sim"
            )
            sys.stderr.flush()

    return show


def load(config: str):
    """Return the arm description ``config`` (a, b, c3 or a path); UserError if it is bad."""
    # core.config imports numpy and yaml: not for --help, info, recover or replay
    from reconfig_insmc.core.config import ConfigError, load_arm_config
    from reconfig_insmc.core.registry import RegistryError

    try:
        return load_arm_config(config)
    except (ConfigError, RegistryError) as exc:
        raise UserError(str(exc)) from None


def writable_dir(path: str) -> Path:
    """Create the output directory ``path`` if needed and return it; UserError if it cannot."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory {out}: {exc.strerror}") from None
    if not out.is_dir():
        raise UserError(f"output path {out} is not a directory")
    return out


def duration(args, cfg) -> float:
    """Return ``--duration`` (s), or the configuration's, checked against one control period."""
    seconds = args.duration if args.duration is not None else cfg.simulation.duration
    if seconds < cfg.simulation.control_period:
        raise UserError(
            f"--duration {seconds:g} s is shorter than one control period of {cfg.path} "
            f"({cfg.simulation.control_period:g} s)"
        )
    return seconds


def study_executor(args) -> dict:
    """``--jobs`` / ``--scheduler`` as keyword arguments of a study; one of them at most."""
    if args.scheduler and args.jobs is not None:
        raise UserError("--jobs and --scheduler: give one of them (the cluster has its workers)")
    return {"jobs": args.jobs, "scheduler": args.scheduler}


def check_node_environment() -> None:
    """Raise UserError for an environment the node processes would refuse (timer slack)."""
    # ros.common imports rclpy: only the verbs that start nodes (run, replay) check this
    from reconfig_insmc.ros.common import timer_slack_from_env

    try:
        timer_slack_from_env()
    except ValueError as exc:
        raise UserError(str(exc)) from None


def print_summary(m: dict) -> None:
    """Print a run's metrics: per joint, the constraint, and the events."""
    print(f"configuration {m['config']}, {m['controller'].upper()}, {m['duration_s']:g} s:")
    for j in m["joints"]:
        print(
            f"  {j['name']}: RMS link error {j['rms_error_rad']:.3e} rad, "
            f"torque TV {j['torque_tv_nm_per_s']:.3f} N m/s"
        )
    c = m["constraint"]
    print(
        f"  constraint force RMS {c['force_rms_n']:.2f} N, "
        f"max violation {c['max_violation_m']:.2e} m"
    )
    for e in m["events"]:
        print(f"  event t={e['t']:.3f} s {e['kind']} ({e['module']}): {e['detail']}")
