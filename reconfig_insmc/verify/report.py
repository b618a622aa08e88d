"""
``reconfig-insmc replay FILE --verify``: the options, the run of the engine and its report.

Exit codes: 0 every command equal, 1 a divergence (or a module that does not answer, or a node
that fails), 2 bad input (no such file, not a run recording, no module announcements), 130
interrupted.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Optional

from reconfig_insmc.verify.engine import run_verify, VerifyFailure
from reconfig_insmc.verify.recording import load_recording, VerifyInputError

EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT = 0, 1, 2


def _parse_options(args) -> tuple[Optional[int], float, Optional[int]]:
    def number(option, text, cast, low, high=None):
        if text is None:
            return None
        try:
            v = cast(text)
        except (TypeError, ValueError):
            raise VerifyInputError(
                f"{option}: not {'a whole' if cast is int else 'a'} number: {text!r}"
            ) from None
        if not math.isfinite(v) or v < low or (high is not None and v > high):
            raise VerifyInputError(
                f"{option} must be >= {low:g}{f' and <= {high:g}' if high is not None else ''}, "
                f"got {text!r}"
            )
        return v

    steps = number("--verify-steps", getattr(args, "verify_steps", None), int, 1)
    tol = number("--tolerance", getattr(args, "tolerance", None), float, 0.0)
    domain = number("--domain-id", getattr(args, "domain_id", None), int, 0, 232)
    return steps, (0.0 if tol is None else float(tol)), domain


class _Stopped(KeyboardInterrupt):
    pass


def _raise_stopped(signum, _frame):
    raise _Stopped(signal.Signals(signum).name)


def verify_recording(path, args) -> int:
    """
    Run ``replay FILE --verify [--verify-steps N] [--tolerance X] [--domain-id D]``.

    Return the exit code.
    """
    try:
        max_steps, tolerance, domain = _parse_options(args)
        if not Path(path).exists():
            raise VerifyInputError(f"no such recording: {path}")
        rec = load_recording(path)
    except VerifyInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    # here: the runner loads the analysis (Pinocchio, numba), and bad input is refused first
    from reconfig_insmc.runner import DomainLease, RunError

    total = sum(e.steps for e in rec.episodes)
    check = total if max_steps is None else min(total, max_steps)
    modules = list(dict.fromkeys(m for e in rec.episodes for m in e.modules))
    tty = sys.stderr.isatty()
    last = [0.0]

    def progress(done: int, limit: int, episode: int) -> None:
        now = time.monotonic()
        if tty and (now - last[0] > 0.1 or done == limit):
            last[0] = now
            sys.stderr.write(f"\rverify: episode {episode}, step {done}/{limit}")
            sys.stderr.flush()

    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {s: signal.signal(s, _raise_stopped) for s in stops} if main else {}
    try:
        try:
            lease = DomainLease(domain)
        except RunError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_DIVERGED
        with lease:
            try:
                res = run_verify(
                    rec,
                    domain_id=lease.domain_id,
                    max_steps=max_steps,
                    tolerance=tolerance,
                    progress=progress,
                )
            except VerifyFailure as exc:
                if tty:
                    sys.stderr.write("\n")
                print(f"error: {exc}", file=sys.stderr)
                print(f"verify: FAILED: the replay could not be carried out ({rec.path})")
                return EXIT_DIVERGED
            except KeyboardInterrupt as exc:
                nl, by = "\n" if tty else "", f" by {exc}" if str(exc) else ""
                text = "the module nodes it started were stopped"
                print(f"{nl}verify: interrupted{by}; {text}", file=sys.stderr)
                return 130
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if tty:
        sys.stderr.write("\n")
    tol = "bitwise" if tolerance == 0 else f"within {tolerance:g} N m"
    for e in res.per_episode:
        print(
            f"episode {e['episode']} ({e['config']}, steps "
            f"{e['start_step']}..{e['start_step'] + e['steps'] - 1}): "
            f"{e['steps']} steps x {len(e['modules'])} modules ({', '.join(e['modules'])}), "
            f"{e['compared']} commands equal; nodes: "
            + ", ".join(f"{m} {'new' if m in e['new_nodes'] else 'kept'}" for m in e["modules"])
        )
    extra = f", {res.silent} steps without a command in both" if res.silent else ""
    if res.divergence is not None:
        print(res.divergence, file=sys.stderr)
        print(
            f"verify: FAILED: {res.steps} of {check} steps equal before the divergence "
            f"({res.compared} "
            f"commands equal {tol}{extra}); {rec.path}"
        )
        return EXIT_DIVERGED
    print(
        f"verify: OK: {res.steps} steps, {len(modules)} modules ({', '.join(modules)}), "
        f"{res.compared} commands "
        f"equal {tol}{extra}, {len(res.per_episode)} "
        f"episode{'s' if len(res.per_episode) != 1 else ''}, "
        f"{res.wall_s:.1f} s; {rec.path}"
    )
    return EXIT_OK
