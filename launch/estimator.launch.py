"""The estimator alone, on a device or beside a lab's own sensor drivers:

    ros2 launch ankle_estimator estimator.launch.py [params_file:=PATH] [namespace:=NS]
        [publish_tf:=true|false] [rviz:=true|false]

Starts ``hybrid_node`` with ``params_file`` (default: the installed ``config/hybrid_node.yaml``),
a static transform ``world`` -> ``ankle`` (the frame of the leg markers and of the GRF wrenches:
the ankle joint ``ANKLE_HEIGHT_M`` above the ground, x forward, z up) so that RViz and Foxglove
have a fixed frame to draw them in, and optionally RViz with ``viz/ankle.rviz``. Other topic
names: ``namespace``, or ``remappings=[('imu', '/your/imu'), ...]`` on the node below.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'ankle_estimator'
FIXED_FRAME = 'world'            # the RViz / Foxglove fixed frame
MARKER_FRAME = 'ankle'           # hybrid_node's marker_frame_id default; /grf frame_id
ANKLE_HEIGHT_M = 0.07            # ankle joint above the ground [m] (0.039 x body height)


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'hybrid_node.yaml'),
                              description="hybrid_node's ROS 2 parameter file"),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics'),
        DeclareLaunchArgument('publish_tf', default_value='true',
                              description=f'publish the static transform {FIXED_FRAME} -> '
                                          f'{MARKER_FRAME}'),
        DeclareLaunchArgument('rviz', default_value='false',
                              description='start RViz with viz/ankle.rviz'),
        Node(package=PACKAGE, executable='hybrid_node', name='hybrid_node',
             namespace=LaunchConfiguration('namespace'), parameters=[params_file],
             output='screen', emulate_tty=True),
        Node(package='tf2_ros', executable='static_transform_publisher',
             name='ankle_frame_publisher', condition=IfCondition(LaunchConfiguration('publish_tf')),
             arguments=['--frame-id', FIXED_FRAME, '--child-frame-id', MARKER_FRAME,
                        '--z', str(ANKLE_HEIGHT_M)]),
        Node(package='rviz2', executable='rviz2', name='rviz2',
             condition=IfCondition(LaunchConfiguration('rviz')),
             arguments=['-d', os.path.join(share, 'viz', 'ankle.rviz')]),
    ])
