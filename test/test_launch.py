"""launch/sim.launch.py and config/nodes.yaml stay consistent with the console
scripts and the parameters each node declares (launch itself is not
installable here: this checks what can be checked)."""
import ast
import importlib
import importlib.util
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
    for node in mod.NODES:
        declared = specs_of(node["executable"])
        for name in node["parameters"]:
            assert name in declared, (node["executable"], name)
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
