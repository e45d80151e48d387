"""The myRIO link's figures from a recording (a run through the bridge).

``/dar/bridge_status`` (``bridge_core.BRIDGE_STATUS_FIELDS``, one window per
message) says how the link ran: STATE frames per second, COMMAND frames per
second and the command round trip (written -> acknowledged by a STATE).
While ACTIVE the bridge sends one COMMAND per effort it takes; its effort
reader keeps the newest sample only (``nodes.topics.LATEST_QOS``), so
efforts that arrive closer together than it takes them are merged and the
command rate falls below the state rate. That is not by itself a starved
loop: measured through the emulated rig (interleaved, same minutes), the
old keep-last-10 reader sent 980-994 commands/s for 1000 states/s and the
loop diverged in 2 of 3 runs (every torque ~10 ms old), the newest-only
reader sent 590-775 and none diverged. The figures describe the link; they
do not judge the loop (what would: the age of each applied torque, which
effort_applied does not carry).
"""
from __future__ import annotations

import math
import os
from typing import Any, NamedTuple

import numpy as np

from ..errors import DomainError
from ..recording import layout
from ..recording.bag import MissingTopicError, read_topic_arrays, recorded_topics

_ACTIVE = 2          # bridge_core.LinkState.ACTIVE (no import of the hardware package here)


class LinkHealth(NamedTuple):
    """Medians over the bridge's ACTIVE status windows."""

    active_s: float              # time the link was ACTIVE [s] (windows x their span)
    state_rate_hz: float         # fresh STATE frames per second [Hz]
    command_rate_hz: float       # COMMAND frames sent per second [Hz]
    rtt_us_p50: float            # command written -> acknowledged, median of the windows' medians [us]
    rtt_us_p99: float            # the windows' 99th percentiles, median [us]


class LinkTimeline(NamedTuple):
    """/dar/bridge_status as columns, one row per status window."""

    t_s: np.ndarray              # window end, relative to the first status [s]
    active: np.ndarray           # the link was ACTIVE (driving) in the window
    state_rate_hz: np.ndarray
    command_rate_hz: np.ndarray
    rtt_us_p50: np.ndarray
    rtt_us_p99: np.ndarray


def link_timeline(path: str | os.PathLike[str]) -> LinkTimeline | None:
    """The bridge's status windows in the recording at ``path``; None without a
    ``/dar/bridge_status`` topic (a simulated plant). DomainError if its layout
    is not the bridge's."""
    topics = recorded_topics(path)
    if topics is not None and layout.BRIDGE_STATUS not in topics:
        return None                                   # without reading the recording
    try:
        st = read_topic_arrays(path, [layout.BRIDGE_STATUS])[layout.BRIDGE_STATUS]
    except MissingTopicError:
        return None
    fields = st.axes[0][1] if st.labels else None
    if not fields or not set(LinkTimeline._fields[2:]) | {"stamp", "state"} <= set(fields):
        raise DomainError(f"{path}: {layout.BRIDGE_STATUS} has no bridge status layout (labels {st.labels})")
    col = {name: st["data"][:, i] for i, name in enumerate(fields)}
    stamp = col["stamp"]
    return LinkTimeline(stamp - stamp[0] if len(stamp) else stamp, col["state"] == _ACTIVE,
                        *(col[f] for f in LinkTimeline._fields[2:]))


def link_health(path: str | os.PathLike[str]) -> LinkHealth | None:
    """The link figures of the recording at ``path``; None without the
    bridge's status (a simulated plant) or if the link was never ACTIVE."""
    return health_of(link_timeline(path))


def health_of(tl: LinkTimeline | None) -> LinkHealth | None:
    """:func:`link_health` of a timeline already read."""
    if tl is None or not tl.active.any():
        return None
    span = np.diff(tl.t_s, prepend=math.nan)[tl.active]

    def med(values: np.ndarray) -> float:
        v = values[tl.active]
        v = v[np.isfinite(v)]
        return float(np.median(v)) if len(v) else math.nan
    return LinkHealth(float(np.nansum(span)), med(tl.state_rate_hz), med(tl.command_rate_hz),
                      med(tl.rtt_us_p50), med(tl.rtt_us_p99))


def health_dict(h: LinkHealth | None) -> dict[str, Any] | None:
    """For the metrics JSON (NaN, a window without a round trip, as None)."""
    if h is None:
        return None
    return {k: (None if math.isnan(x) else x) for k, x in h._asdict().items()}
