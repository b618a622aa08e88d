#!/usr/bin/env python3
"""
Where the time of a distributed run goes: the plant_simulator under cProfile, CPU per process.

    . .venv/bin/activate
    export AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    python benchmarks/profile_lockstep.py                          # config A, lockstep, 3 s
    python benchmarks/profile_lockstep.py --config c6 --duration 2 # the generated 6-module arm
    python benchmarks/profile_lockstep.py --mode realtime --profile none
    python benchmarks/profile_lockstep.py --profile joint1         # profile a module_controller

Starts the same processes as ``reconfig_insmc.runner.run`` (recorder, one module_controller
per module, plant_simulator; own ROS domain, localhost discovery) with the runner's
``DomainLease``, ``Supervisor``, ``ros_environment`` and ``write_module_params``, but runs one of
them as ``python -m cProfile -o FILE -m reconfig_insmc.ros.<node> --ros-args ...``. Meanwhile
it samples every process's CPU time from /proc, so the report shows which process uses the
machine's two cores, per control step.

Report: steps/s of the run (from its /run_status), CPU us per step of every process, and, for
the profiled simulator, how each step's wall time splits between the reference/plant
(``SimulationCore.observe`` / ``apply``), publishing, and waiting for the modules' commands
(``spin_until``), then the top functions by tottime. cProfile slows Python code down (the plant
more than the waiting), so compare the shares, not the absolute speed, with bench_ros.py.
"""

from __future__ import annotations

import argparse
import io
import os
import pstats
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ros_env_defaults, write_six_module_config  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime
    except (OSError, IndexError, ValueError):
        return None


class CpuSampler(threading.Thread):
    """
    Sample every process's CPU time every 50 ms, with the sample times.

    A process that ends loses at most its last 50 ms.
    """

    def __init__(self, procs):
        super().__init__(daemon=True)
        self.procs, self.stop = procs, threading.Event()
        self.history: dict[str, list[tuple[float, float]]] = {}

    @property
    def cpu(self) -> dict[str, float]:
        return {k: v[-1][1] for k, v in self.history.items() if v}

    def run(self):
        while not self.stop.is_set():
            for p in list(self.procs):
                c = cpu_seconds(p.pid)
                if c is not None:
                    self.history.setdefault(p.label, []).append((time.monotonic(), c))
            self.stop.wait(0.05)

    def at(self, label: str, t: float) -> float | None:
        """CPU seconds of a process at wall time t (linear between samples)."""
        h = self.history.get(label) or []
        if not h or t < h[0][0] or t > h[-1][0]:
            return None
        for (t0, c0), (t1, c1) in zip(h, h[1:]):
            if t0 <= t <= t1:
                return c0 if t1 == t0 else c0 + (c1 - c0) * (t - t0) / (t1 - t0)
        return h[-1][1]


class ProgressWindow:
    """
    Keep the wall and sim time of the simulator's first and last ``progress`` lines.

    That is the stepping phase, without start-up and shutdown.
    """

    def __init__(self):
        self.first = self.last = None

    def __call__(self, line: str) -> None:
        try:
            t = float(line.split()[1])
        except (IndexError, ValueError):
            return
        now = time.monotonic()
        if self.first is None:
            self.first = (now, t)
        self.last = (now, t)


WHATIF_SCRIPT = Path(__file__).resolve().parent / "_whatif_simulator.py"


def start_node(
    sup,
    label: str,
    role: str,
    module: str,
    ros_args: list[str],
    prof: Path | None = None,
    whatif: str = "",
    on_line=None,
):
    """Supervisor.start, optionally under cProfile and (the simulator) with what-if patches."""
    target = [str(WHATIF_SCRIPT)] if whatif else ["-m", f"reconfig_insmc.ros.{module}"]
    prefix = ["-m", "cProfile", "-o", str(prof)] if prof is not None else []
    return sup.start(
        label,
        role,
        module,
        ros_args,
        on_line=on_line,
        target=prefix + target,
        extra_env={"BENCH_WHATIF": whatif} if whatif else None,
    )


