"""Tests of the JSBSim multirotor (sitl/physics.py) and its airframes (sitl/airframes/).

Physical properties only: rest on the ground, thrust-to-weight, mass, motor spin directions and
lag, wind drag, determinism, and recovery from a diverged integration.
"""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from missions.course import Pose, Wind
from missions.frames import GRAVITY_MPS2, quat_to_euler
from sitl.airframe import available_airframes, load_airframe
from sitl.physics import LBF, Multirotor, TrueState

REPO = Path(__file__).resolve().parent.parent
AIRFRAMES = ["racer5", "camquad"]
ORIGIN = (47.3977, 8.5456, 488.0)
HZ = 500.0
FORBIDDEN = ("incompatible", "failed to tie", "could not", "not found", "warning",
             "does not exist", "error", "unknown", "problem")


def make(name: str, down_m: float = 0.0, yaw_deg: float = 0.0, **kw) -> Multirotor:
    return Multirotor(load_airframe(name), *ORIGIN, Pose(0.0, 0.0, down_m, yaw_deg), HZ, **kw)


def airborne(name: str, **kw) -> Multirotor:
    return make(name, down_m=-30.0, **kw)


def finite(s: TrueState) -> bool:
    return all(np.all(np.isfinite(a)) for a in (
        s.position_ned_m, s.velocity_ned_mps, s.quat_wxyz, s.rates_frd_radps,
        s.specific_force_frd_mps2, s.motor_rpm, s.motor_current_a))


def total_thrust_n(m: Multirotor) -> float:
    return sum(m.fdm[f"propulsion/engine[{i}]/thrust-lbs"] for i in range(m.n_motors)) * LBF


# --------------------------------------------------------------------------- loading
LOAD_SCRIPT = r"""
import sys, dataclasses
from pathlib import Path
import jsbsim
from sitl.airframe import load_airframe
from sitl.physics import Multirotor
from missions.course import Pose
af = load_airframe(sys.argv[1])
if len(sys.argv) > 2:  # a copy of the airframe folder elsewhere (the self-test)
    d = Path(sys.argv[2])
    af = dataclasses.replace(af, model_dir=d, engine_dir=d / "engine")
# 1) as the simulator builds it (start-up output silenced), on the ground and in the air
for down in (0.0, -10.0):
    m = Multirotor(af, 47.0, 8.0, 400.0, Pose(0.0, 0.0, down, 30.0))
    m.set_motors([0.6] * af.motor_count)
    m.step(200)
    assert all(abs(x) < 1e6 for x in m.state().position_ned_m)
# 2) the same model loaded verbosely, so JSBSim reports everything it dislikes
fdm = jsbsim.FGFDMExec(None)
fdm.set_debug_level(1)
root = str(af.model_dir.parent)
assert fdm.load_model_with_paths(af.name, root, str(af.engine_dir), root), "load failed"
fdm["ic/h-agl-ft"] = 30.0
assert fdm.run_ic()
fdm["propulsion/set-running"] = -1
for i in range(af.motor_count):
    fdm[f"fcs/throttle-cmd-norm[{i}]"] = 0.5
for _ in range(100):
    fdm.run()
print("LOADED-OK")
"""


def load_output(name: str, model_dir: Path | None = None) -> tuple[int, str]:
    args = [sys.executable, "-c", LOAD_SCRIPT, name] + ([str(model_dir)] if model_dir else [])
    p = subprocess.run(args, capture_output=True, text=True, cwd=REPO, timeout=60)
    return p.returncode, p.stdout + p.stderr


def problems_in(output: str) -> list[str]:
    low = output.lower()
    return [w for w in FORBIDDEN if w in low]


def test_both_airframes_are_available():
    assert set(AIRFRAMES) <= set(available_airframes())


@pytest.mark.parametrize("name", AIRFRAMES)
def test_airframe_loads_without_jsbsim_warnings(name):
    rc, out = load_output(name)
    assert rc == 0, out
    assert "LOADED-OK" in out
    assert not problems_in(out), f"JSBSim complained loading {name}:\n{out}"


def test_the_warning_screen_catches_a_broken_airframe(tmp_path):
    """Self-test of the screen above: a model referring to a property that does not exist."""
    src = load_airframe("racer5").model_dir
    dst = tmp_path / "racer5"
    shutil.copytree(src, dst)
    xml = dst / "racer5.xml"
    xml.write_text(xml.read_text().replace("velocities/r-rad_sec", "velocities/rr-rad_sec"))
    rc, out = load_output("racer5", dst)
    assert rc != 0 or problems_in(out)


