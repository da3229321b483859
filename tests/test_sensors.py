"""Tests of the sensor models (sitl/sensors.py) on synthetic ground truth.

The vehicle is a :class:`sitl.physics.TrueState` built by hand (no JSBSim): at rest and level
unless a test moves it. Rates, noise, bias, latency, the barometer and the battery are checked
against the physics they model.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from missions.frames import GRAVITY_MPS2, euler_to_quat, quat_to_rotmat
from sitl.physics import TrueState
from sitl.sensors import (SensorConfig, SensorConfigError, SensorSuite, isa_altitude_m,
                          isa_pressure_pa, lipo_cell_ocv)

ORIGIN_ALT_M = 488.0
CELLS, CAPACITY_MAH, R_OHM = 4, 1300.0, 0.025  # racer5's pack
REST_FORCE = np.array([0.0, 0.0, -GRAVITY_MPS2])


def truth(t_us: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
          rates=(0.0, 0.0, 0.0), force=REST_FORCE, motor_current_a=0.0) -> TrueState:
    return TrueState(
        time_us=int(t_us), position_ned_m=np.array(pos, float),
        velocity_ned_mps=np.array(vel, float),
        quat_wxyz=np.array(quat, float), rates_frd_radps=np.array(rates, float),
        specific_force_frd_mps2=np.array(force, float), motor_rpm=np.zeros(4),
        motor_current_a=np.full(4, float(motor_current_a)), on_ground=True)


def suite(cfg: SensorConfig | None = None, seed: int = 0) -> SensorSuite:
    return SensorSuite(cfg or SensorConfig(), np.random.default_rng(seed), ORIGIN_ALT_M, CELLS,
                       CAPACITY_MAH, R_OHM)


def run(s: SensorSuite, seconds: float, step_us: int = 2000, state_at=None, t0_us: int = 0):
    """Feed a truth stream every ``step_us``; returns {sensor: [(delivered_us, sample)]}."""
    state_at = state_at or (lambda t: truth(t))
    out: dict[str, list] = {}
    for k in range(int(round(seconds * 1e6 / step_us))):
        t = t0_us + k * step_us
        for name, samples in s.sample(state_at(t)).items():
            out.setdefault(name, []).extend((t, x) for x in samples)
    return out


# --------------------------------------------------------------------------- rates
@pytest.mark.parametrize("step_us", [2000, 4000])  # physics-rate and IMU-rate callers
def test_sample_rates_over_ten_seconds(step_us):
    out = run(suite(), 10.5, step_us)
    expected = {"imu": 250, "mag": 100, "baro": 50, "gps": 10, "battery": 10}
    for name, hz in expected.items():
        stamps = np.array([x.time_us for _, x in out[name]])
        n = int(np.sum(stamps < 10_000_000))
        assert abs(n - 10 * hz) <= 1, (name, n)
        assert np.all(np.diff(stamps) > 0)
        # Evenly spaced on average; no gap longer than one period plus one caller step.
        assert np.diff(stamps).max() <= 1e6 / hz + step_us


def test_imu_samples_are_evenly_spaced_at_the_imu_rate():
    out = run(suite(), 2.0, 2000)
    stamps = np.array([x.time_us for _, x in out["imu"]])
    assert set(np.diff(stamps)) == {4000}


def test_custom_rates():
    cfg = SensorConfig.from_mapping({"imu_hz": 500, "gps_hz": 5, "mag_hz": 50})
    out = run(suite(cfg), 4.0, 2000)
    assert len(out["imu"]) == pytest.approx(2000, abs=1)
    assert len([1 for _, g in out["gps"] if g.time_us < 4_000_000]) == pytest.approx(20, abs=1)
    assert len(out["mag"]) == pytest.approx(200, abs=1)


# --------------------------------------------------------------------------- IMU
def imu_arrays(seed: int = 0, seconds: float = 10.0):
    out = run(suite(seed=seed), seconds, 4000)
    acc = np.array([x.accel_frd_mps2 for _, x in out["imu"]])
    gyr = np.array([x.gyro_frd_radps for _, x in out["imu"]])
    return acc, gyr


def white_std(x: np.ndarray) -> np.ndarray:
    """Std of the white part: first differences cancel the slowly wandering bias."""
    return np.diff(x, axis=0).std(axis=0) / math.sqrt(2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_accelerometer_at_rest(seed):
    cfg = SensorConfig()
    acc, _ = imu_arrays(seed)
    bound = 5 * cfg.accel_turn_on_bias_std + 5 * cfg.accel_random_walk * math.sqrt(10.0)
    assert np.all(np.abs(acc.mean(axis=0) - REST_FORCE) < bound), acc.mean(axis=0)
    assert np.linalg.norm(acc.mean(axis=0)) == pytest.approx(GRAVITY_MPS2, abs=1.0)
    assert acc.mean(axis=0)[2] < -8.5  # the accelerometer reads "up" at rest, in FRD: -z
    sigma = cfg.accel_noise_density * math.sqrt(cfg.imu_hz)
    np.testing.assert_allclose(white_std(acc), sigma, rtol=0.2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gyro_at_rest(seed):
    cfg = SensorConfig()
    _, gyr = imu_arrays(seed)
    bound = 5 * cfg.gyro_turn_on_bias_std + 5 * cfg.gyro_random_walk * math.sqrt(10.0)
    assert np.all(np.abs(gyr.mean(axis=0)) < bound), gyr.mean(axis=0)
    sigma = cfg.gyro_noise_density * math.sqrt(cfg.imu_hz)
    np.testing.assert_allclose(white_std(gyr), sigma, rtol=0.2)


def test_imu_turn_on_bias_differs_between_units_as_specified():
    """Across many power-ups the constant offset has the configured spread."""
    cfg = SensorConfig()
    acc0, gyr0 = [], []
    for seed in range(300):
        first = suite(seed=seed).sample(truth(0))["imu"][0]
        acc0.append(first.accel_frd_mps2 - REST_FORCE)
        gyr0.append(first.gyro_frd_radps)
    # One sample = bias + one white draw.
    acc_expected = math.hypot(cfg.accel_turn_on_bias_std,
                              cfg.accel_noise_density * math.sqrt(cfg.imu_hz))
    gyr_expected = math.hypot(cfg.gyro_turn_on_bias_std,
                              cfg.gyro_noise_density * math.sqrt(cfg.imu_hz))
    np.testing.assert_allclose(np.std(acc0, axis=0), acc_expected, rtol=0.2)
    np.testing.assert_allclose(np.std(gyr0, axis=0), gyr_expected, rtol=0.2)


def test_imu_follows_rotation_and_force():
    rates, force = (0.3, -0.2, 1.0), (1.0, -2.0, -12.0)
    s = suite(SensorConfig.ideal())
    imu = s.sample(truth(0, rates=rates, force=force))["imu"][0]
    np.testing.assert_array_equal(imu.gyro_frd_radps, rates)
    np.testing.assert_array_equal(imu.accel_frd_mps2, force)


# --------------------------------------------------------------------------- GPS latency
def position_step(t_step_us: int, jump=(10.0, -4.0, -2.0)):
    def state_at(t):
        return truth(t, pos=jump if t >= t_step_us else (0.0, 0.0, 0.0))
    return state_at


@pytest.mark.parametrize("t_step_us", [5_000_000, 5_050_000, 5_098_000])
def test_gps_sees_a_position_step_120_ms_late(t_step_us):
    cfg = SensorConfig()
    out = run(suite(cfg), 7.0, 2000, position_step(t_step_us))
    first = next((t, g) for t, g in out["gps"] if g.position_ned_m[0] > 5.0)
    delay_s = (first[0] - t_step_us) * 1e-6
    period = 1.0 / cfg.gps_hz
    assert cfg.gps_latency_s - 1e-9 <= delay_s <= cfg.gps_latency_s + period + 1e-9, delay_s
    # Its stamp is the measurement time, the delivery is latency later.
    assert first[0] - first[1].time_us == pytest.approx(cfg.gps_latency_s * 1e6, abs=2000)
    # Nothing delivered before the step plus the latency shows the new position.
    assert all(g.position_ned_m[0] < 5.0 for t, g in out["gps"]
               if t < t_step_us + cfg.gps_latency_s * 1e6)


def test_gps_step_on_the_sample_grid_arrives_exactly_one_latency_later():
    cfg = SensorConfig()
    out = run(suite(cfg), 7.0, 2000, position_step(5_000_000))
    first = next(t for t, g in out["gps"] if g.position_ned_m[0] > 5.0)
    assert (first - 5_000_000) * 1e-6 == pytest.approx(cfg.gps_latency_s, abs=0.0021)


def test_imu_and_mag_have_no_latency_by_default():
    s = suite()
    got = s.sample(truth(0))
    assert got["imu"][0].time_us == 0 and got["mag"][0].time_us == 0
    assert "gps" not in got or not got["gps"]


def test_gps_noise_is_bounded_and_velocity_follows():
    out = run(suite(seed=3), 10.5, 4000, lambda t: truth(t, pos=(3.0, 4.0, -5.0),
                                                          vel=(1.0, 0.0, 0.0)))
    pos = np.array([g.position_ned_m for _, g in out["gps"]])
    vel = np.array([g.velocity_ned_mps for _, g in out["gps"]])
    cfg = SensorConfig()
    hbound = 5 * math.hypot(cfg.gps_pos_noise_std_m, cfg.gps_pos_wander_std_m)
    assert np.all(np.abs(pos[:, :2] - [3.0, 4.0]) < hbound)
    assert np.all(np.abs(pos[:, 2] + 5.0) < 5 * math.hypot(cfg.gps_alt_noise_std_m,
                                                           cfg.gps_pos_wander_std_m))
    np.testing.assert_allclose(vel.mean(axis=0), [1.0, 0.0, 0.0], atol=0.05)
    assert pos.std(axis=0).min() > 0.01  # it is noisy
    g = out["gps"][0][1]
    assert g.fix_type == 3 and g.satellites >= 6


# --------------------------------------------------------------------------- baro
def climb(t_us):
    h = 5.0 * t_us * 1e-6  # 5 m/s up
    return truth(t_us, pos=(0.0, 0.0, -h), vel=(0.0, 0.0, -5.0))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_baro_tracks_true_altitude(seed):
    out = run(suite(seed=seed), 10.0, 2000, climb)
    baro = [b for _, b in out["baro"]]
    true_alt = np.array([ORIGIN_ALT_M + 5.0 * b.time_us * 1e-6 for b in baro])
    alt = np.array([b.pressure_alt_m for b in baro])
    err = alt - true_alt
    # It follows the climb within 0.5 m: what is left is white noise (about 0.1 m) on top of
    # the slow drift, which over 10 s is a near-constant offset drawn at power-up.
    assert np.all(np.abs(err - err.mean()) < 0.5)
    drift_m = SensorConfig().baro_drift_std_pa / 11.5
    assert abs(err.mean()) < 4 * drift_m, err.mean()
    win = err[: len(err) // 50 * 50].reshape(-1, 50).mean(axis=1)  # 1 s averages
    assert np.ptp(win) < 0.15, win
    slope = np.polyfit(true_alt, alt, 1)[0]
    assert slope == pytest.approx(1.0, abs=0.01)
    # Pressure falls with height, about 11.5 Pa per metre near 500 m; ISA temperature.
    p = np.array([b.pressure_hpa for b in baro]) * 100
    assert np.polyfit(true_alt, p, 1)[0] == pytest.approx(-11.5, rel=0.05)
    assert baro[0].pressure_hpa == pytest.approx(isa_pressure_pa(ORIGIN_ALT_M) / 100, abs=0.1)
    assert baro[0].temperature_degc == pytest.approx(15.0 - 0.0065 * ORIGIN_ALT_M, abs=0.1)


def test_isa():
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89874.6, rel=1e-4)
    for h in (-100.0, 0.0, 488.0, 3000.0):
        assert isa_altitude_m(isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)


# --------------------------------------------------------------------------- magnetometer
@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_mag_heading_and_inclination(yaw_deg):
    cfg = SensorConfig.ideal()
    q = euler_to_quat(0.0, 0.0, math.radians(yaw_deg))
    m = suite(cfg).sample(truth(0, quat=q))["mag"][0].field_frd_gauss
    assert np.linalg.norm(m) == pytest.approx(cfg.mag_field_strength_gauss)
    heading = math.degrees(math.atan2(-m[1], m[0])) + cfg.mag_declination_deg
    assert (heading - yaw_deg + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-9)
    incl = math.degrees(math.atan2(m[2], math.hypot(m[0], m[1])))
    assert incl == pytest.approx(cfg.mag_inclination_deg)  # northern hemisphere: points down


def test_mag_rotates_with_the_body():
    cfg = SensorConfig.ideal()
    q = euler_to_quat(0.4, -0.3, 1.1)
    m_body = suite(cfg).sample(truth(0, quat=q))["mag"][0].field_frd_gauss
    m_level = suite(cfg).sample(truth(0))["mag"][0].field_frd_gauss  # = the NED field
    np.testing.assert_allclose(quat_to_rotmat(q) @ m_body, m_level, atol=1e-12)


# --------------------------------------------------------------------------- ideal
def test_ideal_config_gives_exact_values():
    cfg = SensorConfig.ideal()
    assert cfg.gps_latency_s == 0 and cfg.accel_noise_density == 0
    assert cfg.imu_hz == SensorConfig().imu_hz  # rates are kept
    s = suite(cfg, seed=5)

    def state_at(t):
        h = 2.0 + t * 1e-6
        return truth(t, pos=(1.0 * t * 1e-6, 2.0, -h), vel=(1.0, 0.0, -1.0),
                     rates=(0.1, 0.2, 0.3), force=(0.5, -0.5, -10.0), motor_current_a=5.0)

    out = run(s, 2.0, 2000, state_at)
    for t, imu in out["imu"]:
        st = state_at(imu.time_us)
        assert t == imu.time_us
        np.testing.assert_array_equal(imu.accel_frd_mps2, st.specific_force_frd_mps2)
        np.testing.assert_array_equal(imu.gyro_frd_radps, st.rates_frd_radps)
    for t, g in out["gps"]:
        assert t == g.time_us  # no latency
        st = state_at(g.time_us)
        np.testing.assert_array_equal(g.position_ned_m, st.position_ned_m)
        np.testing.assert_array_equal(g.velocity_ned_mps, st.velocity_ned_mps)
    for _, b in out["baro"]:
        st = state_at(b.time_us)
        assert b.pressure_alt_m == pytest.approx(ORIGIN_ALT_M - st.position_ned_m[2], abs=1e-6)
    for _, m in out["mag"]:
        np.testing.assert_allclose(m.field_frd_gauss, suite(cfg).mag_field_ned, atol=1e-15)
    for _, bat in out["battery"]:
        current = 4 * 5.0 + cfg.battery_avionics_current_a
        remaining = 1 - bat.consumed_mah / CAPACITY_MAH
        assert bat.current_a == pytest.approx(current)
        assert bat.voltage_v == pytest.approx(CELLS * lipo_cell_ocv(remaining) - current * R_OHM,
                                              abs=1e-12)


# --------------------------------------------------------------------------- config
def test_from_mapping_applies_values():
    cfg = SensorConfig.from_mapping({"gps_latency_s": 0.2, "imu_hz": 400, "gps_satellites": 9})
    assert cfg.gps_latency_s == 0.2 and cfg.imu_hz == 400.0
    assert cfg.gps_satellites == 9 and isinstance(cfg.gps_satellites, int)
    assert cfg.mag_hz == SensorConfig().mag_hz
    assert SensorConfig.from_mapping({}) == SensorConfig()
    assert SensorConfig.from_mapping(None) == SensorConfig()
    base = SensorConfig.ideal()
    assert SensorConfig.from_mapping({"gps_hz": 5}, base).accel_noise_density == 0.0


@pytest.mark.parametrize("data,field", [
    ({"gps_latnecy_s": 0.1}, "gps_latnecy_s"),
    ({"accel_noise_density": -1e-3}, "accel_noise_density"),
    ({"imu_latency_s": -0.01}, "imu_latency_s"),
    ({"baro_noise_std_pa": float("nan")}, "baro_noise_std_pa"),
    ({"gps_hz": float("inf")}, "gps_hz"),
    ({"mag_hz": "fast"}, "mag_hz"),
    ({"gps_satellites": True}, "gps_satellites"),
    ({"imu_hz": 0}, "imu_hz"),
])
def test_from_mapping_rejects_bad_fields(data, field):
    with pytest.raises(SensorConfigError) as e:
        SensorConfig.from_mapping(data)
    assert field in str(e.value)
    assert isinstance(e.value, ValueError)


# --------------------------------------------------------------------------- battery
def battery_samples(seconds: float, current_per_motor_a: float, cfg=None, step_us=100_000):
    out = run(suite(cfg), seconds, step_us,
              lambda t: truth(t, motor_current_a=current_per_motor_a))
    return [b for _, b in out["battery"]]


def test_full_4s_pack_at_rest_reads_16_8_volts():
    bats = battery_samples(2.0, 0.0)
    v = np.array([b.voltage_v for b in bats])
    assert v.mean() == pytest.approx(16.8, abs=0.05)
    assert bats[0].cell_count == 4
    assert bats[0].remaining_frac == pytest.approx(1.0, abs=1e-3)
    assert v.std() < 0.05


def test_voltage_sags_under_current_by_the_internal_resistance():
    v_rest = np.mean([b.voltage_v for b in battery_samples(1.0, 0.0)])
    load = battery_samples(1.0, 10.0)  # 4 x 10 A
    v_load = np.mean([b.voltage_v for b in load])
    d_current = 40.0
    assert v_load < v_rest - 0.5
    # Over 1 s at 40 A the state of charge barely moves: the drop is I * R.
    assert (v_rest - v_load) / d_current == pytest.approx(R_OHM, rel=0.1)
    assert load[0].current_a == pytest.approx(40.0 + SensorConfig().battery_avionics_current_a)


def test_consumed_charge_integrates_current():
    bats = battery_samples(20.0, 10.0)
    current = 40.0 + SensorConfig().battery_avionics_current_a
    elapsed_s = (bats[-1].time_us - bats[0].time_us) * 1e-6
    assert bats[-1].consumed_mah == pytest.approx(current * elapsed_s / 3.6, rel=0.01)
    assert bats[-1].consumed_mah > 200
    mah = [b.consumed_mah for b in bats]
    assert all(b > a for a, b in zip(mah, mah[1:]))
    assert bats[-1].remaining_frac == pytest.approx(1 - bats[-1].consumed_mah / CAPACITY_MAH,
                                                    abs=1e-9)


def test_pack_drains_to_empty_with_falling_voltage():
    bats = battery_samples(130.0, 10.0, SensorConfig.ideal())
    v = np.array([b.voltage_v for b in bats])
    assert np.all(np.diff(v) <= 1e-12)
    assert bats[-1].remaining_frac == 0.0
    assert v[-1] == pytest.approx(CELLS * 3.3 - 40.6 * R_OHM, abs=0.01)
    assert v[0] == pytest.approx(16.8 - 40.6 * R_OHM, abs=0.01)


# --------------------------------------------------------------------------- determinism
def sample_fields(x) -> tuple[str, ...]:
    """Field names of any sample: a dataclass, or a slotted record listing its ``FIELDS``."""
    return tuple(f.name for f in dataclasses.fields(x)) if dataclasses.is_dataclass(x) \
        else x.FIELDS


def flat(out) -> list:
    rows = []
    for name in sorted(out):
        for t, x in out[name]:
            vals = [t, x.time_us]
            for f in sample_fields(x):
                vals.extend(np.atleast_1d(np.asarray(getattr(x, f), dtype=float)).tolist())
            rows.append((name, tuple(vals)))
    return rows


def test_same_seed_same_samples_different_seed_different():
    a = flat(run(suite(seed=42), 3.0, 2000, climb))
    b = flat(run(suite(seed=42), 3.0, 2000, climb))
    c = flat(run(suite(seed=43), 3.0, 2000, climb))
    assert a == b
    assert len(a) == len(c) and a != c
    imu_a = [r for r in a if r[0] == "imu"]
    imu_c = [r for r in c if r[0] == "imu"]
    assert all(x != y for x, y in zip(imu_a, imu_c))


# --------------------------------------------------------------------------- hot path
def test_normal_stream_floats_are_the_same_stream_across_refills():
    from sitl.sensors import _NormalStream
    a = _NormalStream(np.random.default_rng(5), block=50)
    b = _NormalStream(np.random.default_rng(5), block=50)
    for k in range(200):
        n = 1 + k % 13
        got = a.floats(n) if k % 2 else [a()] if n == 1 else a(n).tolist()
        assert got == b.floats(n)
        assert all(type(x) is float for x in got)


def moving_truth(t_us: int) -> TrueState:
    w = t_us * 1e-6
    q = euler_to_quat(0.3 * math.sin(w), -0.2 * math.cos(2 * w), 1.5 * w)
    return truth(t_us, pos=(3.0 * w, -w, -2.0 - w), vel=(3.0, -1.0, -1.0), quat=q,
                 rates=(0.1 * math.cos(w), 0.2, -0.3 * w),
                 force=(0.4 * math.sin(3 * w), 0.1, -GRAVITY_MPS2 - w),
                 motor_current_a=5.0 + w)


def test_imu_and_mag_are_bit_identical_to_the_numpy_models():
    """The scalar IMU and magnetometer models against the numpy formulas they replaced, fed
    the same normals."""
    import copy
    s = suite(seed=9)
    for k in range(300):
        st = moving_truth(k * 4000)
        dt = 0.004 if k else 0.0
        ref = copy.deepcopy(s)
        imu = s._imu(st, dt)
        z = ref.randn(12)
        bias = ref.imu_bias
        if dt:
            bias = bias + np.array(ref._imu_walk) * math.sqrt(dt) * z[:6]
        meas = bias + np.array(ref._imu_white) * z[6:]
        assert imu.accel_frd_mps2.tobytes() == (st.specific_force_frd_mps2 + meas[3:]).tobytes()
        assert imu.gyro_frd_radps.tobytes() == (st.rates_frd_radps + meas[:3]).tobytes()
        assert s.imu_bias.tobytes() == bias.tobytes()
        if k % 3 == 0:
            ref = copy.deepcopy(s)
            want = quat_to_rotmat(st.quat_wxyz).T @ ref.mag_field_ned + ref.mag_bias \
                + ref.cfg.mag_noise_std_gauss * ref.randn(3)
            assert s._mag(st).field_frd_gauss.tobytes() == want.tobytes()


def test_imu_sample_built_by_hand_reads_back_as_given():
    from sitl.sensors import ImuSample
    a, w = np.array([0.1, 0.2, -9.8]), np.array([0.01, 0.0, -0.02])
    imu = ImuSample(5, a, w)
    assert imu.accel_frd_mps2 is a and imu.gyro_frd_radps is w and imu.time_us == 5
    assert imu._accel_frd_mps2 == (0.1, 0.2, -9.8)
    assert sample_fields(imu) == ("time_us", "accel_frd_mps2", "gyro_frd_radps")


def test_zero_latency_sensors_skip_the_delay_line_but_keep_the_output_shape():
    cfg = dataclasses.replace(SensorConfig(), mag_latency_s=0.01)
    s = suite(cfg)
    got = [s.sample(truth(k * 4000)) for k in range(5)]
    assert [list(g) for g in got[:3]] == [["imu", "mag", "baro", "gps", "battery"],
                                          ["imu", "mag", "gps"], ["imu", "mag", "gps"]]
    assert got[1]["mag"] == [] and len(got[3]["mag"]) == 1  # 10 ms late
    assert not s.delays["imu"].queue and not s.delays["baro"].queue
