#!/usr/bin/env python3
"""
Speed of the in-process simulation against its targets, and where its time goes.

    python benchmarks/bench_inprocess.py                 # the target rows, PASS/MISS (make bench)
    python benchmarks/bench_inprocess.py --skip-mc       # ... without the Monte-Carlo row
    python benchmarks/bench_inprocess.py --split         # config A, INSMC, 10 s: the split
    python benchmarks/bench_inprocess.py --split --duration 3 --config c3 --profile
    python benchmarks/bench_inprocess.py --json /tmp/inprocess.json

Target rows (the default), each a multiple of real time from ``counters.wall_time_s`` of
``simulate`` (the loop itself, without the set-up), the median and the best of ``--repeat`` (5)
runs, each run cold (the process's shared references cleared first, so the inverse kinematics
is computed as in a single run):

* in-process A, INSMC, 10 s: target >= 10x;
* in-process C6 (config/config_c6.yaml, 6 modules), INSMC, 10 s: target >= 5x;
* Monte-Carlo throughput: ``analysis.montecarlo.run_montecarlo`` on A with ``--mc-samples``
  drawn plants x 2 controllers x 10 s in 2 worker processes, in simulated seconds per wall
  second (its pool's wall time, process start-up included); target: 100 samples x 2
  controllers x 10 s in <= 2 min, i.e. >= 16.7 sim s per wall s.

Each row also gives the CPU-time multiple of the same runs (less sensitive to other load on a
shared machine) and the load average is printed; PASS/MISS is judged on the median wall-time
multiple.

``--split``: the full run ``simulate(load_arm_config(CONFIG), CONTROLLER, DURATION)``, then the
same run split into its parts, each replayed on the full run's recording, one after the other in
this process (so the percentages compare like with like):

* control loop only: the reference track (IK at its knots) at every t_k and the module controllers
  stepped on the recorded measurements, no plant;
* reference only (the track: IK, interpolation, the desired end-effector position the loop
  records);
* controllers only;
* simulator side: ``SimulationCore.observe`` + ``apply`` (reference, measurements, plant
  integration) with the recorded (held) commands -- what the ROS plant_simulator computes per
  step; only this public API is used, so the script survives changes inside plant.py.

"plant" = the observe/apply replay minus the reference replay (so it includes building the
measurement objects and the recorded row); "other" is the rest of the full loop (the loop
itself, the Recorder). The replays check themselves against the recording (same commands, same
references, same states), so the split is of the very same computation. A short warm-up run
comes first; ``--repeat N`` keeps the fastest of N rounds of each part. ``--profile``: cProfile
of one more full run, the top 15 functions by tottime.

No speed is asserted: the numbers are for comparing, on one machine, within one invocation.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import fmt  # noqa: E402
from reconfig_insmc.core.steal_time import StealMeter  # noqa: E402
from reconfig_insmc.core.config import load_arm_config  # noqa: E402
from reconfig_insmc.core.controllers import (  # noqa: E402
    JointReference,
    ModuleMeasurement,
)
from reconfig_insmc.core.simulation import (  # noqa: E402
    ReferenceTrack,
    SimulationCore,
    clear_shared_tracks,
    module_law,
    simulate,
)

TARGET_A = 10.0  # x real time, in-process A
TARGET_C6 = 5.0  # x real time, in-process C6
MC_SAMPLES, MC_CONTROLLERS, MC_DURATION, MC_JOBS = 100, 2, 10.0, 2
MC_LIMIT_S = 120.0  # wall seconds for the whole Monte-Carlo
MC_TWO = ("smc", "insmc")  #: the Monte-Carlo row's laws (its target is for these two)
MC_FOUR = ("smc", "insmc", "pid", "adrc")
MC_LAWS_RATIO = 2.2  #: four laws may take at most this multiple of two (issue 26)


# --------------------------------------------------------------------------- the parts
def full_run(cfg, controller: str, duration: float) -> dict:
    t0 = time.perf_counter()
    arrays, events, counters = simulate(cfg, controller, duration)
    wall_outer = time.perf_counter() - t0
    h = cfg.simulation.control_period
    steps = int(counters.get("control_steps", len(arrays["t"])))
    wall = float(counters.get("wall_time_s", wall_outer))  # the loop itself, without set-up
    return {
        "arrays": arrays,
        "events": events,
        "counters": counters,
        "steps": steps,
        "sim_s": steps * h,
        "wall_s": wall,
        "wall_with_setup_s": wall_outer,
    }


def _recorded_inputs(arrays: dict):
    meas = [
        [ModuleMeasurement(float(a), float(b), float(c), float(d)) for a, b, c, d in zip(*row)]
        for row in zip(arrays["q"], arrays["dq"], arrays["theta_m"], arrays["dtheta_m"])
    ]
    refs = [
        [JointReference(float(a), float(b), float(c)) for a, b, c in zip(*row)]
        for row in zip(arrays["q_ref"], arrays["dq_ref"], arrays["ddq_ref"])
    ]
    return meas, refs


def time_controllers(cfg, controller: str, arrays: dict) -> dict:
    """Step the module controllers on the recorded measurements and references."""
    h = cfg.simulation.control_period
    meas, refs = _recorded_inputs(arrays)
    ctrls = [module_law(m, controller, h) for m in cfg.modules]
    ts = [float(t) for t in arrays["t"]]
    out = [None] * len(ts)
    t0 = time.perf_counter()
    for k, t in enumerate(ts):
        out[k] = [c.step(m, r, t) for c, m, r in zip(ctrls, meas[k], refs[k])]
    wall = time.perf_counter() - t0
    lim = np.array([m.torque_limit for m in cfg.modules])
    u = np.clip(np.array(out, dtype=float).reshape(len(ts), cfg.n), -lim, lim)
    return {
        "wall_s": wall,
        "check_max_abs_du_nm": float(np.max(np.abs(u - arrays["u"]))) if len(ts) else 0.0,
    }


def time_reference(cfg, arrays: dict) -> dict:
    """Run the task planner: the reference track (IK at its knots, interpolated between)."""
    track = ReferenceTrack(cfg)
    n = len(arrays["t"])
    yr = [None] * n
    t0 = time.perf_counter()
    for k in range(n):
        yr[k] = track.row(k)[0]
    wall = time.perf_counter() - t0
    err = float(np.max(np.abs(np.array(yr) - arrays["q_ref"]))) if n else 0.0
    return {"wall_s": wall, "check_max_abs_dq_ref_rad": err}


def time_plant_and_reference(cfg, arrays: dict) -> dict:
    """
    ``SimulationCore.observe`` + ``apply`` at every step, commands from the recording.

    This is the simulator's side of the loop, exactly what the ROS ``plant_simulator`` runs per
    step (reference/IK, measurements, plant integration, the recorded row) without the
    controllers; the plant's own share is this minus the reference-only replay. Only the
    public SimulationCore API is used, so it survives changes inside plant.py.
    """
    core = SimulationCore(cfg)
    us = [[float(x) for x in row] for row in arrays["u"]]
    qs = [None] * len(us)
    plant = core.plant
    steps0 = getattr(plant, "plant_steps", 0)
    t0 = time.perf_counter()
    for k, u in enumerate(us):
        _, meas, _ = core.observe(k)
        core.apply(k, u, meas)
        qs[k] = meas
    wall = time.perf_counter() - t0
    res = {"wall_s": wall, "plant_steps": getattr(plant, "plant_steps", 0) - steps0}
    q = np.array([[m.q for m in row] for row in qs]).reshape(len(us), cfg.n)
    res["check_max_abs_dq_rad"] = float(np.max(np.abs(q - arrays["q"]))) if len(us) else 0.0
    return res


def profile_run(
    cfg, controller: str, duration: float, top: int = 15, out: Path | None = None
) -> str:
    prof = cProfile.Profile()
    prof.enable()
    simulate(cfg, controller, duration)
    prof.disable()
    if out is not None:
        prof.dump_stats(str(out))
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(top)
    return s.getvalue()


# --------------------------------------------------------------------------- main
def measure(cfg, controller: str, duration: float, repeat: int = 3) -> dict:
    """All timings, each the fastest of ``repeat`` (the full run and the replays interleaved)."""
    best: dict = {}
    checks: dict = {}
    full = None
    # warm-up: the first run in a process is markedly slower (caches, allocator, clock ramp)
    simulate(cfg, controller, min(0.5, duration))
    for _ in range(max(1, repeat)):
        f = full_run(cfg, controller, duration)
        if full is None or f["wall_s"] < full["wall_s"]:
            full = f
        parts = {
            "reference": lambda: time_reference(cfg, f["arrays"]),
            "controllers": lambda: time_controllers(cfg, controller, f["arrays"]),
        }
        for name, fn in parts.items():
            r = fn()
            best[name] = min(best.get(name, np.inf), r["wall_s"])
            checks.update({f"{name}:{k}": v for k, v in r.items() if k.startswith("check")})
        r = time_plant_and_reference(cfg, f["arrays"])
        best["simulator"] = min(best.get("simulator", np.inf), r["wall_s"])
        checks.update({f"simulator:{k}": v for k, v in r.items() if k.startswith("check")})
    h = cfg.simulation.control_period
    steps = full["steps"]
    wall = full["wall_s"]
    control_loop = best["reference"] + best["controllers"]
    plant = best["simulator"] - best["reference"]  # observe/apply minus the IK
    plant_steps = int(full["counters"].get("plant_steps", -1))
    res = {
        "config": cfg.name,
        "modules": cfg.n,
        "controller": controller,
        "duration_s": duration,
        "control_period_s": h,
        "plant_step_s": cfg.simulation.plant_step,
        "control_steps": steps,
        "plant_steps": plant_steps,
        "aborted": full["counters"].get("aborted"),
        "events": len(full["events"]),
        "sim_s": full["sim_s"],
        "wall_s": wall,
        "realtime_factor": full["sim_s"] / wall if wall > 0 else None,
        "us_per_control_step": 1e6 * wall / steps if steps else None,
        "us_per_plant_step": 1e6 * plant / plant_steps if plant_steps > 0 else None,
        "control_loop_only_wall_s": control_loop,
        "control_loop_only_realtime_factor": (
            full["sim_s"] / control_loop if control_loop > 0 else None
        ),
        "simulator_side_realtime_factor": (
            full["sim_s"] / best["simulator"] if best["simulator"] > 0 else None
        ),
        "parts_wall_s": {k: float(v) for k, v in best.items()},
        "plant_by_difference_wall_s": wall - control_loop,
        "checks": checks,
        "repeat": repeat,
    }
    split = {
        "plant": plant,
        "controllers": best["controllers"],
        "reference (IK)": best["reference"],
    }
    split["other (loop, recorder)"] = wall - sum(split.values())
    res["split_percent"] = {k: 100.0 * v / wall for k, v in split.items()}
    res["split_us_per_step"] = {k: 1e6 * v / steps for k, v in split.items()} if steps else {}
    return res


def report(res: dict) -> str:
    L = []
    L.append(
        f"in-process simulation: config {res['config']} ({res['modules']} modules), "
        f"{res['controller']}, "
        f"{res['duration_s']:g} s sim, control period {1e3 * res['control_period_s']:g} ms, "
        f"plant step {1e3 * res['plant_step_s']:g} ms"
    )
    if res["aborted"]:
        L.append(f"  WARNING: the run aborted: {res['aborted']}")
    L.append(
        f"  speed                 {fmt(res['realtime_factor'], '.3f')} x real time "
        f"({res['sim_s']:.3f} sim s in {res['wall_s']:.3f} wall s)"
    )
    L.append(f"  control steps         {res['control_steps']}")
    L.append(f"  plant steps           {res['plant_steps']}")
    L.append(
        f"  wall per control step {fmt(res['us_per_control_step'], '.1f')} us"
        f"   (plant share per plant step: {fmt(res['us_per_plant_step'], '.1f')} us)"
    )
    L.append(
        f"  control loop only (IK + controllers on the recorded measurements, no plant): "
        f"{fmt(res['control_loop_only_realtime_factor'], '.2f')} x real time"
    )
    L.append(
        "  simulator side only (SimulationCore.observe + apply, recorded commands, "
        "no controllers): "
        f"{fmt(res['simulator_side_realtime_factor'], '.2f')} x real time"
    )
    L.append(
        "  split of the full run's wall time (each part replayed alone on the recording;"
        " plant = observe/apply - reference):"
    )
    for k, pct in res["split_percent"].items():
        L.append(
            f"    {k:24s} {pct:6.1f} %   "
            f"{res['split_us_per_step'].get(k, float('nan')):8.1f} us/step"
        )
    if res["split_percent"]["other (loop, recorder)"] < -2.0:
        L.append(
            "    (negative 'other': the machine's noise made a replay slower than the whole run; "
            "use a larger --repeat)"
        )
    L.append(
        f"    plant by difference (full - control loop only): "
        f"{100.0 * res['plant_by_difference_wall_s'] / res['wall_s']:.1f} %"
    )
    L.append(
        "  replay checks: " + ", ".join(f"{k} = {fmt(v, '.2g')}" for k, v in res["checks"].items())
    )
    return "\n".join(L)


# --------------------------------------------------------------------------- target rows
def cold_runs(cfg, controller: str, duration: float, repeat: int) -> dict:
    """Return ``repeat`` cold runs' multiples of real time (wall and CPU time of the loop)."""
    simulate(cfg, controller, min(0.5, duration))  # warm-up: imports, allocator, caches
    wall, cpu = [], []
    with StealMeter() as steal:
        for _ in range(max(1, repeat)):
            clear_shared_tracks()  # a single run's cost: its inverse kinematics included
            c0 = time.process_time()
            arrays, events, counters = simulate(cfg, controller, duration)
            cpu_s = time.process_time() - c0
            sim_s = counters["control_steps"] * cfg.simulation.control_period
            wall.append(sim_s / counters["wall_time_s"])
            cpu.append(sim_s / cpu_s)
            if counters["aborted"]:
                raise RuntimeError(f"{cfg.name}: the run aborted: {counters['aborted']}")
    return {
        "steal_pct": steal.pct,
        "config": cfg.name,
        "modules": cfg.n,
        "controller": controller,
        "duration_s": duration,
        "realtime_factor_median": statistics.median(wall),
        "realtime_factor_best": max(wall),
        "cpu_realtime_factor_median": statistics.median(cpu),
        "runs": wall,
    }


