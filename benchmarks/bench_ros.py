#!/usr/bin/env python3
"""
The targets of the system (issue 10) in one table, with PASS or MISS per row.

    . .venv/bin/activate
    export AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    python benchmarks/bench_ros.py                     # about 3-5 minutes
    python benchmarks/bench_ros.py --json /tmp/bench.json --out /tmp/bench_runs

One after the other (never concurrently, so they do not disturb each other):

* realtime A at 1 kHz, 10 s (``runner.run``): the achieved rate, the state-to-command latency
  p99, missed deadlines and overruns (from metrics.json);
* lockstep A and C6 (``config/config_c6.yaml``, 6 modules), 3 s: the multiple of real time
  (``ros.steps_per_s`` x control period);
* each ROS row twice: with every node in one ``arm_host`` process (``run --processes one``,
  the column the targets are judged on) and with one process per node (``--processes
  per-node``, the decentralized run);
* the in-process and Monte-Carlo rows from ``benchmarks/bench_inprocess.py``;
* realtime A -> C3 -> A at 1 kHz in one process (``run --processes one --schedule``): the
  longer re-assembly pause and the missed deadlines outside the pauses;
* the recorder: the messages each ROS run's ``/run_status`` announces against those in its
  recording (0 lost in every row);
* for each ROS row that misses its target, in either column, its floor: the same run with the
  plant, the output topics and the recorder switched off (``benchmarks/_common.py``);
  for a row of the one-process column also the same run without its recorder alone.

Nothing here is a test: the numbers depend on the machine and on its load (printed).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import FLOOR, finished_line, fmt, ros_env_defaults, run_patched  # noqa: E402
from reconfig_insmc.core.steal_time import StealMeter  # noqa: E402

#: the targets of the table (issue 10): key -> (label, comparison, target, unit)
TARGETS = {
    "realtime_rate_khz": ("realtime A at 1 kHz: achieved rate", ">=", 0.99, "kHz"),
    "realtime_latency_p99_us": ("realtime A: state-to-command latency p99", "<", 1000.0, "us"),
    "realtime_missed_pct": ("realtime A: missed deadlines", "<", 1.0, "%"),
    "realtime_overruns_pct": ("realtime A: overruns", "<", 1.0, "%"),
    "lockstep_a_x": ("lockstep A (2 modules)", ">=", 1.5, "x RT"),
    "lockstep_c6_x": ("lockstep C6 (6 modules)", ">=", 0.5, "x RT"),
    "inprocess_a_x": ("in-process A (bench_inprocess.py)", ">=", 10.0, "x RT"),
    "inprocess_c6_x": ("in-process C6 (bench_inprocess.py)", ">=", 5.0, "x RT"),
    "montecarlo_s": ("Monte-Carlo 100 x 2 x 10 s of A, 2 jobs", "<=", 120.0, "s"),
    "recorder_lost": ("recorder: messages lost, every ROS row", "<=", 0, "msgs"),
    "reassembly_pause_ms": (
        "realtime A -> C3 -> A: re-assembly pause (the longer)", "<=", 200.0, "ms"
    ),
    "reassembly_missed_pct": (
        "realtime A -> C3 -> A: missed deadlines (outside the pauses)", "<", 1.0, "%"
    ),
}


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return (
        int(f)
        if f.is_integer() and isinstance(v, str) and "." not in v and "e" not in v.lower()
        else f
    )


def ros_run(
    config: str,
    controller: str,
    duration: float,
    mode: str,
    out: Path,
    startup_timeout: float = 30.0,
    attempts: int = 2,
    processes: str = "one",
    schedule: str = "",
) -> dict:
    """
    One ``runner.run``; numbers from its metrics.json.

    When the simulator finished but the run still failed (the runner could not compute its
    metrics from the recording, a process exited badly at the end), the numbers come from the
    recording's final ``/run_status`` (the same values) and the failure is reported under
    ``metrics_error``. Any other failure (start-up, a dead process) is retried once and
    reported under ``errors``.
    """
    from reconfig_insmc.core.config import load_arm_config
    from reconfig_insmc.analysis.recordings import run_status
    from reconfig_insmc.bag import message_counts
    from reconfig_insmc.runner import run

    cfg = load_arm_config(config)
    h = cfg.simulation.control_period
    res = {"config": cfg.name, "modules": cfg.n, "mode": mode, "out": str(out), "errors": [],
           "processes": processes}
    ros, m = None, {}
    for attempt in range(1, attempts + 1):
        res["attempts"] = attempt
        t0 = time.monotonic()
        try:
            with StealMeter() as steal:  # the whole run, start-up included
                run(
                    config,
                    controller,
                    duration,
                    mode,
                    out,
                    startup_timeout=startup_timeout,
                    quiet=True,
                    overwrite=True,
                    processes=processes,
                    schedule=schedule,
                )
            res["run_steal_pct"] = steal.pct
            res["wall_outer_s"] = time.monotonic() - t0
            m = json.loads((out / "metrics.json").read_text())
            ros = m.get("ros", {})
            break
        except Exception as exc:  # noqa: BLE001 - RunError, ValueError, ...: see below
            res["wall_outer_s"] = time.monotonic() - t0
            err = f"attempt {attempt}: {exc.__class__.__name__}: {exc}"
        # the run failed or its analysis did: if the simulator finished, its /run_status holds
        # the numbers; otherwise (a start-up failure, a dead process) try again
        try:
            st = run_status(out / "run.mcap")
        except Exception:  # noqa: BLE001 - no readable recording
            st = {}
        if st.get("state") in ("finished", "failed") and st.get("steps_per_s"):
            res["metrics_error"] = err
            ros = {
                k: _num(v)
                for k, v in st.items()
                if not k.startswith("count:") and k not in ("events", "controllers", "aborted")
            }
            m = {"run_wall_time_s": res["wall_outer_s"], "aborted": "aborted" in st}
            break
        res["errors"].append(err)
    if ros is None:
        res["error"] = (
            res["errors"][-1] if res["errors"] else res.get("metrics_error", "no result")
        )
        return res
    sps = ros.get("steps_per_s")
    res.update(
        {
            "steps": ros.get("steps"),
            "steps_per_s": sps,
            "x_realtime": sps * h if sps else None,
            "us_per_step": 1e6 / sps if sps else None,
            "stepping_wall_s": ros.get("wall_time_s"),
            "run_wall_time_s": m.get("run_wall_time_s"),
            "state": ros.get("state"),
            "aborted": m.get("aborted", False),
        }
    )
    for k in (
        "latency_p50_us",
        "latency_p99_us",
        "latency_max_us",
        "missed_deadlines",
        "overruns",
        "start_late_p50_us",
        "start_late_p99_us",
        "cpu_steal_pct",
    ):
        if k in ros:
            res[k] = ros[k]
    if schedule:  # the re-assemblies: each pause (wall s, in parts), the commands stepped
        from reconfig_insmc.analysis.recordings import episodes

        res["pauses"] = ros.get("pauses") or []
        try:
            res["commands"] = sum(
                e["steps"] * len(e["modules"]) for e in episodes(out / "run.mcap")
            )
        except Exception as exc:  # noqa: BLE001
            res["episodes_error"] = f"{exc.__class__.__name__}: {exc}"
    try:
        counts = message_counts(out / "run.mcap")
        total = sum(counts.values())
        res["mcap_messages"] = total
        res["mcap_topics"] = len(counts)
        if res["run_wall_time_s"]:
            res["recorder_msgs_per_s_run"] = total / res["run_wall_time_s"]
        if res["stepping_wall_s"]:
            res["recorder_msgs_per_s_stepping"] = total / res["stepping_wall_s"]
        # what the simulator announced it sent against what the recording holds
        status = run_status(out / "run.mcap")
        announced = {
            k[len("count:"):]: int(v) for k, v in status.items() if k.startswith("count:")
        }
        res["recorder_lost"] = sum(max(0, n - counts.get(t, 0)) for t, n in announced.items())
    except Exception as exc:  # noqa: BLE001
        res["mcap_error"] = f"{exc.__class__.__name__}: {exc}"
    return res


# --------------------------------------------------------------------------- report
def verdict(key: str, value) -> str:
    """Return PASS or MISS for the measured ``value`` of target ``key``."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "MISS (no data)"
    _, op, target, _ = TARGETS[key]
    ok = {">=": value >= target, "<": value < target, "<=": value <= target}[op]
    return "PASS" if ok else "MISS"


