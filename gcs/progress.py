"""Live race progress in the terminal: referee events as lines, and a status line.

On a terminal the status line (lap, gates, collisions, speed, lap timer, mode) is redrawn in
place; into a pipe or file only the event lines and phase lines are written, so a log stays
readable. The referee's events arrive on its reader thread, telemetry on the race loop: a lock
keeps their output whole. Times are sim time (the referee's clock and the autopilot's
``time_boot_ms`` run on the same simulation clock).
"""
from __future__ import annotations

import sys
import threading
from dataclasses import dataclass


@dataclass
class LiveState:
    gates_total: int = 0
    laps: int = 1
    gates_passed: int = 0
    gates_missed: int = 0
    collisions: int = 0
    lap: int = 0  # 0-based current lap
    lap_start_s: float | None = None  # sim time the current lap started (lift-off, lap end)
    sim_time_s: float | None = None
    speed_mps: float | None = None
    mode: str = ""
    finished: bool = False


class ProgressDisplay:
    def __init__(self, stream=None, live: bool | None = None, min_period_s: float = 0.1):
        self.stream = stream or sys.stdout
        self.live = self.stream.isatty() if live is None else live
        self.state = LiveState()
        self._lock = threading.Lock()
        self._line_shown = False
        self._last_draw = -1e9
        self.min_period_s = min_period_s

    # ------------------------------------------------------------------ output
    def _write_line(self, text: str) -> None:
        with self._lock:
            if self._line_shown:
                self.stream.write("\r\x1b[2K")
                self._line_shown = False
            self.stream.write(text + "\n")
            self.stream.flush()

    def phase(self, text: str) -> None:
        self._write_line(f"race: {text}")

    def note(self, text: str) -> None:
        self._write_line(f"  {text}")

    def close(self) -> None:
        with self._lock:
            if self._line_shown:
                self.stream.write("\n")
                self.stream.flush()
                self._line_shown = False

    # ------------------------------------------------------------------ referee
    def event(self, ev: dict) -> None:
        """One referee event (called from the listener thread)."""
        s, kind, t = self.state, ev.get("event"), ev.get("time_s")
        if kind == "hello":
            s.gates_total = int(ev.get("gates_total", s.gates_total))
            return
        if kind == "race_start":
            s.lap_start_s = t
            self._write_line(f"  {_t(t)} lift-off: the race clock starts")
        elif kind == "gate_passed":
            s.gates_passed += 1
            self._write_line(f"  {_t(t)} gate {ev.get('gate_index')} passed (lap "
                             f"{int(ev.get('lap', 0)) + 1}) at {ev.get('speed_mps', 0):.1f} m/s"
                             f"   [{s.gates_passed + s.gates_missed}/{s.gates_total}]")
        elif kind == "gate_missed":
            s.gates_missed += 1
            self._write_line(f"  {_t(t)} gate {ev.get('gate_index')} MISSED (lap "
                             f"{int(ev.get('lap', 0)) + 1})")
        elif kind == "lap_completed":
            s.lap = int(ev.get("lap", 0)) + 1
            s.lap_start_s = t
            self._write_line(f"  {_t(t)} lap {s.lap} completed in "
                             f"{ev.get('lap_time_s', 0):.2f} s")
        elif kind == "collision":
            s.collisions += 1
            self._write_line(f"  {_t(t)} COLLISION with {ev.get('what')} at "
                             f"{ev.get('speed_mps', 0):.1f} m/s")
        elif kind == "finished":
            s.finished = True
            self._write_line(f"  {_t(t)} finished: race time {ev.get('race_time_s', 0):.2f} s")
        elif kind in ("fence_exit", "fence_return", "goal_reached"):
            self._write_line(f"  {_t(t)} {kind.replace('_', ' ')}")

    # ------------------------------------------------------------------ telemetry
    def tick(self, now_wall_s: float, sim_time_s: float | None, speed_mps: float | None,
             mode: str) -> None:
        s = self.state
        s.sim_time_s, s.speed_mps, s.mode = sim_time_s, speed_mps, mode
        if not self.live or now_wall_s - self._last_draw < self.min_period_s:
            return
        self._last_draw = now_wall_s
        with self._lock:
            self.stream.write("\r\x1b[2K" + self.status_line())
            self.stream.flush()
            self._line_shown = True

    def status_line(self) -> str:
        s = self.state
        laps = max(s.laps, 1)
        lap_t = (s.sim_time_s - s.lap_start_s) if (s.sim_time_s is not None
                                                   and s.lap_start_s is not None) else None
        speed = "-" if s.speed_mps is None else f"{s.speed_mps:4.1f} m/s"
        return (f"  lap {min(s.lap + 1, laps)}/{laps}  gates {s.gates_passed}/{s.gates_total}"
                f"  missed {s.gates_missed}  collisions {s.collisions}  speed {speed}"
                f"  lap timer {'-' if lap_t is None else f'{max(lap_t, 0.0):5.1f} s'}"
                f"  {s.mode}")


def _t(t) -> str:
    return "[   -   ]" if t is None else f"[{float(t):7.2f}]"
