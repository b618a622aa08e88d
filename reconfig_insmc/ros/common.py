"""
ROS 2 helpers shared by the nodes: QoS profiles, the executor, parameters, start-up and signals.

The interface names live in :mod:`reconfig_insmc.core.interfaces` (no ROS import).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
    ParameterUninitializedException,
)
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

# --- QoS -----------------------------------------------------------------------------------


def _reliable(depth: int, durability: DurabilityPolicy) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=durability,
    )


#: step data: reliable, volatile; a reliable writer with KEEP_LAST drops unacknowledged samples
#: once its history is full, so the depth covers a recorder that falls 1000 messages behind
#: (10000 was tried: a module node restarted mid-run then got its states seconds late)
STEP_QOS = _reliable(3000, DurabilityPolicy.VOLATILE)
#: announcements and run status: the last value reaches late joiners
LATCHED_QOS = _reliable(1, DurabilityPolicy.TRANSIENT_LOCAL)
#: the recorder keeps everything until it is written
RECORDER_QOS = _reliable(10000, DurabilityPolicy.VOLATILE)
RECORDER_LATCHED_QOS = _reliable(100, DurabilityPolicy.TRANSIENT_LOCAL)


def take_arrived(sub, deadline: float | None = None) -> int:
    """
    Run ``sub``'s callback on each message that has arrived, taken with rcl's take; no wait.

    What an executor does for a subscription, for a thread that spins none: until nothing is
    left or ``deadline`` (``time.perf_counter``; None: no bound) has passed. Returns how many
    messages were taken.
    """
    clock = time.perf_counter
    handle, msg_type, raw, callback = sub.handle, sub.msg_type, sub.raw, sub.callback
    took = 0
    while deadline is None or clock() < deadline:
        taken = handle.take_message(msg_type, raw)
        if taken is None:
            break
        callback(taken[0])
        took += 1
    return took


def events_executor(context=None):
    """
    Return rclpy's EventsExecutor, the nodes' executor.

    rclpy 7.1.6 (pinned): spin it with spin_once in the main thread; its spin() delivers no
    callbacks to a node with use_sim_time, and it cannot spin in a background thread.
    """
    return EventsExecutor(context=context)


@dataclass(frozen=True)
class Param:
    """
    One node parameter: its default, or a ``Parameter.Type`` for a typed one without default.

    ``read_only``: the node reads it once at start-up (every parameter of these nodes is);
    ``range``: ``(low, high)`` that rcl enforces (floats or ints, like the default);
    ``dynamic``: an int or a float is accepted (a range does not apply then).
    """

    default: Any
    description: str
    read_only: bool = True
    range: tuple | None = None
    dynamic: bool = False

    def descriptor(self):
        """Return the ``rcl_interfaces/ParameterDescriptor`` of this parameter."""
        d = ParameterDescriptor(
            description=self.description,
            read_only=self.read_only,
            dynamic_typing=self.dynamic,
        )
        if self.range is not None:
            lo, hi = self.range
            if isinstance(lo, int) and isinstance(hi, int):
                d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
            else:
                d.floating_point_range = [
                    FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
                ]
        return d


def declare_parameters(node, spec: dict, error=ValueError) -> dict:
    """
    Declare every parameter of ``spec`` (name -> :class:`Param`) on ``node``; return the values.

    An unset typed parameter gives None. A value of the wrong type, or outside its range,
    raises ``error`` naming the parameter.
    """
    values = {}
    for name, param in spec.items():
        try:
            node.declare_parameter(name, param.default, param.descriptor())
            values[name] = node.get_parameter(name).value
        except ParameterUninitializedException:
            values[name] = None
        except (
            InvalidParameterTypeException,
            InvalidParameterValueException,
            ParameterException,
            TypeError,
            ValueError,
        ) as exc:
            raise error(f"parameter {name!r}: {exc}") from None
    return values


#: the environment variable that sets a node process's timer slack (ns; 0: the system's)
TIMER_SLACK_ENV = "RECONFIG_INSMC_TIMER_SLACK_NS"
TIMER_SLACK_NS = 1  # the default: a timed wait ends when it is due, not up to 50 us later
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30  # linux/prctl.h


def _prctl():
    """Return libc's prctl, or None where there is none (not Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def timer_slack_ns() -> int | None:
    """Return the calling thread's timer slack (ns), or None where the system does not say."""
    prctl = _prctl()
    if prctl is None:
        return None
    ns = prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return None if ns < 0 else int(ns)


def set_timer_slack(ns: int) -> int | None:
    """
    Set the calling thread's timer slack to ``ns`` nanoseconds (>= 1); return the value now.

    Linux lets a timed wait (a ``sleep``, an executor's ``spin_once`` with a timeout, even a
    timeout of 0) end up to the slack later than asked, 50 us by default for normal threads,
    which is a twentieth of a 1 kHz period for every wait that finds nothing to do. Threads
    inherit the slack of the thread that creates them, so set it before ``rclpy.init`` to
    cover the middleware's threads too. Any user may lower it; SCHED_FIFO threads ignore it.
    Does nothing and returns None where prctl is not there (not Linux).
    """
    if ns < 1:
        raise ValueError(f"timer slack must be >= 1 ns, got {ns}")
    prctl = _prctl()
    if prctl is None:
        return None
    if prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(int(ns)), 0, 0, 0) != 0:
        return None
    return timer_slack_ns()


