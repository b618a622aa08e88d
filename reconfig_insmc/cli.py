"""
``reconfig-insmc``: the command-line entry point.

Sub-commands: ``simulate`` (in-process reference run), ``report`` (the paper's experiments),
``validate`` (check an arm description). User errors print one line ``error: ...`` and exit 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

EXIT_USAGE = 2


class UserError(Exception):
    """An error of the user's input: printed without a traceback, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with errors in the package's format: one line ``error: ...``, exit 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _whole_number(low: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text!r}")
        return v

    return parse


def _spread(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v < 1.0):
        raise argparse.ArgumentTypeError(f"must be >= 0 and < 1, got {text!r}")
    return v


def _progress_printer(label: str):
    def show(t: float, total: float) -> None:
        if sys.stderr.isatty():
            width = 30
            done = int(width * min(t / total, 1.0))
            sys.stderr.write(
                f"\r{label} [{'#' * done}{'.' * (width - done)}] {t:6.2f}/{total:.2f} s sim"
            )
            sys.stderr.flush()

    return show


def _load(config: str):
    from reconfig_insmc.core.config import ConfigError, load_arm_config
    from reconfig_insmc.core.registry import RegistryError

    try:
        return load_arm_config(config)
    except (ConfigError, RegistryError) as exc:
        raise UserError(str(exc)) from None


def _writable_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory {out}: {exc.strerror}") from None
    if not out.is_dir():
        raise UserError(f"output path {out} is not a directory")
    return out


def _duration(args, cfg) -> float:
    """Return ``--duration`` (s), or the configuration's, checked against one control period."""
    duration = args.duration if args.duration is not None else cfg.simulation.duration
    if duration < cfg.simulation.control_period:
        raise UserError(
            f"--duration {duration:g} s is shorter than one control period of {cfg.path} "
            f"({cfg.simulation.control_period:g} s)"
        )
    return duration


def cmd_simulate(args) -> int:
    from reconfig_insmc.analysis.experiments import simulate_to

    cfg = _load(args.config)
    duration = _duration(args, cfg)
    out = _writable_dir(args.out)
    m = simulate_to(
        out,
        cfg,
        args.controller,
        duration,
        progress=_progress_printer(f"{cfg.name}/{args.controller}"),
    )
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    _print_summary(m)
    print(f"wrote {out / 'metrics.json'} and {out / 'timeseries.npz'}")
    return 1 if m.get("aborted") else 0


def _print_summary(m: dict) -> None:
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


