#!/usr/bin/env python3
"""
Cost of the study engine: per-task overhead of the executors, and a compare study's wall time.

    python benchmarks/bench_studies.py                    # overhead + a small study, side by side
    python benchmarks/bench_studies.py --plants 1000      # the 1000-plant compare of A (long)

1. Per-task overhead: ``--tasks`` (500) tasks that do nothing (the worker is ``len``) through
   the engine's submission loop (``studies._results``, the window it uses), on a pool of 2
   spawned processes and on a dask ``LocalCluster`` of 2 single-threaded workers, after a
   warm-up of the same size: wall seconds per task.
2. The same compare study (A, SMC and INSMC, ``--small`` (20) plants + the nominal, 10 s) on
   ``--jobs 2`` and on ``--scheduler local:2``, one after the other: wall time and simulated
   seconds per wall second, start-up of the workers included.
3. With ``--plants N``: the compare of A, SMC and INSMC on N drawn plants + the nominal, 10 s,
   ``--jobs 2``: its wall time (the issue's target: 1000 plants in at most 5 minutes).

No speed is asserted; the machine is shared, so the load average is printed beside each number.
"""

from __future__ import annotations

import argparse
import os
import time

from reconfig_insmc.analysis import leaderboard as lb
from reconfig_insmc.analysis import studies
from reconfig_insmc.core.config import load_arm_config


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def overhead(n: int, jobs: int = 2) -> dict:
    """Return wall s per no-op task on a pool of ``jobs`` processes and a dask LocalCluster."""
    tasks = [studies.Task((i,), (i,)) for i in range(n)]
    out = {}
    for name, kw, window in (("process pool", {"jobs": jobs}, 4 * jobs),
                             ("dask LocalCluster", {"scheduler": f"local:{jobs}"}, 1024)):
        with studies.executor(**kw) as (ex, _):
            for _ in studies._results(ex, len, tasks, window):  # warm-up: workers started
                pass
            t0 = time.perf_counter()
            for _ in studies._results(ex, len, tasks, window):
                pass
            out[name] = (time.perf_counter() - t0) / n
    return out


def compare(plants: int, duration: float = 10.0, **executor) -> dict:
    """Run the compare of A, SMC and INSMC; return its wall time and throughput."""
    study = lb.CompareSpec.from_arguments([load_arm_config("a")], laws=["smc", "insmc"],
                                          samples=plants, duration=duration)
    t0 = time.perf_counter()
    res = lb.run_compare(study, **executor)
    wall = time.perf_counter() - t0
    r = res["result"]
    return {"runs": len(r.rows), "wall_s": wall, "sim_s": r.sim_s, "sim_s_per_wall_s":
            r.sim_s / wall, "where": r.where, "load": _load()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--tasks", type=int, default=500)
    p.add_argument("--small", type=int, default=20)
    p.add_argument("--plants", type=int, default=0)
    args = p.parse_args()
    print(f"load average before: {_load()} on {os.cpu_count()} cores")
    for name, s in overhead(args.tasks).items():
        print(f"per-task overhead, {name}: {1e3 * s:.2f} ms per task ({args.tasks} no-op tasks)")
    for kw in ({"jobs": 2}, {"scheduler": "local:2"}):
        r = compare(args.small, **kw)
        print(f"compare A, SMC + INSMC, {args.small} plants + nominal, 10 s, on {r['where']}: "
              f"{r['runs']} runs in {r['wall_s']:.1f} s, {r['sim_s_per_wall_s']:.1f} sim s per "
              f"wall s (load {r['load']})")
    if args.plants:
        r = compare(args.plants, jobs=2)
        print(f"compare A, SMC + INSMC, {args.plants} plants + nominal, 10 s, on {r['where']}: "
              f"{r['runs']} runs in {r['wall_s']:.1f} s ({r['wall_s'] / 60:.1f} min), "
              f"{r['sim_s_per_wall_s']:.1f} sim s per wall s (load after: {r['load']})")


if __name__ == "__main__":
    main()
