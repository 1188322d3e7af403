"""Launch the graph: plant, controller and shaper in one namespace, for the five-bar (default) or
any robot of a params file (``robot.kind: planar``) or shipped preset.

    ros2 launch bringup_scripts pkm.launch.py
    ros2 launch bringup_scripts pkm.launch.py mode:=realtime namespace:=/pkm2 shaper:=zvd
    ros2 launch bringup_scripts pkm.launch.py params_file:=/path/to/robot.yaml use_sim_time:=true
    ros2 launch bringup_scripts pkm.launch.py preset:=3rrr

Every node gets the same params file (``/**`` sections robot, control, limits and the node
sections graph, plant, controller, shaper; docs/graph.md) and the overrides below. This is
the launch-system equivalent of ``pkm up`` (which also runs without ros2 launch).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = (("pkm_plant", "plant"), ("pkm_controller", "controller"), ("pkm_shaper", "shaper"))


def _default_params_file() -> str:
    try:
        share = get_package_share_directory("pkm_msgs_py")
        path = os.path.join(share, "params", "paper.yaml")
        if os.path.isfile(path):
            return path
    except LookupError:
        pass
    import pkm_msgs_py.robot
    return str(pkm_msgs_py.robot.preset_path("paper"))


def _params_file(preset: str, params_file: str) -> str:
    """The params file of ``preset`` (paper, 3rrr, 3prr, 3rpr) if one is named, else ``params_file``."""
    if not preset:
        return params_file
    import pkm_msgs_py.robot
    return str(pkm_msgs_py.robot.preset_path(preset))


def _nodes(context):
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params_file = _params_file(get("preset"), get("params_file"))
    overrides = {"plant.mode": get("mode"), "graph.control_rate": float(get("control_rate")),
                 "use_sim_time": get("use_sim_time").lower() == "true"}
    shaper = {k: get(k) for k in ("shaper", "modes", "design", "profile") if get(k)}
    shaper_overrides = {("shaper.family" if k == "shaper" else f"shaper.{k}"): v for k, v in shaper.items()}
    actions = []
    for package, executable in NODES:
        params = [params_file, overrides]
        if executable == "plant":
            params = [get("plant_params_file") or params_file,
                      dict(overrides, use_sim_time=False)]     # the plant publishes /clock itself
        if executable == "shaper":
            params.append(shaper_overrides)
        actions.append(Node(package=package, executable=executable, name=executable,
                            namespace=get("namespace"), parameters=params,
                            arguments=["--executor", get("executor")], output="screen",
                            emulate_tty=True))
    return actions


def generate_launch_description():
    args = [
        DeclareLaunchArgument("namespace", default_value="/pkm", description="namespace of the graph"),
        DeclareLaunchArgument("params_file", default_value=_default_params_file(),
                              description="ROS 2 params file (robot, control, limits, node sections)"),
        DeclareLaunchArgument("preset", default_value="",
                              description="a shipped robot (paper, 3rrr, 3prr, 3rpr) instead of params_file"),
        DeclareLaunchArgument("plant_params_file", default_value="",
                              description="params file of the plant only (a robot the model does not know; "
                                          "default: params_file)"),
        DeclareLaunchArgument("mode", default_value="lockstep", choices=["lockstep", "realtime"],
                              description="plant stepping"),
        DeclareLaunchArgument("control_rate", default_value="1000.0", description="graph rate in Hz"),
        DeclareLaunchArgument("executor", default_value="events", choices=["events", "single"],
                              description="rclpy executor of each node"),
        DeclareLaunchArgument("use_sim_time", default_value="false", choices=["true", "false"],
                              description="controller and shaper on the plant's /clock"),
        DeclareLaunchArgument("shaper", default_value="", description="shaper family (default: params file)"),
        DeclareLaunchArgument("modes", default_value="", description="low, high or all (default: params)"),
        DeclareLaunchArgument("design", default_value="",
                              description="pole design (default: params file, refined)"),
        DeclareLaunchArgument("profile", default_value="", description="step, multistep:N, ramp:T"),
    ]
    return LaunchDescription(args + [OpaqueFunction(function=_nodes)])