def cmd_report(args) -> int:
    laws = args.controllers
    if laws is not None and not {"smc", "insmc"} <= set(laws):
        raise UserError("--controllers: the report compares smc and insmc: name both")
    out = _writable_dir(args.out)
    log = lambda s: print(s, flush=True)  # noqa: E731
    if args.backend == "inprocess":
        from reconfig_insmc.analysis.experiments import report_inprocess

        summary = report_inprocess(out, args.duration, progress=log, controllers=laws)
    else:
        from reconfig_insmc.runner import RunError, report_ros

        try:
            summary = report_ros(
                out, args.duration, progress=log, mode=args.mode, controllers=laws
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


def _check_node_environment() -> None:
    """Raise UserError for an environment the node processes would refuse (timer slack)."""
    from reconfig_insmc.ros.common import timer_slack_from_env

    try:
        timer_slack_from_env()
    except ValueError as exc:
        raise UserError(str(exc)) from None


def cmd_run(args) -> int:
    from reconfig_insmc.core.config import ConfigError
    from reconfig_insmc.runner import RunError, ScheduleError, run

    _check_node_environment()
    out = _writable_dir(args.out)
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
        _print_summary(ep)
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
    from reconfig_insmc.runner import EXIT_DEGRADED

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


def cmd_plot(args) -> int:
    from reconfig_insmc.analysis.recordings import plot_mcap

    path = Path(args.file)
    if not path.exists():
        raise UserError(f"no such recording: {path}")
    out = _writable_dir(args.out)
    try:
        m = plot_mcap(path, out)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    _print_summary(m)
    print(f"wrote {out}/fig_error_torque.png, fig_constraint.png and metrics.json")
    return 0


def cmd_smc_sweep(args) -> int:
    import json

    from reconfig_insmc.analysis import studies
    from reconfig_insmc.analysis.experiments import SMC_GAIN_GRID, SWEEP_CONFIGS
    from reconfig_insmc.analysis.plotting import smc_sweep_figure
    from reconfig_insmc.analysis.sweep import smc_threshold_sweep

    cfgs = [_load(c) for c in (args.configs or SWEEP_CONFIGS)]  # one error line before any run
    out = _writable_dir(args.out)
    try:
        table, data = smc_threshold_sweep(
            cfgs, tuple(args.gains or SMC_GAIN_GRID), args.duration,
            progress=studies.progress_bar("smc-sweep"), **_study_executor(args),
        )
    except studies.StudyError as exc:
        raise UserError(str(exc)) from None
    (out / "smc_gain_sweep.md").write_text(table)
    (out / "smc_gain_sweep.json").write_text(json.dumps(data, indent=2) + "\n")
    smc_sweep_figure(data["rows"], data["thresholds"], out / "fig_smc_sweep.png")
    print(table)
    print(f"wrote {out / 'smc_gain_sweep.md'}, smc_gain_sweep.json and fig_smc_sweep.png")
    return 0


def _study_executor(args) -> dict:
    """``--jobs`` / ``--scheduler`` as keyword arguments of a study; one of them at most."""
    if args.scheduler and args.jobs is not None:
        raise UserError("--jobs and --scheduler: give one of them (the cluster has its workers)")
    return {"jobs": args.jobs, "scheduler": args.scheduler}


def cmd_montecarlo(args) -> int:
    from reconfig_insmc.analysis import montecarlo as mc
    from reconfig_insmc.analysis import studies

    cfg = _load(args.config)
    duration = _duration(args, cfg)
    out = _writable_dir(args.out)
    try:
        result = mc.run_montecarlo(
            cfg,
            args.samples,
            spread=args.spread,
            seed=args.seed,
            duration=duration,
            progress=studies.progress_bar(f"montecarlo {cfg.name}"),
            out=out,
            resume=args.resume,
            **_study_executor(args),
            controllers=args.controllers,
        )
    except studies.StudyError as exc:
        raise UserError(str(exc)) from None
    paths = mc.write_outputs(out, result)
    print(mc.format_summary(result))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def cmd_sweep(args) -> int:
    from reconfig_insmc.analysis import studies, sweep

    cfgs = [_load(c) for c in args.configs]
    for cfg in cfgs:
        _duration(args, cfg)
    try:
        study = sweep.SweepSpec.from_arguments(
            cfgs, law=args.law, gain=args.gain, scale=args.scale, grid=args.grid,
            others=args.others or (), samples=args.samples, spread=args.spread,
            seed=args.seed, duration=args.duration, nominal=args.nominal,
        )
        out = _writable_dir(args.out)
        result = sweep.run_sweep(
            study, out=out, resume=args.resume,
            progress=studies.progress_bar("sweep"), **_study_executor(args),
        )
    except studies.StudyError as exc:
        raise UserError(str(exc)) from None
    paths = sweep.write_outputs(out, result)
    print(sweep.format_summary(result))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def cmd_compare(args) -> int:
    from reconfig_insmc.analysis import leaderboard, studies

    cfgs = [_load(c) for c in args.configs]
    for cfg in cfgs:
        _duration(args, cfg)
    try:
        study = leaderboard.CompareSpec.from_arguments(
            cfgs, laws=args.laws, reference=args.reference, samples=args.samples,
            spread=args.spread, seed=args.seed, duration=args.duration,
            failure_threshold_m=args.failure_threshold_mm * 1e-3,
        )
        out = _writable_dir(args.out)
        result = leaderboard.run_compare(
            study, out=out, resume=args.resume,
            progress=studies.progress_bar("compare"), **_study_executor(args),
        )
    except studies.StudyError as exc:
        raise UserError(str(exc)) from None
    paths = leaderboard.write_outputs(out, result)
    print(leaderboard.format_summary(result))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def cmd_validate(args) -> int:
    cfg = _load(args.config)
    print(
        f"{cfg.path}: configuration {cfg.name}, {cfg.n} modules "
        f"({', '.join(m.name + ':' + m.type_name for m in cfg.modules)}): ok"
    )
    return 0


def cmd_urdf(args) -> int:
    from reconfig_insmc.core.urdf import urdf_from_config

    sys.stdout.write(urdf_from_config(_load(args.config)))
    return 0


def cmd_info(args) -> int:
    import json

    from reconfig_insmc.bag import (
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
    from reconfig_insmc.bag import McapIOError, format_recover, recover_recording

    try:
        result = recover_recording(args.file, args.out)
    except McapIOError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        print(f"error: {args.file}: {exc}", file=sys.stderr)
        return 1
    print(format_recover(result, args.file))
    return 0


def _replay_number(
    option: str,
    text: str,
    cast,
    low: float,
    low_ok: bool,
    high: float | None = None,
    note: str = "",
):
    try:
        v = cast(text)
    except (TypeError, ValueError):
        raise UserError(
            f"{option}: not {'a whole' if cast is int else 'a'} number: {text!r}"
        ) from None
    if (
        not math.isfinite(v)
        or v < low
        or (v == low and not low_ok)
        or (high is not None and v > high)
    ):
        bound = f">= {low:g}" if low_ok else f"> {low:g}"
        if high is not None:
            bound += f" and <= {high:g}"
        raise UserError(f"{option} must be {bound}{note}, got {text!r}")
    return v


def _replay_verify(path: Path, args) -> int:
    """``replay --verify``: implemented by reconfig_insmc.verify (imported only when asked for)."""
    import importlib

    name = f"{__package__ or 'reconfig_insmc'}.verify"
    try:
        verify = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise
        raise UserError("--verify is not available") from None
    fn = getattr(verify, "verify_recording", None)
    if fn is None:
        raise UserError("--verify is not available")
    code = fn(path, args)
    return 0 if code is None else int(code)


def cmd_replay(args) -> int:
    import os

    path = Path(args.file)
    _check_node_environment()
    if args.verify:
        return _replay_verify(path, args)
    rate = _replay_number("--rate", args.rate, float, 0.0, True, note=" (0 = as fast as possible)")
    wait_for = _replay_number("--wait-for-subscribers", args.wait_for_subscribers, int, 0, True)
    wait_timeout = _replay_number("--wait-timeout", args.wait_timeout, float, 0.0, False)
    domain = (
        None
        if args.domain_id is None
        else _replay_number("--domain-id", args.domain_id, int, 0, True, 232)
    )
    from reconfig_insmc.bag import McapIOError, replay_topics

    try:  # the recording and the topic names, before ROS starts
        replay_topics(path, args.topics)
    except McapIOError as exc:
        raise UserError(str(exc)) from None
    if domain is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(
        os.pathsep
    ):  # the pinned ROS wheels
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
            p for p in (sys.prefix, os.environ.get("AMENT_PREFIX_PATH", "")) if p
        )
    try:
        from rclpy.parameter import Parameter

        from reconfig_insmc.ros import mcap_player

        overrides = [
            Parameter("input", value=str(path)),
            Parameter("rate", value=float(rate)),
            Parameter("loop", value=bool(args.loop)),
            Parameter("wait_for_subscribers", value=int(wait_for)),
            Parameter("wait_timeout_s", value=float(wait_timeout)),
        ]
        if args.topics:
            overrides.append(Parameter("topics", value=list(args.topics)))
        return mcap_player.main(args=["reconfig-insmc-replay"], parameter_overrides=overrides)
    except KeyboardInterrupt:  # before the player's own signal handling was in place
        print("replay: interrupted before it started", file=sys.stderr)
        return 0


def _study_arguments(p, samples: int) -> None:
    """Add the arguments every study takes: draws, duration, executor, output, resume."""
    p.add_argument("--samples", type=_whole_number(1), default=samples,
                   help=f"drawn plants (default {samples})")
    p.add_argument(
        "--spread",
        type=_spread,
        default=0.2,
        help="relative half-width F of the uniform draws, 0 <= F < 1 (default 0.2)",
    )
    p.add_argument("--seed", type=_whole_number(0), default=0)
    p.add_argument(
        "--jobs", type=_whole_number(1), default=None,
        help="local processes (default: the cores; 1: in this process)",
    )
    p.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="run on a dask.distributed cluster: its scheduler's address (tcp://HOST:8786), "
        "or local:N to start N workers here (needs the [distributed] extra)",
    )
    p.add_argument(
        "--duration", type=_positive_float, default=None, help="seconds (default: the config's)"
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--resume", action="store_true",
        help="finish the interrupted study in --out: run only the runs its runs.csv lacks",
    )


