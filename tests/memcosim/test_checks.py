"""The shared validator: one line naming the field, and accepting exactly the allowed values."""

import math
from fractions import Fraction

import pytest
from hypothesis import given
from hypothesis import strategies as st

from memcosim.checks import (
    NONNEGATIVE,
    POSITIVE,
    UNIT_INTERVAL,
    Bounds,
    check,
    require,
    whole_ms,
)

_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
)
_ends = st.one_of(st.none(), st.integers(-100, 100))


def _allowed(bounds: Bounds, value) -> bool:
    """An independent statement of the rule, with exact rational comparisons."""
    if bounds.kind is bool:
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if bounds.kind is int and not isinstance(value, int):
        return False
    if bounds.kind is float and (not isinstance(value, (int, float)) or not math.isfinite(value)):
        return False
    if bounds.kind is str:
        return isinstance(value, str) and (bounds.choices is None or value in bounds.choices)
    x = Fraction(value)
    if bounds.lo is not None and not (x > bounds.lo if bounds.lo_open else x >= bounds.lo):
        return False
    return bounds.hi is None or (x < bounds.hi if bounds.hi_open else x <= bounds.hi)


@given(
    kind=st.sampled_from([bool, int, float, str]),
    lo=_ends,
    hi=_ends,
    lo_open=st.booleans(),
    hi_open=st.booleans(),
    value=_values,
)
def test_problem_is_none_exactly_for_allowed_values(kind, lo, hi, lo_open, hi_open, value):
    choices = ("a", "b") if kind is str else None
    bounds = Bounds(kind, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices)
    found = bounds.problem("table.field", value)
    assert (found is None) == _allowed(bounds, value)
    if found is not None:
        assert found.startswith("table.field: must be ") and "\n" not in found
        assert found.endswith(f"; got {value!r}")
        with pytest.raises(ValueError, match=r"^table\.field: must be "):
            check("table.field", value, bounds)
    else:
        assert check("table.field", value, bounds) == value


def test_the_lines_say_what_is_allowed():
    assert POSITIVE.problem("a", 0) == "a: must be > 0; got 0"
    assert NONNEGATIVE.problem("a", -1.5) == "a: must be >= 0; got -1.5"
    assert UNIT_INTERVAL.problem("a", 2) == "a: must be in [0, 1]; got 2"
    assert Bounds(int, lo=1, hi=16).problem("bits", 8.0) == "bits: must be an integer; got 8.0"
    assert (
        Bounds(str, choices=("y", "x")).problem("s", "z") == "s: must be one of 'x', 'y'; got 'z'"
    )
    assert Bounds(float, hi=9.8, hi_open=True).problem("a", 10) == "a: must be < 9.8; got 10"
    assert isinstance(check("a", 1, POSITIVE), float)


def test_require():
    require(True, "never")
    with pytest.raises(ValueError, match=r"^x: broken$"):
        require(False, "x: broken")


@given(st.integers(0, 10**7))
def test_whole_ms_round_trips(ms):
    assert whole_ms(ms / 1000) == ms
    assert whole_ms(ms / 1000 + 0.0004) is None