def test_physics_rate_below_400_hz_is_rejected():
    with pytest.raises(ValueError):
        Multirotor(load_airframe("racer5"), *ORIGIN, Pose(0, 0, 0, 0), physics_hz=200.0)


# --------------------------------------------------------------------------- at rest
@pytest.mark.parametrize("name", AIRFRAMES)
def test_rests_on_the_ground_with_motors_off(name):
    m = make(name, yaw_deg=37.0)
    s0 = m.state()
    assert s0.on_ground
    m.set_motors([0.0] * m.n_motors)
    forces = []
    for _ in range(50):  # 5 s
        m.step(50)
        s = m.state()
        assert s.on_ground
        forces.append(s.specific_force_frd_mps2)
    s = m.state()
    assert s.time_us == 5_000_000
    assert np.linalg.norm(s.position_ned_m - s0.position_ned_m) < 1e-3
    assert np.linalg.norm(s.velocity_ned_mps) < 1e-3
    assert np.abs(s.rates_frd_radps).max() < 1e-3
    np.testing.assert_allclose(np.mean(forces, axis=0), [0, 0, -GRAVITY_MPS2], atol=0.05)
    np.testing.assert_allclose(s.specific_force_frd_mps2, [0, 0, -GRAVITY_MPS2], atol=0.05)
    roll, pitch, yaw = quat_to_euler(s.quat_wxyz)
    assert abs(roll) < 0.01 and abs(pitch) < 0.01
    assert math.degrees(yaw) == pytest.approx(37.0, abs=0.5)
    # The body sits on its feet: close to the ground, not under it, not far above it.
    assert -0.5 < s.position_ned_m[2] <= 0.0
    np.testing.assert_allclose(s.motor_rpm, 0.0, atol=1.0)


def test_free_fall_with_motors_off():
    m = airborne("racer5")
    m.step(250)  # 0.5 s
    s = m.state()
    # Drag is small at 5 m/s: almost exactly g, an ideal accelerometer reads almost zero.
    assert s.velocity_ned_mps[2] == pytest.approx(0.5 * GRAVITY_MPS2, rel=0.03)
    assert np.linalg.norm(s.specific_force_frd_mps2) < 0.5
    assert not s.on_ground


# --------------------------------------------------------------------------- thrust and mass
def full_throttle_climb(name: str) -> tuple[float, float]:
    """Full throttle from rest on the ground; over the first 0.1 s after lift-off returns the
    largest thrust-to-weight measured from the climb acceleration and the mass = F / a."""
    m = make(name)
    m.set_motors([1.0] * m.n_motors)
    lift_step = None
    tw, masses = 0.0, []
    for i in range(int(1.0 * HZ)):
        m.step(1)
        s = m.state()
        if lift_step is None and not s.on_ground:
            lift_step = i
        if lift_step is not None:
            # In free air the accelerometer's -z is thrust (plus a little drag) over mass.
            a_up = -s.specific_force_frd_mps2[2]
            tw = max(tw, a_up / GRAVITY_MPS2)
            masses.append(total_thrust_n(m) / a_up)
            if i - lift_step >= 0.1 * HZ:
                break
        assert s.velocity_ned_mps[2] <= 1e-3  # never pushed down
    assert lift_step is not None, "never left the ground at full throttle"
    assert m.state().velocity_ned_mps[2] < -1.0  # climbing fast
    return tw, float(np.median(masses))


def test_racer5_thrust_to_weight_and_mass():
    tw, mass = full_throttle_climb("racer5")
    assert 4.0 <= tw <= 10.0, tw
    assert mass == pytest.approx(0.80, rel=0.03)


def test_camquad_thrust_to_weight_and_mass():
    tw, mass = full_throttle_climb("camquad")
    assert 2.0 <= tw <= 6.0, tw
    assert mass == pytest.approx(1.50, rel=0.03)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_more_throttle_more_thrust(name):
    thrusts = []
    for u in (0.2, 0.4, 0.6, 0.8, 1.0):
        m = airborne(name)
        m.set_motors([u] * m.n_motors)
        m.step(int(0.3 * HZ))
        thrusts.append(total_thrust_n(m))
    assert all(b > a for a, b in zip(thrusts, thrusts[1:])), thrusts