def _installed_laws() -> tuple[str, ...]:
    from reconfig_insmc.core.registry import RegistryError, law_names

    try:
        return law_names()
    except RegistryError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _law(text: str) -> str:
    """Argument type: the name of an installed law."""
    names = _installed_laws()
    if text not in names:
        raise argparse.ArgumentTypeError(
            f"invalid choice: {text!r} (choose from {', '.join(names)})"
        )
    return text


def _laws(text: str) -> tuple[str, ...]:
    """Argument type: installed laws, comma-separated, each once."""
    laws = tuple(x.strip() for x in text.split(","))
    for law in laws:
        _law(law)
    if len(set(laws)) != len(laws):
        raise argparse.ArgumentTypeError(f"a law is named twice in {text!r}")
    return laws


def cmd_controllers(args) -> int:
    from reconfig_insmc.core.registry import RegistryError, distribution, law_class, law_names
    from reconfig_insmc.core.law import parameter_table

    try:
        names = law_names()
        classes = {n: law_class(n) for n in names}
    except RegistryError as exc:
        raise UserError(str(exc)) from None
    if args.markdown:
        print(parameter_table(classes), end="")
        return 0
    for n, cls in classes.items():
        doc = (cls.__doc__ or "").strip().splitlines()
        print(f"{n}  ({cls.__module__}.{cls.__name__}, from {distribution(n)})")
        if doc:
            print(f"    {doc[0]}")
        for prm in cls.PARAMETERS:
            print(
                f"    {n}.{prm.name} [{prm.unit}] default {_shown(prm.default)}, "
                f"{prm.bounds_text()}: {prm.description}"
            )
    return 0