def run_profiled(
    config: str,
    controller: str,
    duration: float,
    mode: str,
    out: Path,
    profile: str,
    startup_timeout: float = 60.0,
    whatif: str = "",
    recorder: bool = True,
) -> dict:
    from reconfig_insmc.core.config import load_arm_config
    from reconfig_insmc.ros.mcap_recorder import ros_args as recorder_args
    from reconfig_insmc.runner import (
        DomainLease,
        Supervisor,
        ros_environment,
        run_meta_for,
        write_module_params,
    )

    cfg = load_arm_config(config).with_duration(duration)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("run.mcap", "metadata.yaml"):
        (out / stale).unlink(missing_ok=True)
    params = {}
    for m in cfg.modules:  # like the runner: each module gets its own section only
        params[m.name] = out / "params" / f"{m.name}.yaml"
        try:
            write_module_params(cfg, controller, params[m.name], only=m.name)
        except TypeError:  # an older runner without ``only``
            write_module_params(cfg, controller, params[m.name])
    meta = run_meta_for(cfg, controller, duration, mode)
    prof = out / f"{profile}.prof"
    prof.unlink(missing_ok=True)
    res = {
        "config": cfg.name,
        "modules": cfg.n,
        "mode": mode,
        "profiled": profile,
        "whatif": whatif,
        "out": str(out),
    }
    with DomainLease() as lease:
        sup = Supervisor(ros_environment(lease.domain_id), out / "logs")
        sampler = CpuSampler(sup.procs)
        sampler.start()
        window = ProgressWindow()
        t0 = time.monotonic()
        try:
            rec = None
            if recorder:
                rec = sup.start(
                    "mcap_recorder",
                    "recorder",
                    "mcap_recorder",
                    recorder_args(str(out / "run.mcap"), [m.name for m in cfg.modules], meta)[1:],
                )
            for m in cfg.modules:
                a = [
                    "-r",
                    f"__ns:=/{m.name}",
                    "-r",
                    "__node:=controller",
                    "--params-file",
                    str(params[m.name]),
                ]
                if profile == m.name:
                    start_node(sup, f"module_{m.name}", "module", "module_controller", a, prof)
                else:
                    sup.start(f"module_{m.name}", "module", "module_controller", a)
            a = [
                "-p",
                f"config:={cfg.path}",
                "-p",
                f"mode:={mode}",
                "-p",
                f"duration_s:={duration}",
                "-p",
                f"startup_timeout_s:={startup_timeout}",
                "-p",
                "progress:=true",
            ]
            if not recorder:
                a += ["-p", "expected_recorders:=0"]
            if profile == "simulator" or whatif:
                sim = start_node(
                    sup,
                    "plant_simulator",
                    "simulator",
                    "plant_simulator",
                    a,
                    prof if profile == "simulator" else None,
                    whatif,
                    on_line=window,
                )
            else:
                sim = sup.start(
                    "plant_simulator", "simulator", "plant_simulator", a, on_line=window
                )
            limit = startup_timeout + 100 * duration + 60
            code = sim.popen.wait(timeout=limit)
            res["simulator_exit"] = code
            try:
                res["recorder_exit"] = rec.popen.wait(timeout=30) if rec else None
            except subprocess.TimeoutExpired:
                res["recorder_exit"] = "timeout"
            res["simulator_log"] = str(sim.log)
        finally:
            sampler.stop.set()
            sampler.join(timeout=1)
            sup.stop_all()  # the modules (and anything left), by PID
        res["wall_s"] = time.monotonic() - t0
    res["cpu_s"] = dict(sampler.cpu)
    # CPU per step while stepping (between the first and last progress lines)
    res["stepping_cpu_us_per_step"] = {}
    if window.first and window.last and window.last[1] > window.first[1]:
        (w0, s0), (w1, s1) = window.first, window.last
        steps = (s1 - s0) / cfg.simulation.control_period
        res["window"] = {
            "wall_s": w1 - w0,
            "steps": steps,
            "wall_us_per_step": 1e6 * (w1 - w0) / steps,
        }
        for label in sampler.history:
            c0, c1 = sampler.at(label, w0), sampler.at(label, w1)
            if c0 is not None and c1 is not None:
                res["stepping_cpu_us_per_step"][label] = 1e6 * (c1 - c0) / steps
    from reconfig_insmc.analysis.recordings import run_status

    try:
        st = run_status(out / "run.mcap")
    except Exception as exc:  # noqa: BLE001
        st = {"error": str(exc)}
    res["status"] = {
        k: v
        for k, v in st.items()
        if not k.startswith("count:") and k not in ("events", "controllers")
    }
    res["prof"] = str(prof) if prof.exists() else None
    return res


