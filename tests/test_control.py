"""Tests of the control cascade (autopilot/control/).

Pure-core tests of physical properties (mixer priorities, tilt and thrust limits, anti-windup,
every setpoint combination, the quaternion kernels against missions.frames), and closed-loop
flights in sitl.sim.Simulation on ground truth, no wind, for racer5 and camquad.
"""
from __future__ import annotations

import dataclasses
import math
import re
import shutil

import numpy as np
import pytest

from autopilot.control import ControlCascade, ControlError, airframe_params
from autopilot.control.airframes import AirframeParamsError
from autopilot.control.attitude import AttitudeControl
from autopilot.control.hover_thrust import HoverThrustEstimator
from autopilot.control.mixer import THR_MDL_FAC, QuadXMixer
from autopilot.control.position import PositionControl, constrain_xy
from autopilot.control import quat as Q
from autopilot.control.rate import RateControl
from autopilot.messages import (AttitudeSetpoint, EstimatorHealth, RatesSetpoint, Setpoint,
                                TrajectorySetpoint, VehicleEstimate)
from autopilot.params import ParamError, ParamStore, declarations
from missions import frames as F
from missions.course import Pose, Wind, load_course
from sitl.airframe import load_airframe
from sitl.physics import LBF, Multirotor
from sitl.sim import SimConfig, Simulation
from sitl.testflyer import mix_quad_x

G = F.GRAVITY_MPS2
RNG = np.random.default_rng(1234)
DT = 0.004


def random_quats(n: int) -> list[np.ndarray]:
    return [F.quat_normalize(RNG.standard_normal(4)) for _ in range(n)]


def tilt_of(q) -> float:
    """Angle between the body z axis and the world z axis (rad)."""
    return math.acos(max(-1.0, min(1.0, Q.dcm_z(tuple(q))[2])))


# =========================================================================== quaternion kernels
def test_quat_kernels_match_missions_frames():
    for a, b in zip(random_quats(50), random_quats(50)):
        np.testing.assert_allclose(Q.qmul(tuple(a), tuple(b)), F.quat_multiply(a, b), atol=1e-12)
        r = F.quat_to_rotmat(a)
        np.testing.assert_allclose(Q.dcm_z(tuple(a)), r[:, 2], atol=1e-12)
        np.testing.assert_allclose(Q.world_z_in_body(tuple(a)), r[2, :], atol=1e-12)
        assert Q.yaw_of(tuple(a)) == pytest.approx(F.quat_to_euler(a)[2], abs=1e-12)
        np.testing.assert_allclose(Q.rotmat_columns_to_quat(r[:, 0], r[:, 1], r[:, 2]),
                                   F.rotmat_to_quat(r), atol=1e-12)
        np.testing.assert_allclose(F.quat_multiply(a, Q.qconj(tuple(a))), [1, 0, 0, 0],
                                   atol=1e-12)


def test_from_two_vectors_turns_src_onto_dst_also_antiparallel():
    vs = [F.quat_to_rotmat(q)[:, 2] for q in random_quats(30)]
    pairs = list(zip(vs, vs[1:])) + [(v, -v) for v in vs[:5]] + [((0, 0, 1.0), (0, 0, -1.0))]
    for s, d in pairs:
        q = Q.from_two_vectors(tuple(s), tuple(d))
        np.testing.assert_allclose(F.quat_to_rotmat(np.array(q)) @ np.asarray(s), d, atol=1e-9)


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5, math.pi])
def test_bodyz_yaw_to_quat_has_that_axis_and_heading(yaw):
    for q in random_quats(20):
        z = F.quat_to_rotmat(q)[:, 2]
        if z[2] < 0.05:
            continue  # upright half only: the heading is defined there
        qs = np.array(Q.bodyz_yaw_to_quat(tuple(z), yaw))
        np.testing.assert_allclose(F.quat_to_rotmat(qs)[:, 2], z, atol=1e-9)
        # the body x axis lies in the vertical plane of the yaw direction
        x = F.quat_to_rotmat(qs)[:, 0]
        d = math.atan2(x[1], x[0]) - yaw
        assert abs(math.sin(d)) < 1e-9 and math.cos(d) > 0


# =========================================================================== mixer
def achieved(m: QuadXMixer):
    return m.achieved  # (thrust, roll, pitch, yaw)


def test_mixer_signs_match_the_testflyer_and_px4_quad_x():
    m = QuadXMixer(0.0)  # linear curve: commands are thrusts
    for axis in range(3):
        torque = [0.0, 0.0, 0.0]
        torque[axis] = 0.1
        got = m.mix(0.5, *torque)
        ref = mix_quad_x(0.5, *torque)
        np.testing.assert_allclose(got, ref, atol=1e-12)
    # +roll: left motors (2 RL, 3 FL) up; +pitch: front (1, 3) up; +yaw: CCW (1, 2) up
    u = m.mix(0.5, 0.1, 0, 0)
    assert u[1] > u[0] and u[2] > u[3]
    u = m.mix(0.5, 0, 0.1, 0)
    assert u[0] > u[1] and u[2] > u[3]
    u = m.mix(0.5, 0, 0, 0.1)
    assert u[0] > u[2] and u[1] > u[3]


def test_full_thrust_plus_roll_keeps_the_roll_torque_and_gives_up_thrust():
    m = QuadXMixer()
    m.mix(1.0, 0.3, 0.0, 0.0)
    t, r, p, y = achieved(m)
    assert r == pytest.approx(0.3, abs=1e-9)
    assert p == pytest.approx(0.0, abs=1e-9)
    assert t == pytest.approx(0.7, abs=1e-9)
    assert m.sat_pos == (False, False, False) and m.thrust_sat and m.saturated


def test_yaw_is_dropped_first_then_thrust_roll_and_pitch_are_kept():
    m = QuadXMixer()
    m.mix(0.9, 0.2, -0.1, 0.4)
    t, r, p, y = achieved(m)
    assert (r, p) == (pytest.approx(0.2, abs=1e-9), pytest.approx(-0.1, abs=1e-9))
    assert y < 0.4 - 1e-3
    assert m.sat_pos[2] and not m.sat_pos[0] and not m.sat_neg[1]
    assert max(m.motor_thrust) <= 1.0 and min(m.motor_thrust) >= 0.0
    # at mid thrust the same yaw fits and is delivered in full
    m.mix(0.5, 0.0, 0.0, 0.2)
    assert achieved(m)[3] == pytest.approx(0.2, abs=1e-9) and not m.saturated