def montecarlo_throughput(samples: int, jobs: int = MC_JOBS, laws=MC_TWO) -> dict:
    """Run the Monte-Carlo of A (``samples`` x ``laws`` x 10 s, ``jobs`` workers)."""
    from reconfig_insmc.analysis.montecarlo import run_montecarlo

    cfg = load_arm_config("a")
    c0 = time.process_time()
    with StealMeter() as steal:
        res = run_montecarlo(
            cfg, samples, seed=0, jobs=jobs, duration=MC_DURATION, controllers=laws
        )
    thr = res["sim_s"] / res["wall_time_s"]
    total = MC_SAMPLES * MC_CONTROLLERS * MC_DURATION
    aborted = sum(1 for r in res["rows"] if r.get("aborted"))
    return {
        "samples": samples,
        "jobs": res["jobs"],
        "runs": len(res["rows"]),
        "aborted_runs": aborted,
        "sim_s": res["sim_s"],
        "wall_s": res["wall_time_s"],
        "parent_cpu_s": time.process_time() - c0,
        "sim_s_per_wall_s": thr,
        "projected_wall_s": total / thr if thr > 0 else None,
        "steal_pct": steal.pct,
    }


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def target_report(rows: dict, load: tuple) -> str:
    """Return the target rows as a table: measured, target, PASS/MISS."""
    L = [
        "in-process simulation against its targets (issue 10); "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores",
        "| what | measured: median [best] of cold runs; CPU-time multiple; steal | target "
        "| result |",
        "|---|---|---|---|",
    ]
    for key, target in (("a", TARGET_A), ("c6", TARGET_C6)):
        r = rows.get(key)
        if r is None:
            continue
        L.append(
            f"| in-process {r['config']} ({r['modules']} modules, {r['controller']}, "
            f"{r['duration_s']:g} s) | {r['realtime_factor_median']:.2f}x "
            f"[{r['realtime_factor_best']:.2f}x]; CPU {r['cpu_realtime_factor_median']:.2f}x; "
            f"steal {fmt(r.get('steal_pct'), '.1f')} % | >= {target:g}x "
            f"| {verdict(r['realtime_factor_median'] >= target)} |"
        )
    mc = rows.get("montecarlo")
    ratio = rows.get("montecarlo_laws")
    if ratio is not None:
        two, four = ratio["two"], ratio["four"]
        r = four["wall_s"] / two["wall_s"]
        L.append(
            f"| Monte-Carlo A, {two['samples']} samples x 10 s, {', '.join(MC_FOUR)} against "
            f"{', '.join(MC_TWO)}, side by side | {four['wall_s']:.1f} s against "
            f"{two['wall_s']:.1f} s: {r:.2f}x | <= {MC_LAWS_RATIO:g}x "
            f"| {verdict(r <= MC_LAWS_RATIO)} |"
        )
    if mc is not None:
        need = MC_SAMPLES * MC_CONTROLLERS * MC_DURATION / MC_LIMIT_S
        L.append(
            f"| Monte-Carlo A, {mc['samples']} samples x 2 controllers x {MC_DURATION:g} s, "
            f"{mc['jobs']} jobs | {mc['sim_s_per_wall_s']:.1f} sim s per wall s "
            f"({mc['sim_s']:g} sim s in {mc['wall_s']:.1f} s); {MC_SAMPLES} samples: "
            f"{mc['projected_wall_s']:.0f} s; steal {fmt(mc.get('steal_pct'), '.1f')} % "
            f"| <= {MC_LIMIT_S:g} s (>= {need:.1f} sim s/s) "
            f"| {verdict(mc['projected_wall_s'] <= MC_LIMIT_S)} |"
        )
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument(
        "--split", action="store_true", help="the split of one run instead of the target rows"
    )
    ap.add_argument("--duration", type=float, default=10.0, help="sim seconds (default 10)")
    ap.add_argument("--config", default="a", help="--split: a, b, c3, c6 or a path (default a)")
    ap.add_argument("--controller", default="insmc", help="an installed law")
    ap.add_argument(
        "--repeat",
        type=int,
        default=None,
        help="cold runs per target row (default 5: their median is judged; one run moves by "
        "tens of percent on these machines); --split: the fastest of N rounds of each part "
        "(default 3)",
    )
    ap.add_argument(
        "--mc-samples",
        type=int,
        default=10,
        help="drawn plants of the Monte-Carlo row (default 10; the target is for 100)",
    )
    ap.add_argument("--skip-mc", action="store_true", help="leave out the Monte-Carlo row")
    ap.add_argument(
        "--mc-laws",
        action="store_true",
        help="also the Monte-Carlo of four laws against two, side by side (--mc-samples each)",
    )
    ap.add_argument(
        "--profile", action="store_true", help="--split: also print a cProfile summary"
    )
    ap.add_argument(
        "--profile-out", type=Path, default=None, help="write the cProfile stats to this file"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the numbers to this JSON file")
    args = ap.parse_args(argv)
    if not args.duration > 0:
        ap.error("--duration must be > 0")
    if (args.repeat is not None and args.repeat < 1) or args.mc_samples < 1:
        ap.error("--repeat and --mc-samples must be >= 1")
    if args.split:
        cfg = load_arm_config(args.config)
        res = measure(cfg, args.controller, args.duration, args.repeat or 3)
        print(report(res))
        if args.profile or args.profile_out:
            print(
                f"\ncProfile of one more full run ({args.duration:g} s; profiling slows it "
                "down), top 15 by tottime:"
            )
            print(profile_run(cfg, args.controller, args.duration, 15, args.profile_out))
    else:
        load = os.getloadavg()
        res = {}
        for key in ("a", "c6"):
            res[key] = cold_runs(load_arm_config(key), args.controller, args.duration,
                                 args.repeat or 5)
        if not args.skip_mc:
            res["montecarlo"] = montecarlo_throughput(args.mc_samples)
        if args.mc_laws:  # alternated, so that a change of load hits both
            two = montecarlo_throughput(args.mc_samples, laws=MC_TWO)
            four = montecarlo_throughput(args.mc_samples, laws=MC_FOUR)
            res["montecarlo_laws"] = {"two": two, "four": four}
        print(target_report(res, load))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
