"""A robot that is not its model, wired in: the plant and the controller's model built apart, the controller-side
MjData's MuJoCo stages against ``mj_forward``, the measured path with exact sensors against the
ideal run, the command's delay and hold in the closed loop, the force-error figures against the
recorded series, and the case tables through the case file and the command line."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core.case import Case, load_case, paper_case
from bracemj.core.model import build_model, model_key
from bracemj.core.plant import Corrections
from bracemj.core.sensors import Sensors
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.measured import controller_stages
from bracemj.engine.simulate import simulate
from bracemj.errors import CaseError

EPS = np.finfo(float).eps
RNG = np.random.default_rng(17)


def test_without_tables_the_model_is_the_plant():
    case = paper_case()
    arm = build_model(case)
    assert arm.internal is None and arm.controller_arm is arm
    explicit = case.replace(plant=Corrections(), model=Corrections(), sensors=Sensors())
    assert model_key(explicit) == model_key(case) == arm.xml_sha256
    assert ClosedLoop(arm, case).measured is None


def test_plant_and_model_differ_as_their_tables_say():
    case = paper_case().replace(plant=Corrections(motorconst_scale=0.97, mass_scale=1.1))
    arm = build_model(case)
    model = arm.controller_arm
    assert model is not arm
    np.testing.assert_allclose(arm.motorconst_Nm_per_A, 0.97 * model.motorconst_Nm_per_A, rtol=4 * EPS)
    np.testing.assert_allclose(arm.model.body_mass[1:5], 1.1 * model.model.body_mass[1:5], rtol=4 * EPS)
    assert model_key(case) == arm.xml_sha256 != build_model(paper_case()).xml_sha256
    loop = ClosedLoop(arm, case)
    assert loop.measured.model is model.model       # the law's data is the model's, not the plant's
    assert loop.measured.data is not loop.data


def test_controller_stages_give_what_mj_forward_gives():
    case = load_case("paper-real")
    m = build_model(case).controller_arm.model
    for _ in range(5):
        a, b = mujoco.MjData(m), mujoco.MjData(m)
        a.qpos[:] = b.qpos[:] = RNG.uniform(-np.pi, np.pi, m.nq)
        a.qvel[:] = b.qvel[:] = RNG.normal(0.0, 2.0, m.nv)
        mujoco.mj_forward(m, a)
        controller_stages(m, b)
        for name in ("site_xpos", "subtree_com", "cdof", "cdof_dot", "qLD", "qLDiagInv", "qfrc_bias",
                     "qfrc_passive"):
            x, y = getattr(a, name), getattr(b, name)
            # the same MuJoCo routines on the same inputs: equal to a few ulps of the array's scale
            np.testing.assert_allclose(y, x, rtol=0, atol=8 * EPS * max(1.0, np.abs(x).max()), err_msg=name)


def test_exact_sensors_on_the_measured_path_reproduce_the_ideal_run():
    """A control period of one step is not ``is_ideal`` (the measured path runs) but reads the
    plant exactly: the run is the ideal one."""
    case = paper_case().replace(duration_s=1.0)
    measured = case.replace(sensors=Sensors(control_period_s=case.timestep_s))
    assert ClosedLoop(build_model(measured), measured).measured is not None
    a, b = simulate(case), simulate(measured)
    for name in ("q_rad", "current_A", "voltage_V", "normal_force_N", "hand_error_m"):
        np.testing.assert_allclose(b.series[name], a.series[name], rtol=1e-12, atol=1e-12, err_msg=name)
    assert abs(b.summary.energy_J - a.summary.energy_J) <= 1e-12 * a.summary.energy_J


def test_the_command_is_delayed_and_held():
    """Period of 2 steps, one period of delay: the plant gets 0 V over the first period and over
    each later period the voltage the law computed one period before."""
    case = paper_case().replace(duration_s=0.1, sensors=Sensors(control_period_s=0.002, delay_periods=1))
    loop = ClosedLoop(build_model(case), case)
    applied, computed = [], []
    for k in range(8):
        loop.step()
        applied.append(loop.data.ctrl.copy())
        if k % 2 == 0:
            computed.append(loop.measured.data.ctrl.copy())
    applied = np.asarray(applied)
    assert not applied[:2].any()
    for k in range(2, 8):
        np.testing.assert_array_equal(applied[k], computed[k // 2 - 1])


def test_force_error_figures_are_those_of_the_series():
    case = load_case("paper-real").replace(duration_s=3.5)
    r = simulate(case)
    late = r.series["t_s"] >= 3.0 - 0.5 * case.timestep_s
    err = r.series["normal_force_N"][late, 0] - case.braces[0].force_N
    b = r.summary.braces[0]
    assert b.normal_force_error_mean_after_3s_N == pytest.approx(err.mean(), rel=1e-12, abs=1e-12)
    assert b.normal_force_error_max_after_3s_N == pytest.approx(np.abs(err).max(), rel=1e-12, abs=1e-12)
    assert r.summary.scenario["plant"]["motorconst_scale"] == 0.97
    assert r.summary.scenario["sensors"]["control_period_s"] == 0.001


def test_paper_real_round_trips():
    case = load_case("paper-real")
    assert Case.from_dict(case.to_dict(), base_dir=case.base_dir) == case
    assert not case.plant.is_identity and case.model.is_identity and not case.sensors.is_ideal


@pytest.mark.parametrize(("table", "message"), [
    ({"model": {"friction": 0.3}}, "[model] friction"),
    ({"sensors": {"control_period_s": 0.0015}}, "whole multiple"),
    ({"plant": {"frictionloss_Nm": {"joint9": 0.1}}}, "joint9"),
    ({"plant": {"surface_shift_m": [0.0, 0.0]}}, "2 values"),
])
def test_bad_tables_are_one_line_case_errors(table, message):
    values = {**paper_case().to_dict(), **table}
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")) as info:
        Case.from_dict(values)
    assert "\n" not in str(info.value)


def test_cli_overrides_parse_toml_values(capsys):
    assert main(["simulate", "--duration", "0.01", "--plant", "mass_scal=1"]) == 2
    assert "did you mean 'mass_scale'" in capsys.readouterr().err
    assert main(["simulate", "--duration", "0.01", "--sensors", "encoder_counts_per_rev=20x"]) == 2
    assert "TOML value" in capsys.readouterr().err


def test_the_observer_finds_a_static_contact_force_and_integrates_its_error():
    """At rest with motor torques k K I = g(q) - J^T (f n) (so tau_ext = J^T f n exactly), the
    filtered residual after k updates is (1 - (1 - alpha)^k) J^T f n, hence f_hat_n; the command
    is f_nd + K_i sum_k T (f_nd - f_hat_k) (its closed form, no clamp reached)."""
    from bracemj.engine import observer as obs

    case = paper_case().replace(robust=True)
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    ob, side = loop.observer, loop.measured
    m, d = side.model, side.data
    d.qvel[:] = 0.0
    controller_stages(m, d)
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, loop._sites[1])
    n = np.asarray(case.braces[0].surface.normal)
    f_true, f_nd, period = 33.0, case.braces[0].force_N, side.chain.period_s
    tau = d.qfrc_bias - d.qfrc_passive - jac.T @ (f_true * n)
    current = tau / (arm.gear * arm.motorconst_Nm_per_A)
    steps = 400
    for _ in range(steps + 1):     # the first update only stores the period's start
        ob.update(current)
    alpha = -np.expm1(-2 * np.pi * obs.OBSERVER_HZ * period)
    f_hat = f_true * (1.0 - (1.0 - alpha) ** np.arange(1, steps + 1))
    assert ob.force_hat_N[0] == pytest.approx(f_hat[-1], rel=1e-9)
    expected = f_nd + obs.INTEGRAL_PER_S * period * np.sum(f_nd - f_hat)
    assert 0.0 < expected < obs.MAX_COMMAND_SHARE * f_nd
    assert ob.params.force[0, 0, 0] == pytest.approx(expected, rel=1e-9)
    ob.reset()
    assert ob.params.force[0, 0, 0] == f_nd


def test_robust_is_a_case_key_and_an_option(tmp_path):
    case = paper_case().replace(robust=True)
    assert Case.from_dict(case.to_dict(), base_dir=case.base_dir).robust
    assert "robust" not in paper_case().to_dict()
    with pytest.raises(CaseError, match="robust must be true or false"):
        paper_case().replace(robust=1)
    assert main(["simulate", "--duration", "0.01", "--robust", "--json", "--no-progress",
                 "--out", str(tmp_path)]) == 0


def test_plant_keys_are_sweep_axes():
    from bracemj.studies.sweep.vary import Fields

    fields = Fields.of(paper_case())
    for path in ("plant.motorconst_scale", "plant.surface_shift_m", "plant.frictionloss_Nm", "plant.friction"):
        assert path in fields.paths
    assert fields.resolve("plant.surface_shift_m").apply(paper_case(), -0.002).plant.surface_shift_m == -0.002


def test_load_estimate_on_paper_real_within_5_percent_2_s_after_a_change(tmp_path):
    """The requirement: the estimator on the model and the readings only."""
    import json

    assert main(["simulate", "--case", "paper-real", "--duration", "6", "--load-schedule", "0:0,3:1.2",
                 "--no-progress", "--out", str(tmp_path)]) == 0
    estimates = json.loads((tmp_path / "online.json").read_text())["load_estimates"]
    at = {round(e["t_s"], 3): e["load_kg"] for e in estimates}
    assert at[5.0] == pytest.approx(1.2, rel=0.05)
