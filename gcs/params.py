"""``mavrace param``: parameters over MAVLink (MAVSDK's Param plugin), and parameter files.

Types come from the vehicle: MAVSDK answers WRONG_TYPE when a name is read as the other type,
so a read tries REAL32 and then INT32. Files are the autopilot's ``NAME VALUE`` format
(:mod:`autopilot.paramfile`): ``save`` writes every value the vehicle reports, ``load`` sets
each line and reports what changed.
"""
from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from autopilot.paramfile import load_param_file, save_param_file
from gcs.link import LinkError, LinkTimeout, Vehicle


class ParamCommandError(LinkError):
    pass


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float
    is_int: bool

    def text(self) -> str:
        return str(int(self.value)) if self.is_int else f"{shortest_float32(self.value):g}"


def _result(e) -> str:
    return getattr(getattr(e, "result", None), "name", str(e))


async def get(v: Vehicle, name: str) -> ParamValue:
    from mavsdk.plugins.param import ParamError
    try:
        return ParamValue(name, float(await v.param.get_param_float(name)), False)
    except ParamError as e:
        if _result(e) != "WRONG_TYPE":
            raise _error(v, "read", name, e) from None
    try:
        return ParamValue(name, float(await v.param.get_param_int(name)), True)
    except ParamError as e:
        raise _error(v, "read", name, e) from None


def _error(v: Vehicle, what: str, name: str, e) -> LinkError:
    r = _result(e)
    if r in ("TIMEOUT", "NO_SYSTEM", "CONNECTION_ERROR"):
        return LinkTimeout(f"cannot {what} {name}: no answer from the vehicle at {v.url}")
    if r == "DOES_NOT_EXIST":
        return ParamCommandError(f"the vehicle has no parameter {name!r}")
    return ParamCommandError(f"cannot {what} {name}: {r.lower().replace('_', ' ')}")


async def set_value(v: Vehicle, name: str, value: float) -> tuple[ParamValue, ParamValue]:
    """Set ``name``; returns (old, new) as the vehicle reports them. A refusal carries the
    autopilot's reason (its STATUSTEXT: the range it violates)."""
    from mavsdk.plugins.param import ParamError
    old = await get(v, name)
    if not math.isfinite(value):
        raise ParamCommandError(f"{name}: {value!r} is not a finite number")
    if old.is_int and float(value) != int(value):
        raise ParamCommandError(f"{name} is an integer parameter; {value!r} is not an integer")
    t0 = time.monotonic() - 0.05
    try:
        if old.is_int:
            await v.param.set_param_int(name, int(value))
        else:
            await v.param.set_param_float(name, float(value))
    except ParamError as e:
        err = _error(v, "set", name, e)
        if isinstance(err, LinkTimeout):
            raise err from None
        reason = await v._reason_since(t0, str(err), keywords=(name.lower(),))
        raise ParamCommandError(f"{name} = {value:g} refused: {reason}") from None
    return old, await get(v, name)


async def list_all(v: Vehicle) -> dict[str, ParamValue]:
    from mavsdk.plugins.param import ParamError
    try:
        allp = await v.param.get_all_params()
    except ParamError as e:
        raise _error(v, "list", "parameters", e) from None
    out = {p.name: ParamValue(p.name, float(p.value), True) for p in allp.int_params}
    out.update({p.name: ParamValue(p.name, float(p.value), False) for p in allp.float_params})
    return dict(sorted(out.items()))


def shortest_float32(x: float) -> float:
    """The shortest decimal that reads back as the same float32 (0.07, not
    0.07000000029802322): what the vehicle holds, written as a person would."""
    want = struct.pack("<f", x)
    for digits in range(6, 10):
        y = float(f"{x:.{digits}g}")
        if struct.pack("<f", y) == want:
            return y
    return x


async def save(v: Vehicle, path: Path) -> int:
    values = await list_all(v)
    save_param_file(path, {n: (p.value if p.is_int else shortest_float32(p.value))
                           for n, p in values.items()},
                    header=f"mavrace param save from {v.url}, {len(values)} parameters")
    return len(values)


async def load(v: Vehicle, path: Path) -> tuple[list[tuple[ParamValue, ParamValue]], list[str]]:
    """Upload a parameter file: (changes, errors). Unchanged values are not sent."""
    wanted = load_param_file(path)  # ParamFileError on a malformed file
    current = await list_all(v)
    changes, errors = [], []
    for name, value in wanted.items():
        cur = current.get(name)
        if cur is None:
            errors.append(f"{path}: the vehicle has no parameter {name!r}")
            continue
        same = cur.value == value if cur.is_int else math.isclose(
            cur.value, value, rel_tol=1e-6, abs_tol=1e-9)
        if same:
            continue
        try:
            changes.append(await set_value(v, name, value))
        except ParamCommandError as e:
            errors.append(str(e))
    return changes, errors
