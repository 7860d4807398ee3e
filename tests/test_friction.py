"""Dry joint friction (``frictionloss``): MuJoCo's joint-side constraint force against a dense
recomputation, the law's friction model against its closed form, the friction band against a
brute-force search, and an arm with 1-2 N m of friction per joint against Eq. 1 and f_nd."""

from __future__ import annotations

import itertools
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bracemj.core import compat
from bracemj.core.case import load_case
from bracemj.core.model import build_model
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import Eq1Residuals, simulate
from bracemj.errors import CaseError
from bracemj.law.build import initial_data
from bracemj.law.contact import current_loop_gains, current_loop_voltage
from bracemj.law.params import FRICTION_SPEED_RAD_PER_S

FRICTION_ARM = Path(__file__).parent / "data" / "friction_arm.toml"
EPS = np.finfo(float).eps
#: Eq. 1 against MuJoCo's soft contact on a frictionless table: the acceptance bound.
EQ1_RTOL = 1e-3
#: The mean normal force after 3 s against f_nd: the acceptance bound.
MEAN_RTOL = 0.02


@pytest.fixture(scope="module")
def friction_loop() -> ClosedLoop:
    case = load_case(str(FRICTION_ARM)).replace_brace(0, friction=0.0)
    return ClosedLoop(build_model(case), case)


def _stepped(loop: ClosedLoop, steps: int) -> None:
    loop.reset()
    for _ in range(steps):
        loop.step()


def test_joint_side_force_equals_dense_rows(friction_loop):
    """Q_j by mj_mulJacTVec equals J_r^T f_r summed over the joint-side rows of the dense efc_J."""
    loop = friction_loop
    m, d = loop.arm.model, loop.data
    _stepped(loop, 200)
    nefc = int(d.nefc)
    rows = np.isin(d.efc_type[:nefc], compat.JOINT_SIDE_ROWS)
    assert rows.any()   # the friction rows are there
    want = compat.constraint_jacobian(m, d)[rows].T @ d.efc_force[:nefc][rows]
    got = compat.joint_side_force(m, d)
    scale = np.abs(compat.constraint_jacobian(m, d)).max() * np.abs(d.efc_force[:nefc]).max()
    np.testing.assert_allclose(got, want, rtol=0, atol=nefc * EPS * scale)


def test_law_compensates_friction_along_the_normal_rows(friction_loop):
    """The law with F differs from the law without by B^T (B B^T)^-1 B F tanh(qdot/v_s) (a shifted
    by B tau_f), and its reported a is the physical one (unchanged)."""
    loop = friction_loop
    _stepped(loop, 300)
    state = loop.last_state
    ctrl = loop.controller
    state = state._replace(qvel=state.qvel + 0.03)   # every joint inside and beyond the smoothing
    with_f = ctrl(state, loop._solve)
    bare = type(ctrl)(braced=True, surfaces=ctrl.surfaces, force_N=ctrl.force_N, friction_K=ctrl.friction_K,
                      stick_speed_m_per_s=ctrl.stick_speed_m_per_s, tasks=ctrl.tasks,
                      voltage_gain_V_per_Nm=ctrl.voltage_gain_V_per_Nm, n_sites=ctrl.n_sites)
    without = bare(state, loop._solve)
    model_friction = loop.arm.model.dof_frictionloss * np.tanh(state.qvel[0] / FRICTION_SPEED_RAD_PER_S)
    b = with_f.B[0]
    want = b.T @ np.linalg.solve(b @ b.T, b @ model_friction)
    scale = np.abs(without.torque_Nm).max() + np.abs(model_friction).max()
    np.testing.assert_allclose(with_f.torque_Nm[0] - without.torque_Nm[0], want, rtol=0, atol=1e3 * EPS * scale)
    np.testing.assert_allclose(with_f.a, without.a, rtol=1e-12, atol=0)


def test_friction_band_is_the_extreme_of_eq1_over_the_friction_box():
    """w_i = sum_k |(A^-1 B)_ik| F_k equals the largest |(A^-1 B Q)_i| over the box's 2^nv corners."""
    rng = np.random.default_rng(16)
    p, nv, steps = 2, 4, 5
    b = rng.normal(size=(steps, p, nv))
    big_a = b @ np.swapaxes(b, 1, 2) + np.eye(p)
    friction = rng.uniform(1.0, 2.0, nv)
    res = Eq1Residuals(p, frictionloss_Nm=friction)
    t = np.full(steps, 10.0)
    res.add(t_s=t, h=1e-3, eq1_N=np.zeros((steps, p)), mujoco_N=np.zeros((steps, p)), b=b, big_a=big_a)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=nv))) * friction   # (2^nv, nv)
    brute = np.abs(np.einsum("sik,ck->sci", np.linalg.solve(big_a, b), corners)).max(axis=(0, 1))
    np.testing.assert_allclose(res.band_halfwidth_N, brute, rtol=1e-12)


