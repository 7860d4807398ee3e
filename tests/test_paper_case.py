"""The paper's Sec. 4.1 case (Figs. 3-4) meets the issue's acceptance figures.

The thresholds are the project's requirements, set beside the paper's claims (energy ratio
about 10, hand error below 0.019 m): a reproduction must show the same effect at the same
order, not the paper's digits, since friction, d_m's side and K_v are unstated there.
"""

import pytest

from bracemj import Scenario, simulate


@pytest.fixture(scope="module")
def braced():
    return simulate(Scenario()).summary


@pytest.fixture(scope="module")
def free():
    return simulate(Scenario(braced=False)).summary


def test_bracing_saves_energy(braced, free):
    assert free["energy_J"] / braced["energy_J"] >= 5.0


def test_bracing_tracks_well(braced, free):
    assert braced["hand_error_max_after_3s_m"] <= 0.035
    assert braced["hand_error_max_after_3s_m"] < free["hand_error_max_after_3s_m"]


def test_force_is_regulated_and_contact_kept(braced):
    assert abs(braced["normal_force_mean_after_3s_N"] - 30.0) <= 1.0
    assert braced["contact_lost_s"] == 0.0 and braced["status"] == "ok"


def test_eq1_matches_mujoco_on_a_frictionless_table():
    """With K = 0 and no table friction Eq. 1 is the model MuJoCo solves, up to the soft
    contact's regularization; the issue's bound is 0.05 N (0.17 % of f_nd)."""
    s = simulate(Scenario(table_friction=0.0)).summary
    assert s["eq1_residual_max_N"] <= 0.05
    assert s["contact_lost_s"] == 0.0
