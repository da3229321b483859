"""COMMAND_LONG / COMMAND_INT -> Autopilot calls -> COMMAND_ACK, as PX4 answers them.

Pure: :class:`CommandHandler` turns one command into a :class:`CommandOutcome` (the MAV_RESULT,
status texts, and the messages a REQUEST_MESSAGE asked for); the wall time for duplicate
detection is an argument. Unused params arrive as NaN (PX4) or 0; both mean "not set".
A retransmission of an accepted command (the same command and params as the sender's last
one, within :data:`DUPLICATE_WINDOW_S`) is ACKed again and not executed again; a refused one
is judged afresh (the state that refused it may have changed), and so is a command repeated
after another one (set LOITER, set LAND, set LOITER: three requests).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

from autopilot.commander import FlightMode, Severity, UnknownModeError
from missions.frames import geodetic_to_ned

DUPLICATE_WINDOW_S = 1.0
MAX_RECENT = 64  # senders whose last command is remembered for duplicate detection
KILL_MAGIC = 21196

ACCEPTED = mav.MAV_RESULT_ACCEPTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED
TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT, normalised. For COMMAND_INT, ``p5``/``p6`` are the
    degrees of x/y (1e7 scaled on the wire) and ``p7`` is z."""
    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float
    p6: float
    p7: float
    frame: int | None
    src: tuple[int, int]

    @classmethod
    def from_message(cls, msg) -> "Command":
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "COMMAND_INT":
            return cls(int(msg.command), msg.param1, msg.param2, msg.param3, msg.param4,
                       msg.x * 1e-7, msg.y * 1e-7, float(msg.z), int(msg.frame), src)
        return cls(int(msg.command), msg.param1, msg.param2, msg.param3, msg.param4,
                   msg.param5, msg.param6, msg.param7, None, src)

    @property
    def key(self):
        return (self.src, self.command, self.frame,
                tuple(_bits(p) for p in (self.p1, self.p2, self.p3, self.p4, self.p5,
                                         self.p6, self.p7)))


def _bits(x: float):
    return "nan" if math.isnan(x) else x


def unset(x: float) -> bool:
    return x is None or math.isnan(x) or x == 0.0


@dataclass
class CommandOutcome:
    result: int
    texts: list[tuple[Severity, str]] = field(default_factory=list)
    send: list = field(default_factory=list)  # message objects, or ids to send (int)


