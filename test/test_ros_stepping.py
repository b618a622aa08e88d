"""
The steppers' bookkeeping, without ROS traffic: realtime overruns, steal, restarted modules.

A burst of consecutive overruns is one ``realtime_overrun`` event whose count is the number of
steps that overran, from the first to the last, so the events' counts add up to the run's
overrun counter.
"""

from __future__ import annotations

import types

import pytest

pytest.importorskip("rclpy")

from reconfig_insmc.ros.plant_simulator import PlantSimulator  # noqa: E402
from reconfig_insmc.ros.sim_assembly import RecorderMatching  # noqa: E402
from reconfig_insmc.ros.sim_realtime import Realtime  # noqa: E402


class _Episodes:
    def __init__(self):
        self.events = []


class _Sim:
    add_event = PlantSimulator.add_event  # the simulator's own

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

    from reconfig_insmc.core import steal_time

    real_open = builtins.open
    ticks = iter([250, 250 + 2 * steal_time._USER_HZ])

    def fake_open(path, *a, **k):
        if path == "/proc/stat":
            return io.BytesIO(b"cpu  10 0 20 30 1 0 2 %d 0 0\ncpu0 1 2 3\n" % next(ticks))
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert steal_time.cpu_steal_s() == pytest.approx(250 / steal_time._USER_HZ)
    assert steal_time.cpu_steal_s() == pytest.approx(250 / steal_time._USER_HZ + 2.0)
    rt = Realtime(_Sim("reanchor"))
    rt.steal.steal_s, rt.steal.wall_s = 0.5, 10.0
    assert rt.stats()["cpu_steal_pct"] == pytest.approx(100 * 0.5 / (10.0 * steal_time._NCPU))

    def no_proc(path, *a, **k):
        if path == "/proc/stat":
            raise FileNotFoundError(path)
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", no_proc)
    assert steal_time.cpu_steal_s() is None
    assert "cpu_steal_pct" not in Realtime(_Sim("reanchor")).stats()


class _Log:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


class _RestartSim:
    """A simulator whose spinning delivers, one per spin, the restarted node's announcements."""

    take_module = PlantSimulator.take_module  # the simulator's own

    def __init__(self, announcements):
        from reconfig_insmc.ros.sim_assembly import ModuleSet

        self.p = {"expected_recorders": 1, "startup_timeout_s": 5.0}
        self.log = _Log()
        self.modules = ModuleSet(self.log)
        self.modules.announced["joint2"] = {"state": "module announcement", "instance": "new"}
        self.modules.lost["joint2"] = "old"  # lost; a new instance has announced itself
        self.pending = list(announcements)
        self.spins = 0
        # the recorder had the killed node's writer when it was lost, and has the new one too
        self.recorder_matching = RecorderMatching()
        self.recorder_matching.update({"/joint2/command": 1})
        self.recorder_matching.watch("/joint2/command")
        self.recorder_matching.update({"/joint2/command": 2})
        self.names = ["joint1", "joint2"]
        self.episodes = types.SimpleNamespace(k0=40, events=[])
        self.resent = []  # (module index, step of the episode) of each restart_reference

    def get_logger(self):
        return self.log

    def restart_reference(self, i, j):
        self.resent.append((i, j))

    def command_topic(self, name):
        return f"/{name}/command"

    def spin_until(self, done, deadline, clock=None, step=False):
        while not done():
            if not self.pending:
                return False
            self.spins += 1
            news = self.pending.pop(0)
            if "recorder" in news:
                self.recorder_matching.update({"/joint2/command": news["recorder"]})
            else:
                self.modules.announced["joint2"].update(news)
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
    ls.await_restarted(100)
    assert sim.spins == len(steps)  # not one announcement less, and no more
    assert sim.log.lines == []
    # matched: it gets the reference again from the next step, which then waits for it
    assert sim.resent == [(1, 101 - 40)] and ls.rejoin_at == {"joint2": 101}
    sim.modules.announced["joint2"].update(_counts(0, 0, 0))
    ls.await_restarted(200)  # the same instance: not waited for again
    assert sim.spins == len(steps) and sim.resent == [(1, 61)]


