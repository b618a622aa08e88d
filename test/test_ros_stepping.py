"""
The realtime stepper's overrun bookkeeping, without ROS traffic.

A burst of consecutive overruns is one ``realtime_overrun`` event whose count is the number of
steps that overran, from the first to the last, so the events' counts add up to the run's
overrun counter.
"""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from reconfig_insmc.ros.sim_stepping import Realtime  # noqa: E402


class _Episodes:
    def __init__(self):
        self.events = []


class _Sim:
    def __init__(self, policy):
        self.p = {"realtime_overrun_policy": policy}
        self.episodes = _Episodes()


@pytest.mark.parametrize("policy", Realtime.POLICIES)
def test_bursts_of_overruns_are_one_event_each(policy):
    rt = Realtime(_Sim(policy))
    pattern = [0, 1, 1, 1, 0, 0, 1, 0, 1, 1]  # 1: step k overran, by (k + 1) ms
    for k, late in enumerate(pattern):
        if late:
            rt.overruns += 1
            rt._overrun(k * 1e-3, (k + 1) * 1e-3)
        elif rt._burst is not None:
            rt._end_burst()
    rt._end_burst()  # the end of the run closes an open burst
    ev = rt.sim.episodes.events
    assert [(e.kind, e.t, e.t_end, e.count) for e in ev] == [
        ("realtime_overrun", 1 * 1e-3, 3 * 1e-3, 3),
        ("realtime_overrun", 6 * 1e-3, 6 * 1e-3, 1),
        ("realtime_overrun", 8 * 1e-3, 9 * 1e-3, 2),
    ]
    assert sum(e.count for e in ev) == rt.overruns == sum(pattern)
    assert "up to 4.00 ms" in ev[0].detail and f"policy {policy}" in ev[0].detail


def test_steal_time_is_read_from_proc_stat_and_reported_as_a_share(monkeypatch, tmp_path):
    """
    cpu_steal_s reads the 8th number of /proc/stat's cpu line (USER_HZ ticks).

    A realtime run reports it as ``cpu_steal_pct``: steal seconds over stepping seconds times
    the CPUs; a machine without /proc/stat reports nothing rather than 0.
    """
    import builtins
    import io

    from reconfig_insmc.ros import sim_stepping

    real_open = builtins.open
    ticks = iter([250, 250 + 2 * sim_stepping._USER_HZ])

    def fake_open(path, *a, **k):
        if path == "/proc/stat":
            return io.BytesIO(b"cpu  10 0 20 30 1 0 2 %d 0 0\ncpu0 1 2 3\n" % next(ticks))
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert sim_stepping.cpu_steal_s() == pytest.approx(250 / sim_stepping._USER_HZ)
    assert sim_stepping.cpu_steal_s() == pytest.approx(250 / sim_stepping._USER_HZ + 2.0)
    rt = Realtime(_Sim("reanchor"))
    rt.steal.steal_s, rt.steal.wall_s = 0.5, 10.0
    assert rt.stats()["cpu_steal_pct"] == pytest.approx(100 * 0.5 / (10.0 * sim_stepping._NCPU))

    def no_proc(path, *a, **k):
        if path == "/proc/stat":
            raise FileNotFoundError(path)
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", no_proc)
    assert sim_stepping.cpu_steal_s() is None
    assert "cpu_steal_pct" not in Realtime(_Sim("reanchor")).stats()
