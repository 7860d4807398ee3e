"""Physics of `bracemj validate` on the quick runs: Eq. 1 in three regimes, the soft contact,
the energy balances and the independent dynamics.

Tolerances are the ones argued in the modules (bracemj.validate.*): the tests check the physics
claims directly, not the numbers a run happened to print.
"""

import numpy as np
import pytest

from bracemj.scenario import Scenario
from bracemj.validate import dynamics, energy_balance, eq1, soft_contact
from bracemj.validate.common import RUNS, Check, max_rms
from bracemj.validate.trace import record


@pytest.fixture(scope="module")
def traces():
    return eq1.record_regimes(quick=True)


def _by_name(checks):
    return {c.name: c for c in checks}


def test_frictionless_eq1_residual_below_a_thousandth_of_f_nd(traces):
    tr = traces["frictionless"]
    w = tr.window(1.0)
    assert tr.in_contact[w].all()
    worst = np.max(np.abs(tr.fn_N - tr.f_eq1_N)[w])
    assert worst <= 1e-3 * tr.scenario.force_N


def test_residual_is_exactly_the_elbow_acceleration_over_mc(traces):
    # Newton's law in MuJoCo's solution: f_n - f_eq1 = z''_2 / M_c for a frictionless table.
    tr = traces["frictionless"]
    resid, soft, fric = eq1.residual_split(tr)
    w = tr.window(1.0)
    assert np.all(fric == 0.0)
    assert np.max(np.abs(resid - soft)[w]) <= eq1.IDENTITY_TOL_N
    assert np.max(np.abs(soft[w])) > 100 * eq1.IDENTITY_TOL_N  # the residual is not trivially zero


def test_two_by_two_beats_the_paper_form_when_sticking(traces):
    tr = traces["sticking"]
    w = tr.window(1.0)
    ratio = np.abs(tr.ft_N[w]) / (tr.mu[w] * tr.fn_N[w])
    assert ratio.max() < 1.0  # it really sticks
    _, rms_1d = max_rms((tr.fn_N - tr.f_eq1_N)[w])
    mx_2, rms_2 = max_rms((tr.fn_N - tr.f2_pred_N[:, 0])[w])
    assert rms_2 < rms_1d
    # Once the tangential row is in, only the soft contact remains: the frictionless bound.
    assert mx_2 <= eq1.SOFT_FRACTION_TOL * tr.scenario.force_N


def test_sliding_run_slides_and_friction_term_helps(traces):
    checks = _by_name(eq1.sliding(traces["sliding"], settle_s=RUNS[True]["slide_settle_s"])[0])
    assert checks["eq1.sliding.sliding_fraction"].value >= 0.95
    assert checks["eq1.sliding.friction_opposes_slip"].passed
    assert checks["eq1.sliding.k_over_k0_rms"].value < 1.0
    assert checks["eq1.sliding.contact_point_jt.identity_N"].passed
    # With the pad's lever arm in j_t only the elbow's vertical acceleration is left.
    assert checks["eq1.sliding.contact_point_jt.max_fraction"].value <= eq1.SOFT_FRACTION_TOL


def test_soft_force_reconstruction_to_round_off(traces):
    for c in soft_contact.reconstruction({k: traces[k] for k in ("frictionless", "sticking")}):
        assert c.value <= 1e-9, c.name


def test_reconstruction_needs_the_regularizer():
    # The formula is specific: without R (a rigid contact's A alone) it misses by R f / A, which
    # for solimp 0.9-0.95 is several percent of the force.
    import mujoco

    from bracemj import mjcompat
    from bracemj.loop import ClosedLoop
    from bracemj.model import build_model

    sc = Scenario(table_friction=0.0, duration_s=1.0)
    arm = build_model(sc)
    loop = ClosedLoop(arm, sc)
    for _ in range(500):
        loop.step()
    m, d = arm.model, loop.data
    jac = mjcompat.constraint_jacobian(m, d)
    minv_jt = np.zeros_like(jac)
    mjcompat.solve_mass(m, d, minv_jt, np.ascontiguousarray(jac))
    big_a = float(jac[0] @ minv_jt[0])
    rhs = float(d.efc_aref[0] - jac[0] @ d.qacc_smooth)
    force = mjcompat.contact_force(m, d, 0)[0]
    assert abs(rhs / (big_a + d.efc_R[0]) - force) <= 1e-9
    assert abs(rhs / big_a - force) > 0.01 * force
    assert mujoco.mjtCone(m.opt.cone) == mujoco.mjtCone.mjCONE_ELLIPTIC


