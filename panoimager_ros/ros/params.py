"""The node's ROS 2 parameters: typed descriptors, validation at start, an on-set callback.

Every :class:`~panoimager_ros.ros.config.NodeConfig` field is one parameter, declared with a
``ParameterDescriptor``: the type of its default (booleans as ROS bools), the field's comment
as description, integer/float ranges, and ``read_only`` unless the running node applies a
change (:data:`LIVE`). A change to a live parameter goes through :func:`make_on_set`, which
validates the whole resulting configuration (as at start) and answers ``successful=False``
with the reason, or applies it. Parameters the node does not own (``use_sim_time``, handled by
rclpy's time source; ``qos_overrides.*``, read-only in rclpy; any other a tool declares) are
left to their owners: this callback accepts them and never fails on them.
"""

from __future__ import annotations

import enum
import typing
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.ros.config import (
    INT_RANGES,
    NodeConfig,
    check_pipeline_settings,
    field_comments,
    from_node_params,
    own_parameters,
)

# applied by the running node (at the next trigger check, or to the next job); all others are read-only
LIVE = frozenset({
    "trigger_policy", "cooldown_s", "min_rotation_deg", "preset", "prior", "completion", "pipeline_overrides",
    "render_height", "world_frame_id", "slam_failure_states", "slam_diagnostic_name", "max_frame_rate",
    "camera_frame_id", "base_from_camera", "camera_height", "publish_tf",
})
FLOAT_RANGES: dict[str, tuple[float, float]] = {
    "slam_init_timeout": (0.0, 86400.0), "cooldown_s": (0.0, 86400.0), "min_rotation_deg": (0.0, 180.0),
    "max_frame_rate": (0.0, 1000.0), "camera_height": (0.0, 100.0),
}
Apply = Callable[[NodeConfig], None]
_TYPE_WORDS = {bool: "a boolean (true/false)", int: "an integer", float: "a number", list: "a list of strings",
               str: "a string"}


def descriptor(key: str, default: Any, hint: Any, description: str) -> ParameterDescriptor:
    """The descriptor of one parameter (see the module docstring)."""
    d = ParameterDescriptor(name=key, description=description, read_only=key not in LIVE)
    parse = getattr(hint, "parse", None)
    if parse is not None:  # compressed (string or bool), qos_image (string or legacy integer)
        d.dynamic_typing = True
        d.additional_constraints = ", ".join(m.value for m in hint)
    elif isinstance(hint, type) and issubclass(hint, enum.Enum):
        d.type = ParameterType.PARAMETER_STRING
        d.additional_constraints = "one of " + ", ".join(m.value for m in hint)
    elif hint is bool:
        d.type = ParameterType.PARAMETER_BOOL
    elif hint is int:
        d.type = ParameterType.PARAMETER_INTEGER
        if key in INT_RANGES:
            low, high = INT_RANGES[key]
            d.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    elif hint is float:
        d.dynamic_typing = True  # "-p cooldown_s:=5" (an INTEGER) is fine for a float
        if key in FLOAT_RANGES:
            low_f, high_f = FLOAT_RANGES[key]
            d.floating_point_range = [FloatingPointRange(from_value=low_f, to_value=high_f, step=0.0)]
    elif typing.get_origin(hint) is list and typing.get_args(hint) == (float,):
        d.type = ParameterType.PARAMETER_DOUBLE_ARRAY
    elif typing.get_origin(hint) is list:
        d.type = ParameterType.PARAMETER_STRING_ARRAY
    else:
        d.type = ParameterType.PARAMETER_STRING
    return d


def _ros_default(value: Any) -> Any:
    if isinstance(value, list) and not value:
        return [""]  # ROS parameters cannot infer the type of an empty array; blank entries are dropped
    return value


def declare(node: Any) -> NodeConfig:
    """Declare every parameter and return the validated config (ConfigError names a bad parameter)."""
    hints = typing.get_type_hints(NodeConfig)
    comments = field_comments()
    values: dict[str, Any] = {}
    for key, default in flatten(NodeConfig()).items():
        desc = descriptor(key, default, hints[key], comments.get(key, key))
        try:
            values[key] = node.declare_parameter(key, _ros_default(default), desc).value
        except InvalidParameterTypeException as exc:
            got = str(exc).split(" to ", 1)[-1].split(", expecting", 1)[0]
            words = "a list of numbers (floats: 1.0, not 1)" if hints[key] == list[float] else \
                _TYPE_WORDS.get(type(default), "a string")
            raise ConfigError(key, f"expected {words} "
                                   f"({desc.description}), got {got}") from None
        except InvalidParameterValueException as exc:
            given = exc.args[0].split("(", 1)[1].split(")", 1)[0] if "(" in str(exc.args[0]) else "?"
            raise ConfigError(key, f"{_allowed(desc)}, got {given}") from None
    cfg = from_node_params(values)
    check_pipeline_settings(cfg)
    return cfg


def _allowed(desc: ParameterDescriptor) -> str:
    if desc.integer_range:
        r = desc.integer_range[0]
        return f"must be {r.from_value}-{r.to_value}"
    if desc.floating_point_range:
        r2 = desc.floating_point_range[0]
        return f"must be {r2.from_value:g}-{r2.to_value:g}"
    return desc.additional_constraints or desc.description


def make_on_set(node: Any, apply: Apply) -> Callable[[list[Any]], SetParametersResult]:
    """An on-set-parameters callback: validate the whole new configuration, then ``apply`` it."""

    def on_set(params: list[Any]) -> SetParametersResult:
        ours, others = own_parameters(p.name for p in params)
        if not ours:  # use_sim_time, qos_overrides.*: not ours to refuse (their owners validate them)
            return SetParametersResult(successful=True, reason="not a panoimager parameter: " + ", ".join(others))
        values = {k: node.get_parameter(k).value for k in flatten(NodeConfig())}
        for p in params:
            if p.name in values:
                values[p.name] = p.value
        try:
            cfg = from_node_params(values)
            check_pipeline_settings(cfg)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        apply(cfg)
        return SetParametersResult(successful=True, reason="applied: " + ", ".join(p.name for p in params))

    return on_set
