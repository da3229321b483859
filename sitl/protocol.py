"""A lean MAVLink 2 codec for the simulator link's hot path.

pymavlink's generated classes are the definition: for each message we take its id, CRC_EXTRA,
field order and struct layout from ``pymavlink.dialects.v20.common`` and its X.25 CRC from
``pymavlink.generator.mavcrc``. What we drop is the per-message object construction, which costs
more than the physics at 100x real time. Frames are byte-identical to pymavlink's (tests check
both directions), so any MAVLink peer reads them.

``FastCodec.encode(msg_name, values)`` packs a tuple in pymavlink's *wire* field order
(``ordered_fieldnames``). :class:`FrameParser` splits a byte stream into frames, checks length
and CRC, and returns ``(msgid, sysid, compid, payload)`` for ids it knows; everything else is
counted and dropped.
"""
from __future__ import annotations

import binascii
import os
import socket
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

STX_V2 = 0xFD
STX_V1 = 0xFE
_HDR_V2 = struct.Struct("<BBBBBBBHB")  # stx len incompat compat seq sys comp msgid(lo16) hi8
_CRC = struct.Struct("<H")


def _crc16_portable(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's X.25 CRC (CRC-16/MCRF4XX) of ``data`` (any bytes-like), continuing ``crc``:
    the value of ``pymavlink.generator.mavcrc.x25crc``.

    MCRF4XX is CRC-CCITT with the bits of every byte and of the register reflected, so this is
    binascii's C CRC-CCITT on bit-reversed bytes with the register reversed in and out."""
    return _rev16(binascii.crc_hqx(bytes(data).translate(_REV8), _rev16(crc)))


_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


try:  # fastcrc, the C CRC that pymavlink itself uses (its dependency), called directly
    from fastcrc.crc16 import mcrf4xx as crc16
except ImportError:  # pragma: no cover - not installed: the stdlib route, also in C
    crc16 = _crc16_portable


@dataclass(frozen=True)
class MessageSpec:
    name: str
    msg_id: int
    crc_extra: int
    struct: struct.Struct
    wire_fields: tuple[str, ...]


def spec_for(class_name: str) -> MessageSpec:
    cls = getattr(mavlink, class_name)
    return MessageSpec(cls.msgname, cls.id, cls.crc_extra, cls.unpacker,
                       tuple(cls.ordered_fieldnames))


HIL_SENSOR = spec_for("MAVLink_hil_sensor_message")
HIL_GPS = spec_for("MAVLink_hil_gps_message")
HIL_STATE_QUATERNION = spec_for("MAVLink_hil_state_quaternion_message")
HIL_ACTUATOR_CONTROLS = spec_for("MAVLink_hil_actuator_controls_message")
HEARTBEAT = spec_for("MAVLink_heartbeat_message")
BATTERY_STATUS = spec_for("MAVLink_battery_status_message")
SYSTEM_TIME = spec_for("MAVLink_system_time_message")
NAMED_VALUE_INT = spec_for("MAVLink_named_value_int_message")
# The flyer's camera stream choice, in band on the simulator link (so it is ordered with the
# actuator messages): NAMED_VALUE_INT named CAMERA_STREAMS_NAME, value a mask of these bits.
CAMERA_STREAMS_NAME = b"CAM_STRM"
CAMERA_STREAM_BITS = {"rgb": 1, "depth": 2}

# HIL_SENSOR.fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS).
SENSOR_ACCEL = 0b111
SENSOR_GYRO = 0b111 << 3
SENSOR_MAG = 0b111 << 6
SENSOR_BARO = (1 << 9) | (1 << 11) | (1 << 12)  # abs pressure, pressure alt, temperature
SENSOR_DIFF_PRESSURE = 1 << 10
SENSOR_RESET = 1 << 31


def _f32_safe(v):
    """Clamp a float that overflows float32 (the encoder must never raise on odd values)."""
    if isinstance(v, float) and abs(v) > 3.4e38:
        return 3.4e38 if v > 0 else -3.4e38
    return v


def roundtrip(spec: MessageSpec, values: tuple) -> tuple:
    """``values`` as a peer decodes them off the wire (float32 rounding, integer widths,
    :func:`_f32_safe` clamping), without the framing around them: what the in-process runner
    hands over instead of bytes. Frame, CRC and MAVLink 2's zero truncation add nothing to
    the values (:meth:`FrameParser.feed` re-extends the payload before unpacking)."""
    return spec.struct.unpack(_pack(spec, values))


def _pack(spec: MessageSpec, values: tuple) -> bytes:
    """The payload, floats that overflow float32 clamped rather than raising."""
    try:
        return spec.struct.pack(*values)
    except (OverflowError, struct.error):
        return spec.struct.pack(*(_f32_safe(v) for v in values))


class FastCodec:
    """Packs MAVLink 2 frames for a fixed (sysid, compid) with a running sequence number."""

    def __init__(self, sysid: int, compid: int):
        self.sysid, self.compid, self.seq = sysid, compid, 0

    def encode(self, spec: MessageSpec, values: tuple) -> bytes:
        # MAVLink 2 truncates trailing zeros
        payload = _pack(spec, values).rstrip(b"\x00") or b"\x00"
        frame = _HDR_V2.pack(STX_V2, len(payload), 0, 0, self.seq, self.sysid, self.compid,
                             spec.msg_id & 0xFFFF, spec.msg_id >> 16) + payload
        self.seq = (self.seq + 1) & 0xFF
        # CRC over everything after the start byte, then the message's CRC_EXTRA.
        crc = crc16(frame[1:] + _CRC_EXTRA[spec.msg_id])
        return frame + _CRC.pack(crc)


@dataclass
class LinkCounters:
    frames_ok: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    garbage_bytes: int = 0
    signed_frames: int = 0
    by_id: dict[int, int] = field(default_factory=dict)


# Every message pymavlink knows: id -> (CRC_EXTRA, largest payload), to validate frames we
# do not decode, and to reject impossible lengths before waiting for their bytes.
_KNOWN = {mid: (cls.crc_extra, cls.unpacker.size) for mid, cls in mavlink.mavlink_map.items()}
_CRC_EXTRA = {mid: bytes((extra,)) for mid, (extra, _size) in _KNOWN.items()}


class FrameParser:
    """Incremental MAVLink 1/2 frame splitter with CRC check.

    ``feed(data)`` returns a list of ``(spec, sysid, compid, values)`` with ``values`` decoded
    in wire order (payload re-extended with zeros as MAVLink 2 requires). A start byte whose
    header names an unknown id or an impossible length is skipped at once, so junk on a
    lockstep link cannot swallow the next real frame while waiting for bytes that never come.
    Valid frames of ids not asked for are skipped whole. Everything dropped is counted.
    """

    def __init__(self, specs: list[MessageSpec]):
        self.specs = {s.msg_id: s for s in specs}
        self.buf = bytearray()
        self.counters = LinkCounters()

    def feed(self, data: bytes) -> list[tuple[MessageSpec, int, int, tuple]]:
        # Parse at an offset and drop what was consumed once at the end. With nothing left
        # over from the last call (the lockstep case: whole frames per read) ``data`` is
        # parsed where it lies and only an unfinished tail is copied into ``self.buf``.
        buf = self.buf
        if buf:
            buf += data
            b = buf
        else:
            b = data if isinstance(data, (bytes, bytearray)) else bytes(data)
        n = len(b)
        i = 0
        out = []
        c = self.counters
        specs = self.specs
        while i < n:
            stx = b[i]
            if stx != STX_V2 and stx != STX_V1:
                j1, j2 = b.find(b"\xfd", i), b.find(b"\xfe", i)
                j = min(x for x in (j1, j2, n) if x >= 0)
                c.garbage_bytes += j - i
                i = j
                continue
            v2 = stx == STX_V2
            hdr = 10 if v2 else 6
            if n - i < hdr:
                break
            plen = b[i + 1]
            if v2:
                incompat = b[i + 2]
                msg_id = b[i + 7] | (b[i + 8] << 8) | (b[i + 9] << 16)
                sysid, compid = b[i + 5], b[i + 6]
                signed = incompat & 0x01
                bad_flags = incompat & ~0x01
            else:
                msg_id, sysid, compid = b[i + 5], b[i + 3], b[i + 4]
                signed, bad_flags = 0, 0
            known = _KNOWN.get(msg_id)
            if known is None or plen > known[1] or bad_flags:
                c.garbage_bytes += 1
                i += 1
                continue
            total = hdr + plen + 2 + (13 if signed else 0)
            if n - i < total:
                # Junk that looks like a header would hold a real frame behind it until bytes
                # that may never come (a lockstep peer waits for our answer): if a complete,
                # CRC-valid frame already starts further on, this start byte was junk.
                if _complete_frame_after(b, i):
                    c.garbage_bytes += 1
                    i += 1
                    continue
                break
            end = i + hdr + plen
            if crc16(b[i + 1:end] + _CRC_EXTRA[msg_id]) != (b[end] | (b[end + 1] << 8)):
                c.bad_crc += 1
                i += 1  # resynchronise on the next start byte
                continue
            start = i + hdr
            i += total
            spec = specs.get(msg_id)
            if spec is None:
                c.unknown_id += 1
                continue
            unpacker = spec.struct
            size = unpacker.size
            c.frames_ok += 1
            if signed:
                c.signed_frames += 1
            c.by_id[msg_id] = c.by_id.get(msg_id, 0) + 1
            if plen < size:  # MAVLink 2 truncated the trailing zeros: put them back
                values = unpacker.unpack(b[start:end] + bytes(size - plen))
            elif plen == size:
                values = unpacker.unpack_from(b, start)  # no copy
            else:
                values = unpacker.unpack(b[start:end])  # raises, as it always did
            out.append((spec, sysid, compid, values))
        if b is buf:
            del buf[:i]
        elif i < n:
            buf += b[i:]
        return out


def _complete_frame_after(buf, start: int = 0) -> bool:
    """True if a whole frame with a valid CRC starts somewhere after ``buf[start]``."""
    i = start
    n = len(buf)
    while True:
        j1, j2 = buf.find(b"\xfd", i + 1), buf.find(b"\xfe", i + 1)
        i = min((x for x in (j1, j2) if x >= 0), default=-1)
        if i < 0:
            return False
        v2 = buf[i] == STX_V2
        hdr = 10 if v2 else 6
        if n - i < hdr + 2:
            return False
        plen = buf[i + 1]
        if v2:
            if buf[i + 2] & ~0x01:
                continue
            msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            signed = buf[i + 2] & 0x01
        else:
            msg_id, signed = buf[i + 5], 0
        known = _KNOWN.get(msg_id)
        if known is None or plen > known[1]:
            continue
        end = i + hdr + plen
        if end + 2 + (13 if signed else 0) > n:
            continue
        if crc16(buf[i + 1:end] + _CRC_EXTRA[msg_id]) == (buf[end] | (buf[end + 1] << 8)):
            return True


def recv_spin(conn: socket.socket, spins: int = 300) -> bytes:
    """recv that polls briefly before it blocks. A lockstep peer answers within tens of
    microseconds; polling for that long avoids a sleep and wake-up on each exchange, which on
    a virtual machine costs more than the answer itself. b"" means the peer is gone."""
    try:
        if conn.gettimeout() != 0.0:  # often still non-blocking from the last call
            conn.setblocking(False)  # (a system call, even when it changes nothing)
        for _ in range(spins):
            try:
                return conn.recv(65536)
            except BlockingIOError:
                os.sched_yield()  # let the peer run if it shares our core
        conn.setblocking(True)
        return conn.recv(65536)
    except OSError:
        return b""
