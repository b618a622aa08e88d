"""
Launch the whole arm: the simulator, one module_controller per module and the recorder.

    ros2 launch reconfig_insmc arm.launch.py config:=a mode:=lockstep duration:=10

Each module node runs in its own namespace (``/<module>/controller``) with its own parameter file
(``<output>/params/<module>.yaml``); the recording is ``<output>/run.mcap``, and ``output``
defaults to a new ``runs/<config>_<controller>_<UTC time>``. The nodes, their parameters and
files come from ``reconfig_insmc.launch_plan.arm_plan``, the function ``reconfig-insmc run``
starts its processes from, so the launch file and the runner start the same nodes.
The module nodes are managed nodes (``LifecycleNode``): launch configures, then activates
each (``reconfig_insmc.launch_actions``), and ``ros2 lifecycle set /<module>/controller
deactivate`` takes one out of the running arm. ``processes:=one`` starts them all in one
``arm_host`` process instead (the fast run), which moves its module nodes through their
transitions itself.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from reconfig_insmc.launch_actions import launch_actions
from reconfig_insmc.launch_plan import ARM_ARGUMENTS, arm_launch_nodes


def _nodes(context, *args, **kwargs):
    values = {name: LaunchConfiguration(name).perform(context) for name in ARM_ARGUMENTS}
    return launch_actions(arm_launch_nodes(values))


def generate_launch_description():
    """Return the arm's launch description (arguments: ARM_ARGUMENTS)."""
    return LaunchDescription(
        [
            DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in ARM_ARGUMENTS.items()
        ]
        + [OpaqueFunction(function=_nodes)]
    )
