"""The MAVLink mission micro-service for MISSION, FENCE and RALLY lists, as a pure core.

:class:`MissionProtocol` holds one committed item list per ``mission_type`` and answers the
mission messages of one ground-station link. It opens no socket and reads no clock: the caller
passes ``now_s`` (any monotonic seconds) into :meth:`MissionProtocol.handle` and
:meth:`MissionProtocol.poll`, and sends the returned :class:`Outgoing` messages to the sender
(``fields`` are ready for pymavlink's ``<name>_send(**fields)`` / ``<name>_encode(**fields)``).

Upload (ground station -> vehicle), as PX4 does it::

    GCS  MISSION_COUNT(count, mission_type)
    VEH  MISSION_REQUEST_INT(seq=0)            <- resent every 0.5 s, at most 5 times
    GCS  MISSION_ITEM_INT(seq=0)               (MISSION_ITEM with float x/y accepted too)
    ...                                        wrong or out-of-order seq: re-request expected
    GCS  MISSION_ITEM_INT(seq=count-1)
    VEH  MISSION_ACK(result, mission_type)     only after the last item; result from on_upload

``count == 0`` clears the list; ``count`` above ``max_items`` (and 65535) answers NO_SPACE. An
upload is atomic: the old list stays until the last item is in and ``on_upload`` accepted it.
After the retries run out the upload is cancelled (MISSION_ACK OPERATION_CANCELLED).
A repeat of the last item after the ACK (the ACK was lost) gets the same ACK again; an item
outside any upload gets MISSION_ACK INVALID_SEQUENCE, one from another ground station while an
upload runs MISSION_ACK DENIED, so every refused request is answered.

Download (vehicle -> ground station): MISSION_REQUEST_LIST -> MISSION_COUNT ->
MISSION_REQUEST_INT / MISSION_REQUEST(seq) -> MISSION_ITEM_INT / MISSION_ITEM -> the client's
MISSION_ACK. A count of 0 is valid (the client requests nothing). The client drives the
retries; any in-range request is answered from the committed list.

MISSION_CLEAR_ALL (one type, or MAV_MISSION_TYPE_ALL) -> MISSION_ACK. MISSION_SET_CURRENT(seq)
-> MISSION_CURRENT(seq) (out of range, or refused by ``on_set_current``: MISSION_CURRENT
unchanged plus a STATUSTEXT).

Validation hook: ``on_upload(mission_type, items) -> int`` (a MAV_MISSION_RESULT; 0 accepts)
is called with the complete list before it is committed (with ``()`` for a clear or a count
of 0). It may instead raise :class:`MissionRejected` (result code and a reason, which goes out
as a STATUSTEXT before the ACK). :mod:`autopilot.mavlink.race_encoding` raises subclasses of it.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields as dc_fields
from typing import Callable, NamedTuple

from pymavlink.dialects.v20 import common as mav

MISSION = mav.MAV_MISSION_TYPE_MISSION  # 0
FENCE = mav.MAV_MISSION_TYPE_FENCE  # 1
RALLY = mav.MAV_MISSION_TYPE_RALLY  # 2
ALL_TYPES = mav.MAV_MISSION_TYPE_ALL  # 255
MISSION_TYPES = (MISSION, FENCE, RALLY)

RETRY_TIMEOUT_S = 0.5  # MAVSDK's and PX4's mission item timeout
MAX_RETRIES = 5
MAX_ITEMS = 1000  # per mission type; PX4's dataman holds a few hundred to a few thousand

GLOBAL_FRAMES = frozenset({
    mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

_INT32 = (-2 ** 31, 2 ** 31 - 1)


class Outgoing(NamedTuple):
    """One message to send back to the sender: pymavlink's name (``MISSION_ACK``) and fields."""
    msg_name: str
    fields: dict


class MissionRejected(ValueError):
    """An uploaded list is refused; ``result`` is the MAV_MISSION_RESULT for the MISSION_ACK."""

    def __init__(self, result: int, reason: str, seq: int | None = None):
        self.result, self.reason, self.seq = int(result), reason, seq
        where = f"item {seq}: " if seq is not None else ""
        super().__init__(f"{where}{reason}")


