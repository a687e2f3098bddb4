"""Real PX4 clients against the standalone vehicle: MAVSDK-Python and MAVProxy (optional).

Each test skips with one line when its client is not installed (``pip install
"memcosim[px4]"``). Loopback only, and every wait is bounded.
"""

from __future__ import annotations

import asyncio
import importlib.util
import shutil
import socket
import sys
import time
from pathlib import Path

import pytest

from cosim.vehicle import VehicleConfig, spawn_vehicle

HAVE_MAVSDK = importlib.util.find_spec("mavsdk") is not None
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def first(stream, predicate=lambda _v: True, timeout_s: float = 10.0):
    """The first value of a MAVSDK telemetry stream that satisfies ``predicate``."""

    async def scan():
        async for value in stream:
            if predicate(value):
                return value
        return None

    return await asyncio.wait_for(scan(), timeout_s)


@pytest.mark.skipif(not HAVE_MAVSDK, reason='MAVSDK-Python not installed (pip install "mavsdk<4")')
def test_mavsdk_flies_offboard_lands_and_disarms() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # the mavsdk -> mavsdk-grpc rename note
        from mavsdk import System
        from mavsdk.offboard import PositionNedYaw
        from mavsdk.telemetry import FlightMode, LandedState

    # MAVSDK does not sign: the vehicle runs --unsigned, in realtime, 2.5 m above home
    config = VehicleConfig(period_s=0.02, lockstep=False, start=(0.0, 0.0, -2.5, 0.0))
    home_lat, home_lon, _ = config.home

    async def fly(port: int) -> dict:
        drone = System(port=free_tcp_port())  # its own mavsdk_server on a free gRPC port
        await drone.connect(system_address=f"udpout://127.0.0.1:{port}")
        try:
            await first(drone.core.connection_state(), lambda s: s.is_connected)
            seen = {"mode": await first(drone.telemetry.flight_mode())}
            home = await first(drone.telemetry.home())
            seen["home"] = (home.latitude_deg, home.longitude_deg)
            seen["battery"] = (await first(drone.telemetry.battery())).remaining_percent
            await drone.action.arm()
            await first(drone.telemetry.armed(), bool)
            await drone.offboard.set_position_ned(PositionNedYaw(10.0, 0.0, -2.5, 0.0))
            await drone.offboard.start()
            started = time.monotonic()
            await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD)
            moved = await first(
                drone.telemetry.position_velocity_ned(),
                lambda pv: pv.position.north_m >= 1.5,
                timeout_s=4.0,
            )
            seen["moved_in_s"] = time.monotonic() - started
            seen["north_m"] = moved.position.north_m
            await drone.offboard.stop()
            seen["after_stop"] = await first(
                drone.telemetry.flight_mode(), lambda m: m != FlightMode.OFFBOARD
            )
            await drone.action.land()
            await first(drone.telemetry.landed_state(), lambda s: s == LandedState.ON_GROUND, 10.0)
            await drone.action.disarm()
            seen["armed_at_end"] = await first(drone.telemetry.armed(), lambda a: not a)
            return seen
        finally:
            drone._stop_mavsdk_server()

    with spawn_vehicle(config, None, idle_exit_s=30.0) as proc:
        port = int(proc.address.rsplit(":", 1)[1])
        seen = asyncio.run(asyncio.wait_for(fly(port), 60.0))
        log = proc.stderr_text()
    assert seen["mode"] == FlightMode.HOLD
    assert seen["home"] == (pytest.approx(home_lat, abs=1e-6), pytest.approx(home_lon, abs=1e-6))
    assert 99.0 <= seen["battery"] <= 100.0  # a fresh 4S 5 Ah battery
    assert seen["moved_in_s"] <= 4.0 and seen["north_m"] >= 1.5
    assert seen["after_stop"] == FlightMode.HOLD  # MAVSDK's offboard.stop() asks for HOLD
    assert seen["armed_at_end"] is False
    assert "signing is off" in log
