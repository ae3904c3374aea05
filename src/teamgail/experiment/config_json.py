"""Config dataclasses to and from plain JSON: every key and type checked, text never evaluated."""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Literal, get_args

from teamgail.errors import TeamGailError


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) config dataclass."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def from_dict(cls: type, data: Any, where: str = "config") -> Any:
    """Rebuild a config dataclass from plain JSON data, checking every key and type (never evaluates text)."""
    if not isinstance(data, dict):
        raise TeamGailError(f"{where} must be a JSON object, got {type(data).__name__}.")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise TeamGailError(f"{where} has unknown field(s) {', '.join(unknown)}.")
    kwargs: dict[str, Any] = {}
    hints = _hints(cls)
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{where}.{name}")
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise TeamGailError(f"{where} is incomplete: {err}.") from None


def _hints(cls: type) -> dict[str, Any]:
    import typing

    return typing.get_type_hints(cls)


def _coerce(tp: Any, value: Any, where: str) -> Any:
    """Check a JSON value against a field type (int, float, bool, str, Literal, Optional, nested dataclass)."""
    import types
    import typing

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in (o for o in options if o is not type(None)):
            try:
                return _coerce(option, value, where)
            except TeamGailError as err:
                errors.append(str(err))
        raise TeamGailError(errors[0] if errors else f"{where} has an invalid value {value!r}.")
    if origin is Literal:
        if value not in get_args(tp):
            raise TeamGailError(f"{where} must be one of {', '.join(map(repr, get_args(tp)))}, got {value!r}.")
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if origin is tuple:  # tuple[X, ...], stored as a JSON list
        if not isinstance(value, list):
            raise TeamGailError(f"{where} must be a list, got {value!r}.")
        return tuple(_coerce(get_args(tp)[0], v, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise TeamGailError(f"{where} must be true or false, got {value!r}.")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TeamGailError(f"{where} must be an integer, got {value!r}.")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TeamGailError(f"{where} must be a number, got {value!r}.")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise TeamGailError(f"{where} must be a string, got {value!r}.")
        return value
    raise TeamGailError(f"{where} has an unsupported type {tp!r}.")
