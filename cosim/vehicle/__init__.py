"""The SITL-style vehicle: a MAVLink 2 endpoint whose dynamics run in the multirotor FMU.

Run standalone (for MAVProxy or QGroundControl)::

    python -m cosim.vehicle --new-key vehicle.key          # once: a 0600 key file
    python -m cosim.vehicle --listen udpin:127.0.0.1:14560 --key-file vehicle.key [--realtime]

A GCS needs the same key. MAVProxy derives keys from passphrases (SHA-256), so for it start
the vehicle with ``--passphrase TEXT`` instead of ``--key-file`` and run
``mavproxy.py --master udpout:127.0.0.1:14560``, then ``signing key TEXT`` at its prompt;
QGroundControl connects with a UDP link to 127.0.0.1:14560 (and its signing passphrase, or a
vehicle started with ``--unsigned`` for a quick look). MAVSDK (``pip install "mavsdk<4"``)
has no MAVLink signing: start the vehicle with ``--unsigned`` and connect
``System().connect(system_address="udpout://127.0.0.1:14560")``. The vehicle answers whoever
has sent it a valid message, so the client must speak first (all three do: they send
HEARTBEATs).

The first line it prints on stdout is ``memcosim-vehicle listening on udpin:HOST:PORT``
(with the real port when asked for port 0); everything else goes to stderr. It stops on
SIGINT/SIGTERM, or after ``--idle-exit`` seconds without a valid message. The command line
defaults to ``--realtime``; co-simulation uses ``--lockstep``.

Python API — the master drives the vehicle either in another process or in its own:

* separate process: ``proc = spawn_vehicle(config, key_file)`` starts
  ``python -m cosim.vehicle --lockstep --listen udpin:127.0.0.1:0 ...`` and returns a
  :class:`VehicleProcess` whose ``address`` (``udpout:127.0.0.1:PORT``) the companion passes
  to :meth:`cosim.link.Link.udp`; ``proc.close()`` stops it.
* in process: ``vehicle = Vehicle(config, key)`` then :meth:`cosim.link.Link.in_process`
  (no sockets: each datagram the link sends is handled synchronously by
  :meth:`Vehicle.handle_datagram`, and the replies are taken from :meth:`Vehicle.take_outbox`).
* :class:`VehicleServer` binds the UDP socket and runs the loop (``serve()``), e.g. in a
  thread.

The package, one job per module: :mod:`~cosim.vehicle.config` (:class:`VehicleConfig`),
:mod:`~cosim.vehicle.battery` (:class:`Battery`), :mod:`~cosim.vehicle.autopilot` (the state
machine :class:`Vehicle`, whose docstring is the behaviour's specification),
:mod:`~cosim.vehicle.server` (:class:`VehicleServer`), :mod:`~cosim.vehicle.process`
(:func:`spawn_vehicle`, :class:`VehicleProcess`) and :mod:`~cosim.vehicle.cli` (the command
line, run by ``python -m cosim.vehicle``). The public names are importable from here.
"""

from cosim.vehicle.autopilot import (
    COM_DISARM_LAND_S,
    COM_OBL_RC_ACT,
    EARTH_RADIUS_M,
    MAX_COORDINATE_M,
    MAX_DATAGRAM,
    MAX_PEERS,
    MIS_TAKEOFF_ALT_M,
    NAV_MC_ALT_RAD_M,
    TOUCHDOWN_HEIGHT_M,
    Vehicle,
    VehicleStats,
)
from cosim.vehicle.battery import Battery
from cosim.vehicle.cli import build_parser, main
from cosim.vehicle.config import VehicleConfig
from cosim.vehicle.process import READY_PREFIX, VehicleProcess, spawn_vehicle
from cosim.vehicle.server import VehicleServer

__all__ = [
    "COM_DISARM_LAND_S",
    "COM_OBL_RC_ACT",
    "EARTH_RADIUS_M",
    "MAX_COORDINATE_M",
    "MAX_DATAGRAM",
    "MAX_PEERS",
    "MIS_TAKEOFF_ALT_M",
    "NAV_MC_ALT_RAD_M",
    "READY_PREFIX",
    "TOUCHDOWN_HEIGHT_M",
    "Battery",
    "Vehicle",
    "VehicleConfig",
    "VehicleProcess",
    "VehicleServer",
    "VehicleStats",
    "build_parser",
    "main",
    "spawn_vehicle",
]
