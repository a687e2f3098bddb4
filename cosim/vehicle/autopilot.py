"""The vehicle's state machine (:class:`Vehicle`), independent of any transport.

Behaviour (system 1, component 1 = autopilot by default):

* Modes follow PX4's convention (the HEARTBEAT says MAV_AUTOPILOT_PX4, so pymavlink,
  MAVProxy, QGroundControl and MAVSDK read them with PX4's table; ``custom_mode`` has the
  main mode in bits 16-23 and the sub mode in bits 24-31, :func:`cosim.mavlink.px4_custom_mode`):
  POSCTL (3) and HOLD = AUTO.LOITER (4/3) hold the position (POSCTL as with centred sticks:
  there is no RC; PX4 refuses POSCTL without manual control input, this vehicle accepts it
  on purpose, as the one manual-style mode a stickless client can select), AUTO.TAKEOFF
  (4/2), AUTO.LAND (4/6) and OFFBOARD (6), where the
  companion's setpoints are flown (this code's older name for it is GUIDED). The vehicle
  boots, and a simulation reset leaves it, disarmed in HOLD. Other PX4 modes are
  MAV_RESULT_DENIED. ``base_mode`` is pymavlink's ``px4_map`` flags of the mode (custom
  mode and stabilize; manual input for POSCTL; auto and guided for the others) plus
  SAFETY_ARMED when armed.
* PX4's offboard rules (PX4's ``HealthAndArmingChecks/checks/offboardCheck.cpp`` and
  ``failsafe/failsafe.cpp``; the parameters are listed by PARAM_REQUEST_LIST): a setpoint
  is PX4's "proof of life" in every mode. One window, COM_OF_LOSS_T =
  ``failsafe_timeout_s`` (PX4's default 1 s), decides both rules, as in offboardCheck.cpp:
  the offboard signal is present while the latest setpoint is younger than it
  (:meth:`Vehicle.offboard_signal`). OFFBOARD is entered (DO_SET_MODE, SET_MODE, or arming
  while in it) only with the signal present, else MAV_RESULT_TEMPORARILY_REJECTED and
  ``offboard refused: no setpoint stream`` (counted ``modes_refused``); the user guide's
  "> 2 Hz" is its advice for the stream, not the rule. Offboard loss: armed in OFFBOARD
  without the signal, the vehicle switches to the COM_OBL_RC_ACT action this vehicle fixes,
  5 = Hold (PX4's default 0 asks for Position mode, which needs manual control input; with
  no RC PX4's mode fallback goes on to Return), counts it (``failsafe_events``, SYS_STATUS
  ``errors_count1``),
  sends STATUSTEXT ``offboard lost: ...``, logs a warning (``cosim.vehicle`` logger; the
  command line prints it on stderr) and reports MAV_STATE_CRITICAL (SYS_STATUS
  ``errors_count4`` = 1) until the next accepted mode switch. Setpoints arriving again do
  not re-enter OFFBOARD. Time is the wall clock in realtime and simulated time in
  lockstep, where time moves only with flown setpoints, so the loss cannot happen there.
* Telemetry: once per second of simulated time HEARTBEAT (MAV_TYPE_QUADROTOR,
  MAV_AUTOPILOT_PX4; ``system_status`` STANDBY disarmed, ACTIVE armed, CRITICAL after an
  offboard loss), SYS_STATUS (battery voltage, current and remaining), BATTERY_STATUS,
  EXTENDED_SYS_STATE (landed state, :attr:`Vehicle.landed_state`) and HOME_POSITION (the
  configured home, the NED origin); battery figures from the FMU's propulsion energy
  through :class:`Battery`. Every control period the *telemetry bundle* LOCAL_POSITION_NED,
  ATTITUDE, GLOBAL_POSITION_INT (from the home, flat-earth) and NAMED_VALUE_FLOAT
  ``motion_P`` (propulsion power, W) and ``motion_E`` (propulsion energy since reset, J),
  all with the same ``time_boot_ms``. Those are the defaults of the *stream intervals*: a
  companion sets each streamed message's with MAV_CMD_SET_MESSAGE_INTERVAL (param1 the
  message id, param2 the interval in µs, -1 off, 0 the default), the command PX4 and
  ArduPilot take for their streams (their refusals differ from this vehicle's: below);
  HEARTBEAT stays at 1 Hz. A message is sent at the first
  control period that reaches each multiple of its interval (every period for an interval
  at or below it), so an interval of a whole number of periods is kept exactly; the
  intervals survive MAV_CMD_SIM_RESET. The messages produced while handling one datagram
  (or one tick) travel in one datagram; they go to every *peer*, at most 8. A sender
  becomes a peer by a valid (with signing on: signed) HEARTBEAT or a message the vehicle
  handles addressed to it; when a ninth arrives the least recently heard peer is dropped
  (counted ``peers_evicted``), never the one that armed the vehicle. Frames carrying the
  vehicle's own system and component id — its own signed frames sent back to it — are
  dropped unread (codec counter ``reflected``), so a reflector without the key cannot
  become a peer.
* Commands (COMMAND_LONG with PX4's parameters, answered with COMMAND_ACK; the results
  are this vehicle's, not checked one by one against PX4's Commander):
  COMPONENT_ARM_DISARM (param1 1 arms, 0 disarms, anything else UNSUPPORTED; a disarm
  while not on the ground is TEMPORARILY_REJECTED, ``Disarming denied: not landed``,
  unless param2 is the force code 21196); DO_SET_MODE (param1 with
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = PX4 main mode, param3 = sub mode; without
  the custom flag, MANUAL_INPUT + GUIDED is POSCTL); NAV_TAKEOFF (AUTO.TAKEOFF to param7
  m AMSL, or MIS_TAKEOFF_ALT = 2.5 m above home when NaN, never downwards; within
  NAV_MC_ALT_RAD = 0.8 m it switches to HOLD there) and NAV_LAND (AUTO.LAND straight down
  to the home altitude; below :data:`TOUCHDOWN_HEIGHT_M` it has landed and disarms
  COM_DISARM_LAND = 2 s later), both TEMPORARILY_REJECTED while disarmed; REQUEST_MESSAGE
  (HEARTBEAT, SYS_STATUS, AUTOPILOT_VERSION, BATTERY_STATUS, EXTENDED_SYS_STATE,
  HOME_POSITION; any bundle message sends the whole bundle; MESSAGE_INTERVAL with param2
  the message id, as GET_MESSAGE_INTERVAL) and GET_HOME_POSITION;
  SET_MESSAGE_INTERVAL (above; DENIED, this vehicle's choice, for HEARTBEAT, a message it
  does not stream, an interval outside -1, 0, 1 .. 2^31 - 1 µs, or in lockstep a position
  interval longer than one period) and GET_MESSAGE_INTERVAL (answered with
  MESSAGE_INTERVAL); REQUEST_AUTOPILOT_CAPABILITIES; and :data:`cosim.mavlink.MAV_CMD_SIM_RESET`
  (MAV_CMD_USER_1, params 1-4 the new start pose, disarmed only; answered with the ACK, a
  HEARTBEAT of the fresh boot and the bundle at time 0). Any other command, and every
  COMMAND_INT, is MAV_RESULT_UNSUPPORTED. SET_MODE (``custom_mode`` PX4-encoded) is honoured like
  DO_SET_MODE. PARAM_REQUEST_LIST / PARAM_REQUEST_READ answer PARAM_VALUE (read-only
  parameters; a PARAM_SET is answered with the unchanged value), MISSION_REQUEST_LIST
  answers count 0 — enough for a GCS to finish connecting.
* Setpoints: SET_POSITION_TARGET_LOCAL_NED with MAV_FRAME_LOCAL_NED and type mask 3576
  (position only; the yaw setpoint is kept) or 2552 (position and yaw, what MAVSDK's
  ``offboard.set_position_ned`` sends), finite and within 100 km, are accepted in every
  mode and flown only when armed in OFFBOARD. Anything else is refused, counted and
  answered with a STATUSTEXT ``setpoint refused: <reason>`` (texts fit one 50-character
  STATUSTEXT).
* Lockstep (default of :class:`VehicleConfig`): simulated time advances only by flown
  setpoints. A setpoint whose ``time_boot_ms`` equals the vehicle's current simulated time
  advances the FMU by exactly one control period when armed in OFFBOARD and is answered
  with the messages due under the stream intervals (always the position), stamped with the
  new simulated time; disarmed or in another mode it is
  kept (the proof of life that lets OFFBOARD be entered), time does not move, and the
  answer is STATUSTEXT ``setpoint not flown: not armed`` / ``... mode LOITER``. A repeat of
  the previous step's setpoint (same time, sender and content: a resend after a lost reply)
  re-sends that step's reply, signed afresh, without advancing; any other ``time_boot_ms``
  is refused with ``out of sequence: t=<got>, want <expected>``. So every step happens
  exactly once however many datagrams are lost, and a run is reproducible. TAKEOFF and
  LAND make no progress in lockstep (no setpoint is flown there).
* Realtime: :meth:`Vehicle.tick` (the server calls it) advances one control period per
  period of wall-clock time, flying the latest setpoint in OFFBOARD and the mode's own
  target otherwise (the FMU holds still while disarmed), and streams the messages due
  under the stream intervals each period.
* Signing: on by default (a key is required unless signing is explicitly off); unsigned and
  wrongly signed messages are rejected and counted, and so are reflected frames and
  malformed datagrams — none of them can stop the vehicle. SYS_STATUS ``errors_comm``
  counts them; ``errors_count1`` = failsafe events, ``errors_count2`` = refused setpoints,
  ``errors_count3`` = out-of-sequence setpoints.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from cosim import mavlink as ml
from cosim.vehicle.battery import Battery
from cosim.vehicle.config import VehicleConfig

d = ml.dialect

MAX_PEERS = 8
MAX_DATAGRAM = 1400  # bytes of MAVLink per outgoing datagram
MAX_COORDINATE_M = 100_000.0
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius (flat-earth projection)

_SENSORS = (
    d.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | d.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | d.MAV_SYS_STATUS_SENSOR_GPS
    | d.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | d.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | d.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | d.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | d.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | d.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
# PX4 behaviour this vehicle mirrors, each with the PX4 parameter (and its default) it stands
# for (PX4 User Guide: "Offboard Mode", "Parameter Reference").
#: COM_OBL_RC_ACT, the offboard-loss action, as this vehicle fixes it: 5 = Hold mode. PX4's
#: default is 0, Position mode, which needs manual control input: without RC, PX4's
#: ``Failsafe::checkModeFallback`` (failsafe/failsafe.cpp) finds Position, Altitude and
#: Stabilized mode unable to run (ModeUtil/mode_requirements.cpp) and falls back to Return.
#: This vehicle has no RC and no Return mode; Hold keeps it where the stream stopped.
COM_OBL_RC_ACT = 5
#: MIS_TAKEOFF_ALT: takeoff altitude above home when MAV_CMD_NAV_TAKEOFF gives none [m].
MIS_TAKEOFF_ALT_M = 2.5
#: NAV_MC_ALT_RAD: a takeoff is complete within this altitude of its target [m].
NAV_MC_ALT_RAD_M = 0.8
#: COM_DISARM_LAND: the vehicle disarms itself this long after touching down [s].
COM_DISARM_LAND_S = 2.0
#: The ground is the home altitude (NED z = 0); below this height the vehicle is on it [m].
TOUCHDOWN_HEIGHT_M = 0.1

_LOG = logging.getLogger("cosim.vehicle")  # one logger for the package

_BUNDLE_IDS = (
    d.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    d.MAVLINK_MSG_ID_ATTITUDE,
    d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    d.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
)
_STATUS_IDS = (
    d.MAVLINK_MSG_ID_SYS_STATUS,
    d.MAVLINK_MSG_ID_BATTERY_STATUS,
    d.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    d.MAVLINK_MSG_ID_HOME_POSITION,
)
#: The once-a-second rate of HEARTBEAT (fixed, MAVLink's heartbeat protocol) and the default
#: of the status messages [µs].
STATUS_INTERVAL_US = 1_000_000
#: MAV_CMD_SET_MESSAGE_INTERVAL param2 values with a meaning of their own (MAVLink common.xml).
INTERVAL_DEFAULT, INTERVAL_DISABLED = 0, -1
_INT32_MAX = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32


@dataclass
class VehicleStats:
    """Counters of a vehicle (signature rejections etc. come from its codec)."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    messages_out: int = 0
    foreign: int = 0  # valid messages addressed to another system or component
    ignored: int = 0  # valid messages of a type the vehicle does not handle
    commands: int = 0
    commands_unsupported: int = 0
    setpoints_accepted: int = 0
    setpoints_refused: int = 0
    setpoints_duplicate: int = 0
    setpoints_out_of_sequence: int = 0
    steps: int = 0
    failsafe_events: int = 0  # offboard losses (each a switch to the COM_OBL_RC_ACT mode)
    modes_refused: int = 0  # mode switches and takeoff/land commands refused
    disarms_refused: int = 0  # disarms in the air without the force code
    send_errors: int = 0
    peers_evicted: int = 0


