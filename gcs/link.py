"""The ground station's MAVLink link: a MAVSDK (v4, native binding) system with typed errors.

:class:`Vehicle` is an async context manager around one ``Mavsdk`` instance listening where the
autopilot sends (``udpin://0.0.0.0:PORT``, PX4 SITL style). It discovers the autopilot, keeps
the status texts it sends, and turns MAVSDK's failures into :class:`LinkError` subclasses that
carry one readable sentence: :class:`VehicleUnreachable` names the address tried,
:class:`CommandDenied` carries the autopilot's own reason from its STATUSTEXT.

Both of the autopilot's links (API 14540+N and ground station 14550+N) carry the same service,
so a second ``mavrace`` command (``policy set`` during a race) simply takes the port the first
one left free: :func:`listen_url` picks it.
"""
from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import deque
from dataclasses import dataclass

from gcs.stack import udp_port_free

log = logging.getLogger("mavrace.gcs")

SYSTEM_ID, COMPONENT_ID = 1, 1  # the autopilot's (autopilot/mavlink/endpoint.py)
DEFAULT_CONNECT_TIMEOUT_S = 10.0
DENIAL_TEXT_WAIT_S = 1.0  # how long a refused command waits for the STATUSTEXT with its reason


class LinkError(RuntimeError):
    """Something the vehicle link could not do; ``str()`` is one sentence for the user."""


class VehicleUnreachable(LinkError):
    pass


class CommandDenied(LinkError):
    """The autopilot refused a command; ``reason`` is its STATUSTEXT (or MAVSDK's result)."""

    def __init__(self, what: str, reason: str):
        self.what, self.reason = what, reason
        super().__init__(f"{what} refused by the autopilot: {reason}")


class LinkTimeout(LinkError):
    pass


@dataclass(frozen=True)
class StatusText:
    wall_s: float  # time.monotonic() when it arrived
    severity: str  # MAVSDK's StatusTextType name: INFO, WARNING, CRITICAL, ...
    text: str


def listen_url(ports: tuple[int, ...]) -> str:
    """``udpin://0.0.0.0:P`` for the first of ``ports`` nobody on this machine holds."""
    for p in ports:
        if udp_port_free(p):
            return f"udpin://0.0.0.0:{p}"
    raise LinkError(f"UDP ports {', '.join(map(str, ports))} are all held by other programs "
                    "(another ground station?); pass --connect URL")


def _quiet_mavsdk() -> None:
    """Route MAVSDK's own log lines to Python logging (debug) instead of the terminal."""
    try:
        from mavsdk.logging import log_subscribe
    except ImportError:  # pragma: no cover - older bindings
        return

    def handler(level, message, file, line):
        log.debug("mavsdk %s: %s", getattr(level, "name", level), message)
        return True
    log_subscribe(handler)


