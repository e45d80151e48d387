"""launch/sim.launch.py and config/nodes.yaml stay consistent with the console
scripts, the parameters each node declares and dar-sim's options; the launch
description, built with stand-ins for launch and launch_ros (not installable
here), ends the launch when the plant exits."""
import ast
import importlib
import importlib.util
import sys
import types
from pathlib import Path

import pytest
import yaml

from dar_control.recording import layout as L

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = {"controller": "dar_control.nodes.controller", "trajectory_planner": "dar_control.nodes.trajectory_planner",
                "fault_injector": "dar_sim.nodes.fault_injector", "plant": "dar_sim.nodes.plant",
                "recorder": "dar_control.nodes.recorder"}


def console_scripts() -> dict:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict) and any(isinstance(k, ast.Constant) and k.value == "console_scripts"
                                              for k in node.keys):
            lst = node.values[[k.value for k in node.keys].index("console_scripts")]
            return dict(tuple(p.strip() for p in e.value.split("=")) for e in lst.elts)
    raise AssertionError("no console_scripts in setup.py")


def launch_module():
    spec = importlib.util.spec_from_file_location("sim_launch", ROOT / "launch" / "sim.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)     # launch is imported inside generate_launch_description only
    return mod


def specs_of(executable: str) -> dict:
    pytest.importorskip("rclpy")
    mod = importlib.import_module(NODE_MODULES[executable])
    return {s.name: s for s in mod.SPECS}


def test_every_launched_executable_is_a_console_script():
    scripts = console_scripts()
    for node in launch_module().NODES:
        assert node["executable"] in scripts, node["executable"]
        module = scripts[node["executable"]].split(":")[0]
        assert module == NODE_MODULES[node["executable"]]


def test_launch_parameters_and_remappings_exist():
    mod = launch_module()
    assert (ROOT / "config" / mod.PARAMS_FILE).is_file()
    arguments = {a[0] for a in mod.ARGUMENTS}
    for node in mod.NODES:
        declared = specs_of(node["executable"])
        for name, argument in node["parameters"].items():
            assert name in declared, (node["executable"], name)
            assert argument in arguments, (node["executable"], name, argument)
    for a, b in mod.REMAP_NO_FAULTS:
        assert a in L.TOPIC_TYPES and b in L.TOPIC_TYPES


def test_nodes_yaml_matches_the_declarations():
    from dar_control.nodes.params import coerce_value

    data = yaml.safe_load((ROOT / "config" / "nodes.yaml").read_text())
    for node, section in data.items():
        declared = specs_of(node)
        for name, value in section["ros__parameters"].items():
            assert name in declared, f"{node}.{name} is not declared by the node"
            coerce_value(declared[name], value)       # raises if out of range / wrong type


def test_setup_installs_the_launch_file_and_configs():
    text = (ROOT / "setup.py").read_text()
    assert 'glob("launch/*.launch.py")' in text and 'glob("config/*.yaml")' in text


def test_launch_arguments_mirror_dar_sim_options():
    """Each launch argument stands for a dar-sim option with the same default (dar-sim's
    None for --duration/--record/--params is the argument's 'whole path' / fixed path / '')."""
    pytest.importorskip("rclpy")
    from dar_sim.cli import build_parser
    options = {a.option_strings[0]: a for a in build_parser()._actions if a.option_strings}
    for name, default, _, option in launch_module().ARGUMENTS:
        assert option in options, (name, option)
        want = options[option].default
        if want is None:
            assert default in ("", "0.0", "runs/launch"), (name, default)
        else:
            assert default == str(want), (name, default, want)
        if options[option].choices is not None and name != "faults":
            assert default in options[option].choices


# ----------------------------------------------------------- the description, launch stood in for
class _Action:
    """Records how the launch file constructs an action or substitution."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stand_ins(monkeypatch):
    names = {"launch": ["LaunchDescription"],
             "launch.actions": ["DeclareLaunchArgument", "EmitEvent", "RegisterEventHandler",
                                "SetEnvironmentVariable"],
             "launch.conditions": ["IfCondition", "UnlessCondition"],
             "launch.event_handlers": ["OnProcessExit"], "launch.events": ["Shutdown"],
             "launch.substitutions": ["LaunchConfiguration", "PythonExpression"],
             "launch_ros": [], "launch_ros.actions": ["Node"], "launch_ros.parameter_descriptions": ["ParameterValue"],
             "ament_index_python": [], "ament_index_python.packages": []}
    for module, classes in names.items():
        m = types.ModuleType(module)
        for c in classes:
            setattr(m, c, type(c, (_Action,), {}))
        monkeypatch.setitem(sys.modules, module, m)
    sys.modules["ament_index_python.packages"].get_package_share_directory = lambda pkg: f"/share/{pkg}"


def _kind(x):
    return type(x).__name__


def test_the_plant_exit_shuts_the_launch_down(monkeypatch):
    _stand_ins(monkeypatch)
    mod = launch_module()
    desc = mod.generate_launch_description()
    actions = desc.args[0]
    nodes = [a for a in actions if _kind(a) == "Node"]
    handlers = [a for a in actions if _kind(a) == "RegisterEventHandler"]
    plants = [n for n in nodes if n.kwargs["executable"] == "plant"]
    assert len(plants) == 2                                   # with and without the fault injector
    assert {_kind(p.kwargs["condition"]) for p in plants} == {"IfCondition", "UnlessCondition"}
    assert len(handlers) == len(plants)
    for handler, plant in zip(handlers, plants):
        on_exit = handler.args[0]
        assert _kind(on_exit) == "OnProcessExit" and on_exit.kwargs["target_action"] is plant
        (emit,) = on_exit.kwargs["on_exit"]
        assert _kind(emit) == "EmitEvent" and _kind(emit.kwargs["event"]) == "Shutdown"
    # every node once (the plant in its two variants), with the arguments bound to its parameters
    assert sorted(n.kwargs["executable"] for n in nodes) == sorted(
        [s["executable"] for s in mod.NODES] + ["plant"])
    declared = [a.args[0] for a in actions if _kind(a) == "DeclareLaunchArgument"]
    assert declared == [a[0] for a in mod.ARGUMENTS]
    for node in nodes:
        spec = next(s for s in mod.NODES if s["executable"] == node.kwargs["executable"])
        bound = node.kwargs["parameters"][1]
        for param, argument in spec["parameters"].items():
            value = bound[param].args[0]
            source = value if _kind(value) == "LaunchConfiguration" else None
            if param == "faults":                             # true -> paper, through a PythonExpression
                assert _kind(value) == "PythonExpression"
                source = next(p for p in value.args[0] if _kind(p) == "LaunchConfiguration")
            assert source.args[0] == argument, (spec["executable"], param)
    no_faults = next(p for p in plants if _kind(p.kwargs["condition"]) == "UnlessCondition")
    assert no_faults.kwargs["remappings"] == list(mod.REMAP_NO_FAULTS)
    assert no_faults.kwargs["parameters"][1]["min_subscribers"] == 2


@pytest.mark.parametrize("env, expected", [({}, "udp"), ({"DAR_DDS_TRANSPORT": "shm"}, None),
                                           ({"FASTRTPS_DEFAULT_PROFILES_FILE": "/my/profile.xml"}, None)])
def test_the_launch_sets_the_loops_dds_profile_as_dar_sim_does(monkeypatch, env, expected):
    from dar_control.dds import PROFILES_ENV, TRANSPORT_ENV, profile_path

    for k in (PROFILES_ENV, TRANSPORT_ENV):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    _stand_ins(monkeypatch)
    actions = launch_module().generate_launch_description().args[0]
    sets = [a.args for a in actions if _kind(a) == "SetEnvironmentVariable"]
    assert sets == ([(PROFILES_ENV, str(profile_path()))] if expected == "udp" else [])
