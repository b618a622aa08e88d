"""
The simulator's reference sent ahead: the same numbers as the in-process simulation, bit for bit.

The task's IK is stateful: interleaving other kinematics calls on its generator with samples
computed ahead changes its iterations in the last bits. These tests fail if the samples ahead
and the plant's rows differ from a plain ``SimulationCore`` by a single bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.interfaces import REFERENCE_CHUNK_STEPS
from reconfig_insmc.core.simulation import (
    clear_shared_tracks,
    REFERENCE_KNOT_STEPS,
    SimulationCore,
)
from reconfig_insmc.ros.sim_reference import ReferenceAhead, ReferenceChunks


@pytest.mark.parametrize("config", ["a", "c3"])
def test_samples_ahead_equal_the_inprocess_run(config):
    cfg = load_arm_config(config)
    plain = SimulationCore(cfg)
    clear_shared_tracks()
    ahead_core = SimulationCore(cfg, share_reference=True)
    ahead = ReferenceAhead(ahead_core)
    lead = 2 * REFERENCE_CHUNK_STEPS
    ahead.ahead(lead)
    u = [0.0] * cfg.n
    for k in range(700):
        _, m1, r1 = plain.observe(k)
        _, m2, r2 = ahead_core.observe(k)
        assert r1 == r2 and m1 == m2, k
        assert [ahead.sample(k, i) for i in range(cfg.n)] == [
            (r.position, r.velocity, r.acceleration) for r in r1
        ], k
        ahead.ahead(k + 1 + lead)
        row1, row2 = plain.apply(k, u, m1), ahead_core.apply(k, u, m2)
        for key in row1:
            assert np.array_equal(np.asarray(row1[key]), np.asarray(row2[key])), (k, key)


def test_the_knot_intervals_computed_in_spare_time_give_the_same_samples():
    """
    ``ahead(end, intervals)`` stops before the IK's knot intervals beyond its allowance.

    The realtime stepper in one process computes them in spare time, toward three chunks
    ahead (``PlantSimulator.reference_in_spare_time``), and the rest of the rows a step: the
    samples, their order of computation aside, are those of the plain run bit for bit.
    """
    cfg = load_arm_config("a")
    plain = SimulationCore(cfg)
    clear_shared_tracks()
    core = SimulationCore(cfg, share_reference=True)
    ahead, track = ReferenceAhead(core), core.track
    ahead.ahead(5)
    assert track.next == 5 and not track.next_starts_interval()
    ahead.ahead(10 ** 6, intervals=0)  # the cheap rows only: up to the next knot
    assert track.next == REFERENCE_KNOT_STEPS and track.next_starts_interval()
    ahead.ahead(10 ** 6, intervals=2)  # two knot intervals, and their rows
    assert track.next == 3 * REFERENCE_KNOT_STEPS and track.next_starts_interval()
    assert ahead.behind(track.next + 1) and not ahead.behind(track.next)
    ahead.ahead(3 * REFERENCE_KNOT_STEPS + 4, intervals=1)  # bounded by end too
    assert track.next == 3 * REFERENCE_KNOT_STEPS + 4
    for k in range(300):
        if k % 7 == 0:
            ahead.ahead(k + 300, intervals=1)
        _, _, r1 = plain.observe(k)
        assert [ahead.sample(k, i) for i in range(cfg.n)] == [
            (r.position, r.velocity, r.acceleration) for r in r1
        ], k


def test_the_simulator_computes_one_knot_interval_per_turn_of_spare_time():
    """``reference_in_spare_time``: one knot interval a call, toward three chunks ahead."""
    import types

    from reconfig_insmc.ros.plant_simulator import PlantSimulator

    clear_shared_tracks()
    core = SimulationCore(load_arm_config("a"), share_reference=True)
    n = REFERENCE_CHUNK_STEPS
    sim = types.SimpleNamespace(
        ahead=ReferenceAhead(core), chunks=types.SimpleNamespace(n=n, steps=10 * n)
    )
    m, first = REFERENCE_KNOT_STEPS, core.track.next
    assert PlantSimulator.reference_in_spare_time(sim, 0)  # rows are left
    # the cheap rows before the next knot, then that knot's interval, and no further
    assert core.track.next == -(-first // m) * m + m
    seen = [core.track.next]
    while PlantSimulator.reference_in_spare_time(sim, 0):
        seen.append(core.track.next)
    seen.append(core.track.next)
    assert seen[-1] == 3 * n and all(b - a == m for a, b in zip(seen, seen[1:]))


def test_chunks_cover_every_step_once_two_chunks_ahead():
    cfg = load_arm_config("a")
    core = SimulationCore(cfg, share_reference=True)
    ahead = ReferenceAhead(core)
    n, steps = REFERENCE_CHUNK_STEPS, 2 * REFERENCE_CHUNK_STEPS + 37
    chunks = ReferenceChunks(ahead, [m.name for m in cfg.modules], steps, core.period_ns)
    ahead.ahead(steps)
    sent = []
    for j in range(steps):
        due = chunks.due(j)
        assert (j % n == 0) == bool(due) or chunks.sent >= steps
        sent += due
        assert chunks.sent >= min(j + n, steps)  # a sample is out at least a chunk ahead
    assert sent == [(0, n), (n, 2 * n), (2 * n, steps)]


def test_the_chunks_sent_again_repeat_what_went_out_from_a_step_on():
    """The samples already sent, from step j on, in pieces that end on chunk boundaries."""
    cfg = load_arm_config("a")
    core = SimulationCore(cfg, share_reference=True)
    n, steps = REFERENCE_CHUNK_STEPS, 5 * REFERENCE_CHUNK_STEPS
    chunks = ReferenceChunks(ReferenceAhead(core), ["joint1", "joint2"], steps, core.period_ns)
    for j in range(n + 1):
        chunks.due(j)
    assert chunks.sent == 3 * n
    assert chunks.again(n + 37) == [(n + 37, 2 * n), (2 * n, 3 * n)]
    assert chunks.again(2 * n) == [(2 * n, 3 * n)]
    assert chunks.again(3 * n) == [] and chunks.again(-5) == [(0, n), (n, 2 * n), (2 * n, 3 * n)]


def test_a_reference_started_again_is_an_episode_of_its_own_with_the_same_samples():
    """
    From step r on, module i's chunks say an episode starts at step r; the samples are equal.

    Decoded as a module takes them (``cdr.decode_joint_trajectory``): the same sample times
    (start + time_from_start) and values as before the restart, and time_from_start 0 at r.
    """
    from reconfig_insmc.ros import cdr

    cfg = load_arm_config("a")
    core = SimulationCore(cfg, share_reference=True)
    n, steps = REFERENCE_CHUNK_STEPS, 5 * REFERENCE_CHUNK_STEPS
    chunks = ReferenceChunks(ReferenceAhead(core), ["joint1", "joint2"], steps, core.period_ns)
    chunks.ahead.ahead(steps)
    for j in range(n + 1):
        chunks.due(j)
    start_ns, r = 7 * 10**9, n + 37

    def samples(blob):
        start, _, points = cdr.decode_joint_trajectory(blob)
        return start, {start + tau: (p[0], v[0], a[0]) for p, v, a, _, tau in points}

    before = {}
    for j0, j1 in [(0, n), (n, 2 * n), (2 * n, 3 * n)]:
        start, got = samples(chunks.chunk(1, start_ns, j0, j1))
        assert start == start_ns
        before.update(got)
    pieces = chunks.restart(1, r)
    assert pieces == [(r, 2 * n), (2 * n, 3 * n)]
    after = {}
    for j0, j1 in pieces + chunks.due(2 * n):
        start, got = samples(chunks.chunk(1, start_ns, j0, j1))
        assert start == start_ns + r * core.period_ns
        after.update(got)
    assert min(after) == start_ns + r * core.period_ns
    assert {t: v for t, v in before.items() if t in after} == {
        t: v for t, v in after.items() if t in before
    }
    assert len(after) == 4 * n - r
    assert cdr.decode_joint_trajectory(chunks.chunk(1, start_ns, r, r + 1))[2][0][4] == 0
    # module 0 is not restarted: its chunks still count from the episode's start
    assert cdr.decode_joint_trajectory(chunks.chunk(0, start_ns, r, r + 1))[0] == start_ns
    with pytest.raises(ValueError, match="starts again"):
        chunks.chunk(1, start_ns, r - 1, r + 1)
