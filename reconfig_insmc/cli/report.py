"""
The verb report: the paper's experiments, with their figures and metrics.

Configurations A and B, SMC and INSMC, run in one process or through the ROS 2 nodes. Each
backend's module is imported when the verb runs, and only that backend's: the in-process one
needs no ROS, and either takes about 1 s to import, where ``--help`` takes 0.1 s.
"""

from __future__ import annotations

import sys

from reconfig_insmc.cli.common import (
    UserError,
    controllers_argument,
    positive_float,
    writable_dir,
)


def cmd_report(args) -> int:
    """Run ``report``: the experiments, one line per configuration; exit 1 if a ROS run failed."""
    named = args.controllers
    if named is not None and not {"smc", "insmc"} <= set(named):
        raise UserError("--controllers: the report compares smc and insmc: name both")
    out = writable_dir(args.out)
    log = lambda s: print(s, flush=True)  # noqa: E731
    if args.backend == "inprocess":
        from reconfig_insmc.analysis.experiments import report_inprocess  # no ROS: see above

        summary = report_inprocess(out, args.duration, progress=log, controllers=named)
    else:
        from reconfig_insmc.runner import RunError, report_ros  # the ROS backend: see above

        try:
            summary = report_ros(
                out, args.duration, progress=log, mode=args.mode, controllers=named
            )
        except RunError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    for cfg, c in summary.items():
        print(
            f"configuration {cfg}: INSMC lower end-effector error: "
            f"{c['lower_end_effector_error']} (SMC/INSMC {c['end_effector_error_ratio']:.2f}), "
            f"lower motor-side error on every joint: {c['lower_motor_error_all_joints']}, "
            f"lower torque TV on every joint: {c['lower_tv_all_joints']} "
            f"(min TV ratio {c['min_tv_ratio']:.2f})"
        )
    figs = "fig1_smc.png, fig2_insmc.png, fig3_constraint.png, fig6_adaptation.png" + (
        ", fig4_reconfiguration.png" if args.backend == "ros" else ""
    )
    print(f"wrote {out}/{figs}, metrics.md")
    return 0


def add_report(r) -> None:
    """Declare the arguments of ``report``."""
    r.add_argument("--out", required=True)
    r.add_argument("--duration", type=positive_float, default=10.0)
    r.add_argument(
        "--backend",
        choices=("ros", "inprocess"),
        default="ros",
        help="ros: through the ROS 2 nodes, recorded to MCAP; inprocess: the reference simulation",
    )
    r.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    controllers_argument(
        r, "the laws to run, smc and insmc among them (default: every installed law)"
    )
    r.set_defaults(func=cmd_report)
