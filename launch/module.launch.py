"""
Launch one module node of a configuration: how a module is added to a running arm.

    ros2 launch reconfig_insmc module.launch.py config:=c3 module:=joint3 controller:=insmc

The node is ``/<module>/controller`` with the parameter file ``<output>/params/<module>.yaml``,
built by ``reconfig_insmc.launch_plan.module_node``, as the runner builds its module nodes. It is
a managed node: launch configures, then activates it (``reconfig_insmc.launch_actions``). The
simulator re-assembles the arm when the new module announces itself and the modules present
form one of its arm descriptions (its ``configs`` parameter).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from reconfig_insmc.launch_actions import launch_actions
from reconfig_insmc.launch_plan import launch_arguments, MODULE_ARGUMENTS
from reconfig_insmc.launch_plan import module_plan_from_arguments


def _nodes(context, *args, **kwargs):
    values = {name: LaunchConfiguration(name).perform(context) for name in MODULE_ARGUMENTS}
    plan = module_plan_from_arguments(values)
    return launch_actions(launch_arguments(plan))


def generate_launch_description():
    """Return the launch description of one module node (arguments: MODULE_ARGUMENTS)."""
    return LaunchDescription(
        [
            DeclareLaunchArgument(name, default_value=default, description=text)
            for name, (default, text) in MODULE_ARGUMENTS.items()
        ]
        + [OpaqueFunction(function=_nodes)]
    )
