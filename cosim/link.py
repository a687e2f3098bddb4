"""The companion side of the MAVLink link to the vehicle: commands, setpoints, telemetry.

Lockstep use (what the co-simulation master does each episode)::

    from cosim.link import Link
    from cosim.vehicle import Vehicle, VehicleConfig, spawn_vehicle

    # the vehicle in another process (a real loopback link) ...
    proc = spawn_vehicle(VehicleConfig(period_s=0.1), "vehicle.key")
    link = Link.udp(proc.address, key, tlog="run/flight.tlog")
    # ... or in this process (same messages, no sockets)
    link = Link.in_process(Vehicle(VehicleConfig(period_s=0.1), key), key)

    link.connect()                         # HEARTBEAT exchange
    link.reset((0.0, 0.0, -10.0, 0.0))     # new episode: start pose, simulated time 0
    link.arm()
    link.set_guided()                      # a setpoint first, then OFFBOARD (PX4's rule)
    for _ in range(steps):
        telemetry = link.step(x, y, z)     # one control period; returns the new state
    link.disarm(force=True)                # in the air: a simulator-only forced disarm
    print(link.stats.as_dict())
    link.close(); proc.close()

:meth:`Link.step` sends SET_POSITION_TARGET_LOCAL_NED stamped with the vehicle's current
simulated ``time_boot_ms`` and waits (``timeout_s``) for the position report of the next
control period (the other parts of the bundle as their stream intervals send them). If
none comes — the setpoint or the reply was lost — it sends the setpoint again (newly
signed), up to ``retries`` times; the vehicle answers a repeat without stepping
twice, so a lost datagram is resent, never skipped, and never doubles a step. Commands are
retried the same way (COMMAND_LONG ``confirmation`` counts the attempts). A refusal
(COMMAND_ACK not ACCEPTED, a STATUSTEXT ``setpoint refused: ...``) raises at once. Retries
exhausted raise :class:`LinkTimeout`.

:meth:`Link.begin_step` and :meth:`Link.end_step` are the two halves of :meth:`Link.step`
(send; wait, resending on loss), for a caller with work of its own to do while the vehicle
steps; the resend timeout counts from each send, and one step is in flight at a time.

The link is a PX4-style offboard client (the vehicle follows PX4's conventions, see
:mod:`cosim.vehicle`): :meth:`Link.set_guided` streams a setpoint at the vehicle's position
before asking for OFFBOARD, because PX4 enters OFFBOARD only while setpoints arrive;
:meth:`Link.disarm` is a normal disarm (refused in the air, as PX4 refuses it) unless asked
for PX4's force code, which the master uses only to end a simulated episode in the air;
:meth:`Link.takeoff` and :meth:`Link.land` send MAV_CMD_NAV_TAKEOFF / MAV_CMD_NAV_LAND.

Telemetry rates: :meth:`Link.set_message_interval` sets how often the vehicle streams a
message (MAV_CMD_SET_MESSAGE_INTERVAL, as a companion configures PX4's streams). A
:class:`Telemetry` is stamped with the time of its LOCAL_POSITION_NED; a part of the bundle
streamed less often keeps its latest report between reports and is named in
:attr:`Telemetry.stale`; :meth:`Link.sync` asks for the whole bundle at once. A lockstep
step is answered by the position report of the next period, so positions must stay
streamed every period in lockstep.

Free-running use (a vehicle in ``--realtime`` mode): :meth:`Link.send_setpoint` streams
setpoints and :meth:`Link.poll` processes what arrives, updating :attr:`Link.telemetry` and
:attr:`Link.vehicle_status`, and sends the companion's 1 Hz HEARTBEAT. Keep the stream up
in OFFBOARD (PX4's user guide advises > 2 Hz): with no setpoint for the vehicle's
offboard-loss timeout (PX4's COM_OF_LOSS_T) it switches to HOLD, and :meth:`Link.set_guided`
must be called again.

Counts (:attr:`Link.stats`, a :class:`LinkStats`): ``sent`` messages (resends included),
``received`` valid messages, ``acknowledged`` requests answered (completed steps, accepted
commands), ``resent``, ``refused`` (requests the vehicle refused), ``rejected`` (incoming
messages failing the signature check), ``malformed``, ``lost`` (waits that timed out: the
request or its answer was lost), ``dropped_out`` / ``dropped_in`` (datagrams dropped by the
injected loss), ``steps``.

For tests and fault scenarios the link can inject loss (each datagram, either direction,
dropped with probability ``loss``, from a generator seeded with ``seed``) and latency (each
outgoing datagram held back ``latency_s``). With ``tlog`` every message sent and received is
written to a ``.tlog`` (:class:`cosim.mavlink.TlogWriter`); a message lost to injected loss
is logged as sent, since it left the companion.

Telemetry travels as MAVLink floats (32-bit): positions to ~1 µm near the origin, energy to
~10⁻⁷ relative.
"""

