"""Navigator names <-> the ``NAV_RACER`` parameter, from the autopilot's own registry.

The registry (:data:`autopilot.navigator.REGISTRY`) is the one the autopilot flies from, so a
navigator registered there appears here too. ``mavrace policy set`` writes ``NAV_RACER``; the
autopilot's switcher reads it on every navigator update, so the change takes effect at the
next control cycle, in flight as well (an id it does not know flies the waypoint racer, with a
STATUSTEXT saying so).
"""
from __future__ import annotations

from autopilot.navigator import NAV_RACER, REGISTRY
from gcs.link import Vehicle
from gcs.params import get, set_value

# Best first: what `mavrace demo` flies (circle8). The PPO racer beats the waypoint racer
# there: 20 of 20 clean through the autopilot and SITL, 6.25 s against 16.27 s
# (docs/results.md).
DEMO_PREFERENCE = ("ppo", "waypoint")


class NavigatorNameError(ValueError):
    pass


def registry() -> dict[int, str]:
    return REGISTRY.ids()


def resolve(name_or_id: str) -> tuple[int, str]:
    """(NAV_RACER value, display name) for a registered name or a numeric id. An id that is
    not registered is allowed (the autopilot falls back and says so); a name must exist."""
    ids = registry()
    text = str(name_or_id).strip()
    if text.lstrip("-").isdigit():
        n = int(text)
        if not 0 <= n <= 15:
            raise NavigatorNameError(f"NAV_RACER must be in 0..15, got {n}")
        return n, ids.get(n, f"id {n} (not registered)")
    for i, name in ids.items():
        if name == text:
            return i, name
    known = ", ".join(f"{n} ({i})" for i, n in ids.items())
    raise NavigatorNameError(f"no navigator named {text!r} (known: {known})")


def name_of(nav_id: int) -> str:
    """What flies for ``nav_id``: its name, or the fallback's for an unregistered id."""
    got, warning = REGISTRY.resolve(int(nav_id))
    name = registry()[got]
    return name if warning is None else f"{name} (fallback: {nav_id} is not registered)"


def best_available() -> str:
    ids = set(registry().values())
    for name in DEMO_PREFERENCE:
        if name in ids:
            return name
    return registry()[REGISTRY.fallback_id]


async def active(v: Vehicle) -> int:
    return int((await get(v, NAV_RACER)).value)


async def select(v: Vehicle, name_or_id: str) -> tuple[int, int]:
    """Set NAV_RACER; returns (old id, new id) as the vehicle reports them."""
    nav_id, _ = resolve(name_or_id)
    old, new = await set_value(v, NAV_RACER, nav_id)
    return int(old.value), int(new.value)
