"""
``reconfig-insmc run``: the distributed system, one OS process per node.

Starts the MCAP recorder, one ``module_controller`` per module and the ``plant_simulator``, all
in a ROS domain of their own (a free ``ROS_DOMAIN_ID``, held by a lock file for the run, or
``--domain-id``), with discovery limited to this machine. It waits for the run, then writes
``DIR/run.mcap`` (+ ``metadata.yaml``) and ``DIR/metrics.json`` computed from the recording,
and stops every process it started, by PID. A node that fails to start or dies is named, and
the run exits non-zero; the recording is closed (or recovered) so it stays readable.

Its parts, a file each: which nodes the run starts, with which parameters and metadata
(:mod:`reconfig_insmc.run_description`, the plan the launch files use too), the schedule of
episodes (:mod:`reconfig_insmc.schedule`), the process supervisor
(:mod:`reconfig_insmc.supervisor`) and the metrics from the recording
(:mod:`reconfig_insmc.run_results`). Here: the run itself, which waits for the nodes and
re-assembles the arm at the scheduled pauses. Their public names are importable from here too.
"""

from __future__ import annotations

import json
import queue
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from reconfig_insmc.analysis.experiments import run_experiments
from reconfig_insmc.analysis.recordings import arrays_from_mcap
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.run_description import (
    arm_plan,
    host_plan,
    host_schedule,
    module_node,
    params_file,
    run_meta_for,
    write_module_params,
)
from reconfig_insmc.run_results import metrics_from_recording, salvage
from reconfig_insmc.schedule import Change, module_changes, parse_schedule, ScheduleError
from reconfig_insmc.supervisor import (
    describe_exit,
    DOMAIN_RANGE,
    DomainLease,
    LOCK_DIR,
    log_tail,
    Proc,
    raise_stopped,
    ros_environment,
    RunError,
    Stopped,
    Supervisor,
)

#: the public names of the runner, of its parts too (``from reconfig_insmc.runner import X``)
__all__ = [
    "Change", "DOMAIN_RANGE", "DomainLease", "EXIT_DEGRADED", "LOCK_DIR", "PROCESSES", "Proc",
    "Progress", "RunError", "SIM_DONE", "ScheduleError", "Stopped", "Supervisor",
    "module_changes", "params_file", "parse_schedule", "reconfiguration_demo", "report_ros",
    "ros_environment", "run", "run_meta_for", "write_module_params",
]

#: the simulator's exit codes of a run that went to its end: 0, and 3 (``degraded``: a module
#: was lost and never rejoined; ``reconfig_insmc.ros.common.EXIT_DEGRADED``)
SIM_DONE = (0, 3)
#: ``reconfig-insmc run``'s exit code of a degraded run
EXIT_DEGRADED = 3

#: how the nodes of a run are spread over processes (``run(processes=...)``)
PROCESSES = ("per-node", "one")


# --------------------------------------------------------------------------- a run
class Progress:
    def __init__(self, label: str, stream=sys.stderr):
        self.label, self.stream = label, stream
        self.tty = stream.isatty()
        self.last_pct = -10

    def __call__(self, line: str) -> None:
        try:
            _, t, total = line.split()
            t, total = float(t), float(total)
        except ValueError:
            return
        pct = int(100 * t / total) if total > 0 else 100
        if self.tty:
            width = 30
            done = int(width * min(t / total, 1.0))
            self.stream.write(
                f"\r{self.label} [{'#' * done}{'.' * (width - done)}] {t:6.2f}/{total:.2f} s sim"
            )
            self.stream.flush()
        elif pct >= self.last_pct + 25:
            self.last_pct = pct - pct % 25
            self.stream.write(f"{self.label}: {t:.2f}/{total:.2f} s sim\n")
            self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")


