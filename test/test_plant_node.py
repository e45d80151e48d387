"""The realtime plant node's catch-up after its process stopped (issue 13).

A stopped plant process resumes with its timer overdue and, often, a command
that was in flight when it stopped (delivered on resume). Whichever of the two
callbacks runs first, the stretch missed is the physics under the command in
force when the process stopped (held for stale_timeout_s, then zero torque),
and the command delivered late applies from then on. (A CI run took the late
command first and held it over the whole 300 ms freeze: the arms fell 0.4°
instead of ~30°.) The node's callbacks are driven here by hand, on a fake
system clock.
"""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.ros

T0_NS = 1_000_000_000_000
STOP_S = 0.3
TAU_BEFORE = np.array([0.5, -0.3, 0.4, 0.2])     # the command in force when the process stopped [N m]
TAU_LATE = np.array([-1.0, 1.0, -1.0, 1.0])      # the command delivered on resume [N m]


class FakeClock:
    def __init__(self):
        self.ns = T0_NS

    def time_ns(self):
        return self.ns


@pytest.fixture
def node(ros_env, monkeypatch):
    from dar_sim.nodes import plant as plant_mod

    clock = FakeClock()
    monkeypatch.setattr(plant_mod.time, "time_ns", clock.time_ns)
    node = plant_mod.PlantNode(context=ros_env.context(), parameter_overrides=[Parameter("mode", value="realtime")])
    node.started = True                  # as once its joint states have their readers
    node.fake_clock = clock
    yield node
    node.destroy_node()


def _command(node, tau):
    node.on_effort(serialize_message(Float64MultiArray(data=list(tau))))


@pytest.mark.parametrize("first", ["command", "tick"])
def test_the_time_a_stopped_plant_missed_runs_under_the_command_in_force_then(node, first):
    from dar_sim.scenario import RunOptions, build_scenario

    _command(node, TAU_BEFORE)
    node.on_timer()                                   # braked until now: the physics starts here
    node.fake_clock.ns = T0_NS + int(STOP_S * 1e9)    # the process resumes
    if first == "command":
        _command(node, TAU_LATE)
        node.on_timer()
    else:
        node.on_timer()
        _command(node, TAU_LATE)
    steps = int(round(STOP_S / node.dt))
    held = int(round(node.p["stale_timeout_s"] / node.dt))
    ref = build_scenario(RunOptions()).make_plant()
    for i in range(steps):
        ref.step(TAU_BEFORE if i < held else np.zeros(4), node.dt)
    assert node.k == steps
    np.testing.assert_array_equal(node.plant.q, ref.q)
    np.testing.assert_array_equal(node.plant.qdot, ref.qdot)
    np.testing.assert_array_equal(node.tau, TAU_LATE)
    assert np.degrees(np.abs(ref.q - build_scenario(RunOptions()).make_plant().q)).max() > 5.0   # the arms fell


def test_a_command_on_time_takes_over_at_the_next_step(node):
    """Without a stop the late-command path stays out of the way: a command
    arriving within a tick applies to the steps the next tick integrates."""
    _command(node, TAU_BEFORE)
    node.on_timer()
    node.fake_clock.ns += int(0.4 * node.dt * 1e9)
    _command(node, TAU_LATE)
    assert node.k == 0
    node.fake_clock.ns += int(0.7 * node.dt * 1e9)
    node.on_timer()
    from dar_sim.scenario import RunOptions, build_scenario

    ref = build_scenario(RunOptions()).make_plant()
    ref.step(TAU_LATE, node.dt)
    assert node.k == 1
    np.testing.assert_array_equal(node.plant.q, ref.q)