# --------------------------------------------------------------------------- motors
def response_to_differential(name: str, plus: tuple[int, ...], base=0.5, delta=0.05,
                             steps=50) -> np.ndarray:
    m = airborne(name)
    m.set_motors([base] * m.n_motors)
    m.step(25)  # spin up evenly first
    m.set_motors([base + delta if i in plus else base - delta for i in range(m.n_motors)])
    m.step(steps)
    return m.state().rates_frd_radps


@pytest.mark.parametrize("name", AIRFRAMES)
def test_ccw_motors_1_and_2_faster_yaw_clockwise(name):
    p, q, r = response_to_differential(name, (0, 1))
    assert r > 0.1, (p, q, r)  # NED r > 0: clockwise seen from above
    assert abs(p) < 0.05 * r and abs(q) < 0.05 * r


@pytest.mark.parametrize("name", AIRFRAMES)
def test_cw_motors_3_and_4_faster_yaw_anticlockwise(name):
    p, q, r = response_to_differential(name, (2, 3))
    assert r < -0.1, (p, q, r)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_right_motors_1_and_4_faster_roll_left(name):
    p, q, r = response_to_differential(name, (0, 3))
    assert p < -0.1, (p, q, r)
    assert abs(q) < 0.05 * abs(p) and abs(r) < 0.05 * abs(p)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_front_motors_1_and_3_faster_pitch_up(name):
    p, q, r = response_to_differential(name, (0, 2))
    assert q > 0.1, (p, q, r)
    assert abs(p) < 0.05 * q and abs(r) < 0.05 * q


@pytest.mark.parametrize("name", AIRFRAMES)
@pytest.mark.parametrize("u0,u1", [(0.3, 0.6), (0.6, 0.3)])
def test_motor_time_constant(name, u0, u1):
    m = airborne(name)
    m.set_motors([u0] * m.n_motors)
    m.step(int(0.5 * HZ))
    r0 = m.state().motor_rpm.copy()
    m.set_motors([u1] * m.n_motors)
    rpm = []
    for _ in range(int(0.4 * HZ)):
        m.step(1)
        rpm.append(m.state().motor_rpm)
    rpm = np.array(rpm)
    r1 = rpm[-1]
    assert np.all(np.abs(r1 - r0) > 0.2 * r0), "the step barely changed the rotor speed"
    frac = (rpm - r0) / (r1 - r0)  # 0 -> 1 whichever way the step went
    tau_s = (np.argmax(frac[:, 0] >= 1 - math.exp(-1)) + 1) / HZ
    assert 0.010 <= tau_s <= 0.080, tau_s
    # First order: settled to 5 % within about 3 tau (plus inflow drift), and no overshoot.
    k3 = int(4 * tau_s * HZ)
    assert np.all(np.abs(frac[k3:] - 1) < 0.05)
    assert frac.max() < 1.05
    # All four motors are the same.
    np.testing.assert_allclose(rpm[-1], rpm[-1].mean(), rtol=1e-3)


# --------------------------------------------------------------------------- wind
def horizontal_velocity_after(name: str, wind: Wind, seconds: float = 1.0) -> np.ndarray:
    m = airborne(name, wind=wind)
    m.set_motors([0.40] * m.n_motors)  # near hover for racer5
    m.step(int(seconds * HZ))
    return m.state().velocity_ned_mps


@pytest.mark.parametrize("name", AIRFRAMES)
def test_drag_follows_the_wind(name):
    calm = horizontal_velocity_after(name, Wind())
    assert np.linalg.norm(calm[:2]) < 1e-3
    for w in ((3.0, 0.0, 0.0), (0.0, 3.0, 0.0), (-2.0, -2.0, 0.0)):
        dv = (horizontal_velocity_after(name, Wind(w)) - calm)[:2]
        wh = np.array(w[:2])
        assert np.linalg.norm(dv) > 0.02, (w, dv)
        cos = dv @ wh / (np.linalg.norm(dv) * np.linalg.norm(wh))
        assert cos > 0.99, (w, dv)
        assert np.linalg.norm(dv) < np.linalg.norm(wh)  # pushed, never faster than the air


def test_stronger_wind_pushes_harder():
    v = [np.linalg.norm(horizontal_velocity_after("racer5", Wind((s, 0.0, 0.0)))[:2])
         for s in (1.0, 3.0, 6.0)]
    assert v[0] < v[1] < v[2]


# --------------------------------------------------------------------------- determinism
def gusty_trajectory(seed: int, name: str = "racer5") -> np.ndarray:
    m = airborne(name, wind=Wind((2.0, 1.0, 0.0), gust_std_mps=1.5, gust_tau_s=0.5), seed=seed)
    m.set_motors([0.40, 0.41, 0.39, 0.40])
    out = []
    for _ in range(100):
        m.step(5)
        s = m.state()
        out.append(np.concatenate([s.position_ned_m, s.velocity_ned_mps, s.quat_wxyz,
                                   s.rates_frd_radps, s.motor_rpm]))
    return np.array(out)


