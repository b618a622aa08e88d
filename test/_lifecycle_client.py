"""
A ROS operator's lifecycle calls, from rclpy (what ``ros2 lifecycle set NODE ...`` does).

    python _lifecycle_client.py NODE ACTION [ACTION ...]

ACTION: ``get`` (``~/get_state``), a transition label for ``~/change_state`` (``deactivate``,
``activate``, ...), or ``sleep:S`` (wall seconds). Prints one JSON line per action:
``{"action": ..., "state": label}`` or ``{"action": ..., "success": bool}``. A separate
process: the test process must not fork after ``rclpy.init``.
"""

import json
import sys
import time

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node


def call(node, client, request, timeout=30.0):
    if not client.wait_for_service(timeout_sec=timeout):
        raise SystemExit(f"service {client.srv_name} not available within {timeout} s")
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    if future.result() is None:
        raise SystemExit(f"no answer from {client.srv_name} within {timeout} s")
    return future.result()


def main(target: str, actions: list[str]) -> None:
    node = Node("lifecycle_operator")
    get = node.create_client(GetState, f"{target}/get_state")
    change = node.create_client(ChangeState, f"{target}/change_state")
    for action in actions:
        t = time.monotonic()
        if action.startswith("sleep:"):
            time.sleep(float(action.split(":", 1)[1]))
            continue
        if action == "get":
            res = call(node, get, GetState.Request())
            out = {"action": action, "state": res.current_state.label}
        else:
            res = call(node, change, ChangeState.Request(transition=Transition(label=action)))
            out = {"action": action, "success": bool(res.success)}
        out["wall_s"] = time.monotonic() - t
        print(json.dumps(out), flush=True)
    node.destroy_node()


if __name__ == "__main__":
    rclpy.init()
    try:
        main(sys.argv[1], sys.argv[2:])
    finally:
        rclpy.try_shutdown()