from __future__ import annotations

import contextlib
import math
import random
import select
import socket
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

from cosim import mavlink as ml
from memcosim.records import field_names, frozen_record

d = ml.dialect
T = TypeVar("T")

COMPANION_COMPONENT_ID = d.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: Longest stream interval a command can carry exactly [µs]: param2 is a float32, whose
#: integers are exact up to 2^24.
FLOAT32_EXACT_US = 2**24
#: The parts of a telemetry bundle; LOCAL_POSITION_NED's time is the telemetry's time.
_POSITION = "LOCAL_POSITION_NED"
_BUNDLE_PARTS = (_POSITION, "ATTITUDE", "GLOBAL_POSITION_INT", ml.POWER_NAME, ml.ENERGY_NAME)


class LinkError(RuntimeError):
    """The link failed (protocol mismatch, vehicle refusal, timeout)."""


class LinkTimeout(LinkError):
    """No answer after every retry."""


class CommandRejected(LinkError):
    """The vehicle answered a command with a result other than MAV_RESULT_ACCEPTED."""

    def __init__(self, command: int, result: int) -> None:
        self.command = command
        self.result = result
        name = d.enums["MAV_CMD"][command].name if command in d.enums["MAV_CMD"] else command
        result_name = (
            d.enums["MAV_RESULT"][result].name if result in d.enums["MAV_RESULT"] else result
        )
        super().__init__(f"the vehicle refused {name}: {result_name}")


class SetpointRefused(LinkError):
    """The vehicle refused a setpoint (its STATUSTEXT says why)."""


@dataclass(frozen=True)
class Telemetry:
    """The vehicle's state at ``time_boot_ms``: NED position (m), velocity (m/s), Euler
    angles (rad) and rates (rad/s), global position (deg, m AMSL, m above home), propulsion
    power (W) and energy since the last reset (J).

    ``time_boot_ms`` is LOCAL_POSITION_NED's. A part the vehicle did not report at that time
    (its stream interval is longer: :meth:`Link.set_message_interval`) keeps its latest
    report's values (NaN if none came yet) and is named in ``stale`` (parts: the message
    names LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT and the NAMED_VALUE_FLOAT names
    ``motion_P``, ``motion_E``); :attr:`complete` when none is."""

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    power_w: float
    energy_j: float
    stale: frozenset[str] = frozenset()

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)

    @property
    def complete(self) -> bool:
        """Whether every part was reported at ``time_boot_ms``."""
        return not self.stale


_TELEMETRY_FIELDS = field_names(Telemetry)


@dataclass(frozen=True)
class VehicleStatus:
    """What the vehicle's last HEARTBEAT said."""

    armed: bool
    custom_mode: int
    base_mode: int
    system_status: int

    @property
    def guided(self) -> bool:
        return self.custom_mode == ml.CUSTOM_MODE_GUIDED

    @property
    def failsafe(self) -> bool:
        return self.system_status == d.MAV_STATE_CRITICAL

    @property
    def mode_name(self) -> str:
        return ml.MODE_NAMES.get(self.custom_mode, str(self.custom_mode))


@dataclass
class LinkStats:
    """Message counts of a :class:`Link` (see the module docstring)."""

    sent: int = 0
    received: int = 0
    acknowledged: int = 0
    resent: int = 0
    refused: int = 0
    rejected: int = 0
    malformed: int = 0
    lost: int = 0
    dropped_out: int = 0
    dropped_in: int = 0
    steps: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass
class _StepInFlight:
    """A lockstep setpoint sent and not yet answered: its time, target and send time."""

    t0: int
    target: tuple[float, float, float, float | None]
    sent_at: float


# -- transports ------------------------------------------------------------------------------