def test_same_seed_same_trajectory():
    a, b = gusty_trajectory(7), gusty_trajectory(7)
    np.testing.assert_array_equal(a, b)


def test_different_seed_different_gusts():
    a, c = gusty_trajectory(7), gusty_trajectory(8)
    assert np.abs(a[:, :3] - c[:, :3]).max() > 1e-3


def test_gusts_move_the_vehicle_relative_to_the_mean_wind():
    m = airborne("racer5", wind=Wind((2.0, 1.0, 0.0), gust_std_mps=1.5, gust_tau_s=0.5), seed=1)
    m.step(int(HZ))
    assert np.linalg.norm(m.gust_ned_mps) > 0.0
    steady = airborne("racer5", wind=Wind((2.0, 1.0, 0.0)))
    steady.step(int(HZ))
    assert np.linalg.norm(m.state().velocity_ned_mps - steady.state().velocity_ned_mps) > 1e-3


# --------------------------------------------------------------------------- divergence
def at_rest(s: TrueState) -> bool:
    roll, pitch, _ = quat_to_euler(s.quat_wxyz)
    return (s.on_ground and np.linalg.norm(s.velocity_ned_mps) < 1e-3
            and np.abs(s.rates_frd_radps).max() < 1e-3 and abs(roll) < 0.01
            and abs(pitch) < 0.01 and -0.5 < s.position_ned_m[2] <= 0.0)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_one_motor_full_on_the_ground_stays_finite_or_recovers(name):
    m = make(name)
    m.set_motors([1.0, 0.0, 0.0, 0.0])
    moved = 0.0
    for _ in range(int(8.0 * HZ / 2)):  # 8 s, checked every 2 steps as the simulator does
        m.step(2)
        if m.diverged():
            m.reset_on_ground()
            s = m.state()
            assert finite(s)
            assert at_rest(s), s
            m.set_motors([1.0, 0.0, 0.0, 0.0])
        s = m.state()
        assert finite(s), s
        moved = max(moved, float(np.linalg.norm(s.position_ned_m[:2])))
    assert moved > 0.05  # it did tumble: the test exercised the hard case
    assert m.resets == 0 or m.resets < 100


def test_reset_on_ground_puts_a_flying_vehicle_at_rest_where_it_is():
    m = make("racer5")
    m.set_motors([0.6] * 4)
    m.step(int(1.0 * HZ))
    s = m.state()
    assert not s.on_ground and np.linalg.norm(s.velocity_ned_mps) > 1.0
    m.reset_on_ground()
    r = m.state()
    assert finite(r) and at_rest(r), r
    np.testing.assert_allclose(r.position_ned_m[:2], s.position_ned_m[:2], atol=0.05)
    assert m.resets == 1
    # Motors stopped: it stays put.
    m.step(int(1.0 * HZ))
    assert np.linalg.norm(m.state().position_ned_m - r.position_ned_m) < 1e-3
    assert not m.diverged()


def test_diverged_flags_nan_and_absurd_rates():
    m = airborne("racer5")
    assert not m.diverged()
    m.fdm["ic/p-rad_sec"] = 200.0  # beyond anything a rigid quadrotor survives
    assert m.fdm.run_ic()
    assert m.diverged()
    m.reset_on_ground()
    assert not m.diverged() and at_rest(m.state())
    m.fdm["ic/u-fps"] = 600.0 / 0.3048  # 600 m/s: no multirotor flies that fast
    assert m.fdm.run_ic()
    assert m.diverged()


# --------------------------------------------------------------------------- hot path
VECTORS = ("position_ned_m", "velocity_ned_mps", "quat_wxyz", "rates_frd_radps",
           "specific_force_frd_mps2", "motor_rpm", "motor_current_a")