def run(
    config: str,
    controller: str,
    duration: float | None,
    mode: str,
    out: Path,
    domain_id: int | None = None,
    step_timeout: float = 2.0,
    startup_timeout: float = 90.0,
    quiet: bool = False,
    overwrite: bool = False,
    schedule: str = "",
    timeout_policy: str = "hold",
    processes: str = "per-node",
    realtime_priority: int = 0,
) -> dict:
    """
    One distributed run into ``out``; returns its metrics. Raises RunError, ConfigError.

    ``schedule`` ("4:c3,8:a"): at those sim times the simulator pauses and the runner stops and
    starts module nodes so that the arm becomes that configuration. An existing recording in
    ``out`` is kept unless ``overwrite`` (then it is replaced). ``processes``: ``per-node``
    (one process per node, the decentralized run) or ``one`` (every node in one ``arm_host``
    process, the fast run; a ``schedule`` moves its module nodes through their lifecycle
    transitions there). ``realtime_priority``: the nodes' SCHED_FIFO
    priority (0: normal scheduling).
    """
    if processes not in PROCESSES:
        raise RunError(f"processes must be {' or '.join(PROCESSES)}, got {processes!r}")
    cfg = load_arm_config(config)
    duration = cfg.simulation.duration if duration is None else float(duration)
    cfg = cfg.with_duration(duration)
    changes = parse_schedule(schedule, cfg, duration)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "run.mcap").exists() and not overwrite:
        raise RunError(
            f"{out / 'run.mcap'} exists: choose another --out, or pass --overwrite to replace it"
        )
    for stale in ("run.mcap", "metadata.yaml", "metrics.json", "timeseries.npz"):
        (out / stale).unlink(missing_ok=True)
    for m in cfg.modules:
        write_module_params(cfg, controller, out / "params" / f"{m.name}.yaml", only=m.name)
    for ch in changes:
        for m in ch.cfg.modules:
            write_module_params(ch.cfg, controller, params_file(out, m.name, ch.cfg), only=m.name)
    meta = run_meta_for(cfg, controller, duration, mode)
    if changes:
        meta["schedule"] = [
            {"t": c.t, "config": c.cfg.name, "config_path": str(c.cfg.path)} for c in changes
        ]
    main = threading.current_thread() is threading.main_thread()  # signals can only be set there
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {sig: signal.signal(sig, raise_stopped) for sig in stops} if main else {}
    opts = _Options(
        domain_id, step_timeout, startup_timeout, quiet, timeout_policy, processes,
        realtime_priority,
    )
    try:
        return _run(cfg, controller, duration, mode, out, meta, changes, opts)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@dataclass(frozen=True)
class _Options:
    """How :func:`run` runs: domain, timeouts, output, the simulator's timeout policy."""

    domain_id: int | None
    step_timeout: float
    startup_timeout: float
    quiet: bool
    timeout_policy: str
    processes: str = "per-node"
    realtime_priority: int = 0


