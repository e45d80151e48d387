"""The emulated rig closed in one process (dar_sim.rig): bridge session,
emulated myRIO, 4096-count encoders, torque map, plant; deterministic."""
import numpy as np
import pytest

from dar_control.analysis.metrics import run_metrics
from dar_sim.offline import run_offline
from dar_sim.rig import run_rig
from dar_sim.scenario import RunOptions, build_scenario


@pytest.fixture(scope="module")
def ideal():
    """Steady errors of the offline loop (ideal sensor, no delay) [deg], phases 1 and 2."""
    m = run_metrics(run_offline(build_scenario(RunOptions())).run)
    return np.array([m["phases"][ph]["steady_state_error_deg"] for ph in ("phase1", "phase2")])


def _steady(res):
    m = run_metrics(res.run)
    return np.array([m["phases"][ph]["steady_state_error_deg"] for ph in ("phase1", "phase2")])


@pytest.mark.slow
def test_observer_tracks_like_the_ideal_sensor_through_the_rig(ideal):
    """Through the bridge's observer, with 4-8 ms between a sample and its torque
    (ROS hops and a loaded machine), steady errors within 0.1° of the ideal run."""
    res = run_rig(build_scenario(RunOptions()), "observer", (4, 8))
    assert len(res.run.t) == build_scenario(RunOptions()).steps
    gap = np.abs(_steady(res) - ideal)
    assert gap.max() <= 0.1, (gap, ideal)


@pytest.mark.slow
def test_the_lowpass_filter_loses_the_faulted_arm_at_the_same_delay(ideal):
    """Why the observer is the default: the paper's kind of filter (Butterworth,
    4.5 ms group delay at 50 Hz) on the same rig and delay loses arm 2 after the faults."""
    res = run_rig(build_scenario(RunOptions()), "lowpass", (4, 8))
    assert (_steady(res) - ideal)[1, 2:].max() > 1.0


def test_rig_refuses_a_bad_delay():
    with pytest.raises(ValueError, match="delay_ms"):
        run_rig(build_scenario(RunOptions(duration=0.1)), "observer", (3, 1))


def test_merged_torques_still_track_like_the_ideal_sensor(ideal):
    """What the newest-only effort reader does under load: 40 % of the torques
    never sent (merged into the next), on top of 2-5 ms of delay; the steady
    errors stay within 0.1° of the ideal run (measured: 0.05° at most)."""
    res = run_rig(build_scenario(RunOptions()), "observer", (2, 5), merge=0.4)
    gap = np.abs(_steady(res) - ideal)
    assert gap.max() <= 0.1, (gap, ideal)
    assert res.run.meta["rig"]["merge"] == 0.4


def test_rig_refuses_a_bad_merge_share():
    with pytest.raises(ValueError, match="merge"):
        run_rig(build_scenario(RunOptions(duration=0.1)), "observer", (1, 1), merge=1.0)
