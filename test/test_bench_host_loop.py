"""benchmarks/bench_host_loop.py: a step is late when its work ends past half a period."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_host_loop import host_loop  # noqa: E402


def test_work_longer_than_half_a_period_makes_every_step_late():
    """600 us of work after a 1 ms tick always ends past the 500 us deadline."""
    r = host_loop(600.0, 40)
    assert r["steps"] == 40 and r["late"] == 40


def test_a_longer_period_leaves_the_same_work_on_time_most_steps():
    """The same 600 us in a 10 ms period: the deadline is 5 ms, so a late step needs a stall."""
    r = host_loop(600.0, 20, period_s=1e-2)
    assert r["late"] <= 2  # only a stall of over 4 ms could make one late
    assert r["start_p99_us"] >= 0.0
