"""What several dar_aifo nodes declare and build alike: the scenario file,
the time mode, the realtime priority and a steady-clock staleness watch
(the messages: :mod:`dar_control.nodes.messages`)."""
from __future__ import annotations

import time

from dar_control.params import deep_update, load_yaml
from dar_control.realtime import PRIORITY_HELP, PRIORITY_RANGE

from .params import ParamSpec

MODES = ("lockstep", "realtime")

SCENARIO_SPECS = (
    ParamSpec("params_file", "", "Scenario YAML merged over the packaged config/paper.yaml ('' = the paper's)",
              read_only=True),
    ParamSpec("mode", "lockstep", "lockstep: advance on sim time one step per command; realtime: wall-clock rate",
              choices=MODES, read_only=True),
)


#: the realtime loop nodes' priority (plant, controller, fault injector,
#: planner, myRIO bridge); lockstep ignores it (it runs flat out: SCHED_FIFO
#: would starve the recorder and the session)
RT_PRIORITY_SPEC = ParamSpec("rt_priority", 0, "In realtime mode: " + PRIORITY_HELP, range=PRIORITY_RANGE,
                             read_only=True)


def realtime_priority(params: dict) -> int:
    """The SCHED_FIFO priority a loop node asks run_node for: ``rt_priority`` in realtime, 0 in lockstep."""
    return int(params["rt_priority"]) if params.get("mode", "realtime") == "realtime" else 0


def scenario_data(params_file: str, overrides: dict | None = None) -> dict:
    """``config/paper.yaml`` merged with ``params_file`` and ``overrides``."""
    data = load_yaml()
    if params_file:
        data = deep_update(data, load_yaml(params_file))
    if overrides:
        data = deep_update(data, overrides)
    return data


class Freshness:
    """When a stream last delivered a valid message, on the steady clock."""

    def __init__(self, timeout_s: float):
        self.timeout_s = float(timeout_s)
        self._last: float | None = None

    def mark(self) -> None:
        self._last = time.monotonic()

    def age_s(self) -> float:
        return float("inf") if self._last is None else time.monotonic() - self._last

    @property
    def fresh(self) -> bool:
        return self.age_s() <= self.timeout_s