def measured(res: dict, suffix: str = "") -> dict:
    """
    Return the value of every target row from the results (None where not measured).

    ``suffix``: "" for the ROS runs in one process, "_per_node" for those of one process per
    node (no in-process rows then).
    """
    rt, l2, l6 = (res.get(k + suffix, {}) for k in ("realtime_a", "lockstep_a", "lockstep_c6"))
    ip = res.get("inprocess", {}) if not suffix else {}

    def pct(n, of):
        return None if n is None or not of else 100.0 * n / of

    steps = rt.get("steps")
    ra = res.get("reassembly" + suffix, {})
    pauses = [p["wall_s"] for p in ra.get("pauses") or []]
    runs = [r for r in (rt, l2, l6, ra) if r]
    lost = [r.get("recorder_lost") for r in runs]
    mc = ip.get("montecarlo") or {}
    return {
        "realtime_rate_khz": rt["steps_per_s"] / 1000 if rt.get("steps_per_s") else None,
        "realtime_latency_p99_us": rt.get("latency_p99_us"),
        "realtime_missed_pct": pct(
            rt.get("missed_deadlines"), steps * rt.get("modules", 1) if steps else None
        ),
        "realtime_overruns_pct": pct(rt.get("overruns"), steps),
        "lockstep_a_x": l2.get("x_realtime"),
        "lockstep_c6_x": l6.get("x_realtime"),
        "inprocess_a_x": (ip.get("a") or {}).get("realtime_factor_median"),
        "inprocess_c6_x": (ip.get("c6") or {}).get("realtime_factor_median"),
        "montecarlo_s": mc.get("projected_wall_s"),
        "recorder_lost": None if not runs or None in lost else sum(lost),
        "reassembly_pause_ms": 1e3 * max(pauses) if pauses else None,
        # a step is never in a pause: every missed deadline is outside them
        "reassembly_missed_pct": pct(ra.get("missed_deadlines"), ra.get("commands")),
    }


