"""The session's node command lines: who runs at which SCHED_FIFO priority."""
import re

import pytest

from dar_sim.scenario import RunOptions
from dar_sim.session import DEVICE_PRIORITY_ABOVE, RECORDER_PRIORITY_BELOW, device_priority, node_commands


def _priorities(mode: str, plant: str, rt: int, tmp_path) -> dict[str, int | None]:
    """Node name -> the rt_priority its command line sets (None: not set)."""
    out = {}
    for name, argv in node_commands(RunOptions(duration=1.0), mode, tmp_path / "bag", {}, plant, rt_priority=rt):
        line = " ".join(argv)
        m = re.search(r"rt_priority:=(\d+)", line) or re.search(r"--rt-priority (\d+)", line)
        out[name] = int(m.group(1)) if m else None
    return out


@pytest.mark.parametrize("plant, device", [("sim", "plant"), ("myrio-emulator", "myrio_emulator")])
def test_realtime_session_runs_the_device_above_the_loop_and_the_recorder_below(plant, device, tmp_path):
    got = _priorities("realtime", plant, 50, tmp_path)
    assert got.pop(device) == 50 + DEVICE_PRIORITY_ABOVE
    assert got.pop("recorder") == 50 - RECORDER_PRIORITY_BELOW
    assert set(got.values()) == {50}, got          # bridge, fault injector, controller, planner


def test_lockstep_and_priority_zero_set_no_priority(tmp_path):
    assert set(_priorities("lockstep", "sim", 50, tmp_path).values()) == {None}
    assert set(_priorities("realtime", "sim", 0, tmp_path).values()) == {None}


def test_device_priority_stays_in_range():
    assert device_priority(0) == 0
    assert device_priority(97) == 98
    assert device_priority(98) == 98