def test_airmode_raises_thrust_at_zero_to_keep_roll_and_pitch():
    m = QuadXMixer()
    m.mix(0.0, 0.1, 0.05, 0.0)
    t, r, p, y = achieved(m)
    assert r == pytest.approx(0.1, abs=1e-9) and p == pytest.approx(0.05, abs=1e-9)
    assert t > 0.0


def test_mixer_outputs_stay_in_range_and_report_what_they_cut():
    m = QuadXMixer()
    for _ in range(2000):
        thr = RNG.uniform(-0.2, 1.2)
        tq = RNG.uniform(-1.0, 1.0, 3)
        u = m.mix(thr, *tq)
        assert all(0.0 <= x <= 1.0 for x in u)
        ta, ra, pa, ya = achieved(m)
        for i, (want, got) in enumerate(zip(tq, (ra, pa, ya))):
            if want - got > 1e-3:
                assert m.sat_pos[i]
            if got - want > 1e-3:
                assert m.sat_neg[i]
        # roll/pitch come before yaw: yaw is only cut while roll and pitch are whole
        if (m.sat_pos[2] or m.sat_neg[2]) and abs(tq[0]) + abs(tq[1]) <= 0.5:
            assert abs(ra - tq[0]) < 1e-6 and abs(pa - tq[1]) < 1e-6


def test_thrust_curve_inverts_the_thr_mdl_fac_model():
    for k in (0.0, 0.3, 0.88, 1.0):
        m = QuadXMixer(k)
        for t in np.linspace(0, 1, 21):
            u = m.thrust_to_command(t)
            assert 0.0 <= u <= 1.0
            assert m.command_to_thrust(u) == pytest.approx(t, abs=1e-9)


def static_thrust_curve(name: str, tmp_path, throttles) -> np.ndarray:
    """JSBSim's static thrust of an airframe: the model copied with a 20 kg mass, so it sits
    on its feet at full throttle with the propellers at zero advance ratio."""
    af = load_airframe(name)
    d = tmp_path / name
    shutil.copytree(af.model_dir, d)
    xml = d / f"{name}.xml"
    xml.write_text(re.sub(r'<emptywt unit="KG">[^<]*</emptywt>',
                          '<emptywt unit="KG"> 20.0 </emptywt>', xml.read_text()))
    engine = d / "engine" if (d / "engine").exists() else af.engine_dir
    heavy = dataclasses.replace(af, model_dir=d, engine_dir=engine)
    out = []
    for u in throttles:
        m = Multirotor(heavy, 47.4, 8.5, 400.0, Pose(0, 0, 0, 0), 500.0)
        m.set_motors([u] * 4)
        m.step(300)
        assert m.state().on_ground
        out.append(sum(m.fdm[f"propulsion/engine[{i}]/thrust-lbs"] for i in range(4)) * LBF)
    return np.array(out)


def fit_thr_mdl_fac(u: np.ndarray, thrust_n: np.ndarray, t_max_n: float) -> float:
    """Least squares k of t = (1-k) u + k u^2 with t = T / T(1)."""
    f, g = thrust_n / t_max_n, u - u * u
    return float(np.sum(g * (u - f)) / np.sum(g * g))


