"""What the commander hands back: command results and the messages a STATUSTEXT carries."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum

log = logging.getLogger("mavrace.commander")


class Severity(IntEnum):
    """MAV_SEVERITY values."""
    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


_LOG_LEVEL = {Severity.EMERGENCY: logging.CRITICAL, Severity.ALERT: logging.CRITICAL,
              Severity.CRITICAL: logging.ERROR, Severity.ERROR: logging.ERROR,
              Severity.WARNING: logging.WARNING, Severity.NOTICE: logging.INFO,
              Severity.INFO: logging.INFO, Severity.DEBUG: logging.DEBUG}


@dataclass(frozen=True)
class StatusText:
    """One message for the ground station (STATUSTEXT), stamped with the commander's clock."""
    time_us: int
    severity: Severity
    text: str

    def __str__(self) -> str:
        return self.text


def status_text(time_us: int, severity: Severity, text: str) -> StatusText:
    """Make a message and log it on ``mavrace.commander``."""
    log.log(_LOG_LEVEL[severity], "%.3f s: %s", time_us * 1e-6, text)
    return StatusText(int(time_us), Severity(severity), text)


@dataclass(frozen=True)
class Result:
    """The outcome of a command. ``reason`` says why it was refused (or what happened);
    ``details`` lists every failed check when there were several (arming)."""
    ok: bool
    reason: str = ""
    details: tuple[str, ...] = ()

    def __bool__(self) -> bool:
        return self.ok
