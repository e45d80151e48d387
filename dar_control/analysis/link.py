"""Was a loop through the myRIO bridge fed? Its link figures from a recording.

A run through the bridge (the rig, or ``dar-sim --plant myrio-emulator``) is
judged by its metrics only if the loop ran at its rate. The bridge's
``/dar/bridge_status`` (``bridge_core.BRIDGE_STATUS_FIELDS``, one window per
message) says so: while the link is ACTIVE it sends one COMMAND per effort
it takes, and since its effort reader keeps the newest sample only
(``nodes.common.LATEST_QOS``) a command rate below the state rate means the
loop could not answer every state: efforts were merged, each one later.
Measured through the emulated rig on this 2-core VM: ~1000 commands/s for
1000 states/s in the runs that tracked like the direct plant (0.1°), 400-600
in runs where arm 2 missed by 0.4-0.5° or diverged.
"""
from __future__ import annotations

import math
import os
from typing import Any, NamedTuple

import numpy as np

from ..errors import DomainError
from ..recording import layout
from ..recording.bag import read_topic_arrays

#: a loop answers at least this share of the states to count as fed
FED_SHARE = 0.9
_ACTIVE = 2          # bridge_core.LinkState.ACTIVE (no import of the hardware package here)


class LinkHealth(NamedTuple):
    """Medians over the bridge's ACTIVE status windows."""

    active_s: float              # time the link was ACTIVE [s] (windows x their span)
    state_rate_hz: float         # fresh STATE frames per second [Hz]
    command_rate_hz: float       # COMMAND frames sent per second [Hz]
    rtt_us_p50: float            # command written -> acknowledged, median of the windows' medians [us]
    rtt_us_p99: float            # the windows' 99th percentiles, median [us]

    @property
    def fed(self) -> bool:
        return self.command_rate_hz >= FED_SHARE * self.state_rate_hz


def link_health(path: str | os.PathLike[str]) -> LinkHealth | None:
    """The link figures of the recording at ``path`` (a run through the
    bridge), None if the link was never ACTIVE. DomainError if the recording
    has no ``/dar/bridge_status`` or its layout is not the bridge's."""
    st = read_topic_arrays(path, [layout.BRIDGE_STATUS])[layout.BRIDGE_STATUS]
    fields = st.axes[0][1] if st.labels else None
    if not fields or not {"stamp", "state", "state_rate_hz", "command_rate_hz"} <= set(fields):
        raise DomainError(f"{path}: {layout.BRIDGE_STATUS} has no bridge status layout (labels {st.labels})")
    col = {name: i for i, name in enumerate(fields)}
    data = st["data"]
    active = data[:, col["state"]] == _ACTIVE
    if not active.any():
        return None
    rows = data[active]
    span = np.diff(data[:, col["stamp"]], prepend=math.nan)[active]

    def med(name: str) -> float:
        v = rows[:, col[name]]
        v = v[np.isfinite(v)]
        return float(np.median(v)) if len(v) else math.nan
    return LinkHealth(float(np.nansum(span)), med("state_rate_hz"), med("command_rate_hz"),
                      med("rtt_us_p50"), med("rtt_us_p99"))


def health_dict(h: LinkHealth | None) -> dict[str, Any] | None:
    """For the metrics JSON (NaN, a window without a round trip, as None)."""
    if h is None:
        return None
    return {**{k: (None if math.isnan(x) else x) for k, x in h._asdict().items()}, "fed": h.fed}
