"""memcosim's one adapter to pymavlink: MAVLink 2, signing, datagram codec, tlogs, addresses.

Every other module reaches pymavlink only through this one. It sets ``MAVLINK20=1`` in the
environment *before* importing pymavlink (pymavlink's ``mavutil`` picks its wire protocol from
that variable at import time) and encodes and decodes with the MAVLink 2 ``common`` dialect
explicitly, so no other pymavlink global matters.

What it wraps:

* :data:`dialect` — the ``pymavlink.dialects.v20.common`` module (message classes, enums);
  use it for constants such as ``dialect.MAV_CMD_COMPONENT_ARM_DISARM``.
* :class:`Codec` — one endpoint's encoder/decoder: :meth:`Codec.pack` encodes (and signs) a
  message to bytes; :meth:`Codec.parse` decodes one UDP datagram into messages, never
  raising: malformed bytes, unknown message ids, unsigned and wrongly signed messages, and
  frames carrying the endpoint's own system/component id (its own frames reflected back)
  are dropped and counted (:class:`CodecCounters`). Each datagram is parsed on its own, so a
  truncated datagram cannot corrupt the next one: :func:`split_frames` cuts it into frames
  by their length fields, as pymavlink's robust parser does but without its byte-at-a-time
  buffer. Each MAVLink 2 frame of a known message id is decoded as pymavlink's
  ``MAVLink.decode`` decodes it — length, CRC (with the type's CRC extra), signature and
  signing counters, payload (zero-extended, fields in declaration order, strings stripped),
  the same message object with the same header, buffer and signature attributes — from
  per-type tables built once from pymavlink's message classes (:class:`_Layout`) instead of
  re-deriving them for every frame; MAVLink 1 frames and unknown ids go to pymavlink's
  decode itself. :meth:`Codec.pack` frames (header, CRC, signature) from the same tables,
  byte for byte as pymavlink's ``MAVLink.send``.
* :class:`TlogWriter` and :func:`read_tlog` — telemetry logs in the ``.tlog`` format of
  MAVProxy/QGroundControl: per message an 8-byte big-endian timestamp in microseconds since
  the Unix epoch, then the raw message bytes (signature included). pymavlink's own
  ``setup_logfile`` writes nothing for UDP links, hence this writer.
* :func:`parse_address` — ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` connection strings.
* :data:`mavutil` — pymavlink's ``mavutil``, already switched to MAVLink 2, for code that
  wants a standard pymavlink connection (tests use it as a stand-in GCS).
* The constants shared by :mod:`cosim.vehicle` and :mod:`cosim.link` (custom modes, the
  position-only type mask, the simulation-reset command, telemetry names, status texts).

Signing follows the MAVLink 2 message-signing specification as pymavlink implements it
(SHA-256 over key + message, 48-bit signature, 10 µs timestamps since 2015-01-01, one
timestamp stream per (link id, system, component)), with one correction: pymavlink records a
stream's timestamp *before* checking the signature, so a single forged packet with a large
timestamp would make every later genuine packet look like a replay. :class:`Codec` checks
the signature first and only then advances the stream timestamp. Outgoing timestamps never
fall behind the wall clock.
"""

from __future__ import annotations

import hashlib
import operator
import os

os.environ["MAVLINK20"] = "1"

import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as dialect

if not mavutil.mavlink.__name__.startswith("pymavlink.dialects.v20."):
    # mavutil was imported before this module, without MAVLINK20: switch it to MAVLink 2.
    mavutil.set_dialect(mavutil.current_dialect)

__all__ = [
    "ARM_FORCE",
    "CUSTOM_MODE_GUIDED",
    "CUSTOM_MODE_HOLD",
    "CUSTOM_MODE_LAND",
    "CUSTOM_MODE_OFFBOARD",
    "CUSTOM_MODE_POSCTL",
    "CUSTOM_MODE_TAKEOFF",
    "ENERGY_NAME",
    "MAV_CMD_SIM_RESET",
    "MODE_NAMES",
    "POWER_NAME",
    "SETPOINT_TYPE_MASKS",
    "TYPE_MASK_POSITION",
    "TYPE_MASK_POSITION_YAW",
    "Codec",
    "CodecCounters",
    "TlogWriter",
    "base_mode_flags",
    "dialect",
    "mavutil",
    "parse_address",
    "px4_custom_mode",
    "read_tlog",
    "split_frames",
]

