"""System identification: fly the SITL airframe and fit the training model's parameters.

The JSBSim model (:class:`sitl.physics.Multirotor`, ``sitl/airframes/<name>``) is flown the
way a learned policy will fly it: body-rate and collective-thrust commands through the
autopilot's own rate controller and mixer (:mod:`autopilot.control.rate`,
:mod:`autopilot.control.mixer`), control at 250 Hz on 500 Hz physics, all on ground truth.
An excitation pilot (:class:`ExcitationPilot`) mixes random velocity targets (which tilt the
vehicle up to 60 deg), random yaw rates, thrust pulses, full-thrust bursts of up to 0.8 s
(fast climbs and dives, so that air flows through the rotors at up to ~28 m/s) and short
rate steps, far above the ground. From the log, least squares and small grid searches fit
(the model is documented in :mod:`policy.env.params`):

1. the rate loop, per axis: the second-order response (wn, zeta) from rate setpoint to rate;
2. the drag d1, d2 by least squares on the accelerometer's body x and y specific force
   (no thrust there), then the rotor-speed lag tau (grid) and, for each tau, a1 .. e by
   least squares on the body z specific force less that drag;
3. the mass: the engines' summed thrust (what a thrust stand reports) against the
   accelerometer's thrust part;
4. the rotor-mode torque: angular acceleration against the lagged per-motor thrusts' torque
   and the rate (gain K and damping c per axis).

A second log with another seed validates the fit: the batched model
(:class:`policy.env.dynamics.QuadBatch`) is started from the logged state every 0.5 s and
flown open loop for 1 s on the logged commands; position, velocity, attitude and rate errors
are reported.

Command: ``python -m policy.sysid --airframe racer5`` writes ``policy/identified/racer5.json``.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from autopilot.control.airframes import airframe_params
from autopilot.control.attitude import AttitudeControl
from autopilot.control.mixer import QuadXMixer
from autopilot.control.quat import bodyz_yaw_to_quat, yaw_of
from autopilot.control.rate import RateControl
from autopilot.params import ParamStore
from missions.course import Pose
from missions.frames import GRAVITY_MPS2, quat_to_rotmat
from policy.env.dynamics import TORQUE_ROWS, QuadBatch, second_order_coeffs
from policy.env.params import QuadParams, params_path, save_params
from sitl.airframe import load_airframe
from sitl.physics import LBF, Multirotor

CONTROL_HZ = 250.0
PHYSICS_HZ = 500.0
START_DOWN_M = -150.0  # far above the ground: nothing but air


# --------------------------------------------------------------------------- the flight
class ExcitationPilot:
    """Random but bounded manoeuvres on ground truth. ``command(t, state)`` returns
    ``(thrust_norm, rates_sp_frd_radps)``; seeded, no clock inside."""

    def __init__(self, seed: int, params: ParamStore, accel_per_thrust_mps2: float = 60.0,
                 max_speed_mps: float = 28.0):
        self.rng = np.random.default_rng(seed)
        self.att = AttitudeControl.from_params(params)
        self.k_thr = accel_per_thrust_mps2
        self.max_speed = max_speed_mps
        self.seg_end = -1.0
        self._new_segment(0.0, np.zeros(3))

    def _new_segment(self, t: float, p: np.ndarray) -> None:
        rng = self.rng
        kind = rng.uniform()
        self.rate_mode = kind < 0.45
        if kind < 0.3:  # a rate step
            self.seg_end = t + rng.uniform(0.06, 0.22)
            self.rates = (rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(-4, 4))
            self.thrust = rng.uniform(0.1, 0.8)
            return
        if self.rate_mode:  # a thrust burst, up to full thrust, holding the attitude: fast
            self.seg_end = t + rng.uniform(0.1, 0.8)  # climbs give the rotors high inflow
            self.rates = (0.0, 0.0, 0.0)
            self.thrust = rng.uniform(0.4, 1.0)
            return
        self.seg_end = t + rng.uniform(0.3, 1.0)
        d = rng.normal(size=3)
        d[2] *= 0.3
        d /= np.linalg.norm(d)
        self.v_target = d * rng.uniform(0.0, self.max_speed)
        self.v_target[2] = np.clip(self.v_target[2], -6.0, 6.0)
        self.yaw_rate = rng.uniform(-3, 3) if rng.uniform() < 0.5 else 0.0
        self.thr_mult = rng.uniform(0.75, 1.25) if rng.uniform() < 0.5 else 1.0
        self.v_gain = rng.uniform(1.0, 4.0)

    def command(self, t: float, p, v, q, w) -> tuple[float, tuple[float, float, float]]:
        if t >= self.seg_end:
            self._new_segment(t, p)
        tilt_cos = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
        if self.rate_mode and tilt_cos > 0.2:
            return self.thrust, self.rates
        # velocity mode: altitude pulled back towards the start height
        vt = self.v_target.copy()
        vt[2] -= 0.5 * (p[2] - START_DOWN_M)
        a = self.v_gain * (vt - np.asarray(v))
        a_norm = np.linalg.norm(a)
        if a_norm > 25.0:
            a *= 25.0 / a_norm
        thrust_vec = a - np.array([0.0, 0.0, GRAVITY_MPS2])  # what the rotors must give
        up = -thrust_vec[2]
        horiz = math.hypot(thrust_vec[0], thrust_vec[1])
        max_tilt = math.radians(60.0)
        if up < 2.0 or math.atan2(horiz, up) > max_tilt:  # keep the tilt below 60 deg
            up = max(up, 2.0)
            scale = up * math.tan(max_tilt) / max(horiz, 1e-9)
            if scale < 1.0:
                thrust_vec[:2] *= scale
            thrust_vec[2] = -up
        mag = float(np.linalg.norm(thrust_vec))
        body_z = tuple(-thrust_vec / mag)
        self.att.set_setpoint(bodyz_yaw_to_quat(body_z, yaw_of(tuple(q))), self.yaw_rate)
        rates = self.att.update(tuple(q))
        thr = float(np.clip(mag / self.k_thr * self.thr_mult, 0.05, 1.0))
        return thr, rates


@dataclass(frozen=True)
class FlightLog:
    """One identification flight at the control rate. Row k: the state at ``t[k]`` and the
    command then applied until ``t[k+1]``. Arrays (K, ...): world NED, body FRD."""
    dt_s: float
    t: np.ndarray
    pos: np.ndarray  # (K, 3)
    vel: np.ndarray  # (K, 3)
    quat: np.ndarray  # (K, 4)
    omega: np.ndarray  # (K, 3)
    spec_force: np.ndarray  # (K, 3) body, what an ideal accelerometer reads
    thr_cmd: np.ndarray  # (K,)
    rates_sp: np.ndarray  # (K, 3)
    motor_thrust: np.ndarray  # (K, 4) the mixer's per-motor thrust fractions
    engine_thrust_n: np.ndarray  # (K,) summed engine thrust reported by JSBSim


def fly(airframe_name: str, seconds: float, seed: int) -> FlightLog:
    """Fly the excitation pilot on the JSBSim airframe; returns the log."""
    airframe = load_airframe(airframe_name)
    params = ParamStore(airframe_params(airframe_name))
    sim = Multirotor(airframe, 47.397742, 8.545594, 488.0, Pose(0.0, 0.0, START_DOWN_M, 0.0),
                     physics_hz=PHYSICS_HZ, seed=seed)
    rate, mixer = RateControl.from_params(params), QuadXMixer.from_params(params)
    pilot = ExcitationPilot(seed, params)
    pm = sim.fdm.get_property_manager()
    thrust_nodes = [pm.get_node(f"propulsion/engine[{i}]/thrust-lbs", False)
                    for i in range(airframe.motor_count)]
    dt = 1.0 / CONTROL_HZ
    n_phys = int(round(PHYSICS_HZ / CONTROL_HZ))
    k_total = int(seconds * CONTROL_HZ)
    rows = {k: [] for k in ("pos", "vel", "quat", "omega", "sf", "thr", "rsp", "mt", "et")}
    for k in range(k_total):
        st = sim.state()
        p, v, q, w = (st._position_ned_m, st._velocity_ned_mps, st._quat_wxyz,
                      st._rates_frd_radps)
        thr, rsp = pilot.command(k * dt, np.array(p), v, q, w)
        torque = rate.update(w, rsp, dt, False)
        motors = mixer.mix(thr, *torque)
        rate.set_saturation(mixer.sat_pos, mixer.sat_neg)
        for key, val in (("pos", p), ("vel", v), ("quat", q), ("omega", w),
                         ("sf", st._specific_force_frd_mps2), ("thr", thr), ("rsp", rsp),
                         ("mt", mixer.motor_thrust),
                         ("et", sum(n.get_double_value() for n in thrust_nodes) * LBF)):
            rows[key].append(val)
        sim.set_motors(motors)
        sim.step(n_phys)
        if sim.diverged():
            raise RuntimeError(f"identification flight diverged at {k * dt:.2f} s")
    a = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    return FlightLog(dt, np.arange(k_total) * dt, a["pos"], a["vel"], a["quat"], a["omega"],
                     a["sf"], a["thr"], a["rsp"], a["mt"], a["et"])


# --------------------------------------------------------------------------- fits
def lag_filter(u: np.ndarray, tau_s: float, dt_s: float, x0=None) -> np.ndarray:
    """First-order lag ``x[k+1] = x[k] + (1 - exp(-dt/tau)) (u[k] - x[k])``; x[0] = x0 or
    u[0]. Works on (K,) or (K, m)."""
    alpha = -math.expm1(-dt_s / tau_s)
    x = np.empty_like(u)
    x[0] = u[0] if x0 is None else x0
    for k in range(1, len(u)):
        x[k] = x[k - 1] + alpha * (u[k - 1] - x[k - 1])
    return x


def simulate_rate_loop(u: np.ndarray, w0: float, wn: np.ndarray, zeta: np.ndarray,
                       dt_s: float) -> np.ndarray:
    """Second-order rate response to setpoints ``u`` (K,) for every (wn, zeta) candidate
    (arrays of one shape S); returns (K,) + S."""
    p00, p01, p10, p11, g0, g1 = second_order_coeffs(wn, zeta, dt_s)
    x0 = np.full(p00.shape, float(w0))
    x1 = np.zeros(p00.shape)
    out = np.empty((len(u),) + p00.shape)
    for k in range(len(u)):
        out[k] = x0
        x0, x1 = p00 * x0 + p01 * x1 + g0 * u[k], p10 * x0 + p11 * x1 + g1 * u[k]
    return out


def fit_rate_loop(log: FlightLog) -> tuple[list[float], list[float], list[float]]:
    """Per axis (roll, pitch, yaw): (wn, zeta) minimizing the rate RMSE; returns the two
    lists and the RMSE (rad/s)."""
    wn_grid, z_grid = np.meshgrid(np.linspace(10.0, 310.0, 76), np.linspace(0.3, 4.0, 75),
                                  indexing="ij")
    wns, zetas, rmses = [], [], []
    for ax in range(3):
        pred = simulate_rate_loop(log.rates_sp[:, ax], log.omega[0, ax], wn_grid, z_grid,
                                  log.dt_s)
        err = np.sqrt(((pred - log.omega[:, ax, None, None]) ** 2).mean(axis=0))
        i, j = np.unravel_index(np.argmin(err), err.shape)
        # refine around the best grid point
        wf, zf = np.meshgrid(np.linspace(wn_grid[max(i - 1, 0), 0], wn_grid[min(i + 1, 75), 0], 21),
                             np.linspace(z_grid[0, max(j - 1, 0)], z_grid[0, min(j + 1, 74)], 21),
                             indexing="ij")
        pred = simulate_rate_loop(log.rates_sp[:, ax], log.omega[0, ax], wf, zf, log.dt_s)
        err = np.sqrt(((pred - log.omega[:, ax, None, None]) ** 2).mean(axis=0))
        i, j = np.unravel_index(np.argmin(err), err.shape)
        wns.append(float(wf[i, j]))
        zetas.append(float(zf[i, j]))
        rmses.append(float(err[i, j]))
    return wns, zetas, rmses


def _body(log: FlightLog, world: np.ndarray) -> np.ndarray:
    """World vectors (K, 3) in body axes."""
    rot = np.array([quat_to_rotmat(q) for q in log.quat])
    return np.einsum("kji,kj->ki", rot, world)


def fit_drag(log: FlightLog) -> tuple[float, float, float]:
    """Drag from the body x and y specific force (no thrust there):
    ``f = -(d1 + d2 |v|) v``, least squares with d1 >= 0. Returns d1, d2 and the RMSE."""
    v_b = _body(log, log.vel)
    speed = np.linalg.norm(log.vel, axis=1)
    a = np.concatenate([np.stack([-v_b[:, i], -speed * v_b[:, i]], axis=1) for i in (0, 1)])
    y = np.concatenate([log.spec_force[:, 0], log.spec_force[:, 1]])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    if coef[0] < 0:  # no physical linear drag: fit the quadratic term alone
        coef = np.array([0.0, float(a[:, 1] @ y / (a[:, 1] @ a[:, 1]))])
    rmse = float(np.sqrt(((a @ coef - y) ** 2).mean()))
    return float(coef[0]), float(coef[1]), rmse


def rotor_speed_lag(thrust_frac: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    """Lagged rotor speed fraction: the motors follow ``sqrt(thrust fraction)`` with a
    first-order lag (thrust ~ rotor speed squared)."""
    return lag_filter(np.sqrt(np.maximum(thrust_frac, 0.0)), tau_s, dt_s)


def fit_thrust(log: FlightLog, d1: float, d2: float) -> dict:
    """Grid over the rotor-speed lag tau; at each, a1, a2, b, b3, c, e by least squares on the body z
    specific force less the fitted drag, with ``thr = s^2`` for the lagged rotor speed s of
    every motor (the mixer's per-motor thrust fractions). Returns the best fit and its RMSE."""
    v_b = _body(log, log.vel)
    speed = np.linalg.norm(log.vel, axis=1)
    v_ax = -v_b[:, 2]
    v_ip = np.hypot(v_b[:, 0], v_b[:, 1])
    y = log.spec_force[:, 2] + (d1 + d2 * speed) * v_b[:, 2]  # thrust part only
    best = None
    for tau in np.linspace(0.005, 0.06, 56):
        s = rotor_speed_lag(log.motor_thrust, float(tau), log.dt_s)  # (K, 4)
        t = s * s
        a = np.stack([-t.mean(axis=1), -(t * t).mean(axis=1), v_ax * s.mean(axis=1),
                      v_ax * (t * s).mean(axis=1), v_ax * np.abs(v_ax),
                      -v_ip * s.mean(axis=1)], axis=1)
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        rmse = float(np.sqrt(((a @ coef - y) ** 2).mean()))
        if best is None or rmse < best["rmse"]:
            best = {"tau": float(tau), "coef": coef, "rmse": rmse, "f": -(a @ coef)}
    return best


def fit_mass(log: FlightLog, d1: float, d2: float) -> float:
    """Mass: the engines' summed thrust (N, what a thrust stand or ESC telemetry reports)
    against the accelerometer's thrust part (body z specific force less the fitted drag),
    least squares."""
    v_b = _body(log, log.vel)
    speed = np.linalg.norm(log.vel, axis=1)
    y = -(log.spec_force[:, 2] + (d1 + d2 * speed) * v_b[:, 2])
    return float((log.engine_thrust_n @ y) / (y @ y))


def fit_torque(log: FlightLog, tau_s: float) -> tuple[list[float], list[float], list[float]]:
    """Rotor mode: angular acceleration = K * torque(lagged motor thrust) - c * rate, per
    axis by least squares. Returns K, c and the RMSE (rad/s^2)."""
    s = rotor_speed_lag(log.motor_thrust, tau_s, log.dt_s)
    torque = (s * s) @ TORQUE_ROWS.T.astype(float)  # (K, 3)
    alpha = (log.omega[2:] - log.omega[:-2]) / (2 * log.dt_s)
    ks, cs, rmses = [], [], []
    for ax in range(3):
        a = np.stack([torque[1:-1, ax], -log.omega[1:-1, ax]], axis=1)
        coef, *_ = np.linalg.lstsq(a, alpha[:, ax], rcond=None)
        ks.append(float(coef[0]))
        cs.append(float(max(coef[1], 0.0)))
        rmses.append(float(np.sqrt(((a @ coef - alpha[:, ax]) ** 2).mean())))
    return ks, cs, rmses


def identify(airframe_name: str = "racer5", seconds: float = 120.0,
             seed: int = 1) -> tuple[QuadParams, FlightLog]:
    """Fly and fit; returns the parameters (fit errors in ``fit``) and the log."""
    log = fly(airframe_name, seconds, seed)
    wn, zeta, rate_rmse = fit_rate_loop(log)
    d1, d2, drag_rmse = fit_drag(log)
    th = fit_thrust(log, d1, d2)
    a1, a2, b, b3, c, e = (float(x) for x in th["coef"])
    mass = fit_mass(log, d1, d2)
    k_t, c_t, torque_rmse = fit_torque(log, th["tau"])
    airframe = load_airframe(airframe_name)
    speed = np.linalg.norm(log.vel, axis=1)
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (log.quat[:, 1] ** 2 + log.quat[:, 2] ** 2),
                                        -1, 1)))
    params = QuadParams(
        airframe=airframe_name, mass_kg=mass, gravity_mps2=GRAVITY_MPS2,
        thrust_lin_mps2=a1, thrust_quad_mps2=a2, thrust_inflow_per_s=b, thrust_inflow2_per_m=c,
        thrust_inflow3_per_s=b3, thrust_translift_per_s=e,
        thrust_tau_s=th["tau"], rate_wn_radps=tuple(wn), rate_zeta=tuple(zeta),
        drag_lin_per_s=d1, drag_quad_per_m=d2, torque_gain_radps2=tuple(k_t),
        rate_damping_per_s=tuple(c_t), collision_radius_m=airframe.collision_radius_m,
        fit={"command": f"python -m policy.sysid --airframe {airframe_name} "
                        f"--seconds {seconds:g} --seed {seed}",
             "flight_s": seconds, "samples": int(len(log.t)), "control_hz": CONTROL_HZ,
             "physics_hz": PHYSICS_HZ, "max_speed_mps": float(speed.max()),
             "max_tilt_deg": float(tilt.max()),
             "rate_rmse_radps": rate_rmse, "spec_force_rmse_z_mps2": th["rmse"],
             "spec_force_rmse_xy_mps2": drag_rmse, "torque_rmse_radps2": torque_rmse})
    return params, log


