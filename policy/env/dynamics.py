"""Batched quadrotor dynamics for training: N drones stepped together in float32 numpy.

Arrays are component-major, ``(3, N)`` for a vector per drone, so that each component is one
contiguous row and every operation is a single vectorized numpy call. Frames: world NED,
body FRD, quaternion ``(w, x, y, z)`` body -> world (:mod:`missions.frames`).

Two command modes (the action spaces of seed 002, section 2.2):

* ``"rates"``: collective ``thrust_norm`` in [0, 1] and body rates (rad/s, FRD), as the
  autopilot's ``RatesSetpoint`` takes them. The rate loop (the autopilot's PID on the real
  motors) is the identified second-order response ``w'' = wn^2 (w_cmd - w) - 2 zeta wn w'``,
  stepped exactly (:func:`second_order_coeffs`). The rotors' speed fraction
  ``s = sqrt(thrust)`` follows ``sqrt(thrust_norm)`` through a first-order lag; as the
  mixer's airmode does, the commanded collective is pushed inside
  ``[spread, 1 - spread]``, where ``spread = |w'_roll| / K_roll + |w'_pitch| / K_pitch`` is
  the motor differential that the current angular acceleration needs (K: the rotor-mode
  torque gains), so full thrust and hard rotation are not had together.
* ``"rotor"``: four rotor speed fractions ``s_i`` in [0, 1] (PX4 quad-X order; thrust
  fraction ``s_i^2``), each lagged the same way; the normalized torques of the thrusts drive
  ``w' = K torque - c w`` (seed 002's rotor-speed mapping, section 2.2.2, identified gains).

Translation for both (see :mod:`policy.env.params`): specific thrust
``f = a1 s^2 + a2 s^4 - v_ax (b s + b3 s^3) - c v_ax |v_ax| + e v_ip s`` (per rotor,
averaged) along the body's -z axis, gravity,
linear plus
quadratic drag and a constant disturbance; semi-implicit Euler over ``substeps`` sub-steps of
one control period. The ground is the plane ``down = 0`` under the centre of mass: a drone on
it is held (no sinking, no sliding, no turning) until its thrust lifts it.
"""
from __future__ import annotations

import math

import numpy as np

from policy.env.params import QuadParams, Randomization

F32 = np.float32
# Mixer sign conventions of autopilot.control.mixer (roll, pitch, yaw rows; motors 1-4):
# t_i = thrust + R_i roll + P_i pitch + Y_i yaw, so torque_axis = mean(row_axis * t).
TORQUE_ROWS = np.array([[-1.0, 1.0, 1.0, -1.0],
                        [1.0, -1.0, 1.0, -1.0],
                        [1.0, 1.0, -1.0, -1.0]], dtype=F32) / 4.0
MODES = ("rates", "rotor")
GROUND_MAX_VERTICAL_MPS = 1.0  # the referee's ground-impact limits (sitl.referee)
GROUND_MAX_HORIZONTAL_MPS = 2.0


def second_order_coeffs(wn, zeta, dt_s: float):
    """Exact discretization of ``x' = [[0, 1], [-wn^2, -2 zeta wn]] x + [0, wn^2] u`` over
    ``dt_s`` with ``u`` held: ``x_next = P x + g u``. Returns ``(p00, p01, p10, p11, g0, g1)``,
    arrays of the broadcast shape of ``wn`` and ``zeta`` (matrix exponential by scaling and
    squaring of a Taylor series; the steady state of a constant ``u`` is ``x = [u, 0]``, so
    ``g = (I - P) [1, 0]``)."""
    wn = np.asarray(wn, dtype=float)
    zeta = np.asarray(zeta, dtype=float)
    wn, zeta = np.broadcast_arrays(wn, zeta)
    a = np.zeros(wn.shape + (2, 2))
    a[..., 0, 1] = 1.0
    a[..., 1, 0] = -wn * wn
    a[..., 1, 1] = -2.0 * zeta * wn
    m = a * dt_s
    norm = float(np.abs(m).sum(axis=-1).max()) if m.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    m = m / (2 ** s)
    eye = np.broadcast_to(np.eye(2), m.shape)
    p, term = eye.copy(), eye.copy()
    for k in range(1, 10):
        term = term @ m / k
        p = p + term
    for _ in range(s):
        p = p @ p
    return (p[..., 0, 0], p[..., 0, 1], p[..., 1, 0], p[..., 1, 1],
            1.0 - p[..., 0, 0], -p[..., 1, 0])


