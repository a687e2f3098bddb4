"""One validator for every user-facing value: type, finiteness, choices and range.

A :class:`Bounds` says what a value may be (its kind, an interval with open or closed ends,
or a set of choices). :meth:`Bounds.problem` returns the one line that names the field and
what is allowed (``"adc_bits: must be in [1, 16]; got 20"``), or ``None``; schemas that
collect every problem (``cosim.scenario``) use it. :func:`check` raises that line as a
``ValueError``; configuration dataclasses call it in ``__post_init__``, and the
command-line tools turn the ``ValueError`` into exit status 2 (:func:`memcosim.cli.run_cli`).
:func:`require` is the same for a condition that is not a single value's range.

Examples
--------
>>> check("adc_bits", 8, Bounds(int, lo=1, hi=16))
8
>>> Bounds(float, lo=0, hi=1, hi_open=True).problem("link.loss", 1.0)
'link.loss: must be in [0, 1); got 1.0'
>>> Bounds(float).problem("sigma", float("nan"))
'sigma: must be finite; got nan'
>>> POSITIVE.problem("period_s", 0)
'period_s: must be > 0; got 0'
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

_KIND_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


@dataclass(frozen=True)
class Bounds:
    """What a value may be: its ``kind`` (bool, int, float or str), an interval [lo, hi]
    (either end open on request, ``None`` for unbounded) or a tuple of ``choices``.

    A float must be finite; an int is accepted where a float is asked for (TOML's ``1``
    for ``1.0``), numpy's scalars as Python's; a bool is never a number.
    """

    kind: type = float
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[Any, ...] | None = None

    def describe(self) -> str:
        """What is allowed, as the error lines and the schema tables say it."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in sorted(self.choices))
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"in {left}{lo:g}, {hi:g}{right}"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {lo:g}"
        if hi is not None:
            return f"{'<' if self.hi_open else '<='} {hi:g}"
        return _KIND_NAMES.get(self.kind, self.kind.__name__)

    def _is_kind(self, value: Any) -> bool:
        if self.kind is bool:
            return isinstance(value, bool)
        if isinstance(value, bool):
            return False
        if self.kind is int:
            return isinstance(value, numbers.Integral)
        if self.kind is float:
            return isinstance(value, numbers.Real)
        return isinstance(value, self.kind)

    def problem(self, name: str, value: Any) -> str | None:
        """The one line saying why ``value`` is not allowed for the field ``name``, or
        ``None`` if it is."""
        if not self._is_kind(value):
            return (
                f"{name}: must be {_KIND_NAMES.get(self.kind, self.kind.__name__)}; got {value!r}"
            )
        if self.kind is float and not math.isfinite(value):
            return f"{name}: must be finite; got {value!r}"
        if self.choices is not None:
            return (
                None
                if value in self.choices
                else f"{name}: must be {self.describe()}; got {value!r}"
            )
        if self.kind in (int, float):
            lo, hi = self.lo, self.hi
            low = lo is not None and (value <= lo if self.lo_open else value < lo)
            high = hi is not None and (value >= hi if self.hi_open else value > hi)
            if low or high:
                return f"{name}: must be {self.describe()}; got {value!r}"
        return None


#: A finite number > 0.
POSITIVE = Bounds(float, lo=0, lo_open=True)
#: A finite number >= 0.
NONNEGATIVE = Bounds(float, lo=0)
#: A finite number in [0, 1] (a probability, a rate, a relative spread).
UNIT_INTERVAL = Bounds(float, lo=0, hi=1)
#: Any finite number.
FINITE = Bounds(float)
#: An integer >= 1 (a count of things or steps).
COUNT = Bounds(int, lo=1)


def check(name: str, value: Any, bounds: Bounds = FINITE, *, allow_none: bool = False) -> Any:
    """``value`` if ``bounds`` allow it (a float kind returns ``float(value)``; ``None`` passes
    with ``allow_none``), else a ``ValueError`` with the one line of :meth:`Bounds.problem`."""
    if value is None and allow_none:
        return None
    found = bounds.problem(name, value)
    if found is not None:
        raise ValueError(found)
    return float(value) if bounds.kind is float else value


def require(condition: bool | np.bool_, message: str) -> None:
    """A ``ValueError`` with ``message`` (one line naming the field) unless ``condition``."""
    if not condition:
        raise ValueError(message)


def whole_ms(seconds: float) -> int | None:
    """``seconds`` as a whole number of milliseconds (the unit of MAVLink's ``time_boot_ms``,
    which identifies lockstep steps), or ``None`` if it is not one.

    >>> whole_ms(0.25), whole_ms(0.0015)
    (250, None)
    """
    ms = seconds * 1000
    return round(ms) if abs(ms - round(ms)) <= 1e-9 else None