def _shown(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return v if isinstance(v, str) else f"{v:g}"


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="reconfig-insmc", description=__doc__.strip().splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="run the closed loop in one process")
    s.add_argument("--config", required=True, help="a, b, c3 or a path to an arm description")
    s.add_argument(
        "--controller", type=_law, required=True, help="an installed law (see: controllers)"
    )
    s.add_argument(
        "--duration", type=_positive_float, default=None, help="seconds (default: the config's)"
    )
    s.add_argument("--out", required=True, help="output directory")
    s.set_defaults(func=cmd_simulate)
    r = sub.add_parser(
        "report", help="the paper's experiments: A and B, SMC and INSMC, figures and metrics"
    )
    r.add_argument("--out", required=True)
    r.add_argument("--duration", type=_positive_float, default=10.0)
    r.add_argument(
        "--backend",
        choices=("ros", "inprocess"),
        default="ros",
        help="ros: through the ROS 2 nodes, recorded to MCAP; inprocess: the reference simulation",
    )
    r.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    r.add_argument(
        "--controllers",
        type=_laws,
        default=None,
        metavar="A,B,...",
        help="the laws to run, smc and insmc among them (default: every installed law)",
    )
    r.set_defaults(func=cmd_report)
    u = sub.add_parser(
        "run", help="the distributed run: simulator, one node per module, MCAP recorder"
    )
    u.add_argument("--config", required=True, help="a, b, c3 or a path to an arm description")
    u.add_argument(
        "--controller", type=_law, required=True, help="an installed law (see: controllers)"
    )
    u.add_argument(
        "--duration", type=_positive_float, default=None, help="seconds (default: the config's)"
    )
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
        type=_positive_float,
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
        type=_whole_number(0),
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
    pl = sub.add_parser("plot", help="figures and metrics from a recording")
    pl.add_argument("file", help="a run.mcap file or its directory")
    pl.add_argument("--out", required=True)
    pl.set_defaults(func=cmd_plot)
    sw = sub.add_parser(
        "smc-sweep", help="the sweep that set SMC's K: sweep --law smc --gain gain_nm on the "
        "catalogue plants, with SMC's sliding ratio"
    )
    sw.add_argument("--out", required=True)
    sw.add_argument("--duration", type=_positive_float, default=10.0)
    sw.add_argument(
        "--configs", nargs="+", metavar="CONFIG", help="arm descriptions (default: a b c3)"
    )
    sw.add_argument(
        "--gains",
        nargs="+",
        type=_positive_float,
        metavar="K",
        help="switching gains in N m (default: 0.01 x 2^(i/4), i = 0..16)",
    )
    sw.add_argument(
        "--jobs", type=_whole_number(1), default=None,
        help="local processes (default: the cores; 1: in this process)",
    )
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="a dask.distributed cluster, as for sweep")
    sw.set_defaults(func=cmd_smc_sweep)
    mc = sub.add_parser(
        "montecarlo",
        help="every law (or --controllers) on plants drawn around the catalogue's true values "
        "(in-process)",
    )
    mc.add_argument("--config", required=True, help="a, b, c3 or a path to an arm description")
    _study_arguments(mc, samples=100)
    mc.add_argument(
        "--controllers",
        type=_laws,
        default=None,
        metavar="A,B,...",
        help="the laws to run on each plant (default: every installed law)",
    )
    mc.set_defaults(func=cmd_montecarlo)
    ct = sub.add_parser("controllers", help="list the installed laws and their parameters")
    ct.add_argument("--markdown", action="store_true", help="the table of docs/parameters.md")
    ct.set_defaults(func=cmd_controllers)
    swp = sub.add_parser(
        "sweep",
        help="one law's gain over a grid on drawn plants: tracking against chattering and "
        "wall force, with the non-dominated front",
    )
    swp.add_argument("--configs", nargs="+", default=["a"], metavar="CONFIG",
                     help="arm descriptions (default: a)")
    swp.add_argument("--law", required=True, help="the law whose gain is swept")
    g = swp.add_mutually_exclusive_group(required=True)
    g.add_argument("--gain", metavar="NAME",
                   help="set this gain to each grid value on every module (e.g. gain_nm)")
    g.add_argument("--scale", nargs="+", metavar="NAME",
                   help="multiply these gains of every module by each grid value (a common "
                   "scale of the catalogue's values)")
    swp.add_argument("--grid", nargs="+", type=float, required=True, metavar="V",
                     help="the grid: gain values, or factors with --scale")
    swp.add_argument("--others", nargs="+", metavar="LAW",
                     help="other laws run at their catalogue gains, for comparison")
    swp.add_argument("--nominal", action="store_true",
                     help="on the catalogue's plant alone, no draws (--samples is not used)")
    _study_arguments(swp, samples=30)
    swp.set_defaults(func=cmd_sweep)
    cmp_ = sub.add_parser(
        "compare",
        help="the leaderboard: laws x configurations x drawn plants (and the nominal one), "
        "with confidence intervals",
    )
    cmp_.add_argument("--configs", nargs="+", default=["a", "b"], metavar="CONFIG",
                      help="arm descriptions (default: a b)")
    cmp_.add_argument("--laws", nargs="+", default=None, metavar="LAW",
                      help="the laws (default: every registered law)")
    cmp_.add_argument("--reference", default=None, metavar="LAW",
                      help="the law the others are paired against (default: smc, or the first)")
    cmp_.add_argument("--failure-threshold-mm", type=_positive_float, default=0.15,
                      metavar="MM",
                      help="a run fails when it aborts or its end-effector RMS error is above "
                      "this (mm, default 0.15)")
    _study_arguments(cmp_, samples=100)
    cmp_.set_defaults(func=cmd_compare)
    v = sub.add_parser("validate", help="check an arm description")
    v.add_argument("--config", required=True)
    v.set_defaults(func=cmd_validate)
    ud = sub.add_parser("urdf", help="print the arm's URDF (what /robot_description carries)")
    ud.add_argument("--config", required=True, help="a, b, c3 or the path of an arm description")
    ud.set_defaults(func=cmd_urdf)
    inf = sub.add_parser(
        "info", help="what a recording holds (like ros2 bag info); also a cut-short one"
    )
    inf.add_argument("file", help="a .mcap file or its bag directory")
    inf.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    inf.add_argument(
        "--recover",
        action="store_true",
        help="first rewrite a cut-short file whole (as the recover command), then describe it",
    )
    inf.set_defaults(func=cmd_info)
    rec = sub.add_parser(
        "recover", help="rewrite a cut-short recording whole (the original is kept)"
    )
    rec.add_argument("file", help="a .mcap file or its bag directory")
    rec.add_argument(
        "--out",
        default=None,
        help="write the recovered recording here (a new .mcap file or bag directory) and leave "
        "FILE as it is; default: in place, the cut file kept as <name>.cut.mcap",
    )
    rec.set_defaults(func=cmd_recover)
    rp = sub.add_parser("replay", help="republish a recording on its topics (like ros2 bag play)")
    rp.add_argument("file", help="a .mcap file or its bag directory")
    rp.add_argument(
        "--rate",
        default="1.0",
        metavar="R",
        help="speed relative to the recorded time; 0 = as fast as possible",
    )
    rp.add_argument(
        "--loop",
        action="store_true",
        help="play again and again until Ctrl-C (/clock jumps back to the start on every pass)",
    )
    rp.add_argument(
        "--topics",
        nargs="+",
        default=None,
        metavar="TOPIC",
        help="replay only these topics (and /clock)",
    )
    rp.add_argument(
        "--domain-id", default=None, metavar="N", help="ROS_DOMAIN_ID (default: the environment's)"
    )
    rp.add_argument(
        "--wait-for-subscribers",
        default="0",
        metavar="N",
        help="before the first message, wait until every topic has N subscriptions (default 0)",
    )
    rp.add_argument(
        "--wait-timeout",
        default="10",
        metavar="S",
        help="give up that wait after S seconds (exit 1; default 10)",
    )
    rp.add_argument(
        "--verify", action="store_true", help="check the recording instead of publishing it"
    )
    rp.add_argument(
        "--verify-steps",
        default=None,
        metavar="N",
        help="--verify: check only the first N steps (default: all)",
    )
    rp.add_argument(
        "--tolerance",
        default=None,
        metavar="X",
        help="--verify: largest accepted |recorded - replayed| command "
        "(N m; default 0 = bitwise equal)",
    )
    rp.set_defaults(func=cmd_replay)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