def _f32(x) -> float:
    """Round to the float32 the wire carries (so packing and parsing leave an item unchanged)."""
    x = float(x)
    if not math.isfinite(x):
        return x
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


def xy_scale(frame: int) -> float:
    """MISSION_ITEM_INT x/y per MISSION_ITEM x/y: degE7 for global frames, the plain integer
    param5/6 for MAV_FRAME_MISSION, metres * 1e4 for local frames (MAVLink's definition)."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame == mav.MAV_FRAME_MISSION:
        return 1.0
    return 1e4


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One stored item, mirroring MISSION_ITEM_INT (x, y integer: degE7 in global frames).

    Floats are held as the float32 values the wire carries; NaN (PX4's "unused") compares
    equal to NaN so that an item survives pack/parse unchanged."""
    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION

    def __post_init__(self):
        for name, lo, hi in (("seq", 0, 65535), ("frame", 0, 255), ("command", 0, 65535),
                             ("current", 0, 255), ("autocontinue", 0, 255),
                             ("x", *_INT32), ("y", *_INT32), ("mission_type", 0, 255)):
            v = getattr(self, name)
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"MissionItem.{name} must be an integer in {lo}..{hi}, "
                                 f"got {v!r}")
            object.__setattr__(self, name, v)
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, _f32(getattr(self, name)))

    def _key(self) -> tuple:
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                     for v in (getattr(self, f.name) for f in dc_fields(self)))

    def __eq__(self, other) -> bool:
        return isinstance(other, MissionItem) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    # ---------------------------------------------------------------- wire conversions
    @classmethod
    def from_fields(cls, f: dict, float_xy: bool = False) -> "MissionItem":
        """From MISSION_ITEM_INT fields, or MISSION_ITEM fields with ``float_xy``.
        Raises MissionRejected (MAV_MISSION_INVALID...) on a malformed item."""
        try:
            seq, frame = int(f.get("seq", 0)), int(f.get("frame", 0))
            x, y = f.get("x", 0), f.get("y", 0)
            if float_xy:
                x, y = _scale_to_int(x, frame, 10), _scale_to_int(y, frame, 11)
            return cls(seq=seq, frame=frame, command=int(f.get("command", 0)),
                       current=int(f.get("current", 0)),
                       autocontinue=int(f.get("autocontinue", 1)),
                       param1=f.get("param1", 0.0), param2=f.get("param2", 0.0),
                       param3=f.get("param3", 0.0), param4=f.get("param4", 0.0),
                       x=int(x), y=int(y), z=f.get("z", 0.0),
                       mission_type=int(f.get("mission_type", MISSION)))
        except MissionRejected:
            raise
        except (TypeError, ValueError, OverflowError) as e:
            raise MissionRejected(mav.MAV_MISSION_INVALID, f"malformed item: {e}",
                                  f.get("seq")) from None

    def int_fields(self) -> dict:
        """MISSION_ITEM_INT fields (without the target)."""
        return {f.name: getattr(self, f.name) for f in dc_fields(self)}

    def float_fields(self) -> dict:
        """MISSION_ITEM fields (without the target): x/y as float degrees or metres."""
        d = self.int_fields()
        s = xy_scale(self.frame)
        d["x"], d["y"] = self.x / s, self.y / s
        return d


def _scale_to_int(v, frame: int, param_result: int) -> int:
    v = float(v)
    if not math.isfinite(v):
        return 0  # an unused position (NaN) has no integer form
    out = round(v * xy_scale(frame))
    if not _INT32[0] <= out <= _INT32[1]:
        raise MissionRejected(param_result, f"x/y {v!r} out of range for frame {frame}")
    return out


UploadHook = Callable[[int, tuple], int]


@dataclass
class _Upload:
    mission_type: int
    count: int
    partner: tuple[int, int]
    items: list
    last_sent_s: float
    retries: int = 0


