"""The datagram codec: Codec.parse against pymavlink's own robust parser on hostile input."""

from __future__ import annotations

import random
import secrets
from typing import Any

from cosim import mavlink as ml

d = ml.dialect


def reference_parse(codec: ml.Codec, datagram: bytes) -> tuple[list[bytes], int, int]:
    """pymavlink's ``parse_buffer`` on one datagram, from a fresh parser state: (accepted
    frames, malformed count, unknown count), counted as ``Codec`` documents."""
    mav = codec.mav

    def fresh_parser() -> None:
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length, mav.have_prefix_error = d.HEADER_LEN_V1 + 2, False

    fresh_parser()
    messages = mav.parse_buffer(bytes(datagram)) or []
    leftover = mav.buf_len()
    fresh_parser()
    bad = [m for m in messages if m.get_type() == "BAD_DATA"]
    malformed = sum("signature" not in str(m.reason).lower() for m in bad) + (leftover > 0)
    unknown = sum(m.get_type().startswith("UNKNOWN_") for m in messages)
    accepted = [
        bytes(m.get_msgbuf())
        for m in messages
        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_")
    ]
    return accepted, malformed, unknown


def sample_messages(codec: ml.Codec) -> list[Any]:
    mav = codec.mav
    return [
        mav.heartbeat_encode(6, 8, 0, 0, 4),
        mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 3576, 1.0, 2.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.statustext_encode(4, b"hello"),
        mav.local_position_ned_encode(1000, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3),
    ]


def hostile_datagrams(key: bytes, count: int, seed: int) -> list[bytes]:
    """Signed, wrongly signed, unsigned and MAVLink 1 frames, alone and concatenated, with
    bit flips, truncations, garbage around them and unknown message ids."""
    rng = random.Random(seed)
    signed = ml.Codec(255, 190, key, link_id=2)
    forged = ml.Codec(255, 190, secrets.token_bytes(32), link_id=3)
    unsigned = ml.Codec(254, 190, None)

    def frame() -> bytes:
        kind = rng.randrange(5)
        if kind == 3:  # MAVLink 1
            msg = rng.choice(sample_messages(unsigned))
            return bytes(msg.pack(unsigned.mav, force_mavlink1=True))
        if kind == 4:  # a v2 frame with an unknown message id (CRC unverifiable)
            return bytes([0xFD, 2, 0, 0, 0, 9, 9, 0xEE, 0xEE, 0x00, 1, 2, 3, 4])
        codec = (signed, forged, unsigned)[kind]
        return codec.pack(rng.choice(sample_messages(codec)))

    out = []
    for _ in range(count):
        data = bytearray(b"".join(frame() for _ in range(rng.randint(1, 4))))
        for _ in range(rng.choice((0, 0, 1, 2))):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        if rng.random() < 0.2:
            data = data[: rng.randint(0, len(data))]
        if rng.random() < 0.2:
            data = bytearray(rng.randbytes(rng.randint(0, 5))) + data + rng.randbytes(3)
        if rng.random() < 0.05:
            data = bytearray(rng.randbytes(rng.randint(0, 300)))
        out.append(bytes(data))
    return out


def test_parse_agrees_with_pymavlinks_robust_parser() -> None:
    key = secrets.token_bytes(32)
    ours = ml.Codec(1, 1, key)
    reference = ml.Codec(1, 1, key)
    totals = {"accepted": 0, "malformed": 0, "rejected": 0}
    for datagram in hostile_datagrams(key, 3000, seed=11):
        before = ours.counters.as_dict()
        got = [bytes(m.get_msgbuf()) for m in ours.parse(datagram)]
        after = ours.counters.as_dict()
        want, malformed, unknown = reference_parse(reference, datagram)
        assert got == want, datagram.hex()
        assert after["malformed"] - before["malformed"] == malformed, datagram.hex()
        assert after["unknown"] - before["unknown"] == unknown, datagram.hex()
        for name in totals:
            totals[name] += after[name] - before[name]
    # the same signing state on both sides: stream timestamps moved identically
    assert ours.mav.signing.stream_timestamps == reference.mav.signing.stream_timestamps
    assert ours.mav.signing.badsig_count == reference.mav.signing.badsig_count
    assert all(v > 100 for v in totals.values()), totals  # every path was exercised


def test_split_frames_cuts_by_length_fields() -> None:
    codec = ml.Codec(255, 190, secrets.token_bytes(32))
    a, b = (codec.pack(m) for m in sample_messages(codec)[:2])
    assert ml.split_frames(a + b) == [a, b]
    assert ml.split_frames(b"\x01\x02" + a) == [None, a]
    assert ml.split_frames(a + b[:-1]) == [a, None]
    assert ml.split_frames(a[:2]) == [None]
    assert ml.split_frames(b"") == []


def test_accept_unsigned_still_rejects_a_wrong_signature() -> None:
    key = secrets.token_bytes(32)
    receiver = ml.Codec(1, 1, key, accept_unsigned=True)
    forged = ml.Codec(255, 190, secrets.token_bytes(32))
    unsigned = ml.Codec(254, 190, None)
    assert receiver.parse(forged.pack(sample_messages(forged)[0])) == []
    assert receiver.counters.rejected_bad_signature == 1
    accepted = receiver.parse(unsigned.pack(sample_messages(unsigned)[0]))
    assert [m.get_type() for m in accepted] == ["HEARTBEAT"]
    assert receiver.counters.accepted_unsigned == 1


def test_a_codec_drops_its_own_frames_sent_back() -> None:
    key = bytes(range(32))
    vehicle = ml.Codec(1, 1, key)
    peer = ml.Codec(255, 190, key, link_id=2)
    own = vehicle.pack(vehicle.mav.heartbeat_encode(2, 12, 0, 0, 3))
    assert peer.parse(own) != []  # a genuine frame for anyone else
    assert vehicle.parse(own) == [] and vehicle.parse(own + own) == []
    assert vehicle.counters.reflected == 3 and vehicle.counters.accepted == 0
    # same system, another component: not a reflection
    sibling = ml.Codec(1, 191, key, link_id=1)
    assert len(vehicle.parse(sibling.pack(sibling.mav.heartbeat_encode(18, 8, 0, 0, 4)))) == 1