def reference_state(m: Multirotor) -> dict:
    """The state as first computed, all numpy (the scalar rewrite must match it bit for bit)."""
    from missions.frames import euler_to_quat
    from sitl.physics import FT, SLUG
    v = [n.get_double_value() for n in m._state_nodes]
    mo = [n.get_double_value() for n in m._motor_nodes]
    k = LBF / (v[16] * SLUG)
    return {"position_ned_m": m._start_ned + m._r_ecef_ned @ (np.array(v[0:3]) * FT - m._ecef0),
            "velocity_ned_mps": np.array(v[3:6]) * FT,
            "quat_wxyz": euler_to_quat(v[6], v[7], v[8]), "rates_frd_radps": np.array(v[9:12]),
            "specific_force_frd_mps2": np.array(v[12:15]) * k,
            "motor_rpm": np.array(mo[:m.n_motors]), "motor_current_a": np.array(mo[m.n_motors:]),
            "on_ground": abs(v[15]) > 1e-6}


def test_state_is_bit_identical_to_the_numpy_reference():
    m = make("racer5", down_m=-3.0, yaw_deg=37.0, wind=Wind((1.0, -2.0, 0.0)))
    m.set_motors([0.5, 0.3, 0.45, 0.32])  # tumble, fall and land
    seen = set()
    for _ in range(600):
        m.step(1)
        s, ref = m.state(), reference_state(m)
        for name in VECTORS:
            a = getattr(s, name)
            assert a.dtype == ref[name].dtype and a.tobytes() == ref[name].tobytes(), name
            assert getattr(s, "_" + name) == tuple(ref[name].tolist())
        assert s.on_ground == ref["on_ground"] and s.time_us == m.time_us
        seen.add(s.on_ground)
    assert seen == {False, True}  # in the air, then on the ground
    assert m.state_from(m.read()).quat_wxyz.tobytes() == s.quat_wxyz.tobytes()


def test_step_each_is_repeated_single_steps_and_rounds_time_per_step():
    a = Multirotor(load_airframe("racer5"), *ORIGIN, Pose(0.0, 0.0, -5.0, 0.0), 600.0)
    b = Multirotor(load_airframe("racer5"), *ORIGIN, Pose(0.0, 0.0, -5.0, 0.0), 600.0)
    for m in (a, b):
        m.set_motors([0.45] * 4)
    for _ in range(50):
        for _ in range(2):
            a.step(1)
        b.step_each(2)
    assert a.time_us == b.time_us == 50 * 2 * 1667  # 1666.67 us steps, each rounded
    for name in VECTORS:
        assert getattr(a.state(), name).tobytes() == getattr(b.state(), name).tobytes()


def test_gusts_are_bit_identical_to_the_numpy_update():
    import copy
    w = Wind((2.0, 1.0, 0.0), gust_std_mps=1.5, gust_tau_s=0.5)
    m = airborne("racer5", wind=w, seed=4)
    for _ in range(20):
        g0, rng = m.gust_ned_mps.copy(), copy.deepcopy(m.rng)
        m._apply_wind()
        a = math.exp(-m.dt_s / w.gust_tau_s)
        want = a * g0 + w.gust_std_mps * math.sqrt(1 - a * a) * rng.standard_normal(3)
        assert m.gust_ned_mps.tobytes() == want.tobytes()
        total = np.asarray(w.mean_ned_mps) + want
        assert m.fdm["atmosphere/wind-north-fps"] == total[0] / 0.3048
        assert m.fdm["atmosphere/wind-down-fps"] == total[2] / 0.3048


def test_diverged_agrees_with_its_definition_on_edge_values():
    from sitl.physics import _diverged

    def definition(v):
        w = v[3:12]
        return not all(math.isfinite(x) for x in w) or max(abs(x) for x in w[6:9]) > 150.0 \
            or max(abs(x) for x in w[0:3]) > 500.0
    edge = [0.0, -0.0, 3.1, 149.9, 150.0, 150.0001, -150.0, -150.0001, 500.0, 500.0001,
            -500.0, -501.0, 1e308, math.inf, -math.inf, math.nan]
    rng = np.random.default_rng(0)
    for _ in range(20_000):
        v = [edge[i] for i in rng.integers(len(edge), size=25)]
        assert _diverged(v) == definition(v), v


def test_true_state_built_by_hand_reads_back_as_given():
    arrays = [np.array([1.0, 2.0, 3.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
              np.zeros(3), np.array([0.0, 0.0, -9.8]), np.full(4, 100.0), np.ones(4)]
    s = TrueState(7, *arrays, True)
    for name, a in zip(VECTORS, arrays):
        assert getattr(s, name) is a  # the very arrays, as a dataclass would hold them
        assert getattr(s, "_" + name) == tuple(a.tolist())
    assert s.time_us == 7 and s.on_ground
    assert TrueState.FIELDS == ("time_us", *VECTORS, "on_ground")
    assert "position_ned_m=array([1., 2., 3.])" in repr(s)
