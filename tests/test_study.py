"""The initial-value study: the nine starts, e(t) and the 36 e_ij(t)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from bracemj.scenario import Scenario
from bracemj.study import initial_hand_positions, initial_values, write_initial_values


def test_nine_starts_in_reading_order():
    starts = initial_hand_positions((0.9, 0.5))
    assert len(starts) == 9 and len(set(starts)) == 9
    assert starts[0] == (0.8, 0.6) and starts[4] == (0.9, 0.5) and starts[8] == (1.0, 0.4)
    ys, zs = zip(*starts, strict=True)
    assert sorted(set(ys)) == [0.8, 0.9, 1.0] and sorted(set(zs)) == [0.4, 0.5, 0.6]


@pytest.fixture(scope="module")
def short_study():
    return initial_values(Scenario(duration_s=3.2))


def test_pairwise_errors_start_at_the_distance_between_starts(short_study):
    """e_ij(0) is the distance between starts i and j (exact up to the first step's motion,
    which is below a millimetre in 1 ms); e(0) is the start's distance to the target."""
    s = short_study
    assert len(s.pair_error_m) == 36 and set(s.pair_error_m) == set(itertools.combinations(range(1, 10), 2))
    first_step_motion_m = 1e-3
    for (i, j), e in s.pair_error_m.items():
        gap = np.hypot(*np.subtract(s.starts_m[i - 1], s.starts_m[j - 1]))
        assert abs(e[0] - gap) < first_step_motion_m
    target0 = s.target_m[0]
    for k, start in enumerate(s.starts_m):
        assert abs(s.error_m[k, 0] - np.hypot(*np.subtract(start, target0))) < first_step_motion_m


def test_trajectories_converge(short_study):
    """From 0.1-0.28 m apart at t = 0 to a tenth of that by 3 s: the initial values are forgotten.

    The hand PD's slow pole K_p4 / K_d4 = 3 1/s alone predicts a factor exp(-9) ~ 1e-4 by 3 s;
    a tenth leaves room for the motors' L/R lag and the coupling through the brace."""
    s = short_study
    initial = {p: e[0] for p, e in s.pair_error_m.items()}
    final = s.max_pair_error_after_3s_m()
    assert all(final[p] < 0.1 * initial[p] for p in initial)


def test_written_table_and_figures(short_study, tmp_path):
    files = write_initial_values(short_study, out_dir=tmp_path)
    table = json.loads((tmp_path / "initial_values.json").read_text())
    assert table["max_error_after_3s_overall_m"] == pytest.approx(short_study.max_error_after_3s_m().max())
    assert len(table["max_pair_error_after_3s_m"]) == 36
    assert all(f.stat().st_size > 0 for f in files)