def test_arm_with_dry_friction_meets_eq1_and_its_force():
    """1-2 N m per joint, frictionless table: Eq. 1 with MuJoCo's joint-side rows within 1e-3 of
    f_nd, the mean normal force within 2 % of f_nd and inside the friction band, contact kept."""
    case = load_case(str(FRICTION_ARM))
    case = case.replace_brace(0, friction=0.0)
    s = simulate(case, record_every=1000).summary
    assert s.status == "ok" and s.rank_B_min == 1
    (b,) = s.braces
    assert b.eq1_residual_max_N <= EQ1_RTOL * b.force_N
    assert abs(b.normal_force_mean_after_3s_N - b.force_N) <= MEAN_RTOL * b.force_N
    low, high = b.friction_band_N
    assert low < b.force_N < high and low <= b.normal_force_mean_after_3s_N <= high
    assert b.normal_force_min_after_3s_N <= b.normal_force_mean_after_3s_N <= b.normal_force_max_after_3s_N
    assert b.contact_lost_after_3s_s == 0.0


def test_frictionless_arm_has_no_band():
    s = simulate(load_case("paper").replace(duration_s=3.5), record_every=1000).summary
    assert s.braces[0].friction_band_N is None


# --- the contact force law --------------------------------------------------------------------

#: The request for the paper's arm: the mean normal force after 3 s within 0.1 N of f_nd.
CONTACT_MEAN_ABS_N = 0.1
#: ... and every normal force after 3 s within 0.3 N of it.
CONTACT_BAND_N = 0.3


@pytest.fixture(scope="module")
def contact_loop() -> ClosedLoop:
    case = load_case("paper").replace_brace(0, force_law="contact", friction=0.5)
    return ClosedLoop(build_model(case), case)


def test_contact_rows_of_a_planar_arm_are_the_normal_and_the_in_plane_tangent(contact_loop):
    """The paper's arm moves in the y-z plane: of the table's tangents x and y only y is kept."""
    (tangents,) = contact_loop.controller.contact_tangents
    assert tangents.shape == (1, 3)
    np.testing.assert_allclose(np.abs(tangents[0]), [0.0, 1.0, 0.0], atol=1e-12)


def test_contact_law_meets_eq1_on_every_row(contact_loop):
    """With f = [f_nd, f_t] (f_t the PD force toward the target, inside 0.8 mu f_nd), the commanded
    torque gives no acceleration along the normal and the tangent rows: J M^-1 (tau - bias + J^T f)
    + Jdot qdot = 0 by a dense NumPy computation (mj_fullM, mj_jacSite, mj_jacDot)."""
    loop = contact_loop
    m, d = loop.arm.model, loop.data
    _stepped(loop, 3500)
    cmd = loop.command
    state = loop.last_state
    b0 = loop.case.braces[0]
    (u,) = loop.controller.contact_tangents[0]
    rows = np.stack([np.asarray(b0.surface.normal), u])                 # (2, 3)
    jac = rows @ state.site_jac[0, 1]
    mass = np.zeros((m.nv, m.nv))
    compat.full_mass_matrix(m, d, mass)
    rdot = state.site_jac[0, 1] @ state.qvel[0]
    kp, kd = b0.kp_N_per_m, b0.kd_Ns_per_m
    f_t = kp * (u @ np.asarray(b0.target_m) - u @ state.site_pos_m[0, 1]) - kd * (u @ rdot)
    f_t = np.clip(f_t, -0.8 * b0.friction * b0.force_N, 0.8 * b0.friction * b0.force_N)
    f = np.array([b0.force_N, f_t])
    jdq = rows @ state.brace_jdot_qvel[0, 0]
    torques = {"compiled step": cmd.torque_Nm[0].copy(),
               "state gathered in Python": loop.controller(state, loop._solve).torque_Nm[0]}
    for path, tau in torques.items():
        acc = jac @ np.linalg.solve(mass, tau - state.bias[0] + jac.T @ f) + jdq
        scale = np.abs(jac @ np.linalg.solve(mass, tau)).max()
        np.testing.assert_allclose(acc, 0.0, atol=1e-9 * scale, err_msg=path)


