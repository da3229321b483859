"""System identification (policy/sysid.py) on the real JSBSim airframe, and the parameter
file it writes (policy/identified/racer5.json)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from policy.env.params import ParamsError, load_params, params_from_dict, save_params
from policy.sysid import fly, identify, validate


@pytest.fixture(scope="module")
def short_fit():
    return identify("racer5", seconds=18.0, seed=3)


def test_a_short_flight_recovers_the_airframe(short_fit):
    params, log = short_fit
    shipped = load_params("racer5")
    assert params.mass_kg == pytest.approx(0.80, rel=0.01)  # racer5.xml: 0.80 kg
    # JSBSim's body drag 0.5 rho S CD / m with rho 1.167 (488 m + 150 m), S 0.012, CD 1.1
    assert params.drag_quad_per_m == pytest.approx(0.5 * 1.167 * 0.012 * 1.1 / 0.8, rel=0.05)
    assert params.hover_thrust_norm == pytest.approx(shipped.hover_thrust_norm, rel=0.05)
    assert params.thrust_tau_s == pytest.approx(shipped.thrust_tau_s, abs=0.006)
    for i in range(2):  # roll, pitch rate loops
        assert params.rate_wn_radps[i] == pytest.approx(shipped.rate_wn_radps[i], rel=0.15)
    assert float(np.abs(log.vel).max()) > 10.0  # the excitation really flew


def test_the_fitted_model_tracks_a_fresh_flight(short_fit):
    params, _ = short_fit
    check = fly("racer5", 8.0, seed=4)
    val = validate(params, check, "rates")
    assert val["0.50s"]["pos_err_m_median"] < 0.3
    assert val["rate_err_radps_rms"] < 1.0


def test_parameter_file_round_trip_and_errors(tmp_path, short_fit):
    params, _ = short_fit
    path = tmp_path / "p.json"
    save_params(params, path)
    back = load_params(path)
    assert back.rate_wn_radps == params.rate_wn_radps and back.mass_kg == params.mass_kg
    data = json.loads(path.read_text())
    with pytest.raises(ParamsError, match="missing field"):
        params_from_dict({k: v for k, v in data.items() if k != "mass_kg"}, "x.json")
    with pytest.raises(ParamsError, match="rate_zeta"):
        params_from_dict({**data, "rate_zeta": [1.0, "a", 1.0]}, "x.json")
    with pytest.raises(ParamsError, match="cannot lift"):
        params_from_dict({**data, "thrust_lin_mps2": 1.0, "thrust_quad_mps2": 0.0}, "x.json")
    with pytest.raises(ParamsError, match="no-such"):
        load_params(tmp_path / "no-such.json")