def _run(cfg, controller, duration, mode, out, meta, changes, opts: _Options) -> dict:
    domain_id, quiet, timeout_policy = opts.domain_id, opts.quiet, opts.timeout_policy
    step_timeout, startup_timeout = opts.step_timeout, opts.startup_timeout
    with DomainLease(domain_id) as lease:
        sup = Supervisor(ros_environment(lease.domain_id), out / "logs")
        progress = Progress(f"{cfg.name}/{controller}/{mode}") if not quiet else None
        pauses: "queue.Queue[str]" = queue.Queue()

        def on_line(line: str) -> None:
            if line.startswith("paused "):
                pauses.put(line)
            elif progress is not None:
                progress(line)

        t_start = time.monotonic()
        specs: list = []  # --processes one: the nodes for arm_host
        modules: dict[str, Proc] = {}
        faults: list[str] = []

        def start_module(spec) -> None:
            modules[spec.namespace.strip("/")] = sup.start(
                spec.label, spec.role, spec.executable, spec.ros_args()
            )

        try:
            # the nodes, their names, parameters and files: the plan the launch files use too
            for spec in arm_plan(
                cfg,
                controller,
                mode,
                duration,
                record=True,
                output=out,
                step_timeout_s=step_timeout,
                startup_timeout_s=startup_timeout,
                timeout_policy=timeout_policy,
                changes=[(c.t, c.cfg) for c in changes],
                run_meta=meta,
                progress=True,
                realtime_priority=opts.realtime_priority,
            ):
                if opts.processes == "one":
                    specs.append(spec)
                    continue
                if spec.role == "module":
                    start_module(spec)
                    continue
                proc = sup.start(
                    spec.label,
                    spec.role,
                    spec.executable,
                    spec.ros_args(),
                    on_line=on_line if spec.role == "simulator" else None,
                )
                proc.expected_exit = True
                if spec.role == "recorder":
                    recorder = proc
                else:
                    sim = proc
            if specs:  # --processes one: every node in one arm_host process
                # the nodes of later arms too: arm_host moves them through their transitions
                # at the scheduled pauses (the runner starts and stops no process then)
                added, sched = host_schedule(
                    cfg, [(c.t, c.cfg) for c in changes], controller,
                    lambda name, c: params_file(out, name, c),
                )
                plan_path = out / "host_plan.json"
                plan_path.write_text(json.dumps(host_plan(specs + added, sched), indent=1) + "\n")
                sim = recorder = sup.start(
                    "arm_host",
                    "simulator",
                    "arm_host",
                    [],
                    on_line=on_line,
                    target=["-m", "reconfig_insmc.ros.arm_host", str(plan_path)],
                )
                sim.expected_exit = True
            plan = list(changes) if opts.processes != "one" else []  # arm_host's own
            current = [cfg]

            def on_pause() -> None:
                while True:
                    try:
                        line = pauses.get_nowait()
                    except queue.Empty:
                        return
                    try:
                        t_pause = float(line.split()[1])
                    except (IndexError, ValueError):
                        continue
                    if not plan or t_pause < plan[0].t - 1e-9:
                        continue  # a pause of the simulator's own (modules came or went)
                    ch = plan.pop(0)
                    stop, begin = module_changes(current[0], ch.cfg, controller)
                    if not quiet:
                        print(
                            f"t = {ch.t:g} s: re-assembling {current[0].name} -> {ch.cfg.name}"
                            f" (stop {', '.join(stop) or 'none'}; "
                            f"start {', '.join(begin) or 'none'})",
                            file=sys.stderr,
                            flush=True,
                        )
                    for name in stop:
                        p = modules.pop(name)
                        p.expected_exit = True
                        sup.stop(p)
                    for name in begin:
                        path = params_file(out, name, ch.cfg)
                        start_module(
                            module_node(ch.cfg, name, controller, path, f"@{ch.cfg.name}")
                        )
                    current[0] = ch.cfg

            _wait(
                sup,
                sim,
                recorder,
                startup_timeout + duration * 50 + 60 * (1 + len(changes)),
                on_pause,
                faults,
            )
        except BaseException:
            if threading.current_thread() is threading.main_thread():
                for sig in (
                    signal.SIGINT,
                    signal.SIGTERM,
                    signal.SIGHUP,
                ):  # finish the clean-up first
                    signal.signal(sig, signal.SIG_IGN)
            sup.stop_all()
            salvage(out / "run.mcap")
            raise
        finally:
            if progress:
                progress.done()
        sup.stop_all()
        wall = time.monotonic() - t_start
    try:
        m = metrics_from_recording(cfg, controller, duration, out, wall, lease.domain_id)
    except ValueError as exc:
        raise RunError(f"incomplete recording {out / 'run.mcap'}: {exc}") from None
    # a module whose law failed is a fault of the run, as a dead node is (its node lives on)
    events = [e for ep in m.get("episodes", [m]) for e in ep.get("events", [])]
    faults += [
        f"module {e['module']} lost: {e['detail']}"
        for e in events
        if e["kind"] == "module_lost" and "controller_failed" in e["detail"]
    ]
    if faults:
        m["faults"] = faults
    return m


