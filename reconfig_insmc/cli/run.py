"""
The verbs that run the closed loop once: simulate, run; and run's exit code.

``simulate`` runs in one process, ``run`` through the ROS 2 nodes, recorded to MCAP. The
simulation and the runner are imported when their verb runs, not when its parser is built: they
take about 1 s to import (numpy, the ROS wheels), and ``--help`` takes 0.1 s.
"""

from __future__ import annotations

import sys

from reconfig_insmc.cli.common import (
    UserError,
    check_node_environment,
    duration,
    law,
    load,
    positive_float,
    print_summary,
    progress_printer,
    whole_number,
    writable_dir,
)


def cmd_simulate(args) -> int:
    """Run ``simulate``: the in-process run; exit 1 if the plant stopped it early."""
    from reconfig_insmc.analysis.experiments import simulate_to  # slow: see the docstring

    cfg = load(args.config)
    seconds = duration(args, cfg)
    out = writable_dir(args.out)
    m = simulate_to(
        out,
        cfg,
        args.controller,
        seconds,
        progress=progress_printer(f"{cfg.name}/{args.controller}"),
    )
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    print_summary(m)
    print(f"wrote {out / 'metrics.json'} and {out / 'timeseries.npz'}")
    return 1 if m.get("aborted") else 0


def cmd_run(args) -> int:
    """Run ``run``: the distributed run; its exit code is :func:`run_exit_code`'s."""
    from reconfig_insmc.core.config import ConfigError  # slow: see the docstring
    from reconfig_insmc.runner import RunError, ScheduleError, run

    check_node_environment()
    out = writable_dir(args.out)
    try:
        m = run(
            args.config,
            args.controller,
            args.duration,
            args.mode,
            out,
            domain_id=args.domain_id,
            step_timeout=args.step_timeout,
            overwrite=args.overwrite,
            schedule=args.schedule or "",
            timeout_policy=args.timeout_policy,
            processes=args.processes,
            realtime_priority=args.realtime_priority,
        )
    except (ConfigError, ScheduleError) as exc:
        raise UserError(str(exc)) from None
    except RunError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for ep in m.get("episodes", [m]):
        if "episode" in ep:
            print(f"episode {ep['episode']} from t = {ep['start_s']:g} s:")
        print_summary(ep)
    ros = m.get("ros", {})
    print(
        f"  {ros.get('steps_per_s', float('nan')):.0f} steps/s ({m['mode']}), "
        f"ROS_DOMAIN_ID {m['domain_id']}"
    )
    print(
        f"wrote {out / 'run.mcap'}, {out / 'metadata.yaml'} and {out / 'metrics.json'}"
        + (f", {out / 'fig_reconfiguration.png'}" if "episodes" in m else "")
    )
    for text in m.get("faults", []):
        print(f"error: the run finished with a fault: {text}", file=sys.stderr)
    return run_exit_code(m)


def run_exit_code(m: dict) -> int:
    """
    Return ``run``'s exit code for the metrics of a run that went to its end or aborted.

    1: the plant stopped the run early; 3 (``degraded``): every step ran, but a module was lost
    and never rejoined (``lost``: the module, and from when to when); 1: a module node died
    (``faults``), even though it was replaced; 0: none of these.
    """
    from reconfig_insmc.runner import EXIT_DEGRADED  # slow: see the docstring

    if m.get("aborted"):
        return 1
    if m.get("status") == "degraded":
        for g in m.get("lost", []):
            if g.get("t_rejoined") is None and g.get("t_left") is None:
                print(
                    f"warning: degraded run: module {g['module']} lost at t = "
                    f"{g['t_lost']:g} s and never rejoined",
                    file=sys.stderr,
                )
        return EXIT_DEGRADED
    return 1 if m.get("faults") else 0


def _arm_law_duration(p) -> None:
    """Add the arguments both runs take: ``--config``, ``--controller``, ``--duration``."""
    p.add_argument("--config", required=True, help="a, b, c3 or a path to an arm description")
    p.add_argument(
        "--controller", type=law, required=True, help="an installed law (see: controllers)"
    )
    p.add_argument(
        "--duration", type=positive_float, default=None, help="seconds (default: the config's)"
    )


def add_simulate(s) -> None:
    """Declare the arguments of ``simulate``."""
    _arm_law_duration(s)
    s.add_argument("--out", required=True, help="output directory")
    s.set_defaults(func=cmd_simulate)


def add_run(u) -> None:
    """Declare the arguments of ``run``."""
    _arm_law_duration(u)
    u.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    u.add_argument(
        "--out",
        required=True,
        help="output directory: run.mcap, metadata.yaml, metrics.json, logs/",
    )
    u.add_argument(
        "--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one)"
    )
    u.add_argument(
        "--step-timeout",
        type=positive_float,
        default=2.0,
        help="wall-clock seconds to wait for a module's command before it counts as lost",
    )
    u.add_argument(
        "--timeout-policy",
        choices=("hold", "brake"),
        default="hold",
        help="the motor torque of a lost module until it answers again: hold its last command, "
        "or brake (0)",
    )
    u.add_argument("--overwrite", action="store_true", help="replace a recording already in --out")
    u.add_argument(
        "--processes",
        choices=("per-node", "one"),
        default="per-node",
        help="per-node: one process per node (the decentralized run); one: every node in one "
        "arm_host process with one executor (the fast run)",
    )
    u.add_argument(
        "--realtime-priority",
        type=whole_number(0),
        default=0,
        metavar="N",
        help="SCHED_FIFO priority 1-99 and locked memory for the simulator and the modules "
        "where permitted (default 0: normal scheduling)",
    )
    u.add_argument(
        "--schedule",
        default="",
        metavar="T:CONFIG[,T:CONFIG...]",
        help="re-assemble the arm during the run: at sim time T (s) the simulator pauses and the "
        "module nodes are stopped/started to make configuration CONFIG (e.g. 4:c3,8:a)",
    )
    u.set_defaults(func=cmd_run)
