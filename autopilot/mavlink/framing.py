"""The MAVLink frames of one UDP datagram, found and decoded quickly and safely.

Over UDP every datagram carries whole frames (MAVSDK, MAVProxy, QGroundControl and PX4 send
one or more complete frames per datagram), so each datagram is parsed on its own. A stream
parser that carries bytes from one datagram into the next lets a truncated or corrupt frame
swallow the start of the next datagram: one hostile datagram then costs a good command. Here
nothing crosses a datagram boundary.

:func:`decode_datagram` scans for the start markers (0xFD MAVLink 2, 0xFE MAVLink 1) with a
regular expression, takes the frame length from the header and hands the candidate to
pymavlink's ``MAVLink.decode`` (CRC with the message's crc_extra, and the MAVLink 2 signature
through ``decoder.signing``). A candidate that fails to decode resynchronises one byte after
its marker, so a good frame behind junk is still found. A frame whose message id the caller
does not handle (``wanted``) is only CRC-checked and skipped, which keeps a flood of random
message ids cheap. The work per datagram is bounded:
at most :data:`MAX_SCAN_BYTES` are looked at, :data:`MAX_FRAMES` frames decoded and
:data:`MAX_FAILED_CANDIDATES` failed candidates tried, whatever the datagram holds.

pymavlink's signature check records a stream's timestamp before it compares the signature,
so one forged frame with a far-future timestamp would lock the real sender out (every later
frame looks like a replay). The stream's timestamp is put back when the frame is not
accepted as correctly signed.

Pure: no socket and no clock; the caller passes the bytes and gets the messages back.
"""
from __future__ import annotations

import re
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mav

V2_MARKER, V1_MARKER = 0xFD, 0xFE
V2_HEADER_LEN, V1_HEADER_LEN = 10, 6
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

MAX_SCAN_BYTES = 8192  # a MAVLink frame is at most 280 bytes; datagrams are MTU-sized
MAX_FRAMES = 32
MAX_FAILED_CANDIDATES = 8

_MARKER = re.compile(b"[\xfd\xfe]")


class DatagramFrames(NamedTuple):
    """What one datagram held: the decoded messages, the count of rejected pieces (junk
    runs, truncated frames, bad CRCs or signatures, bad flags, unknown ids) and of good frames
    skipped undecoded because nobody here handles their message id."""
    messages: list
    rejected: int
    ignored: int = 0


def frame_length(data, start: int) -> int | None:
    """The length of the frame whose marker is at ``data[start]`` (None: the header is cut
    off or carries unknown incompatibility flags)."""
    n = len(data)
    if data[start] == V2_MARKER:
        if start + 3 > n:
            return None
        flags = data[start + 2]
        if flags & ~IFLAG_SIGNED:
            return None
        return (V2_HEADER_LEN + data[start + 1] + CRC_LEN
                + (SIGNATURE_LEN if flags & IFLAG_SIGNED else 0))
    if start + 2 > n:
        return None
    return V1_HEADER_LEN + data[start + 1] + CRC_LEN


def message_id(data, start: int) -> int:
    """The message id in the header of the frame at ``data[start]`` (whole header present)."""
    if data[start] == V2_MARKER:
        return data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
    return data[start + 5]


def crc_ok(data, start: int, size: int) -> bool:
    """Is the CRC of the frame at ``data[start:start + size]`` right (crc_extra included)?
    False for a message id the dialect does not know."""
    msg_type = mav.mavlink_map.get(message_id(data, start))
    if msg_type is None:
        return False
    sig = SIGNATURE_LEN if data[start] == V2_MARKER and data[start + 2] & IFLAG_SIGNED else 0
    end = start + size - CRC_LEN - sig
    crc = mav.x25crc(data[start + 1:end])
    crc.accumulate(bytes([msg_type.crc_extra]))
    return crc.crc == data[end] | data[end + 1] << 8


def decode_datagram(decoder, data: bytes, wanted: frozenset | None = None) -> DatagramFrames:
    """Every frame of ``data`` that ``decoder`` (a pymavlink ``MAVLink``) accepts. A frame
    whose id is not in ``wanted`` (None: all) is only CRC-checked and skipped (a flood of
    messages nobody handles then costs a CRC each, not a decode)."""
    data = data[:MAX_SCAN_BYTES]
    n = len(data)
    msgs: list = []
    rejected = failed = ignored = 0
    i = 0
    while i < n and len(msgs) < MAX_FRAMES and failed < MAX_FAILED_CANDIDATES:
        m = _MARKER.search(data, i)
        if m is None:
            rejected += 1  # trailing junk
            break
        j = m.start()
        if j > i:
            rejected += 1  # a junk run before the marker
        size = frame_length(data, j)
        if size is None or j + size > n:
            rejected += 1
            failed += 1
            i = j + 1
            continue
        if wanted is not None and message_id(data, j) not in wanted:
            if crc_ok(data, j, size):
                ignored += 1
                i = j + size
            else:
                rejected += 1
                failed += 1
                i = j + 1
            continue
        msg = _decode_one(decoder, data, j, size)
        if msg is None:
            rejected += 1
            failed += 1
            i = j + 1
            continue
        msgs.append(msg)
        i = j + size
    return DatagramFrames(msgs, rejected, ignored)


def _decode_one(decoder, data: bytes, start: int, size: int):
    frame = bytearray(data[start:start + size])
    signing = decoder.signing
    stream = None
    if (frame[0] == V2_MARKER and frame[2] & IFLAG_SIGNED
            and signing.secret_key is not None):
        stream = (frame[-SIGNATURE_LEN], frame[5], frame[6])  # (link id, system, component)
        before = signing.stream_timestamps.get(stream)
    try:
        msg = decoder.decode(frame)
    except Exception:  # noqa: BLE001 - pymavlink raises MAVError and struct/value errors
        msg = None
    if stream is not None and (msg is None or not getattr(msg, "_signed", False)):
        if before is None:
            signing.stream_timestamps.pop(stream, None)
        else:
            signing.stream_timestamps[stream] = before
    if msg is not None and msg.get_type().startswith("UNKNOWN_"):
        return None  # an id this dialect does not know (its CRC cannot be checked)
    return msg