def run_host_script(
    config: str,
    controller: str,
    duration: float,
    mode: str,
    out: Path,
    script: Path,
    args: tuple = (),
    extra_env: dict | None = None,
    recorder: bool = True,
    startup_timeout: float = 60.0,
) -> dict:
    """
    Run every node in one ``arm_host`` process, started as ``script PLAN.json [args]``.

    The same plan as ``reconfig-insmc run --processes one`` (``launch_plan.arm_plan``, without
    the recorder if not ``recorder``); ``script`` patches what it measures and runs
    ``arm_host`` with the plan. Returns the exit code and the log of the process.
    """
    import json

    from reconfig_insmc.core.config import load_arm_config
    from reconfig_insmc.launch_plan import arm_plan, host_plan, write_params_file
    from reconfig_insmc.runner import DomainLease, Supervisor, ros_environment

    cfg = load_arm_config(config).with_duration(duration)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("run.mcap", "metadata.yaml"):
        (out / stale).unlink(missing_ok=True)
    specs = arm_plan(
        cfg, controller, mode, duration, record=recorder, output=out,
        startup_timeout_s=startup_timeout, progress=True,
    )
    for spec in specs:
        write_params_file(spec)
    plan = out / "host_plan.json"
    plan.write_text(json.dumps(host_plan(specs), indent=1) + "\n")
    res = {"config": cfg.name, "mode": mode, "recorder": recorder, "out": str(out)}
    with DomainLease() as lease:
        sup = Supervisor(ros_environment(lease.domain_id), out / "logs")
        try:
            proc = sup.start(
                "arm_host", "simulator", "arm_host", [],
                target=[str(script), str(plan), *map(str, args)],
                extra_env=extra_env,
            )
            res["exit"] = proc.popen.wait(timeout=startup_timeout + 100 * duration + 60)
            res["log"] = str(proc.log)
        finally:
            sup.stop_all()
    return res


def run_host_whatif(
    config: str,
    controller: str,
    duration: float,
    mode: str,
    out: Path,
    whatif: str = "",
    recorder: bool = True,
    startup_timeout: float = 60.0,
) -> dict:
    """
    Run every node in one ``arm_host`` process, the simulator with the what-if patches.

    :func:`run_host_script` with ``_whatif_simulator.py`` and ``BENCH_WHATIF=whatif``.
    """
    res = run_host_script(
        config, controller, duration, mode, out, WHATIF_SCRIPT,
        extra_env={"BENCH_WHATIF": whatif}, recorder=recorder, startup_timeout=startup_timeout,
    )
    res["whatif"] = whatif
    return res


INTERESTING = (
    "observe",
    "apply",
    "publish_step",
    "publish_outputs",
    "spin_until",
    "flush",
    "progress",
)


def simulator_breakdown(prof: Path, steps: int) -> list[tuple[str, float, float]]:
    """Return the cumtime of the step loop's callees (Lockstep/Realtime.run), per step."""
    st = pstats.Stats(str(prof))
    loop_ct = 0.0
    parts: dict[str, float] = {}
    stats = st.stats  # type: ignore[attr-defined]
    for (fname, line, func), (cc, nc, tt, ct, callers) in stats.items():
        if func == "run" and fname.endswith("sim_stepping.py"):
            loop_ct += ct
        for (cf, cl, cfunc), v in callers.items():
            if cfunc == "run" and cf.endswith("sim_stepping.py"):
                name = func if func in INTERESTING else "other"
                parts[name] = parts.get(name, 0.0) + v[3]
    rows = [("step loop (Lockstep/Realtime.run)", loop_ct, 1e6 * loop_ct / max(steps, 1))]
    for name, ct in sorted(parts.items(), key=lambda kv: -kv[1]):
        rows.append((name, ct, 1e6 * ct / max(steps, 1)))
    return rows