# --------------------------------------------------------------------------- validation
def validate(params: QuadParams, log: FlightLog, mode: str = "rates", window_s: float = 1.0,
             every_s: float = 0.5) -> dict:
    """Fly the batched model open loop from the logged state on the logged commands, one
    window every ``every_s``; errors after ``window_s / 2`` and ``window_s``."""
    dt, n_win = log.dt_s, int(round(window_s / log.dt_s))
    starts = np.arange(0, len(log.t) - n_win - 1, int(round(every_s / dt)))
    batch = QuadBatch(len(starts), params, dt, 1, mode=mode)
    motors = rotor_speed_lag(log.motor_thrust, params.thrust_tau_s, dt)
    c = rotor_speed_lag(log.thr_cmd, params.thrust_tau_s, dt)
    alpha = np.gradient(log.omega, dt, axis=0)
    batch.set_state(np.arange(len(starts)), log.pos[starts].T, log.vel[starts].T,
                    log.quat[starts].T, log.omega[starts].T, alpha[starts].T, c[starts],
                    motors[starts].T, np.zeros(len(starts), bool))
    out, half = {}, n_win // 2
    rate_err = []
    for j in range(n_win):
        idx = starts + j
        if mode == "rates":
            cmd = np.vstack([log.thr_cmd[idx], log.rates_sp[idx].T]).astype(np.float32)
        else:
            cmd = np.sqrt(np.maximum(log.motor_thrust[idx].T, 0.0)).astype(np.float32)
        batch.step(cmd)
        ref = starts + j + 1
        rate_err.append(np.linalg.norm(batch.omega.T - log.omega[ref], axis=1))
        if j + 1 in (half, n_win):
            key = f"{(j + 1) * dt:.2f}s"
            pe = np.linalg.norm(batch.pos.T - log.pos[ref], axis=1)
            ve = np.linalg.norm(batch.vel.T - log.vel[ref], axis=1)
            dots = np.abs(np.einsum("ij,ji->i", log.quat[ref], batch.quat))
            ae = np.degrees(2 * np.arccos(np.clip(dots, -1, 1)))
            out[key] = {"pos_err_m_median": float(np.median(pe)),
                        "pos_err_m_p90": float(np.percentile(pe, 90)),
                        "vel_err_mps_median": float(np.median(ve)),
                        "vel_err_mps_p90": float(np.percentile(ve, 90)),
                        "att_err_deg_median": float(np.median(ae)),
                        "att_err_deg_p90": float(np.percentile(ae, 90))}
    out["rate_err_radps_rms"] = float(np.sqrt(np.mean(np.square(rate_err))))
    out["windows"] = int(len(starts))
    return out


