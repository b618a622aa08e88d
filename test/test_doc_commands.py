"""
Every ``reconfig-insmc`` command line in the README and in docs/ names a verb and flags that exist.

The lines are read from the Markdown's code (code blocks and inline code spans); each
one's verb must be a subcommand of :func:`reconfig_insmc.cli.build_parser` and each ``--flag``
one of that verb's options (or a global one). The README's first ``simulate`` line is also run
as written, in a temporary directory.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from reconfig_insmc.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMAND = re.compile(r"reconfig-insmc\s+([a-z][a-z0-9-]*)([^`\n|#]*)")


def _help(*argv: str) -> str:
    """Return what ``reconfig-insmc ARGV --help`` prints (the parser itself, in this process)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    return out.getvalue()


def _verbs() -> dict[str, set[str]]:
    """Return each subcommand's option strings (with the parser's global ones), from --help."""
    top = _help()
    names = re.search(r"\{([a-z0-9,-]+)\}", top).group(1).split(",")
    flags = set(re.findall(r"(--[a-z][a-z0-9-]*)", top))
    return {v: flags | set(re.findall(r"(--[a-z][a-z0-9-]*)", _help(v))) for v in names}


def _code(text: str):
    """Yield (line number, code) of a Markdown text: code blocks whole, else inline code spans."""
    fenced = False
    for n, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if fenced or line.startswith("    "):
            yield n, line
        else:
            for span in re.findall(r"`([^`]+)`", line):
                yield n, span


def _command_lines() -> list[tuple[str, int, str, str]]:
    """Return (file, line number, verb, the rest of the line) of every command line in the docs."""
    out = []
    for path in DOCS:
        for n, code in _code(path.read_text()):
            for m in COMMAND.finditer(code):
                out.append((path.relative_to(ROOT).as_posix(), n, m.group(1), m.group(2)))
    return out


def test_the_docs_have_command_lines():
    lines = _command_lines()
    assert len(lines) > 20 and any(f == "README.md" for f, *_ in lines)


@pytest.mark.parametrize("where,n,verb,rest", _command_lines(),
                         ids=lambda v: v if isinstance(v, str) and "/" in v else None)
def test_a_documented_command_names_a_verb_and_flags_that_exist(where, n, verb, rest):
    verbs = _verbs()
    assert verb in verbs, f"{where}:{n}: reconfig-insmc {verb}: no such verb ({', '.join(verbs)})"
    flags = re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", rest)
    unknown = [f for f in flags if f not in verbs[verb]]
    assert not unknown, f"{where}:{n}: reconfig-insmc {verb}: no option {', '.join(unknown)}"


def test_the_readmes_first_simulate_line_runs_as_written(tmp_path):
    """The first ``reconfig-insmc simulate`` in the README, run in a scratch directory."""
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^\s*(?:\$\s*)?(reconfig-insmc simulate[^\n`]*)$", text, re.M)
    assert m, "README.md has no reconfig-insmc simulate line"
    argv = shlex.split(m.group(1).split("#")[0])
    exe = Path(sys.executable).with_name("reconfig-insmc")
    env = dict(os.environ, MPLBACKEND="Agg")
    r = subprocess.run([str(exe), *argv[1:]], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, f"{m.group(1)!r} exited {r.returncode}: {r.stderr[-2000:]}"
