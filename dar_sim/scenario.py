"""A run's configuration: one place that turns options (CLI, node parameters)
into the core objects, so the offline loop and the ROS nodes build the same
controller, plant, faults and reference from the same inputs.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dar_control import __version__, registry
from dar_control.controllers import DEFAULT_CONTROLLER, ORACLE_CONTROLLERS, AifoFtsmc, ControllerConfig
from dar_control.errors import ConfigError
from dar_control.model import DualArmModel
from dar_control.params import RobotParams, deep_update, load_yaml
from dar_control.trajectory import PaperTrajectory, PathParams

from .faults import Fault, FaultInjector, load_faults
from .plant import DualArmPlant, PlantConfig
from .sensor import JointSensor, SensorConfig


@dataclass(frozen=True)
class RunOptions:
    """What a user may choose for one run (``dar-sim`` options)."""

    controller: str = DEFAULT_CONTROLLER
    alpha: float | None = None            # None: the scenario's (0.95)
    faults: str = "paper"                 # paper | none | path to a YAML file
    kappa: float | None = None            # scale of the paper's phi1 [N m]
    duration: float | None = None         # None: the whole path [s]
    params: str | None = None             # YAML merged over config/paper.yaml
    seed: int = 0
    adaptation: str | None = None         # reading of eq. 54 (adaptive controllers)
    arc_angle_deg: float | None = None
    sensor: SensorConfig = field(default_factory=SensorConfig)


@dataclass(frozen=True)
class Scenario:
    options: RunOptions
    data: dict
    robot: RobotParams                    # the controller's nominal robot
    trajectory: PaperTrajectory
    controller_config: ControllerConfig   # or a baseline's config (dar_control.registry)
    plant_config: PlantConfig
    faults: tuple[Fault, ...]
    duration: float
    dt: float

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    def make_model(self) -> DualArmModel:
        return DualArmModel(self.robot)

    def make_controller(self) -> AifoFtsmc:
        """The controller of ``options.controller``: AifoFtsmc or a baseline with its tick interface."""
        return registry.build(self.make_model(), self.controller_config)

    def make_plant(self) -> DualArmPlant:
        return DualArmPlant(self.plant_config)

    def make_injector(self) -> FaultInjector:
        return FaultInjector(self.faults)

    def make_sensor(self) -> JointSensor:
        model = self.make_model().forward_dynamics if self.options.sensor.filter == "observer" else None
        return JointSensor(self.options.sensor, self.dt, seed=self.options.seed, accel_model=model)

    def describe(self) -> dict[str, Any]:
        """JSON-safe description stored with every recording and metrics file."""
        cc = self.controller_config
        g = cc.gains
        gains = {k: (val.tolist() if isinstance(val, np.ndarray) else val)
                 for k, val in dataclasses.asdict(g).items() if val is not None}
        return {
            "package_version": __version__,
            "controller": cc.name,
            "scheme": cc.scheme,
            "adaptation": cc.adaptation,
            "alpha": cc.alpha,
            "gains": gains,
            "torque_limit_nm": cc.torque_limit.tolist(),
            "faults": [{k: (None if isinstance(x, float) and math.isinf(x) else x)
                        for k, x in dataclasses.asdict(f).items()} for f in self.faults],
            "fault_spec": self.options.faults,
            "seed": self.options.seed,
            "dt_s": self.dt,
            "duration_s": self.duration,
            "segments": [list(p) for p in self.trajectory.phases],
            "params_file": self.options.params,
            "sensor": dataclasses.asdict(self.options.sensor) | {"cutoff_hz": _json_float(self.options.sensor.cutoff_hz)},
        }


def _json_float(x: float):
    return None if math.isinf(x) else x


def lift_time(trajectory: PaperTrajectory) -> float:
    """When the arms take the object's weight: the end of the grasp hold.

    The grippers close on the object during ``grasp``; its weight and inertia
    load the arms from the start of phase 2 (docs/paper_readings.md).
    """
    return next(t1 for name, _, t1 in trajectory.phases if name == "grasp")


def build_scenario(options: RunOptions | None = None) -> Scenario:
    """Read ``config/paper.yaml`` (merged with ``options.params``) and build."""
    options = options or RunOptions()
    data = load_yaml()
    if options.params:
        data = deep_update(data, load_yaml(Path(options.params)))
    if options.arc_angle_deg is not None:
        data = deep_update(data, {"trajectory": {"arc_angle_deg": options.arc_angle_deg}})
    robot = RobotParams.from_dict(data["robot"])
    path = PathParams.from_dict(data["trajectory"])
    trajectory = PaperTrajectory(robot, path)
    dt = float(data.get("sim", {}).get("dt", 1e-3))
    if options.controller in ORACLE_CONTROLLERS:     # simulation only: the offline loop hands it U
        cc = ControllerConfig.from_scenario(data, options.controller, alpha=options.alpha, dt=dt)
    else:
        cc = registry.controller_config(options.controller, data, alpha=options.alpha,
                                        adaptation=options.adaptation, dt=dt)
    pc = PlantConfig.from_scenario(data, attach_time=lift_time(trajectory), dt=dt)
    faults = load_faults(options.faults, kappa=options.kappa, scenario=data)
    duration = trajectory.duration if options.duration is None else float(options.duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"duration = {options.duration!r} is out of range; allowed (0, inf) s")
    return Scenario(options, data, robot, trajectory, cc, pc, faults, duration, dt)