#: PX4's main and sub modes (``px4_custom_mode.h``; pymavlink's ``mavutil.px4_map``).
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_SUB_MODE_AUTO_TAKEOFF = 2
PX4_SUB_MODE_AUTO_LOITER = 3
PX4_SUB_MODE_AUTO_LAND = 6


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT/SET_MODE ``custom_mode`` in PX4's encoding: main mode in bits 16-23, sub mode
    in bits 24-31 (DO_SET_MODE carries them apart, as param2 and param3)."""
    return (sub_mode & 0xFF) << 24 | (main_mode & 0xFF) << 16


#: The PX4 modes the memcosim vehicle flies (it advertises MAV_AUTOPILOT_PX4). POSCTL and
#: HOLD (AUTO.LOITER) hold the position (no RC: POSCTL's sticks are centred); TAKEOFF climbs
#: to the takeoff altitude, then holds; LAND descends to the ground and disarms; OFFBOARD
#: flies the companion's setpoints. GUIDED is this code's older name for OFFBOARD.
CUSTOM_MODE_POSCTL = px4_custom_mode(PX4_MAIN_MODE_POSCTL)
CUSTOM_MODE_HOLD = px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER)
CUSTOM_MODE_TAKEOFF = px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_TAKEOFF)
CUSTOM_MODE_LAND = px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND)
CUSTOM_MODE_GUIDED = CUSTOM_MODE_OFFBOARD = px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
#: Mode names as pymavlink (``mavutil.mode_string_v10``) and MAVProxy show them.
MODE_NAMES = {
    CUSTOM_MODE_POSCTL: "POSCTL",
    CUSTOM_MODE_HOLD: "LOITER",
    CUSTOM_MODE_TAKEOFF: "TAKEOFF",
    CUSTOM_MODE_LAND: "LAND",
    CUSTOM_MODE_OFFBOARD: "OFFBOARD",
}
_AUTO_FLAGS = (
    dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | dialect.MAV_MODE_FLAG_AUTO_ENABLED
    | dialect.MAV_MODE_FLAG_GUIDED_ENABLED
    | dialect.MAV_MODE_FLAG_STABILIZE_ENABLED
)
_MANUAL_FLAGS = (
    dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | dialect.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | dialect.MAV_MODE_FLAG_STABILIZE_ENABLED
)
_MODE_FLAGS = {mode: _AUTO_FLAGS for mode in MODE_NAMES} | {CUSTOM_MODE_POSCTL: _MANUAL_FLAGS}


def base_mode_flags(custom_mode: int, armed: bool) -> int:
    """HEARTBEAT ``base_mode`` for a mode, as pymavlink's ``px4_map`` gives each PX4 mode
    (custom mode, stabilize, and manual input for POSCTL or auto + guided for the auto and
    offboard modes), plus MAV_MODE_FLAG_SAFETY_ARMED when armed."""
    flags = _MODE_FLAGS.get(custom_mode, dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return flags | (dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


#: COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4's magic number, as
#: MAVLink's ``MAV_CMD_COMPONENT_ARM_DISARM`` documents it).
ARM_FORCE = 21196

#: SET_POSITION_TARGET_LOCAL_NED type masks the vehicle accepts: position only (velocity,
#: acceleration, yaw and yaw rate ignored) and position + yaw.
TYPE_MASK_POSITION = 3576
TYPE_MASK_POSITION_YAW = 2552
SETPOINT_TYPE_MASKS = (TYPE_MASK_POSITION, TYPE_MASK_POSITION_YAW)

#: COMMAND_LONG that resets the simulation (MAV_CMD_USER_1): params 1-4 = x, y, z (NED, m),
#: yaw (rad) of the new start pose (NaN: the configured start); accepted only when disarmed.
MAV_CMD_SIM_RESET = dialect.MAV_CMD_USER_1

#: NAMED_VALUE_FLOAT names of the propulsion power (W) and energy since reset (J).
POWER_NAME = "motion_P"
ENERGY_NAME = "motion_E"

#: STATUSTEXT prefixes by which the vehicle tells a companion why a setpoint did nothing.
TEXT_SETPOINT_REFUSED = "setpoint refused: "
TEXT_OUT_OF_SEQUENCE = "out of sequence: "
#: STATUSTEXT prefix of a lockstep setpoint that was received (PX4's offboard "proof of
#: life") but not flown, because the vehicle is disarmed or not in OFFBOARD.
TEXT_NOT_FLOWN = "setpoint not flown: "

SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch
_NEW_STREAM_WINDOW = 6000 * 1000  # a new stream may lag our timestamp by 60 s (10 µs units)


#: MAVLink 2 header: magic, length, incompat flags, compat flags, seq, system, component,
#: message id (low 16 bits, high 8 bits).
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_U16 = struct.Struct("<H")
_SIGN_STAMP = struct.Struct("<BQ")  # link id, then the 48-bit timestamp (first 7 bytes used)
# The dialect's constants and classes the codec uses on every frame, bound once.
_MARKER_V2 = dialect.PROTOCOL_MARKER_V2
_IFLAG_SIGNED = dialect.MAVLINK_IFLAG_SIGNED
_HEADER_LEN_V2 = dialect.HEADER_LEN_V2
_SIGNATURE_LEN = dialect.MAVLINK_SIGNATURE_BLOCK_LEN
_MAVError = dialect.MAVError
_Header = dialect.MAVLink_header


_MCRF4XX = getattr(dialect, "mcrf4xx", None)  # fastcrc's, when pymavlink found fastcrc


def x25_crc(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum, initial 0xFFFF) of ``data``, by fastcrc's C
    implementation when pymavlink found it, else by pymavlink's own."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(data, 0xFFFF))
    return int(dialect.x25crc(data).crc)


class _Layout:
    """How one message type travels, from its pymavlink class: the payload's struct, its CRC
    extra, and the mapping between the wire order (fields sorted by size, arrays as runs of
    struct items) and the declaration order the message's constructor takes.

    ``values(items)`` turns the struct items of a payload into the constructor's arguments
    (as pymavlink's ``decode``: arrays as lists, char arrays as bytes with trailing NULs
    stripped); ``items(msg)`` turns a message into the struct items of its payload (as the
    generated ``pack`` methods: arrays expanded element by element).
    """

    __slots__ = ("cls", "crc_extra", "items", "size", "unpacker", "values")

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpacker: struct.Struct = cls.unpacker
        self.size = cls.unpacker.size
        orders, lengths = list(cls.orders), list(cls.lengths)
        # declaration-order field i is wire field orders[i], whose first struct item is at
        # the sum of the lengths before it (a char array is one item, length 1)
        spans = [(sum(lengths[:o]), lengths[o]) for o in orders]
        strings = [i for i, t in enumerate(cls.fieldtypes) if t == "char"]
        if all(length == 1 for length in lengths):
            pick = operator.itemgetter(*(tip for tip, _ in spans))
            arrays = False
        else:
            arrays = True

        def values(items: tuple[Any, ...]) -> list[Any]:
            out: list[Any] = (
                [items[tip] if n == 1 else list(items[tip : tip + n]) for tip, n in spans]
                if arrays
                else list(pick(items) if len(spans) > 1 else (pick(items),))
            )
            for i in strings:
                out[i] = out[i].rstrip(b"\x00")
            return out

        self.values: Callable[[tuple[Any, ...]], list[Any]] = values
        # The generated pack methods read a char field's bytes from ``_<name>_raw`` where
        # the constructor keeps them beside the decoded text (older ones: the field itself).
        blank = cls(*values(self.unpacker.unpack(bytes(self.size))))
        wire = operator.attrgetter(
            *(
                f"_{name}_raw" if hasattr(blank, f"_{name}_raw") else name
                for name in cls.ordered_fieldnames
            )
        )
        expand = [n > 1 for n in lengths]

        def items(msg: Any) -> tuple[Any, ...]:
            got: tuple[Any, ...] = wire(msg) if len(lengths) > 1 else (wire(msg),)
            if not arrays:
                return got
            out: list[Any] = []
            for value, many in zip(got, expand, strict=True):
                if many:
                    out.extend(value)
                else:
                    out.append(value)
            return tuple(out)

        self.items: Callable[[Any], tuple[Any, ...]] = items


_LAYOUTS: dict[int, _Layout | None] = {}


def _layout(msg_id: int) -> _Layout | None:
    """The :class:`_Layout` of a message id of the dialect (None: an id it does not know)."""
    try:
        return _LAYOUTS[msg_id]
    except KeyError:
        cls = dialect.mavlink_map.get(msg_id)
        layout = _LAYOUTS[msg_id] = None if cls is None else _Layout(cls)
        return layout


def signing_timestamp_now() -> int:
    """The current MAVLink signing timestamp (10 µs units since 2015-01-01)."""
    return int((max(time.time(), SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)


class _Sink:
    """The file pymavlink's ``MAVLink.send`` writes to: keeps the last packed message."""

    __slots__ = ("data",)

    def __init__(self) -> None:
        self.data = b""

    def write(self, data: bytes) -> None:
        self.data = bytes(data)