def timer_slack_from_env(environ=None) -> int | None:
    """
    Return the node processes' timer slack (ns) from ``RECONFIG_INSMC_TIMER_SLACK_NS``.

    Unset or empty: :data:`TIMER_SLACK_NS` (1 ns); ``0``: None (keep the system's slack);
    raises ValueError for anything but a whole number >= 0.
    """
    text = (os.environ if environ is None else environ).get(TIMER_SLACK_ENV, "").strip()
    if not text:
        return TIMER_SLACK_NS
    try:
        ns = int(text)
    except ValueError:
        ns = -1
    if ns < 0:
        raise ValueError(
            f"{TIMER_SLACK_ENV}={text!r}: must be a whole number of ns (0: the system's slack)"
        )
    return ns or None


def init_rclpy(node_name: str, args=None) -> bool:
    """
    rclpy.init without rclpy's own signal handlers (the caller uses :func:`stop_signals`).

    First the process's timer slack is set (:func:`timer_slack_from_env`), so that every
    thread rclpy and the middleware start inherit it. Malformed ``--ros-args`` or a bad
    ``RECONFIG_INSMC_TIMER_SLACK_NS`` print one error line naming the node and return False.
    """
    try:
        slack = timer_slack_from_env()
    except ValueError as exc:
        print(f"{node_name}: error: {exc}", file=sys.stderr)
        return False
    if slack is not None:
        set_timer_slack(slack)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl reports malformed --ros-args as RCLError
        print(f"{node_name}: error: bad arguments: {exc}", file=sys.stderr)
        return False
    return True


@contextlib.contextmanager
def stop_signals():
    """
    Make SIGINT and SIGTERM append their name to the yielded list instead of raising.

    So a node can finish what it holds (close a recording) before it exits.
    """
    received: list[str] = []

    def on_signal(signum, _frame):
        received.append(signal.Signals(signum).name)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: the simulator (and ``reconfig-insmc run``): every step run, but a module was lost and never
#: rejoined (``/run_status`` ``degraded``)
EXIT_DEGRADED = 3


def realtime_scheduling(node, priority: int) -> bool:
    """
    Run this process under SCHED_FIFO at ``priority`` with its memory locked (0: do nothing).

    Where the user is not permitted (no CAP_SYS_NICE, RLIMIT_RTPRIO or RLIMIT_MEMLOCK too low),
    log one warning that says so and go on with normal scheduling; return whether it applied.
    """
    if not priority:
        return False
    log = node.get_logger()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError) as exc:
        log.warning(
            f"realtime_priority {priority}: SCHED_FIFO not permitted ({exc}); running with "
            "normal scheduling"
        )
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
        err = ctypes.get_errno()
        log.warning(
            f"realtime_priority {priority}: SCHED_FIFO set, but locking memory not permitted "
            f"({os.strerror(err)}); pages may still be swapped out"
        )
    else:
        log.info(f"SCHED_FIFO priority {priority}, memory locked")
    return True


def run_node(
    name: str, make_node: Callable[[], Any], args=None, usage_errors: tuple = (),
    interrupted_code: int = EXIT_OK,
) -> int:
    """
    Run one node as a process's ``main()``; return its exit code.

    rclpy is initialised without its own signal handlers: SIGINT and SIGTERM append their name
    to the list that ``node.run_process(stop)`` gets, so the node finishes what it holds and
    returns its exit code (None: 0). ``usage_errors`` (a bad parameter, a bad configuration)
    print one line ``<name>: error: ...`` and give exit code 2, after the node's
    ``on_usage_error(exc)`` if it has one and exists. ``KeyboardInterrupt`` (the runner that
    started the node is gone) gives ``interrupted_code``. The node's ``close_process(code)``,
    if it has one, runs before the node is destroyed and returns the final code. Malformed
    ``--ros-args`` give exit code 2.
    """
    if not init_rclpy(name, args):
        return EXIT_USAGE
    node = None
    code = EXIT_OK
    with stop_signals() as stop:
        try:
            node = make_node()
            code = node.run_process(stop) or EXIT_OK
        except (KeyboardInterrupt, ExternalShutdownException):
            code = interrupted_code
        except usage_errors as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            code = EXIT_USAGE
            if node is not None and hasattr(node, "on_usage_error"):
                node.on_usage_error(exc)
        finally:
            if node is not None:
                if hasattr(node, "close_process"):
                    code = node.close_process(code)
                node.destroy_node()
            rclpy.try_shutdown()
    return code
