"""Launch the edcc_ros graph on a ROS install: ``ros2 launch edcc_ros edcc.launch.py``.

Reads the same config/graph.yaml as scripts/run_experiment, so both start the same nodes.
Arguments: ``scenario`` (a core scenario name; empty keeps config/edcc_ros.yaml), ``method``,
``variant``, ``mode`` (lockstep | realtime), ``duration`` [s], ``params_file``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from edcc_ros.core.scenarios import get_scenario
from edcc_ros.graph import config_dir, load_graph, scenario_parameters


def _nodes(context, *args, **kwargs):
    arg = {k: LaunchConfiguration(k).perform(context)
           for k in ('scenario', 'method', 'variant', 'mode', 'duration', 'params_file')}
    overrides = {}
    if arg['scenario']:
        overrides = scenario_parameters(get_scenario(arg['scenario']), arg['method'],
                                        arg['variant'], arg['mode'],
                                        float(arg['duration']) if arg['duration'] else None)
    return [Node(package='edcc_ros', executable=spec.executable, name=spec.name,
                 output='screen', emulate_tty=True,
                 parameters=[arg['params_file'], overrides.get(spec.name, {})])
            for spec in load_graph()]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='wall_18k'),
        DeclareLaunchArgument('method', default_value='edcc'),
        DeclareLaunchArgument('variant', default_value='dissipative'),
        DeclareLaunchArgument('mode', default_value='realtime'),
        DeclareLaunchArgument('duration', default_value='0'),
        DeclareLaunchArgument('params_file',
                              default_value=str(config_dir() / 'edcc_ros.yaml')),
        OpaqueFunction(function=_nodes),
    ])
