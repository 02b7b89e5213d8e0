"""Fuzz of the transport-free parser (MavlinkCodec.feed): > 1e5 random and mutated frames.

Each hypothesis example draws a seed and mutation rates; a numpy generator then builds a few
hundred frames from several senders (our four messages plus standard ones), damages some
(bit flips, truncation), inserts garbage, duplicates and MAVLink 1 frames between them, and
feeds the stream in random chunks. Checked, for every example:

* nothing raises and pymavlink never threw inside the codec (``internal_errors == 0``);
* every byte is accounted: ``bytes_in == bytes_accepted + bytes_dropped + pending``;
* exactly the intact MAVLink 2 frames come out, in order, byte for byte; every damaged frame,
  duplicate and MAVLink 1 frame is refused; duplicates are counted exactly;
* the result does not depend on how the stream was split into chunks.

"Exactly" holds up to the strength of MAVLink's checks: a damaged frame passes only if its
CRC-16 (and, signed, its 48-bit signature) collides by chance; the examples are derandomized
(and the signing timestamps fixed), so the streams, and the verdict, are the same on every run.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dsam_companion.io.dialect.generated import dsam
from dsam_companion.io.mavlink import MavlinkCodec

FRAMES_PER_EXAMPLE = 360
EXAMPLES = 300  # 300 x 360 = 108 000 frames in the main fuzz
FLUSH = bytes(300)  # zeros complete any half-seen header so its CRC check can run


def _random_msg(rng: np.random.Generator) -> dsam.MAVLink_message:
    k = rng.integers(8)
    f = lambda n: rng.normal(0, 50, n).astype(np.float32).tolist()  # noqa: E731
    u = lambda hi, n: rng.integers(0, hi, n).tolist()  # noqa: E731
    if k == 0:
        return dsam.MAVLink_dsam_rotor_speed_cmd_message(*u(256, 2), int(rng.integers(2**32)), u(65536, 4))
    if k == 1:
        return dsam.MAVLink_dsam_joint_position_cmd_message(*u(256, 2), int(rng.integers(2**32)), f(2))
    if k == 2:
        return dsam.MAVLink_dsam_sensor_message(
            int(rng.integers(2**32)), f(3), f(3), u(65536, 4), f(2), int(rng.integers(256))
        )
    if k == 3:
        return dsam.MAVLink_dsam_controller_status_message(
            int(rng.integers(2**32)), *u(256, 1), *u(65536, 1), *f(3), *u(65536, 1)
        )
    if k == 4:
        return dsam.MAVLink_heartbeat_message(*u(256, 3), int(rng.integers(2**32)), *u(256, 1), 3)
    if k == 5:
        return dsam.MAVLink_timesync_message(
            int(rng.integers(-(2**62), 2**62)), int(rng.integers(-(2**62), 2**62))
        )
    if k == 6:
        text = bytes(rng.integers(32, 127, int(rng.integers(1, 51))).astype(np.uint8))
        return dsam.MAVLink_statustext_message(int(rng.integers(8)), text, 0, 0)
    return dsam.MAVLink_command_long_message(
        *u(256, 2), int(rng.integers(65536)), int(rng.integers(256)), *f(7)
    )


def _garbage(rng: np.random.Generator) -> bytes:
    g = rng.integers(0, 256, int(rng.integers(1, 48))).astype(np.uint8)
    if rng.random() < 0.5:  # make start bytes common in the garbage
        g[rng.random(len(g)) < 0.2] = rng.choice([0xFD, 0xFE])
    return bytes(g)


def _build_stream(
    seed: int, p_flip: float, p_trunc: float, p_garbage: float, p_dup: float, p_v1: float, signers=None
):
    """Returns (stream, expected_frames, n_duplicates, n_v1, n_damaged)."""
    rng = np.random.default_rng(seed)
    senders = signers or [MavlinkCodec(int(s), int(c)) for s, c in rng.integers(1, 255, (3, 2))]
    out: list[bytes] = []
    expected: list[bytes] = []
    n_dup = n_v1 = n_damaged = 0
    for _ in range(FRAMES_PER_EXAMPLE):
        tx = senders[int(rng.integers(len(senders)))]
        frame = bytearray(tx.encode(_random_msg(rng)))
        r = rng.random()
        if r < p_flip:
            # 1..3 distinct bits: X.25 CRC-16 detects every such error in frames this short
            for bit in rng.choice(8 * len(frame), size=int(rng.integers(1, 4)), replace=False):
                frame[bit // 8] ^= 1 << (bit % 8)
            damaged = True
        elif r < p_flip + p_trunc:
            cut = int(rng.integers(1, len(frame)))
            # A byte that differs from the one cut off (and is no start byte) follows, so the
            # bytes after the cut can never complete the frame as it was: a frame completed
            # from the following bytes differs in a CRC- or signature-covered byte.
            sep = next(b for b in (0x00, 0x01, 0x02) if b != frame[cut])
            frame = frame[:cut] + bytes([sep])
            damaged = True
        else:
            damaged = False
        out.append(bytes(frame))
        if damaged:
            n_damaged += 1
        else:
            expected.append(bytes(frame))
            if rng.random() < p_dup:  # an exact repeat right after: duplicate (or replay)
                out.append(bytes(frame))
                n_dup += 1
        if rng.random() < p_garbage:
            out.append(_garbage(rng))
        if rng.random() < p_v1:
            v1 = dsam.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(tx.mav, force_mavlink1=True)
            tx.mav.seq = (tx.mav.seq + 1) % 256
            out.append(v1)
            n_v1 += 1
    return b"".join(out), expected, n_dup, n_v1, n_damaged


def _feed_in_chunks(codec: MavlinkCodec, stream: bytes, rng: np.random.Generator) -> list[bytes]:
    got: list[bytes] = []
    i = 0
    while i < len(stream):
        n = int(rng.integers(1, 400))
        got += [bytes(m.get_msgbuf()) for m in codec.feed(stream[i : i + n])]
        i += n
    got += [bytes(m.get_msgbuf()) for m in codec.feed(FLUSH)]
    return got


def _check_accounting(codec: MavlinkCodec) -> None:
    s = codec.stats
    assert s.internal_errors == 0
    assert s.bytes_in == s.bytes_accepted + s.bytes_dropped + codec.pending_bytes


rates = st.tuples(
    st.floats(0.0, 0.3), st.floats(0.0, 0.15), st.floats(0.0, 0.4), st.floats(0.0, 0.1), st.floats(0.0, 0.05)
)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), r=rates)
def test_mutated_frame_stream(seed: int, r: tuple[float, float, float, float, float]) -> None:
    stream, expected, n_dup, n_v1, n_damaged = _build_stream(seed, *r)
    rng = np.random.default_rng(seed + 1)

    whole = MavlinkCodec(1, 191)
    got_whole = [bytes(m.get_msgbuf()) for m in whole.feed(stream)] + [
        bytes(m.get_msgbuf()) for m in whole.feed(FLUSH)
    ]
    chunked = MavlinkCodec(1, 191)
    got_chunked = _feed_in_chunks(chunked, stream, rng)

    for codec in (whole, chunked):
        _check_accounting(codec)
        s = codec.stats
        assert s.frames_accepted == len(expected)
        assert s.duplicate == n_dup
        assert s.mavlink1 >= n_v1  # (plus any 0xFE in the rescanned bytes that passed a v1 CRC)
        assert s.late == 0
    assert got_whole == expected
    assert got_chunked == expected
    if n_damaged:
        s = whole.stats
        assert s.bad_crc + s.malformed + s.unknown_id + s.garbage_runs >= 1


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 20000))
def test_pure_random_bytes_yield_nothing_and_are_all_accounted(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    data = rng.integers(0, 256, n).astype(np.uint8)
    data[rng.random(n) < 0.05] = 0xFD
    codec = MavlinkCodec(1, 191)
    got = codec.feed(bytes(data)) + codec.feed(FLUSH)
    assert got == []
    _check_accounting(codec)
    assert codec.stats.bytes_accepted == 0


KEY = bytes(range(32))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), r=rates)
def test_mutated_signed_stream(seed: int, r: tuple[float, float, float, float, float]) -> None:
    """Same stream fuzz with signing on both ends: a repeated signed frame is a replay."""
    rng = np.random.default_rng(seed)
    signers = [
        MavlinkCodec(int(s), int(c), signing_key=KEY, signing_link_id=i)
        for i, (s, c) in enumerate(rng.integers(1, 255, (3, 2)))
    ]
    for tx in signers:  # a fixed start (year ~2037) ahead of the wall clock: reproducible bytes
        tx.mav.signing.timestamp = 2**46
    stream, expected, n_dup, n_v1, _ = _build_stream(seed, *r, signers=signers)
    rx = MavlinkCodec(1, 191, signing_key=KEY, accept_unsigned=())
    got = [bytes(m.get_msgbuf()) for m in rx.feed(stream) + rx.feed(FLUSH)]
    _check_accounting(rx)
    s = rx.stats
    assert got == expected
    assert s.replayed == n_dup  # exact repeats carry a used timestamp
    assert s.duplicate == 0
    assert s.mavlink1 >= n_v1 and s.unsigned_rejected == 0  # MAVLink 1 frames cannot be signed
    assert s.unsigned_accepted == 0
