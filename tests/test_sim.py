"""Tests of the simulator core (sitl/sim.py) and its HIL encoding (sitl/link.py): rate checks,
motor command sanitising, the HIL_SENSOR freshness bits and determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav2

from missions.course import parse_course
from missions.frames import geodetic_to_ned
from sitl.airframe import load_airframe
from sitl.link import HilEncoder
from sitl.protocol import SENSOR_ACCEL, SENSOR_BARO, SENSOR_DIFF_PRESSURE, SENSOR_GYRO, SENSOR_MAG
from sitl.sensors import SensorConfig
from sitl.sim import SimConfig, SimConfigError, Simulation


def course(wind: dict | None = None):
    data = {
        "schema": "mavrace-course/1", "name": "simtest", "laps": 1,
        "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0},
        "start": {"north_m": 0.0, "east_m": 0.0, "down_m": 0.0, "yaw_deg": 30.0},
        "gate_defaults": {"width_m": 1.5, "height_m": 1.5, "thickness_m": 0.1},
        "gates": [{"north_m": 20.0, "east_m": 0.0, "down_m": -2.5, "yaw_deg": 0.0}],
    }
    if wind:
        data["wind"] = wind
    return parse_course(data)


def sim(seed: int = 0, wind: dict | None = None, **cfg) -> Simulation:
    sensors = cfg.pop("sensors", SensorConfig())
    return Simulation(course(wind), load_airframe("racer5"),
                      SimConfig(seed=seed, sensors=sensors, **cfg))


def finite_state(s) -> bool:
    return all(np.all(np.isfinite(a)) for a in (
        s.position_ned_m, s.velocity_ned_mps, s.quat_wxyz, s.rates_frd_radps,
        s.specific_force_frd_mps2, s.motor_rpm, s.motor_current_a))


def jsbsim_throttles(sm: Simulation) -> list[float]:
    return [sm.vehicle.fdm[f"fcs/throttle-cmd-norm[{i}]"] for i in range(sm.vehicle.n_motors)]


# --------------------------------------------------------------------------- configuration
@pytest.mark.parametrize("physics_hz", [399.0, 250.0, 100.0])
def test_physics_rate_below_400_hz_is_rejected(physics_hz):
    with pytest.raises(SimConfigError, match="400"):
        sim(physics_hz=physics_hz)


@pytest.mark.parametrize("physics_hz,imu_hz", [(600.0, 250.0), (500.0, 300.0), (1000.0, 300.0),
                                               (750.0, 500.0)])
def test_physics_rate_must_be_an_integer_multiple_of_the_imu_rate(physics_hz, imu_hz):
    cfg = SensorConfig.from_mapping({"imu_hz": imu_hz})
    with pytest.raises(SimConfigError, match="multiple"):
        sim(physics_hz=physics_hz, sensors=cfg)


def test_imu_rate_below_250_hz_is_rejected():
    with pytest.raises(SimConfigError):
        sim(physics_hz=400.0, sensors=SensorConfig.from_mapping({"imu_hz": 200}))


def test_sim_config_error_is_a_value_error():
    assert issubclass(SimConfigError, ValueError)


@pytest.mark.parametrize("physics_hz,imu_hz,steps", [(500.0, 250.0, 2), (1000.0, 250.0, 4),
                                                     (500.0, 500.0, 1), (1200.0, 400.0, 3)])
def test_valid_rates_advance_one_imu_period(physics_hz, imu_hz, steps):
    sm = sim(physics_hz=physics_hz, sensors=SensorConfig.from_mapping({"imu_hz": imu_hz}))
    assert sm.steps_per_imu == steps
    t0 = sm.time_us
    out = sm.advance([0.0] * 4)
    assert out.time_us - t0 == pytest.approx(1e6 / imu_hz, abs=1)
    assert len(out.sensors["imu"]) == 1


# --------------------------------------------------------------------------- commands
def test_valid_commands_pass_unchanged_and_uncounted():
    sm = sim()
    assert sm.sanitize_motors([0.0, 0.25, 0.5, 1.0]) == [0.0, 0.25, 0.5, 1.0]
    assert sm.sanitize_motors([0.1, 0.2, 0.3, 0.4, 99.0]) == [0.1, 0.2, 0.3, 0.4]  # extra ignored
    assert sm.clamped_commands == 0


def test_bad_commands_are_clamped_and_counted():
    sm = sim()
    nan, inf = float("nan"), float("inf")
    assert sm.sanitize_motors([nan, inf, -inf, 0.5]) == [0.0, 0.0, 0.0, 0.5]
    assert sm.clamped_commands == 3
    assert sm.sanitize_motors([-0.5, 1.5, 1e308, -1e-9]) == [0.0, 1.0, 1.0, 0.0]
    assert sm.clamped_commands == 7
    assert sm.sanitize_motors(np.array([0.2, nan, 0.2, 3.0])) == [0.2, 0.0, 0.2, 1.0]
    assert sm.clamped_commands == 9
    assert sm.sanitize_motors([0.3, 0.3]) == [0.3, 0.3, 0.0, 0.0]  # missing motors stop
    out = sm.sanitize_motors([0.1, 0.2, 0.3, 0.4])
    assert all(isinstance(c, float) and 0 <= c <= 1 for c in out)


def test_garbage_commands_never_reach_jsbsim():
    sm = sim()
    rng = np.random.default_rng(0)
    pool = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, -3.0, 7.0, 1.0000001,
            -0.0, 0.6]
    n_bad = 0
    for k in range(500):
        cmd = [pool[i] for i in rng.integers(len(pool), size=4)]
        n_bad += sum(1 for c in cmd if not (0.0 <= c <= 1.0))
        out = sm.advance(cmd)
        th = jsbsim_throttles(sm)
        assert all(math.isfinite(t) and 0.0 <= t <= 1.0 for t in th), (cmd, th)
        assert finite_state(out.state), cmd
        for imu in out.sensors.get("imu", ()):
            assert np.all(np.isfinite(imu.accel_frd_mps2))
    assert sm.clamped_commands == n_bad > 100


def test_nan_commands_act_as_motors_off():
    sm = sim()
    for _ in range(250):  # 1 s
        out = sm.advance([float("nan")] * 4)
    assert out.state.on_ground
    assert np.linalg.norm(out.state.velocity_ned_mps) < 1e-3
    assert np.all(out.state.motor_rpm < 1.0)


# --------------------------------------------------------------------------- HIL encoding
def f32(x) -> float:
    return float(np.float32(x))


def test_hil_encoder_output_parses_and_flags_fresh_sensors():
    sm = sim(seed=3)
    enc = HilEncoder(sm.course.origin)
    parser = mav2.MAVLink(None)
    o = sm.course.origin
    counts = {"mag": 0, "baro": 0, "no_mag": 0, "no_baro": 0, "gps": 0, "state": 0, "bat": 0,
              "hb": 0}
    last_mag = None
    outputs = [sm.first_output()] + [sm.advance([0.42, 0.42, 0.42, 0.42]) for _ in range(500)]
    for out in outputs:
        msgs = parser.parse_buffer(enc.encode(out)) or []
        assert all(m.get_type() != "BAD_DATA" for m in msgs)
        by_type: dict[str, list] = {}
        for m in msgs:
            by_type.setdefault(m.get_type(), []).append(m)
        s = out.sensors
        imus = s.get("imu", [])
        sensor_msgs = by_type.get("HIL_SENSOR", [])
        assert len(sensor_msgs) == len(imus) == 1
        hs, imu = sensor_msgs[0], imus[0]
        assert hs.time_usec == imu.time_us
        assert (hs.xacc, hs.yacc, hs.zacc) == tuple(f32(x) for x in imu.accel_frd_mps2)
        assert (hs.xgyro, hs.ygyro, hs.zgyro) == tuple(f32(x) for x in imu.gyro_frd_radps)
        flags = hs.fields_updated
        assert flags & SENSOR_ACCEL == SENSOR_ACCEL and flags & SENSOR_GYRO == SENSOR_GYRO
        assert not flags & SENSOR_DIFF_PRESSURE
        fresh_mag, fresh_baro = bool(s.get("mag")), bool(s.get("baro"))
        assert (flags & SENSOR_MAG == SENSOR_MAG) == fresh_mag
        assert (flags & SENSOR_MAG == 0) == (not fresh_mag)
        assert (flags & SENSOR_BARO == SENSOR_BARO) == fresh_baro
        assert (flags & SENSOR_BARO == 0) == (not fresh_baro)
        counts["mag" if fresh_mag else "no_mag"] += 1
        counts["baro" if fresh_baro else "no_baro"] += 1
        if fresh_mag:
            last_mag = s["mag"][-1].field_frd_gauss
        if last_mag is not None:  # stale mag values are repeated, not zeroed
            assert (hs.xmag, hs.ymag, hs.zmag) == tuple(f32(x) for x in last_mag)
        if fresh_baro:
            b = s["baro"][-1]
            assert hs.abs_pressure == f32(b.pressure_hpa)
            assert hs.pressure_alt == f32(b.pressure_alt_m)
        gps_msgs, gps = by_type.get("HIL_GPS", []), s.get("gps", [])
        assert len(gps_msgs) == len(gps)
        for m, g in zip(gps_msgs, gps):
            ned = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, o.lat_deg, o.lon_deg,
                                  o.alt_m)
            np.testing.assert_allclose(ned, g.position_ned_m, atol=0.02)
            assert m.fix_type == 3 and m.time_usec == g.time_us
            assert m.vn == round(g.velocity_ned_mps[0] * 100)
            counts["gps"] += 1
        assert len(by_type.get("HIL_STATE_QUATERNION", [])) == int(out.send_state)
        for m in by_type.get("HIL_STATE_QUATERNION", []):
            assert m.attitude_quaternion == [f32(x) for x in out.state.quat_wxyz]
            counts["state"] += 1
        for m, bat in zip(by_type.get("BATTERY_STATUS", []), s.get("battery", [])):
            assert m.voltages[:4] == [int(bat.voltage_v * 1000) // 4] * 4
            assert m.voltages[4] == 65535  # no more cells
            counts["bat"] += 1
        counts["hb"] += len(by_type.get("HEARTBEAT", []))
    # 2 s at the default rates: both branches of each flag were exercised.
    assert counts["mag"] == pytest.approx(200, abs=2) and counts["no_mag"] > 200
    assert counts["baro"] == pytest.approx(100, abs=2) and counts["no_baro"] > 300
    assert counts["gps"] >= 15 and counts["state"] == pytest.approx(100, abs=2)
    assert counts["bat"] == pytest.approx(20, abs=1) and counts["hb"] in (2, 3)


def test_hil_sensor_mag_bits_follow_the_mag_rate():
    """A slower magnetometer: the bits are set on exactly the steps that carry a sample."""
    sm = sim(sensors=SensorConfig.from_mapping({"mag_hz": 25, "baro_hz": 10}))
    enc = HilEncoder(sm.course.origin)
    parser = mav2.MAVLink(None)
    mag_steps = baro_steps = 0
    for _ in range(250):
        out = sm.advance([0.0] * 4)
        (hs,) = [m for m in parser.parse_buffer(enc.encode(out)) or []
                 if m.get_type() == "HIL_SENSOR"]
        mag_steps += bool(hs.fields_updated & SENSOR_MAG)
        baro_steps += bool(hs.fields_updated & SENSOR_BARO)
        assert bool(hs.fields_updated & SENSOR_MAG) == bool(out.sensors.get("mag"))
    assert mag_steps == pytest.approx(25, abs=1) and baro_steps == pytest.approx(10, abs=1)


# --------------------------------------------------------------------------- determinism
def commands(k: int) -> list[float]:
    t = k / 250.0
    base = 0.45 + 0.1 * math.sin(2 * math.pi * 0.5 * t)
    yaw = 0.02 * math.sin(2 * math.pi * 1.5 * t)  # 1, 2 against 3, 4: yaw only, no tilt
    cmd = [base + yaw, base + yaw, base - yaw, base - yaw]
    if k % 97 == 0:
        cmd[k % 4] = float("nan")
    return cmd


def run_sim(seed: int, wind: dict | None = None, seconds: float = 2.0):
    sm = sim(seed=seed, wind=wind)
    trace, imu = [], []
    for k in range(int(seconds * 250)):
        out = sm.advance(commands(k))
        s = out.state
        trace.append(np.concatenate([s.position_ned_m, s.velocity_ned_mps, s.quat_wxyz,
                                     s.rates_frd_radps, s.motor_rpm]))
        imu.append(np.concatenate([out.sensors["imu"][0].accel_frd_mps2,
                                   out.sensors["imu"][0].gyro_frd_radps]))
    return np.array(trace), np.array(imu), sm


GUSTS = {"mean_ned_mps": [2.0, -1.0, 0.0], "gust_std_mps": 1.0, "gust_tau_s": 0.5}


@pytest.mark.parametrize("wind", [None, GUSTS], ids=["calm", "gusts"])
def test_same_seed_same_commands_identical_states(wind):
    a, ia, sa = run_sim(5, wind)
    b, ib, sb = run_sim(5, wind)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ia, ib)
    assert sa.time_us == sb.time_us == 2_000_000
    assert sa.clamped_commands == sb.clamped_commands > 0
    assert not sa.state.on_ground and -a[-1, 2] > 1.0  # it flew


def test_different_seed_different_sensor_noise_same_calm_physics():
    a, ia, _ = run_sim(5)
    c, ic, _ = run_sim(6)
    np.testing.assert_array_equal(a, c)  # without gusts the seed only drives the sensors
    assert np.all(np.abs(ia - ic).max(axis=1) > 0)
    assert np.abs(ia - ic).mean() > 1e-3


def test_different_seed_different_gusts():
    a, _, _ = run_sim(5, GUSTS)
    c, _, _ = run_sim(6, GUSTS)
    assert np.abs(a[:, :3] - c[:, :3]).max() > 1e-3


# --------------------------------------------------------------------------- hot path
def test_advance_state_is_the_vehicles_own_state():
    """advance() reads the nodes once and shares them between the divergence test and the
    state; the result is the state a fresh read gives, bit for bit."""
    sm = sim(seed=2)
    for k in range(300):
        out = sm.advance(commands(k))
        fresh = sm.vehicle.state()
        for name in ("position_ned_m", "velocity_ned_mps", "quat_wxyz", "rates_frd_radps",
                     "specific_force_frd_mps2", "motor_rpm", "motor_current_a"):
            assert getattr(out.state, name).tobytes() == getattr(fresh, name).tobytes(), name
        assert (out.state.time_us, out.state.on_ground) == (fresh.time_us, fresh.on_ground)
        assert out.time_us == sm.time_us


def test_judging_after_the_sensors_gives_the_same_flight_and_the_same_events():
    """The SITL server sends each HIL_SENSOR before the referee judges it
    (advance_unjudged, then judge): the states, the sensor samples and the referee's events
    are those of advance(), bit for bit."""
    a, b = sim(seed=4, wind=GUSTS), sim(seed=4, wind=GUSTS)
    events_a, events_b = [], []
    for k in range(500):
        out_a = a.advance(commands(k))
        out_b = b.advance_unjudged(commands(k))
        assert out_b.events == []
        assert b.judge(out_b) == out_b.events
        assert out_a.state.position_ned_m.tobytes() == out_b.state.position_ned_m.tobytes()
        assert out_a.sensors["imu"][0].accel_frd_mps2.tobytes() == \
            out_b.sensors["imu"][0].accel_frd_mps2.tobytes()
        events_a += [e.to_json_dict() for e in out_a.events]
        events_b += [e.to_json_dict() for e in out_b.events]
    assert events_a == events_b and [e["event"] for e in events_a] == ["race_start"]
    assert a.referee.result().to_json_dict() == b.referee.result().to_json_dict()


def test_time_advances_by_whole_rounded_physics_steps():
    # 600 Hz: each 1666.67 us step counts 1667 us, as when each was stepped on its own.
    sm = sim(physics_hz=600.0, sensors=SensorConfig.from_mapping({"imu_hz": 300}))
    for k in range(1, 11):
        assert sm.advance([0.0] * 4).time_us == k * 2 * 1667


def test_outputs_keep_their_field_types():
    sm = sim()
    out = sm.advance([0.3] * 4)
    st, imu = out.state, out.sensors["imu"][0]
    for a in (st.position_ned_m, st.velocity_ned_mps, st.quat_wxyz, st.motor_rpm,
              imu.accel_frd_mps2, imu.gyro_frd_radps, out.sensors["mag"][0].field_frd_gauss):
        assert isinstance(a, np.ndarray) and a.dtype == np.float64
    assert st.velocity_ned_mps is st.velocity_ned_mps  # made once, then kept
    assert isinstance(st.time_us, int) and isinstance(st.on_ground, bool)
    assert isinstance(out.send_state, bool) and isinstance(out.rgb_due, bool)


@pytest.mark.parametrize("kind", ["rgb", "depth"])
def test_a_deferred_frame_has_the_pixels_of_its_own_time(kind):
    """``render_later`` keeps the pose and the moving drones of its time: drawn after the
    vehicle and the drones have moved on, it equals ``render`` called at that time."""
    from missions.course import load_course
    from sitl.camera import camera_pose
    sim = Simulation(load_course("neighborhood").with_drones(2), load_airframe("camquad"),
                     SimConfig(seed=4))
    for _ in range(20):
        sim.advance([0.9] * 4)  # climbing: the pose changes
    now = sim.render(kind)
    later = sim.render_later(kind)
    st = sim.state
    # the drones move on, one of them to 3 m in front of the camera as it was
    r_wc, origin = camera_pose(sim.camera_model(kind), st.position_ned_m, st.quat_wxyz)
    sim.world.drones.positions_ned_m[0] = origin + 3.0 * r_wc[:, 2]
    assert not np.array_equal(sim._renderer(kind).render(st.position_ned_m, st.quat_wxyz),
                              now.data)  # it would be seen
    for _ in range(50):
        sim.advance([0.9] * 4)
    assert (later.time_us, later.kind, later.width_px, later.height_px) == (
        now.time_us, now.kind, now.width_px, now.height_px)
    assert np.array_equal(later.data, now.data) and later.data is later.data  # drawn once
