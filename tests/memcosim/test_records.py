"""memcosim.records: a frozen record made without __init__ is the one __init__ makes."""

from __future__ import annotations

import dataclasses

import pytest

from cosim.link import Telemetry
from fmu.multirotor import MultirotorState
from memcosim.records import field_names, frozen_record


def sample_values(cls: type) -> list[object]:
    """A distinct value for each field of ``cls`` (its types: int time, frozenset parts)."""
    out: list[object] = []
    for k, field in enumerate(dataclasses.fields(cls)):
        if field.name == "stale":
            out.append(frozenset({"ATTITUDE", "motion_E"}))
        elif field.name == "time_boot_ms":
            out.append(1250)
        else:
            out.append(k / 3 - 2.0)
    return out


@pytest.mark.parametrize("cls", [Telemetry, MultirotorState])
def test_frozen_record_is_the_constructors_instance(cls: type) -> None:
    values = sample_values(cls)
    fast, slow = frozen_record(cls, field_names(cls), values), cls(*values)
    assert type(fast) is cls
    assert fast == slow and hash(fast) == hash(slow) and repr(fast) == repr(slow)
    assert list(vars(fast).items()) == list(vars(slow).items())  # same fields, same order
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.x = 0.0  # still frozen


def test_field_names_follow_the_declaration() -> None:
    assert field_names(MultirotorState) == tuple(
        f.name for f in dataclasses.fields(MultirotorState)
    )
    assert field_names(Telemetry)[:2] == ("time_boot_ms", "x")
    assert field_names(Telemetry)[-1] == "stale"