def table(res: dict) -> str:
    """Return the one table of the targets, with PASS/MISS, then the floors and notes."""
    values, per_node = measured(res), measured(res, "_per_node")
    fmt_unit = {
        "kHz": ".3f", "us": ".0f", "%": ".2f", "x RT": ".2f", "s": ".0f", "msgs": "d", "ms": ".0f"
    }
    rows = []
    for key, (label, op, target, unit) in TARGETS.items():
        v, w = values[key], per_node[key]
        shown = "-" if v is None else f"{fmt(v, fmt_unit[unit])} {unit}"
        other = "-" if w is None else f"{fmt(w, fmt_unit[unit])} {unit} ({verdict(key, w)})"
        goal = f"{op.replace('>=', '≥').replace('<=', '≤')} {target:g} {unit}"
        rows.append((label, shown, goal, verdict(key, v), other))
    head = ("what", "measured", "target", "result", "one process per node")
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(5)]
    line = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |"  # noqa
    out = [line(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(r) for r in rows]
    out.append(
        "measured, result: every node in one arm_host process (run --processes one); "
        "last column: one process per node (--processes per-node)"
    )
    ra = res.get("reassembly", {})
    for p in ra.get("pauses") or []:
        out.append(
            f"realtime A -> C3 -> A, one process: the pause at {p['t']:g} s took "
            f"{p['wall_s'] * 1e3:.0f} ms (arm formed {p['arm_formed_s'] * 1e3:.0f}, plant "
            f"{p['plant_s'] * 1e3:.0f}, matched {p['matched_s'] * 1e3:.0f}, chunks "
            f"acknowledged {p['episode_s'] * 1e3:.0f} ms)"
        )
    for key, label in (("realtime_a", "one process"), ("realtime_a_per_node", "per node")):
        rt = res.get(key, {})
        if rt.get("steps"):
            out.append(
                f"realtime A, {label}: latency p50 {fmt(rt.get('latency_p50_us'), '.0f')} us; "
                f"{fmt(rt.get('missed_deadlines'), 'd')} of {rt['steps'] * rt['modules']} "
                f"commands missed their deadline, {fmt(rt.get('overruns'), 'd')} of "
                f"{rt['steps']} steps overran; steps started "
                f"{fmt(rt.get('start_late_p50_us'), '.0f')} us after their tick at the median, "
                f"{fmt(rt.get('start_late_p99_us'), '.0f')} us at p99; the hypervisor took "
                f"{fmt(rt.get('cpu_steal_pct'), '.1f')} % of the CPUs' time meanwhile (steal)"
            )
    steal = []
    for key, label in (
        ("realtime_a", "realtime A"), ("lockstep_a", "lockstep A"),
        ("lockstep_c6", "lockstep C6"), ("realtime_a_per_node", "per node: realtime A"),
        ("lockstep_a_per_node", "lockstep A"), ("lockstep_c6_per_node", "lockstep C6"),
    ):
        steal.append(f"{label} {fmt(res.get(key, {}).get('run_steal_pct'), '.1f')} %")
    ip = res.get("inprocess", {})
    for key, label in (("a", "in-process A"), ("c6", "C6"), ("montecarlo", "Monte-Carlo")):
        steal.append(f"{label} {fmt((ip.get(key) or {}).get('steal_pct'), '.1f')} %")
    out.append("steal (the CPU time the hypervisor took, share of both CPUs) during each row: "
               + ", ".join(steal))
    for key, label in (("lockstep_a", "lockstep A"), ("lockstep_c6", "lockstep C6"),
                       ("realtime_a", "realtime A")):
        for prefix, layout, what in (
            ("floor_", "one process per node", "without plant, outputs and recorder"),
            ("floor_one_", "one process", "without plant, outputs and recorder"),
            ("norec_one_", "one process", "without the recorder (plant and outputs on)"),
        ):
            f = res.get(prefix + key)
            if f:
                out.append(f"floor, {label}, {layout}, {what}: {f['text']}")
    for key in ("lockstep_a", "lockstep_c6", "realtime_a", "lockstep_a_per_node",
                "lockstep_c6_per_node", "realtime_a_per_node", "reassembly"):
        r = res.get(key, {})
        if r.get("error"):
            out.append(f"ERROR in {key}: {r['error']}")
        for e in r.get("errors", []) if not r.get("error") else []:
            out.append(f"note: {key} was retried: {e.splitlines()[0]}")
        if r.get("aborted"):
            out.append(f"WARNING: {key} aborted (see {r.get('out')})")
    if res.get("inprocess", {}).get("error"):
        out.append(f"ERROR in the in-process rows: {res['inprocess']['error']}")
    return "\n".join(out)


def _clean(v):
    """JSON without NaN/inf (as null)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def floor(config: str, controller: str, duration: float, mode: str, out: Path) -> dict:
    """
    Run the floor of a row of the per-node column: the plant, the outputs and the recorder off.

    The simulator is patched (``_common.PATCHES``: free_plant, no_outputs, no_clock) and no
    recorder runs; what is left is the messaging of the step itself.
    """
    res = run_patched(config, controller, duration, mode, out, processes="per-node")
    return finished_line(Path(res["log"]).read_text(), f"simulator exit {res['exit']}")


def floor_one(
    config: str, controller: str, duration: float, mode: str, out: Path,
    whatif: str = FLOOR, recorder: bool = False,
) -> dict:
    """
    Run the floor of a row of the one-process column: ``arm_host`` with the patches.

    The default switches the plant, the outputs and the recorder off, as :func:`floor` does;
    ``whatif=""`` with ``recorder=False`` is the run without its recorder alone.
    """
    res = run_patched(config, controller, duration, mode, out, whatif, recorder, "one")
    return finished_line(Path(res["log"]).read_text(), f"arm_host exit {res['exit']}")


def reassembly_row(controller: str, duration: float, out: Path) -> dict:
    """
    Run realtime A -> C3 -> A at 1 kHz in one process: three episodes of a third each.

    The row's numbers: the longer re-assembly pause (wall time from the pause to the next
    episode's start, in parts: ``pauses``) and the missed deadlines of the steps, all of which
    are outside the pauses, as a share of the commands stepped.
    """
    t1 = round(duration / 3, 3)
    return ros_run(
        "a", controller, duration, "realtime", out, processes="one",
        schedule=f"{t1:g}:c3,{2 * t1:g}:a",
    )


def inprocess_rows(duration: float, mc_samples: int) -> dict:
    """Run benchmarks/bench_inprocess.py (the in-process and Monte-Carlo rows); its numbers."""
    with tempfile.TemporaryDirectory() as d:
        js = Path(d) / "inprocess.json"
        cmd = [sys.executable, str(Path(__file__).with_name("bench_inprocess.py")),
               "--duration", f"{duration:g}", "--mc-samples", str(mc_samples), "--json", str(js)]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0 or not js.exists():
            return {"error": (p.stderr or p.stdout).strip().splitlines()[-1:] or ["failed"]}
        return json.loads(js.read_text())


def main(argv=None) -> int:
    """Run every row and print the table; return 0."""
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument(
        "--duration", type=float, default=3.0, help="sim seconds of the lockstep runs (default 3)"
    )
    ap.add_argument(
        "--realtime-duration", type=float, default=10.0,
        help="sim seconds of the realtime run (default 10)",
    )
    ap.add_argument("--controller", default="insmc", help="an installed law")
    ap.add_argument(
        "--out", type=Path, default=None, help="keep the runs here (default: a temp dir, removed)"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the numbers to this JSON file")
    ap.add_argument("--mc-samples", type=int, default=100,
                    help="drawn plants of the Monte-Carlo row (default 100, the target's own run; "
                    "fewer are projected to 100)")
    ap.add_argument("--no-floors", action="store_true", help="leave out the floors of missed rows")
    ap.add_argument("--no-inprocess", action="store_true",
                    help="leave out the in-process and Monte-Carlo rows")
    args = ap.parse_args(argv)
    if not (args.duration > 0 and args.realtime_duration > 0):
        ap.error("--duration and --realtime-duration must be > 0")
    ros_env_defaults()
    tmp = None
    if args.out is None:
        tmp = Path(tempfile.mkdtemp(prefix="bench_ros_"))
        out = tmp
    else:
        out = args.out
        out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    d = args.duration
    res: dict = {"duration_s": d, "realtime_duration_s": args.realtime_duration,
                 "controller": args.controller, "loadavg_start": os.getloadavg()}

    def step(msg):
        print(f"[{time.monotonic() - t_start:6.1f} s] {msg}", file=sys.stderr, flush=True)

    try:
        rd = args.realtime_duration
        for suffix, processes in (("", "one"), ("_per_node", "per-node")):
            step(f"realtime 1 kHz, config A, {rd:g} s, processes {processes}")
            res["realtime_a" + suffix] = ros_run(
                "a", args.controller, rd, "realtime", out / f"realtime_a{suffix}",
                processes=processes,
            )
            step(f"lockstep, config A, {d:g} s, processes {processes}")
            res["lockstep_a" + suffix] = ros_run(
                "a", args.controller, d, "lockstep", out / f"lockstep_a{suffix}",
                processes=processes,
            )
            step(f"lockstep, config C6 (6 modules), {d:g} s, processes {processes}")
            res["lockstep_c6" + suffix] = ros_run(
                "c6", args.controller, d, "lockstep", out / f"lockstep_c6{suffix}",
                processes=processes,
            )
        step(f"realtime 1 kHz, A -> C3 -> A, {rd:g} s, one process")
        res["reassembly"] = reassembly_row(args.controller, rd, out / "reassembly")
        if not args.no_inprocess:
            step("in-process and Monte-Carlo rows: benchmarks/bench_inprocess.py")
            res["inprocess"] = inprocess_rows(10.0, args.mc_samples)
        if not args.no_floors:
            rt_rows = ("realtime_rate_khz", "realtime_latency_p99_us", "realtime_missed_pct",
                       "realtime_overruns_pct")
            for prefix, suffix, run_floor in (("floor_", "_per_node", floor),
                                              ("floor_one_", "", floor_one)):
                values = measured(res, suffix)
                for key, cfg, mode, dur, rows in (
                    ("realtime_a", "a", "realtime", args.realtime_duration, rt_rows),
                    ("lockstep_a", "a", "lockstep", d, ("lockstep_a_x",)),
                    ("lockstep_c6", "c6", "lockstep", d, ("lockstep_c6_x",)),
                ):
                    if any(verdict(k, values[k]) != "PASS" for k in rows):
                        step(f"floor of {key}{suffix}: no plant, no outputs, no recorder")
                        res[prefix + key] = run_floor(
                            cfg, args.controller, dur, mode, out / (prefix + key)
                        )
                        if run_floor is floor_one:  # and what the recorder alone costs
                            step(f"{key}{suffix} without its recorder")
                            res["norec_one_" + key] = floor_one(
                                cfg, args.controller, dur, mode, out / ("norec_one_" + key),
                                whatif="",
                            )
        res["loadavg_end"] = os.getloadavg()
        res["bench_wall_s"] = time.monotonic() - t_start
        res["verdicts"] = {k: verdict(k, v) for k, v in measured(res).items()}
        res["verdicts_per_node"] = {
            k: verdict(k, v) for k, v in measured(res, "_per_node").items() if v is not None
        }
        print(table(res))
        print(
            f"(load average {res['loadavg_start'][0]:.1f} at the start, "
            f"{res['loadavg_end'][0]:.1f} at the end, on {os.cpu_count()} CPUs; "
            f"{res['bench_wall_s']:.0f} s)"
        )
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(_clean(res), indent=2, default=str) + "\n")
            print(f"wrote {args.json}")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