class Vehicle:
    """``async with Vehicle(url) as v:`` -- a discovered autopilot and its MAVSDK plugins."""

    def __init__(self, url: str, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S):
        self.url = url
        self.timeout_s = float(timeout_s)
        self.texts: deque[StatusText] = deque(maxlen=200)
        self._mavsdk = None
        self.system = None
        self._plugins: dict = {}
        self._text_task: asyncio.Task | None = None
        self._text_listeners: list = []

    # ------------------------------------------------------------------ lifetime
    async def __aenter__(self) -> "Vehicle":
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
        _quiet_mavsdk()
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as e:
            self._mavsdk.destroy()
            raise VehicleUnreachable(f"cannot open {self.url} ({e})") from None
        self.system = await self._mavsdk.first_autopilot(self.timeout_s)
        if self.system is None:
            self._mavsdk.destroy()
            raise VehicleUnreachable(f"no vehicle answered at {self.url} within "
                                     f"{self.timeout_s:g} s (is `mavrace up` running?)")
        self._text_task = asyncio.get_running_loop().create_task(self._collect_texts())
        return self

    async def __aexit__(self, *exc) -> None:
        if self._text_task is not None:
            self._text_task.cancel()
            try:
                await self._text_task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - closing anyway
                pass
        for p in self._plugins.values():
            destroy = getattr(p, "destroy", None)
            if destroy is not None:
                try:
                    destroy()
                except Exception:  # noqa: BLE001
                    pass
        self._plugins.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    # ------------------------------------------------------------------ plugins
    def _plugin(self, key: str, module: str, cls: str):
        if key not in self._plugins:
            mod = __import__(f"mavsdk.asyncio.plugins.{module}", fromlist=[cls])
            self._plugins[key] = getattr(mod, cls)(self.system)
        return self._plugins[key]

    @property
    def telemetry(self):
        return self._plugin("telemetry", "telemetry", "TelemetryAsync")

    @property
    def action(self):
        return self._plugin("action", "action", "ActionAsync")

    @property
    def param(self):
        return self._plugin("param", "param", "ParamAsync")

    @property
    def mission_raw(self):
        return self._plugin("mission_raw", "mission_raw", "MissionRawAsync")

    @property
    def direct(self):
        """MAVSDK's raw-message plugin, for what no other plugin covers (message rates,
        MISSION_CLEAR_ALL for the fence)."""
        return self._plugin("direct", "mavlink_direct", "MavlinkDirectAsync")

    def _message(self, name: str, fields: dict):
        from mavsdk.plugins.mavlink_direct import MavlinkMessage
        body = {"target_system": SYSTEM_ID, "target_component": COMPONENT_ID, **fields}
        return MavlinkMessage(name, 0, 0, SYSTEM_ID, COMPONENT_ID, json.dumps(body))

    async def send_message(self, name: str, **fields) -> None:
        await self.direct.send_message(self._message(name, fields))

    async def set_message_rate(self, msg_id: int, rate_hz: float, default: bool = False) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this link (the endpoint keeps rates per link):
        ``rate_hz`` > 0 that rate, <= 0 stop, ``default`` back to the vehicle's default.
        True when accepted."""
        interval_us = 0 if default else (-1 if rate_hz <= 0 else int(1e6 / rate_hz))
        cmd = self._message("COMMAND_LONG", {
            "command": 511, "confirmation": 0, "param1": msg_id, "param2": interval_us,
            "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0})
        try:
            ack = await self.direct.send_command(cmd)
        except Exception as e:  # noqa: BLE001 - MavlinkDirectError: no ack
            log.debug("SET_MESSAGE_INTERVAL %d failed: %s", msg_id, e)
            return False
        try:
            return json.loads(ack.fields_json).get("result") == 0
        except ValueError:
            return False

    async def await_message(self, name: str, send, timeout_s: float = 2.0,
                            match=lambda fields: True) -> dict | None:
        """Subscribe to ``name``, run ``await send()``, return the first matching message's
        fields (None after ``timeout_s``)."""
        gen = self.direct.subscribe_message(name)

        async def first():
            async for m in gen:
                try:
                    f = json.loads(m.fields_json)
                except ValueError:
                    continue
                if match(f):
                    return f
        task = asyncio.ensure_future(first())
        await asyncio.sleep(0)  # let the subscription start before sending
        try:
            await send()
            return await asyncio.wait_for(task, timeout_s)
        except asyncio.TimeoutError:
            return None
        finally:
            if not task.done():
                task.cancel()
                try:
                    await task
                except (asyncio.CancelledError, Exception):  # noqa: BLE001
                    pass
            await gen.aclose()

    # ------------------------------------------------------------------ status texts
    async def _collect_texts(self) -> None:
        async for st in self.telemetry.subscribe_status_text():
            t = StatusText(time.monotonic(), getattr(st.type, "name", str(st.type)), st.text)
            self.texts.append(t)
            for fn in list(self._text_listeners):
                fn(t)

    def on_text(self, fn) -> None:
        """Call ``fn(StatusText)`` for every status text from now on."""
        self._text_listeners.append(fn)

    def texts_since(self, wall_s: float) -> list[StatusText]:
        return [t for t in list(self.texts) if t.wall_s >= wall_s]

    async def _reason_since(self, wall_s: float, fallback: str, keywords=(),
                            any_warning: bool = True) -> str:
        """The status text explaining a refusal that happened after ``wall_s``: one that
        mentions a keyword, else (``any_warning``) any warning or worse; ``fallback`` when
        none comes within DENIAL_TEXT_WAIT_S."""
        deadline = time.monotonic() + DENIAL_TEXT_WAIT_S
        while True:
            texts = self.texts_since(wall_s)
            pick = [t for t in texts if any(k in t.text.lower() for k in keywords)]
            if not pick and any_warning:
                pick = [t for t in texts if t.severity in ("WARNING", "ERROR", "CRITICAL",
                                                           "ALERT", "EMERGENCY")]
            if pick:
                return "; ".join(dict.fromkeys(t.text for t in pick))
            if time.monotonic() > deadline:
                return fallback
            await asyncio.sleep(0.05)

    # ------------------------------------------------------------------ commands
    async def command(self, what: str, coro_fn, keywords=()):
        """Run ``await coro_fn()`` (a MAVSDK action); a failure becomes CommandDenied with
        the autopilot's reason (a STATUSTEXT that arrived with the refusal)."""
        from mavsdk.plugins.action import ActionError
        t0 = time.monotonic() - 0.05
        try:
            return await coro_fn()
        except ActionError as e:
            result = getattr(e.result, "name", str(e.result))
            if result in ("TIMEOUT", "NO_SYSTEM", "CONNECTION_ERROR"):
                raise LinkTimeout(f"{what}: no answer from the vehicle at {self.url} "
                                  f"({result.lower().replace('_', ' ')})") from None
            reason = await self._reason_since(t0, result.lower().replace("_", " "), keywords)
            raise CommandDenied(what, reason) from None


async def until(fn, timeout_s: float, what: str, period_s: float = 0.05):
    """Await ``fn()`` until truthy (a telemetry condition); LinkTimeout naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = await fn()
        if v:
            return v
        if time.monotonic() > deadline:
            raise LinkTimeout(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(period_s)