class Vehicle:
    """The vehicle's state machine, independent of any transport.

    ``key`` is the 32-byte signing key, or ``None`` to run without signing (then every
    message is accepted; say so explicitly). ``fmu`` overrides the FMU file. ``clock`` is the
    wall clock used in realtime mode and for the failsafe (``time.monotonic`` by default;
    tests pass their own). ``battery`` is the battery the telemetry reports (default
    :class:`Battery`'s defaults).

    Received messages are dispatched through one table, message type -> handler
    (``_handlers``); a message of a type not in it is counted ``ignored``, one addressed to
    another system or component is counted ``foreign`` (both in :meth:`_dispatch`, for every
    type alike), and only the rest reach their handler.
    """

    def __init__(
        self,
        config: VehicleConfig,
        key: bytes | None,
        *,
        fmu: str | os.PathLike[str] | None = None,
        clock: Any = time.monotonic,
        battery: Battery | None = None,
    ) -> None:
        from fmu.multirotor import Multirotor

        self.config = config
        self.battery = Battery() if battery is None else battery
        self.codec = ml.Codec(config.system_id, config.component_id, key, link_id=0)
        self.stats = VehicleStats()
        self._clock = clock
        self.dynamics = Multirotor(config.fmu_parameters(), start=config.start, fmu=fmu)
        self.params = self._parameter_table()
        self._requestable = {  # REQUEST_MESSAGE: message id -> what sends it
            d.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            d.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            d.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            d.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            d.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            d.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
        }
        self._streams = {  # streamed message id -> what sends it, in the order sent
            d.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            d.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            d.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            d.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            d.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            d.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            d.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._motion_values,
        }
        #: Stream intervals [µs] by message id (MAV_CMD_SET_MESSAGE_INTERVAL; -1: disabled);
        #: kept across MAV_CMD_SIM_RESET, like the peers (the link's set-up, not the flight).
        self.stream_intervals_us = {mid: self._default_interval_us(mid) for mid in self._streams}
        self._handlers = {  # message type -> handler(msg, now), after _dispatch's checks
            "HEARTBEAT": self._on_heartbeat,
            "SET_POSITION_TARGET_LOCAL_NED": self._setpoint,
            "COMMAND_LONG": self._command,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
        }
        self.peers: OrderedDict[Any, float] = OrderedDict()
        self.pinned_peer: Any = None  # the peer that armed the vehicle: never evicted
        self._sender: Any = None  # the peer whose datagram is being handled
        self._outbox: list[bytes] = []
        self._pending: list[bytes] = []
        self._pending_messages: list[Any] = []
        self.armed = False
        self._reset_state(config.start)
        self._boot = clock()
        self._last_refusal_text = -math.inf

    # -- state ------------------------------------------------------------------------------

    def _reset_state(self, start: Sequence[float]) -> None:
        self.state = self.dynamics.reset(start)
        x, y, z, yaw = (float(v) for v in start)
        self.start = (x, y, z, yaw)
        self.setpoint = (x, y, z, yaw)
        self.hold = (x, y, z, yaw)
        self.n_steps = 0
        self.sim_ms = 0
        self._last_step: tuple[tuple[Any, ...], list[Any]] | None = None
        self.mode = ml.CUSTOM_MODE_HOLD  # a reset is a fresh boot: HOLD, no setpoint stream
        self.failsafe = False  # set by an offboard loss, cleared by the next mode switch
        self._last_setpoint_t: float | None = None  # vehicle time of the latest setpoint [s]
        self._touchdown_ms: int | None = None  # simulated time LAND touched down

    def _parameter_table(self) -> dict[str, float]:
        c = self.config
        return {
            "SYSID_THISMAV": float(c.system_id),
            "SIM_PERIOD_MS": float(c.period_ms),
            "SIM_LOCKSTEP": 1.0 if c.lockstep else 0.0,
            "VEL_MAX_XY": c.v_max_xy_mps,
            "VEL_MAX_Z": c.v_max_z_mps,
            "ACC_MAX_XY": c.a_max_xy_mps2,
            "ACC_MAX_Z": c.a_max_z_mps2,
            "YAWRATE_MAX": math.degrees(c.yaw_rate_max_rps),
            "COM_OF_LOSS_T": c.failsafe_timeout_s,
            "COM_OBL_RC_ACT": float(COM_OBL_RC_ACT),
            "COM_DISARM_LAND": COM_DISARM_LAND_S,
            "MIS_TAKEOFF_ALT": MIS_TAKEOFF_ALT_M,
            "NAV_MC_ALT_RAD": NAV_MC_ALT_RAD_M,
        }

    @property
    def guided(self) -> bool:
        """Whether the vehicle is in OFFBOARD (flying the companion's setpoints)."""
        return self.mode == ml.CUSTOM_MODE_OFFBOARD

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE ``landed_state``: ON_GROUND while disarmed (the simulator holds a
        disarmed vehicle still wherever it is) or below :data:`TOUCHDOWN_HEIGHT_M`; TAKEOFF
        and LANDING while those modes are under way; IN_AIR otherwise."""
        if not self.armed or self._touchdown_ms is not None:
            return d.MAV_LANDED_STATE_ON_GROUND
        if self.mode == ml.CUSTOM_MODE_TAKEOFF:
            return d.MAV_LANDED_STATE_TAKEOFF
        if self.mode == ml.CUSTOM_MODE_LAND:
            return d.MAV_LANDED_STATE_LANDING
        if -self.state.z < TOUCHDOWN_HEIGHT_M:
            return d.MAV_LANDED_STATE_ON_GROUND
        return d.MAV_LANDED_STATE_IN_AIR

    def _time_s(self, now: float) -> float:
        """The vehicle's time base [s]: simulated time in lockstep, the wall clock otherwise."""
        return self.sim_ms / 1000.0 if self.config.lockstep else now

    def offboard_signal(self, now: float) -> bool:
        """Whether the offboard signal is present: the latest setpoint is younger than
        COM_OF_LOSS_T = ``failsafe_timeout_s``, t_now < t_setpoint + COM_OF_LOSS_T, PX4's
        ``data_is_recent`` (HealthAndArmingChecks/checks/offboardCheck.cpp). OFFBOARD is
        entered only with it present; armed in OFFBOARD, its absence is the offboard loss."""
        last = self._last_setpoint_t
        timeout = self.config.failsafe_timeout_s
        return last is not None and self._time_s(now) < last + timeout

    def counters(self) -> dict[str, int]:
        """Vehicle and codec counters, flat."""
        return {**asdict(self.stats), **self.codec.counters.as_dict()}

    # -- output -----------------------------------------------------------------------------

    def _emit(self, msg: Any) -> None:
        self._pending.append(self.codec.pack(msg))
        self._pending_messages.append(msg)
        self.stats.messages_out += 1

    def _flush(self) -> None:
        """Pack the pending messages into datagrams of at most MAX_DATAGRAM bytes."""
        self._pending_messages.clear()
        if not self._pending:
            return
        if not self.peers:
            self._pending.clear()
            return
        chunk = b""
        for buf in self._pending:
            if chunk and len(chunk) + len(buf) > MAX_DATAGRAM:
                self._outbox.append(chunk)
                chunk = b""
            chunk += buf
        if chunk:
            self._outbox.append(chunk)
        self._pending.clear()

    def take_outbox(self) -> list[bytes]:
        """The datagrams to send to every peer since the last call."""
        out, self._outbox = self._outbox, []
        self.stats.datagrams_out += len(out)
        return out

    def _heartbeat(self) -> None:
        base = ml.base_mode_flags(self.mode, self.armed)
        if self.failsafe:
            status = d.MAV_STATE_CRITICAL
        elif self.armed:
            status = d.MAV_STATE_ACTIVE
        else:
            status = d.MAV_STATE_STANDBY
        mav = self.codec.mav
        self._emit(
            mav.heartbeat_encode(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_PX4, base, self.mode, status)
        )

    def _battery_state(self) -> tuple[int, int, int, int, int]:
        """(remaining %, voltage mV, current cA, drawn mAh, drawn hJ) as MAVLink carries them."""
        s = self.state
        soc, volts, amps, coulombs = self.battery.state(s.energy, s.power)
        drawn_j = s.energy / self.battery.drive_efficiency
        return (
            round(100 * soc), min(round(volts * 1000), 65534), min(round(amps * 100), 32767),
            round(coulombs / 3.6), round(drawn_j / 100),
        )  # fmt: skip

    def _sys_status(self) -> None:
        counters = self.codec.counters
        errors_comm = counters.rejected + counters.reflected + counters.malformed
        received = counters.accepted + errors_comm
        drop = round(10000 * errors_comm / received) if received else 0
        s = self.stats
        remaining, millivolts, centiamps, _, _ = self._battery_state()
        self._emit(
            self.codec.mav.sys_status_encode(
                _SENSORS, _SENSORS, _SENSORS, 0, millivolts, centiamps, remaining,
                min(drop, 10000), min(errors_comm, 65535),
                min(s.failsafe_events, 65535), min(s.setpoints_refused, 65535),
                min(s.setpoints_out_of_sequence, 65535), 1 if self.failsafe else 0,
            )
        )  # fmt: skip

    def _battery_status(self) -> None:
        remaining, millivolts, centiamps, mah, hj = self._battery_state()
        cell = min(round(millivolts / self.battery.cells), 65534)
        cells = [cell] * self.battery.cells + [65535] * (10 - self.battery.cells)
        self._emit(
            self.codec.mav.battery_status_encode(
                0, d.MAV_BATTERY_FUNCTION_ALL, d.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                centiamps, mah, hj, remaining, 0, d.MAV_BATTERY_CHARGE_STATE_OK,
            )
        )  # fmt: skip

    def _extended_sys_state(self) -> None:
        self._emit(
            self.codec.mav.extended_sys_state_encode(d.MAV_VTOL_STATE_UNDEFINED, self.landed_state)
        )

    def _home_position(self) -> None:
        """HOME_POSITION: the configured home, which is the NED origin (x = y = z = 0)."""
        lat, lon, alt = self.config.home
        self._emit(
            self.codec.mav.home_position_encode(
                round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0.0, 0.0, 0.0,
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.sim_ms * 1000,
            )
        )  # fmt: skip

    def _default_interval_us(self, message_id: int) -> int:
        """A streamed message's default interval [µs]: the bundle every control period, the
        status messages once a second."""
        if message_id in _BUNDLE_IDS:
            return self.config.period_ms * 1000
        return STATUS_INTERVAL_US

    def _stream(self, before_ms: int) -> None:
        """The messages due in the control period that ended at ``sim_ms``, begun at
        ``before_ms``: HEARTBEAT once a simulated second, each streamed message at the first
        period that reaches a multiple of its interval (every period for an interval at or
        below it)."""
        before_us, now_us = before_ms * 1000, self.sim_ms * 1000
        if now_us // STATUS_INTERVAL_US != before_us // STATUS_INTERVAL_US:
            self._heartbeat()
        for message_id, send in self._streams.items():
            interval = self.stream_intervals_us[message_id]
            if interval > 0 and now_us // interval != before_us // interval:
                send()

    def _set_message_interval(self, message_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param1 the message id (one of the streamed messages;
        HEARTBEAT is fixed at 1 Hz), param2 the interval [µs], -1 disables, 0 restores the
        default; the MAV_RESULT (DENIED, this vehicle's choice, for another id, an interval
        that is not -1, 0 or 1 µs .. 2^31 - 1 µs, or, in lockstep, a LOCAL_POSITION_NED
        interval longer than one period: a flown step is answered with its position, which is
        what a lockstep companion waits for)."""
        mid = int(message_id) if math.isfinite(message_id) and message_id == int(message_id) else -1
        if mid not in self._streams or not math.isfinite(interval_us):
            return d.MAV_RESULT_DENIED
        interval = round(interval_us)
        if interval == INTERVAL_DEFAULT:
            interval = self._default_interval_us(mid)
        elif interval != INTERVAL_DISABLED and not 1 <= interval <= _INT32_MAX:
            return d.MAV_RESULT_DENIED
        every_period = interval != INTERVAL_DISABLED and interval <= 1000 * self.config.period_ms
        if self.config.lockstep and mid == d.MAVLINK_MSG_ID_LOCAL_POSITION_NED and not every_period:
            return d.MAV_RESULT_DENIED
        self.stream_intervals_us[mid] = interval
        return d.MAV_RESULT_ACCEPTED

    def _message_interval(self, message_id: float) -> None:
        """MESSAGE_INTERVAL for MAV_CMD_GET_MESSAGE_INTERVAL, or for MAV_CMD_REQUEST_MESSAGE with
        param1 244 (MESSAGE_INTERVAL) and param2 the message id: the interval [µs] of a streamed
        message (-1 disabled), HEARTBEAT's 1 s, 0 (not available) for any other id."""
        mid = int(message_id) if math.isfinite(message_id) and 0 <= message_id < 2**24 else 0
        if mid == d.MAVLINK_MSG_ID_HEARTBEAT:
            interval = STATUS_INTERVAL_US
        else:
            interval = self.stream_intervals_us.get(mid, 0)
        self._emit(self.codec.mav.message_interval_encode(mid, interval))

    def _statustext(self, severity: int, text: str) -> None:
        self._emit(self.codec.mav.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def _bundle(self) -> None:
        """The whole telemetry bundle at once (a request, a reset), whatever the intervals."""
        self._local_position()
        self._attitude()
        self._global_position()
        self._motion_values()

    def _local_position(self) -> None:
        s = self.state
        t = self.sim_ms & 0xFFFFFFFF
        self._emit(self.codec.mav.local_position_ned_encode(t, s.x, s.y, s.z, s.vx, s.vy, s.vz))

    def _attitude(self) -> None:
        s = self.state
        t = self.sim_ms & 0xFFFFFFFF
        self._emit(
            self.codec.mav.attitude_encode(
                t, s.roll, s.pitch, s.yaw, s.roll_rate, s.pitch_rate, s.yaw_rate
            )
        )

    def _global_position(self) -> None:
        s = self.state
        t = self.sim_ms & 0xFFFFFFFF
        mav = self.codec.mav
        lat0, lon0, alt0 = self.config.home
        lat = lat0 + math.degrees(s.x / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(s.y / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        heading = round(math.degrees(s.yaw) % 360.0 * 100) % 36000
        self._emit(
            mav.global_position_int_encode(
                t, round(lat * 1e7), round(lon * 1e7), round((alt0 - s.z) * 1000),
                round(-s.z * 1000), round(s.vx * 100), round(s.vy * 100), round(s.vz * 100),
                heading,
            )
        )  # fmt: skip

    def _motion_values(self) -> None:
        """NAMED_VALUE_FLOAT ``motion_P`` (propulsion power [W]) and ``motion_E`` (propulsion
        energy since the reset [J], the FMU's integral: exact at any rate it is read)."""
        s = self.state
        t = self.sim_ms & 0xFFFFFFFF
        mav = self.codec.mav
        self._emit(mav.named_value_float_encode(t, ml.POWER_NAME.encode(), s.power))
        self._emit(mav.named_value_float_encode(t, ml.ENERGY_NAME.encode(), s.energy))

    def _advance(self) -> None:
        """One control period of simulated time (the FMU is stepped only while armed)."""
        cfg = self.config
        before = self.sim_ms
        if self.armed:
            target = self.setpoint if self.guided else self.hold
            self.state = self.dynamics.step(target, cfg.period_s)
        self.n_steps += 1
        self.sim_ms = self.n_steps * cfg.period_ms
        self.stats.steps += 1
        self._progress_mode()
        self._stream(before)

    def _progress_mode(self) -> None:
        """TAKEOFF ends in HOLD within NAV_MC_ALT_RAD of its altitude; LAND touches down below
        TOUCHDOWN_HEIGHT_M and disarms COM_DISARM_LAND later (simulated time)."""
        if not self.armed:
            return
        s = self.state
        if self.mode == ml.CUSTOM_MODE_TAKEOFF and abs(s.z - self.hold[2]) < NAV_MC_ALT_RAD_M:
            self.mode = ml.CUSTOM_MODE_HOLD
            self._statustext(d.MAV_SEVERITY_INFO, "Takeoff complete: HOLD")
            self._heartbeat()
        elif self.mode == ml.CUSTOM_MODE_LAND:
            if self._touchdown_ms is None and -s.z < TOUCHDOWN_HEIGHT_M:
                self._touchdown_ms = self.sim_ms
                self._statustext(d.MAV_SEVERITY_INFO, "Landing detected")
                self._extended_sys_state()
            elif (
                self._touchdown_ms is not None
                and self.sim_ms - self._touchdown_ms >= COM_DISARM_LAND_S * 1000
            ):
                self._disarm("Disarmed by landing")
                self._heartbeat()

    # -- input ------------------------------------------------------------------------------

    def _add_peer(self, peer: Any, now: float) -> None:
        self.peers[peer] = now
        self.peers.move_to_end(peer)
        while len(self.peers) > MAX_PEERS:
            oldest = next(p for p in self.peers if p != self.pinned_peer)
            del self.peers[oldest]
            self.stats.peers_evicted += 1

    def handle_datagram(self, data: bytes, peer: Any = "peer", now: float | None = None) -> None:
        """Process one received datagram from ``peer``; replies go to :meth:`take_outbox`."""
        now = self._clock() if now is None else now
        self.stats.datagrams_in += 1
        messages = self.codec.parse(data)
        # (message, its handler if it is addressed to us): one look-up each, for the peer
        # rule (:meth:`_route`) and the dispatch (:meth:`_dispatch`) alike
        routed = [(msg, self._route(msg)) for msg in messages]
        if any(handler is not None for _, handler in routed):
            self._add_peer(peer, now)
        self._sender = peer
        for msg, handler in routed:
            try:
                self._dispatch(msg, now, handler)
            except Exception as exc:  # a handler bug must not stop the vehicle
                self.stats.ignored += 1
                self._statustext(d.MAV_SEVERITY_ERROR, f"internal error: {type(exc).__name__}")
        self._flush()

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.config.system_id):
            return False
        return target_component in (None, 0, self.config.component_id)

    def _addressed_to_us(self, msg: Any) -> bool:
        """Whether ``msg`` is for this vehicle: a broadcast (no target, as HEARTBEAT; target
        system 0 or component 0) or its system and component (SET_MODE names no component)."""
        target = getattr(msg, "target_system", None)
        return target is None or self._for_us(target, getattr(msg, "target_component", None))

    def _route(self, msg: Any) -> Any:
        """The handler of ``msg`` if the vehicle handles its type and it is addressed to the
        vehicle, else None. A datagram with a message that has one makes its sender a peer:
        a HEARTBEAT (a GCS announces itself and waits for ours) or any other message the
        vehicle handles, addressed to it. It has passed the codec, so with signing on it was
        signed with the key and is neither a replay nor one of the vehicle's own frames
        reflected."""
        handler = self._handlers.get(msg.get_type())
        return handler if handler is not None and self._addressed_to_us(msg) else None

    def _dispatch(self, msg: Any, now: float, handler: Any) -> None:
        """Hand ``msg`` to its ``handler`` (:meth:`_route`), counting what no handler sees
        (in this one place)."""
        if handler is not None:
            handler(msg, now)
        elif msg.get_type() not in self._handlers:
            self.stats.ignored += 1
        else:
            self.stats.foreign += 1

    # -- handlers (message type -> method: ``_handlers``) ------------------------------------

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        self._heartbeat()

    def _on_command_int(self, msg: Any, now: float) -> None:
        self.stats.commands += 1
        self.stats.commands_unsupported += 1
        self._ack(msg, d.MAV_RESULT_UNSUPPORTED)

    def _on_set_mode(self, msg: Any, now: float) -> None:
        self._set_mode(msg.base_mode, msg.custom_mode, now)
        self._heartbeat()

    def _on_param_request_list(self, msg: Any, now: float) -> None:
        for index in range(len(self.params)):
            self._param_value(index)

    def _on_param_request_read(self, msg: Any, now: float) -> None:
        index = self._param_index(msg.param_id, msg.param_index)
        if index is not None:
            self._param_value(index)

    def _on_param_set(self, msg: Any, now: float) -> None:
        index = self._param_index(msg.param_id, -1)
        if index is not None:
            self._statustext(d.MAV_SEVERITY_WARNING, f"{msg.param_id} is read-only")
            self._param_value(index)

    def _on_mission_request_list(self, msg: Any, now: float) -> None:
        self._emit(
            self.codec.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
            )
        )

    # -- parameters -------------------------------------------------------------------------

    def _param_index(self, name: str, index: int) -> int | None:
        names = list(self.params)
        if 0 <= index < len(names):
            return index
        return names.index(name) if name in names else None

    def _param_value(self, index: int) -> None:
        name = list(self.params)[index]
        self._emit(
            self.codec.mav.param_value_encode(
                name.encode(), self.params[name], d.MAV_PARAM_TYPE_REAL32, len(self.params), index
            )
        )

    # -- commands ---------------------------------------------------------------------------

    def _ack(self, msg: Any, result: int) -> None:
        self._emit(
            self.codec.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _refuse_mode(self, text: str) -> int:
        self.stats.modes_refused += 1
        self._statustext(d.MAV_SEVERITY_WARNING, text)
        return d.MAV_RESULT_TEMPORARILY_REJECTED

    def _enter_mode(self, mode: int, now: float, *, altitude_amsl: float = math.nan) -> int:
        """Switch to ``mode`` (a PX4 ``custom_mode``); the MAV_RESULT this vehicle answers
        (not checked against PX4's Commander): DENIED for a mode it does not fly,
        TEMPORARILY_REJECTED for one it cannot enter now (OFFBOARD without the offboard
        signal, TAKEOFF or LAND disarmed)."""
        if mode not in ml.MODE_NAMES:
            self.stats.modes_refused += 1
            return d.MAV_RESULT_DENIED
        if mode == ml.CUSTOM_MODE_OFFBOARD and not self.offboard_signal(now):
            return self._refuse_mode("offboard refused: no setpoint stream")
        if mode in (ml.CUSTOM_MODE_TAKEOFF, ml.CUSTOM_MODE_LAND) and not self.armed:
            return self._refuse_mode(f"{ml.MODE_NAMES[mode].lower()} refused: disarmed")
        s = self.state
        if mode == ml.CUSTOM_MODE_TAKEOFF:
            # param7 (AMSL) if given, else MIS_TAKEOFF_ALT above home; a takeoff never descends
            alt0 = self.config.home[2]
            height = altitude_amsl - alt0 if math.isfinite(altitude_amsl) else MIS_TAKEOFF_ALT_M
            self.hold = (s.x, s.y, min(s.z, -height), s.yaw)
        elif mode == ml.CUSTOM_MODE_LAND:
            self.hold = (s.x, s.y, 0.0, s.yaw)  # straight down to the ground at home altitude
        elif mode != ml.CUSTOM_MODE_OFFBOARD and mode != self.mode:
            self.hold = (s.x, s.y, s.z, s.yaw)
        if mode != self.mode:
            _LOG.debug("mode %s -> %s", ml.MODE_NAMES[self.mode], ml.MODE_NAMES[mode])
        self.mode = mode
        self.failsafe = False
        return d.MAV_RESULT_ACCEPTED

    def _set_mode(self, base_mode: float, custom_mode: int, now: float) -> int:
        """DO_SET_MODE / SET_MODE: a PX4 ``custom_mode`` when ``base_mode`` has
        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, else PX4's base-mode reading (MANUAL_INPUT and
        GUIDED: POSCTL); the MAV_RESULT."""
        base = int(base_mode) if math.isfinite(base_mode) and 0 <= base_mode <= 255 else -1
        if base < 0:
            return d.MAV_RESULT_DENIED
        if base & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._enter_mode(custom_mode, now)
        wanted = d.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | d.MAV_MODE_FLAG_GUIDED_ENABLED
        if base & wanted == wanted and not base & d.MAV_MODE_FLAG_AUTO_ENABLED:
            return self._enter_mode(ml.CUSTOM_MODE_POSCTL, now)
        self.stats.modes_refused += 1
        return d.MAV_RESULT_DENIED

    def _arm(self, now: float) -> int:
        if self.armed:
            return d.MAV_RESULT_ACCEPTED
        if self.guided and not self.offboard_signal(now):
            return self._refuse_mode("Arming denied: no offboard setpoints")
        self.armed = True
        if self._sender in self.peers:
            self.pinned_peer = self._sender
        s = self.state
        self.hold = (s.x, s.y, s.z, s.yaw)
        self._touchdown_ms = None
        _LOG.debug("armed in %s", ml.MODE_NAMES[self.mode])
        return d.MAV_RESULT_ACCEPTED

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.failsafe = False
        self._touchdown_ms = None
        _LOG.debug(text)
        self._statustext(d.MAV_SEVERITY_INFO, text)
        self._extended_sys_state()

    def _arm_disarm(self, p: Sequence[float], now: float) -> int:
        """COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms (anything else is UNSUPPORTED); a
        disarm in the air is refused (TEMPORARILY_REJECTED, with PX4's text) unless param2 is
        PX4's force code 21196 (:data:`cosim.mavlink.ARM_FORCE`); arming in OFFBOARD needs
        the offboard signal."""
        action = round(p[0]) if math.isfinite(p[0]) else -1
        if action == 1:
            return self._arm(now)
        if action != 0:
            return d.MAV_RESULT_UNSUPPORTED
        if not self.armed:
            return d.MAV_RESULT_ACCEPTED
        forced = math.isfinite(p[1]) and round(p[1]) == ml.ARM_FORCE
        if not forced and self.landed_state != d.MAV_LANDED_STATE_ON_GROUND:
            self.stats.disarms_refused += 1
            self._statustext(d.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return d.MAV_RESULT_TEMPORARILY_REJECTED
        self._disarm("Disarmed by command" + (" (forced)" if forced else ""))
        return d.MAV_RESULT_ACCEPTED

    def _command(self, msg: Any, now: float) -> None:
        self.stats.commands += 1
        cmd = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        if cmd == d.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(msg, self._arm_disarm(p, now))
            self._heartbeat()
        elif cmd == d.MAV_CMD_DO_SET_MODE:
            main, sub = (int(v) if math.isfinite(v) and 0 <= v <= 255 else -1 for v in p[1:3])
            if main < 0 or sub < 0:
                result = d.MAV_RESULT_DENIED
            else:
                result = self._set_mode(p[0], ml.px4_custom_mode(main, sub), now)
            self._ack(msg, result)
            self._heartbeat()
        elif cmd == d.MAV_CMD_NAV_TAKEOFF:  # param7: altitude AMSL [m], NaN: MIS_TAKEOFF_ALT
            self._ack(msg, self._enter_mode(ml.CUSTOM_MODE_TAKEOFF, now, altitude_amsl=p[6]))
            self._heartbeat()
        elif cmd == d.MAV_CMD_NAV_LAND:  # lands where it is (params 5-7 are not used)
            self._ack(msg, self._enter_mode(ml.CUSTOM_MODE_LAND, now))
            self._heartbeat()
        elif cmd in (d.MAV_CMD_REQUEST_MESSAGE, d.MAV_CMD_GET_HOME_POSITION):
            wanted = int(p[0]) if math.isfinite(p[0]) else -1
            if cmd == d.MAV_CMD_GET_HOME_POSITION:
                wanted = d.MAVLINK_MSG_ID_HOME_POSITION
            send = self._requestable.get(wanted)
            if wanted == d.MAVLINK_MSG_ID_MESSAGE_INTERVAL and cmd == d.MAV_CMD_REQUEST_MESSAGE:
                # param2: the message whose interval is asked (GET_MESSAGE_INTERVAL's
                # replacement in common.xml since 2022)
                self._ack(msg, d.MAV_RESULT_ACCEPTED)
                self._message_interval(p[1])
            elif send is not None or wanted in _BUNDLE_IDS:
                self._ack(msg, d.MAV_RESULT_ACCEPTED)
                (send or self._bundle)()
            else:
                self._ack(msg, d.MAV_RESULT_DENIED)
        elif cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(msg, self._set_message_interval(p[0], p[1]))
        elif cmd == d.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._ack(msg, d.MAV_RESULT_ACCEPTED)
            self._message_interval(p[0])
        elif cmd == d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, d.MAV_RESULT_ACCEPTED)
            self._autopilot_version()
        elif cmd == ml.MAV_CMD_SIM_RESET:
            if self.armed:
                self._ack(msg, d.MAV_RESULT_TEMPORARILY_REJECTED)
                self._statustext(d.MAV_SEVERITY_WARNING, "reset refused: disarm first")
                return
            pose = [
                default if not math.isfinite(v) else float(v)
                for v, default in zip(p[:4], self.config.start, strict=True)
            ]
            if any(abs(v) > MAX_COORDINATE_M for v in pose[:3]):
                self._ack(msg, d.MAV_RESULT_DENIED)
                return
            self._reset_state(pose)
            self._ack(msg, d.MAV_RESULT_ACCEPTED)
            self._heartbeat()  # a fresh boot: HOLD, disarmed
            self._bundle()
        else:
            self.stats.commands_unsupported += 1
            self._ack(msg, d.MAV_RESULT_UNSUPPORTED)

    def _autopilot_version(self) -> None:
        caps = (
            d.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        )
        self._emit(
            self.codec.mav.autopilot_version_encode(
                caps, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
            )
        )

    # -- setpoints --------------------------------------------------------------------------

    def _refuse(self, reason: str, now: float, prefix: str = ml.TEXT_SETPOINT_REFUSED) -> None:
        # In realtime a stream of refused setpoints would flood the link: one text a second.
        if self.config.lockstep or now - self._last_refusal_text >= 1.0:
            self._last_refusal_text = now
            self._statustext(d.MAV_SEVERITY_WARNING, prefix + reason)

    def _setpoint(self, msg: Any, now: float) -> None:
        cfg = self.config
        identity = self._setpoint_identity(msg)
        if cfg.lockstep and self._last_step is not None and identity == self._last_step[0]:
            # A resend of the previous step's setpoint: its reply was lost; send that reply
            # again, signed afresh (the original bytes would be rejected as a replay).
            self.stats.setpoints_duplicate += 1
            for reply in self._last_step[1]:
                self._emit(reply)
            return
        reason = None
        if msg.coordinate_frame != d.MAV_FRAME_LOCAL_NED:
            reason = f"frame {msg.coordinate_frame}, not LOCAL_NED (1)"
        elif msg.type_mask not in ml.SETPOINT_TYPE_MASKS:
            reason = f"type_mask {msg.type_mask} is not 3576 or 2552"
        elif not (  # NaN fails every comparison
            abs(msg.x) <= MAX_COORDINATE_M
            and abs(msg.y) <= MAX_COORDINATE_M
            and abs(msg.z) <= MAX_COORDINATE_M
            and math.isfinite(msg.yaw)
        ):
            reason = "position not finite or > 100 km"
        if reason is not None:
            self.stats.setpoints_refused += 1
            self._refuse(reason, now)
            return
        if cfg.lockstep and msg.time_boot_ms != (self.sim_ms & 0xFFFFFFFF):
            self.stats.setpoints_out_of_sequence += 1
            self._refuse(
                f"t={msg.time_boot_ms}, want {self.sim_ms}",
                now,
                ml.TEXT_OUT_OF_SEQUENCE,
            )
            return
        yaw = msg.yaw if msg.type_mask == ml.TYPE_MASK_POSITION_YAW else self.setpoint[3]
        self.setpoint = (float(msg.x), float(msg.y), float(msg.z), float(yaw))
        self.stats.setpoints_accepted += 1
        self._last_setpoint_t = self._time_s(now)
        if not cfg.lockstep:
            return
        if not (self.armed and self.guided):
            # PX4's proof of life: kept, not flown, and in lockstep time does not move
            state = "not armed" if not self.armed else f"mode {ml.MODE_NAMES[self.mode]}"
            self._statustext(d.MAV_SEVERITY_INFO, ml.TEXT_NOT_FLOWN + state)
            return
        self._flush()  # anything queued before the step travels on its own
        self._advance()
        self._last_step = (identity, list(self._pending_messages))
        self._flush()

    @staticmethod
    def _setpoint_identity(msg: Any) -> tuple[Any, ...]:
        """What makes a setpoint a repeat of another: time, sender (signing link too), content."""
        buf = msg.get_msgbuf()
        link_id = buf[-13] if len(buf) > 13 and buf[2] & d.MAVLINK_IFLAG_SIGNED else None
        return (
            msg.time_boot_ms, msg.get_srcSystem(), msg.get_srcComponent(), link_id,
            msg.type_mask, msg.coordinate_frame, msg.x, msg.y, msg.z, msg.yaw,
        )  # fmt: skip

    # -- realtime ---------------------------------------------------------------------------

    def tick(self, now: float | None = None) -> float:
        """Realtime mode: advance to wall-clock ``now``; returns the time of the next tick.

        At most 10 periods are caught up per call; beyond that the simulation slips (the
        wall clock is re-aligned) rather than running in a burst. A no-op in lockstep.
        """
        now = self._clock() if now is None else now
        cfg = self.config
        if cfg.lockstep:
            return math.inf
        self._check_failsafe(now)
        due = math.floor((now - self._boot) / cfg.period_s)
        behind = due - self.n_steps
        if behind > 10:
            self._boot += (behind - 10) * cfg.period_s
            due = self.n_steps + 10
        while self.n_steps < due:
            self._advance()
        self._flush()
        return self._boot + (self.n_steps + 1) * cfg.period_s

    def _check_failsafe(self, now: float) -> None:
        """Offboard loss: armed in OFFBOARD without the offboard signal (no setpoint for
        COM_OF_LOSS_T = ``failsafe_timeout_s``, :meth:`offboard_signal`), the vehicle
        switches to the COM_OBL_RC_ACT mode (HOLD at the current position), counts the
        event, says so in a STATUSTEXT and the log, and reports MAV_STATE_CRITICAL until the
        next accepted mode switch. Setpoints arriving again do not re-enter OFFBOARD: the
        companion switches back, as on PX4."""
        if not (self.armed and self.guided) or self.offboard_signal(now):
            return
        timeout = self.config.failsafe_timeout_s
        s = self.state
        self.mode = ml.CUSTOM_MODE_HOLD
        self.hold = (s.x, s.y, s.z, s.yaw)
        self.failsafe = True
        self.stats.failsafe_events += 1
        text = f"offboard lost: no setpoint for {timeout:g} s, HOLD"
        _LOG.warning("failsafe %d: %s", self.stats.failsafe_events, text)
        self._statustext(d.MAV_SEVERITY_CRITICAL, text)
        self._heartbeat()
        self._sys_status()

    def close(self) -> None:
        self.dynamics.close()
