"""The single-run loop: outputs, force regulation, contact-loss reporting, divergence, files."""

import json
import warnings

import numpy as np
import pytest

from bracemj import ContactLostWarning, Scenario, SimulationDiverged, simulate

REQUIRED_KEYS = {
    "energy_J", "energy_after_3s_J", "energy_per_motor_J", "hand_error_max_after_3s_m",
    "hand_error_rms_after_3s_m", "normal_force_mean_after_3s_N", "eq1_residual_max_N", "contact_lost_s",
    "steps", "wall_time_s", "scenario", "versions",
}


@pytest.fixture(scope="module")
def short_braced():
    return simulate(Scenario(duration_s=4.0), record_every=10)


def test_summary_has_the_documented_keys(short_braced):
    s = short_braced.summary
    assert REQUIRED_KEYS <= set(s)
    assert set(s["versions"]) == {"bracemj", "mujoco", "numpy"}
    assert len(s["energy_per_motor_J"]) == 4
    assert s["energy_J"] == pytest.approx(sum(s["energy_per_motor_J"]), rel=1e-12)
    assert Scenario.from_dict(s["scenario"]) == short_braced.scenario
    assert s["steps"] == 4000 and s["status"] == "ok" and s["contact_lost_s"] == 0.0
    json.dumps(s)  # plain JSON types only


def test_series_are_decimated_consistently(short_braced):
    series = short_braced.series
    n = 400  # 4000 steps, every 10th
    for name, arr in series.items():
        assert arr.shape[0] == n, name
    np.testing.assert_allclose(np.diff(series["t_s"]), 0.01)
    # cumulative energy at the last kept sample (step 3990) is below the run's total
    assert series["energy_J"][-1].sum() <= short_braced.summary["energy_J"] + 1e-9
    np.testing.assert_allclose(series["power_W"], series["voltage_V"] * series["current_A"])


def test_normal_force_reaches_f_nd_on_a_frictionless_table():
    """Static target, settled currents: with K_v = R/(kK) and no back-EMF the applied torque is
    the commanded one, so Eq. 1 gives f_n = f_nd; after 5 s (30 electrical time constants) the
    decaying mechanical transient leaves well under 0.01 N."""
    r = simulate(Scenario(radius_m=0.0, table_friction=0.0, duration_s=6.0))
    t, f = r.series["t_s"], r.series["normal_force_N"]
    late = f[t >= 5.0]
    assert abs(late.mean() - 30.0) < 0.01
    assert np.all(np.abs(late - 30.0) < 0.01)


def test_contact_loss_is_recorded_and_warned():
    with pytest.warns(ContactLostWarning, match="contact lost"):
        r = simulate(Scenario(force_N=0.0, duration_s=2.0))
    s = r.summary
    assert s["status"] == "contact-lost"
    assert 0.0 < s["contact_lost_s"] <= 2.0
    assert s["contact_lost_first_s"] is not None


def test_divergence_names_time_and_cause():
    with pytest.raises(SimulationDiverged, match=r"diverged by t = \d+\.\d+ s: MuJoCo warning mjWARN_") as err:
        simulate(Scenario(kd_hand_Ns_per_m=1e6, timestep_s=0.01, duration_s=1.0))
    assert 0.0 < err.value.time_s <= 1.0
    assert err.value.cause.startswith("mjWARN_")


def test_halving_the_time_step_changes_energy_by_under_one_percent():
    a = simulate(Scenario(duration_s=5.0)).summary["energy_J"]
    b = simulate(Scenario(duration_s=5.0, timestep_s=0.0005)).summary["energy_J"]
    assert abs(a - b) / abs(b) < 0.01


def test_save_writes_both_files_atomically(tmp_path, short_braced):
    out = short_braced.save(tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "timeseries.npz"]  # no temp files left
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(short_braced.summary))
    with np.load(out / "timeseries.npz") as z:
        assert set(z.files) == set(short_braced.series)


def test_free_run_has_no_contact_figures():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ContactLostWarning)
        s = simulate(Scenario(braced=False, duration_s=3.5)).summary
    assert s["normal_force_mean_after_3s_N"] is None and s["eq1_residual_max_N"] is None
    assert s["contact_lost_s"] is None and s["status"] == "ok"


def test_record_every_must_be_positive():
    with pytest.raises(ValueError, match="record_every"):
        simulate(Scenario(duration_s=0.01), record_every=0)
