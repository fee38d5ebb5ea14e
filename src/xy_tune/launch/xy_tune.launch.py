"""
Launch one table's tuning graph: trajectory, X and Y axis, contour evaluator, tuner.

``ros2 launch xy_tune xy_tune.launch.py namespace:=/machine1 real_time_factor:=0.0
samples_per_message:=1000 pace_by_demand:=true autostart:=true`` starts what
``xy_tune online --processes --namespace /machine1`` starts: the nodes, namespaces, role
parameters, remappings and respawn settings come from the one description both use,
:func:`xy_tune.graph_description.graph_nodes` (``test/test_launch_file.py`` compares them).
Not run on the development machines (no ``launch`` there: the PyPI ROS wheels lack it).
"""

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from xy_tune.graph_description import (LAUNCH_ARGUMENTS, graph_nodes, launch_parameters,
                                       role_arguments)

RESPAWN_DELAY_S = 1.0
"""Wait before a respawned node starts again [s]."""


def _nodes(context):
    arguments = {name: LaunchConfiguration(name).perform(context) for name in LAUNCH_ARGUMENTS}
    params_file = arguments['params_file'] or str(
        f'{get_package_share_directory("servo_axis_sim")}/config/table.yaml')
    return [Node(package=node.package, executable=node.executable, name=node.name,
                 namespace=node.namespace, output='screen',
                 parameters=[params_file, launch_parameters(node, arguments)],
                 ros_arguments=role_arguments(node), remappings=list(node.remappings),
                 respawn=node.respawn, respawn_delay=RESPAWN_DELAY_S if node.respawn else 0.0)
            for node in graph_nodes(arguments['namespace'])]


def generate_launch_description():
    """Return the launch description: the arguments, then the table's nodes."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=description)
         for name, (default, description) in LAUNCH_ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
