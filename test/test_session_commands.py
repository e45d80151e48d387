"""The session's node command lines (who runs at which SCHED_FIFO priority) and its start-up gate."""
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


# ---------------------------------------------------------------- DDS transport
def _env(**extra):
    return {"ROS_DOMAIN_ID": "7", "PATH": "/usr/bin", **extra}      # a domain given: claimed, not leased


def test_session_env_selects_the_udp_loopback_profile_by_default():
    from pathlib import Path

    from dar_control.dds import PROFILES_ENV
    from dar_sim.session import session_env

    env, lease = session_env(_env())
    assert lease is None or lease.domain_id == 7             # the given domain, held unless another run has it
    if lease is not None:
        lease.release()
    path = Path(env[PROFILES_ENV])
    assert path.is_file() and path.suffix == ".xml"
    text = path.read_text()
    assert 'is_default_profile="true"' in text and "<address>127.0.0.1</address>" in text
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"      # discovery as before


def test_session_env_keeps_the_users_choice():
    from dar_control.dds import PROFILES_ENV
    from dar_control.errors import ConfigError
    from dar_sim.session import session_env

    assert session_env(_env(**{PROFILES_ENV: "/my/profiles.xml"}))[0][PROFILES_ENV] == "/my/profiles.xml"
    assert PROFILES_ENV not in session_env(_env(DAR_DDS_TRANSPORT="shm"))[0]
    assert PROFILES_ENV not in session_env(_env(**{PROFILES_ENV: ""}))[0]        # empty: no profile
    assert session_env(_env(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET"))[0]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    with pytest.raises(ConfigError, match="DAR_DDS_TRANSPORT='tcp'.*allowed"):
        session_env(_env(DAR_DDS_TRANSPORT="tcp"))


@pytest.mark.parametrize("plant", ["sim", "myrio-emulator"])
def test_run_session_starts_every_node_with_the_profile(plant, tmp_path, monkeypatch):
    """Every process of a session (recorder, loop nodes, plant side) gets the
    session's environment, so every participant uses the UDP profile."""
    from dar_control.dds import PROFILES_ENV, profile_path
    from dar_sim import session

    started = {}

    def fake_start(self, env):                       # record, start nothing
        started[self.name] = env

    def fake_start_all(procs, env, **kw):
        for p in procs:
            p.start(env)
        raise session.SessionError("stopped by the test after start")

    monkeypatch.delenv(PROFILES_ENV, raising=False)
    monkeypatch.delenv("DAR_DDS_TRANSPORT", raising=False)
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    monkeypatch.setattr(session.NodeProc, "start", fake_start)
    monkeypatch.setattr(session, "_start_recorded_first", fake_start_all)
    with pytest.raises(session.SessionError, match="stopped by the test"):
        session.run_session(RunOptions(duration=0.5), "realtime", tmp_path / "bag", plant=plant, progress=False)
    want = {n for n, _ in node_commands(RunOptions(duration=0.5), "realtime", tmp_path / "bag", {}, plant)}
    assert set(started) == want
    assert {env[PROFILES_ENV] for env in started.values()} == {str(profile_path())}


class _LogProc:
    """A session process stood in by its log file: start() only notes the order."""

    def __init__(self, name, log, order):
        self.name, self.log, self.order, self.code = name, log, order, None
        log.write_text("")

    def start(self, env):
        self.order.append(self.name)

    def poll(self):
        return None


_RECORDER_MATCHED = "".join(f"[INFO] [recorder]: matched /dar/{t}: 1 publisher(s)\n" for t in
                            ("reference", "effort_command", "controller_state", "effort_applied", "fault"))
_WRITERS_MATCHED = {
    "fault_injector": "publisher /dar/effort_applied matched: 2 subscription(s)\n"
                      "publisher /dar/fault matched: 1 subscription(s)\n",
    "controller": "publisher /dar/effort_command matched: 2 subscription(s)\n"
                  "publisher /dar/controller_state matched: 1 subscription(s)\n",
    "trajectory_planner": "publisher /dar/reference matched: 2 subscription(s)\n",
}


def _gate(tmp_path, writers, timeout_s, lockstep=False):
    from dar_sim.session import _start_recorded_first

    order = []
    procs = [_LogProc(n, tmp_path / f"{n}.log", order)
             for n in ("recorder", "plant", "fault_injector", "controller", "trajectory_planner")]
    procs[0].log.write_text(_RECORDER_MATCHED)
    for p in procs[2:]:
        p.log.write_text(writers.get(p.name, ""))
    _start_recorded_first(procs, {}, timeout_s=timeout_s, lockstep=lockstep)
    return order


def test_the_plant_starts_once_both_sides_of_every_recorded_link_matched(tmp_path, capsys):
    assert _gate(tmp_path, _WRITERS_MATCHED, 30.0)[-1] == "plant"
    assert "warning" not in capsys.readouterr().err


def test_in_lockstep_effort_applied_has_the_recorder_only(tmp_path, capsys):
    """The planner reads /dar/effort_applied in realtime only (its path starts on the first torque)."""
    writers = dict(_WRITERS_MATCHED, fault_injector="publisher /dar/effort_applied matched: 1 subscription(s)\n"
                                                    "publisher /dar/fault matched: 1 subscription(s)\n")
    assert _gate(tmp_path, writers, 30.0, lockstep=True)[-1] == "plant"
    assert "warning" not in capsys.readouterr().err
    _gate(tmp_path, writers, 0.3)
    assert "not matched after 0 s: publisher /dar/effort_applied" in capsys.readouterr().err


def test_a_writer_not_yet_matched_holds_the_plant_back(tmp_path, capsys):
    """The recorder's readers all matched, but the injector's /dar/fault writer
    has not matched the recorder: samples it sent now would be lost to the bag."""
    writers = dict(_WRITERS_MATCHED, fault_injector="publisher /dar/effort_applied matched: 2 subscription(s)\n"
                                                    "publisher /dar/fault matched: 0 subscription(s)\n")
    assert _gate(tmp_path, writers, 0.3)[-1] == "plant"          # started anyway, after the timeout
    err = capsys.readouterr().err
    assert "not matched after 0 s: publisher /dar/fault; starting anyway" in err
