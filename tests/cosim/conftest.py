"""Shared helpers of the vehicle/link tests: keys, in-process vehicles, a raw MAVLink peer."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cosim import mavlink as ml
from cosim.signing import write_new_key
from cosim.vehicle import Vehicle, VehicleConfig

d = ml.dialect


@pytest.fixture
def key() -> bytes:
    return secrets.token_bytes(32)


@pytest.fixture
def key_file(tmp_path: Path) -> tuple[Path, bytes]:
    path = tmp_path / "vehicle.key"
    return path, write_new_key(path)


@pytest.fixture
def make_vehicle() -> Iterator[Any]:
    made: list[Vehicle] = []

    def make(key: bytes | None, **config: Any) -> Vehicle:
        clock = config.pop("clock", None)
        options = {"clock": clock} if clock is not None else {}
        config.setdefault("period_s", 0.1)  # these tests count time in 100 ms steps
        vehicle = Vehicle(VehicleConfig(**config), key, **options)
        made.append(vehicle)
        return vehicle

    yield make
    for vehicle in made:
        vehicle.close()


class RawPeer:
    """A GCS-like peer that talks to an in-process Vehicle with its own codec."""

    def __init__(
        self,
        vehicle: Vehicle,
        key: bytes | None,
        *,
        system_id: int = 255,
        component_id: int = 190,
        link_id: int = 2,
        address: Any = ("127.0.0.1", 9),
    ) -> None:
        self.vehicle = vehicle
        self.codec = ml.Codec(system_id, component_id, key, link_id=link_id)
        self.mav = self.codec.mav
        self.address = address

    def send_raw(self, datagram: bytes) -> list[Any]:
        self.vehicle.handle_datagram(datagram, self.address)
        return [m for dg in self.vehicle.take_outbox() for m in self.codec.parse(dg)]

    def send(self, msg: Any) -> list[Any]:
        return self.send_raw(self.codec.pack(msg))

    def command(self, command: int, *params: float) -> list[Any]:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(self.mav.command_long_encode(1, 1, command, 0, *p))

    def setpoint(
        self,
        time_boot_ms: int,
        x: float,
        y: float,
        z: float,
        *,
        type_mask: int = ml.TYPE_MASK_POSITION,
        frame: int = d.MAV_FRAME_LOCAL_NED,
        yaw: float = 0.0,
    ) -> list[Any]:
        return self.send(
            self.mav.set_position_target_local_ned_encode(
                time_boot_ms, 1, 1, frame, type_mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0
            )
        )

    @staticmethod
    def of_type(messages: list[Any], kind: str) -> list[Any]:
        return [m for m in messages if m.get_type() == kind]

    @staticmethod
    def ack_result(messages: list[Any]) -> int:
        (ack,) = RawPeer.of_type(messages, "COMMAND_ACK")
        return ack.result

    def arm_guided(self) -> None:
        """Arm, stream one setpoint at the current position (PX4 needs one before the
        switch), switch to OFFBOARD."""
        assert (
            self.ack_result(self.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 1))
            == d.MAV_RESULT_ACCEPTED
        )
        s = self.vehicle.state
        self.setpoint(self.vehicle.sim_ms, s.x, s.y, s.z)
        result = self.ack_result(
            self.command(
                d.MAV_CMD_DO_SET_MODE,
                d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                ml.PX4_MAIN_MODE_OFFBOARD,
                0,
            )
        )
        assert result == d.MAV_RESULT_ACCEPTED


@pytest.fixture
def raw_peer() -> type[RawPeer]:
    return RawPeer
