"""Physics of `bracemj validate` on the quick runs: Eq. 1 per brace in three regimes, the soft
contact, the energy balances and the independent dynamics, for the paper's arm, a two-brace
six-link arm and a brace on a cylinder.

Tolerances are the ones argued in the modules (bracemj.validate.*): the tests check the physics
claims directly (MuJoCo's contact force against Eq. 1 from the applied torque, Newton's law
rearranged, finite differences, Pinocchio), not the numbers a run happened to print.
"""

import dataclasses

import mujoco
import numpy as np
import pytest

from bracemj.core import compat
from bracemj.core.case import SETTLE_TIME_S, Brace, Case, Trajectory, paper_case
from bracemj.core.files import mjcf_dir
from bracemj.core.model import build_model
from bracemj.core.surfaces import Cylinder, Plane
from bracemj.engine.loop import ClosedLoop
from bracemj.law.controller import PaperController
from bracemj.validate import dynamics, energy_balance, eq1, soft_contact
from bracemj.validate.common import RUNS, Check, max_rms
from bracemj.validate.pinocchio_arm import PinocchioArm, flat_mjcf, pinocchio_available
from bracemj.validate.trace import Slide, _MovingTargets, record

#: The frictionless runs of the two new arms: 3 s of transient (SETTLE_TIME_S) and half a
#: second measured after it.
NEW_ARM_DURATION_S = 3.5


@pytest.fixture(scope="module")
def traces():
    return eq1.record_regimes(paper_case(), quick=True)


def six_link_case() -> Case:
    """Two braces on the table: elbow at y = 0.6 m (30 N), wrist at y = 1.3 m (15 N)."""
    table = Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    return Case(name="six-link-test", mjcf=str(mjcf_dir() / "six_link_scene.xml"), hand="hand",
                joints=tuple(f"j{i}" for i in range(1, 7)), duration_s=NEW_ARM_DURATION_S,
                trajectory=Trajectory(center_m=(0.0, 1.55, 0.3), radius_m=0.1),
                braces=(Brace("elbow", table, 30.0, (0.0, 0.6, 0.0), friction=0.0),
                        Brace("wrist", table, 15.0, (0.0, 1.3, 0.0), friction=0.0)),
                q0_rad=(1.2, -2.4, 2.4, -2.4, 1.8, -1.0))


def cylinder_case() -> Case:
    """The paper's arm with its elbow on the top of a horizontal cylinder of radius 0.25 m."""
    drum = Cylinder(point_m=(0.0, 0.4, -0.25), axis=(1.0, 0.0, 0.0), radius_m=0.25)
    return paper_case().replace(duration_s=NEW_ARM_DURATION_S).replace_brace(
        0, surface=drum, target_m=(0.0, 0.4, 0.0), friction=0.0)


def _by_name(checks):
    return {c.name: c for c in checks}


def test_frictionless_eq1_residual_below_a_thousandth_of_f_nd(traces):
    tr = traces["frictionless"]
    w = tr.window(RUNS[True]["settle_s"])
    assert tr.in_contact[w].all()
    worst = np.max(np.abs(tr.fn_N - tr.f_eq1_N)[w], axis=0)
    assert (worst <= eq1.SOFT_FRACTION_TOL * tr.force_N).all()


@pytest.mark.parametrize("make", [six_link_case, cylinder_case], ids=["six-link-two-braces", "cylinder"])
def test_new_arms_frictionless_eq1_per_brace_after_3_s(make):
    # Theory: on a frictionless surface Eq. 1 is exact for a rigid contact; MuJoCo's soft contact
    # and its implicit step leave ~1e-4 f_nd (the paper arm's level), the acceptance bound is 1e-3 f_nd.
    case = make()
    tr = record(case)
    assert tr.mu[tr.in_contact].max() == 0.0  # condim 1: no friction at all
    w = tr.window(SETTLE_TIME_S)
    assert tr.in_contact[w].all()
    worst = np.max(np.abs(tr.fn_N - tr.f_eq1_N)[w], axis=0)
    assert worst.shape == (len(case.braces),)
    assert (worst <= eq1.SOFT_FRACTION_TOL * tr.force_N).all(), worst / tr.force_N
    # The residual is the braces' acceleration through their surfaces (Newton's law), not noise.
    resid, soft, fric, solver = eq1.residual_split(tr)
    assert np.max(np.abs(resid - soft - fric - solver)[w]) <= eq1.IDENTITY_TOL_N


