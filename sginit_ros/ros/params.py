"""The configuration tree as ROS parameters (dotted names), with clear errors."""
from __future__ import annotations

from sginit_ros.config import ConfigError, SginitConfig, flatten, from_flat


def declare_config(node, defaults: SginitConfig | None = None) -> SginitConfig:
    """Declare every config key as a parameter, read overrides, validate.

    Unknown parameters given for this node (a typo in a params file) and values
    of the wrong type raise ConfigError naming the parameter.
    """
    from rclpy.exceptions import InvalidParameterTypeException

    defaults = defaults or SginitConfig()
    flat = flatten(defaults)
    overrides = set(getattr(node, "_parameter_overrides", {}) or {})
    unknown = sorted(n for n in overrides - set(flat) if n != "use_sim_time")
    if unknown:
        raise ConfigError(f"unknown parameter(s) for {node.get_name()}: {', '.join(unknown)}")
    values = {}
    for name, default in flat.items():
        try:
            param = node.declare_parameter(name, default)
        except InvalidParameterTypeException as exc:
            raise ConfigError(f"parameter {name}: expected {type(default).__name__}, {exc}") from exc
        values[name] = param.value
    return from_flat(values)
