"""The referee's channel as a ground station hears it: TCP 4640+N, one JSON object per line.

:class:`RefereeListener` reads the events in a background thread. :func:`verdict_from_events`
turns them into a :class:`Verdict`: from the ``result`` line when the SITL has sent it (it does
when it stops), otherwise rebuilt from the race events themselves (``gate_passed``,
``gate_missed``, ``lap_completed``, ``collision``, ``finished``), which carry everything but
the speed statistics.
"""
from __future__ import annotations

import json
import socket
import threading
import time
from dataclasses import dataclass, field


class RefereeError(RuntimeError):
    pass


RACE_KINDS = ("race_start", "gate_passed", "gate_missed", "lap_completed", "collision",
              "fence_exit", "fence_return", "goal_reached", "finished")


@dataclass(frozen=True)
class Verdict:
    """The referee's judgement of one race. ``source`` says where it came from: ``"result"``
    (the SITL's own result line) or ``"events"`` (rebuilt from the event stream)."""
    course: str
    completed: bool
    finished: bool
    gates_passed: int
    gates_total: int
    gates_missed: int
    missed_gates: tuple[tuple[int, int], ...]  # (lap, gate index)
    collisions: int
    collision_list: tuple[dict, ...]
    lap_times_s: tuple[float, ...]
    race_time_s: float | None
    max_speed_mps: float | None
    mean_speed_mps: float | None
    fence_exits: int
    sim_time_s: float | None
    source: str
    extra: dict = field(default_factory=dict, compare=False)


def verdict_from_result(res: dict) -> Verdict:
    return Verdict(
        course=res.get("course", ""), completed=bool(res.get("completed")),
        finished=bool(res.get("finished")), gates_passed=int(res.get("gates_passed", 0)),
        gates_total=int(res.get("gates_total", 0)), gates_missed=int(res.get("gates_missed", 0)),
        missed_gates=tuple(_lap_gate(x) for x in res.get("missed_gates", ())),
        collisions=int(res.get("collisions", 0)),
        collision_list=tuple(res.get("collision_list", ())),
        lap_times_s=tuple(float(x) for x in res.get("lap_times_s", ())),
        race_time_s=res.get("race_time_s"), max_speed_mps=res.get("max_speed_mps"),
        mean_speed_mps=res.get("mean_speed_mps"), fence_exits=int(res.get("fence_exits", 0)),
        sim_time_s=res.get("sim_time_s"), source="result",
        extra={k: res[k] for k in ("distance_flown_m", "airborne_time_s", "race_distance_m",
                                   "race_mean_speed_mps", "link") if k in res})


def _lap_gate(x) -> tuple[int, int]:
    """A missed gate of the result line, ``{"lap", "gate_index"}``, as (lap, gate index)."""
    if isinstance(x, dict):
        return int(x.get("lap", 0)), int(x.get("gate_index", 0))
    lap, gate = x
    return int(lap), int(gate)


def verdict_from_events(events: list[dict], course: str, gates_total: int) -> Verdict:
    """The verdict of a race from its events: the ``result`` event if present, else rebuilt.
    Rebuilt, ``completed`` is finished with no gate missed, as the referee defines it."""
    for ev in reversed(events):
        if ev.get("event") == "result":
            return verdict_from_result(ev)
    passed = [e for e in events if e.get("event") == "gate_passed"]
    missed = [e for e in events if e.get("event") == "gate_missed"]
    hits = [e for e in events if e.get("event") == "collision"]
    laps = [float(e["lap_time_s"]) for e in events if e.get("event") == "lap_completed"]
    fin = [e for e in events if e.get("event") == "finished"]
    speeds = [float(e["speed_mps"]) for e in passed if "speed_mps" in e]
    return Verdict(
        course=course, completed=bool(fin) and not missed, finished=bool(fin),
        gates_passed=len(passed), gates_total=gates_total, gates_missed=len(missed),
        missed_gates=tuple((int(e.get("lap", 0)), int(e.get("gate_index", 0))) for e in missed),
        collisions=len(hits),
        collision_list=tuple({k: v for k, v in e.items() if k != "event"} for e in hits),
        lap_times_s=tuple(laps), race_time_s=float(fin[0]["race_time_s"]) if fin else None,
        max_speed_mps=None, mean_speed_mps=None,
        fence_exits=sum(1 for e in events if e.get("event") == "fence_exit"),
        sim_time_s=max((float(e.get("time_s", 0.0)) for e in events), default=None),
        source="events", extra={"max_gate_speed_mps": max(speeds) if speeds else None})


class RefereeListener:
    """Connects to the referee port and collects its events (thread-safe list copy via
    :meth:`events`). ``on_event(ev)`` is called from the reader thread."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 10.0,
                 on_event=None):
        self.address = f"tcp:{host}:{port}"
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.create_connection((host, port), timeout=2.0)
                break
            except OSError as e:
                if time.monotonic() > deadline:
                    raise RefereeError(f"no referee at {self.address} ({e.strerror or e})") \
                        from None
                time.sleep(0.1)
        self.sock.settimeout(0.2)
        self._events: list[dict] = []
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._on_event = on_event
        self._stop = False
        self.closed = False  # the SITL closed the channel
        self._thread = threading.Thread(target=self._run, name="referee", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        buf = b""
        while not self._stop:
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    ev = json.loads(line)
                except ValueError:
                    continue
                with self._cond:
                    self._events.append(ev)
                    self._cond.notify_all()
                if self._on_event is not None:
                    try:
                        self._on_event(ev)
                    except Exception:  # noqa: BLE001 - a display error must not stop reading
                        pass
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def events(self) -> list[dict]:
        with self._lock:
            return list(self._events)

    def hello(self, timeout_s: float = 5.0) -> dict:
        """The channel's first line: ``{"event": "hello", "course", "time_s", "gates_total"}``."""
        ev = self.wait_for("hello", timeout_s)
        if ev is None:
            raise RefereeError(f"the referee at {self.address} sent no hello")
        return ev

    def wait_for(self, kind: str, timeout_s: float) -> dict | None:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for ev in self._events:
                    if ev.get("event") == kind:
                        return ev
                left = deadline - time.monotonic()
                if left <= 0 or self.closed:
                    return None
                self._cond.wait(left)

    def close(self) -> None:
        self._stop = True
        try:
            self.sock.close()
        except OSError:
            pass
        self._thread.join(timeout=2.0)


def referee_running(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False
