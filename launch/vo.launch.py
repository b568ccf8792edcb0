"""Launch vo_node with a params file, sim time and topic remappings.

ros2 launch sginit_ros vo.launch.py params_file:=my.yaml image:=/cam/image_raw camera_info:=/cam/camera_info \
    odometry:=/odom rviz:=true
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory("sginit_ros")
    default_params = os.path.join(share, "config", "params.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params, description="vo_node parameters"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock (bag replay)"),
        DeclareLaunchArgument("image", default_value="/camera/image_raw", description="image topic"),
        DeclareLaunchArgument("camera_info", default_value="/camera/camera_info", description="camera_info topic"),
        DeclareLaunchArgument("odometry", default_value="/vo_node/odometry", description="Odometry output topic"),
        DeclareLaunchArgument("path", default_value="/vo_node/path", description="Path output topic"),
        DeclareLaunchArgument("depth", default_value="/vo_node/keyframe_depth", description="depth output topic"),
        DeclareLaunchArgument("rviz", default_value="false", description="also start rviz2 with config/vo.rviz"),
        Node(
            package="sginit_ros",
            executable="vo_node",
            name="vo_node",
            output="screen",
            parameters=[LaunchConfiguration("params_file"),
                        {"use_sim_time": LaunchConfiguration("use_sim_time"),
                         "input.image_topic": LaunchConfiguration("image"),
                         "input.camera_info_topic": LaunchConfiguration("camera_info")}],
            remappings=[("~/odometry", LaunchConfiguration("odometry")), ("~/path", LaunchConfiguration("path")),
                        ("~/keyframe_depth", LaunchConfiguration("depth"))],
        ),
        Node(
            package="rviz2",
            executable="rviz2",
            arguments=["-d", os.path.join(share, "config", "vo.rviz")],
            parameters=[{"use_sim_time": LaunchConfiguration("use_sim_time")}],
            condition=IfCondition(LaunchConfiguration("rviz")),
        ),
    ])
