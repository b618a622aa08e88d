"""
The steppers' bookkeeping, without ROS traffic: realtime overruns, steal, restarted modules.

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


class _Log:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


class _RestartSim:
    """A simulator whose spinning delivers, one per spin, the restarted node's announcements."""

    def __init__(self, announcements):
        from reconfig_insmc.ros.sim_assembly import ModuleSet

        self.p = {"expected_recorders": 1, "startup_timeout_s": 5.0}
        self.log = _Log()
        self.modules = ModuleSet(self.log)
        self.modules.announced["joint2"] = {"state": "module announcement", "instance": "new"}
        self.modules.lost["joint2"] = "old"  # lost; a new instance has announced itself
        self.pending = list(announcements)
        self.spins = 0

    def get_logger(self):
        return self.log

    def spin_until(self, done, deadline, clock=None):
        while not done():
            if not self.pending:
                return False
            self.spins += 1
            self.modules.announced["joint2"].update(self.pending.pop(0))
        return True


def _counts(cmd, state, ref):
    keys = ("command_subscribers", "state_publishers", "reference_publishers")
    return dict(zip(keys, map(str, (cmd, state, ref))))


def test_lockstep_waits_once_for_a_restarted_node_to_report_every_endpoint_matched():
    """
    Wait for a restarted node until it reports all of its endpoints matched, once per instance.

    Its command writer must have the simulator and the recorder, and its state and reference
    readers the simulator's writers.
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep

    steps = [_counts(1, 0, 0), _counts(2, 0, 0), _counts(2, 1, 0), _counts(2, 1, 1)]
    sim = _RestartSim(steps + [_counts(9, 9, 9)])
    ls = Lockstep(sim)
    ls.await_restarted()
    assert sim.spins == len(steps)  # not one announcement less, and no more
    assert sim.log.lines == []
    sim.modules.announced["joint2"].update(_counts(0, 0, 0))
    ls.await_restarted()  # the same instance: not waited for again
    assert sim.spins == len(steps)


def test_a_restarted_node_that_never_matches_is_reported_and_the_run_goes_on():
    """The wait ends at startup_timeout_s with a warning naming the module."""
    import time

    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _RestartSim([_counts(2, 1, 0)])
    sim.p["startup_timeout_s"] = 0.3
    t0 = time.monotonic()
    Lockstep(sim).await_restarted()
    assert time.monotonic() - t0 >= 0.3
    assert len(sim.log.lines) == 1 and "joint2" in sim.log.lines[0], sim.log.lines


def test_a_restarted_node_taken_off_the_arm_ends_the_wait():
    """A restarted node that leaves before it matched is not waited for until the timeout."""
    import time

    from reconfig_insmc.core import interfaces
    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _RestartSim([_counts(1, 0, 0), {"state": interfaces.LEAVING}])
    t0 = time.monotonic()
    Lockstep(sim).await_restarted()
    assert time.monotonic() - t0 < sim.p["startup_timeout_s"] / 2
    assert sim.spins == 2 and sim.log.lines == []


class _StepSim:
    """A simulator for ``Realtime._run`` in one process: commands arrive as the states go out."""

    def __init__(self, apply_s: float):
        import types

        self.apply_s = apply_s
        self.p = {
            "realtime_overrun_policy": "reanchor",
            "realtime_deadline_fraction": 0.5,
            "step_timeout_s": 10.0,
        }
        self.episodes = types.SimpleNamespace(k0=0, events=[], flush=lambda: None)
        self.core = types.SimpleNamespace(
            h=1e-3, period_ns=10**6, observe=lambda j: (j * 1e-3, [], []), apply=self._apply
        )
        self.names = ["joint1", "joint2"]
        self.modules = types.SimpleNamespace(lost=set())
        self.cmd_stamp, self.cmd_wall = [-1, -1], [0.0, 0.0]
        self.cmd_u, self.cmd_prev_u, self.held_u = [0.0, 0.0], [0.0, 0.0], {}
        self.shares_executor = True
        self.ex = types.SimpleNamespace(spin_once=lambda timeout_sec=None: None)
        self.idle_calls: list = []  # (step, deadline) of every idle() call
        self.k = -1  # the last step published

    def _apply(self, j, u, meas):
        import time

        end = time.perf_counter() + self.apply_s
        while time.perf_counter() < end:
            pass
        return {}

    def idle(self, deadline):
        self.idle_calls.append((self.k, deadline))
        return False

    def publish_step(self, k_ns, meas, refs, ahead=True):
        import time

        self.k = k_ns // 10**6
        self.cmd_stamp[:] = [k_ns, k_ns]
        self.cmd_wall[:] = [time.perf_counter()] * 2

    def spin_until(self, done, deadline, clock=None, step=False):
        return done()

    def publish_outputs(self, *a, **kw):
        pass

    def send_ahead(self, j):
        pass

    def progress(self, k, steps, last):
        pass

    def pause_due(self, k):
        return None


@pytest.mark.parametrize("apply_s,forced", [(0.0, False), (2e-3, True)])
def test_realtime_in_one_process_gives_the_spare_time_callbacks_a_turn_at_least_every_10_steps(
    apply_s, forced
):
    """
    The recorder's callbacks (``idle``) run in the time before a tick; without any, all of them.

    With steps that take twice a period there is no time to spare: every 11th step runs
    ``idle(None)`` first (all that is due), so the recorder's queues never hold more than about
    ten steps. With steps that leave time, idle runs before each tick, bounded by it.
    """
    from reconfig_insmc.ros.sim_stepping import _IDLE_AT_LEAST_EVERY

    sim = _StepSim(apply_s)
    steps = 60
    k, reason, _ = Realtime(sim)._run(0, steps, __import__("time").perf_counter())
    assert (k, reason) == (steps, "end")
    during = [s for s, d in sim.idle_calls]
    unbounded = [s for s, d in sim.idle_calls if d is None]
    if forced:
        assert len(unbounded) == steps // (_IDLE_AT_LEAST_EVERY + 1)
        assert all(b - a == _IDLE_AT_LEAST_EVERY + 1 for a, b in zip(unbounded, unbounded[1:]))
    else:
        assert unbounded == [] and len(set(during)) >= steps - 2


def test_the_clock_goes_out_after_the_steps_states():
    """
    ``/clock`` follows the states of its step.

    In one process a module's clock callback then comes after its command, not between its
    state and its command.
    """
    import types

    from reconfig_insmc.core import interfaces
    from reconfig_insmc.ros import cdr
    from reconfig_insmc.ros.plant_simulator import PlantSimulator

    sent = []

    def pub(name):
        return types.SimpleNamespace(publish=lambda data: sent.append(name))

    meas = [types.SimpleNamespace(q=0.1, theta_m=10.0, dq=0.0, dtheta_m=0.0)] * 2
    sim = types.SimpleNamespace(
        core=types.SimpleNamespace(period_ns=10**6),
        episodes=types.SimpleNamespace(k0=0),
        chunks=types.SimpleNamespace(sent=10**9),
        _clock_every=10,
        _clock=cdr.clock_layout(),
        pub_clock=pub("clock"),
        _state_layouts=[cdr.joint_state_layout(["j", "j_motor"], 2, 2, 0)] * 2,
        pub_state=[pub("state1"), pub("state2")],
        _state_topics=["/joint1/state", "/joint2/state"],
        count=lambda topic: sent.append("count " + topic),
        send_ahead=lambda j: sent.append("ahead"),
    )
    PlantSimulator.publish_step(sim, 20 * 10**6, meas, [], ahead=False)
    published = [s for s in sent if not s.startswith("count")]
    assert published == ["state1", "state2", "clock"], sent
    assert "count " + interfaces.CLOCK in sent
    sent.clear()
    PlantSimulator.publish_step(sim, 21 * 10**6, meas, [], ahead=True)  # no clock at step 21
    assert [s for s in sent if not s.startswith("count")] == ["state1", "state2", "ahead"]


class _CountingExecutor:
    def __init__(self):
        self.spins = []

    def spin_once(self, timeout_sec=None):
        self.spins.append(timeout_sec)


class _CommandSub:
    """A command subscription with messages that have arrived: take_message hands them out."""

    def __init__(self, waiting, got):
        self.msg_type, self.waiting, self.got, self.handle = object(), list(waiting), got, self
        self.raw = True

    def take_message(self, msg_type, raw):
        assert msg_type is self.msg_type and raw is True
        return (self.waiting.pop(0), None) if self.waiting else None

    def callback(self, data):
        self.got.append(data)


def _deadline_sim():
    import types

    from reconfig_insmc.ros import plant_simulator as ps

    got = []
    sim = types.SimpleNamespace(
        ex=_CountingExecutor(), stop=[], idle=ps._nothing, _drain=12, got=got,
        shares_executor=False,
        _episode_command_subs=[_CommandSub([b"a1", b"a2"], got), _CommandSub([b"b1"], got)],
    )
    sim.take_arrived_commands = ps.PlantSimulator.take_arrived_commands.__get__(sim)
    sim.spin_until = ps.PlantSimulator.spin_until.__get__(sim)
    return sim


def test_past_a_steps_deadline_the_commands_that_arrived_are_taken_without_waiting():
    """A step's wait past its deadline takes what has arrived (rcl's take), spins nothing."""
    sim = _deadline_sim()
    assert sim.spin_until(lambda: len(sim.got) == 3, -1.0, lambda: 0.0, step=True) is True
    assert sim.got == [b"a1", b"a2", b"b1"] and sim.ex.spins == []
    assert sim.spin_until(lambda: False, -1.0, lambda: 0.0, step=True) is False
    assert sim.ex.spins == []


@pytest.mark.parametrize("shared,step", [(False, False), (True, True), (True, False)])
def test_past_another_waits_deadline_the_executor_runs_what_is_due(shared, step):
    """
    Not a step's wait (start-up), or one process: callbacks of any kind, spun without waiting.

    In one process the modules compute in this executor: what a step left undone runs there
    (their commands count as missed: test_arm_host.py), not before the next step's states.
    """
    sim = _deadline_sim()
    sim.shares_executor = shared
    assert sim.spin_until(lambda: False, -1.0, lambda: 0.0, step=step) is False
    assert sim.ex.spins == [0.0] * 12 and sim.got == []


class _RejoinSim:
    """A simulator with joint2 lost at step 10 and a restarted node whose command is stamped."""

    def __init__(self, stamp_ns):
        import types

        self.names = ["joint1", "joint2"]
        self.cmd_stamp = [0, stamp_ns]
        self.lost_stamp = {"joint2": 10 * 10**6}
        self.core = types.SimpleNamespace(period_ns=10**6)
        self.modules = types.SimpleNamespace(lost={"joint2": "old"}, restarted=lambda n: True)
        self.episodes = types.SimpleNamespace(events=[])
        self.log = types.SimpleNamespace(info=lambda text: None)

    def get_logger(self):
        return self.log


@pytest.mark.parametrize("mode,behind,rejoins", [
    ("lockstep", 0, True), ("lockstep", 1, True), ("lockstep", 2, False),
    ("lockstep", 400, False), ("realtime", 400, True),
])
def test_a_restarted_node_rejoins_a_lockstep_run_once_it_has_caught_up(mode, behind, rejoins):
    """
    Lockstep: a new node working through old states stays lost until it answers step k or k-1.

    Else the next step would wait for it, and time out again. Realtime holds the latest
    command anyway: any step since the loss will do.
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep, Realtime

    k = 500
    sim = _RejoinSim((k - behind) * 10**6)
    stepper = object.__new__(Lockstep if mode == "lockstep" else Realtime)
    stepper.sim = sim
    stepper.command_matched = lambda name: True
    assert stepper.rejoin_check(1, k * 10**6, k * 1e-3) is (behind == 0)
    assert ("joint2" not in sim.modules.lost) is rejoins
    assert [e.kind for e in sim.episodes.events] == (["module_rejoined"] if rejoins else [])
