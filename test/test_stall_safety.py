"""Stall-safe realtime loop (issue 13, item 2): a process of a running
``dar-sim --mode realtime`` session is stopped (SIGSTOP) for 300 ms at 1 s of
path time, where the path moves fastest, and continued; the recording is
judged against the offline run (test/stall_harness.py has the figures and a
CLI for other nodes, lengths and times).

- the planner: the controller holds the reference and the path resumes
  where it stopped, so the error stays within 2° and no torque step goes
  beyond 0.5 N m (the reported failure: 616-1176° and ±5 N m flips);
- the plant or the controller: zero torque after 50 ms (the myRIO's
  watchdog) lets the arms fall for ~250 ms (~30° at 1 s, physics: see
  docs/performance.md "Stall safety"); the loop must not wind up but take
  the arms back onto the path: back within 0.05° of offline's figures in
  the second after the first one following the freeze, the torque without
  a step above 0.5 N m, the peak no more than twice the fall.

A run with more hypervisor steal than MAX_STEAL gives no verdict (the skip
names the figure); a run that met no freeze fails.
"""
from __future__ import annotations

import json

import pytest

from stall_harness import freeze_figures, frozen_session

pytestmark = [pytest.mark.ros, pytest.mark.realtime, pytest.mark.slow]

FREEZE_S = 0.3
AT_S = 1.0
DURATION_S = 3.5
MAX_STEAL = 0.10
#: the largest torque change between two samples allowed around a freeze [N m]
#: (offline's largest anywhere: 0.03; the saturation limit: 5)
MAX_STEP_NM = 0.5
MAX_EXCESS_DEG = 0.05


@pytest.fixture(scope="module")
def offline():
    from dar_sim.offline import run_offline
    from dar_sim.scenario import RunOptions, build_scenario

    return run_offline(build_scenario(RunOptions(duration=DURATION_S))).run


def _frozen(ros_env, tmp_path, node, offline, plant="sim", max_excess_deg=MAX_EXCESS_DEG):
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}
    res = frozen_session(tmp_path / "bag", node, FREEZE_S, AT_S, DURATION_S, plant=plant, env=env)
    assert res["code"] == 0, res["output"][-3000:]
    steal = json.loads((tmp_path / "bag.json").read_text())["hypervisor_steal"]
    if steal > MAX_STEAL:
        pytest.skip(f"the hypervisor took {steal:.0%} of the CPU during the run (limit {MAX_STEAL:.0%}): no verdict")
    assert res["stopped_at_s"] is not None and res["stopped_at_s"] < AT_S + 0.1, res
    delay = FREEZE_S - 0.05 if node == "trajectory_planner" else 0.0     # the path paused (planner max_step_s)
    figs = freeze_figures(tmp_path / "bag", AT_S, FREEZE_S, offline, delay, locate=node != "trajectory_planner")
    print(node, plant, json.dumps(figs))
    assert figs["excess_deg"] is not None and max(figs["excess_deg"]) <= max_excess_deg, figs
    # the emulated rig's torque chatters by ~2-3 N m a sample anyway (its quantised
    # encoders and PWM): there the bound is that chatter
    limit = MAX_STEP_NM if plant == "sim" else max(MAX_STEP_NM, 1.2 * max(figs["elsewhere_step_nm"]))
    assert max(figs["torque_step_nm"]) <= limit, figs
    return figs


def test_stopped_planner_holds_the_reference_and_the_path_resumes_without_a_step(ros_env, tmp_path, offline):
    figs = _frozen(ros_env, tmp_path, "trajectory_planner", offline)
    assert max(figs["peak_deg"]) <= 2.0, figs
    log = (tmp_path / ".bag.logs" / "controller.log").read_text()
    assert log.count("holding its last point") == 1 and "back onto the path" in log, log[-2000:]


@pytest.mark.parametrize("node", ["plant", "controller"])
def test_stopped_plant_or_controller_the_arms_fall_and_come_back(ros_env, tmp_path, offline, node):
    figs = _frozen(ros_env, tmp_path, node, offline)
    fall, peak = max(figs["fall_deg"]), max(figs["peak_deg"])
    assert fall > 5.0, f"no freeze seen: {figs}"          # 250 ms of zero torque moves the arms
    assert peak <= 2.0 * fall, figs


def test_stopped_controller_on_the_emulated_rig_comes_back(ros_env, tmp_path, offline):
    """Through the bridge and the emulator: stale efforts make the bridge
    disable the outputs (the emulator's brakes hold the arms; its own watchdog
    would after 50 ms too), and the loop resumes when the controller does.
    Braked, the arms stay where they were while the path moves on (at 1 s up
    to ~60 deg/s: 4-16 deg behind after the freeze, measured); the re-entry
    must not add more than that lag again."""
    # within two encoder counts (0.176 deg) of offline's ideal-sensor run, the emulated
    # rig's own tolerance (test_nodes_graph: 0.07-0.12 deg off without any freeze)
    figs = _frozen(ros_env, tmp_path, "controller", offline, plant="myrio-emulator",
                   max_excess_deg=2 * 360.0 / 4096)
    fall, peak = max(figs["fall_deg"]), max(figs["peak_deg"])
    assert fall > 2.0, f"no freeze seen: {figs}"
    assert peak <= 2.0 * fall, figs
    log = (tmp_path / ".bag.logs" / "myrio_bridge.log").read_text()
    assert "Traceback" not in log, log[-2000:]