def test_residual_is_exactly_the_braces_acceleration(traces):
    # Newton's law in MuJoCo's solution: f_n - f_eq1 = A^-1 c'' on a frictionless surface (the
    # paper's contact converges in MuJoCo's solver: no solver part).
    tr = traces["frictionless"]
    resid, soft, fric, _ = eq1.residual_split(tr)
    w = tr.window(RUNS[True]["settle_s"])
    assert np.max(np.abs(fric[w])) <= eq1.IDENTITY_TOL_N
    assert np.max(np.abs(resid - soft)[w]) <= eq1.IDENTITY_TOL_N
    assert np.max(np.abs(soft[w])) > 100 * eq1.IDENTITY_TOL_N  # the residual is not trivially zero


def test_tangential_rows_beat_the_paper_form_when_sticking(traces):
    tr = traces["sticking"]
    w = tr.window(RUNS[True]["settle_s"])
    ratio = np.linalg.norm(tr.ft_N[w], axis=-1) / (tr.mu[w] * tr.fn_N[w])
    assert ratio.max() < 1.0  # it really sticks
    _, rms_1d = max_rms((tr.fn_N - tr.f_eq1_N)[w])
    mx_2, rms_2 = max_rms((tr.fnt_mujoco_N - tr.fnt_pred_N)[w][:, 0])
    assert rms_2 < rms_1d
    # Once the tangential row is in, only the soft contact remains: the frictionless bound.
    assert mx_2 <= eq1.SOFT_FRACTION_TOL * tr.force_N[0]


def test_sliding_run_slides_and_friction_term_helps(traces):
    checks = _by_name(eq1.sliding(traces["sliding"], settle_s=RUNS[True]["slide_settle_s"])[0])
    assert checks["eq1.sliding.elbow.sliding_fraction"].value >= 0.95
    assert checks["eq1.sliding.elbow.friction_opposes_slip"].passed
    # The 5 mm pad's lever arm is a small part of the site's friction term, so the paper's term
    # must (and does) beat ignoring friction: a check, not a figure.
    assert checks["eq1.sliding.lever_arm_ratio"].value < eq1.LEVER_PREMISE_RATIO
    assert checks["eq1.sliding.k_over_k0_rms"].tolerance == 1.0
    assert checks["eq1.sliding.k_over_k0_rms"].value < 1.0
    assert checks["eq1.sliding.contact_point_jt.identity_N"].passed
    # A planar arm slips along one tangent, and MuJoCo's soft cone acts along a_t + b v_t on that
    # same line: its friction is Coulomb's, the direction part is round-off.
    assert checks["eq1.sliding.elbow.friction_direction_law"].passed
    assert checks["eq1.sliding.contact_point_jt.direction_N"].value <= eq1.IDENTITY_TOL_N
    # With the pad's lever arm in j_t only the elbow's acceleration through the table is left.
    assert checks["eq1.sliding.contact_point_jt.elbow.max_fraction"].value <= eq1.SOFT_FRACTION_TOL


