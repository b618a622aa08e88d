"""
The verb replay: republish a recording on its topics (like ``ros2 bag play``), in this process.

With ``--verify`` it checks the recording instead, by replaying its commands
(:mod:`reconfig_insmc.verify`). ``bag``, rclpy and the player are imported only when the verb
runs (rclpy alone takes about 0.3 s to import, where ``--help`` takes 0.1 s); ``--verify`` needs
none of them.
"""

from __future__ import annotations

import importlib
import math
import os
import sys
from pathlib import Path

from reconfig_insmc.cli.common import UserError, check_node_environment

#: the module that implements ``--verify``
VERIFY_MODULE = "reconfig_insmc.verify"


def _replay_number(
    option: str,
    text: str,
    cast,
    low: float,
    low_ok: bool,
    high: float | None = None,
    note: str = "",
):
    try:
        v = cast(text)
    except (TypeError, ValueError):
        raise UserError(
            f"{option}: not {'a whole' if cast is int else 'a'} number: {text!r}"
        ) from None
    if (
        not math.isfinite(v)
        or v < low
        or (v == low and not low_ok)
        or (high is not None and v > high)
    ):
        bound = f">= {low:g}" if low_ok else f"> {low:g}"
        if high is not None:
            bound += f" and <= {high:g}"
        raise UserError(f"{option} must be {bound}{note}, got {text!r}")
    return v


def _replay_verify(path: Path, args) -> int:
    """``replay --verify``: implemented by reconfig_insmc.verify (imported only when asked for)."""
    try:  # by name, from sys.modules: the runner and ROS come with it, and a test stands in
        verify = importlib.import_module(VERIFY_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name != VERIFY_MODULE:
            raise
        raise UserError("--verify is not available") from None
    fn = getattr(verify, "verify_recording", None)
    if fn is None:
        raise UserError("--verify is not available")
    code = fn(path, args)
    return 0 if code is None else int(code)


def _ros_environment(domain: int | None) -> None:
    """
    Set this process's ROS environment for the player, which runs here, not in a child.

    rcl reads ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` from the environment when
    the player calls ``rclpy.init``, and ament_index finds the message packages of the pinned
    ROS wheels through ``AMENT_PREFIX_PATH``: the environment is their only input.
    """
    if domain is not None:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
            p for p in (sys.prefix, os.environ.get("AMENT_PREFIX_PATH", "")) if p
        )


def cmd_replay(args) -> int:
    """Run ``replay``: play the recording (the player's exit code), or verify it."""
    path = Path(args.file)
    check_node_environment()
    if args.verify:
        return _replay_verify(path, args)
    rate = _replay_number("--rate", args.rate, float, 0.0, True, note=" (0 = as fast as possible)")
    wait_for = _replay_number("--wait-for-subscribers", args.wait_for_subscribers, int, 0, True)
    wait_timeout = _replay_number("--wait-timeout", args.wait_timeout, float, 0.0, False)
    domain = (
        None
        if args.domain_id is None
        else _replay_number("--domain-id", args.domain_id, int, 0, True, 232)
    )
    from reconfig_insmc.bag import McapIOError, replay_topics  # slow: see the module docstring

    try:  # the recording and the topic names, before ROS starts
        replay_topics(path, args.topics)
    except McapIOError as exc:
        raise UserError(str(exc)) from None
    _ros_environment(domain)
    try:
        # rclpy, after the environment it reads is set: see the module docstring
        from rclpy.parameter import Parameter

        from reconfig_insmc.ros import mcap_player

        overrides = [
            Parameter("input", value=str(path)),
            Parameter("rate", value=float(rate)),
            Parameter("loop", value=bool(args.loop)),
            Parameter("wait_for_subscribers", value=int(wait_for)),
            Parameter("wait_timeout_s", value=float(wait_timeout)),
        ]
        if args.topics:
            overrides.append(Parameter("topics", value=list(args.topics)))
        return mcap_player.main(args=["reconfig-insmc-replay"], parameter_overrides=overrides)
    except KeyboardInterrupt:  # before the player's own signal handling was in place
        print("replay: interrupted before it started", file=sys.stderr)
        return 0


def add_replay(rp) -> None:
    """Declare the arguments of ``replay``."""
    rp.add_argument("file", help="a .mcap file or its bag directory")
    rp.add_argument(
        "--rate",
        default="1.0",
        metavar="R",
        help="speed relative to the recorded time; 0 = as fast as possible",
    )
    rp.add_argument(
        "--loop",
        action="store_true",
        help="play again and again until Ctrl-C (/clock jumps back to the start on every pass)",
    )
    rp.add_argument(
        "--topics",
        nargs="+",
        default=None,
        metavar="TOPIC",
        help="replay only these topics (and /clock)",
    )
    rp.add_argument(
        "--domain-id", default=None, metavar="N", help="ROS_DOMAIN_ID (default: the environment's)"
    )
    rp.add_argument(
        "--wait-for-subscribers",
        default="0",
        metavar="N",
        help="before the first message, wait until every topic has N subscriptions (default 0)",
    )
    rp.add_argument(
        "--wait-timeout",
        default="10",
        metavar="S",
        help="give up that wait after S seconds (exit 1; default 10)",
    )
    rp.add_argument(
        "--verify", action="store_true", help="check the recording instead of publishing it"
    )
    rp.add_argument(
        "--verify-steps",
        default=None,
        metavar="N",
        help="--verify: check only the first N steps (default: all)",
    )
    rp.add_argument(
        "--tolerance",
        default=None,
        metavar="X",
        help="--verify: largest accepted |recorded - replayed| command "
        "(N m; default 0 = bitwise equal)",
    )
    rp.set_defaults(func=cmd_replay)
