"""MAVLink parameter protocol (v1, component 1), PX4 encoding, plus persistence.

Pure: :class:`ParamProtocol` turns PARAM_* requests into the messages to send; it reads no
clock (the save scheduling takes ``now_s`` from the endpoint). Encoding as PX4: a parameter
declared ``is_int`` goes out as MAV_PARAM_TYPE_INT32 with the integer's bytes copied into the
float field; every other as REAL32. Refusals answer PARAM_ERROR (DOES_NOT_EXIST,
VALUE_OUT_OF_RANGE), which MAVSDK understands, followed by a PARAM_VALUE of the unchanged value
(so a client that does not know PARAM_ERROR stops resending) and a STATUSTEXT with the reason.
"""
from __future__ import annotations

import logging
import math
import struct
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from autopilot.commander import Severity
from autopilot.paramfile import save_param_file
from autopilot.params import ParamError, ParamStore, declarations

log = logging.getLogger("mavrace.mavlink")

FTP_NAK = 129
FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS, FTP_OPEN_FILE_RO = 1, 2, 4
FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 7, 10
FTP_PAYLOAD_LEN = 251

INT_TYPES = {mav.MAV_PARAM_TYPE_UINT8, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_UINT16,
             mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_UINT32, mav.MAV_PARAM_TYPE_INT32}
SAVE_MIN_INTERVAL_S = 0.5
LIST_BURST = 40  # PARAM_VALUEs per poll while streaming a list


def int_to_wire(value: int) -> float:
    """PX4's bytewise encoding: the int32's bytes read as a float32."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\0", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0].strip()


class ParamProtocol:
    """Answers PARAM_REQUEST_LIST / _READ / PARAM_SET for one :class:`ParamStore`."""

    def __init__(self, params: ParamStore, save_path: Path | None = None):
        self.params = params
        self.save_path = save_path
        self._names = params.names()
        self._index = {n: i for i, n in enumerate(self._names)}
        self._decls = declarations()
        self._dirty = False
        self._last_save_s: float | None = None
        self.saves = 0

    @property
    def count(self) -> int:
        return len(self._names)

    def value_message(self, name: str):
        decl = self._decls[name]
        v = self.params[name]
        if decl.is_int:
            wire, ptype = int_to_wire(int(v)), mav.MAV_PARAM_TYPE_INT32
        else:
            wire, ptype = float(v), mav.MAV_PARAM_TYPE_REAL32
        return mav.MAVLink_param_value_message(name.encode(), wire, ptype, self.count,
                                               self._index[name])

    def list_names(self) -> list[str]:
        return list(self._names)

    def read(self, msg) -> list:
        """PARAM_REQUEST_READ: by name when param_index is -1, else by index."""
        idx = int(msg.param_index)
        if idx >= 0:
            if idx >= self.count:
                return [self._error(msg, b"", idx, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)]
            return [self.value_message(self._names[idx])]
        name = _name(msg.param_id)
        if name not in self._index:
            return [self._error(msg, name.encode()[:16], -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)]
        return [self.value_message(name)]

    def set(self, msg) -> tuple[list, list[tuple[Severity, str]]]:
        """PARAM_SET: (messages to send, status texts)."""
        name = _name(msg.param_id)
        if name not in self._index:
            why = f"Parameter {name!r} does not exist"
            return [self._error(msg, name.encode()[:16], -1,
                                mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)], [(Severity.WARNING, why)]
        decl = self._decls[name]
        raw = float(msg.param_value)
        value = wire_to_int(raw) if int(msg.param_type) in INT_TYPES else raw
        if not decl.is_int and int(msg.param_type) in INT_TYPES:
            value = float(value)
        if isinstance(value, float) and not math.isfinite(value):
            return self._refuse(msg, name, f"{name}: {value!r} is not finite")
        try:
            self.params.set(name, value)
        except ParamError as e:
            return self._refuse(msg, name, str(e))
        self._dirty = True
        return [self.value_message(name)], []

    def refuse(self, msg, code: int, with_value: bool = True) -> list:
        """A PARAM_SET or PARAM_REQUEST_READ refused before it is looked at (e.g. unsigned
        while signing is on): PARAM_ERROR ``code``, then, for a set of an existing name, the
        unchanged PARAM_VALUE (``with_value``; never for a refused read)."""
        name = _name(msg.param_id)
        idx = self._index.get(name, -1)
        out = [self._error(msg, name.encode()[:16], idx, code)]
        if idx >= 0 and with_value:
            out.append(self.value_message(name))
        return out

    def _refuse(self, msg, name: str, why: str):
        out = [self._error(msg, name.encode(), self._index[name],
                           mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE), self.value_message(name)]
        return out, [(Severity.WARNING, f"Param set rejected: {why}")]

    def _error(self, msg, name: bytes, index: int, code: int):
        return mav.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                               name, index, code)

    # ------------------------------------------------------------------ persistence
    def non_default(self) -> dict[str, float]:
        return {n: v for n, v in self.params.as_dict().items()
                if n in self._decls and v != self._decls[n].default}

    def maybe_save(self, now_s: float, force: bool = False) -> bool:
        """Save the non-default values when a set is pending, at most every
        SAVE_MIN_INTERVAL_S (always when ``force``). Returns whether it wrote."""
        if self.save_path is None or not self._dirty:
            return False
        if not force and self._last_save_s is not None and \
                now_s - self._last_save_s < SAVE_MIN_INTERVAL_S:
            return False
        save_param_file(self.save_path, self.non_default(),
                        header="mavrace autopilot parameters (non-default), saved on change")
        self._dirty = False
        self._last_save_s = now_s
        self.saves += 1
        return True


def ftp_nak(payload) -> bytes | None:
    """The FILE_TRANSFER_PROTOCOL payload that refuses the request in ``payload`` (None for a
    payload too short to be one). MAVProxy asks for the parameter file over MAVLink FTP
    first; a NAK makes it fall back to PARAM_REQUEST_LIST at once."""
    payload = bytes(bytearray(payload))
    if len(payload) < 12:
        return None
    seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
    if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS, FTP_OPEN_FILE_RO):
        err = FTP_ERR_FILE_NOT_FOUND  # nothing to open, nothing open; still a NAK
    else:
        err = FTP_ERR_UNKNOWN_COMMAND
    reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0)
    return (reply + bytes([err])).ljust(FTP_PAYLOAD_LEN, b"\0")
