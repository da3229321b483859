"""Per-airframe parameter overrides, like PX4's airframe files.

``<name>.yaml`` holds ``params: {NAME: value, ...}``: the values in which an airframe differs
from the declared defaults (which are tuned for racer5). :func:`airframe_params` returns them
as a dict for ``ParamStore(overrides)``; every name and value is validated by the store.
"""
from __future__ import annotations

from pathlib import Path

import yaml

AIRFRAME_PARAMS_DIR = Path(__file__).resolve().parent


class AirframeParamsError(ValueError):
    """No parameter file for that airframe, or the file is malformed."""


def airframe_params(name: str) -> dict[str, float]:
    path = AIRFRAME_PARAMS_DIR / f"{name}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in AIRFRAME_PARAMS_DIR.glob("*.yaml"))
        raise AirframeParamsError(f"no control parameters for airframe {name!r} "
                                  f"(known: {', '.join(known)})")
    try:
        data = yaml.safe_load(path.read_text()) or {}
        params = data.get("params") or {}
        if not isinstance(params, dict):
            raise TypeError("'params' must be a mapping")
        return {str(k): float(v) for k, v in params.items()}
    except (yaml.YAMLError, TypeError, ValueError, AttributeError) as e:
        raise AirframeParamsError(f"{path}: {e}") from None