def top(prof: Path, n: int, key: str) -> str:
    s = io.StringIO()
    pstats.Stats(str(prof), stream=s).sort_stats(key).print_stats(n)
    return s.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument(
        "--config", default="a", help="a, b, c3, c6 (generated 6-module arm) or a path"
    )
    ap.add_argument("--controller", default="insmc", help="an installed law")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    ap.add_argument(
        "--profile",
        default="simulator",
        help="'simulator', a module name (e.g. joint1) or 'none' (default simulator)",
    )
    ap.add_argument(
        "--out", type=Path, default=None, help="run directory (default: a new temp dir, kept)"
    )
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument(
        "--what-if",
        default="",
        help="simulator patches of benchmarks/_whatif_simulator.py, "
        "comma-separated: free_plant, no_outputs, no_clock (timing experiments only)",
    )
    args = ap.parse_args(argv)
    ros_env_defaults()
    out = args.out or Path(tempfile.mkdtemp(prefix="profile_lockstep_"))
    config = args.config
    if config == "c6":
        config = str(write_six_module_config(out / "c6"))
    res = run_profiled(
        config, args.controller, args.duration, args.mode, out, args.profile, whatif=args.what_if
    )
    st = res["status"]
    steps = int(float(st.get("steps", 0) or 0))
    sps = float(st.get("steps_per_s", "nan"))
    print(
        f"{res['config']} ({res['modules']} modules), {args.mode}, {args.duration:g} s, "
        f"profiled: {args.profile}"
        + (f", what-if: {args.what_if}" if args.what_if else "")
        + f"; run dir {out}"
    )
    print(
        f"  simulator exit {res.get('simulator_exit')}, recorder exit "
        f"{res.get('recorder_exit')}, state "
        f"{st.get('state')}: {steps} steps at {sps:.0f} steps/s ({sps / 1000:.2f} x real time "
        "at 1 kHz)"
        + (" -- slowed by cProfile" if args.profile != "none" else "")
    )
    for k in ("latency_p50_us", "latency_p99_us", "missed_deadlines", "overruns"):
        if k in st:
            print(f"  {k}: {st[k]}")
    win = res.get("window")
    cpu_step = res["stepping_cpu_us_per_step"]
    if win:
        print(
            f"  CPU per process while stepping ({win['steps']:.0f} steps in "
            f"{win['wall_s']:.2f} s wall, "
            f"{win['wall_us_per_step']:.0f} us/step; 2 cores = "
            f"{2 * win['wall_us_per_step']:.0f} CPU-us per step "
            f"available), and over the whole run incl. start-up:"
        )
    else:
        print("  CPU per process over the whole run incl. start-up (no progress window):")
    total, total_step = 0.0, 0.0
    for label, c in sorted(res["cpu_s"].items(), key=lambda kv: -kv[1]):
        total += c
        cs = cpu_step.get(label)
        total_step += cs or 0.0
        print(
            f"    {label:18s} {cs if cs is not None else float('nan'):7.0f} CPU-us/step   "
            f"(whole run {c:6.2f} CPU s)"
        )
    print(f"    {'total':18s} {total_step:7.0f} CPU-us/step   (whole run {total:6.2f} CPU s)")
    if res["prof"]:
        if args.profile == "simulator":
            print("  plant_simulator step loop, cumulative time of its callees:")
            rows = simulator_breakdown(Path(res["prof"]), steps)
            loop = rows[0][1] or float("nan")
            for name, ct, us in rows:
                print(f"    {name:32s} {ct:7.2f} s  {us:7.0f} us/step  {100 * ct / loop:5.1f} %")
        print(f"  top {args.top} by tottime ({res['prof']}):")
        print(top(Path(res["prof"]), args.top, "tottime"))
    elif args.profile != "none":
        print(f"  no profile written (see {out}/logs)")
    return 0 if res.get("simulator_exit") == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
