"""`ros2 launch escort_bringup escort.launch.py escorts:=3 obstacles:=50 mode:=lockstep ...`

The same system as `escort-launch` (which needs no ROS install): the simulator node and one
escort node per id 0..K-1, each its own process, all reading config/escort.yaml (override with
params_file:=...). Launch arguments: escorts, obstacles, mode (lockstep|realtime), episodes
(0 = forever), policy (a .pt file or "untrained"), record (MCAP path or ""), seed, stamped,
sim_time (escorts with use_sim_time; default false: they read no clock, docs/ros.md "Time").
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context, *args, **kwargs):
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params_file = get("params_file")
    escorts = int(get("escorts"))
    mode = get("mode")
    sim_params = {
        "escorts.count": escorts,
        "mode": mode,
        "episodes": int(get("episodes")),
        "seed": int(get("seed")),
        "record": get("record"),
        "wait_for_escorts": escorts if mode == "lockstep" else 0,
    }
    if get("obstacles"):
        sim_params["obstacles.count"] = int(get("obstacles"))
    common = {k: v for k, v in sim_params.items() if k in ("escorts.count", "obstacles.count")}
    sim = Node(package="escort_bringup", executable="escort_sim", output="screen",
               parameters=[params_file, sim_params])
    actions = [sim,
               # the simulator ends the run after `episodes` episodes: stop the escorts too
               RegisterEventHandler(OnProcessExit(target_action=sim,
                                                  on_exit=[EmitEvent(event=Shutdown(reason="simulator finished"))]))]
    for k in range(escorts):
        actions.append(Node(
            package="escort_bringup", executable="escort_agent", output="screen",
            arguments=["--id", str(k), "--policy", get("policy")],
            parameters=[params_file, dict(common, stamped=get("stamped").lower() == "true",
                                          use_sim_time=get("sim_time").lower() == "true")]))
    return actions


def generate_launch_description():
    share = get_package_share_directory("escort_bringup")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "escort.yaml")),
        DeclareLaunchArgument("escorts", default_value="3"),
        DeclareLaunchArgument("obstacles", default_value="", description="obstacles.count (default: params file)"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep or realtime"),
        DeclareLaunchArgument("episodes", default_value="5", description="0 = forever"),
        DeclareLaunchArgument("policy", default_value="untrained"),
        DeclareLaunchArgument("record", default_value=""),
        DeclareLaunchArgument("seed", default_value="0"),
        DeclareLaunchArgument("stamped", default_value="true"),
        DeclareLaunchArgument("sim_time", default_value="false",
                              description="escorts with use_sim_time (they read no clock: it only adds a /clock wake-up)"),
        OpaqueFunction(function=_nodes),
    ])