class _MAVLink(dialect.MAVLink):
    """pymavlink's MAVLink with the signature checked before the stream timestamp moves."""

    def check_signature(self, msgbuf: bytes | bytearray, srcSystem: int, srcComponent: int) -> bool:
        return _check_signature(self.signing, msgbuf, srcSystem, srcComponent)


def _check_signature(signing: Any, msgbuf: bytes | bytearray, system: int, component: int) -> bool:
    """Whether a signed frame's signature (the first 6 bytes of SHA-256(key + frame up to
    them)) is right and its timestamp new for its stream (link id, system, component); only
    then the stream's timestamp, and the endpoint's, move up to it."""
    key = signing.secret_key
    if key is None or len(msgbuf) < 13:
        return False
    if hashlib.sha256(key + msgbuf[:-6]).digest()[:6] != msgbuf[-6:]:
        return False
    timestamp = int.from_bytes(msgbuf[-12:-6], "little")
    stream = (msgbuf[-13], system, component)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False  # replayed or reordered
    elif timestamp + _NEW_STREAM_WINDOW < signing.timestamp:
        return False  # a new stream starting more than a minute in the past
    signing.stream_timestamps[stream] = timestamp
    if timestamp > signing.timestamp:
        signing.timestamp = timestamp
    return True


@dataclass
class CodecCounters:
    """What :meth:`Codec.parse` dropped, and how much it accepted."""

    datagrams: int = 0
    accepted: int = 0
    accepted_unsigned: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    reflected: int = 0
    malformed: int = 0
    unknown: int = 0

    @property
    def rejected(self) -> int:
        """Messages rejected by the signature check (unsigned or wrongly signed)."""
        return self.rejected_unsigned + self.rejected_bad_signature

    def as_dict(self) -> dict[str, int]:
        return {**asdict(self), "rejected": self.rejected}


