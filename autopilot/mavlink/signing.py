"""MAVLink 2 message signing on the ground-station links: optional, off until a key is set.

Signing turns on when a key is installed, either from a key file (``mavrace-autopilot
--signing-key FILE``) or by a SETUP_SIGNING message. As PX4 does, SETUP_SIGNING is taken
unsigned only while no key is installed; once one is, a new key (or the all-zero key, which
turns signing off) must come signed with the current one, and never while armed.
``MAV_SIGN_CFG`` 0 turns signing off whatever the key (the key is kept).

While signing is on:

- every frame sent is signed (pymavlink's ``sign_outgoing``) with link id 0 and a timestamp
  that never goes backwards: at least the wall-clock time in 10 us units since 2015-01-01,
  and above every timestamp received;
- every frame received must carry a good signature (pymavlink's ``check_signature``: SHA-256
  over key, frame and timestamp; the timestamp newer than the last of its (link id, system,
  component) stream, and for a new stream no more than a minute behind ours). Replayed frames
  fail that test. HEARTBEAT and RADIO_STATUS may come unsigned;
- an unsigned or badly signed request is refused with an answer (:data:`ANSWERED`: the
  endpoint sends COMMAND_ACK DENIED, PARAM_ERROR PERMISSION_DENIED, MISSION_ACK DENIED; a
  parameter list request only the STATUSTEXT) and a rate-limited STATUSTEXT; every other
  unsigned frame is dropped by pymavlink.

Key file: PX4's layout, the 32 key bytes then the newest timestamp as a little-endian uint64
(40 bytes). A hand-made file of 32 raw bytes or 64 hex digits is accepted. It is written
atomically with mode 0600, when a key is installed, every :data:`TIMESTAMP_SAVE_S` while
signing is on and on close, so that a restart never reuses a timestamp.

The key is never logged, never a parameter, never in a STATUSTEXT and never forwarded.

Pure apart from the key file: the wall-clock time is an argument (``unix_s``).
"""
from __future__ import annotations

import logging
import struct
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from autopilot.paramfile import atomic_write
from autopilot.params import ParamStore, declare

log = logging.getLogger("mavrace.mavlink")

MAV_SIGN_CFG = declare("MAV_SIGN_CFG", 1, min=0, max=1, is_int=True,
                       description="MAVLink 2 signing: 0 off (nothing signed, unsigned frames "
                                   "accepted), 1 required once a key is installed "
                                   "(SETUP_SIGNING or --signing-key)")

KEY_LEN = 32
LINK_ID = 0
EPOCH_2015_UNIX_S = 1420070400  # MAVLink's signing epoch, 2015-01-01 00:00:00 UTC
TIMESTAMP_SAVE_S = 30.0

UNSIGNED_OK = frozenset({mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_RADIO_STATUS})
# Unsigned requests that are decoded only so that their refusal can be answered.
ANSWERED = frozenset({
    mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_PARAM_SET, mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mav.MAVLINK_MSG_ID_MISSION_COUNT,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_INT, mav.MAVLINK_MSG_ID_MISSION_ITEM,
    mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, mav.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mav.MAVLINK_MSG_ID_MISSION_REQUEST, mav.MAVLINK_MSG_ID_SETUP_SIGNING})


class SigningKeyError(ValueError):
    """A signing key file that cannot be read or holds no valid key."""


def timestamp_10us(unix_s: float) -> int:
    """MAVLink's signing timestamp for a wall-clock time (10 us units since 2015-01-01)."""
    return max(0, int((float(unix_s) - EPOCH_2015_UNIX_S) * 100_000))


