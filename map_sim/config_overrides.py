"""``KEY=VALUE`` overrides of a frozen-dataclass config tree, e.g. ``map-sim bench --set
observation.perception.dropout=0.3``: any field of the run config is reachable without a
flag of its own, and the dataclasses' own checks validate the result.

A value is parsed as the type of the field's current value: ``true`` / ``false`` for a bool,
an int, a float, a string, a comma-separated list for a tuple (``0.0,0.5``), and ``none`` or a
number for a field that is None by default (``time_limit_s``).
"""

from __future__ import annotations

import dataclasses
from typing import Any


def apply_overrides(config: Any, assignments: list[str]) -> Any:
    """``config`` with every ``KEY=VALUE`` of ``assignments`` applied in order; ValueError
    naming the assignment on a malformed one, an unknown key (with the valid ones), a value
    of the wrong type or one the config refuses."""
    for assignment in assignments:
        key, sep, text = assignment.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{assignment!r}: expected KEY=VALUE, e.g. observation.perception.dropout=0.3")
        try:
            config = _replaced(config, key.strip().split("."), text.strip(), "")
        except ValueError as exc:
            raise ValueError(f"{assignment}: {exc}") from None
    return config


def _replaced(node: Any, path: list[str], text: str, above: str) -> Any:
    """``node`` with the field at ``path`` (below the dotted key ``above``) set from ``text``."""
    here = f"{above}{path[0]}"
    names = [f.name for f in dataclasses.fields(node)]
    if path[0] not in names:
        raise ValueError(f"unknown field {path[0]!r} of {type(node).__name__}; valid: {', '.join(names)}")
    current = getattr(node, path[0])
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"{here} is a value, not a group of fields")
        value = _replaced(current, path[1:], text, f"{here}.")
    elif dataclasses.is_dataclass(current):
        fields = ", ".join(f"{here}.{f.name}" for f in dataclasses.fields(current))
        raise ValueError(f"{here} is a group of fields; set one of {fields}")
    elif text.lower() == "none" and next(f for f in dataclasses.fields(node) if f.name == path[0]).default is None:
        value = None  # a field that is None by default takes none again
    else:
        value = parse_like(text, current)
    return dataclasses.replace(node, **{path[0]: value})


def parse_like(text: str, current: Any) -> Any:
    """``text`` as a value of ``current``'s type (see the module docstring)."""
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ValueError(f"expected true or false, got {text!r}")
        return text.lower() == "true"
    if isinstance(current, tuple):
        kind = type(current[0]) if current else float
        return tuple(parse_like(part.strip(), kind()) for part in text.split(",") if part.strip())
    if current is None:
        return parse_like(text, 0.0)
    try:
        return type(current)(text)
    except ValueError:
        raise ValueError(f"expected {type(current).__name__}, got {text!r}") from None
