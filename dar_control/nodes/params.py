"""Parameter tables: one :class:`ParamSpec` per parameter, declared with a
descriptor (description, type, range, constraints), validated at start-up and
re-validated on every runtime set (STYLE §7).

What rclpy 7.1.6 does by itself with a descriptor range (tested in
test/test_nodes_common.py):

- declare time: an out-of-range default/override raises rclpy's
  ``InvalidParameterValueException`` (and a wrong type
  ``InvalidParameterTypeException``, e.g. ``-p gain:=1`` for a double), with a
  message that does not give the allowed range in our format;
- set time: an out-of-range scalar is refused with ``SetParametersResult(
  successful=False, reason='Parameter x out of range Min: .., Max: .., value: ..')``
  before any on-set callback runs; NaN is refused the same way; values within
  a relative 1e-6 of a bound are accepted;
- ranges are only enforced for scalar double/integer parameters, never for
  array elements; choices, lengths and finiteness without a range are not
  checked at all.

So :func:`declare_parameters` declares each parameter dynamically typed,
validates the effective value itself (raising :class:`ConfigError` naming the
parameter, the value and the allowed set; ints are accepted for doubles),
then fixes type and range with ``set_descriptor`` (so ``ros2 param describe``
shows them), and installs an on-set callback that refuses what rclpy lets
through (array elements, choices, length, cross-parameter checks, the node's
own apply) and otherwise calls ``apply``. A pre-set callback turns integer
values of double parameters into doubles (``ros2 param set`` of ``2``), which
rclpy would otherwise refuse as 'Wrong parameter type'.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.parameter import Parameter

from dar_control.errors import ConfigError, DomainError

_TYPES = {
    "double": Parameter.Type.DOUBLE, "integer": Parameter.Type.INTEGER,
    "bool": Parameter.Type.BOOL, "string": Parameter.Type.STRING,
    "double_array": Parameter.Type.DOUBLE_ARRAY, "integer_array": Parameter.Type.INTEGER_ARRAY,
    "bool_array": Parameter.Type.BOOL_ARRAY, "string_array": Parameter.Type.STRING_ARRAY,
}
_ALIASES = {"float": "double", "int": "integer", "str": "string",
            "float_array": "double_array", "int_array": "integer_array", "str_array": "string_array"}


def _infer_type(default: Any) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "integer"
    if isinstance(default, float):
        return "double"
    if isinstance(default, str):
        return "string"
    if isinstance(default, (list, tuple, np.ndarray)) and len(default) > 0:
        return _infer_type(default[0] if not isinstance(default, np.ndarray) else default.flat[0].item()) + "_array"
    raise ConfigError(f"cannot infer a parameter type from default {default!r}; give type=")


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. ``range`` is ``(lo, hi)`` inclusive (or a Floating/IntegerRange,
    whose ``step`` is honoured); for arrays it applies to every element.
    ``choices`` lists allowed values (strings, or scalars); ``length`` fixes an
    array's size; ``read_only`` parameters cannot be set at runtime."""
    name: str
    default: Any
    description: str
    type: str | None = None
    range: tuple[float, float] | FloatingPointRange | IntegerRange | None = None
    choices: Sequence[Any] | None = None
    length: int | None = None
    read_only: bool = False

    @property
    def type_name(self) -> str:
        t = _ALIASES.get(self.type, self.type) if self.type else _infer_type(self.default)
        if t not in _TYPES:
            raise ConfigError(f"parameter '{self.name}': type {self.type!r} is not one of {sorted(_TYPES)}")
        return t

    @property
    def is_array(self) -> bool:
        return self.type_name.endswith("_array")

    def bounds(self) -> tuple[float, float, float] | None:
        if self.range is None:
            return None
        if isinstance(self.range, (FloatingPointRange, IntegerRange)):
            lo, hi, step = self.range.from_value, self.range.to_value, self.range.step
        else:
            (lo, hi), step = self.range, 0
        return min(lo, hi), max(lo, hi), step

    def constraints_text(self) -> str:
        parts = []
        b = self.bounds()
        if b is not None:
            parts.append(f"{'each element ' if self.is_array else ''}in [{b[0]}, {b[1]}]"
                         + (f" step {b[2]}" if b[2] else ""))
        if self.choices is not None:
            parts.append(f"one of {list(self.choices)}")
        if self.length is not None:
            parts.append(f"exactly {self.length} elements")
        if self.type_name in ("double", "double_array"):
            parts.append("finite")
        return "; ".join(parts)

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=_TYPES[self.type_name].value,
                                description=self.description,
                                additional_constraints=self.constraints_text(),
                                read_only=self.read_only)
        b = self.bounds()
        if b is not None and self.type_name == "double":
            d.floating_point_range = [FloatingPointRange(from_value=float(b[0]), to_value=float(b[1]),
                                                         step=float(b[2]))]
        elif b is not None and self.type_name == "integer":
            d.integer_range = [IntegerRange(from_value=int(b[0]), to_value=int(b[1]), step=int(b[2]))]
        return d

    def parameter_value(self, value: Any) -> Any:
        """rcl_interfaces/ParameterValue of a value that passed :func:`coerce_value`."""
        return Parameter(self.name, _TYPES[self.type_name], _plain(value)).get_parameter_value()


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    return list(value) if isinstance(value, tuple) else value