def specific_thrust(s, v_axial, v_inplane, k):
    """Specific thrust (m/s^2) of rotors at speed fraction ``s`` (thrust fraction ``s^2``)
    with ``v_axial`` m/s of inflow down through the discs and ``v_inplane`` m/s across them;
    ``k`` holds the coefficients ``a1 a2 b b3 c e`` (:mod:`policy.env.params`). Never
    negative."""
    t = s * s
    return np.maximum(k.a1 * t + k.a2 * t * t - v_axial * (k.b * s + k.b3 * t * s)
                      - k.c * v_axial * np.abs(v_axial) + k.e * v_inplane * s, 0.0)


class QuadBatch:
    """``n`` drones: state arrays, per-drone parameters and :meth:`step`.

    State (float32, component-major): ``pos`` (3, n) NED m, ``vel`` (3, n) NED m/s,
    ``quat`` (4, n) wxyz body -> world, ``omega`` (3, n) FRD rad/s, ``omega_dot`` (3, n)
    rad/s^2, ``thrust`` (n,) lagged rotor speed fraction, ``sqrt`` of the thrust fraction
    (rates mode), ``motors`` (4, n) lagged rotor speed fractions (rotor mode),
    ``on_ground`` (n,) bool.
    """

    def __init__(self, n: int, params: QuadParams, dt_s: float, substeps: int,
                 mode: str = "rates"):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if n < 1 or substeps < 1 or not dt_s > 0:
            raise ValueError("need n >= 1, substeps >= 1 and dt_s > 0")
        self.n, self.params, self.mode = n, params, mode
        self.dt_s, self.substeps = float(dt_s), int(substeps)
        self.h = F32(dt_s / substeps)
        self.g = F32(params.gravity_mps2)
        self.radius_m = F32(params.collision_radius_m)
        z3 = lambda: np.zeros((3, n), F32)  # noqa: E731
        self.pos, self.vel, self.omega, self.omega_dot = z3(), z3(), z3(), z3()
        self.quat = np.zeros((4, n), F32)
        self.quat[0] = 1.0
        self.thrust = np.zeros(n, F32)
        self.motors = np.zeros((4, n), F32)
        self.on_ground = np.zeros(n, bool)
        # Per-drone parameters, set by randomize().
        self.a1, self.a2, self.b = np.zeros(n, F32), np.zeros(n, F32), np.zeros(n, F32)
        self.c, self.b3, self.e = np.zeros(n, F32), np.zeros(n, F32), np.zeros(n, F32)
        self.lag = np.zeros(n, F32)  # 1 - exp(-h / tau_thrust), on the rotor speed
        self.d1, self.d2 = np.zeros(n, F32), np.zeros(n, F32)
        self.dist = z3()
        self.rc = [z3() for _ in range(6)]  # rate-loop coefficients p00 p01 p10 p11 g0 g1
        self.rot_decay, self.rot_gain = z3(), z3()  # rotor mode: exp(-c h), (1-exp)/c K
        self.inv_k = np.zeros((2, n), F32)  # 1 / K roll, pitch: torque of an angular accel.
        # Filled by step(): the step's ground impact and the fraction of the step at which
        # a drone first left the ground (NaN where it did not).
        self.ground_impact = np.zeros(n, bool)
        self.liftoff_frac = np.full(n, np.nan, F32)
        self.randomize(np.arange(n), np.random.default_rng(0), Randomization.none())

    # ------------------------------------------------------------------ parameters
    POOL_SIZE = 16384
    _PER_DRONE = ("a1", "a2", "b", "b3", "c", "e", "lag", "d1", "d2")
    _PER_AXIS = ("dist", "rot_decay", "rot_gain", "inv_k")

    def randomize(self, idx: np.ndarray, rng: np.random.Generator,
                  rand: Randomization) -> None:
        """Draw the parameters of drones ``idx`` around the identified values.

        Draws come from a pool of ``POOL_SIZE`` parameter sets made (with ``rng``) the first
        time a randomization is used: a reset then costs a few gathers instead of a matrix
        exponential per drone."""
        if len(idx) == 0:
            return
        if getattr(self, "_pool_rand", None) != rand:
            size = 1 if rand == Randomization.none() else self.POOL_SIZE
            self._pool = self._draw(size, rng, rand)
            self._pool_rand = rand
        pool = self._pool
        j = rng.integers(0, len(pool["a1"]), size=len(idx))
        for key in self._PER_DRONE:
            getattr(self, key)[idx] = pool[key][j]
        for key in self._PER_AXIS:
            getattr(self, key)[:, idx] = pool[key][:, j]
        for m, src in enumerate(pool["rc"]):
            self.rc[m][:, idx] = src[:, j]

    def _draw(self, k: int, rng: np.random.Generator, rand: Randomization) -> dict:
        """``k`` parameter sets: each parameter scaled by its own uniform factor."""
        p, h = self.params, float(self.h)

        def scale(frac: float, shape=(k,)) -> np.ndarray:
            return 1.0 + frac * rng.uniform(-1.0, 1.0, size=shape) if frac else np.ones(shape)

        out: dict = {}
        s_thr = scale(rand.thrust_frac)
        out["a1"] = p.thrust_lin_mps2 * s_thr
        out["a2"] = p.thrust_quad_mps2 * s_thr
        s_inflow = scale(rand.inflow_frac)
        out["b"] = p.thrust_inflow_per_s * s_inflow
        out["c"] = p.thrust_inflow2_per_m * s_inflow
        out["b3"] = p.thrust_inflow3_per_s * s_inflow
        out["e"] = p.thrust_translift_per_s * s_inflow
        out["lag"] = -np.expm1(-h / (p.thrust_tau_s * scale(rand.thrust_tau_frac)))
        s_drag = scale(rand.drag_frac)
        out["d1"] = p.drag_lin_per_s * s_drag
        out["d2"] = p.drag_quad_per_m * s_drag
        dist = np.zeros((3, k))
        if rand.disturbance_mps2 > 0:  # uniform in a ball
            d = rng.normal(size=(3, k))
            dist = d * (rand.disturbance_mps2 * rng.uniform(0, 1, k) ** (1 / 3)
                        / np.linalg.norm(d, axis=0))
        out["dist"] = dist
        wn = np.asarray(p.rate_wn_radps)[:, None] * scale(rand.rate_wn_frac, (3, k))
        zeta = np.asarray(p.rate_zeta)[:, None] * scale(rand.rate_zeta_frac, (3, k))
        out["rc"] = [np.asarray(c, F32) for c in second_order_coeffs(wn, zeta, h)]
        c = np.asarray(p.rate_damping_per_s)[:, None] * np.ones((3, k))
        kg = np.asarray(p.torque_gain_radps2)[:, None] * scale(rand.torque_frac, (3, k))
        decay = np.exp(-c * h)
        out["rot_decay"] = decay
        out["rot_gain"] = np.where(c > 1e-9, (1 - decay) / np.maximum(c, 1e-9), h) * kg
        out["inv_k"] = 1.0 / kg[:2]
        return {k: (v if k == "rc" else np.asarray(v, F32)) for k, v in out.items()}

    # ------------------------------------------------------------------ state
    def set_state(self, idx, pos, vel, quat, omega=None, omega_dot=None, thrust=None,
                  motors=None, on_ground=None) -> None:
        """Place drones ``idx``; vectors component-major ((3, k), (4, k))."""
        self.pos[:, idx] = pos
        self.vel[:, idx] = vel
        q = np.asarray(quat, dtype=F32)
        self.quat[:, idx] = q / np.linalg.norm(q, axis=0)
        self.omega[:, idx] = 0.0 if omega is None else omega
        self.omega_dot[:, idx] = 0.0 if omega_dot is None else omega_dot
        self.thrust[idx] = 0.0 if thrust is None else thrust
        self.motors[:, idx] = (self.thrust[idx] if motors is None else motors)
        self.on_ground[idx] = False if on_ground is None else on_ground

    # ------------------------------------------------------------------ stepping
    def step(self, cmd: np.ndarray) -> None:
        """Advance one control period with commands held.

        ``cmd`` (4, n) float32: rates mode ``[thrust_norm, p, q, r]`` (rad/s); rotor mode the
        four rotor speed fractions. Sets :attr:`ground_impact` and :attr:`liftoff_frac`.
        """
        h, g = self.h, self.g
        pos, vel, q, w, wd = self.pos, self.vel, self.quat, self.omega, self.omega_dot
        rotor = self.mode == "rotor"
        if rotor:
            motor_cmd = np.clip(cmd, 0.0, 1.0)
        else:
            thr_cmd = np.clip(cmd[0], 0.0, 1.0)
            w_cmd = cmd[1:4]
            p00, p01, p10, p11, g0, g1 = self.rc
            u0, u1 = g0 * w_cmd, g1 * w_cmd  # held over the sub-steps
        r = self.radius_m
        impact = np.zeros(self.n, bool)
        was_ground = self.on_ground.copy()
        liftoff = np.full(self.n, np.nan, F32)
        for k in range(self.substeps):
            # --- actuators and the rotational response
            if rotor:
                self.motors += self.lag * (motor_cmd - self.motors)
                m = self.motors
                t = m * m
                torque = TORQUE_ROWS @ t
                w_new = self.rot_decay * w + self.rot_gain * torque
                wd[...] = (w_new - w) / h
            else:
                # Airmode (autopilot.control.mixer): the roll and pitch torque being made
                # needs a spread of |roll| + |pitch| about the collective on some motor; at
                # the ends of the range the mixer moves the collective to keep it.
                spread = np.abs(wd[0]) * self.inv_k[0] + np.abs(wd[1]) * self.inv_k[1]
                spread = np.minimum(spread, 0.5)
                s_cmd = np.sqrt(np.clip(thr_cmd, spread, 1.0 - spread))
                self.thrust += self.lag * (s_cmd - self.thrust)
                w_new = p00 * w
                w_new += p01 * wd
                w_new += u0
                wd *= p11
                wd += p10 * w
                wd += u1
            ground = self.on_ground
            if ground.any():
                w_new[:, ground] = 0.0
                wd[:, ground] = 0.0
            # --- attitude: q += h/2 q * (0, w_mid), renormalized
            wm = 0.5 * (w + w_new)
            w[...] = w_new
            qw, qx, qy, qz = q
            wx, wy, wz = wm
            hh = 0.5 * h
            dw = -(qx * wx + qy * wy + qz * wz)
            dx = qw * wx + qy * wz - qz * wy
            dy = qw * wy - qx * wz + qz * wx
            dz = qw * wz + qx * wy - qy * wx
            q[0] += hh * dw
            q[1] += hh * dx
            q[2] += hh * dy
            q[3] += hh * dz
            q *= 1.0 / np.sqrt(np.einsum("ij,ij->j", q, q))  # float32 throughout
            qw, qx, qy, qz = q
            # body z axis in the world (third column of R)
            zx = 2.0 * (qx * qz + qw * qy)
            zy = 2.0 * (qy * qz - qw * qx)
            zz = 1.0 - 2.0 * (qx * qx + qy * qy)
            vx, vy, vz = vel
            v_ax = -(zx * vx + zy * vy + zz * vz)
            speed = np.sqrt(vx * vx + vy * vy + vz * vz)
            v_ip = np.sqrt(np.maximum(speed * speed - v_ax * v_ax, 0.0))
            if rotor:
                a = self.a1 * (t.sum(axis=0) * 0.25) + self.a2 * (np.einsum("ij,ij->j", t, t) * 0.25)
                s_mean, s3_mean = m.sum(axis=0) * 0.25, (t * m).sum(axis=0) * 0.25
                f = np.maximum(a - v_ax * (self.b * s_mean + self.b3 * s3_mean)
                               - self.c * v_ax * np.abs(v_ax) + self.e * v_ip * s_mean, 0.0)
            else:
                f = specific_thrust(self.thrust, v_ax, v_ip, self)
            drag = self.d1 + self.d2 * speed
            # --- translation, semi-implicit Euler
            vel[0] += h * (-zx * f - drag * vx + self.dist[0])
            vel[1] += h * (-zy * f - drag * vy + self.dist[1])
            vel[2] += h * (g - zz * f - drag * vz + self.dist[2])
            pos += h * vel
            # --- the ground
            low = pos[2] > -r
            if low.any():
                vx, vy, vz = vel
                impact |= low & ((vz > GROUND_MAX_VERTICAL_MPS)
                                 | (vx * vx + vy * vy > GROUND_MAX_HORIZONTAL_MPS ** 2))
                below = pos[2] >= 0.0
                pos[2, below] = 0.0
                vel[:, below] = 0.0
                self.on_ground = below
            else:
                self.on_ground = np.zeros(self.n, bool)
            left = was_ground & ~self.on_ground & np.isnan(liftoff)
            if left.any():
                liftoff[left] = (k + 1) / self.substeps
        self.ground_impact = impact
        self.liftoff_frac = liftoff

    # ------------------------------------------------------------------ views
    def rotation_rows(self) -> np.ndarray:
        """(9, n) rotation matrices R (body -> world), row-major: R[i, j] at row 3 i + j."""
        qw, qx, qy, qz = self.quat
        return quat_rows(qw, qx, qy, qz)


def quat_rows(qw, qx, qy, qz) -> np.ndarray:
    """(9, ...) row-major rotation matrix entries of unit quaternions (w, x, y, z), the same
    formula as :func:`missions.frames.quat_to_rotmat`."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
                     2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
                     2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)])


def quat_from_euler(roll, pitch, yaw) -> np.ndarray:
    """(4, ...) float32 quaternions of ZYX Euler angles, the formula of
    :func:`missions.frames.euler_to_quat` on arrays."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]).astype(F32)
