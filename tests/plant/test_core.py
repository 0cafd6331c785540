"""The Wahlström–Eriksson core against the reference steady states of docs/plant.md."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sfdia.plant.core import steady_state
from sfdia.plant.params import (
    CORE_NAMES,
    N_PARAMS,
    NAMES,
    core_parameters,
    data_path,
    default_parameters,
    idx,
    to_vector,
)

# n_e, u_delta, u_egr, u_vgt -> p_im kPa, p_em kPa, omega_t rad/s, X_Oim, M_e Nm (plant.md §1)
REFERENCE = [
    ((1500, 150, 0, 50), (229.5, 255.3, 9008, 0.2314, 1127)),
    ((1200, 200, 20, 60), (199.1, 190.9, 7706, 0.2314, 1664)),
    ((1800, 100, 40, 70), (163.7, 176.7, 7080, 0.2214, 618)),
    ((600, 20, 0, 60), (101.8, 104.4, 1685, 0.2314, 120)),
    ((1000, 60, 10, 40), (113.4, 123.0, 3642, 0.2265, 433)),
]


@pytest.mark.parametrize(("inputs", "expected"), REFERENCE)
def test_reference_steady_states_within_one_percent(inputs, expected):
    s = steady_state(*inputs)
    got = (s["p_im"] / 1e3, s["p_em"] / 1e3, s["omega_t"], s["X_Oim"], s["M_e"])
    for g, e, name in zip(got, expected, ("p_im", "p_em", "omega_t", "X_Oim", "M_e"), strict=True):
        assert g == pytest.approx(e, rel=0.01), name


def test_no_egr_flow_when_boost_exceeds_exhaust_pressure():
    # 1200 rpm / 200 mg: p_im > p_em, the valve is open but Pi_egr saturates (plant.md)
    s = steady_state(1200, 200, 20, 60)
    assert s["p_im"] > s["p_em"]
    assert s["W_egr"] == pytest.approx(0.0, abs=1e-9)


def test_torque_hand_computed_at_reference_point():
    p = core_parameters()
    s = steady_state(1500, 150, 0, 50)
    w_ig = p["eta_igch"] * (1 - p["r_c"] ** (1 - p["gamma_c"])) * 150e-6 * p["q_HV"] * p["n_cyl"]
    w_p = p["V_d"] * (s["p_em"] - s["p_im"])
    r = 1.5
    w_fr = p["V_d"] * 1e5 * (p["c_fr1"] * r * r + p["c_fr2"] * r + p["c_fr3"])
    assert s["M_e"] == pytest.approx((w_ig - w_p - w_fr) / (4 * 3.141592653589793), rel=1e-9)


def test_parameter_file_complete_and_vector_roundtrip():
    p = core_parameters()
    assert set(CORE_NAMES) <= set(p)
    assert p["V_d"] == pytest.approx(0.01274)
    # the file's vector entries are flattened in order onto their numbered names
    raw = json.loads(data_path("wahlstrom_eriksson_parameters.json").read_text())
    assert [p["c_wpsi1"], p["c_wpsi2"], p["c_wpsi3"]] == raw["c_wpsiVec"]
    assert [p["c_fr1"], p["c_fr2"], p["c_fr3"]] == raw["c_fricVec"]
    assert (p["Q_c11"], p["Q_c12"], p["Q_c22"]) == (raw["Q_c"][0][0], raw["Q_c"][0][1],
                                                    raw["Q_c"][1][1])
    assert p["n_cyl"] == raw["n_cyl"] == 6
    d = default_parameters()
    assert d["C_cool"] == 3.0e5 and d["T_th_open"] == 355.15  # add-ons: docs/plant.md §2
    # vector and back: every value in its own slot, none lost, none moved
    v = to_vector(d)
    assert v.shape == (N_PARAMS,) and len(NAMES) == N_PARAMS == len(d)
    assert dict(zip(NAMES, v.tolist(), strict=True)) == d
    assert v[idx("V_d")] == p["V_d"] and v[idx("c_wpsi2")] == raw["c_wpsiVec"][1]
    # a partial set: the given values in their slots, every other one the default
    w = to_vector({"V_d": 0.02, "UA_fan": 1234.5})
    assert w[idx("V_d")] == 0.02 and w[idx("UA_fan")] == 1234.5
    changed = np.flatnonzero(w != v)
    assert sorted(NAMES[i] for i in changed) == ["UA_fan", "V_d"]


def test_unknown_parameter_is_a_clear_error():
    from sfdia.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown engine parameter"):
        to_vector({"no_such": 1.0})