def test_thr_mdl_fac_fits_the_racer5_static_thrust(tmp_path):
    u = np.array([0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    thrust = static_thrust_curve("racer5", tmp_path, u)
    k = fit_thr_mdl_fac(u[:-1], thrust[:-1], thrust[-1])
    default = declarations()[THR_MDL_FAC].default
    assert k == pytest.approx(default, abs=0.03)
    # With the default, commanded thrust fractions come out linear within 4 % of full thrust
    m = QuadXMixer(default)
    t_cmd = np.array([m.command_to_thrust(x) for x in u])
    assert np.max(np.abs(thrust / thrust[-1] - t_cmd)) < 0.04


def test_camquad_airframe_file_sets_its_own_thrust_curve(tmp_path):
    u = np.array([0.3, 0.5, 0.7, 0.9, 1.0])
    thrust = static_thrust_curve("camquad", tmp_path, u)
    k = fit_thr_mdl_fac(u[:-1], thrust[:-1], thrust[-1])
    assert airframe_params("camquad")["THR_MDL_FAC"] == pytest.approx(k, abs=0.05)


# =========================================================================== rate control
def make_rate(**kw) -> RateControl:
    rc = RateControl()
    rc.set_gains(kw.get("p", (0.03, 0.03, 0.15)), kw.get("i", (0.04, 0.04, 0.2)),
                 kw.get("d", (0.0005, 0.0005, 0.0)))
    rc.lim_int = (0.1, 0.1, 0.15)
    return rc


def test_rate_p_term_sign_and_no_derivative_kick_on_a_setpoint_step():
    rc = make_rate()
    t0 = rc.update((0, 0, 0), (0, 0, 0), DT, False)
    t1 = rc.update((0, 0, 0), (2.0, -1.0, 0.5), DT, False)
    assert t0 == (0.0, 0.0, 0.0)
    # derivative acts on the measurement: the step only moves the P term (and I by one step)
    np.testing.assert_allclose(t1, (0.06, -0.03, 0.075), atol=1e-12)


def test_rate_d_term_opposes_angular_acceleration():
    rc = make_rate(p=(0, 0, 0), i=(0, 0, 0))
    rc.update((0, 0, 0), (0, 0, 0), DT, False)
    t = rc.update((0.4, 0, 0), (0, 0, 0), DT, False)
    assert t[0] < 0.0


def test_rate_integrator_is_bounded_frozen_when_saturated_and_zero_when_landed():
    rc = make_rate()
    for _ in range(5000):  # 20 s of a persistent 1 rad/s error
        rc.update((0, 0, 0), (1.0, -1.0, 1.0), DT, False)
    np.testing.assert_allclose(rc.integral, (0.1, -0.1, 0.15))
    rc.reset_integral()
    rc.set_saturation((True, False, False), (False, True, False))
    for _ in range(100):
        rc.update((0, 0, 0), (1.0, -1.0, -1.0), DT, False)
    assert rc.integral[0] == 0.0 and rc.integral[1] == 0.0  # pushing into saturation: frozen
    assert rc.integral[2] < 0.0  # not saturated: integrates
    rc.set_saturation((True, False, False), (False, False, False))
    rc.update((0, 0, 0), (-1.0, 0.0, 0.0), DT, False)
    assert rc.integral[0] < 0.0  # out of saturation: allowed
    rc.update((0, 0, 0), (1.0, 1.0, 1.0), DT, True)
    assert rc.integral == [0.0, 0.0, 0.0]


# =========================================================================== attitude control
def make_att(p=(9.0, 9.0, 4.0), w=0.4, lim_deg=(720, 720, 300)) -> AttitudeControl:
    ac = AttitudeControl()
    ac.set_gains(p, w)
    ac.rate_limit = tuple(math.radians(x) for x in lim_deg)
    return ac


def reference_attitude_law(q, qd, gain, w, yawspeed, lim):
    """PX4's AttitudeControl::update composed from the quaternion kernels, step by step."""
    e_z, e_z_d = Q.dcm_z(q), Q.dcm_z(qd)
    qd_red = Q.from_two_vectors(e_z, e_z_d)
    if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5:
        qd_red = qd
    else:
        qd_red = Q.qmul(qd_red, q)
    qm = Q.qmul(Q.qconj(qd_red), qd)
    if qm[0] < 0:
        qm = tuple(-c for c in qm)
    mw, mz = min(max(qm[0], -1.0), 1.0), min(max(qm[3], -1.0), 1.0)
    qd = Q.qmul(qd_red, (math.cos(w * math.acos(mw)), 0.0, 0.0, math.sin(w * math.asin(mz))))
    qe = Q.qmul(Q.qconj(q), qd)
    s = 2.0 if qe[0] >= 0 else -2.0
    gz = gain[2] / w if w > 1e-4 else gain[2]
    r = np.array([s * qe[1] * gain[0], s * qe[2] * gain[1], s * qe[3] * gz])
    r += np.array(Q.world_z_in_body(q)) * yawspeed
    return np.clip(r, -np.array(lim), np.array(lim))


def test_attitude_law_matches_px4_composed_from_the_kernels():
    lim = (8.0, 7.0, 6.0)
    for k, (q, qd) in enumerate(zip(random_quats(400), random_quats(400))):
        if k % 4 == 1:
            qd = q
        elif k % 4 == 2:  # thrust axis upside down: the corner cases
            qd = F.quat_multiply(q, F.euler_to_quat(math.pi, 0, RNG.uniform(-1, 1)))
        w, ff = RNG.uniform(0.05, 1.0), RNG.uniform(-2, 2)
        ac = make_att(p=(9.0, 8.0, 2.8), w=w)
        ac.rate_limit = lim
        ac.set_setpoint(tuple(qd), ff)
        np.testing.assert_allclose(ac.update(tuple(q)),
                                   reference_attitude_law(tuple(q), tuple(qd), (9.0, 8.0, 2.8),
                                                          w, ff, lim), atol=1e-9)


def test_attitude_error_gives_proportional_rates_about_the_right_axes():
    ac = make_att()
    q = F.euler_to_quat(0, 0, 0.7)
    ac.set_setpoint(tuple(q))
    np.testing.assert_allclose(ac.update(tuple(q)), (0, 0, 0), atol=1e-12)
    ac.set_setpoint(tuple(F.euler_to_quat(0.1, 0, 0.7)))
    r = ac.update(tuple(q))
    assert r[0] == pytest.approx(9.0 * 2 * math.sin(0.05), rel=1e-6)
    assert abs(r[1]) < 1e-9 and abs(r[2]) < 1e-9
    ac.set_setpoint(tuple(F.euler_to_quat(0, -0.1, 0.7)))
    r = ac.update(tuple(q))
    assert r[1] < 0 and abs(r[0]) < 1e-9


def tilt_error_history(yaw_weight: float, sp, seconds=0.4, dt=0.002) -> np.ndarray:
    """Angle (deg) between body z and the setpoint's, flying the commanded rates exactly."""
    ac = make_att(p=(9.0, 9.0, 2.8), w=yaw_weight, lim_deg=(5000, 5000, 5000))
    qd = tuple(F.euler_to_quat(*sp))
    ac.set_setpoint(qd)
    q, zd, out = (1.0, 0.0, 0.0, 0.0), Q.dcm_z(qd), []
    for _ in range(int(seconds / dt)):
        r = ac.update(q)
        q = Q.qnormalize(Q.qmul(q, (1.0, 0.5 * r[0] * dt, 0.5 * r[1] * dt, 0.5 * r[2] * dt)))
        out.append(math.degrees(math.acos(min(1.0, float(np.dot(Q.dcm_z(q), zd))))))
    return np.array(out)


def test_yaw_weight_prioritizes_roll_and_pitch():
    """With a weak yaw gain, full-attitude control drags the thrust axis along a detour while
    yaw catches up; the reduced attitude (MC_YAW_WEIGHT < 1) straightens the tilt first."""
    sp = (0.3, 0.0, 2.0)
    full, reduced = tilt_error_history(1.0, sp), tilt_error_history(0.4, sp)
    k = int(0.2 / 0.002)
    assert reduced[k] < 0.8 * full[k]
    assert np.all(np.diff(reduced) <= 1e-9)  # monotonic: no detour
    # pure yaw error: the weight is compensated in the gain, same yaw rate either way
    q = (1.0, 0.0, 0.0, 0.0)
    a, b = make_att(w=1.0), make_att(w=0.4)
    for ac in (a, b):
        ac.set_setpoint(tuple(F.euler_to_quat(0, 0, 0.2)))
    assert a.update(q)[2] == pytest.approx(b.update(q)[2], rel=0.02)


def test_attitude_rates_never_exceed_the_limits_and_stay_finite():
    ac = make_att(lim_deg=(200, 150, 100))
    lim = ac.rate_limit
    for q, qd in zip(random_quats(300), random_quats(300)):
        ac.set_setpoint(tuple(qd), RNG.uniform(-5, 5))
        r = ac.update(tuple(q))
        assert all(math.isfinite(x) for x in r)
        assert all(abs(x) <= l + 1e-12 for x, l in zip(r, lim))
    # upside down: thrust axes opposite
    ac.set_setpoint((1.0, 0, 0, 0))
    assert all(math.isfinite(x) for x in ac.update(tuple(F.euler_to_quat(math.pi, 0, 0))))


def test_yawspeed_feed_forward_is_about_world_z():
    ac = make_att()
    q = tuple(F.euler_to_quat(0.3, 0, 0))
    ac.set_setpoint(q, 1.0)
    r = ac.update(q)
    # world z in body axes of a rolled vehicle: (0, sin, cos) of the roll
    np.testing.assert_allclose(r, (0.0, math.sin(0.3), math.cos(0.3)), atol=1e-9)


# =========================================================================== position control
def make_pos(hover=0.2, **over) -> PositionControl:
    pc = PositionControl.from_params(ParamStore(over))
    pc.hover_thrust = hover
    return pc


def pos_update(pc: PositionControl, state_pos=(0.0, 0.0, -5.0), state_vel=(0.0, 0.0, 0.0),
               **setpoint) -> PositionControl:
    """One step from a given state; ``setpoint`` are ``set_setpoint``'s arguments."""
    pc.set_state(state_pos, state_vel, (0.0, 0.0, 0.0), 0.3)
    pc.set_setpoint(**setpoint)
    pc.update(DT)
    return pc


def test_hold_at_the_setpoint_is_level_hover_with_the_commanded_yaw():
    pc = pos_update(make_pos(0.2), state_pos=(1, 2, -5), pos=(1, 2, -5), yaw_rad=1.2)
    assert pc.collective == pytest.approx(0.2, abs=1e-9)
    assert tilt_of(pc.q_sp) < 1e-9
    assert Q.yaw_of(pc.q_sp) == pytest.approx(1.2, abs=1e-9)
    np.testing.assert_allclose(pc.thrust_ned, (0, 0, -0.2), atol=1e-9)


def test_tilt_and_thrust_limits_hold_for_any_acceleration_demand():
    pc = make_pos(MPC_TILTMAX_AIR=35.0, MPC_THR_MIN=0.08, MPC_THR_MAX=0.9,
                  MPC_ACC_HOR_MAX=40.0, MPC_ACC_UP_MAX=40.0, MPC_ACC_DOWN_MAX=15.0)
    tilt_max = math.radians(35.0)
    for scale in (1.0, 10.0, 100.0, 1e4):
        for _ in range(200):
            acc = tuple(RNG.standard_normal(3) * scale)
            pos_update(pc, acc=acc)
            assert tilt_of(pc.q_sp) <= tilt_max + 1e-9
            t = math.sqrt(sum(x * x for x in pc.thrust_ned))
            assert pc.collective == pytest.approx(t, abs=1e-12)
            assert 0.08 - 1e-9 <= pc.collective <= 0.9 + 1e-9
            # the thrust vector and the attitude setpoint agree
            np.testing.assert_allclose(Q.dcm_z(pc.q_sp), -np.array(pc.thrust_ned) / t,
                                       atol=1e-9)
    # far-away position setpoints as well, with integrators running
    for _ in range(200):
        pos_update(pc, pos=tuple(RNG.standard_normal(3) * 1000))
        assert tilt_of(pc.q_sp) <= tilt_max + 1e-9


def test_setpoint_combinations_give_sane_outputs():
    h = 0.2
    # position only, 10 m north: horizontal speed limited to the cruise speed, tilting north
    pc = pos_update(make_pos(h), pos=(10.0, 0.0, -5.0))
    assert pc.vel_sp[0] == pytest.approx(5.0) and abs(pc.vel_sp[1]) < 1e-12
    assert pc.thrust_ned[0] > 0.0 and pc.thrust_ned[2] < 0.0
    assert F.quat_to_euler(np.array(pc.q_sp))[1] < 0.0  # nose down to go north
    # position + velocity feed-forward: the speed limit is MPC_XY_VEL_MAX
    pc = pos_update(make_pos(h), pos=(0.0, 100.0, -5.0), vel=(0.0, 8.0, 0.0))
    assert math.hypot(*pc.vel_sp[:2]) == pytest.approx(20.0)
    pc = pos_update(make_pos(h), pos=(0.0, 0.0, -5.0), vel=(0.0, 8.0, 0.0))
    assert pc.vel_sp[1] == pytest.approx(8.0) and pc.thrust_ned[1] > 0.0
    # velocity only, NED: 2 m/s down from rest -> less thrust than hover, level
    pc = pos_update(make_pos(h), vel=(0.0, 0.0, 2.0))
    assert pc.collective < h and tilt_of(pc.q_sp) < 1e-9
    pc = pos_update(make_pos(h), vel=(0.0, 0.0, -2.0))
    assert pc.collective > h
    pc = pos_update(make_pos(h), state_vel=(4.0, 0.0, 0.0), vel=(4.0, 0.0, 0.0))
    assert tilt_of(pc.q_sp) < 1e-9  # at the commanded velocity: nothing to do
    # acceleration only: pure feed-forward through the thrust model (decoupled), no
    # velocity control whatever the velocity
    pc = pos_update(make_pos(h), state_vel=(3.0, 3.0, 3.0), acc=(2.0, 0.0, 0.0))
    assert pc.vel_sp == (3.0, 3.0, 3.0)
    assert pc.thrust_ned[0] == pytest.approx(2.0 * h / G, rel=1e-9)
    assert pc.thrust_ned[1] == pytest.approx(0.0, abs=1e-12)
    assert pc.thrust_ned[2] == pytest.approx(-h, rel=1e-9)
    pos_update(pc, acc=(0.0, 0.0, -3.0))
    assert pc.collective == pytest.approx(h * (1 + 3.0 / G), rel=1e-9)
    # position + velocity + acceleration feed-forward all add up; the D term acts on the
    # velocity error's rate, a_ff - a, so with the vehicle not yet accelerating it adds
    # kd a_ff on top of the feed-forward itself
    pc = pos_update(make_pos(h), pos=(0.0, 0.0, -5.0), vel=(1.0, 0.0, 0.0),
                    acc=(1.0, 0.0, 0.0))
    pc0 = pos_update(make_pos(h), pos=(0.0, 0.0, -5.0), vel=(1.0, 0.0, 0.0))
    kd = pc.vel_d[0]
    assert kd > 0.0
    assert pc.acc_sp[0] == pytest.approx(pc0.acc_sp[0] + 1.0 * (1.0 + kd))
    # ... and once the vehicle accelerates as fed forward, the D term is silent
    pc.set_state(pc.pos, pc.vel, (1.0, 0.0, 0.0), pc.yaw)
    pc.update(0.0, integrate=False)
    pc0.set_state(pc0.pos, pc0.vel, (0.0, 0.0, 0.0), pc0.yaw)
    pc0.update(0.0, integrate=False)
    assert pc.acc_sp[0] == pytest.approx(pc0.acc_sp[0] + 1.0)
    # per-setpoint overrides
    pc = pos_update(make_pos(h), pos=(100.0, 0.0, -5.0), max_speed_mps=12.0)
    assert pc.vel_sp[0] == pytest.approx(12.0)
    pc = pos_update(make_pos(h), pos=(100.0, 0.0, -5.0), max_speed_mps=50.0)
    assert pc.vel_sp[0] == pytest.approx(20.0)  # capped by MPC_XY_VEL_MAX
    pc = pos_update(make_pos(h), pos=(0.0, 0.0, -100.0), max_speed_mps=1.0)
    assert pc.vel_sp[2] == pytest.approx(-1.0)
    pc = pos_update(make_pos(h), vel=(15.0, 0.0, 0.0), max_accel_mps2=3.0)
    assert math.hypot(*pc.acc_sp[:2]) == pytest.approx(3.0)
    pc = pos_update(make_pos(h), vel=(15.0, 0.0, 0.0))
    assert math.hypot(*pc.acc_sp[:2]) == pytest.approx(10.0)  # MPC_ACC_HOR_MAX
    # yaw and yawspeed
    pc = pos_update(make_pos(h), pos=(0, 0, -5), yaw_rad=-2.0, yawspeed_radps=0.5)
    assert pc.yaw_sp == -2.0 and pc.yawspeed_sp == 0.5
    assert Q.yaw_of(pc.q_sp) == pytest.approx(-2.0)
    pc = pos_update(make_pos(h), pos=(0, 0, -5))
    assert pc.yaw_sp == 0.3 and pc.yawspeed_sp == 0.0  # no yaw: the current one


def test_constrain_xy_gives_the_position_part_priority():
    assert constrain_xy(1.0, 0.0, 1.0, 0.0, 5.0) == (2.0, 0.0)
    np.testing.assert_allclose(constrain_xy(6.0, 0.0, 0.0, 3.0, 5.0), (5.0, 0.0))
    vx, vy = constrain_xy(3.0, 0.0, 0.0, 10.0, 5.0)
    assert vx == pytest.approx(3.0) and math.hypot(vx, vy) == pytest.approx(5.0)
    np.testing.assert_allclose(constrain_xy(0.0, 0.0, 0.0, 10.0, 5.0), (0.0, 5.0))


def point_mass_step(pc: PositionControl, target, seconds: float, p0=(0.0, 0.0, -5.0)):
    """Fly the position controller on an ideal point mass: a = g * T / hover + gravity."""
    p, v = np.array(p0, float), np.zeros(3)
    h, path, ints, sat = pc.hover_thrust, [], [], []
    for _ in range(int(seconds / DT)):
        pc.set_state(tuple(p), tuple(v), (0, 0, 0), 0.0)
        pc.set_setpoint(pos=tuple(target))
        pc.update(DT)
        a = np.array(pc.thrust_ned) * G / h + np.array([0, 0, G])
        v += a * DT
        p += v * DT
        path.append(p.copy())
        ints.append(list(pc.vel_int))
        sat.append(pc.saturated_xy)
    return np.array(path), np.array(ints), np.array(sat)


def test_velocity_integrator_is_bounded_under_a_persistent_error():
    pc = make_pos(0.2, MPC_XY_VEL_I_ACC=5.0)
    for _ in range(5000):  # 20 s pinned 50 m away (the vehicle cannot move)
        pos_update(pc, pos=(50.0, 0.0, -45.0))
    assert abs(pc.vel_int[2]) <= G + 1e-9
    assert math.hypot(pc.vel_int[0], pc.vel_int[1]) <= 10.0 + 1e-9


def test_anti_windup_leaves_no_overshoot_bump_after_saturation():
    """A 60 m step at up to 20 m/s saturates the acceleration for seconds; with the integrator
    frozen along the saturated direction the arrival is clean, without the freeze it is not."""
    over = {"MPC_XY_CRUISE": 20.0, "MPC_ACC_HOR_MAX": 10.0}
    pc = make_pos(0.2, **over)
    path, ints, sat = point_mass_step(pc, (60.0, 0.0, -5.0), 20.0)
    overshoot = path[:, 0].max() - 60.0
    assert sat[:100].all()  # it did saturate (acceleration limit) at the start
    assert np.abs(ints[sat, 0]).max() < 1e-9  # and the integrator did not charge meanwhile
    assert overshoot < 0.05
    assert abs(path[-1, 0] - 60.0) < 0.05

    class NoFreeze(PositionControl):
        def update(self, dt_s, integrate=True):
            super().update(dt_s, integrate)
            if self.saturated_xy:  # put back what the freeze held out
                self.vel_int[0] += self.vel_i[0] * (self.vel_sp[0] - self.vel[0]) * dt_s

    pc2 = NoFreeze()
    pc2.configure(ParamStore(over))
    pc2.hover_thrust = 0.2
    path2, _, _ = point_mass_step(pc2, (60.0, 0.0, -5.0), 20.0)
    assert path2[:, 0].max() - 60.0 > 0.5  # the bump the freeze prevents


def test_far_position_setpoints_are_approached_within_the_braking_limit():
    """Whatever the speed limit, the P law turns into a square root that can stop in time."""
    for vmax, amax in ((20.0, 4.0), (12.0, 3.0), (5.0, 10.0)):
        pc = make_pos(0.2, MPC_XY_CRUISE=vmax, MPC_ACC_HOR_MAX=amax)
        path, _, _ = point_mass_step(pc, (60.0, 0.0, -5.0), 25.0)
        assert path[:, 0].max() - 60.0 < 0.05, (vmax, amax)
        speed = np.diff(path[:, 0]) / DT
        assert speed.max() <= 1.06 * vmax


def test_hover_thrust_update_is_bumpless():
    pc = make_pos(0.2)
    pos_update(pc, pos=(0, 0, -5.3))
    assert not pc.saturated_z
    before = pc.collective
    pc.update_hover_thrust(0.25)
    pc.update(DT)
    assert pc.collective == pytest.approx(before, rel=2e-3)


# =========================================================================== hover thrust
def test_hover_thrust_estimator_converges_from_a_wrong_start():
    true_h = 0.31
    hte = HoverThrustEstimator(0.16, ht_noise=0.01, acc_gate=3.0, ht_err_init=0.1)
    rng = np.random.default_rng(7)
    for k in range(int(5.0 / DT)):
        thrust = true_h * (1 + 0.2 * math.sin(k * DT * 3.0))
        acc = G * thrust / true_h - G + rng.normal(0, 0.3)
        hte.predict(DT)
        hte.fuse(acc, thrust, DT)
    assert hte.x == pytest.approx(true_h, abs=0.01)
    assert hte.valid
    # a single wild acceleration is gated out and barely moves the estimate
    x = hte.x
    assert not hte.fuse(40.0, true_h, DT)
    assert hte.x == x


# =========================================================================== cascade, pure
HEALTH = EstimatorHealth(True, True, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)
Z3 = np.zeros(3)


def estimate(pos=(0, 0, -5), vel=(0, 0, 0), q=(1, 0, 0, 0), rates=(0, 0, 0), t_us=0):
    return VehicleEstimate(t_us, np.array(pos, float), np.array(vel, float), np.array(q, float),
                           np.array(rates, float), Z3, Z3, Z3, Z3, HEALTH)


def traj(**kw) -> Setpoint:
    kw = {k: (np.array(v, float) if isinstance(v, (tuple, list)) else v) for k, v in kw.items()}
    return Setpoint(trajectory=TrajectorySetpoint(**kw))


def test_disarmed_gives_motors_off_and_resets():
    cc = ControlCascade(ParamStore())
    out = cc.update(0, DT, estimate(), traj(position_ned_m=(0, 0, -10)), True, False)
    assert max(out.motors) > 0
    out = cc.update(4000, DT, estimate(), traj(position_ned_m=(0, 0, -10)), False, False)
    assert out.motors == (0.0, 0.0, 0.0, 0.0) and not out.armed and not out.saturated
    assert cc.position.vel_int == [0.0, 0.0, 0.0] and cc.rate.integral == [0.0, 0.0, 0.0]


def test_every_setpoint_level_gives_sane_motor_commands():
    params = ParamStore()
    h = params["MPC_THR_HOVER"]
    hover_u = QuadXMixer(params["THR_MDL_FAC"]).thrust_to_command(h)
    cases = {
        "position hold": traj(position_ned_m=(0, 0, -5)),
        "velocity zero": traj(velocity_ned_mps=(0, 0, 0)),
        "acceleration zero": traj(acceleration_ned_mps2=(0, 0, 0)),
        "attitude level": Setpoint(attitude=AttitudeSetpoint(np.array([1.0, 0, 0, 0]), h)),
        "rates zero": Setpoint(rates=RatesSetpoint(np.zeros(3), h)),
    }
    for name, sp in cases.items():
        cc = ControlCascade(params)
        out = cc.update(0, DT, estimate(), sp, True, False)
        np.testing.assert_allclose(out.motors, [hover_u] * 4, atol=1e-9, err_msg=name)
        assert cc.last.kind == sp.kind and cc.last.thrust_norm == pytest.approx(h)
    # a roll-right rate command raises the left motors; position north pitches nose down
    cc = ControlCascade(params)
    u = cc.update(0, DT, estimate(), Setpoint(rates=RatesSetpoint(np.array([1.0, 0, 0]), h)),
                  True, False).motors
    assert u[1] > u[0] and u[2] > u[3]
    cc = ControlCascade(params)
    u = cc.update(0, DT, estimate(), traj(position_ned_m=(10, 0, -5)), True, False).motors
    assert u[1] + u[3] > u[0] + u[2]  # rear motors up: nose down
    assert cc.last.acceleration_sp_ned_mps2[0] > 0
    # a climbing velocity setpoint asks for more thrust than hover
    cc = ControlCascade(params)
    cc.update(0, DT, estimate(), traj(velocity_ned_mps=(0, 0, -2)), True, False)
    assert cc.last.thrust_norm > h


def test_landed_holds_the_integrators_at_zero():
    cc = ControlCascade(ParamStore())
    sp = traj(position_ned_m=(0, 0, -5))
    for k in range(500):
        cc.update(k * 4000, DT, estimate(pos=(0, 0, 0), rates=(0.1, 0, 0)), sp, True, True)
    assert cc.position.vel_int == [0.0, 0.0, 0.0]
    assert cc.rate.integral == [0.0, 0.0, 0.0]
    cc.update(0, DT, estimate(pos=(0, 0, 0), rates=(0.1, 0, 0)), sp, True, False)
    assert cc.rate.integral[0] != 0.0


def test_position_loop_runs_every_ctrl_mpc_div_steps_over_the_time_since_it_last_ran(
        monkeypatch):
    sp = traj(position_ned_m=(3, 0, -5))
    rates_sp = Setpoint(rates=RatesSetpoint(np.zeros(3), 0.3))
    calls = []
    real = PositionControl.update
    monkeypatch.setattr(PositionControl, "update", lambda self, dt_s, integrate=True: (
        calls.append(dt_s), real(self, dt_s, integrate))[1])
    for div in (1, 2, 3):
        params = ParamStore()
        params.set("CTRL_MPC_DIV", div)
        cc = ControlCascade(params)
        calls.clear()
        for k in range(12):
            cc.update(k * 4000, DT, estimate(), sp, True, False)
        assert calls == pytest.approx([DT] + [div * DT] * ((12 - 1) // div)), div
        # between its runs the attitude loop keeps tracking the last attitude setpoint
        assert cc.last.attitude_sp_wxyz == cc.position.q_sp
        # another level and back: it runs at once, over that one step
        cc.update(48000, DT, estimate(), rates_sp, True, False)
        calls.clear()
        cc.update(52000, DT, estimate(), sp, True, False)
        assert calls == pytest.approx([DT])


def test_non_finite_inputs_raise_a_typed_error():
    bad = [(estimate(pos=(math.nan, 0, 0)), traj(position_ned_m=(0, 0, -5))),
           (estimate(vel=(0, math.inf, 0)), traj(position_ned_m=(0, 0, -5))),
           (estimate(q=(math.nan, 0, 0, 0)), traj(position_ned_m=(0, 0, -5))),
           (estimate(rates=(0, 0, math.nan)), Setpoint(rates=RatesSetpoint(np.zeros(3), 0.2))),
           (estimate(), traj(position_ned_m=(0, math.nan, -5))),
           (estimate(), Setpoint(rates=RatesSetpoint(np.array([math.nan, 0, 0]), 0.2))),
           (estimate(), Setpoint(attitude=AttitudeSetpoint(np.array([1.0, 0, 0, 0]),
                                                           math.nan))),
           (estimate(), Setpoint(attitude=AttitudeSetpoint(np.zeros(4), 0.2))),
           (estimate(), Setpoint(rates=RatesSetpoint(np.zeros(3), math.inf)))]
    for est, sp in bad:
        with pytest.raises(ControlError):
            ControlCascade(ParamStore()).update(0, DT, est, sp, True, False)


def test_parameters_are_declared_validated_and_applied_live():
    decl = declarations()
    for name in ("MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC",
                 "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC",
                 "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
                 "MPC_ACC_HOR_MAX", "MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX", "MPC_TILTMAX_AIR",
                 "MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX", "MPC_XY_CRUISE", "MC_ROLL_P", "MC_PITCH_P",
                 "MC_YAW_P", "MC_YAW_WEIGHT", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX",
                 "MC_YAWRATE_MAX", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
                 "MC_ROLLRATE_K", "MC_PITCHRATE_P", "MC_YAWRATE_P", "MC_RR_INT_LIM",
                 "MC_PR_INT_LIM", "MC_YR_INT_LIM", "THR_MDL_FAC", "HTE_HT_NOISE"):
        d = decl[name]
        assert d.unit is not None and d.description and d.min <= d.default <= d.max, name
    with pytest.raises(ParamError):
        ParamStore({"MPC_TILTMAX_AIR": 95.0})
    params = ParamStore()
    cc = ControlCascade(params)
    params.set("MPC_TILTMAX_AIR", 30.0)
    assert cc.position.tilt_max == pytest.approx(math.radians(30.0))
    params.set("MC_ROLLRATE_K", 2.0)
    assert cc.rate.gain_p[0] == pytest.approx(2.0 * params["MC_ROLLRATE_P"])
    for name in ("racer5", "camquad"):
        ParamStore(airframe_params(name))  # every override is a valid declared parameter
    with pytest.raises(AirframeParamsError):
        airframe_params("no-such-frame")


# =========================================================================== closed loop (sim)
class Flight:
    """The cascade flying an airframe in the in-process simulator on ground truth."""

    def __init__(self, airframe: str, params: dict | None = None):
        course = dataclasses.replace(load_course("circle4"), wind=Wind())
        self.sim = Simulation(course, load_airframe(airframe), SimConfig(seed=0))
        self.params = ParamStore(airframe_params(airframe) if params is None else params)
        self.cc = ControlCascade(self.params)
        self.state = self.sim.state
        self.dt = self.sim.steps_per_imu * self.sim.dt_s
        self.rows = []  # t, pos(3), vel(3), q(4), rates(3), rates_sp(3), motors(4)
        self.segments: dict[str, tuple[int, int]] = {}

    def run(self, setpoint, seconds: float, name: str | None = None) -> "Flight":
        """Fly ``setpoint`` (a Setpoint, or ``f(t_s) -> Setpoint``) for ``seconds``; landed
        is the truth's ground contact. ``name`` records the rows as a segment."""
        start = len(self.rows)
        for _ in range(int(round(seconds / self.dt))):
            st = self.state
            est = VehicleEstimate(st.time_us, st.position_ned_m, st.velocity_ned_mps,
                                  st.quat_wxyz, st.rates_frd_radps, Z3, Z3, Z3, Z3, HEALTH)
            sp = setpoint(st.time_us * 1e-6) if callable(setpoint) else setpoint
            out = self.cc.update(st.time_us, self.dt, est, sp, True, st.on_ground)
            self.state = self.sim.advance(out.motors).state
            last = self.cc.last
            self.rows.append((st.time_us * 1e-6, *st.position_ned_m, *st.velocity_ned_mps,
                              *st.quat_wxyz, *st.rates_frd_radps, *last.rates_sp_frd_radps,
                              *out.motors))
        if name:
            self.segments[name] = (start, len(self.rows))
        return self

    def segment(self, name: str) -> np.ndarray:
        a, b = self.segments[name]
        return np.array(self.rows[a:b], dtype=float)


HOVER = (0.0, 0.0, -5.0)
STEP = (10.0, 0.0, -5.0)


@pytest.fixture(scope="module", params=["racer5", "camquad"])
def flown(request):
    """One flight per airframe, in segments: take-off to 5 m, 20 s hover, a 10 m step north,
    a rate doublet and recovery, then setpoint-level switches and a yaw turn."""
    f = Flight(request.param)
    hold, step = traj(position_ned_m=HOVER), traj(position_ned_m=STEP)
    f.run(hold, 8.0, "takeoff").run(hold, 20.0, "hover").run(step, 8.0, "step")
    h, t0 = f.cc.last.hover_thrust, f.state.time_us * 1e-6

    def doublet(t):  # roll and pitch rate doublet of +-3 rad/s (pitch half of it)
        r = 3.0 if t - t0 < 0.1 else (-3.0 if t - t0 < 0.2 else 0.0)
        return Setpoint(rates=RatesSetpoint(np.array([r, 0.5 * r, 0.0]), h))
    f.run(doublet, 0.6, "doublet").run(step, 4.0, "recover")
    # Level switches, each new setpoint taken from what the previous level was commanding
    # (a navigator hand-over), then a yaw turn in rates mode and back to a yaw-less hold.
    f.run(step, 1.0, "sw_trajectory")
    last = f.cc.last
    att = Setpoint(attitude=AttitudeSetpoint(np.array(last.attitude_sp_wxyz), last.thrust_norm))
    f.run(att, 1.0, "sw_attitude")
    last = f.cc.last
    f.run(Setpoint(rates=RatesSetpoint(np.array(last.rates_sp_frd_radps), last.thrust_norm)),
          0.2, "sw_rates")
    f.run(step, 1.0, "sw_back")
    f.run(Setpoint(rates=RatesSetpoint(np.array([0.0, 0.0, 1.0]), f.cc.last.thrust_norm)),
          0.5, "yaw_turn")
    f.run(step, 1.0, "after_turn")
    return request.param, f


def test_camquad_flies_on_racer5_hover_thrust_and_curve_defaults():
    """Only the rate gains overridden: the hover thrust estimator finds camquad's hover thrust
    (about 0.22 in the racer5 thrust curve's terms, from the 0.16 default)."""
    rates_only = {k: v for k, v in airframe_params("camquad").items() if k.startswith("MC_")}
    f = Flight("camquad", rates_only)
    assert f.params["MPC_THR_HOVER"] == pytest.approx(0.16)
    f.run(traj(position_ned_m=HOVER), 8.0).run(traj(position_ned_m=HOVER), 2.0, "hover")
    assert np.abs(f.segment("hover")[:, 3] + 5.0).max() < 0.1
    assert f.cc.hover.x == pytest.approx(f.cc.last.thrust_norm, abs=0.005)
    assert f.cc.hover.x > 0.2


def test_hover_rms_error_below_20_cm(flown):
    name, f = flown
    a = f.segment("hover")
    xy = np.sqrt(np.mean((a[:, 1] - HOVER[0]) ** 2 + (a[:, 2] - HOVER[1]) ** 2))
    z = np.sqrt(np.mean((a[:, 3] - HOVER[2]) ** 2))
    print(f"{name}: hover RMS horizontal {xy:.4f} m, vertical {z:.4f} m, "
          f"hover thrust {f.cc.hover.x:.4f}")
    assert xy < 0.2 and z < 0.2
    # the take-off reaches 5 m without overshooting it
    t = f.segment("takeoff")
    assert -t[:, 3].min() < 5.0 + 0.1 and -t[-1, 3] > 4.8


def test_10_m_step_overshoots_less_than_10_percent(flown):
    name, f = flown
    a = f.segment("step")
    t, x = a[:, 0] - a[0, 0], a[:, 1]
    overshoot = (x.max() - 10.0) / 10.0
    outside = np.nonzero(np.abs(x - 10.0) > 0.5)[0]
    settle = t[outside[-1] + 1]
    print(f"{name}: 10 m step overshoot {100 * overshoot:.2f} %, 5 % settling {settle:.2f} s, "
          f"max altitude error {np.abs(a[:, 3] + 5).max():.3f} m")
    assert overshoot < 0.10
    assert settle < 5.0
    assert np.abs(a[:, 3] + 5.0).max() < 0.3
    assert np.abs(a[:, 2]).max() < 0.1  # no cross-track wander


def test_no_oscillation_after_a_rate_doublet_and_in_hover(flown):
    name, f = flown
    a = f.segment("doublet")
    t = a[:, 0] - a[0, 0]
    err = a[:, 14:16] - a[:, 11:13]  # roll and pitch rate error
    late = np.abs(err[t > 0.4]).max(axis=0)
    assert np.all(late < 0.05 * 3.0), late  # rings down to < 5 % within 0.2 s
    # sign changes of the rate error while above 2 % of the step: at most a couple of swings
    for j in range(2):
        e = err[t > 0.2, j]
        big = e[np.abs(e) > 0.06]
        assert np.count_nonzero(np.diff(np.sign(big))) <= 3
    # settled hover: attitude still, rates still
    h = f.segment("hover")[1000:]
    tilt = np.degrees([tilt_of(q) for q in h[:, 7:11]])
    assert tilt.std() < 0.2 and np.abs(h[:, 11:14]).max() < 0.02
    # and back in hold after the doublet
    r = f.segment("recover")[-50:]
    assert np.all(np.abs(r[:, 1] - 10.0) < 0.3) and np.all(np.abs(r[:, 3] + 5.0) < 0.3)


def test_setpoint_level_switches_are_bumpless(flown):
    name, f = flown
    u = np.array(f.rows, dtype=float)[:, 17:21]
    a0, a1 = f.segments["sw_trajectory"]
    steady = np.abs(np.diff(u[a0 + 50:a1], axis=0)).max()
    jumps = {}
    for seg in ("sw_attitude", "sw_rates", "sw_back"):
        k = f.segments[seg][0]
        jumps[seg] = np.abs(u[k] - u[k - 1]).max()
    print(f"{name}: motor command steps at the switches {jumps}, steady {steady:.2e}")
    assert all(j < 0.01 + 3 * steady for j in jumps.values()), (jumps, steady)
    for seg in ("sw_attitude", "sw_rates", "sw_back"):
        a = f.segment(seg)
        assert np.abs(a[:, 1] - 10.0).max() < 0.1 and np.abs(a[:, 3] + 5.0).max() < 0.1
    # after a yaw turn in rates mode, a trajectory setpoint without yaw keeps the new heading
    turn, after = f.segment("yaw_turn"), f.segment("after_turn")
    yaw = np.unwrap([F.quat_to_euler(q)[2] for q in np.vstack([turn, after])[:, 7:11]])
    k = len(turn)
    assert yaw[k] - yaw[0] > 0.3
    assert np.abs(yaw[k + 100:] - yaw[k]).max() < 0.1  # no snap back to the old heading