def _scalar(spec: ParamSpec, base: str, v: Any, where: str) -> Any:
    def bad(why: str) -> ConfigError:
        return ConfigError(f"parameter '{spec.name}'{where} = {v!r} {why}")
    if base == "double":
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad(f"has type {type(v).__name__}, expected double")
        v = float(v)
        if not math.isfinite(v):
            raise bad("is not finite")
    elif base == "integer":
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad(f"has type {type(v).__name__}, expected integer")
    elif base == "bool":
        if not isinstance(v, bool):
            raise bad(f"has type {type(v).__name__}, expected bool")
    elif not isinstance(v, str):
        raise bad(f"has type {type(v).__name__}, expected string")
    b = spec.bounds()
    if b is not None and base in ("double", "integer"):
        lo, hi, step = b
        if not lo <= v <= hi:
            raise bad(f"is outside the allowed range [{lo}, {hi}]")
        if step and not math.isclose((v - lo) / step, round((v - lo) / step), abs_tol=1e-9):
            raise bad(f"is not on a step of {step} from {lo} within [{lo}, {hi}]")
    if spec.choices is not None and v not in spec.choices:
        raise bad(f"is not one of {list(spec.choices)}")
    return v


def coerce_value(spec: ParamSpec, value: Any) -> Any:
    """Validated, normalised value (float for doubles, read-only float64/int64
    numpy arrays for numeric arrays, tuples otherwise) or :class:`ConfigError`."""
    t = spec.type_name
    if not spec.is_array:
        return _scalar(spec, t, value, "")
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ConfigError(f"parameter '{spec.name}' = {value!r} is not an array ({t})")
    items = list(value.tolist() if isinstance(value, np.ndarray) else value)
    if spec.length is not None and len(items) != spec.length:
        raise ConfigError(f"parameter '{spec.name}' = {items!r} has {len(items)} elements; "
                          f"expected exactly {spec.length}")
    base = t[:-len("_array")]
    items = [_scalar(spec, base, v, f"[{i}]") for i, v in enumerate(items)]
    if base in ("double", "integer"):
        a = np.array(items, dtype=np.float64 if base == "double" else np.int64)
        a.flags.writeable = False
        return a
    return tuple(items)


CheckFn = Callable[[Mapping[str, Any]], "str | None"]
ApplyFn = Callable[[dict[str, Any]], None]


class ParameterTable(Mapping[str, Any]):
    """Current validated values of a node's declared parameters (read-only mapping).

    Updated only by runtime sets the on-set callback accepted."""

    def __init__(self, specs: Sequence[ParamSpec], check: CheckFn | None, apply: ApplyFn | None):
        self.specs = {s.name: s for s in specs}
        if len(self.specs) != len(specs):
            raise ConfigError(f"duplicate parameter names in {[s.name for s in specs]}")
        self._values: dict[str, Any] = {}
        self._check, self._apply = check, apply

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def _run_check(self, values: Mapping[str, Any]) -> str | None:
        if self._check is None:
            return None
        try:
            reason = self._check(MappingProxyType(dict(values)))
        except DomainError as err:
            return str(err)
        return reason or None

    def pre_set(self, params: list[Parameter]) -> list[Parameter]:
        """``add_pre_set_parameters_callback`` hook: ints become doubles for double
        parameters (``ros2 param set /node gain 2`` sends an INTEGER)."""
        out = []
        for p in params:
            spec = self.specs.get(p.name)
            if spec is not None and spec.type_name == "double" and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            elif (spec is not None and spec.type_name == "double_array"
                  and p.type_ == Parameter.Type.INTEGER_ARRAY):
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
            out.append(p)
        return out

    def on_set(self, params: list[Parameter]) -> SetParametersResult:
        """The ``add_on_set_parameters_callback`` hook: refuse or apply, atomically."""
        proposed: dict[str, Any] = {}
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:  # not ours (use_sim_time, ...)
                continue
            try:
                proposed[p.name] = coerce_value(spec, p.value)
            except ConfigError as err:
                return SetParametersResult(successful=False, reason=str(err))
        if not proposed:
            return SetParametersResult(successful=True)
        reason = self._run_check({**self._values, **proposed})
        if reason:
            return SetParametersResult(successful=False, reason=f"refused {sorted(proposed)}: {reason}")
        if self._apply is not None:
            try:
                self._apply(dict(proposed))
            except DomainError as err:
                return SetParametersResult(successful=False, reason=f"refused {sorted(proposed)}: {err}")
        self._values.update(proposed)
        return SetParametersResult(successful=True)


def declare_parameters(node: Any, specs: Sequence[ParamSpec], *, check: CheckFn | None = None,
                       apply: ApplyFn | None = None) -> ParameterTable:
    """Declare ``specs`` on ``node``; return the :class:`ParameterTable`.

    Start-up values (defaults, ``-p``/YAML overrides) are validated and a bad
    one raises :class:`ConfigError` naming the parameter, value and allowed
    range, so :func:`dar_control.nodes.runtime.run_node` exits 2. ``check(values)``
    sees all values (start-up and every runtime set, merged) and returns a
    reason string (or raises DomainError) to refuse. ``apply(changed)`` is
    called for accepted runtime sets only (the start-up values are returned);
    raising DomainError there refuses the set and keeps the old values.
    """
    table = ParameterTable(specs, check, apply)
    for spec in specs:
        if node.has_parameter(spec.name):
            raise ConfigError(f"parameter '{spec.name}' is already declared on node '{node.get_name()}'")
        default = coerce_value(spec, spec.default)
        declared = ParameterDescriptor(dynamic_typing=True, description=spec.description)
        raw = node.declare_parameter(spec.name, _plain(default), declared).value
        value = coerce_value(spec, raw)
        # Fix the static type and range now the value is known to be good; an
        # int override of a double is replaced by its float value here.
        node.set_descriptor(spec.name, spec.descriptor(), spec.parameter_value(value))
        table._values[spec.name] = value
    reason = table._run_check(table._values)
    if reason:
        raise ConfigError(f"parameters of node '{node.get_name()}' are inconsistent: {reason}")
    node.add_pre_set_parameters_callback(table.pre_set)
    node.add_on_set_parameters_callback(table.on_set)
    return table
