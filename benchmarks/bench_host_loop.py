#!/usr/bin/env python3
"""
A 1 kHz loop in plain Python, without ROS: the host's own share of missed deadlines.

    python benchmarks/bench_host_loop.py [--work-us 250] [--steps 10000]

Each step sleeps to 200 us before its tick and spins to the tick, as the realtime stepper
does, then spins ``--work-us`` microseconds, standing in for a step's round trip. Prints how
many steps ended more than half a period after their tick (the realtime rows' deadline),
the start's p99, and how often the spinning thread lost the CPU for more than 100 us.
"""

from __future__ import annotations

import argparse
import time


def host_loop(work_us: float, steps: int, period_s: float = 1e-3) -> dict:
    """Run the loop; return its late steps, start p99 (us) and CPU gaps over 100 us."""
    start = time.perf_counter() + 0.1
    late, gaps, max_gap = 0, 0, 0.0
    starts = []
    last = time.perf_counter()

    def spin_to(end: float) -> float:
        nonlocal last, gaps, max_gap
        while True:
            t = time.perf_counter()
            if t - last > 1e-4:
                gaps += 1
                max_gap = max(max_gap, t - last)
            last = t
            if t >= end:
                return t

    for k in range(steps):
        tick = start + k * period_s
        now = time.perf_counter()
        if now < tick - 2e-4:
            time.sleep(tick - now - 2e-4)
        last = time.perf_counter()
        begun = spin_to(tick)
        starts.append(begun - tick)
        if spin_to(begun + work_us * 1e-6) > tick + 0.5 * period_s:
            late += 1
    starts.sort()
    return {
        "steps": steps,
        "late": late,
        "start_p99_us": starts[int(0.99 * (steps - 1))] * 1e6,
        "gaps_over_100us": gaps,
        "max_gap_us": max_gap * 1e6,
    }


def main(argv=None) -> int:
    """Run the loop and print its figures; return 0."""
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--work-us", type=float, default=250.0)
    ap.add_argument("--steps", type=int, default=10000)
    args = ap.parse_args(argv)
    r = host_loop(args.work_us, args.steps)
    print(
        f"{args.work_us:g} us of work a step: {r['late']} of {r['steps']} steps ended more "
        f"than half a period after their tick ({100 * r['late'] / r['steps']:.2f} %); start "
        f"p99 {r['start_p99_us']:.0f} us; {r['gaps_over_100us']} gaps over 100 us (longest "
        f"{r['max_gap_us']:.0f} us)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
