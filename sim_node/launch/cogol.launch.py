"""The cogol-ros node stack for full ROS 2 installs (`ros2 launch sim_node cogol.launch.py checkpoint:=...`).

Starts the same processes, with the same parameters, as `cogol up` (cogol_ros/stack.py), which is the
way to run the stack where the launch package is not installed.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    arg = LaunchConfiguration
    args = [
        DeclareLaunchArgument("checkpoint", description="policy checkpoint (.safetensors)"),
        DeclareLaunchArgument("env", default_value="tracking"),
        DeclareLaunchArgument("z", default_value="[3.0]", description="z of the sim, a list"),
        DeclareLaunchArgument("seed", default_value="0"),
        DeclareLaunchArgument("episodes", default_value="1"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep | realtime"),
        DeclareLaunchArgument("namespace", default_value="cogol"),
        DeclareLaunchArgument("use_belief", default_value="true", description="false for situational checkpoints"),
        DeclareLaunchArgument("record", default_value="false"),
        DeclareLaunchArgument("bag", default_value="cogol_bag"),
    ]
    ns = arg("namespace")
    nodes = [
        Node(package="policy_node", executable="belief_node", namespace=ns, condition=IfCondition(arg("use_belief")),
             parameters=[{"checkpoint": arg("checkpoint")}]),
        Node(package="policy_node", executable="policy_node", namespace=ns,
             parameters=[{"checkpoint": arg("checkpoint")}]),
        Node(package="sim_node", executable="recorder", namespace=ns, condition=IfCondition(arg("record")),
             parameters=[{"bag": arg("bag")}]),
        Node(package="sim_node", executable="sim_node", namespace=ns,
             parameters=[{"env": arg("env"), "z": arg("z"), "seed": arg("seed"), "episodes": arg("episodes"),
                          "mode": arg("mode")}]),
    ]
    return LaunchDescription(args + nodes)
