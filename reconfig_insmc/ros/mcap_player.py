"""
Node ``mcap_player``: replay a recording like ``ros2 bag play`` (reconfig_insmc.bag.Player).

Parameters: ``input`` (bag directory or .mcap file, required), ``rate`` (default 1.0; 0 = as fast
as possible), ``topics`` (optional list: replay only these, plus /clock), ``loop`` (default false:
play the recording again and again until SIGINT/SIGTERM, like ``ros2 bag play --loop``; /clock
jumps back to the start of the recording on every pass), ``wait_for_subscribers``
(default 0: before the first message, wait until every topic has this many matched
subscriptions; exit 1 if that has not happened within ``wait_timeout_s``, default 10), and
``ack_timeout_s`` (default 10: at the end, wait up to this long for reliable subscribers to
acknowledge everything; at most 2 s after a signal). Exit 0 at the end of the recording (also
on SIGINT/SIGTERM), 1 on a wait timeout, 2 on a bad parameter or an unreadable recording.

    python -m reconfig_insmc.ros.mcap_player --ros-args -p input:=runs/x/bag -p rate:=0.0

``reconfig-insmc replay FILE`` runs this node in the foreground (:func:`main` with
``parameter_overrides``).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any, Dict

from rclpy.node import Node
from rclpy.parameter import Parameter

from reconfig_insmc.ros import common as ros_common
from reconfig_insmc.bag import McapIOError, Player
from reconfig_insmc.core.module_params import ParameterError

NODE_NAME = "mcap_player"
EXIT_OK, EXIT_TIMEOUT, EXIT_USAGE = 0, 1, 2
#: after SIGINT/SIGTERM, wait at most this long for acknowledgements
STOPPED_ACK_TIMEOUT_S = 2.0

#: every parameter of the node
PARAMETERS: Dict[str, ros_common.Param] = {
    "input": ros_common.Param("", "bag directory or .mcap file to replay; required"),
    "rate": ros_common.Param(
        1.0,
        "replay speed relative to the recorded log time; 0 = as fast as possible",
        dynamic=True,
    ),
    "topics": ros_common.Param(
        Parameter.Type.STRING_ARRAY, "replay only these topics (and /clock); default all"
    ),
    "loop": ros_common.Param(
        False,
        "play the recording again and again until stopped (/clock jumps back each pass)",
    ),
    "wait_for_subscribers": ros_common.Param(
        0, "wait until every topic has this many subscriptions before playing"
    ),
    "wait_timeout_s": ros_common.Param(
        10.0, "how long to wait for wait_for_subscribers", dynamic=True
    ),
    "ack_timeout_s": ros_common.Param(
        10.0,
        "how long to wait at the end for reliable subscribers' acknowledgements",
        dynamic=True,
    ),
}
_NUMERIC = ("rate", "wait_timeout_s", "ack_timeout_s")


class McapPlayer(Node):
    def __init__(self, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)
        p = self._read_parameters()
        self.wait_for = p["wait_for_subscribers"]
        self.wait_timeout_s = p["wait_timeout_s"]
        self.ack_timeout_s = p["ack_timeout_s"]
        try:
            self.player = Player(
                self, p["input"], rate=p["rate"], topics=p["topics"], loop=p["loop"]
            )
        except McapIOError as exc:
            raise ParameterError(str(exc)) from None
        total = sum(t.count for t in self.player.topics.values())
        self.get_logger().info(
            f"replaying {total} messages on {len(self.player.topics)} topics from "
            f"{self.player.path} at rate {p['rate']:g}"
            + (" (as fast as possible)" if p["rate"] == 0 else "")
            + (", in a loop until stopped" if p["loop"] else "")
        )

    def _read_parameters(self) -> Dict[str, Any]:
        values: Dict[str, Any] = ros_common.declare_parameters(self, PARAMETERS, ParameterError)
        if not values["input"]:
            raise ParameterError(
                "parameter 'input' (bag directory or .mcap file) is required: -p input:=<path>"
            )
        for name in _NUMERIC:
            v = values[name]
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < 0
            ):
                raise ParameterError(f"parameter {name!r} must be a number >= 0, got {v!r}")
            values[name] = float(v)
        if not isinstance(values["loop"], bool):
            raise ParameterError(f"parameter 'loop' must be true or false, got {values['loop']!r}")
        if values["wait_for_subscribers"] < 0:
            raise ParameterError("parameter 'wait_for_subscribers' must be >= 0")
        values["topics"] = list(values["topics"]) if values["topics"] else None
        return values

    def run_process(self, interrupted: list) -> int:
        """Play the recording (once, or in a loop) until its end or a signal; return the code."""
        code = self.run(lambda: bool(interrupted))
        if interrupted:
            self.get_logger().warning(f"{interrupted[0]}: replay stopped early")
        return code

    def run(self, stop) -> int:
        """Wait for subscribers, play, wait for acknowledgements; return the exit code."""
        if self.wait_for > 0:
            missing = self.player.wait_for_subscribers(self.wait_for, self.wait_timeout_s, stop)
            if stop():
                return EXIT_OK
            if missing:
                self.get_logger().error(
                    f"no {self.wait_for} subscriber(s) after {self.wait_timeout_s:g} s on: "
                    f"{', '.join(missing)}"
                )
                return EXIT_TIMEOUT
        t0 = time.monotonic()
        counts = self.player.play(stop)
        wall = time.monotonic() - t0
        # stopped by a signal: do not keep the user waiting for a slow subscriber
        ack_timeout_s = (
            min(self.ack_timeout_s, STOPPED_ACK_TIMEOUT_S) if stop() else self.ack_timeout_s
        )
        if not self.player.wait_for_acks(ack_timeout_s):
            self.get_logger().warning(
                f"not every message was acknowledged within {ack_timeout_s:g} s"
            )
        total = sum(counts.values())
        passes = f" ({self.player.passes} passes)" if self.player.loop else ""
        self.get_logger().info(
            f"published {total} messages in {wall:.2f} s{passes}: "
            + ", ".join(f"{t}: {n}" for t, n in counts.items())
        )
        return EXIT_OK


def main(args=None, parameter_overrides=None) -> int:
    """
    Run the node until the end of the recording (or a signal); return the exit code.

    ``args``: command line as for ``rclpy.init`` (default ``sys.argv``); ``parameter_overrides``:
    a list of ``rclpy.parameter.Parameter`` that take precedence over ``--ros-args -p``.
    """
    node = lambda: McapPlayer(parameter_overrides=parameter_overrides)  # noqa: E731
    return ros_common.run_node(NODE_NAME, node, args, (ParameterError,))


if __name__ == "__main__":
    sys.exit(main())
