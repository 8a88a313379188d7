"""Launch the tocsd_planner node with the package's config/planner.yaml.

    ros2 launch tocsd_ros planner.launch.py [params_file:=/path/to/planner.yaml]

Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of your own before launching
(the node is also given LOCALHOST discovery below unless the variable is already set).
"""


def generate_launch_description():
    # Imported here: launch/launch_ros are only present on a full ROS 2 install.
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
    from launch.substitutions import EnvironmentVariable, LaunchConfiguration, PathJoinSubstitution
    from launch_ros.actions import Node
    from launch_ros.substitutions import FindPackageShare

    default_params = PathJoinSubstitution([FindPackageShare('tocsd_ros'), 'config', 'planner.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='parameters of the tocsd_planner node'),
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               EnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', default_value='LOCALHOST')),
        Node(package='tocsd_ros', executable='planner', name='tocsd_planner', output='screen',
             parameters=[LaunchConfiguration('params_file')]),
    ])