class MissionProtocol:
    """Mission, fence and rally lists plus the upload/download state machine of one link.

    ``on_upload(mission_type, items)`` validates a complete upload (see the module docstring);
    ``on_set_current(seq)`` is told of an in-range MISSION_SET_CURRENT before it takes
    effect and may refuse it by raising :class:`MissionRejected`. ``items(t)`` returns
    the committed list of a type; ``current_seq`` the current mission item; ``mission_state``
    (a MISSION_STATE, set by the navigator's owner) goes into MISSION_CURRENT.
    """

    def __init__(self, on_upload: UploadHook | None = None,
                 on_set_current: Callable[[int], None] | None = None, *,
                 max_items: int = MAX_ITEMS, retry_timeout_s: float = RETRY_TIMEOUT_S,
                 max_retries: int = MAX_RETRIES):
        if not 0 < max_items < 65535:
            raise ValueError(f"max_items must be in 1..65534, got {max_items}")
        self.on_upload = on_upload
        self.on_set_current = on_set_current
        self.max_items = max_items
        self.retry_timeout_s = retry_timeout_s
        self.max_retries = max_retries
        self._lists: dict[int, tuple[MissionItem, ...]] = {t: () for t in MISSION_TYPES}
        self._upload: _Upload | None = None
        # (partner, mission_type, last seq, result) of the last completed upload
        self._last_ack: tuple[tuple[int, int], int, int, int] | None = None
        self.current_seq = 0
        self.mission_state: int | None = None  # None: derived (NO_MISSION / NOT_STARTED)
        self.mission_mode = 0  # MISSION_CURRENT.mission_mode (0 unknown)

    # ---------------------------------------------------------------- queries
    def items(self, mission_type: int = MISSION) -> tuple[MissionItem, ...]:
        return self._lists.get(mission_type, ())

    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    def mission_current(self) -> Outgoing:
        """The MISSION_CURRENT to stream (and to answer MISSION_SET_CURRENT with)."""
        total = len(self._lists[MISSION])
        state = self.mission_state
        if state is None:
            state = mav.MISSION_STATE_NO_MISSION if total == 0 else mav.MISSION_STATE_NOT_STARTED
        return Outgoing("MISSION_CURRENT", {"seq": self.current_seq, "total": total,
                                            "mission_state": state,
                                            "mission_mode": self.mission_mode})

    def set_items(self, mission_type: int, items) -> None:
        """Commit a list directly (the autopilot's own mission, e.g. from a course file)."""
        self._check_type(mission_type)
        items = tuple(items)
        for i, it in enumerate(items):
            if it.seq != i or it.mission_type != mission_type:
                raise ValueError(f"item {i} has seq {it.seq} / mission_type {it.mission_type}")
        self._lists[mission_type] = items
        if mission_type == MISSION:
            self.current_seq = 0

    @staticmethod
    def _check_type(t: int) -> None:
        if t not in MISSION_TYPES:
            raise ValueError(f"unknown mission_type {t}")

    # ---------------------------------------------------------------- dispatch
    def handle(self, msg_type: str, fields: dict, now_s: float, src_system: int = 0,
               src_component: int = 0) -> list[Outgoing]:
        """One received message (pymavlink's type name and ``to_dict()``-style fields) from
        (src_system, src_component). Returns what to send back; unrelated messages give []."""
        fn = self._HANDLERS.get(msg_type)
        if fn is None:
            return []
        try:
            return fn(self, fields, now_s, (int(src_system), int(src_component)))
        except (TypeError, ValueError, OverflowError):
            return []  # a malformed message (hostile input): ignored, the link keeps running

    def poll(self, now_s: float) -> list[Outgoing]:
        """Resend an unanswered MISSION_REQUEST_INT; cancel an upload after the retries."""
        up = self._upload
        if up is None or now_s - up.last_sent_s < self.retry_timeout_s:
            return []
        if up.retries >= self.max_retries:
            self._upload = None
            return [self._ack(up.partner, up.mission_type, mav.MAV_MISSION_OPERATION_CANCELLED)]
        up.retries += 1
        up.last_sent_s = now_s
        return [self._request(up)]

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _target(partner: tuple[int, int]) -> dict:
        return {"target_system": partner[0], "target_component": partner[1]}

    def _ack(self, partner, mission_type: int, result: int) -> Outgoing:
        return Outgoing("MISSION_ACK", {**self._target(partner), "type": int(result),
                                        "mission_type": int(mission_type)})

    def _request(self, up: _Upload) -> Outgoing:
        return Outgoing("MISSION_REQUEST_INT", {**self._target(up.partner),
                                                "seq": len(up.items),
                                                "mission_type": up.mission_type})

    @staticmethod
    def _statustext(text: str, severity: int = mav.MAV_SEVERITY_WARNING) -> Outgoing:
        """pymavlink wants ``text`` as bytes (at most 50)."""
        return Outgoing("STATUSTEXT", {"severity": severity,
                                       "text": text.encode("ascii", "replace")[:50]})

    def _validate(self, mission_type: int, items: tuple) -> tuple[int, str]:
        if self.on_upload is None:
            return mav.MAV_MISSION_ACCEPTED, ""
        try:
            return int(self.on_upload(mission_type, items)), ""
        except MissionRejected as e:
            return e.result, str(e)

    def _commit(self, partner, mission_type: int, items: tuple) -> list[Outgoing]:
        result, reason = self._validate(mission_type, items)
        out = []
        if result == mav.MAV_MISSION_ACCEPTED:
            self._lists[mission_type] = items
            if mission_type == MISSION:
                self.current_seq = 0
        elif reason:
            out.append(self._statustext(f"Mission rejected: {reason}"))
        out.append(self._ack(partner, mission_type, result))
        return out

    # ---------------------------------------------------------------- upload
    def _on_count(self, f: dict, now_s: float, partner) -> list[Outgoing]:
        t, count = int(f.get("mission_type", MISSION)), int(f.get("count", 0))
        if t not in MISSION_TYPES:
            return [self._ack(partner, t, mav.MAV_MISSION_UNSUPPORTED)]
        up = self._upload
        if up is not None and up.partner != partner:
            return [self._ack(partner, t, mav.MAV_MISSION_DENIED)]  # another GCS is uploading
        self._upload = None  # a new COUNT (or the client's retry of it) restarts
        self._last_ack = None
        if count >= 65535 or count > self.max_items or count < 0:
            return [self._ack(partner, t, mav.MAV_MISSION_NO_SPACE)]
        if count == 0:
            out = self._commit(partner, t, ())
            self._last_ack = None
            return out
        self._upload = _Upload(t, count, partner, [], now_s)
        return [self._request(self._upload)]

    def _on_item(self, f: dict, now_s: float, partner, float_xy: bool) -> list[Outgoing]:
        up = self._upload
        t, seq = int(f.get("mission_type", MISSION)), int(f.get("seq", -1))
        if up is None:
            last = self._last_ack
            if last is not None and last[:3] == (partner, t, seq):
                return [self._ack(partner, t, last[3])]  # our ACK was lost: say it again
            # no upload (never started, finished or cancelled): say so
            return [self._ack(partner, t, mav.MAV_MISSION_INVALID_SEQUENCE)]
        if partner != up.partner:
            return [self._ack(partner, t, mav.MAV_MISSION_DENIED)]  # another GCS is uploading
        if seq != len(up.items) or t != up.mission_type:  # out of order, a repeat, the future
            up.last_sent_s = now_s
            return [self._request(up)]
        try:
            item = MissionItem.from_fields(f, float_xy)
        except MissionRejected as e:
            self._upload = None
            return [self._statustext(f"Mission rejected: {e}"), self._ack(partner, t, e.result)]
        up.items.append(item)
        up.retries = 0
        up.last_sent_s = now_s
        if len(up.items) < up.count:
            return [self._request(up)]
        self._upload = None
        out = self._commit(partner, t, tuple(up.items))
        self._last_ack = (partner, t, up.count - 1, out[-1].fields["type"])
        return out

    def _on_item_int(self, f, now_s, partner):
        return self._on_item(f, now_s, partner, float_xy=False)

    def _on_item_float(self, f, now_s, partner):
        return self._on_item(f, now_s, partner, float_xy=True)

    # ---------------------------------------------------------------- download
    def _on_request_list(self, f: dict, now_s: float, partner) -> list[Outgoing]:
        t = int(f.get("mission_type", MISSION))
        if t not in MISSION_TYPES:
            return [self._ack(partner, t, mav.MAV_MISSION_UNSUPPORTED)]
        return [Outgoing("MISSION_COUNT", {**self._target(partner),
                                           "count": len(self._lists[t]), "mission_type": t})]

    def _on_request(self, f: dict, now_s: float, partner, as_int: bool) -> list[Outgoing]:
        t, seq = int(f.get("mission_type", MISSION)), int(f.get("seq", -1))
        if t not in MISSION_TYPES:
            return [self._ack(partner, t, mav.MAV_MISSION_UNSUPPORTED)]
        items = self._lists[t]
        if not 0 <= seq < len(items):
            return [self._ack(partner, t, mav.MAV_MISSION_INVALID_SEQUENCE)]
        item = items[seq]
        body = item.int_fields() if as_int else item.float_fields()
        return [Outgoing("MISSION_ITEM_INT" if as_int else "MISSION_ITEM",
                         {**self._target(partner), **body})]

    def _on_request_int(self, f, now_s, partner):
        return self._on_request(f, now_s, partner, as_int=True)

    def _on_request_float(self, f, now_s, partner):
        return self._on_request(f, now_s, partner, as_int=False)

    def _on_ack(self, f: dict, now_s: float, partner) -> list[Outgoing]:
        return []  # the end of a download; nothing is held open for it

    # ---------------------------------------------------------------- clear / current
    def _on_clear_all(self, f: dict, now_s: float, partner) -> list[Outgoing]:
        t = int(f.get("mission_type", MISSION))
        types = MISSION_TYPES if t == ALL_TYPES else (t,)
        if t != ALL_TYPES and t not in MISSION_TYPES:
            return [self._ack(partner, t, mav.MAV_MISSION_UNSUPPORTED)]
        if self._upload is not None and self._upload.mission_type in types:
            self._upload = None
        self._last_ack = None
        for typ in types:
            result, reason = self._validate(typ, ())
            if result != mav.MAV_MISSION_ACCEPTED:
                out = [self._statustext(f"Clear rejected: {reason}")] if reason else []
                return out + [self._ack(partner, t, result)]
        for typ in types:
            self._lists[typ] = ()
        if MISSION in types:
            self.current_seq = 0
        return [self._ack(partner, t, mav.MAV_MISSION_ACCEPTED)]

    def _on_set_current(self, f: dict, now_s: float, partner) -> list[Outgoing]:
        seq = int(f.get("seq", -1))
        if not 0 <= seq < len(self._lists[MISSION]):
            return [self._statustext(f"MISSION_SET_CURRENT: no item {seq}"),
                    self.mission_current()]
        if self.on_set_current is not None:
            try:
                self.on_set_current(seq)
            except MissionRejected as e:
                return [self._statustext(f"MISSION_SET_CURRENT {seq} refused: {e.reason}"),
                        self.mission_current()]
        self.current_seq = seq
        return [self.mission_current()]

    _HANDLERS = {
        "MISSION_COUNT": _on_count,
        "MISSION_ITEM_INT": _on_item_int,
        "MISSION_ITEM": _on_item_float,
        "MISSION_REQUEST_LIST": _on_request_list,
        "MISSION_REQUEST_INT": _on_request_int,
        "MISSION_REQUEST": _on_request_float,
        "MISSION_ACK": _on_ack,
        "MISSION_CLEAR_ALL": _on_clear_all,
        "MISSION_SET_CURRENT": _on_set_current,
    }
