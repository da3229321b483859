"""Parameters, PX4 style: declared beside the code that reads them, validated on every set.

A module declares its parameters at import time::

    MPC_XY_P = declare("MPC_XY_P", 0.95, unit="1/s", min=0.0, max=2.0,
                       description="Proportional gain for horizontal position error")

and reads them from the :class:`ParamStore` it is given (``params["MPC_XY_P"]``), never from
a global. The registry of declarations is global (it is the schema); the values are not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


class ParamError(ValueError):
    """Unknown parameter name or a value outside its declared range."""


@dataclass(frozen=True)
class ParamDecl:
    name: str
    default: float
    unit: str
    min: float
    max: float
    description: str
    is_int: bool = False

    def validate(self, value: float) -> float:
        if isinstance(value, bool):
            value = int(value)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{self.name}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ParamError(f"{self.name}: {value!r} is not finite")
        if self.is_int:
            if v != int(v):
                raise ParamError(f"{self.name}: {value!r} is not an integer")
            v = int(v)
        if v < self.min or v > self.max:
            raise ParamError(f"{self.name}: {value!r} is outside [{self.min:g}, {self.max:g}]"
                             f"{' ' + self.unit if self.unit else ''}")
        return v


_REGISTRY: dict[str, ParamDecl] = {}


def declare(name: str, default: float, *, unit: str = "", min: float = -math.inf,
            max: float = math.inf, description: str, is_int: bool = False) -> str:
    """Declare a parameter (idempotent for an identical declaration); returns its name."""
    if len(name) > 16:
        raise ValueError(f"parameter name {name!r} is longer than MAVLink's 16 characters")
    decl = ParamDecl(name, float(default) if not is_int else int(default), unit, min, max,
                     description, is_int)
    old = _REGISTRY.get(name)
    if old is not None and old != decl:
        raise ValueError(f"parameter {name} declared twice with different definitions")
    decl.validate(decl.default)
    _REGISTRY[name] = decl
    return name


def parse_assignments(items) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` (command lines' ``--param``) -> ``{NAME: VALUE}``; a
    :class:`ParamError` names the item that is not a name, ``=`` and a number."""
    out = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        try:
            number = float(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ParamError(f"--param {item!r}: expected NAME=VALUE with a number")
        out[name.strip()] = number
    return out


def declarations() -> dict[str, ParamDecl]:
    return dict(sorted(_REGISTRY.items()))


class ParamStore:
    """The values of every declared parameter. ``on_change`` callbacks see each accepted set."""

    def __init__(self, overrides: dict[str, float] | None = None):
        self._values: dict[str, float] = {n: d.default for n, d in _REGISTRY.items()}
        self._listeners = []
        for k, v in (overrides or {}).items():
            self.set(k, v)

    def __getitem__(self, name: str) -> float:
        try:
            return self._values[name]
        except KeyError:
            decl = _REGISTRY.get(name)
            if decl is None:
                raise ParamError(f"unknown parameter {name!r}") from None
            self._values[name] = decl.default  # declared after the store was made
            return decl.default

    def set(self, name: str, value: float) -> float:
        decl = _REGISTRY.get(name)
        if decl is None:
            raise ParamError(f"unknown parameter {name!r}")
        v = decl.validate(value)
        self._values[name] = v
        for cb in self._listeners:
            cb(name, v)
        return v

    def on_change(self, callback) -> None:
        self._listeners.append(callback)

    def names(self) -> list[str]:
        for n in _REGISTRY:
            self[n]
        return sorted(self._values)

    def as_dict(self) -> dict[str, float]:
        return {n: self[n] for n in self.names()}
