"""Launch the edcc_ros graph on a ROS install: ``ros2 launch edcc_ros edcc.launch.py``.

``device:=sim`` (default) starts the simulated graph of config/graph.yaml; ``device:=driver
port:=/dev/ttyACM0`` the loop of a real device in one process, with config/hardware.yaml.
``ros2 launch edcc_ros edcc.launch.py --show-args`` describes every argument; what they start
is decided in edcc_ros.runtime.launching (the same graph and parameters as scripts/run_experiment).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from edcc_ros.runtime.launching import launch_arguments, launch_plan


def _nodes(context, *args, **kwargs):
    values = {a.name: LaunchConfiguration(a.name).perform(context)
              for a in launch_arguments()}
    return [Node(package='edcc_ros', executable=p.executable, name=p.name,
                 arguments=p.arguments, parameters=p.parameters, additional_env=p.env,
                 output='screen', emulate_tty=True)
            for p in launch_plan(values)]


def generate_launch_description():
    declared = []
    for a in launch_arguments():
        options = {'choices': list(a.choices)} if a.choices else {}
        declared.append(DeclareLaunchArgument(a.name, default_value=a.default,
                                              description=a.description, **options))
    return LaunchDescription([*declared, OpaqueFunction(function=_nodes)])