def test_moving_targets_equal_a_controller_built_for_them():
    # The sliding regime adds (I - B^+ B) l' instead of rebuilding the controller each step.
    case = six_link_case().replace_brace(0, friction=0.5).replace_brace(1, friction=0.5)
    loop = ClosedLoop(build_model(case), case)
    for _ in range(200):
        loop.step()
    mujoco.mj_step1(loop.arm.model, loop.data)
    state = loop.state()
    schedule = Slide(speed_m_per_s=0.03, start_s=0.0).schedule(loop)
    later = 2.0  # [s]: the targets have moved 6 cm
    start = np.array([b.target_m for b in case.braces])
    moved = _MovingTargets(loop.controller, lambda t: schedule(t + later), start)(state, loop._solve)
    base = loop.controller
    tasks = list(base.tasks)
    for i, target in enumerate(schedule(state.time_s + later)):
        tasks[1 + i] = dataclasses.replace(tasks[1 + i], target_m=target[None])
    rebuilt = PaperController(braced=True, surfaces=base.surfaces, force_N=base.force_N, friction_K=base.friction_K,
                              stick_speed_m_per_s=base.stick_speed_m_per_s, tasks=tasks,
                              voltage_gain_V_per_Nm=base.voltage_gain_V_per_Nm, n_sites=base.n_sites)(
        state, loop._solve)
    assert np.max(np.abs(moved.torque_Nm - rebuilt.torque_Nm)) <= 1e-12 * np.max(np.abs(rebuilt.torque_Nm))
    assert np.max(np.abs(moved.torque_Nm - base(state, loop._solve).torque_Nm)) > 0.1  # [N m]: they did move


def test_soft_force_reconstruction_to_round_off(traces):
    for c in soft_contact.reconstruction({k: traces[k] for k in ("frictionless", "sticking")}):
        assert c.value <= soft_contact.RECONSTRUCTION_TOL_N, c.name


def test_reconstruction_needs_the_regularizer():
    # The formula is specific: without R (a rigid contact's A alone) it misses by R f / A, which
    # for solimp 0.9-0.95 is several percent of the force.
    case = eq1.with_friction(paper_case(), mu=0.0, k=0.0).replace(duration_s=1.0)
    loop = ClosedLoop(build_model(case), case)
    for _ in range(500):
        loop.step()
    m, d = loop.arm.model, loop.data
    jac = compat.constraint_jacobian(m, d)
    minv_jt = np.zeros_like(jac)
    compat.solve_mass(m, d, minv_jt, np.ascontiguousarray(jac))
    big_a = float(jac[0] @ minv_jt[0])
    rhs = float(d.efc_aref[0] - jac[0] @ d.qacc_smooth)
    force = compat.contact_force(m, d, 0)[0]
    assert abs(rhs / (big_a + d.efc_R[0]) - force) <= soft_contact.RECONSTRUCTION_TOL_N
    assert abs(rhs / big_a - force) > 0.01 * force
    assert mujoco.mjtCone(m.opt.cone) == mujoco.mjtCone.mjCONE_ELLIPTIC


def test_eq1_residual_is_first_order_in_the_time_step():
    base = eq1.with_friction(paper_case(), mu=0.0, k=0.0).replace(duration_s=1.5)
    rms = []
    for h in (0.002, 0.001):
        tr = record(base.replace(timestep_s=h), forces_only=True)
        rms.append(max_rms((tr.fn_N - tr.f_eq1_N)[tr.window(1.0)])[1])
    # implicitfast's h D term: halving h halves the residual.
    assert rms[1] / rms[0] == pytest.approx(0.5, abs=soft_contact.STEP_SLOPE_TOL / 2)


def test_energy_balances_close(traces):
    section = energy_balance.run(paper_case(), quick=True, traces=traces)
    checks = _by_name(section.checks)
    assert checks["energy.motor.closure_fraction"].value <= energy_balance.MOTOR_TOL
    assert checks["energy.arm.closure_fraction"].value <= energy_balance.CLOSURE_TOL
    assert checks["energy.arm.order_error"].value <= energy_balance.ORDER_TOL


@pytest.mark.parametrize("case", [paper_case().replace(load_kg=0.5), six_link_case()], ids=["paper", "six-link"])
def test_finite_differences_agree_with_mujoco(case):
    arm = build_model(case)
    data = mujoco.MjData(arm.model)
    ids = dynamics.sites(case, arm)
    rotor = dynamics.reflected_armature(case, arm)
    for q, v in dynamics.random_states(arm.model, count=2):
        mj = dynamics.mujoco_terms(arm, data, q, v, ids)
        fd = dynamics.finite_difference_terms(arm, data, q, v, ids, rotor_armature_kgm2=rotor)
        assert set(mj) == set(fd) == {"M", "bias", *(f"{k}_{s}" for k in ("jac", "jdot_qdot") for s in ids)}
        for key in mj:
            tol = dynamics.FD_TOL[key.rsplit("_", 1)[0] if key.startswith(("jac_", "jdot_qdot_")) else key]
            assert np.max(np.abs(mj[key] - fd[key])) <= tol, key


