"""The simulated prosthesis and the estimator together (no hardware needed):

    ros2 launch ankle_estimator sim_estimator.launch.py [sim_params_file:=PATH]
        [params_file:=PATH] [rviz:=true|false]

Starts ``sim_node`` with ``sim_params_file`` (default: the installed ``config/sim_node.yaml``)
and everything of ``estimator.launch.py`` (``hybrid_node`` with ``params_file``, the static
transform of the markers' frame, optionally RViz). Record beside it with ``ros2 run
ankle_estimator ankle_record BAG``.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'ankle_estimator'


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    return LaunchDescription([
        DeclareLaunchArgument('sim_params_file',
                              default_value=os.path.join(share, 'config', 'sim_node.yaml'),
                              description="sim_node's ROS 2 parameter file"),
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'hybrid_node.yaml'),
                              description="hybrid_node's ROS 2 parameter file"),
        DeclareLaunchArgument('rviz', default_value='false',
                              description='start RViz with viz/ankle.rviz'),
        Node(package=PACKAGE, executable='sim_node', name='sim_node',
             parameters=[LaunchConfiguration('sim_params_file')], output='screen',
             emulate_tty=True),
        IncludeLaunchDescription(
            PythonLaunchDescriptionSource(os.path.join(share, 'launch', 'estimator.launch.py')),
            launch_arguments={'params_file': LaunchConfiguration('params_file'),
                              'rviz': LaunchConfiguration('rviz')}.items()),
    ])
