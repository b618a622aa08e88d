"""
The in-process loop: Python's garbage collector, and the recorder of its time series.

``simulate`` switches the cyclic collector off during its loop. That is only safe if the loop
makes no reference cycles (else memory would grow with the run), and it must hand the
collector back as it found it, also when the loop raises.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest

from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.simulation import clear_shared_tracks, Recorder, SERIES, simulate


@pytest.fixture
def collector_restored():
    """Leave the collector on after the test, whatever the test did."""
    yield
    gc.enable()


@pytest.mark.parametrize("name,controller", [("a", "insmc"), ("a", "smc"), ("b", "insmc")])
def test_the_closed_loop_makes_no_reference_cycles(name, controller, collector_restored):
    """
    With the collector off, a 1 s run leaves nothing for it: no unreachable cycle at all.

    A cycle made in every step would leave at least 1000; the first run in a process (numba
    loading its functions) is not counted.
    """
    cfg = load_arm_config(name)
    simulate(cfg, controller, 0.01)
    clear_shared_tracks()  # the run computes its references too, as a single run does
    gc.collect()
    gc.disable()
    arrays, events, counters = simulate(cfg, controller, 1.0)
    assert counters["control_steps"] == 1000 and counters["aborted"] is None
    assert gc.collect() == 0


@pytest.mark.parametrize("enabled", [True, False])
def test_simulate_turns_the_collector_off_in_its_loop_and_back(enabled, collector_restored):
    """Off in the loop (seen from its progress callback); as it was after, also on an error."""
    cfg = load_arm_config("a")
    (gc.enable if enabled else gc.disable)()
    seen = []
    simulate(cfg, "insmc", 0.6, progress=lambda t, d: seen.append(gc.isenabled()))
    assert seen == [False, False, False]  # steps 0, 250 and 500
    assert gc.isenabled() == enabled

    def fail(t, d):
        raise RuntimeError("progress failed")

    with pytest.raises(RuntimeError, match="progress failed"):
        simulate(cfg, "insmc", 0.1, progress=fail)
    assert gc.isenabled() == enabled


def test_the_recorder_gives_the_stacked_rows():
    """
    Rows as ``apply`` gives them (floats, lists, arrays): the arrays equal the rows stacked.

    Seven rows in a table of ten (a run that aborted): seven rows come back, each series in
    its shape of :data:`SERIES`.
    """
    n, rng = 3, np.random.default_rng(2)
    rows = []
    for k in range(7):
        row = {}
        for key, shape in SERIES.items():
            shape = tuple(n if d == "n" else d for d in shape)
            if not shape:
                row[key] = float(rng.normal())
            elif k % 2:
                row[key] = rng.normal(size=shape)
            else:
                row[key] = rng.normal(size=shape).tolist()
        rows.append(row)
    rec = Recorder(n, 10)
    for row in rows:
        rec.add(**row)
    out = rec.arrays()
    assert set(out) == set(SERIES) and rec.k == 7
    for key in SERIES:
        expected = np.array([row[key] for row in rows], dtype=float)
        assert out[key].shape == expected.shape and out[key].dtype == np.float64
        assert np.array_equal(out[key], expected), key


def test_the_recorder_refuses_a_row_of_the_wrong_size_and_a_row_too_many():
    """A row of another arm, or past the rows the recorder was made for, is a named error."""
    n = 2

    def row(m):
        r = {key: ([0.5] * (m if d == ("n",) else 3) if d else 0.25) for key, d in SERIES.items()}
        return r

    rec = Recorder(n, 2)
    rec.add_row(row(n))
    with pytest.raises(ValueError, match="does not fit the series of 2 modules"):
        rec.add_row(row(3))
    assert rec.k == 1  # the refused row left nothing behind
    rec.add_row(row(n))
    with pytest.raises(ValueError, match="holds 2 rows"):
        rec.add_row(row(n))
    out = rec.arrays()
    assert out["q"].shape == (2, n) and np.all(out["q"] == 0.5) and np.all(out["t"] == 0.25)


def test_the_references_computed_ahead_are_the_row_by_row_ones(monkeypatch):
    """``simulate`` computes the reference rows ahead in blocks: the same numbers as one by one."""
    from reconfig_insmc.core import simulation

    cfg = load_arm_config("b")
    runs = []
    for ahead in (1, 7, simulation.REFERENCE_AHEAD_STEPS):
        monkeypatch.setattr(simulation, "REFERENCE_AHEAD_STEPS", ahead)
        clear_shared_tracks()
        runs.append(simulate(cfg, "insmc", 0.3)[0])
    assert runs[0]["q_ref"].shape == (300, cfg.n)
    for other in runs[1:]:
        for key in ("q_ref", "dq_ref", "ddq_ref", "ee_ref", "q", "u"):
            assert np.array_equal(runs[0][key], other[key]), key
