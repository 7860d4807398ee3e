"""``bracemj identify`` and the identification phase of ``robust = true``
(:mod:`bracemj.engine.identify`): the regressor's columns against finite differences, a second
model and a 1-link pendulum's closed form; the exact recovery of a known plant error with ideal
sensors and its recovery within the sensors' resolution with ``paper-real``'s; the command line's
bad input and its files; the robust run against the observer alone on a heavier arm."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib

import mujoco
import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core.case import Case, load_case, paper_case
from bracemj.core.model import build_model
from bracemj.core.plant import Corrections
from bracemj.engine import identify as idf

RNG = np.random.default_rng(1717)
#: The known plant error of the recovery tests: link 3 5 % heavier, 0.1 N m of Coulomb friction.
KNOWN = Corrections.from_dict({"body": {"link3": {"mass_scale": 1.05}}, "frictionloss_Nm": 0.1})
#: Relative round-off budget of a column: mj_inverse's torques (~10 N m) to ~1e-14 over a step of 1e-3.
COLUMN_RTOL = 1e-9


def _states(model: mujoco.MjModel, n: int) -> tuple[np.ndarray, ...]:
    q = RNG.uniform(-np.pi, np.pi, (n, model.nv))
    v = RNG.uniform(-2.0, 2.0, (n, model.nv))
    a = RNG.uniform(-10.0, 10.0, (n, model.nv))
    return q, v, a, np.sign(RNG.uniform(-1, 1, (n, model.nv)))


def _free_model(case: Case) -> mujoco.MjModel:
    return idf.regression_base(build_model(idf.free_case(case)).model)


def test_mass_and_inertia_columns_are_exact_differences_and_com_columns_derivatives():
    """Mass and inertia enter the inverse dynamics linearly: a column times any step is the
    difference of ``mj_inverse`` on a model changed by that step (here 20x the column's). The
    centre of mass enters quadratically: a one-sided difference of step δ differs from the
    central-difference column by (δ/2) ∂²τ/∂c², checked against a second one-sided difference."""
    base = _free_model(paper_case())
    q, v, a, s = _states(base, 5)
    tau0, cols = idf.regressor(base, q, v, a, s)
    bodies = idf.identified_bodies(base)
    scale = np.abs(tau0).max()
    big = 0.02   # 20x the columns' own step
    for i, b in enumerate(bodies):
        k0 = 7 * i
        heavier = idf._changed(base, lambda m, b=b: m.body_mass.__setitem__(b, base.body_mass[b] * (1 + big)))
        assert np.allclose(idf._inverse(heavier, q, v, a) - tau0, big * cols[:, :, k0], rtol=0,
                           atol=COLUMN_RTOL * scale)
        ref = base.body_inertia[b].max()
        changed = idf._changed(base, lambda m, b=b, ref=ref: m.body_inertia.__setitem__(
            (b, 0), base.body_inertia[b, 0] + big * ref))
        expected = big * idf.INERTIA_WEIGHT * cols[:, :, k0 + 4]
        assert np.allclose(idf._inverse(changed, q, v, a) - tau0, expected, rtol=0, atol=COLUMN_RTOL * scale)
        for k in range(3):
            steps = []
            for delta in (1e-4, 2e-4):
                moved = idf._changed(base, lambda m, b=b, k=k, d=delta: m.body_ipos.__setitem__(
                    (b, k), base.body_ipos[b, k] + d))
                steps.append((idf._inverse(moved, q, v, a) - tau0) / delta)
            # one-sided = exact derivative + (δ/2) τ''; Richardson: 2 D(δ) - D(2δ) is the derivative to round-off
            derivative = 2 * steps[0] - steps[1]
            assert np.allclose(derivative, idf.COM_SHIFT_WEIGHT * cols[:, :, k0 + 1 + k], rtol=0, atol=1e-6 * scale)


def test_the_columns_reproduce_a_model_built_from_corrections():
    """A [model] of mass and inertia scales (built by the case's own builder, core.plant.apply)
    has the inverse dynamics τ0 + Y z with z the scales' changes: an independent path."""
    case = paper_case()
    base = _free_model(case)
    q, v, a, s = _states(base, 4)
    tau0, cols = idf.regressor(base, q, v, a, s)
    change = {"link2": (1.03, 0.9), "link4": (0.96, 1.2)}
    table = {"body": {n: {"mass_scale": m, "inertia_scale": i} for n, (m, i) in change.items()}}
    corrected = _free_model(case.replace(plant=Corrections.from_dict(table)))
    z = np.zeros(cols.shape[2])
    for i, b in enumerate(idf.identified_bodies(base)):
        m_scale, i_scale = change.get(base.body(b).name, (1.0, 1.0))
        ref = base.body_inertia[b].max()
        z[7 * i] = m_scale - 1.0
        z[7 * i + 4:7 * i + 7] = idf.INERTIA_WEIGHT * (i_scale - 1.0) * base.body_inertia[b] / ref
    assert np.allclose(idf._inverse(corrected, q, v, a), tau0 + cols @ z, rtol=0, atol=1e-9)


PENDULUM = """
<mujoco>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link">
      <joint name="j" type="hinge" axis="1 0 0" damping="0.7"/>
      <inertial pos="0 {cy} {cz}" mass="{m}" diaginertia="{ixx} 0.01 0.02"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_one_link_pendulum_columns_match_the_closed_form():
    """A hinge about x with gravity −z: τ = (I_c + m (c_y² + c_z²)) q̈ + m g (c_y cos q − c_z sin q) + d q̇,
    and with MuJoCo's discrete (implicitfast) inverse the damping acts on q̇ + h q̈. The columns per
    unit z are m ∂τ/∂m, ∂τ/∂c / w_c, I_ref ∂τ/∂I / w_I, v + h a, and sign."""
    m, cy, cz, ixx, g, h = 1.3, 0.21, -0.04, 0.015, 9.81, 0.001
    model = idf.regression_base(mujoco.MjModel.from_xml_string(PENDULUM.format(m=m, cy=cy, cz=cz, ixx=ixx)))
    q, v, a, s = (RNG.uniform(-3, 3, (6, 1)) for _ in range(4))
    tau0, cols = idf.regressor(model, q, v, a, np.sign(s))
    q, v, a = q[:, 0], v[:, 0], a[:, 0]
    grav = g * (cy * np.cos(q) - cz * np.sin(q))
    assert np.allclose(tau0[:, 0], (ixx + m * (cy**2 + cz**2)) * a + m * grav + 0.7 * (v + h * a), atol=1e-12)
    ref = max(ixx, 0.01, 0.02)
    expected = {
        0: m * ((cy**2 + cz**2) * a + grav),                                    # mass at a fixed centre of mass
        1: np.zeros_like(q),                                                    # c_x: not seen by a hinge about x
        2: m * (2 * cy * a + g * np.cos(q)) / idf.COM_SHIFT_WEIGHT,
        3: m * (2 * cz * a - g * np.sin(q)) / idf.COM_SHIFT_WEIGHT,
        4: ref * a / idf.INERTIA_WEIGHT,                                        # I_xx about the centre of mass
        5: np.zeros_like(q), 6: np.zeros_like(q),
        7: v + h * a,                                                           # damping
        8: np.sign(s[:, 0]),                                                    # Coulomb friction
    }
    for k, column in expected.items():
        assert np.allclose(cols[:, 0, k], column, rtol=0, atol=1e-9), k


def test_ideal_sensors_recover_the_plant_exactly():
    """Ideal sensors at the physics step: every relation of the fits is MuJoCo's own discrete step,
    so the known error comes back to the fit's round-off; the mass (not identifiable alone on a planar
    arm) through the minimum-deviation prior, whose leak into it is (w_m / w_c)² ~ 1e-8."""
    found = idf.identify(paper_case().replace(plant=KNOWN), duration_s=6.0)
    c = found.corrections
    bodies = dict(c.body)
    for name, b in bodies.items():
        assert b.mass_scale == pytest.approx(1.05 if name == "link3" else 1.0, rel=1e-6)
        assert b.inertia_scale == pytest.approx(1.0, rel=1e-6)
        assert np.allclose(b.com_shift_m, 0.0, atol=1e-6)
    assert np.allclose(list(dict(c.frictionloss_Nm).values()), 0.1, rtol=1e-6)
    assert np.allclose(list(dict(c.damping_Nms_per_rad).values()), 0.0, atol=1e-6)
    for scale in (c.motorconst_scale, c.resistance_scale, c.inductance_scale):
        assert scale == pytest.approx(1.0, rel=1e-9)
    assert found.report["rank"] == 12 + 2 * 4   # 3 base parameters per planar link, damping and friction


def _gravity(model: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_forward(model, d)
    return d.qfrc_bias.copy()


def test_paper_real_sensors_recover_the_error_within_their_resolution():
    """With paper-real's sensors (2000-count encoders, 9.8 mA ADC, 10 mA noise, 1 kHz, a period of
    delay). The friction, a torque jump at each turn of a joint read through the current, comes back
    within one ADC step as torque, k K Δ_I. The mass error is seen as gravity torque: at the
    excitation's centre the model must give the plant's gravity within what one encoder count Δq
    of posture changes it, Σ_i |∂g_j/∂q_i| Δq_i (∂g/∂q by central differences on the plant) —
    the model is as good as the posture the encoders can tell — while the MJCF is off by more."""
    case = paper_case().replace(plant=KNOWN, sensors=load_case("paper-real").sensors)
    found = idf.identify(case, duration_s=8.0)
    free = idf.free_case(case)
    arm = build_model(free)
    adc = case.sensors.current_resolution_A
    kk = arm.gear * arm.motorconst_Nm_per_A
    assert np.allclose(list(dict(found.corrections.frictionloss_Nm).values()), 0.1, rtol=0, atol=kk.min() * adc)
    count = 2 * math.pi / (case.sensors.encoder_counts_per_rev * arm.gear)
    centre = idf.plan_excitation(free, arm.controller_arm).center_rad
    dq = 1e-6
    stiffness = np.stack([(_gravity(arm.model, centre + dq * e) - _gravity(arm.model, centre - dq * e)) / (2 * dq)
                          for e in np.eye(arm.model.nv)], axis=1)
    tolerance = np.abs(stiffness) @ count
    identified = build_model(free.replace(model=found.corrections)).controller_arm.model
    error = np.abs(_gravity(identified, centre) - _gravity(arm.model, centre))
    assert (error <= tolerance).all(), (error, tolerance)
    assert (np.abs(_gravity(arm.controller_arm.model, centre) - _gravity(arm.model, centre)) > tolerance).any()


def test_cli_refuses_bad_input_in_one_line_before_any_work(tmp_path, capsys):
    out = tmp_path / "found"
    assert main(["identify", "--case", "no-such-case", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no shipped case named 'no-such-case'" in err and err.count("\n") == 1
    assert main(["identify", "--duration", "-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--duration must be > {idf.RAMP_S + 2 * idf.EDGE_S:g} s" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as info:
        main(["identify", "--dur", "5", "--out", str(out)])
    assert info.value.code == 2
    assert not out.exists()


def test_cli_writes_a_case_that_reads_back_with_the_model_found(tmp_path):
    out = tmp_path / "found"
    assert main(["identify", "--case", "paper-real", "--duration", "4", "--json", "--out", str(out)]) == 0
    written = Case.from_toml(out / "case.toml")
    report = json.loads((out / "identification.json").read_text())
    assert written.model == Corrections.from_dict(report["model"], where="[model]")
    original = load_case("paper-real")
    assert dataclasses.replace(written, model=original.model, base_dir=None) == \
        dataclasses.replace(original, base_dir=None)
    assert tomllib.loads((out / "case.toml").read_text())["name"] == "paper-real"


def test_robust_meets_the_force_target_on_a_heavier_arm_where_the_observer_alone_does_not(monkeypatch):
    """Every link 5 % heavier, ideal sensors: the observer on the unidentified model reads the
    missing weight as brace force (mean error beyond 2 % of f_nd); identified first, the model
    carries it and the mean error is within 2 %."""
    import bracemj.engine.simulate as sim

    case = paper_case().replace(plant=Corrections(mass_scale=1.05), robust=True, duration_s=8.0)
    f_nd = case.braces[0].force_N
    robust = sim.simulate(case).summary
    assert "identification" in robust.scenario and robust.scenario["model"]["body"]
    real = idf.identify   # the phase run as before, its [model] the case's own: the observer alone
    monkeypatch.setattr(idf, "identify", lambda c: dataclasses.replace(real(c, duration_s=4.0), corrections=c.model))
    observer_only = sim.simulate(case).summary
    assert abs(observer_only.braces[0].normal_force_error_mean_after_3s_N) > 0.02 * f_nd
    assert abs(robust.braces[0].normal_force_error_mean_after_3s_N) <= 0.02 * f_nd