def test_contact_law_reduced_eq1_gives_f_nd_from_the_commanded_torque(contact_loop):
    """The normal rows' B, a, A it reports (the tangent rows eliminated) give back f_nd."""
    from bracemj.law.controller import eq1_normal_force

    loop = contact_loop
    _stepped(loop, 3500)
    cmd = loop.command
    np.testing.assert_allclose(eq1_normal_force(cmd, applied_torque_Nm=cmd.torque_Nm), loop.case.braces[0].force_N,
                               rtol=1e-9)


def test_paper_case_with_the_contact_law_holds_its_force():
    """mu 0.5: the mean normal force after 3 s within 0.1 N of 30 N and every one within 0.3 N,
    contact kept, Eq. 1 (all rows of a stuck contact, from the applied torque) within 1e-3 of f_nd."""
    case = load_case("paper").replace(duration_s=13.0).replace_brace(0, force_law="contact", friction=0.5)
    s = simulate(case, record_every=1000).summary
    (b,) = s.braces
    assert s.status == "ok" and b.contact_lost_s == 0.0
    assert abs(b.normal_force_mean_after_3s_N - b.force_N) <= CONTACT_MEAN_ABS_N
    assert b.force_N - CONTACT_BAND_N <= b.normal_force_min_after_3s_N
    assert b.normal_force_max_after_3s_N <= b.force_N + CONTACT_BAND_N
    assert b.eq1_residual_max_N <= EQ1_RTOL * b.force_N


# --- the contact law's current loop -----------------------------------------------------------


def test_current_loop_gains_set_the_time_constant():
    """(R + K_c) = L / T_c with T_c = max(5 ms, 5 T (1 + d), T_h); K_c = 0 where L / T_c < R, and
    everywhere for T_h = inf."""
    r, ell, kk = np.array([0.6, 0.6]), np.array([0.1, 0.001]), np.array([0.6, 66.6])
    for period, delay, task, tc in ((1e-3, 0, 0.0, 0.005), (2e-3, 1, 0.0, 0.02), (1e-3, 1, 0.052, 0.052)):
        loop = current_loop_gains(resistance_ohm=r, inductance_H=ell, torque_per_A=kk, period_s=period,
                                  delay_periods=delay, task_time_s=task)
        np.testing.assert_allclose(loop[2], [ell[0] / tc - r[0], 0.0], rtol=1e-15, atol=0)
        np.testing.assert_allclose(loop[0], (r + loop[2]) / kk, rtol=1e-15)
        np.testing.assert_array_equal(loop[1], kk)
    still = current_loop_gains(resistance_ohm=r, inductance_H=ell, torque_per_A=kk, period_s=1e-3, delay_periods=0,
                               task_time_s=np.inf)
    np.testing.assert_array_equal(still[2], [0.0, 0.0])


def test_current_loop_on_a_measured_state_is_no_faster_than_the_hand_task():
    """paper-real (a [sensors] table) under the contact law: T_c = L / (R + K_c) of its model's motors
    equals 1 / sqrt(K_p / Lambda), Lambda the hand rows' task-space inertia at q0 by the direct formula
    (W J M^-1 J^T W^T)^-1 on the dense M; the exact paper case keeps T_c = 5 ms."""
    for name, sensed in (("paper-real", True), ("paper", False)):
        case = load_case(name).replace_brace(0, force_law="contact")
        loop = ClosedLoop(build_model(case), case)
        arm, hand = loop.arm.controller_arm, loop.controller.tasks[0]
        m, d = arm.model, initial_data(case, arm)
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jac, None, arm.hand_site)
        mass = compat.full_mass_matrix(m, d, np.zeros((m.nv, m.nv)))
        wj = hand.axes @ jac
        lam = np.trace(np.linalg.inv(wj @ np.linalg.solve(mass, wj.T))) / hand.axes.shape[0]
        want_tc = 1.0 / np.sqrt(hand.kp_N_per_m[0] / lam) if sensed else 0.005
        k_c = loop.controller.current_loop[2, 0]
        np.testing.assert_allclose(arm.inductance_H / (arm.resistance_ohm + k_c), want_tc, rtol=1e-12)


