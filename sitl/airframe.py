"""Airframes: a JSBSim model plus the few figures the simulator needs beside it.

Each airframe is a folder ``sitl/airframes/<name>/`` holding ``<name>.xml`` (the JSBSim model),
``airframe.yaml`` (collision radius, battery, camera mount, engine folder) and, unless the model
uses the jsbsim wheel's own engine files, an ``engine/`` folder.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jsbsim
import yaml

AIRFRAMES_DIR = Path(__file__).resolve().parent / "airframes"
DEFAULT_AIRFRAME = "racer5"


class AirframeError(ValueError):
    """An airframe is unknown or its data file is invalid."""


@dataclass(frozen=True)
class Battery:
    cells: int
    capacity_mah: float
    internal_resistance_ohm: float


@dataclass(frozen=True)
class Airframe:
    name: str
    description: str
    model_dir: Path  # the folder holding <name>.xml
    engine_dir: Path
    collision_radius_m: float
    motor_count: int
    battery: Battery
    camera_position_frd_m: tuple[float, float, float]
    camera_pitch_deg: float


def available_airframes() -> list[str]:
    return sorted(p.name for p in AIRFRAMES_DIR.iterdir() if (p / "airframe.yaml").exists())


def load_airframe(name: str) -> Airframe:
    folder = AIRFRAMES_DIR / name
    meta_file = folder / "airframe.yaml"
    if not meta_file.exists():
        raise AirframeError(f"unknown airframe {name!r} (available: "
                            f"{', '.join(available_airframes())})")
    try:
        meta = yaml.safe_load(meta_file.read_text())
        engine = meta.get("engine_dir", "engine")
        engine_dir = (Path(jsbsim.get_default_root_dir()) / "engine" if engine == "jsbsim"
                      else folder / engine)
        bat = meta["battery"]
        cam = meta.get("camera", {})
        return Airframe(
            name=name, description=str(meta.get("description", "")), model_dir=folder,
            engine_dir=engine_dir, collision_radius_m=float(meta["collision_radius_m"]),
            motor_count=int(meta.get("motor_count", 4)),
            battery=Battery(int(bat["cells"]), float(bat["capacity_mah"]),
                            float(bat["internal_resistance_ohm"])),
            camera_position_frd_m=tuple(float(x) for x in cam.get("position_frd_m", (0, 0, 0))),
            camera_pitch_deg=float(cam.get("pitch_deg", 0.0)),
        )
    except (KeyError, TypeError, ValueError, yaml.YAMLError) as e:
        raise AirframeError(f"{meta_file}: invalid airframe data ({e})") from None
