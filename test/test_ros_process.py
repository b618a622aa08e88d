"""
A node process's set-up: its timer slack and its optional realtime scheduling.

The timer slack is read back from the kernel (``prctl(PR_GET_TIMERSLACK)``, and ``/proc/PID``
for a process), in the thread that set it, in a thread it starts, and in a node process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

pytest.importorskip("rclpy")

from reconfig_insmc.ros import common as rc  # noqa: E402

HAS_SLACK = rc.timer_slack_ns() is not None
_START_NS = 50_000  # the probe processes' slack before they set theirs (Linux's default)


class _Log:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(("warning", text))

    def info(self, text):
        self.lines.append(("info", text))


class _Node:
    def __init__(self):
        self.log = _Log()

    def get_logger(self):
        return self.log


def test_realtime_priority_says_so_when_not_permitted_and_goes_on(monkeypatch):
    import os

    from reconfig_insmc.ros import common as rc

    calls = []

    def refuse(pid, policy, param):
        calls.append((pid, policy, param.sched_priority))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    node = _Node()
    assert rc.realtime_scheduling(node, 0) is False and calls == []  # 0: nothing asked
    assert rc.realtime_scheduling(node, 50) is False
    assert calls == [(0, os.SCHED_FIFO, 50)]
    (level, text), = node.log.lines
    assert level == "warning" and "not permitted" in text and "normal scheduling" in text


def test_the_timer_slack_comes_from_the_environment():
    env = rc.TIMER_SLACK_ENV
    assert rc.timer_slack_from_env({}) == rc.TIMER_SLACK_NS == 1
    assert rc.timer_slack_from_env({env: " "}) == 1
    assert rc.timer_slack_from_env({env: "2000"}) == 2000
    assert rc.timer_slack_from_env({env: "0"}) is None  # the system's own
    for bad in ("-1", "1.5", "fast"):
        with pytest.raises(ValueError, match=env):
            rc.timer_slack_from_env({env: bad})
    with pytest.raises(ValueError):
        rc.set_timer_slack(0)  # prctl would read 0 as "back to the default"


@pytest.mark.skipif(not HAS_SLACK, reason="no timer slack (not Linux)")
def test_set_timer_slack_sets_the_kernels_value_and_new_threads_inherit_it():
    seen = {}

    def child():
        seen["child"] = rc.timer_slack_ns()

    def work():  # a thread of its own: the test process keeps its slack
        seen["before"] = rc.timer_slack_ns()
        seen["returned"] = rc.set_timer_slack(1234)
        seen["after"] = rc.timer_slack_ns()
        t = threading.Thread(target=child)
        t.start()
        t.join()

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen["before"] != 1234
    assert seen["returned"] == seen["after"] == seen["child"] == 1234
    assert rc.timer_slack_ns() != 1234  # this thread untouched


_PROBE = """
import sys, threading
from reconfig_insmc.ros import common as rc
if not rc.init_rclpy("probe", ["probe"]):
    sys.exit(2)
import rclpy
from std_msgs.msg import String
node = rclpy.create_node("probe")
node.create_publisher(String, "probe", 10)
later = []
t = threading.Thread(target=lambda: later.append(rc.timer_slack_ns()))
t.start()
t.join()
print(rc.timer_slack_ns(), later[0], open("/proc/self/timerslack_ns").read().strip())
node.destroy_node()
rclpy.shutdown()
"""


def _probe(value):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID="231")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.pop(rc.TIMER_SLACK_ENV, None)
    if value is not None:
        env[rc.TIMER_SLACK_ENV] = value
    return subprocess.run(  # the child starts from a known slack, whatever this process has
        [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=60,
        preexec_fn=(lambda: rc.set_timer_slack(_START_NS)) if HAS_SLACK else None,
    )


@pytest.mark.skipif(not HAS_SLACK, reason="no timer slack (not Linux)")
def test_a_node_process_and_the_threads_it_starts_get_the_timer_slack():
    r = _probe(None)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1", "1", "1"]  # its thread, a later one, /proc/PID
    r = _probe("0")  # the system's slack: what the process started with
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(_START_NS)] * 3


def test_a_bad_timer_slack_is_one_error_line():
    r = _probe("soon")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"probe: error: {rc.TIMER_SLACK_ENV}='soon': must be a whole number of ns (0: the "
        "system's slack)"
    ]


@pytest.mark.parametrize("argv", [
    ["run", "--config", "a", "--controller", "smc", "--duration", "0.1"],
    ["replay", "no-such.mcap", "--verify"],
])
def test_the_cli_refuses_a_bad_timer_slack_before_it_starts_a_node(tmp_path, argv):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env[rc.TIMER_SLACK_ENV] = "1.5"
    if argv[0] == "run":
        argv = [*argv, "--out", str(tmp_path / "out")]
    r = subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.cli", *argv],
        env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"error: {rc.TIMER_SLACK_ENV}='1.5': must be a whole number of ns (0: the system's slack)"
    ]
    assert not (tmp_path / "out" / "run.mcap").exists()
