"""Scenario validation and serialization."""

import math

import pytest

from bracemj import Scenario, ScenarioError


def test_defaults_are_the_paper_case():
    s = Scenario()
    assert s.braced and s.load_kg == 0.0
    assert s.center_m == (0.9, 0.5) and s.initial_hand_m == (0.9, 0.5)
    assert s.brace_y_m == 0.4 and s.force_N == 30.0 and s.duration_s == 30.0
    assert (s.kp_hand_N_per_m, s.kd_hand_Ns_per_m, s.kp_elbow_N_per_m, s.kd_elbow_Ns_per_m) == (300, 100, 150, 75)
    assert s.radius_m == 0.2 and s.period_s == 10.0
    assert s.steps == 30000


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"load_kg": -0.1}, "load_kg must be >= 0"),
        ({"duration_s": 0.0}, "duration_s must be > 0"),
        ({"timestep_s": -1e-3}, "timestep_s must be > 0"),
        ({"timestep_s": 40.0}, "timestep_s must be <= duration_s"),
        ({"duration_s": math.nan}, "duration_s must be finite"),
        ({"load_kg": math.inf}, "load_kg must be finite"),
        ({"center_m": (3.0, 3.0)}, "reachable distances"),
        ({"brace_y_m": 1.5}, "elbow at"),
        ({"brace_y_m": -0.2}, "brace_y_m must be > 0"),
        ({"controller_friction": 1.0}, r"\[0, 1\)"),
        ({"reducer_friction_side": "gearbox"}, "'rotor', 'joint'"),
        ({"center_m": (0.9,)}, "pair"),
        ({"load_kg": "heavy"}, "must be a number"),
    ],
)
def test_bad_input_is_rejected(changes, message):
    with pytest.raises(ScenarioError, match=message):
        Scenario(**changes)


def test_dict_round_trip():
    s = Scenario(load_kg=0.4, center_m=(1.0, 0.5), hand0_m=(0.9, 0.4), braced=False)
    assert Scenario.from_dict(s.to_dict()) == s


def test_unknown_keys_are_named():
    with pytest.raises(ScenarioError, match=r"unknown scenario keys.*'mass'"):
        Scenario.from_dict({"mass": 1.0})
    with pytest.raises(ScenarioError, match="unknown scenario fields"):
        Scenario().replace(mass=1.0)


def test_trajectory_reachability():
    # From a brace at 0.2 m the circle around (1.0, 0.5) reaches 0.943 + 0.2 m > 1.0 m.
    assert not Scenario(center_m=(1.0, 0.5), brace_y_m=0.2).trajectory_reachable()
    assert Scenario().trajectory_reachable()