def test_hand_load_sits_at_the_hand():
    # The independent M check found the load 0.5 m beyond the hand; M_44 = I_rod + k^2 I_m + M l^2.
    case = paper_case().replace(load_kg=0.5)
    arm = build_model(case)
    m44 = dynamics.mujoco_terms(arm, mujoco.MjData(arm.model), np.zeros(4), np.zeros(4), {})["M"][3, 3]
    assert m44 == pytest.approx(1.0 * 0.5**2 / 3 + 9 * 1.64e-4 + 0.5 * 0.5**2, abs=1e-9)


def test_pinocchio_agrees_with_mujoco(traces):
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    section = dynamics.run(paper_case(), quick=True, traces=traces)
    pin_checks = [c for c in section.checks if c.name.startswith("dynamics.pin.")]
    assert len(pin_checks) == 9
    for c in pin_checks:
        assert c.passed, (c.name, c.value)
    # The same quantities from Pinocchio built on MuJoCo's compiled tree (the MJCF rows keep the KKT check).
    tree_checks = [c for c in section.checks if c.name.startswith("dynamics.pin_tree.")]
    assert len(tree_checks) == 8
    assert all(c.passed for c in tree_checks), [(c.name, c.value) for c in tree_checks]
    assert any("<include>" in note for note in section.explanation)  # scene.xml includes arm.xml


def test_pinocchio_reads_a_scene_that_includes_its_arm(tmp_path):
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    import pinocchio

    path, inlined = flat_mjcf(mjcf_dir() / "six_link_scene.xml", tmp_path)
    assert inlined
    model = pinocchio.buildModelFromMJCF(str(path))
    assert model.nv == 6 and sum(i.mass for i in model.inertias) == pytest.approx(6 * 0.8, abs=1e-12)
    case = six_link_case().replace(load_kg=0.5)
    arm = build_model(case)
    pa = PinocchioArm(case, arm, rotor_armature_kgm2=dynamics.reflected_armature(case, arm))
    ids = dynamics.sites(case, arm)
    (q, v), = dynamics.random_states(arm.model, count=1)
    mj = dynamics.mujoco_terms(arm, mujoco.MjData(arm.model), q, v, ids)
    pn = pa.terms(q, v)
    for key in mj:
        assert np.max(np.abs(mj[key] - pn[key])) <= dynamics.PIN_TOL, key


def test_free_arm_has_no_eq1_or_contact_sections():
    free = paper_case().replace(braced=False)
    assert eq1.record_regimes(free, quick=True) == {}
    assert "free arm" in eq1.run({}, quick=True).skipped
    assert "free arm" in soft_contact.run({}, quick=True).skipped


def test_check_semantics():
    assert Check("a", "", 1.0, "N", tolerance=2.0).passed is True
    assert Check("a", "", 3.0, "N", tolerance=2.0).passed is False
    assert Check("a", "", float("nan"), "N", tolerance=2.0).passed is False
    assert Check("a", "", 1.0, "-", tolerance=1.0, at_least=True).passed is True
    assert Check("a", "", 1.0, "N").passed is None


def test_dynamics_without_pinocchio_skips_with_a_reason(traces, monkeypatch):
    monkeypatch.setattr(dynamics, "pinocchio_available", lambda: "Pinocchio is not installed (test)")
    section = dynamics.run(paper_case(), quick=True, traces=traces)
    assert "not installed" in section.skipped
    assert not [c for c in section.checks if c.name.startswith(("dynamics.pin.", "dynamics.pin_tree."))]
    assert all(c.passed for c in section.checks)  # the finite-difference checks still run
