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

import os
import socket
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

STX_V2 = 0xFD
STX_V1 = 0xFE
_HDR_V2 = struct.Struct("<BBBBBBBHB")  # stx len incompat compat seq sys comp msgid(lo16) hi8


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


class FastCodec:
    """Packs MAVLink 2 frames for a fixed (sysid, compid) with a running sequence number."""

    def __init__(self, sysid: int, compid: int):
        self.sysid, self.compid, self.seq = sysid, compid, 0

    def encode(self, spec: MessageSpec, values: tuple) -> bytes:
        try:
            packed = spec.struct.pack(*values)
        except (OverflowError, struct.error):
            packed = spec.struct.pack(*(_f32_safe(v) for v in values))
        payload = packed.rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncates trailing zeros
        header = _HDR_V2.pack(STX_V2, len(payload), 0, 0, self.seq, self.sysid, self.compid,
                              spec.msg_id & 0xFFFF, spec.msg_id >> 16)
        self.seq = (self.seq + 1) & 0xFF
        crc = x25crc(header[1:] + payload)
        crc.accumulate(bytes((spec.crc_extra,)))
        return header + payload + struct.pack("<H", crc.crc)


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
        buf = self.buf
        buf += data
        out = []
        c = self.counters
        while buf:
            stx = buf[0]
            if stx != STX_V2 and stx != STX_V1:
                j1, j2 = buf.find(b"\xfd"), buf.find(b"\xfe")
                j = min(x for x in (j1, j2, len(buf)) if x >= 0)
                c.garbage_bytes += j
                del buf[:j]
                continue
            v2 = stx == STX_V2
            hdr = 10 if v2 else 6
            if len(buf) < hdr:
                break
            plen = buf[1]
            if v2:
                incompat = buf[2]
                msg_id = buf[7] | (buf[8] << 8) | (buf[9] << 16)
                sysid, compid = buf[5], buf[6]
                signed = incompat & 0x01
                bad_flags = incompat & ~0x01
            else:
                msg_id, sysid, compid = buf[5], buf[3], buf[4]
                signed, bad_flags = 0, 0
            known = _KNOWN.get(msg_id)
            if known is None or plen > known[1] or bad_flags:
                c.garbage_bytes += 1
                del buf[:1]
                continue
            total = hdr + plen + 2 + (13 if signed else 0)
            if len(buf) < total:
                # Junk that looks like a header would hold a real frame behind it until bytes
                # that may never come (a lockstep peer waits for our answer): if a complete,
                # CRC-valid frame already starts further on, this start byte was junk.
                if _complete_frame_after(buf):
                    c.garbage_bytes += 1
                    del buf[:1]
                    continue
                break
            crc = x25crc(bytes(buf[1:hdr + plen]))
            crc.accumulate(bytes((known[0],)))
            if crc.crc != (buf[hdr + plen] | (buf[hdr + plen + 1] << 8)):
                c.bad_crc += 1
                del buf[:1]  # resynchronise on the next start byte
                continue
            payload = bytes(buf[hdr:hdr + plen])
            del buf[:total]
            spec = self.specs.get(msg_id)
            if spec is None:
                c.unknown_id += 1
                continue
            size = spec.struct.size
            if len(payload) < size:
                payload = payload + bytes(size - len(payload))
            c.frames_ok += 1
            if signed:
                c.signed_frames += 1
            c.by_id[msg_id] = c.by_id.get(msg_id, 0) + 1
            out.append((spec, sysid, compid, spec.struct.unpack(payload)))
        return out


def _complete_frame_after(buf: bytearray) -> bool:
    """True if a whole frame with a valid CRC starts somewhere after ``buf[0]``."""
    i = 0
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
        crc = x25crc(bytes(buf[i + 1:end]))
        crc.accumulate(bytes((known[0],)))
        if crc.crc == (buf[end] | (buf[end + 1] << 8)):
            return True


def recv_spin(conn: socket.socket, spins: int = 300) -> bytes:
    """recv that polls briefly before it blocks. A lockstep peer answers within tens of
    microseconds; polling for that long avoids a sleep and wake-up on each exchange, which on
    a virtual machine costs more than the answer itself. b"" means the peer is gone."""
    try:
        conn.setblocking(False)
        for _ in range(spins):
            try:
                return conn.recv(65536)
            except BlockingIOError:
                os.sched_yield()  # let the peer run if it shares our core
        conn.setblocking(True)
        return conn.recv(65536)
    except OSError:
        return b""
