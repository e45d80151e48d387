"""Simulation session for a full ROS 2 Jazzy install:

    ros2 launch dar_aifo sim.launch.py mode:=realtime controller:=scheme1-robust \\
        faults:=my_faults.yaml duration:=5.0 record:=runs/r1

The same nodes and parameters as ``dar-sim`` (which runs them as processes
where launch is not installed), and like ``dar-sim`` the launch ends when the
run does: the plant stops itself at the end of the path (or after
``duration``) and its exit shuts the launch down, which stops every other
node with SIGINT (the recorder then finalises the bag).
Like ``dar-sim`` it sets the loop's DDS profile (UDP on 127.0.0.1,
``dar_control/dds.py``) unless the environment names one or sets
``DAR_DDS_TRANSPORT=shm``.

Arguments (the ``dar-sim`` option each stands for in brackets): ``mode``
(--mode, lockstep | realtime), ``controller`` (--controller), ``faults``
(--faults: paper | none | a fault YAML; ``false`` runs without the fault
injector, the plant taking the controller's torque directly; ``true`` = paper), ``duration``
(--duration [s], 0 = the whole path), ``record`` (--record, a bag directory
that must not exist), ``params`` (--params, a scenario YAML). ``--alpha``,
``--kappa``, ``--arc-angle``, ``--rt-priority`` and friends are node
parameters: set them in a copy of config/nodes.yaml.

ARGUMENTS and NODES are plain data, so a test checks them against dar-sim's
options, the console scripts and the nodes' parameter declarations, and
builds the description with stand-ins for launch (not installable here).
"""
#: (name, default, description, the dar-sim option it mirrors)
ARGUMENTS = (
    ("mode", "lockstep", "lockstep | realtime", "--mode"),
    ("controller", "scheme2-adaptive", "controller name (dar-sim --list-controllers)", "--controller"),
    ("faults", "paper", "paper | none | a fault YAML file; false: no fault injector", "--faults"),
    ("duration", "0.0", "simulated time [s] before the plant stops; 0 = the whole path", "--duration"),
    ("record", "runs/launch", "bag directory to create (refused if it exists)", "--record"),
    ("params", "", "scenario YAML merged over config/paper.yaml ('' = the paper's)", "--params"),
)
#: per node: node parameter <- launch argument
_SCENARIO = {"mode": "mode", "params_file": "params"}
NODES = (
    {"executable": "recorder", "name": "recorder", "sim_time": True, "parameters": {"output": "record"}},
    {"executable": "plant", "name": "plant", "sim_time": False,
     "parameters": {**_SCENARIO, "duration_s": "duration"}},
    # no node clock read: they run on the stamps of what they answer (docs/topics.md, "Time")
    {"executable": "fault_injector", "name": "fault_injector", "sim_time": False,
     "parameters": {**_SCENARIO, "faults": "faults"}},
    {"executable": "controller", "name": "controller", "sim_time": False,
     "parameters": {**_SCENARIO, "controller": "controller"}},
    {"executable": "trajectory_planner", "name": "trajectory_planner", "sim_time": False, "parameters": _SCENARIO},
)
#: parameters typed float (a launch argument is a string)
FLOAT_PARAMETERS = ("duration_s",)
PARAMS_FILE = "nodes.yaml"     # in share/dar_aifo/config
#: the node whose exit ends the launch (as dar-sim ends the session when the plant is done)
ENDS_THE_RUN = "plant"
#: ``faults:=false``: no fault injector, the plant listens to the controller directly and
#: waits for one joint_states reader fewer before t = 0 (controller, recorder)
NO_FAULTS = "false"
REMAP_NO_FAULTS = (("/dar/effort_applied", "/dar/effort_command"),)
MIN_SUBSCRIBERS = {"faults": 3, "no_faults": 2}


def generate_launch_description():
    import os

    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler, SetEnvironmentVariable
    from launch.conditions import IfCondition, UnlessCondition
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.substitutions import LaunchConfiguration, PythonExpression
    from launch_ros.actions import Node
    from launch_ros.parameter_descriptions import ParameterValue

    params = os.path.join(get_package_share_directory("dar_aifo"), "config", PARAMS_FILE)
    arg = {name: LaunchConfiguration(name) for name, *_ in ARGUMENTS}
    lockstep = PythonExpression(["'", arg["mode"], "' == 'lockstep'"])
    with_faults = PythonExpression(["'", arg["faults"], "'.lower() != '", NO_FAULTS, "'"])
    # faults:=true (this file's earlier boolean) means the paper's faults
    arg["faults"] = PythonExpression(["'paper' if '", arg["faults"], "'.lower() == 'true' else '", arg["faults"], "'"])
    actions = [DeclareLaunchArgument(name, default_value=default, description=f"{text} (dar-sim {option})")
               for name, default, text, option in ARGUMENTS]
    # the loop's DDS data over UDP loopback, as dar-sim's (dar_control/dds.py); a profiles
    # file of the user's own, or DAR_DDS_TRANSPORT=shm, is kept
    from dar_control.dds import PROFILES_ENV, apply_transport
    env = dict(os.environ)
    if apply_transport(env) == "udp":
        actions.insert(0, SetEnvironmentVariable(PROFILES_ENV, env[PROFILES_ENV]))
    for spec in NODES:
        node_params = {p: ParameterValue(arg[a], value_type=float if p in FLOAT_PARAMETERS else str)
                       for p, a in spec["parameters"].items()}
        common = dict(package="dar_aifo", executable=spec["executable"], name=spec["name"], output="screen")
        sim_time = {"use_sim_time": lockstep if spec["sim_time"] else False}
        if spec["executable"] == "fault_injector":
            actions.append(Node(**common, parameters=[params, node_params, sim_time],
                                condition=IfCondition(with_faults)))
        elif spec["executable"] == ENDS_THE_RUN:
            # two variants, one launched: with the injector in the loop, or listening to the controller
            for variant, condition, remap in (("faults", IfCondition(with_faults), ()),
                                              ("no_faults", UnlessCondition(with_faults), REMAP_NO_FAULTS)):
                plant = Node(**common, parameters=[params, {**node_params, "min_subscribers": MIN_SUBSCRIBERS[variant]},
                                                   sim_time], remappings=list(remap), condition=condition)
                actions.append(plant)
                actions.append(RegisterEventHandler(OnProcessExit(
                    target_action=plant,
                    on_exit=[EmitEvent(event=Shutdown(reason=f"{ENDS_THE_RUN}: the run is over"))])))
        else:
            actions.append(Node(**common, parameters=[params, node_params, sim_time]))
    return LaunchDescription(actions)