class Codec:
    """Encode and decode MAVLink 2 for one endpoint (system id, component id, signing key).

    ``key`` is the 32-byte signing key or ``None`` for no signing. With a key, outgoing
    messages are signed with ``link_id`` and incoming messages must carry a valid signature,
    unless ``accept_unsigned`` (then unsigned ones are accepted and counted; wrongly signed
    ones are still rejected). A frame whose header names this endpoint's own system *and*
    component id is dropped unread and counted as ``reflected`` (as ArduPilot's router
    ignores its own id): it is one of our own frames sent back to us, validly signed
    by us, and must not pass for a peer's.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        key: bytes | None,
        *,
        link_id: int = 0,
        accept_unsigned: bool = False,
    ) -> None:
        if key is not None and len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        if not (0 <= link_id <= 255):
            raise ValueError(f"signing link id must be in 0..255, got {link_id}")
        self._sink = _Sink()
        self.mav = _MAVLink(self._sink, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._own_id = (system_id, component_id)
        self.signed = key is not None
        self.accept_unsigned = accept_unsigned
        self._frame_signed = False  # whether the frame being decoded carries a signature
        if key is not None:
            signing = self.mav.signing
            signing.secret_key = bytes(key)
            signing.sign_outgoing = True
            signing.link_id = link_id
            signing.timestamp = signing_timestamp_now()
            signing.allow_unsigned_callback = self._allow_unsigned
        self.counters = CodecCounters()

    def _allow_unsigned(self, _mav: Any, _msg_id: int) -> bool:
        # pymavlink asks this both for an unsigned frame and for a signed one whose signature
        # failed: only the first may pass.
        return self.accept_unsigned and not self._frame_signed

    # -- encoding ---------------------------------------------------------------------------

    def pack(self, msg: Any) -> bytes:
        """Encode (and sign) ``msg``, an object from ``codec.mav.<name>_encode(...)``.

        The bytes of pymavlink's ``MAVLink.send`` (MAVLink 2): header with this endpoint's
        sequence number and ids, the payload with its trailing zeros stripped, the CRC over
        header and payload plus the type's CRC extra, and with signing the link id, the
        48-bit timestamp and the first 6 bytes of SHA-256(key + frame); the message's own
        header, payload, CRC and buffer attributes are set as pymavlink sets them.
        """
        mav = self.mav
        msg_id = msg._header.msgId  # not msg.id: a field of that name shadows it (STATUSTEXT)
        layout = _layout(msg_id)
        if layout is None:  # not a message of this dialect: let pymavlink say so
            mav.send(msg)
            return self._sink.data
        payload = layout.unpacker.pack(*layout.items(msg))
        payload = payload.rstrip(b"\x00") or payload[:1]
        signing = mav.signing
        sign = bool(signing.sign_outgoing)
        flags = _IFLAG_SIGNED if sign else 0
        seq, system, component = mav.seq, mav.srcSystem, mav.srcComponent
        frame = (
            _V2_HEADER.pack(
                _MARKER_V2, len(payload), flags, 0, seq, system, component,
                msg_id & 0xFFFF, msg_id >> 16,
            )
            + payload
        )  # fmt: skip
        crc = x25_crc(frame[1:] + layout.crc_extra)
        frame += _U16.pack(crc)
        if sign:
            now = signing_timestamp_now()
            if now > signing.timestamp:
                signing.timestamp = now
            frame += _SIGN_STAMP.pack(signing.link_id, signing.timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp += 1
        msg._header = _Header(msg_id, flags, 0, len(payload), seq, system, component)
        msg._payload = payload
        msg._crc = crc
        msg._msgbuf = bytearray(frame)
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return frame

    # -- decoding ---------------------------------------------------------------------------

    def parse(self, datagram: bytes) -> list[Any]:
        """The valid messages in one datagram (everything else is counted and dropped)."""
        counters = self.counters
        counters.datagrams += 1
        signing = self.mav.signing
        bad0, reject0, unsigned0 = (
            signing.badsig_count,
            signing.reject_count,
            signing.unsigned_count,
        )
        accepted = []
        for frame in split_frames(datagram):
            msg = self._decode(frame)
            if msg is not None:
                accepted.append(msg)
        d_bad = signing.badsig_count - bad0
        d_reject = signing.reject_count - reject0
        counters.rejected_bad_signature += d_bad
        counters.rejected_unsigned += max(0, d_reject - d_bad)
        counters.accepted_unsigned += signing.unsigned_count - unsigned0
        counters.accepted += len(accepted)
        return accepted

    def _decode(self, frame: bytes | None) -> Any:
        """One frame decoded (CRC, signature, payload: :meth:`_decode_v2`, or pymavlink for
        MAVLink 1 and unknown ids), or None, counted."""
        counters = self.counters
        if frame is None:
            counters.malformed += 1
            return None
        v2 = frame[0] == _MARKER_V2
        source = (frame[5], frame[6]) if v2 else (frame[3], frame[4])
        if source == self._own_id:
            counters.reflected += 1
            return None
        try:
            if v2:
                if frame[2] & ~_IFLAG_SIGNED:
                    raise _MAVError(f"invalid incompat_flags 0x{frame[2]:x}")
                self._frame_signed = bool(frame[2] & _IFLAG_SIGNED)
                layout = (
                    _layout(frame[7] | frame[8] << 8 | frame[9] << 16) if len(frame) >= 12 else None
                )
                if layout is not None:
                    return self._decode_v2(frame, layout)
            else:
                self._frame_signed = False
            msg = self.mav.decode(bytearray(frame))  # MAVLink 1, an unknown id: pymavlink
        except _MAVError as exc:
            if "signature" not in str(exc.message).lower():  # signatures: counted by signing
                counters.malformed += 1
            return None
        except Exception:  # pymavlink raised something else on hostile bytes: drop the frame
            counters.malformed += 1
            return None
        if msg.get_type().startswith("UNKNOWN_"):
            counters.unknown += 1
            return None
        return msg

    def _decode_v2(self, frame: bytes, layout: _Layout) -> Any:
        """pymavlink's ``MAVLink.decode`` of a MAVLink 2 frame whose message id has
        ``layout``: the same checks in the same order (length, CRC, signature with its
        counters and the unsigned callback), the same errors (:class:`dialect.MAVError`) and
        the same message object, from the precomputed tables."""
        (_, mlen, incompat, compat, seq, system, component, id_low, id_high) = (
            _V2_HEADER.unpack_from(frame)
        )
        msg_id = id_low | id_high << 16
        signed = incompat & _IFLAG_SIGNED
        end = _HEADER_LEN_V2 + mlen
        if end + 2 + (_SIGNATURE_LEN if signed else 0) != len(frame):
            raise _MAVError(f"invalid MAVLink message length, msgId={msg_id}")
        crc = frame[end] | frame[end + 1] << 8
        if x25_crc(frame[1:end] + layout.crc_extra) != crc and not dialect.MAVLINK_IGNORE_CRC:
            raise _MAVError(f"invalid MAVLink CRC in msgID {msg_id}")
        mav = self.mav
        signing = mav.signing
        sig_ok = False
        if signed:
            signing.sig_count += 1
        if signing.secret_key is not None:
            accept = False
            if signed:
                sig_ok = accept = mav.check_signature(frame, system, component)
                if sig_ok:
                    signing.goodsig_count += 1
                else:
                    signing.badsig_count += 1
            if not accept and signing.allow_unsigned_callback is not None:
                accept = signing.allow_unsigned_callback(mav, msg_id)
                if accept:
                    signing.unsigned_count += 1
                else:
                    signing.reject_count += 1
            if not accept:
                raise _MAVError("Invalid signature")
        size = layout.size
        payload = frame[_HEADER_LEN_V2:end]
        if mlen < size:  # MAVLink 2 strips trailing zeros: put them back
            payload += bytes(size - mlen)
        try:
            msg = layout.cls(*layout.values(layout.unpacker.unpack_from(payload)))
        except Exception as exc:
            raise _MAVError(f"Unable to instantiate MAVLink message: {exc}") from None
        msg._signed = sig_ok
        if sig_ok:
            msg._link_id = frame[-13]
        msgbuf = bytearray(frame)
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:end]  # sic: pymavlink's offset (the v1 header's length)
        msg._crc = crc
        msg._header = _Header(msg_id, incompat, compat, mlen, seq, system, component)
        return msg


def split_frames(datagram: bytes) -> list[bytes | None]:
    """The MAVLink 1/2 frames of a datagram, by their length fields, in order; ``None`` for each
    run of bytes that cannot start a frame and for a truncated frame at the end.

    The framing of pymavlink's robust parser (``parse_buffer``) without its byte-at-a-time
    buffer: a frame starts at a protocol marker (0xFE v1, 0xFD v2) and is header + payload
    length + 2 CRC bytes (+ 13 signature bytes when a v2 frame's incompat flags say signed).
    Garbage runs to the next marker; a frame that fails to decode is skipped whole.
    """
    v1, v2 = dialect.PROTOCOL_MARKER_V1, dialect.PROTOCOL_MARKER_V2
    frames: list[bytes | None] = []
    i, n = 0, len(datagram)
    while i < n:
        magic = datagram[i]
        if magic != v1 and magic != v2:
            i += 1
            while i < n and datagram[i] != v1 and datagram[i] != v2:
                i += 1
            frames.append(None)
            continue
        if n - i < 3:
            frames.append(None)
            break
        if magic == v2:
            size = dialect.HEADER_LEN_V2 + datagram[i + 1] + 2
            if datagram[i + 2] & dialect.MAVLINK_IFLAG_SIGNED:
                size += dialect.MAVLINK_SIGNATURE_BLOCK_LEN
        else:
            size = dialect.HEADER_LEN_V1 + datagram[i + 1] + 2
        if i + size > n:
            frames.append(None)
            break
        frames.append(datagram[i : i + size])
        i += size
    return frames


# -- tlogs -----------------------------------------------------------------------------------

_TLOG_STAMP = struct.Struct(">Q")


def now_us() -> int:
    """Wall-clock microseconds since the Unix epoch (the tlog timestamp)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Append MAVLink messages to a ``.tlog`` file (8-byte big-endian µs timestamp + bytes)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._file: IO[bytes] | None = self.path.open("wb")
        self.records = 0

    def write(self, message_bytes: bytes, timestamp_us: int | None = None) -> None:
        self.write_all((message_bytes,), timestamp_us)

    def write_all(self, messages: Sequence[bytes], timestamp_us: int | None = None) -> None:
        """Append ``messages`` (each one message's bytes) with one timestamp (default: now),
        as the messages of one datagram arrive together."""
        file = self._file
        if file is None:
            return
        stamp = _TLOG_STAMP.pack(now_us() if timestamp_us is None else int(timestamp_us))
        for message in messages:
            file.write(stamp)
            file.write(message)
        self.records += len(messages)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_tlog(path: str | os.PathLike[str]) -> list[Any]:
    """Every message in a ``.tlog``, read back with ``pymavlink.mavutil.mavlink_connection``.

    Each message has ``._timestamp`` (seconds since the epoch) from its record.
    """
    connection = mavutil.mavlink_connection(str(path))
    messages = []
    try:
        while True:
            msg = connection.recv_msg()
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                messages.append(msg)
    finally:
        connection.close()
    return messages


# -- addresses -------------------------------------------------------------------------------


def parse_address(text: str, default_mode: str = "udpout") -> tuple[str, str, int]:
    """``"udpin:HOST:PORT"`` / ``"udpout:HOST:PORT"`` / ``"HOST:PORT"`` → (mode, host, port).

    Raises ``ValueError`` naming the problem.
    """
    parts = text.split(":")
    if len(parts) == 2:
        parts = [default_mode, *parts]
    if len(parts) != 3 or parts[0] not in ("udpin", "udpout", "udp"):
        raise ValueError(f"address {text!r} must look like udpin:HOST:PORT or udpout:HOST:PORT")
    mode, host, port_text = parts
    if mode == "udp":
        mode = "udpin"
    if not host:
        raise ValueError(f"address {text!r} has no host")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"address {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"address {text!r}: port must be in 0..65535")
    return mode, host, port
