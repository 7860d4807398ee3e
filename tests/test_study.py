"""The initial-value study: the nine starts, e(t) and the 36 e_ij(t)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core.case import paper_case, shipped_cases
from bracemj.studies.initial_values import initial_hand_positions, initial_values, write_initial_values

#: Just past the 3 s settling time, so the "after 3 s" figures have a window.
SHORT_S = 3.2
#: The starts are rounded to 12 decimals: each coordinate within 5e-13 m, so a distance from
#: the centre within sqrt(3) x 5e-13 < 1e-12 m of its exact value.
ROUNDING_M = 1e-12


def test_nine_starts_in_reading_order():
    starts = initial_hand_positions(paper_case())
    assert len(starts) == 9 and len(set(starts)) == 9
    assert starts[0] == (0.0, 0.8, 0.6) and starts[4] == (0.0, 0.9, 0.5) and starts[8] == (0.0, 1.0, 0.4)
    _, ys, zs = zip(*starts, strict=True)
    assert sorted(set(ys)) == [0.8, 0.9, 1.0] and sorted(set(zs)) == [0.4, 0.5, 0.6]


def test_starts_lie_in_the_circles_plane():
    """For a circle in a tilted plane the starts keep a 0.1 m grid around the centre in that
    plane: each is normal to the plane's normal from the centre, at 0, 0.1 or 0.1 sqrt 2 m."""
    tilted = paper_case().replace_trajectory(normal=(1.0, 0.0, 1.0), center_m=(0.1, 0.9, 0.5))
    n = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    offsets = np.asarray(initial_hand_positions(tilted)) - (0.1, 0.9, 0.5)
    assert np.abs(offsets @ n).max() < ROUNDING_M
    radii = np.sort(np.linalg.norm(offsets, axis=1))
    np.testing.assert_allclose(radii, [0.0] + [0.1] * 4 + [0.1 * np.sqrt(2.0)] * 4, rtol=0, atol=ROUNDING_M)


@pytest.fixture(scope="module")
def short_study():
    return initial_values(paper_case().replace(duration_s=SHORT_S))


def test_pairwise_errors_start_at_the_distance_between_starts(short_study):
    """e_ij(0) is the distance between starts i and j (exact up to the first step's motion,
    which is below a millimetre in 1 ms); e(0) is the start's distance to the target."""
    s = short_study
    assert len(s.pair_error_m) == 36 and set(s.pair_error_m) == set(itertools.combinations(range(1, 10), 2))
    first_step_motion_m = 1e-3
    for (i, j), e in s.pair_error_m.items():
        gap = np.linalg.norm(np.subtract(s.starts_m[i - 1], s.starts_m[j - 1]))
        assert abs(e[0] - gap) < first_step_motion_m
    target0 = s.target_m[0]
    for k, start in enumerate(s.starts_m):
        assert abs(s.error_m[k, 0] - np.linalg.norm(np.subtract(start, target0))) < first_step_motion_m


def test_trajectories_converge(short_study):
    """From 0.1-0.28 m apart at t = 0 to a tenth of that by 3 s: the initial values are forgotten.

    The hand PD's slow pole K_p4 / K_d4 = 3 1/s alone predicts a factor exp(-9) ~ 1e-4 by 3 s;
    a tenth leaves room for the motors' L/R lag and the coupling through the brace."""
    s = short_study
    initial = {p: e[0] for p, e in s.pair_error_m.items()}
    final = s.max_pair_error_after_3s_m()
    assert all(final[p] < 0.1 * initial[p] for p in initial)


def test_written_table_is_the_error_to_the_closed_form_circle(short_study, tmp_path):
    """The table's max e after 3 s equals max |r_d(t) - r(t)| with r_d the circle of Eqs. 26-27
    written out here (not the controller's target) and r the recorded hand, to round-off."""
    s = short_study
    files = write_initial_values(s, out_dir=tmp_path)
    table = json.loads((tmp_path / "initial_values.json").read_text())
    t = s.t_s[:, None]
    w = 2.0 * np.pi / 10.0
    circle = np.hstack([np.zeros_like(t), 0.9 + 0.2 * np.cos(w * t), 0.5 + 0.2 * np.sin(w * t)])
    late = s.t_s >= 3.0 - 0.5e-3
    ours = np.linalg.norm(s.hand_m - circle, axis=2)[:, late].max(axis=1)
    np.testing.assert_allclose(table["max_error_after_3s_m"], ours, rtol=0, atol=1e-12)
    assert len(table["max_pair_error_after_3s_m"]) == 36
    assert table["paper_max_error_after_3s_m"] is None  # a 3.2 s run is not the paper's 30 s case
    md = (tmp_path / "initial_values.md").read_text()
    assert "| n/a: case 'paper' at 3.2 s is not the paper's Sec. 4.1 case (30 s) |" in md
    assert {f.name for f in files} == {"fig05_initial_positions.png", "fig06_hand_error.png", "fig07_e12.png",
                                       "fig08_e12_after_3s.png", "fig07_08_all_pairs.png", "initial_values.md",
                                       "initial_values.json"}


def test_cli_refuses_an_unreachable_start_before_writing(tmp_path, capsys):
    """The incline case with the centre moved out of reach: exit 2, one line, no folder (the case's
    own initial posture is refused as the case loads, before the study's positions are tried)."""
    out = tmp_path / "out"
    case = tmp_path / "far.toml"
    text = shipped_cases()["incline"].read_text()
    case.write_text(text.replace("center_m = [0.0, 0.9, 0.5]", "center_m = [0.0, 2.9, 0.5]"))
    assert main(["study", "initial-values", "--case", str(case), "--duration", "0.01", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "initial posture" in err and "reachable distances are 0 to 1 m" in err and "\n" not in err
    assert not out.exists()
