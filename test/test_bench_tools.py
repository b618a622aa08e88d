"""The benchmarks' own arithmetic: the verdict against a target, a floor's log, its patches."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common  # noqa: E402
from bench_ros import verdict  # noqa: E402


def test_the_verdict_follows_each_targets_comparison_at_its_boundary():
    """The targets of the table (issue 10): >= 0.99 kHz and 1.5x, < 1000 us and 1 %, <= 120 s."""
    assert verdict("realtime_rate_khz", 0.99) == "PASS"
    assert verdict("realtime_rate_khz", 0.989) == "MISS"
    assert verdict("lockstep_a_x", 1.5) == "PASS"
    assert verdict("realtime_latency_p99_us", 1000.0) == "MISS"
    assert verdict("realtime_latency_p99_us", 999.0) == "PASS"
    assert verdict("realtime_missed_pct", 1.0) == "MISS"
    assert verdict("montecarlo_s", 120.0) == "PASS"
    assert verdict("recorder_lost", 1) == "MISS"
    assert verdict("inprocess_a_x", None) == "MISS (no data)"
    assert verdict("inprocess_a_x", float("nan")) == "MISS (no data)"


def test_a_floor_reads_the_simulators_finished_line():
    """The line as the simulator logs it at the end of a realtime run, and a log without one."""
    log = (
        "[INFO] [1.0] [plant_simulator]: finished 10000 steps at 998 steps/s (realtime: "
        "latency p50 210 us, p99 392 us, 145 missed deadlines, 11 overruns)\n"
    )
    got = _common.finished_line(log, "arm_host exit 0")
    assert got["steps_per_s"] == 998.0
    assert got["text"] == (
        "998 steps/s (realtime: latency p50 210 us, p99 392 us, 145 missed deadlines, "
        "11 overruns)"
    )
    assert _common.finished_line("started\n", "arm_host exit 1") == {
        "text": "no result (arm_host exit 1)"
    }


def test_an_unknown_patch_is_refused_with_one_line(monkeypatch, capsys):
    """A misspelt patch would time a run with nothing switched off: exit 2, before any ROS."""
    monkeypatch.setenv("BENCH_WHATIF", "free_plant,no_ouputs")
    assert _common.patched_node_main(["PLAN.json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_ouputs" in err and "no_outputs" in err
