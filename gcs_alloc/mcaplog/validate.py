"""Check a decoded JSON message against one of our JSON Schemas (the subset the schemas use).

What this is for: replay checks each record against its topic's schema before interpreting it, so
a malformed record is refused with the path of the offending field (``$.vehicles[2].position_m``)
rather than a ``KeyError`` deep inside; tests use it to check that every message the daemon writes
validates. It understands exactly the keywords of ``topics``' schemas: ``type`` (one or a list),
``const``, ``enum``, ``oneOf``, ``minimum``, ``maximum``, ``required``, ``properties``,
``additionalProperties`` (a schema), ``items`` (a schema), ``minItems``, ``maxItems``. Other
keywords (``title``, ``description``) are ignored. It is not a general JSON Schema validator: tests
cross-check it against ``jsonschema`` where that package is installed.

What it must not do: coerce or repair values.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

__all__ = ["schema_errors"]

_TYPES: Final[Mapping[str, type | tuple[type, ...]]] = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "null": type(None),
}


def _is_type(value: Any, name: str) -> bool:
    if name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if name == "number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    kind = _TYPES.get(name)
    if kind is None:
        raise ValueError(f"schema uses unknown type {name!r}")
    return isinstance(value, kind)


def schema_errors(value: Any, schema: Mapping[str, Any], path: str = "$") -> list[str]:
    """Every way ``value`` breaks ``schema``, each as ``"<path>: <what>"``; ``[]`` when valid."""
    errors: list[str] = []
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_is_type(value, t) for t in types):
            shown = types[0] if len(types) == 1 else types
            return [f"{path}: expected {shown}, got {type(value).__name__} {_short(value)}"]
    if "const" in schema and value != schema["const"]:
        errors.append(f"{path}: {_short(value)} is not {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{path}: {_short(value)} is not one of {schema['enum']!r}")
    if "oneOf" in schema:
        matches = sum(1 for s in schema["oneOf"] if not schema_errors(value, s, path))
        if matches != 1:
            errors.append(f"{path}: {_short(value)} matches {matches} of oneOf, expected 1")
    numeric = isinstance(value, int | float) and not isinstance(value, bool)
    if numeric and "minimum" in schema and value < schema["minimum"]:
        errors.append(f"{path}: {value} < minimum {schema['minimum']}")
    if numeric and "maximum" in schema and value > schema["maximum"]:
        errors.append(f"{path}: {value} > maximum {schema['maximum']}")
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                errors.append(f"{path}: missing required field {key!r}")
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties")
        for key, item in value.items():
            if key in props:
                errors.extend(schema_errors(item, props[key], f"{path}.{key}"))
            elif isinstance(extra, Mapping):
                errors.extend(schema_errors(item, extra, f"{path}.{key}"))
            elif extra is False:
                errors.append(f"{path}: unexpected field {key!r}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            errors.append(f"{path}: {len(value)} items, expected at least {schema['minItems']}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{path}: {len(value)} items, expected at most {schema['maxItems']}")
        if isinstance(schema.get("items"), Mapping):
            for i, item in enumerate(value):
                errors.extend(schema_errors(item, schema["items"], f"{path}[{i}]"))
    return errors


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