@pytest.mark.parametrize("reports", [
    [2],  # the new writer matched; the killed one is still counted
    [0, 1],  # the killed one's lease ran out first, then the new one matched
])
def test_a_restarted_node_is_waited_for_until_the_recorder_has_matched_it_too(reports):
    """
    Wait for the restarted node until the recorder's command reader has matched it too.

    A count above the lowest since the watch (the killed node's writer is counted until its
    lease runs out).
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _RestartSim([_counts(2, 1, 1)] + [{"recorder": n} for n in reports])
    sim.recorder_matching.update({"/joint2/command": 1})
    sim.recorder_matching.watch("/joint2/command")  # lost: the killed node's writer counted
    ls = Lockstep(sim)
    ls.await_restarted(100)
    assert sim.spins == 1 + len(reports) and sim.log.lines == []
    assert ls.rejoin_at == {"joint2": 101}


def test_a_restarted_node_that_never_matches_is_reported_and_the_run_goes_on():
    """The wait ends at startup_timeout_s with a warning naming the module."""
    import time

    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _RestartSim([_counts(2, 1, 0)])
    sim.p["startup_timeout_s"] = 0.3
    t0 = time.monotonic()
    ls = Lockstep(sim)
    ls.await_restarted(100)
    assert time.monotonic() - t0 >= 0.3
    assert len(sim.log.lines) == 1 and "joint2" in sim.log.lines[0], sim.log.lines
    assert sim.resent == [] and ls.rejoin_at == {}  # not waited for at the next step


def test_a_restarted_node_taken_off_the_arm_ends_the_wait():
    """A restarted node that leaves before it matched is not waited for until the timeout."""
    import time

    from reconfig_insmc.core import interfaces
    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _RestartSim([_counts(1, 0, 0), {"state": interfaces.LEAVING}])
    t0 = time.monotonic()
    ls = Lockstep(sim)
    ls.await_restarted(100)
    assert time.monotonic() - t0 < sim.p["startup_timeout_s"] / 2
    assert sim.spins == 2 and sim.log.lines == []
    assert sim.resent == [] and ls.rejoin_at == {}


#: the steps a test of this fake excuses for having no spare time, 1 in this many: the fake
#: steps on the wall clock, and a loaded machine delays some by most of a period (3 of 60 once)
SPARELESS_AT_MOST = 10


class _StepSim:
    """A simulator for ``Realtime._run`` in one process: commands arrive as the states go out."""

    add_event = PlantSimulator.add_event  # the simulator's own
    take_directly_counted = PlantSimulator.take_directly_counted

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
        self.modules = types.SimpleNamespace(lost=set(), activity=0)
        self.cmd_stamp, self.cmd_wall = [-1, -1], [0.0, 0.0]
        self.cmd_u, self.cmd_prev_u, self.held_u = [0.0, 0.0], [0.0, 0.0], {}
        self.shares_executor = True
        self.taken_directly = 0
        self.log: list = []  # what the stepper did, in order: (what, step, detail)
        self.ex = types.SimpleNamespace(
            spin_once=lambda timeout_sec=None: self.log.append(("spin", self.k, timeout_sec))
        )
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
        self.log.append(("idle", self.k, deadline))
        return False

    def publish_step(self, k_ns, meas, refs, ahead=True, clock=True):
        import time

        self.k = k_ns // 10**6
        self.log.append(("states", self.k, clock))
        self.cmd_stamp[:] = [k_ns, k_ns]
        self.cmd_wall[:] = [time.perf_counter()] * 2

    def publish_clock(self, k_ns):
        if (k_ns // 10**6) % 10:
            return False
        self.log.append(("clock", k_ns // 10**6, None))
        return True

    def spin_until(self, done, deadline, clock=None, step=False, direct=False):
        import time

        clock = clock or time.monotonic
        if direct and done():  # the step's commands, taken at once: their events still queued
            self.taken_directly += len(self.names)
        while not done():  # nothing arrives here: wait out the deadline, as the node would
            if clock() >= deadline:
                return False
        return True

    def publish_outputs(self, *a, **kw):
        self.log.append(("outputs", self.k, None))

    def take_arm_news(self):
        self.log.append(("news", self.k + 1, None))  # before the states of step k + 1
        return 0

    def send_ahead(self, j):
        self.log.append(("ahead", j, None))
        return 2 if j % 100 == 0 else 0  # a chunk for each module every 100 steps

    def reference_in_spare_time(self, j):
        self.log.append(("spare reference", j, None))
        return False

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
    from reconfig_insmc.ros.sim_realtime import _IDLE_AT_LEAST_EVERY

    sim = _StepSim(apply_s)
    steps = 60
    k, reason, _ = Realtime(sim)._run(0, steps, __import__("time").perf_counter())
    assert (k, reason) == (steps, "end")
    during = [s for s, d in sim.idle_calls]
    unbounded = [s for s, d in sim.idle_calls if d is None]
    if forced:
        assert len(unbounded) == steps // (_IDLE_AT_LEAST_EVERY + 1)
        assert all(b - a == _IDLE_AT_LEAST_EVERY + 1 for a, b in zip(unbounded, unbounded[1:]))
    else:  # a step the machine delayed by most of a period leaves none to spare (1 in 10)
        assert unbounded == [] and len(set(during)) >= steps - steps // SPARELESS_AT_MOST


def test_realtime_in_one_process_sends_the_clock_after_the_commands():
    """
    In one process ``/clock`` goes out after the step's commands, not with its states.

    A step that leaves time to spare runs no executor turn between its outputs and the wait
    before the next tick: the next states and commands are taken directly (finding 17), so
    what is queued (the events of the messages taken directly, the modules' callbacks of the
    clock and of the chunks) runs in the spare time.
    """
    sim = _StepSim(0.0)
    steps = 210
    k, reason, _ = Realtime(sim)._run(0, steps, __import__("time").perf_counter())
    assert (k, reason) == (steps, "end")
    log = sim.log
    starts = [i for i, e in enumerate(log) if e[0] == "states"] + [len(log)]
    assert len(starts) == steps + 1
    spared, lacking = 0, []
    for k in range(steps):
        step = log[starts[k]:starts[k + 1]]
        assert step[0] == ("states", k, False)  # the states without the clock
        kinds = [e[0] for e in step]
        assert not [e for e in step if e[0] == "spin" and e[2] == 0.0], (k, step)
        if k % 10 == 0:
            assert kinds.index("clock") < kinds.index("outputs")
        else:
            assert "clock" not in kinds
        if ("spare reference", k + 1, None) in step:  # the IK's knots ahead, in spare time
            spared += 1
            assert kinds.index("spare reference") > kinds.index("ahead")
        if k + 1 < steps and not ("idle" in kinds and "spin" in kinds):
            lacking.append((k, step))  # no wait before the next tick: the recorder's turn, the
            # executor's (a step the machine delayed by most of a period has none to spare)
    assert len(lacking) <= steps // SPARELESS_AT_MOST, lacking
    assert spared > steps // 2  # a step of this fake leaves about a period to spare


@pytest.mark.parametrize("apply_s", [0.0, 2e-3])
def test_a_realtime_step_per_node_takes_the_arms_news_once_before_its_states(apply_s):
    """
    Per node each step takes the announcements and the recorder's reports directly, late or not.

    Its executor turns only while it waits for commands, behind the queued events of the
    commands taken directly past their deadlines: an announcement there waited until the run's
    end on a loaded machine (docs/benchmarks.md, finding 12). With steps that take two periods
    (every one late) as with steps that leave a period to spare: once a step, before its
    states. In one process (the executor's turns run in the spare time) never.
    """
    for shared in (False, True):
        sim = _StepSim(apply_s)
        sim.shares_executor = shared
        steps = 40
        k, reason, _ = Realtime(sim)._run(0, steps, __import__("time").perf_counter())
        assert (k, reason) == (steps, "end")
        kinds = [(e[0], e[1]) for e in sim.log if e[0] in ("news", "states")]
        if shared:
            assert ("news" not in [e[0] for e in kinds]) and len(kinds) == steps
        else:
            assert kinds == [(what, j) for j in range(steps) for what in ("news", "states")]


def test_realtime_in_one_process_runs_the_turns_it_owes_once_no_spare_time_is_left():
    """
    Steps without spare time leave the executor's turns queued up to ``_OWED_AT_MOST``.

    Past it, the turns run after the outputs (``spin_once(0)``), down to the bound: the
    modules' callbacks of the chunks cannot fall behind without end. Each step owes the two
    commands taken directly, the two modules' clock callbacks every 10th step and the two
    chunks every 100th.
    """
    from reconfig_insmc.ros.sim_realtime import _OWED_AT_MOST

    sim = _StepSim(2e-3)  # two periods a step: every step overruns, nothing is spare
    steps = 120
    k, reason, _ = Realtime(sim)._run(0, steps, __import__("time").perf_counter())
    assert (k, reason) == (steps, "end")
    log = sim.log
    starts = [i for i, e in enumerate(log) if e[0] == "states"] + [len(log)]
    owed = 0
    for k in range(steps):
        step = log[starts[k]:starts[k + 1]]
        owed += 2 + 2 * (k % 10 == 0) + 2 * (k + 1 < steps and (k + 1) % 100 == 0)
        quick = [i for i, e in enumerate(step) if e[0] == "spin" and e[2] == 0.0]
        assert len(quick) == max(0, owed - _OWED_AT_MOST), (k, owed, step)
        assert not [e for e in step if e[0] == "spin" and e[2] != 0.0]
        if quick:
            kinds = [e[0] for e in step]
            assert quick[0] > kinds.index("outputs")
        owed = min(owed, _OWED_AT_MOST)
    assert owed == _OWED_AT_MOST


def test_realtime_latencies_are_kept_as_doubles_and_summarized_per_module_and_overall():
    """8 bytes a command (an hour at 1 kHz: about 58 MB for A, not 230 MB of float objects)."""
    from array import array

    rt = Realtime(_Sim("reanchor"))
    rt.pub_wall = {10: 1.0, 20: 2.0}
    arrivals = (("joint1", 10, 1.0001), ("joint1", 20, 2.0003), ("joint2", 10, 1.0002))
    for name, stamp, now in arrivals:
        rt.on_command(name, stamp, now)
    rt.on_command("joint2", 30, 3.0)  # a stamp whose state was not timed: no latency
    assert all(type(v) is array and v.typecode == "d" for v in rt.latency_by_name.values())
    st = rt.stats()
    assert st["latency_p50_us"] == pytest.approx(200.0, abs=1e-6)
    assert st["latency_max_us"] == pytest.approx(300.0, abs=1e-6)
    assert st["joint1.latency_p50_us"] == pytest.approx(200.0, abs=1e-6)
    assert st["joint2.latency_max_us"] == pytest.approx(200.0, abs=1e-6)


def test_realtime_reports_how_late_its_steps_started():
    """``start_late_*``: from each tick to its states going out; a slow step delays the next."""
    fast, slow = Realtime(_StepSim(0.0)), Realtime(_StepSim(1.3e-3))
    for rt in (fast, slow):
        rt._run(0, 40, __import__("time").perf_counter() + 2e-3)
    assert len(fast.start_late) == len(slow.start_late) == 40
    f, s = fast.stats(), slow.stats()
    assert 0.0 <= f["start_late_p50_us"] < 200.0  # on time: the tick, then the states
    assert s["start_late_p50_us"] > 200.0  # each step 0.3 ms past its period: late, re-anchored
    assert f["start_late_p99_us"] >= f["start_late_p50_us"]


@pytest.mark.parametrize(
    "count,spare_s,collected",
    [
        ((10, 0, 0), 1e-3, None),  # the young generation not due
        ((700, 3, 0), 1e-4, 0),  # the young one only
        ((700, 10, 0), 1e-4, 0),  # the middle one due, but no gap for it
        ((700, 10, 0), 8e-4, 1),  # ... and now a gap
        ((700, 40, 0), 1e-4, 1),  # due four times over: now, gap or not
    ],
)
def test_realtime_collects_the_middle_generation_only_in_a_gap_for_it(
    monkeypatch, count, spare_s, collected
):
    """``collect_if_due``: the young generation when due, the middle one when due and time."""
    from reconfig_insmc.ros import spare_time_gc

    calls = []
    fake = types.SimpleNamespace(get_count=lambda: count, collect=calls.append)
    monkeypatch.setattr(spare_time_gc, "gc", fake)
    monkeypatch.setattr(spare_time_gc, "_GC_YOUNG", 700)
    monkeypatch.setattr(spare_time_gc, "_GC_MIDDLE", 10)
    spare_time_gc.collect_if_due(spare_s)
    assert calls == ([] if collected is None else [collected])


def test_the_clock_goes_out_after_the_steps_states():
    """
    ``/clock`` follows the states of its step, or goes out alone (``publish_clock``).

    A module's clock callback then comes after its state's. In one process, where the
    simulator's own command callbacks would also come after it, the realtime stepper sends the
    clock after the commands.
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
    sim.publish_clock = lambda k_ns: PlantSimulator.publish_clock(sim, k_ns)
    PlantSimulator.publish_step(sim, 20 * 10**6, meas, [], ahead=False)
    published = [s for s in sent if not s.startswith("count")]
    assert published == ["state1", "state2", "clock"], sent
    assert "count " + interfaces.CLOCK in sent
    sent.clear()  # without the clock (one process: the caller sends it after the commands)
    PlantSimulator.publish_step(sim, 30 * 10**6, meas, [], ahead=False, clock=False)
    assert [s for s in sent if not s.startswith("count")] == ["state1", "state2"]
    assert [PlantSimulator.publish_clock(sim, k * 10**6) for k in (39, 40, 41)] == [
        False, True, False
    ]
    assert sent[-2:] == ["clock", "count " + interfaces.CLOCK]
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
    sim.local_state_subs = []
    sim.take_arrived_commands = ps.PlantSimulator.take_arrived_commands.__get__(sim)
    sim.take_arrived_directly = ps.PlantSimulator.take_arrived_directly.__get__(sim)
    sim.spin_until = ps.PlantSimulator.spin_until.__get__(sim)
    return sim


def test_a_realtime_step_in_one_process_takes_its_commands_after_each_executor_turn():
    """
    ``direct``: the commands that have arrived are taken with rcl's take, before any turn.

    Their events stay queued in the executor, and ``taken_directly`` counts them for the
    stepper (docs/benchmarks.md, finding 16). Without it only the executor's turns deliver.
    """
    import itertools

    for direct in (True, False):
        sim = _deadline_sim()
        sim.shares_executor, sim.taken_directly = True, 0
        ticks = itertools.count()
        clock = lambda: next(ticks) * 1e-3  # noqa: E731 - 1 ms a reading
        done = sim.spin_until(lambda: len(sim.got) == 3, 0.01, clock, step=True, direct=direct)
        if direct:
            assert done and sim.got == [b"a1", b"a2", b"b1"] and sim.ex.spins == []
            assert sim.taken_directly == 3
        else:  # this fake executor delivers nothing: the wait runs to its deadline
            assert not done and sim.got == [] and sim.taken_directly == 0


def test_a_realtime_step_in_one_process_runs_its_modules_on_their_states_directly():
    """
    ``direct``, with the process's modules (arm_host): their states are taken, then commands.

    Each module's state subscription is taken, which runs its callback, which publishes its
    command; the commands
    are then taken in the same pass, before any executor turn (finding 17), and every
    message taken counts in ``taken_directly``. A command sent by a module whose state
    comes only after an executor turn is taken after that turn.
    """
    sim = _deadline_sim()
    sim.shares_executor, sim.taken_directly = True, 0
    sim._episode_command_subs = [_CommandSub([], sim.got), _CommandSub([], sim.got)]
    order = []

    class _StateSub:
        """A module's state subscription: its callback publishes the module's command."""

        def __init__(self, i, waiting):
            self.i, self.waiting, self.handle = i, waiting, self
            self.msg_type, self.raw = object(), True

        def take_message(self, msg_type, raw):
            return (self.waiting.pop(0), None) if self.waiting else None

        def callback(self, data):
            order.append(("state", self.i, data))
            sim._episode_command_subs[self.i].waiting.append(b"u%d" % self.i)  # its publish

    late = []  # module 2's state arrives with the executor's first turn
    sim.local_state_subs = [_StateSub(0, [b"x0"]), _StateSub(1, late)]

    def spin_once(timeout_sec=None):
        sim.ex.spins.append(timeout_sec)
        late.append(b"x1")

    sim.ex.spin_once = spin_once
    done = sim.spin_until(lambda: len(sim.got) == 2, 10.0, lambda: 0.0, step=True, direct=True)
    assert done and sim.got == [b"u0", b"u1"]
    assert order == [("state", 0, b"x0"), ("state", 1, b"x1")]
    assert len(sim.ex.spins) == 1  # module 1's command came without one
    assert sim.taken_directly == 4  # two states and two commands: four events still queued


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

    take_module = PlantSimulator.take_module  # the simulator's own
    record_rejoin = PlantSimulator.record_rejoin
    add_event = PlantSimulator.add_event

    def release_state(self, i):  # its states carry no torque to hold
        pass

    def __init__(self, stamp_ns):
        self.names = ["joint1", "joint2"]
        self.cmd_stamp = [0, stamp_ns]
        self.lost_stamp = {"joint2": 10 * 10**6}
        self.core = types.SimpleNamespace(period_ns=10**6)
        self.modules = types.SimpleNamespace(
            lost={"joint2": "old"}, restarted=lambda n: True, running={},
            instance=lambda n: "new", same_writer=lambda n: False, inactive=lambda n: False,
        )
        self.modules.take = lambda n: self.modules.running.update({n: "new"})
        self.p = {"expected_recorders": 1}
        self.recorder_matching = RecorderMatching()
        self.recorder_matching.watch("/joint2/command")
        self.recorder_matching.update({"/joint2/command": 1})  # the new node's writer
        self.command_topic = lambda name: f"/{name}/command"
        self.episodes = types.SimpleNamespace(events=[], k0=100)
        self.chunks = types.SimpleNamespace(first={})
        self.log = types.SimpleNamespace(info=lambda text: None)
        self.restarted_at = []

    def get_logger(self):
        return self.log

    def restart_reference(self, i, j):
        self.restarted_at.append((i, j))


@pytest.mark.parametrize("mode,behind,rejoins", [
    ("lockstep", 0, True), ("lockstep", 1, True), ("lockstep", 2, False),
    ("lockstep", 400, False), ("realtime", 0, True), ("realtime", 10, True),
    ("realtime", 11, False), ("realtime", 400, False),
])
def test_a_restarted_node_rejoins_once_it_has_caught_up(mode, behind, rejoins):
    """
    A new node working through old states stays lost until its commands are recent.

    Lockstep: until it answers step k or k-1, else the next step would wait for it and time
    out again. Realtime: until it answers one of the last 10 steps, else the plant would apply
    commands computed for states long past.
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep

    k = 500
    sim = _RejoinSim((k - behind) * 10**6)
    stepper = object.__new__(Lockstep if mode == "lockstep" else Realtime)
    stepper.sim = sim
    stepper.command_matched = lambda name: True
    assert stepper.rejoin_check(1, k * 10**6, k * 1e-3) is (behind == 0)
    assert ("joint2" not in sim.modules.lost) is rejoins
    assert [e.kind for e in sim.episodes.events] == (["module_rejoined"] if rejoins else [])
    # its controller computed steps the plant did not apply: it starts again at the next step
    assert sim.restarted_at == ([(1, k + 1 - 100)] if rejoins else [])


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_restarted_node_rejoins_only_once_the_recorder_has_matched_its_writer(mode):
    """
    Its command writer says it matched the recorders, but the recorder has not said so.

    A reader gets nothing published before it matched the writer: until the recorder's
    ``command`` reader has matched the new writer, the node's commands would be applied and
    not recorded. Realtime has no pause for a restarted node, so this check is its only one.
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep

    k = 500
    sim = _RejoinSim(k * 10**6)
    sim.recorder_matching.watch("/joint2/command")  # the killed node's writer still counted
    stepper = object.__new__(Lockstep if mode == "lockstep" else Realtime)
    stepper.sim = sim
    stepper.command_matched = lambda name: True
    assert stepper.rejoin_check(1, k * 10**6, k * 1e-3) is False
    assert "joint2" in sim.modules.lost and sim.episodes.events == []
    sim.recorder_matching.update({"/joint2/command": 2})  # now the new one too
    assert stepper.rejoin_check(1, k * 10**6, k * 1e-3) is True
    assert "joint2" not in sim.modules.lost
    sim.p["expected_recorders"] = 0  # no recorder: nothing to wait for
    sim.modules.lost["joint2"] = "old"
    sim.recorder_matching.watch("/joint2/command")
    assert stepper.rejoin_check(1, k * 10**6, k * 1e-3) is True


def test_a_node_whose_reference_started_again_at_its_rejoin_is_not_restarted_again():
    """The restarted node awaited in lockstep: its controller started at this very step."""
    from reconfig_insmc.ros.sim_stepping import Lockstep

    k = 500
    sim = _RejoinSim(k * 10**6)
    sim.chunks.first[1] = k - 100
    stepper = Lockstep.__new__(Lockstep)
    stepper.sim = sim
    stepper.command_matched = lambda name: True
    assert stepper.rejoin_check(1, k * 10**6, k * 1e-3) is True
    assert sim.restarted_at == [] and "joint2" not in sim.modules.lost


class _LockstepSim:
    """
    A lockstep simulator for ``Lockstep.run``, with joint2 lost before step 0.

    Its restarted node has announced itself with every endpoint matched, and answers the
    states from ``first`` on.

    ``spin_until`` delivers, for the state last published, joint1's command and (if it
    answers that step) joint2's; the plant records the torques it is given.
    """

    take_module = PlantSimulator.take_module  # the simulator's own
    record_loss = PlantSimulator.record_loss
    record_rejoin = PlantSimulator.record_rejoin
    add_event = PlantSimulator.add_event

    def hold_state(self, i, u):  # its states carry no torque to hold
        pass

    def release_state(self, i):
        pass

    def __init__(self, first, steps=12):
        from reconfig_insmc.ros.sim_assembly import ModuleSet

        self.p = {
            "expected_recorders": 1,
            "startup_timeout_s": 0.2,
            "step_timeout_s": 0.05,
            "timeout_policy": "hold",
        }
        self.log = _Log()
        self.log.info = self.log.error = lambda text: None
        self.names = ["joint1", "joint2"]
        self.modules = ModuleSet(self.log)
        for nm in self.names:
            self.modules.announced[nm] = {
                "state": "module announcement", "instance": "new", **_counts(2, 1, 1)
            }
        self.modules.lost["joint2"] = "old"
        self.recorder_matching = RecorderMatching()
        self.recorder_matching.watch("/joint2/command")
        self.recorder_matching.update({"/joint2/command": 1})
        self.lost_stamp = {"joint2": -(10**6)}
        self.held_u = {"joint2": 0.5}
        self.cmd_stamp = [-1, -(10**6)]
        self.cmd_u = [0.0, 0.5]
        self.first = first
        self.episodes = types.SimpleNamespace(k0=0, events=[], flush=lambda: None)
        self.core = types.SimpleNamespace(
            period_ns=10**6, h=1e-3, observe=lambda j: (j * 1e-3, [None, None], [None, None]),
            apply=self._apply,
        )
        self.steps = steps
        self.applied = []  # the torques the plant got, per step
        self.resent = []
        self.chunks = types.SimpleNamespace(first={})
        self.published = -1

    def get_logger(self):
        return self.log

    def restart_reference(self, i, j):
        self.resent.append((i, j))
        self.chunks.first[i] = j

    def command_topic(self, name):
        return f"/{name}/command"

    def publish_step(self, k_ns, meas, refs):
        self.published = k_ns

    def spin_until(self, done, deadline, step=False, clock=None):
        k_ns = self.published
        self.cmd_stamp[0], self.cmd_u[0] = k_ns, 1.0
        if k_ns >= self.first * 10**6:
            self.cmd_stamp[1], self.cmd_u[1] = k_ns, 2.0 + k_ns * 1e-6
        return done()

    def _apply(self, j, u, meas):
        self.applied.append(list(u))
        return {}

    def pause_due(self, k):
        return None

    def publish_outputs(self, *a):
        pass

    def idle(self, _):
        pass

    def progress(self, *a):
        pass


def _lockstep(sim):
    """Return a Lockstep on ``sim`` whose wait for the restarted node comes at step 4."""
    from reconfig_insmc.ros.sim_stepping import Lockstep

    ls = Lockstep(sim)
    ls.last_u["joint2"] = 0.5  # the torque held since the loss
    ls._awaited.add("new")
    real = ls.await_restarted
    ls.await_restarted = lambda k: (ls._awaited.discard("new") if k == 4 else None, real(k))
    return ls


def test_a_matched_restarted_node_is_waited_for_from_the_next_step_and_rejoins_there():
    """
    Lockstep: a restarted node that has matched rejoins at the step after, its first applied.

    Its controller then starts on a state whose command the plant applies (it gets the
    reference from that step on); the steps before hold the lost module's torque.
    """
    sim = _LockstepSim(5)
    ls = _lockstep(sim)
    assert ls.run(0, sim.steps) == (sim.steps, "end", None, {})
    assert sim.resent == [(1, 5)]
    assert [u[1] for u in sim.applied] == [0.5] * 5 + [2.0 + k for k in range(5, sim.steps)]
    assert [(e.kind, e.module, e.t) for e in sim.episodes.events] == [
        ("module_rejoined", "joint2", 5e-3)
    ]
    assert sim.modules.lost == {} and sim.log.lines == []
    # the rejoined node's writer is the one the recorder has now: a next restart needs another
    assert sim.modules.running["joint2"] == "new"
    assert not sim.recorder_matching.matched_anew("/joint2/command")


def test_a_restarted_node_that_answers_before_the_step_it_is_awaited_at_rejoins_there():
    """
    A node that has caught up before the step it is awaited at rejoins at that step, not before.

    Its command of the step before comes from a controller that has not started again (its
    reference starts again at the awaited step), and it may have gone out before the recorder
    matched the node's writer: a killed-module run once applied such a command that the
    recording did not have. So that step holds the lost module's torque, the reference is
    restarted once, and no wait is left behind.
    """
    sim = _LockstepSim(4)
    ls = _lockstep(sim)
    ls.run(0, sim.steps)
    assert sim.resent == [(1, 5)] and ls.rejoin_at == {}
    assert [u[1] for u in sim.applied] == [0.5] * 5 + [2.0 + k for k in range(5, sim.steps)]
    assert [(e.kind, round(e.t * 1e3)) for e in sim.episodes.events] == [("module_rejoined", 5)]


def test_a_wait_left_for_a_module_taken_off_the_arm_is_dropped_when_the_episode_runs():
    """
    A restarted node awaited at a step the episode did not reach, and its module forgotten.

    Re-assembling the arm forgets lost modules no longer on it; their waits go too, or a later
    loss of a module of that name would be awaited for ``startup_timeout_s`` at once.
    """
    sim = _LockstepSim(0)
    sim.modules.lost.clear()  # forgotten (ModuleSet.forget_absent_lost)
    ls = _lockstep(sim)
    ls.rejoin_at["joint2"] = 3
    ls.run(0, sim.steps)
    assert ls.rejoin_at == {}
    assert [u[1] for u in sim.applied] == [2.0 + k for k in range(sim.steps)]


def test_a_matched_restarted_node_that_misses_its_first_step_rejoins_once_caught_up():
    """
    Wait up to startup_timeout_s for its first answer, then go on without losing it again.

    A timeout event and a warning, then the caught-up rule.
    """
    import time

    sim = _LockstepSim(8)
    ls = _lockstep(sim)
    t0 = time.monotonic()
    ls.run(0, sim.steps)
    assert time.monotonic() - t0 >= 0.2
    assert [u[1] for u in sim.applied] == [0.5] * 8 + [2.0 + k for k in range(8, sim.steps)]
    kinds = [(e.kind, e.module, round(e.t * 1e3)) for e in sim.episodes.events]
    assert kinds == [("lockstep_timeout", "joint2", 5), ("module_rejoined", "joint2", 8)]
    # steps 5-7 were computed and not applied: its reference starts again after the rejoin
    assert sim.resent == [(1, 5), (1, 9)]
    assert len(sim.log.lines) == 1 and "joint2" in sim.log.lines[0] and "k=5" in sim.log.lines[0]


@pytest.mark.parametrize("reports,anew", [
    ([2], True),  # the new writer matched; the killed one is still counted
    ([2, 1], True),  # then the killed one's lease ran out
    ([0, 1], True),  # the lease ran out first, then the new writer matched
    ([1], False),
    ([0], False),
    ([], False),
])
def test_the_recorder_has_matched_a_new_writer_once_its_count_rose_above_its_lowest(
    reports, anew
):
    """From one writer when watched: only a rise above the lowest count since tells."""
    m = RecorderMatching()
    m.update({"/joint2/command": 1, "/joint1/command": 1})
    m.watch("/joint2/command")
    for n in reports:
        m.update({"/joint2/command": n})
    assert m.matched_anew("/joint2/command") is anew
    m.update({"/joint1/command": 5})  # not watched: not a restart
    assert not m.matched_anew("/joint1/command")


def test_a_node_restarted_before_its_old_one_is_found_lost_is_still_a_restart():
    """
    The lost instance is the one whose commands the arm took, not the latest announcement.

    A supervisor that restarts a killed node at once: the new node announces itself within
    the step timeout, before the simulator has declared the old one lost.
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _LockstepSim(0)
    sim.modules.lost.clear()
    sim.modules.running = {"joint1": "old1", "joint2": "old"}  # at the episode's start
    sim.modules.announced["joint2"]["instance"] = "new"  # the restarted node's announcement
    Lockstep(sim).lose(1, 0.5, "no command")
    assert sim.modules.lost == {"joint2": "old"} and sim.modules.restarted("joint2")
    assert sim.modules.answering("joint1") == "old1"


def test_realtime_rate_counts_the_stepping_not_the_lead_in_and_the_drain():
    """
    ``off_schedule_wall_time_s``: the 50 ms before the first tick and the wait after the last.

    The fake simulator answers every state at once, so a run of 300 steps that keeps every
    tick steps from its first tick to the end of its last step, 299 periods and the last
    step's own work. The drain waits 20 ms for nothing. A loaded machine can make a step start
    more than a period late (an overrun): the run then takes longer, and that time is stepping.
    """
    import time

    from reconfig_insmc.ros.sim_realtime import LEAD_IN_S

    sim = _StepSim(0.0)
    steps = 300
    t0 = time.perf_counter()
    k, reason, _, stats = Realtime(sim).run(0, steps)
    wall = time.perf_counter() - t0
    assert (k, reason) == (steps, "end")
    off = stats["off_schedule_wall_time_s"]
    assert LEAD_IN_S + 0.019 <= off < wall
    stepping = wall - off
    assert stepping >= (steps - 1) * 1e-3
    if stats["overruns"] == 0:
        assert stepping < steps * 1e-3 + 1e-3


@pytest.mark.parametrize("k,waits", [(0, False), (2500, True)])
def test_an_episode_waits_for_its_first_chunks_to_be_acknowledged_only_after_step_0(
    monkeypatch, k, waits
):
    """
    ``begin_episode``: at a re-assembly the first chunks are waited for before the first state.

    A module node kept from the episode before still holds that episode's samples for the new
    one's first steps; a state that came before the new chunks would be computed with them.
    At step 0 no module holds any, and the wait (until the writer's next heartbeat, 2-3 s with
    one process per node) is left out.
    """
    from reconfig_insmc.ros import plant_simulator as ps

    log = []
    chunks = types.SimpleNamespace(n=100, steps=10**4)
    monkeypatch.setattr(ps, "ReferenceChunks", lambda *a: chunks)
    sim = types.SimpleNamespace(
        episodes=types.SimpleNamespace(begin=lambda *a: {"episode": 1}),
        modules=types.SimpleNamespace(serial=0, running={}), names=["joint1", "joint2"],
        take_module=lambda n: None, publish_description=lambda: None, total_steps=10**4,
        core=types.SimpleNamespace(period_ns=10**6, h=1e-3), cfg=types.SimpleNamespace(
            name="A", modules=[types.SimpleNamespace(type_name="t")] * 2),
        ahead=types.SimpleNamespace(ahead=lambda j: None), p={"step_timeout_s": 0.5, "mode": "x"},
        send_chunks=lambda j: log.append(("sent", j)), pub_ref=["p1", "p2"],
        _wait_acked=lambda pubs, timeout: log.append(("wait", tuple(pubs))),
        get_logger=lambda: types.SimpleNamespace(info=lambda *_: None),
        status=lambda *a: log.append(("status",)),
    )
    ps.PlantSimulator.begin_episode(sim, k, "why")
    assert log == [("sent", 0)] + [("wait", ("p1", "p2"))] * waits + [("status",)]


def test_losses_are_paired_with_their_rejoins_and_a_loss_left_open_degrades_the_run():
    """
    ``lost`` lists each loss with the module's next rejoin; one without a rejoin: degraded.

    The run's end state and ``run``'s exit code follow the README's table: a plant abort
    fails (1) whatever else, an open loss degrades (3), a dead node that was replaced is a
    fault (1).
    """
    from reconfig_insmc.cli import run_exit_code
    from reconfig_insmc.core.plant import PlantEvent
    from reconfig_insmc.ros.plant_simulator import final_state
    from reconfig_insmc.ros.sim_episodes import Episodes

    ep = Episodes(lambda e: None)
    ep.events = [
        PlantEvent(1.0, "module_lost", "joint2", "no command"),
        PlantEvent(1.5, "module_lost", "joint1", "no command"),
        PlantEvent(2.0, "module_rejoined", "joint2", "answers again"),
        PlantEvent(3.0, "module_lost", "joint2", "no command"),
        PlantEvent(3.5, "module_rejoined", "joint1", "answers again"),
        PlantEvent(4.0, "module_rejoined", "joint3", "never lost: no pair"),
        PlantEvent(4.5, "module_lost", "joint3", "no command"),
        PlantEvent(5.0, "reconfigured", "joint1,joint2", "episode 1: re-assembled as A"),
    ]
    lost = ep.lost_intervals()
    assert lost == [
        {"module": "joint2", "t_lost": 1.0, "t_rejoined": 2.0, "t_left": None},
        {"module": "joint1", "t_lost": 1.5, "t_rejoined": 3.5, "t_left": None},
        {"module": "joint2", "t_lost": 3.0, "t_rejoined": None, "t_left": None},
        {"module": "joint3", "t_lost": 4.5, "t_rejoined": None, "t_left": 5.0},
    ]
    assert final_state({}, lost) == "degraded"
    assert final_state({}, lost[:2] + lost[3:]) == "finished"  # joint3 left the arm lost
    assert final_state({}, lost[:2]) == "finished"
    assert final_state({"aborted": {"kind": "hd_overload"}}, lost) == "failed"
    assert run_exit_code({"status": "degraded", "lost": lost}) == 3
    assert run_exit_code({"status": "degraded", "lost": lost, "aborted": True}) == 1
    assert run_exit_code({"status": "finished", "faults": ["joint2 killed"]}) == 1
    assert run_exit_code({"status": "finished", "lost": lost[:2]}) == 0


class _ReplacedSim:
    """A simulator of A whose joint2 node is running, as the arm took it (instance 'old')."""

    record_loss = PlantSimulator.record_loss  # the simulator's own
    add_event = PlantSimulator.add_event

    def hold_state(self, i, u):  # its states carry no torque to hold
        pass

    def __init__(self):
        from reconfig_insmc.ros.sim_assembly import ModuleSet

        self.p = {"timeout_policy": "hold", "expected_recorders": 1}
        self.log = _Log()
        self.log.info = self.log.error = lambda text: None
        self.names = ["joint1", "joint2"]
        self.modules = ModuleSet(self.log)
        for nm in self.names:
            self.modules.on_announce(_announcement(nm, "old"))
            self.modules.running[nm] = "old"
        self.cmd_stamp, self.cmd_u = [7 * 10**6, 7 * 10**6], [0.1, 0.25]
        self.lost_stamp, self.held_u = {}, {}
        self.episodes = types.SimpleNamespace(events=[])

    def get_logger(self):
        return self.log

    def command_topic(self, name):
        return f"/{name}/command"


def _announcement(name, instance, state="module announcement"):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from reconfig_insmc.core import interfaces

    values = {interfaces.INTERFACE_VERSION_KEY: str(interfaces.INTERFACE_VERSION), "index": "1"}
    values.update(instance=instance, mount="{}")
    return DiagnosticStatus(
        name=name,
        hardware_id="hd17_elbow",
        message=state,
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )


@pytest.mark.parametrize("stepper", ["lockstep", "realtime"])
def test_a_node_restarted_before_the_old_one_is_found_lost_is_lost_at_once(stepper):
    """
    The rejoin race: a restarted node announces itself while the old one is not found lost.

    Its commands would be taken as the old node's, with no rejoin check. The stepper's look at
    the announcements (once a step) loses the module at once, with the old node's last command
    held, so the new node rejoins only through the check; a look that finds nothing new, or
    an announcement of the same node, loses nothing.
    """
    from reconfig_insmc.ros.sim_stepping import Lockstep

    sim = _ReplacedSim()
    st = (Lockstep if stepper == "lockstep" else Realtime).__new__(
        Lockstep if stepper == "lockstep" else Realtime
    )
    st.sim, st._activity = sim, sim.modules.activity
    assert st.replaced(0.007) == []
    sim.modules.on_announce(_announcement("joint2", "old"))  # the same node, announced again
    assert st.replaced(0.007) == [] and not sim.modules.lost
    sim.modules.on_announce(_announcement("joint2", "new"))  # its restarted node
    assert st.replaced(0.008) == [1]
    assert sim.modules.lost == {"joint2": "old"} and sim.modules.restarted("joint2")
    assert sim.lost_stamp == {"joint2": 7 * 10**6} and sim.held_u == {"joint2": 0.25}
    (ev,) = sim.episodes.events
    assert (ev.kind, ev.module, ev.t) == ("module_lost", "joint2", 0.008)
    assert "instance old" in ev.detail and "instance new" in ev.detail
    assert st.replaced(0.009) == []  # lost once


def _port_members() -> set:
    from reconfig_insmc.ros.stepping_port import SimulatorPort

    methods = {n for n, v in vars(SimulatorPort).items() if callable(v) and n[0] != "_"}
    return set(SimulatorPort.__annotations__) | methods


def _sim_uses(source: str) -> tuple[set, list]:
    """Return the simulator's attributes a stepper's source names, and its writes to it."""
    import ast

    def on_sim(node) -> bool:  # sim.x or self.sim.x
        v = node.value
        return isinstance(v, ast.Name) and v.id == "sim" or (
            isinstance(v, ast.Attribute) and v.attr == "sim"
            and isinstance(v.value, ast.Name) and v.value.id == "self"
        )

    def rooted(node) -> bool:  # sim.x, sim.x.y, sim.x[i]: anything inside the simulator
        while isinstance(node, (ast.Attribute, ast.Subscript)):
            if isinstance(node, ast.Attribute) and on_sim(node):
                return True
            node = node.value
        return False

    tree = ast.parse(source)
    used = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and on_sim(n)}
    writes = []
    for n in ast.walk(tree):
        targets = (
            n.targets if isinstance(n, (ast.Assign, ast.Delete))
            else [n.target] if isinstance(n, ast.AugAssign) else []
        )
        for t in targets:
            for el in t.elts if isinstance(t, ast.Tuple) else [t]:
                if rooted(el):
                    writes.append(f"line {n.lineno}: {ast.unparse(el)}")
    return used, writes


def test_the_steppers_use_the_simulator_only_through_its_port_and_assign_none_of_it():
    """
    ``SimulatorPort`` names all the steppers take from the simulator; they change it by calls.

    No assignment, augmented assignment or ``del`` inside the simulator (``sim.x = ...``,
    ``sim.x[i] = ...``, ``del sim.x.y[n]``), and no attribute the port does not name.
    """
    from pathlib import Path

    from reconfig_insmc.ros import sim_realtime, sim_stepping

    members = _port_members()
    for mod in (sim_stepping, sim_realtime):
        used, writes = _sim_uses(Path(mod.__file__).read_text())
        assert used <= members, f"{mod.__name__}: {sorted(used - members)}"
        assert writes == [], f"{mod.__name__}: {writes}"
    # the check itself sees a write and a name outside the port
    used, writes = _sim_uses(
        "sim.taken_directly = 0\nself.sim.held_u['a'] += 1\ndel sim.modules.lost[n]\n"
        "sim.a, b = 1, 2\n"
    )
    assert len(writes) == 4 and "taken_directly" in used - members


def test_the_simulator_has_every_member_of_the_steppers_port():
    """Its methods on the class; its attributes set in its own code (``self.x = ...``)."""
    import ast
    import inspect

    from reconfig_insmc.ros import plant_simulator

    tree = ast.parse(inspect.getsource(plant_simulator.PlantSimulator))
    assigned = {
        t.attr for n in ast.walk(tree) if isinstance(n, (ast.Assign, ast.AnnAssign))
        for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
        if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self"
    }
    have = {n for n in _port_members() if callable(getattr(PlantSimulator, n, None))}
    assert _port_members() - have - assigned == set()
