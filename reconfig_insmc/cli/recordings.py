"""
The verbs that read a recording: plot, info, recover.

``plot`` makes figures and metrics, ``info`` tells what a recording holds (like ``ros2 bag
info``) and ``recover`` rewrites a cut-short one whole. ``bag`` and ``analysis`` are imported
when a verb runs, not when its parser is built: they import mcap, numpy and matplotlib (0.2 to
0.5 s), and ``--help`` takes 0.1 s.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from reconfig_insmc.cli.common import UserError, print_summary, writable_dir


def cmd_plot(args) -> int:
    """Run ``plot``: figures and metrics.json from a run.mcap."""
    from reconfig_insmc.analysis.recordings import plot_mcap  # slow: see the module docstring

    path = Path(args.file)
    if not path.exists():
        raise UserError(f"no such recording: {path}")
    out = writable_dir(args.out)
    try:
        m = plot_mcap(path, out)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print_summary(m)
    print(f"wrote {out}/fig_error_torque.png, fig_constraint.png and metrics.json")
    return 0


def cmd_info(args) -> int:
    """Run ``info``: describe a recording (``--recover``: rewrite it first); exit 1 on OSError."""
    from reconfig_insmc.bag import (  # slow: see the module docstring
        McapIOError,
        format_info,
        format_recover,
        inspect_recording,
        recover_recording,
    )

    target = args.file
    try:
        if args.recover:
            result = recover_recording(args.file)
            print(
                format_recover(result, args.file),
                file=sys.stderr if args.json else sys.stdout,
                flush=True,
            )
            target = result["file"]
        info = inspect_recording(target)
    except McapIOError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:  # e.g. no space left while recovering: not the user's input
        print(f"error: {args.file}: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
    if info["cut_short"]:
        lost = info["size_bytes"] - info["readable_bytes"]
        print(
            f"warning: {info['file']} was cut short: the counts cover its "
            f"{info['chunk_count']} complete "
            f"chunk(s)"
            + (f"; the last {lost} bytes could not be read" if lost > 0 else "")
            + f" ({info.get('stopped_by')})",
            file=sys.stderr,
        )
    return 0


def cmd_recover(args) -> int:
    """Run ``recover``: rewrite a cut-short recording whole; exit 1 on OSError."""
    from reconfig_insmc.bag import (  # slow: see the module docstring
        McapIOError,
        format_recover,
        recover_recording,
    )

    try:
        result = recover_recording(args.file, args.out)
    except McapIOError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        print(f"error: {args.file}: {exc}", file=sys.stderr)
        return 1
    print(format_recover(result, args.file))
    return 0


def add_plot(pl) -> None:
    """Declare the arguments of ``plot``."""
    pl.add_argument("file", help="a run.mcap file or its directory")
    pl.add_argument("--out", required=True)
    pl.set_defaults(func=cmd_plot)


def add_info(inf) -> None:
    """Declare the arguments of ``info``."""
    inf.add_argument("file", help="a .mcap file or its bag directory")
    inf.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    inf.add_argument(
        "--recover",
        action="store_true",
        help="first rewrite a cut-short file whole (as the recover command), then describe it",
    )
    inf.set_defaults(func=cmd_info)


def add_recover(rec) -> None:
    """Declare the arguments of ``recover``."""
    rec.add_argument("file", help="a .mcap file or its bag directory")
    rec.add_argument(
        "--out",
        default=None,
        help="write the recovered recording here (a new .mcap file or bag directory) and leave "
        "FILE as it is; default: in place, the cut file kept as <name>.cut.mcap",
    )
    rec.set_defaults(func=cmd_recover)