class CommandHandler:
    """Executes commands on an :class:`~autopilot.vehicle.Autopilot`.

    ``request_message(msg_id, param2)`` is a callback into the endpoint that returns the
    messages a REQUEST_MESSAGE asks for (None: not available); ``set_interval(msg_id, us)``
    changes a stream; both are per link, so they are passed per call."""

    def __init__(self, autopilot):
        self.ap = autopilot
        self._recent: dict = {}
        self.executed = 0
        # MAV_CMD_DO_SET_MISSION_CURRENT: fn(param1, param2) -> (MAV_RESULT, reason, messages),
        # set by the mission service; without it the command is UNSUPPORTED.
        self.set_mission_current = None

    def handle(self, msg, now_s: float, request_message, set_interval) -> CommandOutcome:
        cmd = Command.from_message(msg)
        key, src = cmd.key, cmd.src
        last = self._recent.get(src)
        if (last is not None and last[0] == key and now_s - last[1] < DUPLICATE_WINDOW_S
                and cmd.command not in _ALWAYS_RUN):
            return CommandOutcome(last[2].result)  # a retransmission: ACK again, do not redo
        out = self._execute(cmd, request_message, set_interval)
        self.executed += 1
        self._recent.pop(src, None)
        if out.result == ACCEPTED:  # a refused command is judged afresh when it comes again
            self._recent[src] = (key, now_s, out)
            while len(self._recent) > MAX_RECENT:  # a flood of senders cannot grow it
                del self._recent[next(iter(self._recent))]
        return out

    # ------------------------------------------------------------------ dispatch
    def _execute(self, c: Command, request_message, set_interval) -> CommandOutcome:
        ap = self.ap
        n = c.command
        inf = [i for i, p in enumerate((c.p1, c.p2, c.p3, c.p4, c.p5, c.p6, c.p7), 1)
               if math.isinf(p)]
        if inf:  # NaN means "not set"; no command has a use for an infinite value
            return CommandOutcome(DENIED, [(Severity.WARNING,
                                            f"Command {n} denied: param{inf[0]} is infinite")])
        if n == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if c.p1 == 1.0:
                return _from_result(ap.arm())
            if c.p1 == 0.0 or math.isnan(c.p1):
                if c.p2 == KILL_MAGIC:
                    return _from_result(ap.kill())
                return _from_result(ap.disarm(force=False))
            return CommandOutcome(DENIED, [(Severity.WARNING, f"Arm: bad param1 {c.p1!r}")])
        if n == mav.MAV_CMD_NAV_TAKEOFF:
            return _from_result(ap.takeoff())
        if n == mav.MAV_CMD_NAV_LAND:
            return _from_result(ap.land())
        if n == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return _from_result(ap.rtl())
        if n == mav.MAV_CMD_DO_SET_MODE:
            try:
                mode = FlightMode.from_main_sub(c.p2, 0 if math.isnan(c.p3) else c.p3)
            except UnknownModeError as e:
                return CommandOutcome(DENIED, [(Severity.WARNING, f"Mode change denied: {e}")])
            return _from_result(ap.set_mode(mode))
        if n == mav.MAV_CMD_MISSION_START:
            return _from_result(ap.set_mode(FlightMode.AUTO_MISSION))
        if n == mav.MAV_CMD_DO_SET_MISSION_CURRENT and self.set_mission_current is not None:
            result, why, msgs = self.set_mission_current(c.p1, c.p2)
            return CommandOutcome(result, [(Severity.WARNING, why)] if why else [], list(msgs))
        if n == mav.MAV_CMD_DO_REPOSITION:
            return self._reposition(c)
        if n == mav.MAV_CMD_DO_CHANGE_SPEED:
            return self._change_speed(c)
        if n == mav.MAV_CMD_DO_FLIGHTTERMINATION:
            if c.p1 >= 0.5:
                return _from_result(ap.terminate())
            return CommandOutcome(ACCEPTED)
        if n == mav.MAV_CMD_GET_HOME_POSITION:
            return self._request(mav.MAVLINK_MSG_ID_HOME_POSITION, 0.0, request_message)
        if n == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0.0, request_message)
        if n == mav.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(c.p1) or not 0 <= c.p1 < 1 << 24:
                return CommandOutcome(DENIED)
            return self._request(int(c.p1), c.p2, request_message)
        if n == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(c.p1) and 0 <= c.p1 < 1 << 24 and math.isfinite(c.p2)):
                return CommandOutcome(DENIED)
            ok = set_interval(int(c.p1), float(c.p2))
            return CommandOutcome(ACCEPTED if ok else DENIED)
        return CommandOutcome(UNSUPPORTED)

    @staticmethod
    def _request(msg_id: int, p2: float, request_message) -> CommandOutcome:
        msgs = request_message(msg_id, p2)
        if msgs is None:
            return CommandOutcome(UNSUPPORTED)
        if not msgs:
            return CommandOutcome(TEMP_REJECTED)
        return CommandOutcome(ACCEPTED, send=list(msgs))

    def _reposition(self, c: Command) -> CommandOutcome:
        ap = self.ap
        est, origin = ap.estimate, ap.estimator.origin
        if est is None or origin is None:
            return CommandOutcome(TEMP_REJECTED, [(Severity.WARNING,
                                                   "Reposition denied: no position yet")])
        vals = (c.p5, c.p6, c.p7)
        if c.frame is not None and c.frame not in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT,
                                                   mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                   mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return CommandOutcome(UNSUPPORTED, [(Severity.WARNING,
                                                 f"Reposition: frame {c.frame} unsupported")])
        if any(math.isinf(v) for v in vals):
            return CommandOutcome(DENIED, [(Severity.WARNING, "Reposition: non-finite target")])
        target = est.position_ned_m.copy()
        if not (unset(c.p5) and unset(c.p6)):
            if not (-90 <= c.p5 <= 90 and -180 <= c.p6 <= 180):
                return CommandOutcome(DENIED, [(Severity.WARNING, "Reposition: bad lat/lon")])
            n, e, _ = geodetic_to_ned(c.p5, c.p6, origin[2], *origin)
            target[0], target[1] = n, e
        if not math.isnan(c.p7):
            alt = c.p7
            if c.frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                home_down = float(ap.home_ned_m[2]) if ap.home_ned_m is not None else 0.0
                target[2] = home_down - alt
            else:
                target[2] = origin[2] - alt
        yaw = None if math.isnan(c.p4) else float(c.p4)
        if c.p1 > 0 and math.isfinite(c.p1):  # ground speed
            try:
                self._cruise_change(c.p1)
            except Exception:  # noqa: BLE001 - a bad speed must not stop the reposition
                pass
        return _from_result(ap.reposition(target, yaw), say=True)

    def _change_speed(self, c: Command) -> CommandOutcome:
        if not math.isfinite(c.p2) and not math.isnan(c.p2):
            return CommandOutcome(DENIED, [(Severity.WARNING, "Change speed: not finite")])
        try:
            applied = self._cruise_change(c.p2)
        except ValueError as e:
            return CommandOutcome(DENIED, [(Severity.WARNING, f"Change speed denied: {e}")])
        return CommandOutcome(ACCEPTED if applied else TEMP_REJECTED)

    def _cruise_change(self, speed_mps: float) -> bool:
        """Apply DO_CHANGE_SPEED to the running AUTO task's cruise speed (PX4 changes the
        cruise speed of the current navigation, not the parameter)."""
        task = getattr(self.ap, "_task", None)
        cruise = getattr(task, "cruise", None)
        if cruise is None:
            return False
        cruise.change(speed_mps)
        return True


# Requests whose reply is a message: answer every copy (the client wants the message).
_ALWAYS_RUN = {mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_GET_HOME_POSITION,
               mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES}


def _from_result(r, say: bool = False) -> CommandOutcome:
    """ACCEPTED or DENIED. The commander already queues a STATUSTEXT with the reason of
    every refusal; ``say`` adds one for refusals that do not pass through it."""
    if r:
        return CommandOutcome(ACCEPTED)
    return CommandOutcome(DENIED, [(Severity.CRITICAL, r.reason or "command denied")]
                          if say else [])
