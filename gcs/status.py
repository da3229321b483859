"""``mavrace status`` and the health wait of ``mavrace up``: what telemetry says, as data."""
from __future__ import annotations

import math
from dataclasses import dataclass

from gcs import navigators
from gcs.link import LinkTimeout, Vehicle, until
from gcs.race import px4_mode_name

MSG_SYS_STATUS, MSG_BATTERY_STATUS, MSG_EXTENDED_SYS_STATE = 1, 147, 245


@dataclass(frozen=True)
class VehicleStatus:
    url: str
    mode: str
    armed: bool
    landed_state: str
    armable: bool
    health: dict[str, bool]
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    altitude_rel_m: float
    position_ned_m: tuple[float, float, float]
    battery_v: float
    battery_pct: float
    nav_racer: int
    navigator: str
    texts: tuple[str, ...]

    def lines(self) -> list[str]:
        ok = [k for k, v in self.health.items() if v]
        bad = [k for k, v in self.health.items() if not v]
        n, e, d = self.position_ned_m
        rows = [
            ("vehicle", self.url),
            ("mode", self.mode),
            ("armed", f"{'yes' if self.armed else 'no'} ({self.landed_state.lower()})"),
            ("health", ("armable" if self.armable else "NOT armable")
             + (f"; ok: {', '.join(ok)}" if ok else "")
             + (f"; not ok: {', '.join(bad)}" if bad else "")),
            ("position", f"{self.latitude_deg:.7f} N, {self.longitude_deg:.7f} E, "
                         f"{self.altitude_amsl_m:.1f} m AMSL ({self.altitude_rel_m:.1f} m above "
                         f"home); local NED {n:.2f}, {e:.2f}, {d:.2f} m"),
            ("battery", f"{self.battery_v:.2f} V, {self.battery_pct:.0f} %"
             if math.isfinite(self.battery_v) else "unknown"),
            ("navigator", f"{self.navigator} (NAV_RACER {self.nav_racer})"),
        ]
        if self.texts:
            rows.append(("last messages", " | ".join(self.texts)))
        w = max(len(k) for k, _ in rows)
        return [f"{k:<{w}}  {v}" for k, v in rows]


async def _fresh(v: Vehicle, timeout_s: float = 3.0) -> None:
    """Until the slow streams (SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE) have arrived
    since the connection: raise their rate on this link and wait for two of each."""
    for name, msg_id in (("SYS_STATUS", MSG_SYS_STATUS), ("BATTERY_STATUS", MSG_BATTERY_STATUS),
                         ("EXTENDED_SYS_STATE", MSG_EXTENDED_SYS_STATE)):
        await v.await_message(name, lambda: v.set_message_rate(msg_id, 10.0), timeout_s)
        await v.await_message(name, _nothing, timeout_s)

    async def have_position():
        return math.isfinite((await v.telemetry.position()).latitude_deg)
    try:
        await until(have_position, timeout_s, "position telemetry")
    except LinkTimeout:
        pass  # shown as nan: the vehicle has no position yet


async def _nothing() -> None:
    return None


async def vehicle_status(v: Vehicle) -> VehicleStatus:
    await _fresh(v)
    tel = v.telemetry
    h = await tel.health()
    pos = await tel.position()
    pv = await tel.position_velocity_ned()
    bat = await tel.battery()
    nav_id = await navigators.active(v)
    health = {"gyro": h.is_gyrometer_calibration_ok, "accel": h.is_accelerometer_calibration_ok,
              "mag": h.is_magnetometer_calibration_ok, "local position": h.is_local_position_ok,
              "global position": h.is_global_position_ok, "home": h.is_home_position_ok}
    return VehicleStatus(
        url=v.url, mode=px4_mode_name((await tel.flight_mode()).name),
        armed=bool(await tel.armed()), landed_state=(await tel.landed_state()).name,
        armable=bool(h.is_armable), health=health, latitude_deg=pos.latitude_deg,
        longitude_deg=pos.longitude_deg, altitude_amsl_m=pos.absolute_altitude_m,
        altitude_rel_m=pos.relative_altitude_m,
        position_ned_m=(pv.position.north_m, pv.position.east_m, pv.position.down_m),
        battery_v=bat.voltage_v, battery_pct=bat.remaining_percent, nav_racer=nav_id,
        navigator=navigators.name_of(nav_id),
        texts=tuple(t.text for t in list(v.texts)[-3:]))


async def wait_healthy(v: Vehicle, timeout_s: float) -> None:
    """Until the vehicle is armable with a global position and a home (what a race needs)."""
    tel = v.telemetry
    await v.set_message_rate(MSG_SYS_STATUS, 10.0)

    async def healthy():
        h = await tel.health()
        return h.is_armable and h.is_global_position_ok and h.is_home_position_ok
    await until(healthy, timeout_s, "the vehicle to report healthy (armable, global "
                                    "position, home)", period_s=0.1)
