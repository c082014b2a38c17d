"""Shape checks for label documents read from JSON: objects with known keys, lists, with the place named."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from guider_viz.errors import LabelError


def json_object(value: Any, where: str, keys: set[str], required: set[str]) -> Mapping[str, Any]:
    """``value`` as an object whose keys are among ``keys`` and include ``required``; LabelError otherwise."""
    if not isinstance(value, dict):
        raise LabelError(f"{where}: expected an object, got {type(value).__name__}")
    unknown = sorted(set(value) - keys)
    if unknown:
        raise LabelError(f"{where}: unknown keys {', '.join(unknown)} (known: {', '.join(sorted(keys))})")
    absent = sorted(required - set(value))
    if absent:
        raise LabelError(f"{where}: missing keys {', '.join(absent)}")
    return value


def json_list(value: Any, where: str) -> list[Any]:
    """``value`` as a list; LabelError otherwise."""
    if not isinstance(value, list):
        raise LabelError(f"{where}: expected a list, got {type(value).__name__}")
    return value
