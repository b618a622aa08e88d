"""
The launch files' actions: every planned node, a module node as a managed node.

``launch/arm.launch.py`` and ``launch/module.launch.py`` turn the plan's launch arguments
(:mod:`reconfig_insmc.launch_plan`) into actions here. A module node is a ``launch_ros``
``LifecycleNode``, planned with ``autostart: false``: launch asks it to configure, and once it
reaches ``inactive`` from ``configuring``, to activate (the pattern of ROS 2's lifecycle demo).
An operator's later ``deactivate`` leaves it inactive: that transition starts in
``deactivating``, so launch does not activate it again. Every other node (the simulator, the
recorder, ``arm_host``, which moves its own module nodes through their transitions) is a plain
``Node``.

Only the launch files import this module: ``launch``, ``launch_ros`` and ``lifecycle_msgs``
come with a ROS 2 install (launch and launch_ros are not on PyPI).
"""

from __future__ import annotations

from launch.actions import EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from reconfig_insmc.launch_plan import MODULE


def node_actions(kwargs: dict) -> list:
    """
    Return the launch actions of one planned node, from its ``launch_ros`` Node arguments.

    A module node: the node, the handler that activates it once configured, and the request to
    configure it. Any other node: the node alone.
    """
    if kwargs["executable"] != MODULE:
        return [Node(**kwargs)]
    node = LifecycleNode(**kwargs)

    def change(transition: int) -> EmitEvent:
        request = ChangeState(
            lifecycle_node_matcher=matches_action(node), transition_id=transition
        )
        return EmitEvent(event=request)

    activate_once_configured = RegisterEventHandler(
        OnStateTransition(
            target_lifecycle_node=node,
            start_state="configuring",
            goal_state="inactive",
            entities=[change(Transition.TRANSITION_ACTIVATE)],
        )
    )
    return [node, activate_once_configured, change(Transition.TRANSITION_CONFIGURE)]


def launch_actions(node_arguments: list[dict]) -> list:
    """Return the launch actions of every planned node, in the plan's order."""
    return [action for kwargs in node_arguments for action in node_actions(kwargs)]