def test_eq1_residual_is_first_order_in_the_time_step():
    base = Scenario(table_friction=0.0, duration_s=1.5)
    rms = []
    for h in (0.002, 0.001):
        tr = record(base.replace(timestep_s=h))
        w = tr.window(1.0)
        rms.append(max_rms((tr.fn_N - tr.f_eq1_N)[w])[1])
    # implicitfast's h D term: halving h halves the residual.
    assert rms[1] / rms[0] == pytest.approx(0.5, abs=0.05)


def test_energy_balances_close():
    section = energy_balance.run(quick=True)
    checks = _by_name(section.checks)
    assert checks["energy.motor.closure_fraction"].value <= energy_balance.MOTOR_TOL
    assert checks["energy.arm.closure_fraction"].value <= 5e-3
    assert checks["energy.arm.order_error"].value <= energy_balance.ORDER_TOL


def test_finite_differences_agree_with_mujoco():
    import mujoco

    from bracemj.model import build_model

    arm = build_model(Scenario(load_kg=0.5))
    data = mujoco.MjData(arm.model)
    for q, v in dynamics.random_states(arm.model.nv, count=3):
        mj = dynamics.mujoco_terms(arm, data, q, v)
        fd = dynamics.finite_difference_terms(arm, data, q, v)
        for key, tol in (("M", 1e-8), ("bias", 1e-7), ("jac_elbow", 1e-8), ("jac_hand", 1e-8),
                         ("jdot_qdot_elbow", 1e-8), ("jdot_qdot_hand", 1e-8)):
            assert np.max(np.abs(mj[key] - fd[key])) <= tol, key


def test_hand_load_sits_at_the_hand():
    # The independent M check found the load 0.5 m beyond the hand; M_44 = I_rod + k^2 I_m + M l^2.
    import mujoco

    from bracemj.model import build_model

    arm = build_model(Scenario(load_kg=0.5))
    data = mujoco.MjData(arm.model)
    m44 = dynamics.mujoco_terms(arm, data, np.zeros(4), np.zeros(4))["M"][3, 3]
    assert m44 == pytest.approx(1.0 * 0.5**2 / 3 + 9 * 1.64e-4 + 0.5 * 0.5**2, abs=1e-9)


def test_pinocchio_agrees_with_mujoco(traces):
    reason = dynamics.pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    section = dynamics.run(quick=True, trace=traces["sticking"])
    pin_checks = [c for c in section.checks if c.name.startswith("dynamics.pin.")]
    assert len(pin_checks) == 9
    for c in pin_checks:
        assert c.passed, (c.name, c.value)


def test_check_semantics():
    assert Check("a", "", 1.0, "N", tolerance=2.0).passed is True
    assert Check("a", "", 3.0, "N", tolerance=2.0).passed is False
    assert Check("a", "", float("nan"), "N", tolerance=2.0).passed is False
    assert Check("a", "", 1.0, "-", tolerance=1.0, at_least=True).passed is True
    assert Check("a", "", 1.0, "N").passed is None


def test_dynamics_without_pinocchio_skips_with_a_reason(traces, monkeypatch):
    monkeypatch.setattr(dynamics, "pinocchio_available", lambda: "Pinocchio is not installed (test)")
    section = dynamics.run(quick=True, trace=traces["sticking"])
    assert "not installed" in section.skipped
    assert not [c for c in section.checks if c.name.startswith("dynamics.pin.")]
    assert all(c.passed for c in section.checks)  # the finite-difference checks still run
