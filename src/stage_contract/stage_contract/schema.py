"""Parameter schemas: name -> dict(default, description, and ``range`` or ``choices``).

The type of a parameter is its default's type, as ROS 2 infers it from the declared
default; an integer is not accepted for a double (rclpy refuses it too). Ranges are
inclusive. Entries may set ``read_only=True`` (fixed for the life of a node) and
``dynamic=True`` (safe to change while running, through the parameter services).
"""
from __future__ import annotations

import math

_TYPE_NAMES = {bool: "bool", int: "integer", float: "double", str: "string"}


def type_name(value) -> str:
    if isinstance(value, (list, tuple)):
        inner = _TYPE_NAMES.get(type(value[0]), "value") if value else "value"
        return f"{inner} array"
    return _TYPE_NAMES.get(type(value), type(value).__name__)


def check_value(value, spec: dict) -> str | None:
    """Why ``value`` is not acceptable for the parameter ``spec``, or None when it is."""
    default = spec["default"]
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)) or any(type(v) is not type(default[0])
                                                       for v in value):
            return f"expects a {type_name(default)}, got {value!r}"
        if "length" in spec and len(value) != spec["length"]:
            return f"expects {spec['length']} entries, got {len(value)}"
        return None
    if type(value) is not type(default):
        return f"expects a {type_name(default)}, got {type_name(value)} {value!r}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"must be finite, got {value!r}"
    if "range" in spec:
        low, high = spec["range"]
        if not low <= value <= high:
            return f"must be in [{low:g}, {high:g}], got {value!r}"
    if "choices" in spec and value not in spec["choices"]:
        return f"must be one of {', '.join(spec['choices'])}, got {value!r}"
    return None


def defaults(schema: dict) -> dict:
    return {name: spec["default"] for name, spec in schema.items()}
