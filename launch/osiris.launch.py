"""Launch the Osiris pipeline with ``ros2 launch`` (a full ROS 2 Jazzy install with launch_ros).

    ros2 launch osiris_ros osiris.launch.py bag:=/path/to/zed_bag [out:=DIR] [lockstep:=true]
        [rate:=1.0] [depth:=sgbm] [semantics:=...] [farm_dir:=DIR] [compressed:=true]
        [composed:=true] [imu:=false] [params:=FILE]

The same processes with the same parameters as ``scripts/launch.py`` (both come from
``osiris_ros/pipeline.py``; ``test/test_launch_file.py`` keeps them in step): each node its own
process (or one ``composed`` process), the package's ``config/osiris.yaml`` plus this run's overrides
(``OUT/launch_params.yaml``), the bag played by ``bag_player``; the keyframe stages start with
``nice -n pipeline.STAGE_NICE`` (the camera path first). When the bag has played, the launch
waits ``DRAIN_S`` seconds for the last keyframes to reach the graph, then shuts down; scene_graph_node
saves ``OUT/scene_graph.json`` on shutdown (``composed:=true`` runs until Ctrl-C). For a live ZED,
leave ``bag`` empty and start the ZED driver yourself: then no player is started.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler, TimerAction
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from osiris_ros import pipeline

DRAIN_S = 15.0  # after the bag: time for the last keyframes to reach the graph


def _actions(context):
    arguments = {name: LaunchConfiguration(name).perform(context) for name in pipeline.LAUNCH_ARGUMENTS}
    live = not arguments["bag"]
    if live:
        arguments["bag"] = "live"
    opts = pipeline.options_from_arguments(arguments)
    files = [str(f) for f in pipeline.params_files(opts, arguments["params"] or None)]
    specs = pipeline.processes(opts.composed, with_player=not live, remote=opts.remote)
    actions = []
    for spec in specs:
        node = Node(package=pipeline.PACKAGE, executable=spec.executable, name=spec.name,
                    arguments=list(spec.arguments), parameters=files, output="screen",
                    prefix=spec.prefix)
        actions.append(node)
    player = actions[-1]
    if not live and not opts.composed:  # a composed process runs until Ctrl-C
        actions.append(RegisterEventHandler(OnProcessExit(target_action=player, on_exit=[
            TimerAction(period=DRAIN_S, actions=[EmitEvent(event=Shutdown(reason="bag played"))])])))
    return actions


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=pipeline.LAUNCH_DEFAULTS[name], description=text)
          for name, text in pipeline.LAUNCH_ARGUMENTS.items()),
        OpaqueFunction(function=_actions),
    ])