def test_current_loop_voltage_is_the_winding_law():
    """v - R I - k K qdot = (R + K_c)(tau / (k K) - I): the winding's L dI/dt drives I toward I_d."""
    rng = np.random.default_rng(16)
    n, nv = 3, 4
    r, ell, kk = rng.uniform(0.3, 1.0, nv), rng.uniform(0.05, 0.2, nv), rng.uniform(0.2, 30.0, nv)
    loop = np.repeat(current_loop_gains(resistance_ohm=r, inductance_H=ell, torque_per_A=kk, period_s=1e-3,
                                        delay_periods=0)[:, None], n, axis=1)
    qvel, current, tau = (rng.normal(size=(n, nv)) for _ in range(3))
    volt = np.empty((n, nv))
    current_loop_voltage(loop, qvel, current, tau, volt)
    want = (r + loop[2]) * (tau / kk - current)
    scale = np.abs(volt).max() + np.abs(r * current).max() + np.abs(kk * qvel).max()
    np.testing.assert_allclose(volt - r * current - kk * qvel, want, rtol=0, atol=16 * EPS * scale)


def test_current_error_decays_by_the_closed_form_in_mujoco(contact_loop):
    """One step of MuJoCo with the law's voltage (held, the winding integrated exactly):
    I_d - I_{k+1} = rho (I_d - I_k), rho = beta - (1 - beta) K_c / R, beta = exp(-h R / L)."""
    loop = contact_loop
    m, d = loop.arm.model, loop.data
    _stepped(loop, 1500)
    arm = loop.arm
    before = d.act.copy()
    cmd = loop.step()
    desired = cmd.torque_Nm[0] / (arm.gear * arm.motorconst_Nm_per_A)
    k_c = loop.controller.current_loop[2, 0]
    beta = np.exp(-m.opt.timestep * arm.resistance_ohm / arm.inductance_H)
    rho = beta - (1.0 - beta) * k_c / arm.resistance_ohm
    np.testing.assert_allclose(desired - d.act, rho * (desired - before), rtol=0,
                               atol=1e3 * EPS * np.abs(desired).max())
    # rho = 1 - h / T_c up to the second-order term of 1 - beta, (h / T_c)(h R / (2 L)).
    t_c = arm.inductance_H / (arm.resistance_ohm + k_c)
    share, x = m.opt.timestep / t_c, m.opt.timestep * arm.resistance_ohm / arm.inductance_H
    assert np.all(np.abs(rho - (1.0 - share)) <= share * x)


def test_both_law_paths_give_the_contact_law_voltage(contact_loop):
    """The compiled step and the law on a state gathered in Python give one voltage; a state
    without the motors' currents is refused."""
    loop = contact_loop
    _stepped(loop, 500)
    state = loop.last_state
    compiled = loop.command.voltage_V[0].copy()
    python = loop.controller(state, loop._solve).voltage_V[0]
    np.testing.assert_allclose(python, compiled, rtol=0, atol=1e3 * EPS * np.abs(compiled).max())
    with pytest.raises(CaseError, match="currents"):
        loop.controller(state._replace(current_A=None), loop._solve)


def test_batch_runs_the_contact_law_like_the_single_run():
    """The batched engine's compiled step (contiguous layouts) and its law in Python (a layout at
    both ends) read the currents too: every run's energy and force figures equal the single run's
    to 1e-9 relative (the same arithmetic in another order: round-off over the run)."""
    from bracemj.engine.batch import BatchEngine, ModelCache, run_batch

    base = load_case("paper").replace(duration_s=4.0).replace_brace(0, force_law="contact")
    loaded = base.replace(load_kg=0.6).replace_brace(0, target_m=(0.0, 0.6, 0.0))
    for cases, fused in (([base, base.replace(load_kg=0.3)], True), ([loaded, base, loaded], False)):
        assert (BatchEngine(cases, models=ModelCache())._fused is not None) == fused
        for b, case in zip(run_batch(cases, nthread=1), cases, strict=True):
            s = simulate(case, record_every=1000).summary
            for got, want in ((b.energy_J, s.energy_J), (b.braces[0].normal_force_min_after_3s_N,
                                                         s.braces[0].normal_force_min_after_3s_N),
                              (b.braces[0].normal_force_max_after_3s_N, s.braces[0].normal_force_max_after_3s_N)):
                assert got == pytest.approx(want, rel=1e-9, abs=0.0)
