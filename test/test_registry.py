"""The controller registry (issue 14): every name, its description, configs and
overrides, the baselines' YAML section and its round trip through --params."""
import dataclasses

import numpy as np
import pytest
import yaml

from dar_control import registry
from dar_control.baselines import BaselineConfig, ItsmcConfig
from dar_control.controllers import CONTROLLERS, DEFAULT_CONTROLLER, AifoFtsmc, ControllerConfig
from dar_control.errors import ConfigError
from dar_control.model import DualArmModel
from dar_control.params import RobotParams, load_yaml
from dar_sim import cli
from dar_sim.scenario import RunOptions, build_scenario

SCENARIO = load_yaml()
MODEL = DualArmModel(RobotParams.from_dict(SCENARIO["robot"]))
BASELINES = ("pd-ctc", "smc", "itsmc", "rbf-smc", "asmc")


def test_registry_lists_every_controller_once_with_a_one_line_description():
    names = registry.controller_names()
    assert names[:4] == CONTROLLERS and set(names[4:]) == set(BASELINES) and len(set(names)) == len(names)
    for n in names:
        d = registry.describe(n)
        assert d and "\n" not in d
    lines = registry.listing().splitlines()
    assert [ln.split()[0] for ln in lines] == list(names)
    assert "[default]" in lines[names.index(DEFAULT_CONTROLLER)]


def test_dar_sim_lists_the_controllers(capsys):
    assert cli.main(["--list-controllers"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in out] == list(registry.controller_names())
    assert cli.build_parser().parse_args(["--controller", "rbf-smc"]).controller == "rbf-smc"
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["--controller", "fuzzy-smc"])


@pytest.mark.parametrize("name", registry.controller_names())
def test_every_name_builds_a_controller_with_the_tick_interface(name):
    c = registry.make_controller(name, SCENARIO, MODEL)
    q0, z = np.array(MODEL.robot.q0, dtype=float), np.zeros(4)
    c.warm_up()
    tau = c.step(q0 + 0.01, z, q0, z, z, 1e-3)
    assert tau.shape == (4,) and np.all(np.isfinite(tau))
    last = c.last
    for arr in (last.torque, last.e, last.s, last.U_hat, last.saturated):
        assert arr.shape == (4,)
    np.testing.assert_array_equal(last.torque, tau)
    np.testing.assert_allclose(last.e, 0.01)
    c.set_torque_limit([1e-4] * 4)
    c.reset()
    assert np.all(np.abs(c.step(q0 + 0.01, z, q0, z, z, 1e-3)) <= 1e-4)
    assert c.config.name == name


def test_aifo_names_delegate_to_from_scenario():
    cfg = registry.controller_config("scheme1-robust", SCENARIO, alpha=0.8, adaptation=None)
    assert repr(cfg) == repr(ControllerConfig.from_scenario(SCENARIO, "scheme1-robust", alpha=0.8))
    assert type(registry.build(MODEL, cfg)) is AifoFtsmc


def test_unknown_names_and_foreign_options_are_refused():
    with pytest.raises(ConfigError, match=r"controller = 'fuzzy-smc' is unknown; allowed \['scheme1-robust'"):
        registry.controller_config("fuzzy-smc", SCENARIO)
    with pytest.raises(ConfigError, match=r"controller smc does not take \['alpha'\]"):
        registry.controller_config("smc", SCENARIO, alpha=0.9)
    with pytest.raises(ConfigError, match=r"controller pd-ctc does not take \['adaptation'\]"):
        build_scenario(RunOptions(controller="pd-ctc", adaptation="derivative"))
    with pytest.raises(ConfigError, match=r"controller scheme2-adaptive does not take \['K'\]"):
        registry.controller_config("scheme2-adaptive", SCENARIO, K=[1.0] * 4)
    with pytest.raises(ConfigError, match="no controller for a config of type dict"):
        registry.build(MODEL, {})


def test_baseline_config_uses_the_scenario_limit_and_period():
    data = dict(SCENARIO, controller=dict(SCENARIO["controller"], torque_limit=[1.0, 2.0, 3.0, 4.0]),
                sim={"dt": 2e-3})
    for n in BASELINES:
        cfg = registry.controller_config(n, data)
        assert cfg.torque_limit.tolist() == [1.0, 2.0, 3.0, 4.0] and cfg.dt == 2e-3
    cfg = registry.controller_config("smc", data, K=[7.0] * 4, dt=1e-3)
    assert isinstance(cfg, BaselineConfig) and cfg.gains.K.tolist() == [7.0] * 4 and cfg.dt == 1e-3
    assert cfg.gains.lam.tolist() == registry.baseline_section(SCENARIO)["smc"]["lam"]


def test_itsmc_takes_the_scheme_gains_and_its_own_overrides():
    cfg = registry.controller_config("itsmc", SCENARIO)
    assert isinstance(cfg, ItsmcConfig) and cfg.alpha == 1.0
    paper = ControllerConfig.from_scenario(SCENARIO, "scheme2-adaptive")
    same = {f.name for f in dataclasses.fields(ControllerConfig)} - {"alpha"}
    for f in same:       # everything but alpha is scheme 2 adaptive's
        assert repr(getattr(cfg, f)) == repr(getattr(paper, f)), f
    data = dict(SCENARIO, baselines={"itsmc": {"scheme": 1, "gains": {"K": [1.0, 2.0, 3.0, 4.0]}}})
    cfg1 = registry.controller_config("itsmc", data)
    assert cfg1.scheme == 1 and cfg1.gains.K.tolist() == [1.0, 2.0, 3.0, 4.0]
    assert cfg1.gains.beta.tolist() == SCENARIO["gains"]["scheme1"]["beta"]
    with pytest.raises(ConfigError, match=r"baselines.itsmc.scheme = 3 is out of range; allowed 1 or 2"):
        registry.controller_config("itsmc", dict(SCENARIO, baselines={"itsmc": {"scheme": 3}}))
    with pytest.raises(ConfigError, match="adaptation 'none' is not one of its readings"):
        registry.controller_config("itsmc", SCENARIO, adaptation="none")


def test_tuned_baseline_gains_round_trip_through_params(tmp_path):
    """A ``baselines:`` section in a --params file (a tuned set's shape) is what the run uses."""
    tuned = {"baselines": {"rbf-smc": {"Gamma": [3.0, 4.0, 5.0, 6.0], "n_q": 3},
                           "asmc": {"gamma": [100.0] * 4}}}
    p = tmp_path / "tuned.yaml"
    p.write_text(yaml.safe_dump(tuned))
    scn = build_scenario(RunOptions(controller="rbf-smc", params=str(p)))
    g = scn.controller_config.gains
    assert g.Gamma.tolist() == [3.0, 4.0, 5.0, 6.0] and g.n_q == 3
    assert g.lam.tolist() == registry.baseline_section(SCENARIO)["rbf-smc"]["lam"]     # the rest packaged
    assert scn.make_controller().weights.shape == (4, 3 * g.n_qdot + 1)
    d = scn.describe()
    assert d["controller"] == "rbf-smc" and d["gains"]["Gamma"] == [3.0, 4.0, 5.0, 6.0] and d["alpha"] is None
    assert build_scenario(RunOptions(controller="asmc", params=str(p))).controller_config.gains.gamma.tolist() == \
        [100.0] * 4


def test_controller_node_allows_every_registry_name():
    pytest.importorskip("rclpy")
    from dar_control.nodes.controller import SPECS

    spec = next(s for s in SPECS if s.name == "controller")
    assert tuple(spec.choices) == registry.controller_names()
