"""Identified quadrotor dynamics and their domain randomization: the data the batched model
(:mod:`policy.env.dynamics`) reads.

:class:`QuadParams` holds what :mod:`policy.sysid` identified from the SITL airframe (JSBSim
``sitl/airframes/<name>``, flown through the autopilot's own rate controller and mixer). All
quantities are per unit mass where the model needs accelerations, so the model never divides
by the mass; ``mass_kg`` and ``thrust_max_n`` are kept for the reader and the checkpoint
metadata. Frames: world NED, body FRD (:mod:`missions.frames`).

The model they parameterize (one drone; ``s`` is the rotors' speed fraction, so that
``s^2`` is the thrust fraction: the mixer's per-motor thrust, and collectively the
autopilot's ``RatesSetpoint.thrust_norm``)::

    specific thrust   f = a1 s^2 + a2 s^4 - v_ax (b s + b3 s^3) - c v_ax |v_ax| + e v_ip s
                      (>= 0, along -z body); v_ax = -z_body . v (air flowing down through
                      the discs, m/s), v_ip the speed in the disc plane
    motor lag         ds / dt = (sqrt(thrust_norm) - s) / tau_thrust
    rate loop         w'' = wn^2 (w_cmd - w) - 2 zeta wn w'            (per body axis)
    drag              a_drag = -(d1 + d2 |v|) v
    rotor mode        w' = K torque_norm(s_i^2) - c w,  s_i = lagged rotor speed fractions

The parameter file is JSON (``policy/identified/<airframe>.json``), written by
``python -m policy.sysid`` and loaded by :func:`load_params`.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

IDENTIFIED_DIR = Path(__file__).resolve().parent.parent / "identified"


class ParamsError(ValueError):
    """A dynamics parameter file is missing, unreadable or invalid."""


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class QuadParams:
    """Identified dynamics of one airframe (see the module docstring for the model)."""
    airframe: str
    mass_kg: float
    gravity_mps2: float
    thrust_lin_mps2: float  # a1: static specific thrust per unit thrust fraction
    thrust_quad_mps2: float  # a2: per thrust fraction^2
    thrust_inflow_per_s: float  # b: loss per m/s of axial inflow, times the speed fraction
    thrust_tau_s: float  # first-order lag of the rotor speed (motors spinning up or down)
    rate_wn_radps: Vec3  # rate loop natural frequency, roll, pitch, yaw
    rate_zeta: Vec3  # rate loop damping ratio
    drag_lin_per_s: float  # d1
    drag_quad_per_m: float  # d2
    torque_gain_radps2: Vec3  # rotor mode: angular acceleration per unit normalized torque
    rate_damping_per_s: Vec3  # rotor mode: angular rate damping
    collision_radius_m: float  # the referee's sphere (sitl airframe.yaml)
    thrust_inflow2_per_m: float = 0.0  # c: loss per (m/s)^2 of axial inflow
    thrust_inflow3_per_s: float = 0.0  # b3: loss per m/s of axial inflow, times s^3
    thrust_translift_per_s: float = 0.0  # e: gain per m/s of in-plane speed, times s
    fit: dict[str, Any] = field(default_factory=dict)  # provenance and fit errors

    @property
    def thrust_max_n(self) -> float:
        """Static collective thrust at thrust_norm = 1."""
        return self.mass_kg * (self.thrust_lin_mps2 + self.thrust_quad_mps2)

    @property
    def hover_thrust_norm(self) -> float:
        """thrust_norm that holds a hover (no inflow, no drag)."""
        a1, a2, g = self.thrust_lin_mps2, self.thrust_quad_mps2, self.gravity_mps2
        if abs(a2) < 1e-9:
            return g / a1
        return (-a1 + math.sqrt(a1 * a1 + 4.0 * a2 * g)) / (2.0 * a2)

    def to_json_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Randomization:
    """Domain randomization around the identified values, drawn per episode.

    Each ``*_frac`` scales its parameter by a factor uniform in ``[1 - frac, 1 + frac]``;
    ``disturbance_mps2`` is the bound of a constant random acceleration per episode (wind,
    trim error), uniform in a ball; ``start_jitter_m`` / ``start_yaw_jitter_deg`` perturb the
    initial pose; ``obs_pos_bias_m`` (a constant per episode, uniform in a ball) and
    ``obs_vel_noise_mps`` (white, per step) perturb what the policy observes - the
    estimator's errors in flight (0.3 m of GPS wander, 0.1-0.15 m/s) - not the physics. Zero everywhere (:meth:`none`) flies the identified model exactly.
    """
    thrust_frac: float = 0.06
    inflow_frac: float = 0.3
    thrust_tau_frac: float = 0.3
    rate_wn_frac: float = 0.15
    rate_zeta_frac: float = 0.15
    drag_frac: float = 0.3
    torque_frac: float = 0.1
    disturbance_mps2: float = 0.3
    start_jitter_m: float = 0.2
    start_yaw_jitter_deg: float = 10.0
    obs_pos_bias_m: float = 0.4  # observed position off by a constant, uniform in a ball
    obs_vel_noise_mps: float = 0.1  # white noise (std) on the observed velocity

    @classmethod
    def none(cls) -> "Randomization":
        return cls(**{f.name: 0.0 for f in fields(cls)})

    def to_json_dict(self) -> dict[str, float]:
        return asdict(self)


def params_path(airframe: str) -> Path:
    return IDENTIFIED_DIR / f"{airframe}.json"


def params_from_dict(data: dict[str, Any], source: str = "<params>") -> QuadParams:
    """Build and validate :class:`QuadParams` from a parsed parameter file."""
    if not isinstance(data, dict):
        raise ParamsError(f"{source}: expected a JSON object")
    names = {f.name for f in fields(QuadParams)}
    missing = sorted(names - set(data) - {"fit", "thrust_inflow2_per_m", "thrust_inflow3_per_s",
                                          "thrust_translift_per_s"})
    if missing:
        raise ParamsError(f"{source}: missing field(s) {', '.join(missing)}")
    unknown = sorted(set(data) - names)
    if unknown:
        raise ParamsError(f"{source}: unknown field(s) {', '.join(unknown)}")
    kw: dict[str, Any] = {}
    for f in fields(QuadParams):
        if f.name not in data:
            continue
        v = data[f.name]
        if f.name in ("airframe",):
            if not isinstance(v, str):
                raise ParamsError(f"{source}: field '{f.name}': must be a string")
        elif f.name == "fit":
            if not isinstance(v, dict):
                raise ParamsError(f"{source}: field 'fit': must be an object")
        elif f.type == "Vec3":  # the annotation, a string under postponed evaluation
            if not (isinstance(v, (list, tuple)) and len(v) == 3 and all(_finite(x) for x in v)):
                raise ParamsError(f"{source}: field '{f.name}': must be 3 finite numbers")
            v = tuple(float(x) for x in v)
        else:
            if not _finite(v):
                raise ParamsError(f"{source}: field '{f.name}': must be a finite number")
            v = float(v)
        kw[f.name] = v
    p = QuadParams(**kw)
    for name in ("mass_kg", "gravity_mps2", "thrust_lin_mps2", "thrust_tau_s",
                 "collision_radius_m"):
        if getattr(p, name) <= 0:
            raise ParamsError(f"{source}: field '{name}': must be > 0")
    if min(p.rate_wn_radps) <= 0 or min(p.rate_zeta) <= 0:
        raise ParamsError(f"{source}: fields 'rate_wn_radps', 'rate_zeta': must be > 0")
    if p.thrust_lin_mps2 + p.thrust_quad_mps2 <= p.gravity_mps2:
        raise ParamsError(f"{source}: the thrust cannot lift the vehicle")
    return p


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def load_params(airframe_or_path: str | Path = "racer5") -> QuadParams:
    """Load an identified parameter file, by airframe name or by path."""
    p = Path(airframe_or_path)
    path = p if p.suffix == ".json" or p.exists() else params_path(str(airframe_or_path))
    try:
        text = path.read_text()
    except OSError as e:
        raise ParamsError(f"{path}: cannot read the dynamics parameters ({e.strerror}); "
                          f"run `python -m policy.sysid` to identify them") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ParamsError(f"{path}: not valid JSON ({e})") from None
    return params_from_dict(data, str(path))


def save_params(params: QuadParams, path: str | Path) -> None:
    Path(path).write_text(json.dumps(params.to_json_dict(), indent=2) + "\n")
