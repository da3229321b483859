"""Tests of the lean MAVLink codec (sitl/protocol.py) against pymavlink, and of the frame
parser's robustness: junk, truncation, bit errors, MAVLink 1, and no lockstep deadlock."""
from __future__ import annotations

import io
import re
import struct

import numpy as np
import pytest
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2

from sitl.protocol import (BATTERY_STATUS, HEARTBEAT, HIL_ACTUATOR_CONTROLS, HIL_GPS,
                           HIL_SENSOR, HIL_STATE_QUATERNION, SYSTEM_TIME, FastCodec,
                           FrameParser, MessageSpec)

SPECS = [HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS, BATTERY_STATUS]
MAX_FRAME = 10 + 255 + 2 + 13  # MAVLink 2 header, payload, CRC, signature


# --------------------------------------------------------------------------- helpers
def pymav_class(spec: MessageSpec, dialect=mav2):
    return dialect.mavlink_map[spec.msg_id]


def wire_codes(spec: MessageSpec) -> list[str]:
    """The struct format, one code per flattened value (e.g. '16f' -> 16 x 'f')."""
    out = []
    for count, code in re.findall(r"(\d*)([a-zA-Z])", spec.struct.format.lstrip("<")):
        out += [code] * (int(count) if count else 1)
    return out


INT_RANGES = {"B": (0, 2**8), "b": (-2**7, 2**7), "H": (0, 2**16), "h": (-2**15, 2**15),
              "I": (0, 2**32), "i": (-2**31, 2**31), "Q": (0, 2**64), "q": (-2**63, 2**63)}


def random_values(spec: MessageSpec, rng: np.random.Generator, zero_tail: int = 0) -> tuple:
    """Random values in wire order; floats exactly representable in float32."""
    vals = []
    for code in wire_codes(spec):
        if code == "f":
            vals.append(float(np.float32(rng.uniform(-1e5, 1e5))))
        else:
            lo, hi = INT_RANGES[code]
            vals.append(int(rng.integers(lo, hi, dtype=np.uint64 if code == "Q" else np.int64)))
    for j in range(max(0, len(vals) - zero_tail), len(vals)):
        vals[j] = 0.0 if isinstance(vals[j], float) else 0
    return tuple(vals)


def as_fields(spec: MessageSpec, values: tuple, dialect=mav2) -> dict:
    """Flattened wire-order values -> {field name: value or list} (pymavlink's view)."""
    cls = pymav_class(spec, dialect)
    out, i = {}, 0
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        if n:
            out[name] = list(values[i:i + n])
            i += n
        else:
            out[name] = values[i]
            i += 1
    return out


def flatten(spec: MessageSpec, fields: dict, dialect=mav2) -> tuple:
    cls = pymav_class(spec, dialect)
    out = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        v = fields[name]
        out.extend(v if n else [v])
    return tuple(out)


def pymav_decode(data: bytes) -> list:
    return mav2.MAVLink(None).parse_buffer(data) or []


def pymav_pack(spec: MessageSpec, values: tuple, sysid: int, compid: int, seq: int = 0,
               mavlink1: bool = False) -> bytes:
    mav = mav2.MAVLink(io.BytesIO(), sysid, compid)
    mav.seq = seq
    msg = getattr(mav, spec.name.lower() + "_encode")(**as_fields(spec, values))
    return msg.pack(mav, force_mavlink1=mavlink1)


def parse_all(data: bytes, specs=SPECS) -> tuple[list, FrameParser]:
    p = FrameParser(specs)
    return p.feed(data), p


# --------------------------------------------------------------------------- codec -> pymavlink
@pytest.mark.parametrize("spec", SPECS + [HEARTBEAT, SYSTEM_TIME], ids=lambda s: s.name)
def test_fastcodec_frames_decode_in_pymavlink(spec):
    rng = np.random.default_rng(spec.msg_id)
    codec = FastCodec(7, 51)
    for k in range(30):
        values = random_values(spec, rng, zero_tail=k % 4)  # some payloads get truncated
        frame = codec.encode(spec, values)
        msgs = pymav_decode(frame)
        assert len(msgs) == 1, frame.hex()
        msg = msgs[0]
        assert msg.get_msgId() == spec.msg_id and msg.get_type() == spec.name
        assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()) == (7, 51, k)
        for name, v in as_fields(spec, values).items():
            assert getattr(msg, name) == v, (name, getattr(msg, name), v)


