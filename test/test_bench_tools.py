"""The benchmarks' own arithmetic: the host loop's late steps, the round trip's parts."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_host_loop import host_loop  # noqa: E402
from trace_round_trip import round_trip_parts  # noqa: E402


def test_work_longer_than_half_a_period_makes_every_step_late():
    """600 us of work after a 1 ms tick always ends past the 500 us deadline."""
    r = host_loop(600.0, 40)
    assert r["steps"] == 40 and r["late"] == 40


def test_a_longer_period_leaves_the_same_work_on_time_most_steps():
    """The same 600 us in a 10 ms period: the deadline is 5 ms, so a late step needs a stall."""
    r = host_loop(600.0, 20, period_s=1e-2)
    assert r["late"] <= 2  # only a stall of over 4 ms could make one late
    assert r["start_p99_us"] >= 0.0


def _stamps(steps: int, modules: list, commands: list) -> dict:
    """Stamps of ``steps`` steps 1 ms apart: states out 0-10 us, then the callbacks (us)."""
    us = 1e-6
    stamps = {"states": [], "module": [], "command": []}
    for k in range(steps):
        t = k * 1e-3
        stamps["states"].append((t, t + 10 * us))
        stamps["module"] += [(t + a * us, t + b * us) for a, b in modules]
        stamps["command"] += [(t + a * us, t + b * us) for a, b in commands]
    return stamps


def test_the_round_trip_parts_add_up_from_the_stamps():
    """Two modules: states out, then each callback and the gap before it, and the whole."""
    stamps = _stamps(300, [(15, 25), (30, 42)], [(45, 50), (52, 55)])
    parts = round_trip_parts(stamps, 2)
    expected = [10, 5, 10, 5, 12, 3, 5, 2, 3, 55]
    assert list(parts) == [
        "states out", "-> module 1", "module 1 callback", "-> module 2", "module 2 callback",
        "-> command 1", "command 1 callback", "-> command 2", "command 2 callback",
        "round trip",
    ]
    for (name, v), e in zip(parts.items(), expected):
        assert len(v) == 100  # the first and last 100 steps left out
        assert v == pytest.approx(e, abs=1e-6), name


def test_the_round_trip_parts_follow_the_order_the_callbacks_ran():
    """A command taken right after its module's callback comes before the next module's."""
    stamps = _stamps(201, [(15, 25), (40, 50)], [(27, 30), (52, 55)])
    parts = round_trip_parts(stamps, 2)
    assert list(parts)[1:5] == ["-> module 1", "module 1 callback", "-> command 1",
                                "command 1 callback"]
    assert parts["-> module 2"] == pytest.approx([10.0]) and parts["round trip"] == (
        pytest.approx([55.0])
    )
