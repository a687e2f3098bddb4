"""Frozen dataclass records made fast on hot paths: :func:`frozen_record`."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any, TypeVar

T = TypeVar("T")

_new = object.__new__


def field_names(cls: type) -> tuple[str, ...]:
    """The field names of the dataclass ``cls``, in declaration order."""
    return tuple(f.name for f in dataclasses.fields(cls))


def frozen_record(cls: type[T], names: tuple[str, ...], values: Iterable[Any]) -> T:
    """An instance of the frozen dataclass ``cls`` holding ``values``, one per field of
    ``names`` (:func:`field_names` of ``cls``), equal to ``cls(*values)``.

    A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (about
    0.2 µs a field); this fills the instance's ``__dict__`` in one call instead, for records
    made many times a second from values already checked (a telemetry bundle every stream
    tick, an FMU state every control period). ``cls`` must have no ``__post_init__`` and no
    ``__slots__``.

    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Point:
    ...     x: float
    ...     y: float
    >>> frozen_record(Point, field_names(Point), (1.0, 2.0)) == Point(1.0, 2.0)
    True
    """
    record = _new(cls)
    record.__dict__.update(zip(names, values, strict=False))  # strict costs 0.5 µs a call
    return record
