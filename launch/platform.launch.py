"""The bringup graph for a full ROS 2 install: ros2 launch parallel_platform platform.launch.py."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from platform_graph.bringup import DEFAULT_DOMAIN_ID, NODES


def generate_launch_description():
    """The nodes of `platform_graph.bringup.NODES`, with the same parameter files."""
    config = os.path.join(get_package_share_directory('parallel_platform'), 'config')
    mode = LaunchConfiguration('mode')
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    arguments = [
        DeclareLaunchArgument('mode', default_value='realtime',
                              description='realtime (wall clock) or lockstep (/clock from '
                              'the simulator)'),
        DeclareLaunchArgument('profile', default_value='seed_steps',
                              description='reference profile: hold, seed_steps, sine'),
        DeclareLaunchArgument('rate_hz', default_value='1000.0',
                              description='control rate [Hz]'),
        DeclareLaunchArgument('rerun', default_value='true',
                              description='start the Rerun logger'),
        DeclareLaunchArgument('domain_id', default_value=str(DEFAULT_DOMAIN_ID),
                              description='ROS_DOMAIN_ID of the graph'),
    ]
    actions = [SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
               SetEnvironmentVariable('ROS_DOMAIN_ID', LaunchConfiguration('domain_id'))]
    for name, module in NODES:
        files = [os.path.join(config, 'nodes.yaml')]
        own = os.path.join(config, f'{name}_node.yaml')
        if os.path.isfile(own):
            files.append(own)
        overrides = {'rate_hz': LaunchConfiguration('rate_hz')}
        if name == 'platform_simulator':
            overrides['mode'] = mode
        else:
            overrides['use_sim_time'] = lockstep
        if name == 'driving_simulator':
            overrides['profile'] = LaunchConfiguration('profile')
        actions.append(Node(
            package='parallel_platform', executable=module.rsplit('.', 1)[1], name=name,
            parameters=files + [overrides], output='screen',
            condition=IfCondition(LaunchConfiguration('rerun'))
            if name == 'rerun_logger' else None))
    return LaunchDescription(arguments + actions)
