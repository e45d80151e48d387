"""The DDS transport of the control loop (no ROS imports): the Fast DDS
profile that moves the loop's user data from shared memory to UDP on
127.0.0.1, and the environment that selects it.

Why (docs/topics.md, "DDS transport"): with Fast DDS 2.14's shared-memory
transport, a reader process that stops running for a moment (the recorder
starved under the SCHED_FIFO loop, or frozen) stalls its writers: re-opening
its port runs a health check that sleeps 333 ms in the writer's DDS threads
while they hold the participant's send lock (caught with strace in the
planner's event thread: ``clock_nanosleep(... 333000000 ...)``), so every
topic of the writing process stops. Over UDP loopback a stalled reader only
loses datagrams, which the reliable protocol repairs.

``python -m dar_control.dds`` prints the profile's path (for
``export FASTRTPS_DEFAULT_PROFILES_FILE=$(python3 -m dar_control.dds)``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

#: the variable Fast DDS 2.x reads its default XML profiles from
PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: the profile shipped with the package (package data)
PROFILE_PATH = Path(__file__).resolve().parent / "fastdds_udp_loopback.xml"
#: ``DAR_DDS_TRANSPORT`` values: ``udp`` (the default: this profile), ``shm``
#: (Fast DDS's own choice, shared memory between local processes)
TRANSPORTS = ("udp", "shm")
TRANSPORT_ENV = "DAR_DDS_TRANSPORT"


def profile_path() -> Path:
    """The UDP-loopback profile; FileNotFoundError if the install lacks it."""
    if not PROFILE_PATH.is_file():
        raise FileNotFoundError(f"the DDS profile {PROFILE_PATH} is missing from this install")
    return PROFILE_PATH


def apply_transport(env: MutableMapping[str, str], transport: str | None = None) -> str:
    """Select the loop's DDS transport in ``env`` (a process environment);
    returns the transport in force: ``'user'`` when ``env`` already names a
    profiles file (the user's choice is kept), else ``transport`` (default
    ``env['DAR_DDS_TRANSPORT']`` or ``'udp'``). ``'udp'`` sets
    :data:`PROFILES_ENV` to :func:`profile_path`; ``'shm'`` leaves it unset.
    An empty :data:`PROFILES_ENV` means "no profile" and is removed."""
    from dar_control.errors import ConfigError

    if PROFILES_ENV in env:
        if env[PROFILES_ENV]:
            return "user"
        del env[PROFILES_ENV]
        return "shm"
    choice = transport or env.get(TRANSPORT_ENV) or "udp"
    if choice not in TRANSPORTS:
        raise ConfigError(f"{TRANSPORT_ENV}={choice!r} is not a DDS transport; allowed {list(TRANSPORTS)}")
    if choice == "udp":
        env[PROFILES_ENV] = str(profile_path())
    return choice


if __name__ == "__main__":
    print(profile_path())
