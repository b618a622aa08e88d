#!/usr/bin/env python3
"""
Where a realtime step's state-to-command round trip goes, every node in one process.

    . .venv/bin/activate
    export AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    python benchmarks/trace_round_trip.py                  # config A, INSMC, realtime, 10 s
    python benchmarks/trace_round_trip.py --mode lockstep --duration 3

Runs the plan of ``reconfig-insmc run --processes one`` (``launch_plan.arm_plan``, recorder
included) as ``benchmarks/_trace_host.py``, which stamps the states going out, each module's
state callback, the controllers and every publish, and the simulator's command callbacks.
Prints, over the steps (the first and last 100 left out), the p50, p90 and p99 of each part of
the round trip in microseconds: publishing the states, each dispatch (from the end of one
callback to the start of the next, the executor's share), each callback, and the whole, then
the controller's step and the publish of each topic. The wrappers add a few microseconds to
each part; compare the shares, not the totals, with bench_ros.py.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ros_env_defaults  # noqa: E402

TRACE_SCRIPT = Path(__file__).resolve().parent / "_trace_host.py"


def run_traced(config: str, controller: str, mode: str, duration: float, out: Path) -> Path:
    """Run the traced ``arm_host`` (profile_lockstep.run_host_script); return the stamps' path."""
    from profile_lockstep import run_host_script

    trace = out / "trace.pkl"
    res = run_host_script(config, controller, duration, mode, out, TRACE_SCRIPT, (trace,))
    if res["exit"] != 0 or not trace.exists():
        raise SystemExit(f"trace_round_trip: arm_host exited {res['exit']}; log {res['log']}")
    return trace


def round_trip_parts(stamps: dict, modules: int) -> dict[str, np.ndarray]:
    """
    Per step: the parts of the round trip (us), from the states out to the last command.

    The callbacks are taken in the order they ran (a command taken directly runs right after
    its module's callback); each part before a callback is the gap since the one before it.
    """
    mod, cmd = stamps["module"], stamps["command"]
    mod_at, cmd_at = [a for a, _ in mod], [a for a, _ in cmd]
    rows: dict[str, list] = {}
    for a, b in stamps["states"][100:-100]:
        i, j = bisect.bisect_left(mod_at, a), bisect.bisect_left(cmd_at, a)
        calls = [(start, stop, f"module {n + 1}") for n, (start, stop) in
                 enumerate(mod[i:i + modules])]
        calls += [(start, stop, f"command {n + 1}") for n, (start, stop) in
                  enumerate(cmd[j:j + modules])]
        if len(calls) < 2 * modules:
            continue
        parts, end = {"states out": b - a}, b
        for start, stop, what in sorted(calls):
            parts[f"-> {what}"], parts[f"{what} callback"] = start - end, stop - start
            end = stop
        parts["round trip"] = end - a
        for name, value in parts.items():
            rows.setdefault(name, []).append(value * 1e6)
    return {name: np.array(v) for name, v in rows.items()}


def main(argv=None) -> int:
    """Run and print the breakdown; return 0."""
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--config", default="a")
    ap.add_argument("--controller", default="insmc", help="an installed law")
    ap.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"))
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    ros_env_defaults()
    from reconfig_insmc.core.config import load_arm_config

    modules = load_arm_config(args.config).n
    with tempfile.TemporaryDirectory() as d:
        trace = run_traced(args.config, args.controller, args.mode, args.duration, Path(d))
        stamps = pickle.loads(trace.read_bytes())
    parts = round_trip_parts(stamps, modules)
    print(f"{args.config} {args.controller} {args.mode}: {len(next(iter(parts.values()), []))} "
          "steps (us)")
    for name, v in parts.items():
        p50, p90, p99 = np.percentile(v, [50, 90, 99])
        print(f"  {name:24s} p50 {p50:7.1f}  p90 {p90:7.1f}  p99 {p99:7.1f}")
    control = [(b - a) * 1e6 for a, b in stamps["control"]]
    print(f"  controller step          p50 {np.percentile(control, 50):7.1f}")
    by_topic = collections.defaultdict(list)
    for a, b, topic in stamps["publish"]:
        by_topic[topic].append((b - a) * 1e6)
    for topic, v in sorted(by_topic.items(), key=lambda kv: -len(kv[1]))[:12]:
        print(f"  publish {topic:24s} {len(v):6d} x, p50 {np.percentile(v, 50):6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
