"""A strict checker for the subset of JSON Schema our messages use (type, properties,
required, additionalProperties (false or a schema), items, minItems, maxItems, minimum, maximum, enum,
maxLength). The published schema is the one the decoder enforces."""

from __future__ import annotations

import math

from .errors import DecodeError

_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def validate(value, schema: dict, path: str = "$") -> None:
    """Raise DecodeError naming the first place where `value` breaks `schema`."""
    kind = schema.get("type")
    if kind in ("number", "integer"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DecodeError(f"{path}={value!r}: expected a {kind}")
        if kind == "integer" and not isinstance(value, int):
            raise DecodeError(f"{path}={value!r}: expected an integer")
        if not math.isfinite(value):
            raise DecodeError(f"{path}={value!r}: expected a finite number")
        if "minimum" in schema and value < schema["minimum"]:
            raise DecodeError(f"{path}={value!r}: below the minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            raise DecodeError(f"{path}={value!r}: above the maximum {schema['maximum']}")
    elif kind is not None and not isinstance(value, _TYPES[kind]):
        raise DecodeError(f"{path}={_short(value)}: expected {kind}")
    if "enum" in schema and value not in schema["enum"]:
        raise DecodeError(f"{path}={value!r}: expected one of {schema['enum']}")
    if kind == "string" and len(value) > schema.get("maxLength", 256):
        raise DecodeError(f"{path}: string of {len(value)} characters is too long")
    if kind == "array":
        lo, hi = schema.get("minItems", 0), schema.get("maxItems", math.inf)
        if not lo <= len(value) <= hi:
            raise DecodeError(f"{path}: {len(value)} items, expected {lo} to {hi}")
        for i, item in enumerate(value):
            validate(item, schema.get("items", {}), f"{path}[{i}]")
    if kind == "object":
        props = schema.get("properties", {})
        missing = [k for k in schema.get("required", ()) if k not in value]
        if missing:
            raise DecodeError(f"{path}: missing {missing}")
        extra = sorted(set(value) - set(props))
        more = schema.get("additionalProperties", True)
        if more is False and extra:
            raise DecodeError(f"{path}: unknown fields {extra}")
        if isinstance(more, dict):
            for k in extra:
                validate(value[k], more, f"{path}.{k}")
        for k, sub in props.items():
            if k in value:
                validate(value[k], sub, f"{path}.{k}")


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
