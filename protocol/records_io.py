"""Plain-dict form of the settings dataclasses (``config.json``, and what Ray actors are built from):
tuples travel as lists, unknown fields are refused by name, missing fields take their defaults."""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def to_plain_dict(obj: Any) -> dict[str, Any]:
    """The dataclass's fields as a JSON/msgpack-friendly dict (tuples become lists; nested dataclasses are
    not expanded)."""
    return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def from_plain_dict(cls: type[T], data: Any, where: str, error: type[Exception] = ValueError) -> T:
    """``cls(**data)`` with lists turned back into tuples; a non-mapping or an unknown field raises
    ``error`` naming ``where``. The dataclass validates the values itself."""
    if not isinstance(data, Mapping):
        raise error(f"{where}: expected a mapping of fields, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise error(f"{where}: unknown field(s) {unknown}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value