# --------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.sysid", description=__doc__.split("\n")[0])
    ap.add_argument("--airframe", default="racer5", help="SITL airframe (sitl/airframes/NAME)")
    ap.add_argument("--seconds", type=float, default=120.0, help="identification flight, s")
    ap.add_argument("--seed", type=int, default=1, help="excitation seed (validation: seed+1)")
    ap.add_argument("--out", type=Path, default=None,
                    help="parameter file (default policy/identified/AIRFRAME.json)")
    args = ap.parse_args(argv)
    try:
        params, _ = identify(args.airframe, args.seconds, args.seed)
        check = fly(args.airframe, min(args.seconds, 60.0), args.seed + 1)
    except (ValueError, RuntimeError) as e:
        print(f"sysid: {e}", file=sys.stderr)
        return 2
    val = {"rates": validate(params, check, "rates"), "rotor": validate(params, check, "rotor")}
    params = replace(params, fit={**params.fit, "validation": val})
    out = args.out or params_path(args.airframe)
    save_params(params, out)
    f = params.fit
    print(f"identified {args.airframe} from {f['flight_s']:g} s of flight "
          f"(max {f['max_speed_mps']:.1f} m/s, tilt {f['max_tilt_deg']:.0f} deg) -> {out}")
    print(f"  mass {params.mass_kg:.3f} kg, static thrust {params.thrust_max_n:.1f} N "
          f"(a1 {params.thrust_lin_mps2:.2f}, a2 {params.thrust_quad_mps2:.2f} m/s^2), "
          f"inflow b {params.thrust_inflow_per_s:.3f}, b3 {params.thrust_inflow3_per_s:.3f} 1/s, "
          f"c {params.thrust_inflow2_per_m:.4f} 1/m, e {params.thrust_translift_per_s:.3f} 1/s, "
          f"hover thrust "
          f"{params.hover_thrust_norm:.3f}")
    print(f"  thrust lag {params.thrust_tau_s * 1e3:.1f} ms; drag d1 {params.drag_lin_per_s:.4f} "
          f"1/s, d2 {params.drag_quad_per_m:.4f} 1/m; specific force rmse "
          f"z {f['spec_force_rmse_z_mps2']:.3f}, xy {f['spec_force_rmse_xy_mps2']:.3f} m/s^2")
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        print(f"  {ax:5s} rate loop wn {params.rate_wn_radps[i]:.1f} rad/s zeta "
              f"{params.rate_zeta[i]:.2f} (rmse {f['rate_rmse_radps'][i]:.3f} rad/s); rotor "
              f"K {params.torque_gain_radps2[i]:.0f} rad/s^2 c {params.rate_damping_per_s[i]:.2f}"
              f" 1/s (rmse {f['torque_rmse_radps2'][i]:.1f} rad/s^2)")
    for mode, v in val.items():
        for key in ("0.50s", "1.00s"):
            e = v[key]
            print(f"  validation {mode:5s} open loop {key}: position {e['pos_err_m_median']:.3f}"
                  f" m (p90 {e['pos_err_m_p90']:.3f}), velocity {e['vel_err_mps_median']:.3f} "
                  f"m/s (p90 {e['vel_err_mps_p90']:.3f}), attitude {e['att_err_deg_median']:.2f}"
                  f" deg (p90 {e['att_err_deg_p90']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
