"""
``reconfig-insmc``: the command-line entry point.

:func:`main` assembles the parser from the verb modules, one per group of verbs, and loads only
the module of the verb it runs (as ros2cli loads ros2bag's verbs, on demand): :mod:`.run`
(``simulate``, ``run``), :mod:`.report`, :mod:`.studies` (``smc-sweep``, ``montecarlo``,
``sweep``, ``compare``), :mod:`.arm` (``validate``, ``urdf``, ``controllers``),
:mod:`.recordings` (``plot``, ``info``, ``recover``) and :mod:`.replay`. A verb module declares
the arguments of its verb ``v`` in ``add_v(parser)`` and sets the command to run; :mod:`.common`
holds what the verbs share.

User errors print one line ``error: ...`` on stderr, without a traceback, and exit 2; Ctrl-C
exits 130, what was recorded kept. Each verb's other exit codes are in its command's docstring
and in docs/outputs.md ("Exit codes and faults").
"""

from __future__ import annotations

import importlib
import sys

from reconfig_insmc.cli.common import EXIT_USAGE, Parser, UserError

__all__ = ["build_parser", "main", "run_exit_code"]

#: verb: (the module that declares and runs it, its line in ``--help``), in the order of --help
VERBS = {
    "simulate": ("run", "run the closed loop in one process"),
    "report": (
        "report", "the paper's experiments: A and B, SMC and INSMC, figures and metrics"
    ),
    "run": ("run", "the distributed run: simulator, one node per module, MCAP recorder"),
    "plot": ("recordings", "figures and metrics from a recording"),
    "smc-sweep": (
        "studies", "the sweep that set SMC's K: sweep --law smc --gain gain_nm on the "
        "catalogue plants, with SMC's sliding ratio",
    ),
    "montecarlo": (
        "studies", "every law (or --controllers) on plants drawn around the catalogue's true "
        "values (in-process)",
    ),
    "controllers": ("arm", "list the installed laws and their parameters"),
    "sweep": (
        "studies", "one law's gain over a grid on drawn plants: tracking against chattering "
        "and wall force, with the non-dominated front",
    ),
    "compare": (
        "studies", "the leaderboard: laws x configurations x drawn plants (and the nominal "
        "one), with confidence intervals",
    ),
    "validate": ("arm", "check an arm description"),
    "urdf": ("arm", "print the arm's URDF (what /robot_description carries)"),
    "info": ("recordings", "what a recording holds (like ros2 bag info); also a cut-short one"),
    "recover": ("recordings", "rewrite a cut-short recording whole (the original is kept)"),
    "replay": ("replay", "republish a recording on its topics (like ros2 bag play)"),
}


def build_parser(argv: list[str] | None = None) -> Parser:
    """
    Return the parser of ``reconfig-insmc``, with every verb's arguments.

    With ``argv``, only the verb it names gets its arguments and only its module is imported;
    the other verbs are listed (for ``--help`` and the ``invalid choice`` message) and not loaded.
    """
    chosen = None if argv is None else next((a for a in argv if not a.startswith("-")), "")
    p = Parser(prog="reconfig-insmc", description=__doc__.strip().splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for verb, (module, line) in VERBS.items():
        parser = sub.add_parser(verb, help=line)
        if chosen in (None, verb):
            mod = importlib.import_module(f"{__name__}.{module}")
            getattr(mod, "add_" + verb.replace("-", "_"))(parser)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the verb ``argv`` names (default: the command line's); return its exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        why = f" by {exc}" if str(exc) else ""
        print(
            f"interrupted{why}: every process of the run was stopped; what was recorded is kept",
            file=sys.stderr,
        )
        return 130


def run_exit_code(m: dict) -> int:
    """Return ``run``'s exit code for a run's metrics (see :func:`.run.run_exit_code`)."""
    from reconfig_insmc.cli.run import run_exit_code as code  # the verb module, on demand

    return code(m)
