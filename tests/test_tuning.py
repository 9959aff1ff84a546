"""Tuning profiles and clear errors that name the field."""

import dataclasses

import numpy as np

import pytest

from companion.control.invariant import CACHE_ENV_VAR
from companion.control.mpc import MpcController
from companion.control.tuning import Tuning, TuningError, load_tuning, tuning_from_dict, tuning_to_dict


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))


def test_default_profile_is_the_dataclass_default():
    assert load_tuning("default") == Tuning()


def test_paper_profile_is_the_papers_setup():
    t = load_tuning("paper")
    assert (t.horizon_steps, t.ts_s, t.control_dt_s, t.discretisation, t.terminal_set) == (5, 0.1, 0.1, "euler", "hard")


def test_round_trip_and_diagonal_or_full_matrices():
    t = tuning_from_dict({"mpc": {"horizon_steps": 7, "state_cost_q": [1, 2, 3, 4, 5, 6]}})
    assert t.horizon_steps == 7 and t.q[1, 1] == 2.0 and t.q[0, 1] == 0.0
    full = tuning_from_dict({"mpc": {"input_cost_r": [[2, 0.5, 0], [0.5, 2, 0], [0, 0, 1]]}})
    assert full.r[0, 1] == 0.5
    assert tuning_from_dict(tuning_to_dict(full)) == full


def test_user_file_over_a_profile(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('profile = "paper"\n[limits]\nvel_abs_max_mps = 3\n')
    t = load_tuning(str(path))
    assert t.horizon_steps == 5 and t.vel_abs_max_mps == 3.0


@pytest.mark.parametrize("tables, field", [
    ({"mpc": {"state_cost_q": [1, 1, 1, -1, 1, 1]}}, "mpc.state_cost_q"),
    ({"mpc": {"state_cost_q": [[1, 2, 0, 0, 0, 0]] + [[0] * 6] * 5}}, "mpc.state_cost_q"),
    ({"mpc": {"input_cost_r": [1, 1, 0]}}, "mpc.input_cost_r"),
    ({"mpc": {"input_change_cost_s": [1, -1, 0]}}, "mpc.input_change_cost_s"),
    ({"mpc": {"input_change_cost_s": [1, 1]}}, "mpc.input_change_cost_s"),
    ({"mpc": {"horizon_steps": 0}}, "mpc.horizon_steps"),
    ({"mpc": {"horizon_steps": 2.5}}, "mpc.horizon_steps"),
    ({"mpc": {"terminal_set": "maybe"}}, "mpc.terminal_set"),
    ({"mpc": {"horizon": 5}}, "mpc.horizon"),
    ({"mpc": {"mass_kg": 2}}, "mpc.mass_kg"),
    ({"wind": {}}, "wind"),
    ({"vehicle": {"mass_kg": -1}}, "vehicle.mass_kg"),
    ({"vehicle": {"mass_kg": 3}}, "vehicle.rotor_thrust_max_n"),
    ({"limits": {"vel_abs_max_mps": "fast"}}, "limits.vel_abs_max_mps"),
    ({"model": {"discretisation": "rk4"}}, "model.discretisation"),
    ({"solver": {"osqp_polish": 1}}, "solver.osqp_polish"),
])
def test_bad_values_name_the_field(tables, field):
    with pytest.raises(TuningError, match=f"^{field}:"):
        tuning_from_dict(tables)


def test_q_that_leaves_an_axis_undetectable_is_rejected_by_the_controller():
    t = tuning_from_dict({"mpc": {"state_cost_q": [0, 1, 1, 0, 1, 1]}})  # PSD but north unobserved
    with pytest.raises(TuningError, match="^mpc.state_cost_q:"):
        MpcController(t)


def test_unreachable_terminal_set_is_rejected():
    with pytest.raises(TuningError, match="^mpc.terminal_set: O_inf cannot be reached in 2 steps"):
        MpcController(dataclasses.replace(Tuning(), horizon_steps=2))
    MpcController(dataclasses.replace(Tuning(), horizon_steps=2, terminal_set="soft"))  # soft is fine


def test_unknown_profile_or_missing_file():
    with pytest.raises(TuningError, match="no such tuning file"):
        load_tuning("no-such-profile")


def test_thrust_tilt_coupling_is_inside_what_the_rotors_can_do():
    t = Tuning()
    g_mat, g_vec = t.input_polytope
    rng = np.random.default_rng(0)
    tilt = np.radians(t.tilt_abs_max_deg)
    for roll, pitch in rng.uniform(-tilt, tilt, size=(2000, 2)):
        dc_max = np.min((g_vec - g_mat[:, :2] @ [roll, pitch]) / g_mat[:, 2])  # largest admissible dc
        total = (t.weight_n + dc_max) / (np.cos(roll) * np.cos(pitch))
        assert total <= t.thrust_usable_n + 1e-9
    assert np.min(g_vec) == pytest.approx(t.u_max[2])  # no loss at zero tilt
