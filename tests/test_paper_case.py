"""The paper's Sec. 4.1 case (Figs. 3-4) meets its acceptance figures.

The thresholds are the project's requirements, set beside the paper's claims (energy ratio
about 10, hand error below 0.019 m): a reproduction must show the same effect at the same
order, not the paper's digits, since friction, d_m's side and K_v are unstated there.
"""

import pytest

from bracemj.core.case import load_case, paper_case
from bracemj.engine.simulate import simulate


@pytest.fixture(scope="module")
def braced():
    return simulate(load_case("paper"), record_every=1000).summary


@pytest.fixture(scope="module")
def free():
    return simulate(paper_case().replace(braced=False), record_every=1000).summary


def test_bracing_saves_energy(braced, free):
    assert free.energy_J / braced.energy_J >= 5.0
    assert free.energy_after_3s_J / braced.energy_after_3s_J >= 5.0


def test_bracing_tracks_well(braced, free):
    assert braced.hand_error_max_after_3s_m <= 0.035
    assert braced.hand_error_max_after_3s_m < free.hand_error_max_after_3s_m


def test_force_is_regulated_and_contact_kept(braced):
    (b,) = braced.braces
    assert abs(b.normal_force_mean_after_3s_N - b.force_N) <= 1.0
    assert braced.contact_lost_s == 0.0 and braced.status == "ok" and braced.rank_B_min == 1


def test_eq1_matches_mujoco_on_a_frictionless_table():
    """With K = 0 and no table friction Eq. 1 is the model MuJoCo solves, up to the soft
    contact's regularization; the acceptance bound is 1e-3 of f_nd (0.03 N)."""
    s = simulate(paper_case().replace_brace(0, friction=0.0), record_every=1000).summary
    (b,) = s.braces
    assert b.eq1_residual_max_N <= 1e-3 * b.force_N
    assert s.contact_lost_s == 0.0