@pytest.mark.parametrize("spec", SPECS + [HEARTBEAT], ids=lambda s: s.name)
def test_fastcodec_frames_are_byte_identical_to_pymavlink(spec):
    rng = np.random.default_rng(100 + spec.msg_id)
    codec = FastCodec(1, 51)
    for k in range(20):
        values = random_values(spec, rng, zero_tail=3 * (k % 3))
        assert codec.encode(spec, values) == pymav_pack(spec, values, 1, 51, seq=k)


def test_sequence_number_wraps():
    codec = FastCodec(1, 1)
    seqs = [pymav_decode(codec.encode(HEARTBEAT, (0, 2, 8, 0, 4, 3)))[0].get_seq()
            for _ in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[255] == 255 and seqs[256] == 0


def test_all_zero_payload_keeps_one_byte():
    frame = FastCodec(1, 1).encode(HIL_ACTUATOR_CONTROLS, (0, 0) + (0.0,) * 16 + (0,))
    assert frame[1] == 1  # MAVLink 2 never sends an empty payload
    msg = pymav_decode(frame)[0]
    assert msg.controls == [0.0] * 16 and msg.time_usec == 0
    (spec, _, _, values), = parse_all(frame)[0]
    assert values == (0, 0) + (0.0,) * 16 + (0,)


def test_encoder_never_raises_on_float32_overflow():
    values = (1,) + (1e39,) * 3 + (-1e300,) + (0.0,) * 9 + (7, 0)
    frame = FastCodec(1, 1).encode(HIL_SENSOR, values)
    msg = pymav_decode(frame)[0]
    assert msg.xacc == pytest.approx(3.4e38, rel=1e-6) and msg.xgyro < -3e38
    assert msg.fields_updated == 7


# --------------------------------------------------------------------------- pymavlink -> parser
def test_pymavlink_send_frames_parse():
    buf = io.BytesIO()
    mav = mav2.MAVLink(buf, 1, 1)  # PX4's own ids
    controls = [float(np.float32(x)) for x in np.linspace(-1, 1, 16)]
    mav.hil_actuator_controls_send(123456789, controls, 128 | 1, 5)
    mav.heartbeat_send(2, 12, 129, 0, 4)
    mav.battery_status_send(0, 1, 3, 2500, [4100] * 10, 1234, 500, -1, 77)
    out, p = parse_all(buf.getvalue())
    assert [s.name for s, *_ in out] == ["HIL_ACTUATOR_CONTROLS", "BATTERY_STATUS"]
    spec, sysid, compid, values = out[0]
    assert (sysid, compid) == (1, 1)
    assert as_fields(spec, values) == {"time_usec": 123456789, "flags": 5, "controls": controls,
                                       "mode": 129}
    bat = as_fields(BATTERY_STATUS, out[1][3])
    assert bat["voltages"] == [4100] * 10 and bat["current_battery"] == 1234
    assert bat["battery_remaining"] == 77 and bat["temperature"] == 2500
    assert p.counters.frames_ok == 2 and p.counters.unknown_id == 1  # the heartbeat
    assert p.counters.by_id == {93: 1, 147: 1}
    assert p.counters.bad_crc == 0 and p.counters.garbage_bytes == 0


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_pymavlink_frames_parse_with_equal_values(spec):
    rng = np.random.default_rng(200 + spec.msg_id)
    frames, expected = [], []
    for k in range(30):
        values = random_values(spec, rng, zero_tail=k % 5)
        frames.append(pymav_pack(spec, values, 9, 10 + k, seq=k))
        expected.append((spec.msg_id, 9, 10 + k, values))
    out, p = parse_all(b"".join(frames))
    assert [(s.msg_id, a, b, v) for s, a, b, v in out] == expected
    assert p.counters.frames_ok == 30 and p.counters.bad_crc == 0


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_mavlink1_frames_parse(spec):
    rng = np.random.default_rng(300 + spec.msg_id)
    # (a) pymavlink's MAVLink 2 dialect forced to v1 framing: the whole payload.
    values = random_values(spec, rng)
    frame = pymav_pack(spec, values, 3, 4, mavlink1=True)
    assert frame[0] == 0xFE
    out, _ = parse_all(frame)
    assert [(s.msg_id, a, b, v) for s, a, b, v in out] == [(spec.msg_id, 3, 4, values)]
    # (b) the MAVLink 1 dialect: no extension fields; those read as zero.
    cls1 = pymav_class(spec, mav1)
    full_fields = as_fields(spec, random_values(spec, rng))
    fields1 = {name: full_fields[name] for name in cls1.ordered_fieldnames}
    buf = io.BytesIO()
    getattr(mav1.MAVLink(buf, 5, 6), spec.name.lower() + "_send")(**fields1)
    frame1 = buf.getvalue()
    assert frame1[0] == 0xFE and frame1[1] == cls1.unpacker.size < spec.struct.size + 1
    out, p = parse_all(frame1)
    assert [(s.msg_id, a, b) for s, a, b, _ in out] == [(spec.msg_id, 5, 6)]
    got = as_fields(spec, out[0][3])
    for name in cls1.ordered_fieldnames:
        assert got[name] == full_fields[name], name
    for name in set(got) - set(cls1.ordered_fieldnames):  # MAVLink 2 extensions
        assert got[name] in (0, 0.0, [0] * 4), name


def test_signed_frame_is_accepted_and_counted():
    values = random_values(HIL_ACTUATOR_CONTROLS, np.random.default_rng(1))
    frame = bytearray(FastCodec(1, 1).encode(HIL_ACTUATOR_CONTROLS, values))
    signed = sign_frame(frame, b"\x01" * 13)
    out, p = parse_all(signed + bytes(frame))
    assert [v for _, _, _, v in out] == [values, values]
    assert p.counters.signed_frames == 1


def sign_frame(frame: bytes, signature: bytes) -> bytes:
    """Set the MAVLink 2 'signed' flag, redo the CRC and append a 13-byte signature (the
    parser does not check signatures; it must get the frame length right)."""
    from pymavlink.generator.mavcrc import x25crc
    f = bytearray(frame[:-2])
    f[2] |= 0x01
    msg_id = f[7] | (f[8] << 8) | (f[9] << 16)
    crc = x25crc(bytes(f[1:]))
    crc.accumulate(bytes((mav2.mavlink_map[msg_id].crc_extra,)))
    return bytes(f) + struct.pack("<H", crc.crc) + signature


def test_a_frame_split_into_single_bytes_is_assembled_once():
    values = random_values(HIL_SENSOR, np.random.default_rng(2))
    frame = FastCodec(1, 51).encode(HIL_SENSOR, values)
    p = FrameParser(SPECS)
    got = []
    for i in range(len(frame)):
        got += p.feed(frame[i:i + 1])
        if i < len(frame) - 1:
            assert got == []
    assert [v for *_, v in got] == [values]
    assert p.buf == bytearray()


def test_unknown_but_valid_frames_are_skipped_whole():
    codec = FastCodec(1, 1)
    # SYSTEM_TIME's payload may contain bytes that look like start bytes.
    noise = codec.encode(SYSTEM_TIME, (0xFDFEFDFE, 0xFEFDFEFD))
    act = random_values(HIL_ACTUATOR_CONTROLS, np.random.default_rng(3))
    out, p = parse_all(noise + codec.encode(HIL_ACTUATOR_CONTROLS, act), [HIL_ACTUATOR_CONTROLS])
    assert [v for *_, v in out] == [act]
    assert p.counters.unknown_id == 1 and p.counters.garbage_bytes == 0


# --------------------------------------------------------------------------- fuzz
def test_fuzz_random_truncated_and_corrupted_stream():
    rng = np.random.default_rng(2024)
    codec = FastCodec(1, 51)
    stream = bytearray()
    expected = []  # (msg_id, sysid, compid, values) of every intact frame asked for
    n_unknown = 0
    n_header_intact_corrupt = 0
    delivered_bytes = 0  # bytes of intact frames (asked for or not)
    kinds = rng.choice(5, size=20_000, p=[0.3, 0.1, 0.15, 0.35, 0.1])
    for kind in kinds:
        spec = SPECS[rng.integers(len(SPECS))]
        values = random_values(spec, rng, zero_tail=int(rng.integers(0, 4)))
        frame = codec.encode(spec, values)
        if kind == 0:  # random junk, sometimes rich in start bytes
            n = int(rng.integers(1, 60))
            junk = rng.integers(0, 256, n, dtype=np.uint8)
            if rng.random() < 0.3:
                junk[rng.random(n) < 0.2] = rng.choice([0xFD, 0xFE])
            stream += junk.tobytes()
        elif kind == 1:  # truncated frame
            stream += frame[:int(rng.integers(1, len(frame)))]
        elif kind == 2:  # 1 to 3 bit errors
            f = bytearray(frame)
            positions = rng.choice(len(f) * 8, size=int(rng.integers(1, 4)), replace=False)
            for pos in positions:
                f[pos // 8] ^= 1 << (pos % 8)
            if all(pos >= 80 for pos in positions):  # the 10-byte header is intact
                n_header_intact_corrupt += 1
            stream += f
        elif kind == 3:  # an intact frame: v2, v2 signed, or v1
            r = rng.random()
            if r < 0.1:
                frame = sign_frame(frame, rng.integers(0, 256, 13, dtype=np.uint8).tobytes())
            elif r < 0.25:
                frame = pymav_pack(spec, values, 1, 51, seq=int(rng.integers(256)),
                                   mavlink1=True)
            stream += frame
            expected.append((spec.msg_id, 1, 51, values))
            delivered_bytes += len(frame)
        else:  # an intact frame the parser was not asked for
            hb = codec.encode(HEARTBEAT, (int(rng.integers(2**32)), 2, 12, 0, 4, 3))
            stream += hb
            n_unknown += 1
            delivered_bytes += len(hb)
    stream = bytes(stream)

    p = FrameParser(SPECS)
    out, i, max_buf = [], 0, 0
    while i < len(stream):
        n = int(rng.integers(1, 8)) if rng.random() < 0.2 else int(rng.integers(1, 600))
        out += p.feed(stream[i:i + n])  # never raises
        i += n
        max_buf = max(max_buf, len(p.buf))
        assert len(p.buf) < MAX_FRAME
    c = p.counters
    got = [(s.msg_id, a, b, v) for s, a, b, v in out]
    assert len(expected) > 5000
    assert got == expected  # every intact frame, in order, nothing invented
    assert c.frames_ok == len(expected)
    assert c.unknown_id == n_unknown
    assert c.bad_crc >= n_header_intact_corrupt > 1000
    assert c.garbage_bytes > 10_000
    assert sum(c.by_id.values()) == len(expected)
    assert c.signed_frames > 100
    # Every byte is accounted for exactly once.
    assert delivered_bytes + c.garbage_bytes + c.bad_crc + len(p.buf) == len(stream)
    assert max_buf > 0


def test_parser_resynchronises_after_garbage_in_one_feed():
    codec = FastCodec(1, 51)
    rng = np.random.default_rng(5)
    values = [random_values(HIL_GPS, rng) for _ in range(3)]
    data = b"\x00\xfd\xfe\xfd" + codec.encode(HIL_GPS, values[0]) + b"\xfe" * 7 \
        + codec.encode(HIL_GPS, values[1])[:-1] + b"\xff" + codec.encode(HIL_GPS, values[2])
    out, p = parse_all(data)
    assert [v for *_, v in out] == [values[0], values[2]]
    assert p.counters.bad_crc >= 1


# --------------------------------------------------------------------------- lockstep
@pytest.mark.parametrize("small", [False, True], ids=["full", "truncated-payload"])
def test_valid_frame_after_junk_is_delivered_without_more_data(small):
    """The lockstep property: PX4 waits for our answer, so the frame it needs must come out
    of the bytes already received, whatever junk came before it."""
    rng = np.random.default_rng(11 if small else 12)
    codec = FastCodec(1, 1)
    for trial in range(2000):
        junk = rng.integers(0, 256, 40, dtype=np.uint8).tobytes()
        if small:  # zeros at the end truncate the payload: a short frame
            values = (int(rng.integers(2**40)), 0) + (0.0,) * 16 + (0,)
        else:
            values = random_values(HIL_ACTUATOR_CONTROLS, rng)
        frame = codec.encode(HIL_ACTUATOR_CONTROLS, values)
        p = FrameParser([HIL_ACTUATOR_CONTROLS])
        out = p.feed(junk + frame)
        assert [v for *_, v in out] == [values], (trial, junk.hex(), frame.hex())


def test_header_lookalike_waiting_for_bytes_does_not_hold_the_real_frame():
    # The junk ends in a MAVLink 1 header start whose id byte is the real frame's STX (0xFD,
    # STATUSTEXT, a known id) and whose length (48) runs far past the short frame behind it.
    codec = FastCodec(1, 1)
    values = (42, 0) + (0.0,) * 16 + (0,)
    frame = codec.encode(HIL_ACTUATOR_CONTROLS, values)
    assert len(frame) < 6 + 48 + 2 - 5
    p = FrameParser([HIL_ACTUATOR_CONTROLS])
    out = p.feed(b"\x11\x22\xfe\x30\x00\x01\x01" + frame)
    assert [v for *_, v in out] == [values]
    assert p.buf == bytearray()


def test_real_partial_frame_is_kept_waiting():
    codec = FastCodec(1, 1)
    values = random_values(HIL_ACTUATOR_CONTROLS, np.random.default_rng(4))
    frame = codec.encode(HIL_ACTUATOR_CONTROLS, values)
    p = FrameParser([HIL_ACTUATOR_CONTROLS])
    assert p.feed(b"\x00\x01" + frame[:30]) == []
    assert bytes(p.buf) == frame[:30]
    assert [v for *_, v in p.feed(frame[30:])] == [values]


# --------------------------------------------------------------------------- hot-path rewrites
def test_crc16_matches_pymavlink_x25crc_with_either_backend():
    from pymavlink.generator.mavcrc import x25crc_slow

    from sitl.protocol import _crc16_portable, crc16
    rng = np.random.default_rng(8)
    for _ in range(300):
        data = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        start = int(rng.integers(0, 0x10000))
        ref = x25crc_slow()
        ref.crc = start
        ref.accumulate(data)
        assert crc16(data, start) == _crc16_portable(data, start) == ref.crc
        assert crc16(bytearray(data)) == _crc16_portable(memoryview(data)) == x25crc_slow(data).crc


class ReferenceParser:
    """The frame parser as first written (one ``del`` per frame, pymavlink's CRC object): the
    optimised :class:`FrameParser` must agree with it on every stream, byte for byte."""

    def __init__(self, specs):
        from pymavlink.generator.mavcrc import x25crc
        self.x25crc = x25crc
        self.specs = {s.msg_id: s for s in specs}
        self.buf = bytearray()
        self.counts = {"ok": 0, "crc": 0, "unknown": 0, "garbage": 0, "signed": 0}
        self.known = {mid: (cls.crc_extra, cls.unpacker.size)
                      for mid, cls in mav2.mavlink_map.items()}

    def _crc_ok(self, buf, i, hdr, plen, extra):
        crc = self.x25crc(bytes(buf[i + 1:i + hdr + plen]))
        crc.accumulate(bytes((extra,)))
        return crc.crc == (buf[i + hdr + plen] | (buf[i + hdr + plen + 1] << 8))

    def _complete_after(self, buf):
        i, n = 0, len(buf)
        while True:
            hits = [x for x in (buf.find(b"\xfd", i + 1), buf.find(b"\xfe", i + 1)) if x >= 0]
            if not hits:
                return False
            i = min(hits)
            v2 = buf[i] == 0xFD
            hdr = 10 if v2 else 6
            if n - i < hdr + 2:
                return False
            plen = buf[i + 1]
            if v2:
                if buf[i + 2] & ~0x01:
                    continue
                msg_id, signed = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16), \
                    buf[i + 2] & 0x01
            else:
                msg_id, signed = buf[i + 5], 0
            known = self.known.get(msg_id)
            if known is None or plen > known[1] or \
                    i + hdr + plen + 2 + (13 if signed else 0) > n:
                continue
            if self._crc_ok(buf, i, hdr, plen, known[0]):
                return True

    def feed(self, data):
        buf, out, c = self.buf, [], self.counts
        buf += data
        while buf:
            if buf[0] not in (0xFD, 0xFE):
                j = min(x for x in (buf.find(b"\xfd"), buf.find(b"\xfe"), len(buf)) if x >= 0)
                c["garbage"] += j
                del buf[:j]
                continue
            v2 = buf[0] == 0xFD
            hdr = 10 if v2 else 6
            if len(buf) < hdr:
                break
            plen = buf[1]
            if v2:
                msg_id, sysid, compid = buf[7] | (buf[8] << 8) | (buf[9] << 16), buf[5], buf[6]
                signed, bad = buf[2] & 0x01, buf[2] & ~0x01
            else:
                msg_id, sysid, compid, signed, bad = buf[5], buf[3], buf[4], 0, 0
            known = self.known.get(msg_id)
            if known is None or plen > known[1] or bad:
                c["garbage"] += 1
                del buf[:1]
                continue
            total = hdr + plen + 2 + (13 if signed else 0)
            if len(buf) < total:
                if self._complete_after(buf):
                    c["garbage"] += 1
                    del buf[:1]
                    continue
                break
            if not self._crc_ok(buf, 0, hdr, plen, known[0]):
                c["crc"] += 1
                del buf[:1]
                continue
            payload = bytes(buf[hdr:hdr + plen])
            del buf[:total]
            spec = self.specs.get(msg_id)
            if spec is None:
                c["unknown"] += 1
                continue
            payload += bytes(max(0, spec.struct.size - len(payload)))
            c["ok"] += 1
            c["signed"] += bool(signed)
            out.append((spec, sysid, compid, spec.struct.unpack(payload)))
        return out


def test_parser_agrees_with_the_reference_parser_on_hostile_streams():
    rng = np.random.default_rng(77)
    codec = FastCodec(1, 51)
    pieces = []
    for _ in range(4000):
        spec = SPECS[rng.integers(len(SPECS))]
        frame = bytearray(codec.encode(spec, random_values(spec, rng,
                                                           zero_tail=int(rng.integers(0, 4)))))
        r = rng.random()
        if r < 0.15:
            frame = bytearray(sign_frame(frame, bytes(13)))
        elif r < 0.3:
            frame[int(rng.integers(len(frame)))] ^= 1 << int(rng.integers(8))
        elif r < 0.4:
            frame = frame[:int(rng.integers(1, len(frame)))]
        elif r < 0.5:
            frame = bytearray(rng.choice([0x00, 0x07, 0xFD, 0xFE], int(rng.integers(1, 30))))
        elif r < 0.55:  # valid, but not asked for
            frame = codec.encode(HEARTBEAT, (int(rng.integers(2**32)), 2, 12, 0, 4, 3))
        elif r < 0.6:
            frame = pymav_pack(spec, random_values(spec, rng), 1, 51, mavlink1=True)
        pieces.append(bytes(frame))
    stream = b"".join(pieces)
    for kind in (bytes, bytearray, memoryview):
        ref, new = ReferenceParser(SPECS), FrameParser(SPECS)
        got, want, i = [], [], 0
        while i < len(stream):
            n = int(rng.integers(1, 400))
            chunk = kind(stream[i:i + n])
            want += ref.feed(bytes(chunk))
            got += new.feed(chunk)
            i += n
            assert bytes(new.buf) == bytes(ref.buf)
        assert got == want and len(got) > 1000
        assert min(ref.counts.values()) > 0  # every path taken
        c = new.counters
        assert (c.frames_ok, c.bad_crc, c.unknown_id, c.garbage_bytes, c.signed_frames) == \
            tuple(ref.counts[k] for k in ("ok", "crc", "unknown", "garbage", "signed"))


def test_whole_frames_leave_no_buffer_and_a_tail_is_kept():
    codec = FastCodec(1, 51)
    rng = np.random.default_rng(9)
    frames = [codec.encode(HIL_SENSOR, random_values(HIL_SENSOR, rng)) for _ in range(3)]
    p = FrameParser(SPECS)
    assert len(p.feed(frames[0] + frames[1])) == 2 and p.buf == bytearray()
    assert p.feed(frames[2][:11]) == [] and bytes(p.buf) == frames[2][:11]
    assert len(p.feed(frames[2][11:] + frames[0])) == 2 and p.buf == bytearray()
