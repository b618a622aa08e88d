"""
docs/results.md: the full tables of ``make experiments``, assembled from what it wrote.

    python -m reconfig_insmc.analysis.results_doc results docs/results.md

The page holds ``report``'s ``metrics.md`` (the paper's experiments, every installed law), the
``compare`` leaderboard (``compare/summary.json``, without its wall-clock column, which depends
on the machine) and the SMC gain trade-off (``sweep_smc/summary.json``). Its first line names
the fingerprint of the numerics it was made with (:func:`numerics_fingerprint`), so a test
tells a stale copy: the fingerprint of the code at hand differs from the page's once the model,
the laws or the integration change, and ``make experiments`` then makes the page anew.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from reconfig_insmc.analysis.leaderboard import leaderboard_markdown
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.metrics import fingerprint
from reconfig_insmc.core.simulation import clear_shared_tracks, simulate

FINGERPRINT_RUN = ("a", "smc", 1.0)  #: configuration, law, duration (s) of the fingerprint
MARK = "<!-- numerics fingerprint"


def numerics_fingerprint() -> str:
    """Return the fingerprint of :data:`FINGERPRINT_RUN`'s applied torques (a 1 s run)."""
    config, law, duration = FINGERPRINT_RUN
    clear_shared_tracks()
    arrays, _, _ = simulate(load_arm_config(config), law, duration)
    return fingerprint(arrays["u"])


def fingerprint_line(value: str) -> str:
    """Return the page's first line for a fingerprint ``value``."""
    config, law, duration = FINGERPRINT_RUN
    return f"{MARK} ({config.upper()}, {law}, {duration:g} s): {value} -->"


def _demoted(markdown: str) -> str:
    """Return ``markdown`` with every heading one level lower (# -> ##), outside code blocks."""
    out, fenced = [], False
    for line in markdown.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        out.append("#" + line if line.startswith("#") and not fenced else line)
    return "\n".join(out)


def _sweep_markdown(summary: dict) -> str:
    """Return the gain trade-off as a table: one row per law and grid point, its fronts."""
    def mm(x):
        return "-" if x is None else f"{1e3 * x:.4f}"

    def num(x, fmt):
        return "-" if x is None else format(x, fmt)

    lines = [
        f"Grid: {summary['law'].upper()}'s {', '.join(summary['gains'])} "
        f"{'times' if summary['scale'] else '='} {', '.join(f'{g:g}' for g in summary['grid'])}"
        f" (beside: {', '.join(x.upper() for x in summary['others']) or 'none'}), on "
        f"{summary['samples']} drawn plants (seed {summary['seed']}). Fronts: "
        f"{summary['front']}.",
        "",
        "| config | law | point | EE RMS median (mm) | EE RMS p95 (mm) | torque TV median "
        "(N m/s) | wall-force RMS median (N) | on the fronts |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cname, arm in summary["configs"].items():
        for pt in arm["points"]:
            ee = pt["end_effector_rms_m"]
            fronts = ", ".join(k for k, on in pt.get("front", {}).items() if on) or "-"
            lines.append(
                f"| {cname} | {pt['law'].upper()} | {pt['point']} | {mm(ee['median'])} | "
                f"{mm(ee['p95'])} | {num(pt['torque_tv']['median'], '.1f')} | "
                f"{num(pt['wall_force']['median'], '.2f')} | {fronts} |"
            )
    return "\n".join(lines) + "\n"


def render(out: Path, fingerprint_value: str) -> str:
    """Return docs/results.md from ``make experiments``' output directory ``out``."""
    out = Path(out)
    metrics = (out / "metrics.md").read_text().rstrip()
    compare = json.loads((out / "compare" / "summary.json").read_text())
    sweep = json.loads((out / "sweep_smc" / "summary.json").read_text())
    return "\n".join([
        fingerprint_line(fingerprint_value),
        "",
        "# Results",
        "",
        "Made by `make experiments` (`python -m reconfig_insmc.analysis.results_doc`); the "
        "numbers do not depend on the BLAS kernel a processor gets (docs/benchmarks.md, "
        "\"Digits that hold on any machine\"). The README gives the short table and what it "
        "means.",
        "",
        _demoted(metrics),
        "",
        "## Leaderboard: every law over drawn plants (`compare`)",
        "",
        leaderboard_markdown(compare).replace("# Leaderboard", "### Leaderboard", 1).rstrip(),
        "",
        "## SMC's switching gain against tracking, chattering and wall force (`sweep`)",
        "",
        _sweep_markdown(sweep).rstrip(),
        "",
    ])


def main(argv: list[str] | None = None) -> int:
    """Write docs/results.md (the second argument) from an output directory (the first)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m reconfig_insmc.analysis.results_doc OUT_DIR DEST.md",
              file=sys.stderr)
        return 2
    out, dest = Path(args[0]), Path(args[1])
    try:
        text = render(out, numerics_fingerprint())
    except (OSError, ValueError, KeyError) as exc:
        print(f"results_doc: error: {out}: {exc}", file=sys.stderr)
        return 2
    dest.write_text(text)
    print(f"results_doc: wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