class UdpTransport:
    """Datagrams to and from the vehicle at ``udpout:HOST:PORT``.

    The socket is connected to the vehicle's address, so the kernel delivers only the
    vehicle's datagrams and sends without a route look-up per datagram."""

    blocking = True

    def __init__(self, address: str) -> None:
        mode, host, port = ml.parse_address(address, default_mode="udpout")
        if mode != "udpout" or port == 0:
            raise ValueError(f"address {address!r}: the link needs udpout:HOST:PORT (port > 0)")
        try:
            ip = str(socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0])
        except OSError as exc:
            raise ValueError(f"address {address!r}: cannot resolve {host!r}: {exc}") from None
        self.remote = (ip, port)
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if ip.startswith("127.") else "0.0.0.0", 0))
        self.sock.connect(self.remote)
        self.sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)

    def send(self, data: bytes) -> None:
        # A failed send is like a lost datagram: the retry logic copes.
        with contextlib.suppress(OSError):
            self.sock.send(data)

    def recv(self, timeout: float) -> bytes | None:
        """One datagram from the vehicle, waiting up to ``timeout`` s; None if none came."""
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            try:
                return self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.wait(remaining):
                    return None
            except OSError:  # ICMP port unreachable: the vehicle is not (yet) there
                if time.monotonic() >= deadline:
                    return None

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a datagram to arrive; whether one has (not read)."""
        return bool(self._poll.poll(max(0.0, timeout) * 1000.0))

    def close(self) -> None:
        self.sock.close()


class InProcessTransport:
    """Datagrams handed to a :class:`cosim.vehicle.Vehicle` in this process, synchronously."""

    def __init__(self, vehicle: Any) -> None:
        self.vehicle = vehicle
        self.inbox: deque[bytes] = deque()
        self.blocking = not vehicle.config.lockstep  # realtime: ticks produce data over time

    def send(self, data: bytes) -> None:
        self.vehicle.handle_datagram(data, "in-process")
        self.inbox.extend(self.vehicle.take_outbox())

    def recv(self, timeout: float) -> bytes | None:
        if self.blocking:
            self.wait(timeout)
        return self.inbox.popleft() if self.inbox else None

    def wait(self, timeout: float) -> bool:
        """Realtime: run the vehicle's due ticks and, if they produced no datagram, sleep
        until its next tick (at most ``timeout`` s) and run that; whether a datagram waits."""
        if not self.inbox:
            next_tick = self._tick()
            if not self.inbox and timeout > 0:
                time.sleep(max(0.0, min(timeout, next_tick - time.monotonic())))
                self._tick()
        return bool(self.inbox)

    def _tick(self) -> float:
        """The vehicle's realtime tick; its datagrams into the inbox; the next tick's time."""
        next_tick: float = self.vehicle.tick()
        self.inbox.extend(self.vehicle.take_outbox())
        return next_tick

    def close(self) -> None:
        self.inbox.clear()


# -- the link --------------------------------------------------------------------------------


class Link:
    """A companion's MAVLink 2 link to the vehicle (see the module docstring).

    ``key`` is the 32-byte signing key (``None``: unsigned). The companion is system
    ``system_id``, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER) by default, and signs with
    link id ``link_id``; the vehicle is ``target_system``/``target_component``.

    ``timeout_s`` [s] is how long each attempt waits for its answer before resending. A
    scenario's ``link.timeout_s`` is longer (0.5 s, :class:`cosim.scenario.LinkSection`): with
    injected ``loss`` every send draws the loss again, so a reply that is only slow (a loaded
    host, a vehicle in another process) but later than the wait would draw once more and
    change a seeded run. 0.2 s here answers a lost datagram sooner where no seeded run is
    at stake (tests, interactive use); an in-process vehicle answers at once either way.
    """

    def __init__(
        self,
        transport: Any,
        key: bytes | None,
        *,
        system_id: int = 1,
        component_id: int = COMPANION_COMPONENT_ID,
        target_system: int = 1,
        target_component: int = 1,
        link_id: int = 1,
        timeout_s: float = 0.2,
        retries: int = 10,
        loss: float = 0.0,
        latency_s: float = 0.0,
        seed: int = 0,
        tlog: str | None = None,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if not (isinstance(retries, int) and retries >= 0):
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        if not (0.0 <= loss < 1.0):
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ValueError(f"latency_s must be >= 0, got {latency_s}")
        self.transport = transport
        self.codec = ml.Codec(system_id, component_id, key, link_id=link_id)
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = float(timeout_s)
        self.retries = retries
        self.loss = float(loss)
        self.latency_s = float(latency_s)
        self._rng = random.Random(seed)
        self._delayed: deque[tuple[float, bytes]] = deque()
        self.tlog = ml.TlogWriter(tlog) if tlog else None
        self._stats = LinkStats()
        # The latest telemetry, made from its parts when it is first read (:attr:`telemetry`):
        # its time, the bundle parts it is made of (a snapshot), and the object once made.
        self._telemetry_time: int | None = None
        self._telemetry_parts: dict[str, tuple[int, Any]] | None = None
        self._telemetry: Telemetry | None = None
        self.vehicle_status: VehicleStatus | None = None
        self.statustexts: deque[str] = deque(maxlen=100)
        self.parameters: dict[str, float] = {}
        self._param_count: int | None = None
        self._acks: list[Any] = []
        self._latest: dict[str, tuple[int, Any]] = {}  # bundle part -> (time, message)
        self._refusal: str | None = None
        self._not_flown: str | None = None
        self._sequence_error: str | None = None
        self._bundles = 0  # telemetry updates that left it complete
        self._step_in_flight: _StepInFlight | None = None
        self._created = time.monotonic()
        self._last_heartbeat = -math.inf

    # -- constructors -----------------------------------------------------------------------

    @classmethod
    def udp(cls, address: str, key: bytes | None, **options: Any) -> Link:
        """A link to the vehicle at ``address`` (``udpout:HOST:PORT``)."""
        return cls(UdpTransport(address), key, **options)

    @classmethod
    def in_process(cls, vehicle: Any, key: bytes | None, **options: Any) -> Link:
        """A link to a :class:`cosim.vehicle.Vehicle` object in this process."""
        return cls(InProcessTransport(vehicle), key, **options)

    # -- counters ---------------------------------------------------------------------------

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the counters."""
        counters = self.codec.counters
        snapshot = LinkStats(**asdict(self._stats))
        snapshot.rejected = counters.rejected
        snapshot.malformed = counters.malformed
        return snapshot

    # -- sending and receiving --------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        data = self.codec.pack(msg)
        self._stats.sent += 1
        if self.tlog is not None:
            self.tlog.write(data)
        if self.loss and self._rng.random() < self.loss:
            self._stats.dropped_out += 1
            return
        if self.latency_s:
            self._delayed.append((time.monotonic() + self.latency_s, data))
        else:
            self.transport.send(data)

    def _flush_delayed(self) -> None:
        now = time.monotonic()
        while self._delayed and self._delayed[0][0] <= now:
            self.transport.send(self._delayed.popleft()[1])

    def _receive(self, datagram: bytes) -> None:
        if self.loss and self._rng.random() < self.loss:
            self._stats.dropped_in += 1
            return
        messages = self.codec.parse(datagram)
        if self.tlog is not None:
            self.tlog.write_all([msg.get_msgbuf() for msg in messages])
        self._stats.received += len(messages)
        for msg in messages:
            if msg.get_srcSystem() == self.target_system:
                self._handle(msg)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"):
            self._bundle_part(msg.time_boot_ms, kind, msg)
        elif kind == "NAMED_VALUE_FLOAT":
            if msg.name in (ml.POWER_NAME, ml.ENERGY_NAME):
                self._bundle_part(msg.time_boot_ms, msg.name, msg)
        elif kind == "HEARTBEAT":
            if msg.get_srcComponent() == self.target_component:
                self.vehicle_status = VehicleStatus(
                    armed=bool(msg.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED),
                    custom_mode=msg.custom_mode,
                    base_mode=msg.base_mode,
                    system_status=msg.system_status,
                )
        elif kind == "COMMAND_ACK":
            if msg.target_system in (0, self.codec.mav.srcSystem):
                self._acks.append(msg)
                if msg.command == ml.MAV_CMD_SIM_RESET and msg.result == d.MAV_RESULT_ACCEPTED:
                    # The vehicle acknowledges after resetting and before its time-0 bundle:
                    # what arrived before the ACK is of the old flight, and its later times
                    # must not make the new flight's reports look late (_bundle_part).
                    self._telemetry_time = self._telemetry_parts = self._telemetry = None
                    self._latest.clear()
        elif kind == "STATUSTEXT":
            text = msg.text
            self.statustexts.append(text)
            if text.startswith(ml.TEXT_SETPOINT_REFUSED):
                self._refusal = text
            elif text.startswith(ml.TEXT_NOT_FLOWN):
                self._not_flown = text
            elif text.startswith(ml.TEXT_OUT_OF_SEQUENCE):
                self._sequence_error = text
        elif kind == "PARAM_VALUE":
            self.parameters[msg.param_id] = float(msg.param_value)
            self._param_count = msg.param_count

    @property
    def telemetry(self) -> Telemetry | None:
        """The vehicle's latest state (:class:`Telemetry`; None before the first position
        report and after a reset until the new flight's)."""
        if self._telemetry is None and self._telemetry_parts is not None:
            self._telemetry = self._make_telemetry()
        return self._telemetry

    def _bundle_part(self, t: int, part: str, msg: Any) -> None:
        """Take in one part of the telemetry: the latest report of each part is kept (a
        late, older one is ignored); a position report, or a part reported at the current
        telemetry's time, makes a new :class:`Telemetry` of the parts as they are now (made
        when :attr:`telemetry` is next read: a bundle's parts arrive one by one, and only
        the last state is read)."""
        latest = self._latest.get(part)
        if latest is not None and t < latest[0]:
            return
        self._latest[part] = (t, msg)
        if part != _POSITION and t != self._telemetry_time:
            return
        parts = dict(self._latest)  # holds bundle parts only
        self._telemetry_time, self._telemetry_parts, self._telemetry = t, parts, None
        if len(parts) == len(_BUNDLE_PARTS) and all(when == t for when, _ in parts.values()):
            self._bundles += 1

    def _make_telemetry(self) -> Telemetry:
        """The :class:`Telemetry` of the parts :meth:`_bundle_part` last kept."""
        t, kept = self._telemetry_time, self._telemetry_parts
        assert t is not None and kept is not None
        nan = math.nan
        missing = (None, None)
        stale = frozenset(name for name in _BUNDLE_PARTS if kept.get(name, missing)[0] != t)
        lp = kept[_POSITION][1]  # a position came first: it made the current telemetry
        at = kept.get("ATTITUDE", missing)[1]
        gp = kept.get("GLOBAL_POSITION_INT", missing)[1]
        power, energy = kept.get(ml.POWER_NAME, missing)[1], kept.get(ml.ENERGY_NAME, missing)[1]
        attitude: tuple[float, float, float, float, float, float] = (
            (at.roll, at.pitch, at.yaw, at.rollspeed, at.pitchspeed, at.yawspeed)
            if at is not None
            else (nan,) * 6
        )
        position: tuple[float, float, float, float] = (
            (gp.lat / 1e7, gp.lon / 1e7, gp.alt / 1000.0, gp.relative_alt / 1000.0)
            if gp is not None
            else (nan,) * 4
        )
        values = (
            t, lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz, *attitude, *position,
            nan if power is None else power.value, nan if energy is None else energy.value,
            stale,
        )  # fmt: skip
        return frozen_record(Telemetry, _TELEMETRY_FIELDS, values)  # one per stream tick

    def _pump(self, until: Callable[[], T | None], timeout_s: float) -> T | None:
        """Receive until ``until()`` gives a result or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        transport = self.transport
        while True:
            self._flush_delayed()
            while (data := transport.recv(0.0)) is not None:
                self._receive(data)
                result = until()
                if result is not None:
                    return result
            result = until()
            if result is not None:
                return result
            now = time.monotonic()
            if now >= deadline:
                return None
            wait = deadline - now
            if self._delayed:
                wait = min(wait, max(0.0, self._delayed[0][0] - now))
            if transport.blocking:
                transport.wait(wait)  # then read by the loop above
            elif self._delayed:
                time.sleep(wait)
            else:
                return None  # in-process lockstep: nothing more can arrive

    # -- requests ---------------------------------------------------------------------------

    def _heartbeat(self) -> None:
        self._send(
            self.codec.mav.heartbeat_encode(
                d.MAV_TYPE_ONBOARD_CONTROLLER, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE
            )
        )
        self._last_heartbeat = time.monotonic()

    def connect(self, timeout_s: float = 10.0) -> VehicleStatus:
        """Send HEARTBEATs until the vehicle's arrives (within ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        self.vehicle_status = None
        first = True
        while True:
            if not first:
                self._stats.resent += 1
            first = False
            self._heartbeat()
            wait = min(self.timeout_s, max(0.0, deadline - time.monotonic()))
            status = self._pump(lambda: self.vehicle_status, wait)
            if status is not None:
                return status
            self._stats.lost += 1
            if time.monotonic() >= deadline:
                where = getattr(self.transport, "address", "in-process")
                raise LinkTimeout(f"no HEARTBEAT from the vehicle at {where} in {timeout_s:g} s")
            if not self.transport.blocking and not self._delayed:
                time.sleep(min(self.timeout_s, max(0.0, deadline - time.monotonic())))

    def command(self, command: int, params: Sequence[float] = ()) -> Any:
        """Send COMMAND_LONG (params padded to 7 with 0) until acknowledged; the ACK.

        Raises :class:`CommandRejected` unless the result is MAV_RESULT_ACCEPTED.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 parameters")
        for attempt in range(self.retries + 1):
            if attempt:
                self._stats.resent += 1
            self._acks.clear()
            self._send(
                self.codec.mav.command_long_encode(
                    self.target_system, self.target_component, command, attempt % 256, *p
                )
            )
            ack = self._pump(
                lambda: next((a for a in self._acks if a.command == command), None),
                self.timeout_s,
            )
            if ack is None:
                self._stats.lost += 1
                continue
            if ack.result != d.MAV_RESULT_ACCEPTED:
                self._stats.refused += 1
                raise CommandRejected(command, ack.result)
            self._stats.acknowledged += 1
            return ack
        raise LinkTimeout(f"no COMMAND_ACK for command {command} after {self.retries + 1} tries")

    def arm(self) -> None:
        self.command(d.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    def disarm(self, *, force: bool = False) -> None:
        """COMPONENT_ARM_DISARM 0: a disarm PX4 refuses in the air (MAV_RESULT_TEMPORARILY_
        REJECTED, raised as :class:`CommandRejected`).

        ``force=True`` adds PX4's force code (param2 = 21196), which disarms in the air: on
        PX4 SITL or a real vehicle that stops the motors in flight. It is meant for a
        simulator reset only (the co-simulation master ends each episode in the air that
        way, then resets the simulation).
        """
        self.command(d.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, ml.ARM_FORCE if force else 0.0))

    def takeoff(self, altitude_amsl_m: float = math.nan) -> None:
        """MAV_CMD_NAV_TAKEOFF (param7 the altitude AMSL [m]; NaN: the vehicle's
        MIS_TAKEOFF_ALT above home)."""
        self.command(d.MAV_CMD_NAV_TAKEOFF, (0.0,) * 6 + (altitude_amsl_m,))

    def land(self) -> None:
        """MAV_CMD_NAV_LAND: land where the vehicle is."""
        self.command(d.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan))

    def set_mode(self, custom_mode: int) -> None:
        """DO_SET_MODE to a PX4 custom mode (:data:`cosim.mavlink.CUSTOM_MODE_GUIDED` / HOLD),
        main and sub mode as param2 and param3, as PX4 and pymavlink's ``set_mode_px4``."""
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        self.command(d.MAV_CMD_DO_SET_MODE, (d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub))

    def set_guided(self) -> None:
        """Enter OFFBOARD as a PX4 offboard client does: a setpoint first, then the switch.

        PX4 enters OFFBOARD only while setpoints are arriving (the latest younger than
        COM_OF_LOSS_T, PX4's offboardCheck.cpp), so the link sends the vehicle's current
        position as a setpoint and waits for its answer (in lockstep the STATUSTEXT
        ``setpoint not flown: ...``, time does not advance; in realtime the next period's
        telemetry), then sends DO_SET_MODE OFFBOARD. A TEMPORARILY_REJECTED switch (the
        setpoint was lost) is tried again, up to ``retries`` times. In realtime the caller
        keeps the stream up from then on (:meth:`send_setpoint`; PX4's guide advises
        > 2 Hz), or the vehicle's offboard-loss failsafe switches it to HOLD.

        Already in OFFBOARD (as the vehicle's latest HEARTBEAT says, after what has arrived
        is processed) it sends nothing: armed, that setpoint would be flown, a step nobody
        asked for.
        """
        self._pump(lambda: None, 0.0)  # take in what has arrived: the latest HEARTBEAT
        if self.vehicle_status is not None and self.vehicle_status.guided:
            return
        for attempt in range(self.retries + 1):
            self._prove_life()
            try:
                self.set_mode(ml.CUSTOM_MODE_OFFBOARD)
                return
            except CommandRejected as exc:
                if exc.result != d.MAV_RESULT_TEMPORARILY_REJECTED or attempt == self.retries:
                    raise
                self._stats.resent += 1

    def _prove_life(self) -> None:
        """Send the current position as a setpoint until the vehicle answers it: in lockstep
        the STATUSTEXT ``setpoint not flown``, in realtime a position report newer than the
        one the setpoint was made from. A position, not a whole bundle: with the companion's
        sparse stream intervals (attitude once a decision) a complete bundle comes seldom,
        while a position comes every period."""
        telemetry = self.telemetry if self.telemetry is not None else self.sync()
        target = (telemetry.x, telemetry.y, telemetry.z, None)
        since = telemetry.time_boot_ms

        def answered() -> bool | None:
            tel = self.telemetry
            return (
                True if self._not_flown or (tel is not None and tel.time_boot_ms > since) else None
            )

        for attempt in range(self.retries + 1):
            if attempt:
                self._stats.resent += 1
            self._not_flown = None
            self._send(self._setpoint(telemetry.time_boot_ms, *target))
            if self._pump(answered, self.timeout_s):
                self._stats.acknowledged += 1
                self._not_flown = None
                return
            self._stats.lost += 1
        raise LinkTimeout(f"no telemetry after a setpoint in {self.retries + 1} tries")

    def set_hold(self) -> None:
        self.set_mode(ml.CUSTOM_MODE_HOLD)

    def reset(self, start: Sequence[float] | None = None) -> Telemetry:
        """Reset the (disarmed) vehicle's simulation to ``start`` = (x, y, z, yaw), time 0.

        ``None`` (or NaN entries) keeps the vehicle's configured start pose.
        """
        pose = [math.nan] * 4 if start is None else [float(v) for v in start]
        if len(pose) != 4:
            raise ValueError("start is (x, y, z, yaw)")
        self.command(ml.MAV_CMD_SIM_RESET, pose)  # its ACK clears the old telemetry
        telemetry = self.telemetry
        if telemetry is None or telemetry.time_boot_ms != 0 or not telemetry.complete:
            return self.sync()
        return telemetry

    def sync(self) -> Telemetry:
        """Ask for the whole telemetry bundle now (REQUEST_MESSAGE, which the vehicle answers
        whatever the stream intervals); the complete :class:`Telemetry` (it also tells the
        vehicle's simulated time)."""
        for _ in range(self.retries + 1):
            before = self._bundles
            self.command(d.MAV_CMD_REQUEST_MESSAGE, (d.MAVLINK_MSG_ID_LOCAL_POSITION_NED,))
            got = self._pump(
                lambda: self.telemetry if self._bundles > before else None,  # noqa: B023
                self.timeout_s,
            )
            if got is not None:
                return got
        raise LinkTimeout("no telemetry from the vehicle")

    def set_message_interval(self, message_id: int, interval_s: float | None) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the vehicle streams message ``message_id`` (e.g.
        ``cosim.mavlink.dialect.MAVLINK_MSG_ID_ATTITUDE``) every ``interval_s`` [s] of its
        time; ``None`` stops it, 0 restores the vehicle's default. The parts of the
        telemetry bundle streamed less often than positions are ``stale`` in the
        :class:`Telemetry` between their reports. Raises :class:`CommandRejected` if the
        vehicle refuses (a message it does not stream, HEARTBEAT; in lockstep, positions less
        often than every period)."""
        if interval_s is None:
            interval_us = -1
        else:
            if not (math.isfinite(interval_s) and interval_s >= 0):
                raise ValueError(f"interval_s must be >= 0 or None, got {interval_s}")
            interval_us = round(interval_s * 1e6)
            if interval_s > 0 and interval_us < 1:
                raise ValueError(f"interval_s must be at least 1 µs, got {interval_s}")
            if interval_us > FLOAT32_EXACT_US:  # param2 travels as a float32
                raise ValueError(
                    f"interval_s must be at most {FLOAT32_EXACT_US / 1e6:g} s (a float32 "
                    f"command parameter holds whole µs exactly up to 2^24), got {interval_s}"
                )
        self.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, (float(message_id), float(interval_us)))

    @property
    def sim_time_ms(self) -> int | None:
        """The vehicle's simulated time as last reported (None before any telemetry)."""
        return None if self.telemetry is None else self.telemetry.time_boot_ms

    def _setpoint(
        self, time_boot_ms: int, x: float, y: float, z: float, yaw: float | None
    ) -> Any:  # a pymavlink message (pymavlink is untyped)
        mask = ml.TYPE_MASK_POSITION if yaw is None else ml.TYPE_MASK_POSITION_YAW
        return self.codec.mav.set_position_target_local_ned_encode(
            time_boot_ms & 0xFFFFFFFF, self.target_system, self.target_component,
            d.MAV_FRAME_LOCAL_NED, mask, float(x), float(y), float(z),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0 if yaw is None else float(yaw), 0.0,
        )  # fmt: skip

    def step(self, x: float, y: float, z: float, yaw: float | None = None) -> Telemetry:
        """Lockstep: one control period towards (x, y, z[, yaw]); the new telemetry.

        ``yaw=None`` sends a position-only setpoint (type mask 3576; the vehicle keeps its
        yaw setpoint). Raises :class:`SetpointRefused`, :class:`LinkError` (out of sequence)
        or :class:`LinkTimeout`. Equivalent to :meth:`begin_step` then :meth:`end_step`.
        """
        self.begin_step(x, y, z, yaw)
        return self.end_step()

    def begin_step(self, x: float, y: float, z: float, yaw: float | None = None) -> None:
        """Lockstep, first half of :meth:`step`: send the setpoint, do not wait.

        The caller may do work of its own that does not depend on this step's telemetry
        (the master computes its next decision) while the vehicle steps, then collects the
        telemetry with :meth:`end_step`. One step at a time: the next setpoint is stamped
        with the simulated time this step's telemetry reports.
        """
        if self._step_in_flight is not None:
            raise LinkError("a step is already in flight: call end_step() first")
        if self.telemetry is None:
            self.sync()
        assert self.telemetry is not None
        self._step_in_flight = _StepInFlight(
            self.telemetry.time_boot_ms, (x, y, z, yaw), time.monotonic()
        )
        self._send_step_setpoint(self._step_in_flight)

    def _send_step_setpoint(self, flight: _StepInFlight) -> None:
        self._refusal = self._not_flown = self._sequence_error = None
        self._send(self._setpoint(flight.t0, *flight.target))
        flight.sent_at = time.monotonic()

    def end_step(self) -> Telemetry:
        """Lockstep, second half of :meth:`step`: wait for the telemetry, resending on loss.

        Each attempt waits until ``timeout_s`` after its setpoint was sent (time the caller
        spent between :meth:`begin_step` and this call counts), then resends, up to
        ``retries`` times.
        """
        flight = self._step_in_flight
        if flight is None:
            raise LinkError("no step in flight: call begin_step() first")
        t0 = flight.t0

        def done() -> Telemetry | bool | None:
            if self._refusal or self._not_flown or self._sequence_error:
                return True
            tel = self.telemetry
            return tel if tel is not None and tel.time_boot_ms > t0 else None

        try:
            for attempt in range(self.retries + 1):
                if attempt:
                    self._stats.resent += 1
                    self._send_step_setpoint(flight)
                remaining = flight.sent_at + self.timeout_s - time.monotonic()
                result = self._pump(done, max(0.0, remaining))
                if self._refusal is not None or self._not_flown is not None:
                    self._stats.refused += 1
                    raise SetpointRefused(self._refusal or self._not_flown)
                if self._sequence_error is not None:
                    self._stats.refused += 1
                    raise LinkError(
                        f"the vehicle is not in step with the link: {self._sequence_error}"
                    )
                if isinstance(result, Telemetry):
                    self._stats.acknowledged += 1
                    self._stats.steps += 1
                    return result
                self._stats.lost += 1
        finally:
            self._step_in_flight = None
        raise LinkTimeout(
            f"no telemetry for the step at time_boot_ms={t0} after {self.retries + 1} attempts"
        )

    def send_setpoint(self, x: float, y: float, z: float, yaw: float | None = None) -> None:
        """Realtime: send one setpoint (stamped with the link's own clock), no waiting."""
        ms = round((time.monotonic() - self._created) * 1000)
        self._send(self._setpoint(ms, x, y, z, yaw))
        self._flush_delayed()

    def poll(self, timeout_s: float = 0.0) -> Telemetry | None:
        """Realtime: process what arrives for ``timeout_s``; the latest telemetry.

        Also sends the companion's HEARTBEAT once a second.
        """
        if time.monotonic() - self._last_heartbeat >= 1.0:
            self._heartbeat()
        self._pump(lambda: None, timeout_s)
        return self.telemetry

    def request_parameters(self, timeout_s: float = 5.0) -> dict[str, float]:
        """PARAM_REQUEST_LIST, re-asking for missing ones by index; name → value."""
        self.parameters.clear()
        self._param_count = None
        deadline = time.monotonic() + timeout_s
        self._send(
            self.codec.mav.param_request_list_encode(self.target_system, self.target_component)
        )

        def complete() -> bool | None:
            n = self._param_count
            return True if n is not None and len(self.parameters) >= n else None

        while time.monotonic() < deadline:
            if self._pump(complete, min(self.timeout_s, deadline - time.monotonic())):
                self._stats.acknowledged += 1
                return dict(self.parameters)
            self._stats.lost += 1
            self._stats.resent += 1
            self._send(
                self.codec.mav.param_request_list_encode(self.target_system, self.target_component)
            )
        raise LinkTimeout("the vehicle's parameter list did not arrive in full")

    # -- teardown ---------------------------------------------------------------------------

    def close(self) -> None:
        """Close the transport and the tlog (idempotent)."""
        if self.tlog is not None:
            self.tlog.close()
        self.transport.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