def _wait(
    sup: Supervisor,
    sim: Proc,
    recorder: Proc,
    limit: float,
    on_pause=lambda: None,
    faults: list | None = None,
) -> None:
    """
    Wait until the simulator and the recorder have finished.

    A module node that dies is a fault
    the simulator handles (its timeout policy); it is reported in ``faults``, and the run goes
    on. The simulator or the recorder dying ends the run with a RunError.
    """
    end = time.monotonic() + limit
    faults = [] if faults is None else faults
    noted: set[int] = set()
    while True:
        on_pause()
        for p in sup.procs:
            code = p.popen.poll()
            if code is None or (code == 0 and p.expected_exit) or p.pid in noted:
                continue
            if p.role == "module":
                noted.add(p.pid)
                text = (
                    f"module_controller {p.label.removeprefix('module_')!r} (pid {p.pid}) "
                    f"{describe_exit(code)}; the simulator applies its timeout policy "
                    f"(log {p.log})"
                )
                faults.append(text)
                print(f"warning: {text}", file=sys.stderr, flush=True)
                continue
            if p is sim and code in SIM_DONE:
                continue
            if p is recorder and code == 0 and sim.popen.poll() is not None:
                return
            what = {"simulator": "plant_simulator", "recorder": "mcap_recorder"}[p.role]
            raise RunError(
                f"{what} {p.label!r} (pid {p.pid}) {describe_exit(code)}; "
                f"log {p.log}:\n{log_tail(p.log)}"
            )
        if sim.popen.poll() in SIM_DONE and recorder.popen.poll() in SIM_DONE:
            return
        if time.monotonic() > end:
            raise RunError(
                f"the run did not finish within {limit:.0f} s (logs in {sim.log.parent})"
            )
        time.sleep(0.05)


def report_ros(
    out: Path,
    duration: float,
    progress=None,
    mode: str = "lockstep",
    controllers: tuple[str, ...] | None = None,
) -> dict:
    """Run the four experiments through the ROS 2 nodes; figures from the MCAP recordings."""
    def one(c: str, ctrl: str, d: Path) -> dict:
        if progress:
            progress(
                f"running configuration {c.upper()} with {ctrl.upper()} through ROS 2 "
                f"({mode}, {duration:g} s)"
            )
        metrics = run(c, ctrl, duration, mode, d, overwrite=True)  # the report regenerates runs
        arrays, meta, _ = arrays_from_mcap(d / "run.mcap")
        return {"arrays": arrays, "meta": meta, "metrics": metrics}

    summary = run_experiments(out, one, controllers=controllers)
    reconfiguration_demo(out, duration, progress, mode)
    return summary


def reconfiguration_demo(
    out: Path,
    duration: float,
    progress: Callable[[str], None] | None = None,
    mode: str = "lockstep",
) -> dict:
    """
    Re-assemble A -> C3 -> A (2 -> 3 -> 2 modules) during one INSMC run.

    Three episodes of 0.4 ``duration`` each, into ``out/reconfiguration``; its figure is also
    ``out/fig4_reconfiguration.png``.
    """
    episode = round(0.4 * duration, 3)
    if progress:
        progress(
            "re-assembling A -> C3 -> A during one INSMC run through ROS 2 "
            f"({mode}, 3 x {episode:g} s)"
        )
    d = out / "reconfiguration"
    metrics = run(
        "a",
        "insmc",
        3 * episode,
        mode,
        d,
        overwrite=True,
        schedule=f"{episode:g}:c3,{2 * episode:g}:a",
        quiet=True,
    )
    shutil.copyfile(d / "fig_reconfiguration.png", out / "fig4_reconfiguration.png")
    return metrics
