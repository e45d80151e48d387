"""Simulation session for a full ROS 2 Jazzy install:

    ros2 launch dar_aifo sim.launch.py mode:=lockstep

The same nodes and parameters as ``dar-sim`` (which runs them as processes
where launch is not installed). NODES is plain data so a test checks it
against the package's console scripts and parameter declarations without
importing launch.
"""
NODES = (
    {"executable": "recorder", "name": "recorder", "sim_time": True,
     "parameters": {"output": "runs/launch"}},
    {"executable": "plant", "name": "plant", "sim_time": False, "parameters": {}},
    # no node clock read: they run on the stamps of what they answer (docs/topics.md, "Time")
    {"executable": "fault_injector", "name": "fault_injector", "sim_time": False, "parameters": {}},
    {"executable": "controller", "name": "controller", "sim_time": False, "parameters": {}},
    {"executable": "trajectory_planner", "name": "trajectory_planner", "sim_time": False, "parameters": {}},
)
PARAMS_FILE = "nodes.yaml"     # in share/dar_aifo/config
#: run without the fault injector: the plant listens to the controller directly
REMAP_NO_FAULTS = (("/dar/effort_applied", "/dar/effort_command"),)


def generate_launch_description():
    import os

    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument
    from launch.conditions import IfCondition, UnlessCondition
    from launch.substitutions import LaunchConfiguration, PythonExpression
    from launch_ros.actions import Node

    params = os.path.join(get_package_share_directory("dar_aifo"), "config", PARAMS_FILE)
    mode = LaunchConfiguration("mode")
    faults = LaunchConfiguration("faults")
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    actions = [DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep | realtime"),
               DeclareLaunchArgument("faults", default_value="true", description="run the fault injector")]
    for spec in NODES:
        remap = REMAP_NO_FAULTS if spec["executable"] == "plant" else ()
        common = dict(package="dar_aifo", executable=spec["executable"], name=spec["name"], output="screen",
                      parameters=[params, {"mode": mode, **spec["parameters"]},
                                  {"use_sim_time": lockstep if spec["sim_time"] else False}])
        if spec["executable"] == "fault_injector":
            actions.append(Node(**common, condition=IfCondition(faults)))
        elif spec["executable"] == "plant":
            actions.append(Node(**common, condition=IfCondition(faults)))
            actions.append(Node(**common, remappings=list(remap), condition=UnlessCondition(faults)))
        else:
            actions.append(Node(**common))
    return LaunchDescription(actions)
