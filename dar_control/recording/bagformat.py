"""What a dar_aifo bag holds besides the messages: the MCAP record layouts the
writer and the readers share, the rosbag2 conventions (QoS profiles in the
metadata-version-9 form, metadata.yaml) and the run configuration record.
"""
from __future__ import annotations

import dataclasses
import enum
import json
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.data_stream import RecordBuilder

from dar_control.errors import DomainError

CONFIG_RECORD = "dar_aifo.config"
CUSTOM_DATA_PREFIX = "dar_aifo.config."
_MAGIC = b"\x89MCAP0\r\n"
_MSG = struct.Struct("<BQHIQQ")       # opcode, length, channel id, sequence, log time, publish time
_REC = struct.Struct("<BQ")
_MSG_INDEX = struct.Struct("<BQHI")   # opcode, length, channel id, byte length of (time, offset) pairs
_INFINITE = {"sec": 9223372036, "nsec": 854775807}   # RMW_DURATION_INFINITE as rosbag2 writes it
_QOS_NAMES = {  # rmw enum values (metadata version <= 8) -> version-9 names
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"],
}


# --------------------------------------------------------------------------- QoS and config
def _duration(value: Any, what: str) -> dict[str, int]:
    if value is None:
        return dict(_INFINITE)
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    ns = getattr(value, "nanoseconds", value)  # rclpy Duration or int ns
    try:
        sec, nsec = divmod(int(ns), 1_000_000_000)
    except (TypeError, ValueError):
        raise DomainError(f"QoS {what} must be None, int ns, {{sec, nsec}} or a Duration; got {value!r}") from None
    return {"sec": sec, "nsec": nsec}


def _policy(kind: str, value: Any) -> str:
    names = _QOS_NAMES[kind]
    if isinstance(value, enum.Enum):
        value = value.name.lower()
    if isinstance(value, int) and 0 <= value < len(names):
        return names[value]
    if isinstance(value, str) and value.lower() in names:
        return value.lower()
    raise DomainError(f"QoS {kind} {value!r} not one of {names}")


def qos_profile(*, history: Any = "keep_last", depth: int = 10, reliability: Any = "reliable",
                durability: Any = "volatile", deadline: Any = None, lifespan: Any = None,
                liveliness: Any = "automatic", liveliness_lease_duration: Any = None,
                avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile in the rosbag2 metadata-version-9 form (durations None = infinite)."""
    if int(depth) < 0:
        raise DomainError(f"QoS depth must be >= 0, got {depth}")
    return {
        "history": _policy("history", history), "depth": int(depth),
        "reliability": _policy("reliability", reliability), "durability": _policy("durability", durability),
        "deadline": _duration(deadline, "deadline"), "lifespan": _duration(lifespan, "lifespan"),
        "liveliness": _policy("liveliness", liveliness),
        "liveliness_lease_duration": _duration(liveliness_lease_duration, "liveliness_lease_duration"),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def _qos_list(qos: Any) -> list[dict[str, Any]]:
    """None | dict | rclpy QoSProfile / TopicEndpointInfo | list of those -> list of profiles."""
    if qos is None:
        return [qos_profile()]
    if isinstance(qos, (list, tuple)):
        return [p for q in qos for p in _qos_list(q)]
    if isinstance(qos, Mapping):
        try:
            return [qos_profile(**qos)]
        except TypeError as exc:
            raise DomainError(f"bad QoS profile {dict(qos)!r}: {exc}") from None
    qos = getattr(qos, "qos_profile", qos)  # rclpy TopicEndpointInfo
    try:
        return [qos_profile(**{f: getattr(qos, f) for f in (
            "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions")})]
    except AttributeError:
        raise DomainError(f"qos must be None, a dict, an rclpy QoSProfile or a list; got {qos!r}") from None


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, enum.Enum):
        return obj.value
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _encode_config(config: Mapping[str, Any] | None) -> dict[str, str]:
    if config is None:
        return {}
    if not isinstance(config, Mapping):
        raise DomainError(f"config must be a mapping, got {type(config).__name__}")
    out = {}
    for key, value in config.items():
        if not isinstance(key, str) or not key:
            raise DomainError(f"config keys must be non-empty strings, got {key!r}")
        try:
            out[key] = json.dumps(value, default=_json_default, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise DomainError(f"config[{key!r}] cannot be stored as JSON: {exc}") from None
    return out


def _record_bytes(record: Any) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