def load_key_file(path: Path) -> tuple[bytes, int]:
    """(key, timestamp) from a key file (see the module docstring)."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise SigningKeyError(f"{path}: cannot be read ({e.strerror or e})") from None
    if len(data) in (KEY_LEN, KEY_LEN + 8):
        key = data[:KEY_LEN]
        ts = struct.unpack("<Q", data[KEY_LEN:])[0] if len(data) > KEY_LEN else 0
    else:
        text = data.decode("ascii", errors="replace").strip()
        try:
            key = bytes.fromhex(text)
        except ValueError:
            key = b""
        if len(key) != KEY_LEN:
            raise SigningKeyError(f"{path}: expected a {KEY_LEN}-byte key (binary, optionally "
                                  f"followed by an 8-byte timestamp, or {2 * KEY_LEN} hex "
                                  f"digits), got {len(data)} bytes")
        ts = 0
    if not any(key):
        raise SigningKeyError(f"{path}: the all-zero key is not a key (it means 'signing off')")
    return key, ts


def save_key_file(path: Path, key: bytes, timestamp: int) -> None:
    atomic_write(path, bytes(key) + struct.pack("<Q", int(timestamp)), mode=0o600)


class SigningPolicy:
    """The signing state of one endpoint. :attr:`state` is the pymavlink ``MAVLinkSigning``
    that the endpoint's decoder and every link's encoder share, so one timestamp counter and
    one table of stream timestamps serve every link and every client."""

    def __init__(self, params: ParamStore, key_path: Path | None = None):
        self.params = params
        self.key_path = None if key_path is None else Path(key_path)
        self.state = mav.MAVLinkSigning()
        self.state.link_id = LINK_ID
        self.state.allow_unsigned_callback = self._allow_unsigned
        self._key: bytes | None = None
        self._saved_timestamp = 0
        self._last_save_s: float | None = None
        self.rejected = 0  # frames refused for want of a good signature
        if self.key_path is not None and self.key_path.exists():
            self._key, ts = load_key_file(self.key_path)
            self.state.timestamp = self._saved_timestamp = ts
            log.info("MAVLink signing key loaded from %s", self.key_path)
        self.refresh()

    # ---------------------------------------------------------------- state
    @property
    def has_key(self) -> bool:
        return self._key is not None

    @property
    def active(self) -> bool:
        return self._key is not None and int(self.params[MAV_SIGN_CFG]) != 0

    def refresh(self) -> None:
        """Point pymavlink at the key while signing is on, at nothing while it is off."""
        on = self.active
        self.state.secret_key = self._key if on else None
        self.state.sign_outgoing = on

    def tick(self, unix_s: float, now_s: float) -> None:
        """Each poll: follow MAV_SIGN_CFG, keep the timestamp at least the wall clock and
        save it now and then. ``now_s`` is monotonic seconds (for the save interval)."""
        self.refresh()
        self.state.timestamp = max(self.state.timestamp, timestamp_10us(unix_s))
        if (self.active and self.key_path is not None
                and (self._last_save_s is None or now_s - self._last_save_s >= TIMESTAMP_SAVE_S)):
            self._last_save_s = now_s
            self.save()

    def save(self) -> None:
        """Write the key and the newest timestamp (nothing without a key file or a key)."""
        if self.key_path is None or self._key is None:
            return
        if self.state.timestamp != self._saved_timestamp or not self.key_path.exists():
            save_key_file(self.key_path, self._key, self.state.timestamp)
            self._saved_timestamp = self.state.timestamp

    # ---------------------------------------------------------------- checks
    def _allow_unsigned(self, _mav, msg_id: int) -> bool:
        """pymavlink's callback for a frame without a good signature: HEARTBEAT and
        RADIO_STATUS pass, the requests of :data:`ANSWERED` are decoded to be refused."""
        return msg_id in UNSIGNED_OK or msg_id in ANSWERED

    def accepts(self, msg) -> bool:
        """May ``msg`` act? Always while signing is off; then only with a good signature,
        except for :data:`UNSIGNED_OK`."""
        if not self.active or getattr(msg, "_signed", False):
            return True
        return msg.get_msgId() in UNSIGNED_OK

    def setup(self, msg, armed: bool, unix_s: float) -> tuple[bool, str]:
        """SETUP_SIGNING: install its key (the all-zero key turns signing off).
        Returns (done, a status text without the key)."""
        if self.active and not getattr(msg, "_signed", False):
            return False, "SETUP_SIGNING rejected: must be signed with the current key"
        if armed:
            return False, "SETUP_SIGNING rejected: not while armed"
        raw = msg.secret_key
        key = (bytes(raw) if isinstance(raw, (bytes, bytearray)) else bytes(bytearray(raw)))
        key = key[:KEY_LEN].ljust(KEY_LEN, b"\0")  # pymavlink strips trailing zero bytes
        if not any(key):
            self._key = None
            self.refresh()
            if self.key_path is not None and self.key_path.exists():
                self.key_path.unlink()
            log.info("MAVLink signing turned off by SETUP_SIGNING")
            return True, "MAVLink signing off"
        self._key = key
        self.state.timestamp = max(self.state.timestamp, int(msg.initial_timestamp),
                                   timestamp_10us(unix_s))
        self.state.stream_timestamps.clear()
        self.refresh()
        if self.key_path is not None:
            save_key_file(self.key_path, key, self.state.timestamp)
            self._saved_timestamp = self.state.timestamp
        log.info("MAVLink signing key installed by SETUP_SIGNING%s",
                 f" (saved to {self.key_path})" if self.key_path else " (not saved: no key file)")
        return True, "MAVLink signing on" + ("" if self.active else " (MAV_SIGN_CFG is 0)")
