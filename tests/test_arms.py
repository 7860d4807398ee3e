"""The shipped industrial arms: ``ur5`` and ``panda``, read from the URDFs
of the installed example-robot-data package. Checked against independent computations: the
joints' dry friction, damping and armature against the published numbers (Gaz et al. 2019's
phi1 / 2 for the Panda, mujoco_menagerie's armature and damping), the locked fingers against
MuJoCo's own kinematics of the unedited URDF, and the initial posture against its targets."""

from __future__ import annotations

import importlib.metadata
import math

import mujoco
import numpy as np
import pytest

from bracemj.core.case import load_case
from bracemj.core.ik import SiteTarget, solve_posture
from bracemj.core.model import build_model
from bracemj.core.urdf import load_urdf_spec
from bracemj.law.build import initial_data

try:
    importlib.metadata.distribution("example-robot-data")
except importlib.metadata.PackageNotFoundError:
    pytest.skip("example-robot-data is not installed: pip install 'bracemj[arms]'", allow_module_level=True)

#: Gaz et al. 2019 (IEEE RA-L 4(4)), the Panda's friction sigmoid amplitudes phi1 [N m]; the
#: symmetric dry friction of their model is phi1 / 2.
GAZ_PHI1_NM = (0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489)
#: mujoco_menagerie's franka_emika_panda/panda.xml: armature [kg m^2], damping [N m s/rad].
PANDA_ARMATURE_KGM2, PANDA_DAMPING_NMS = 0.1, 1.0
#: mujoco_menagerie's universal_robots_ur5e/ur5e.xml armature [kg m^2].
UR5_ARMATURE_KGM2 = 0.1
#: A pose is a handful of rotations of metre-scale vectors: round-off ~1e-16 m; 1e-12 leaves margin.
POSE_TOL = 1e-12
#: The IK's Gauss-Newton finish converges to its 1e-9 m tolerance.
POSTURE_TOL_M = 1e-9
#: Unit vectors from an SVD and from differences of metre-scale positions: a few eps (2.2e-16).
ROUND_OFF = 1e-14


@pytest.mark.parametrize(("name", "dofs"), [("ur5", 6), ("panda", 7)])
def test_arm_builds_with_only_its_listed_joints(name, dofs):
    arm = build_model(load_case(name))
    assert arm.model.nv == arm.model.nq == dofs == arm.model.nu
    assert arm.model.neq == 0


def test_panda_joint_dynamics_are_the_published_values():
    m = build_model(load_case("panda")).model
    np.testing.assert_allclose(m.dof_frictionloss, np.asarray(GAZ_PHI1_NM) / 2.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.dof_armature, PANDA_ARMATURE_KGM2)   # the motors add no rotor inertia
    np.testing.assert_array_equal(m.dof_damping, PANDA_DAMPING_NMS)


def test_ur5_armature_is_menageries():
    m = build_model(load_case("ur5")).model
    np.testing.assert_array_equal(m.dof_armature, UR5_ARMATURE_KGM2)


def test_locked_fingers_sit_where_the_full_urdf_puts_them_at_q0():
    """The fingers' bodies, the hand and every link: the same world pose as MuJoCo's kinematics
    of the unedited 9-dof URDF with the arm at q0 and the fingers at their qpos0."""
    case = load_case("panda")
    arm = build_model(case)
    d = initial_data(case, arm)
    full = load_urdf_spec(case.mjcf_path()).compile()
    df = mujoco.MjData(full)
    for i, j in enumerate(case.joints):
        df.qpos[full.jnt_qposadr[full.joint(j).id]] = d.qpos[arm.qpos_adr[i]]
    mujoco.mj_kinematics(full, df)
    for body in ("panda_leftfinger", "panda_rightfinger", "panda_hand", "panda_link7"):
        np.testing.assert_allclose(d.xpos[arm.model.body(body).id], df.xpos[full.body(body).id], rtol=0, atol=POSE_TOL)
        np.testing.assert_allclose(d.xquat[arm.model.body(body).id], df.xquat[full.body(body).id], rtol=0,
                                   atol=POSE_TOL)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_brace_point_is_on_the_table_and_the_hand_at_its_start(name):
    case = load_case(name)
    arm = build_model(case)
    d = initial_data(case, arm)
    brace, ids = case.braces[0], arm.braces[0]
    body = arm.model.body(brace.body).id
    point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ np.asarray(brace.offset_m)   # offset in the body's frame
    np.testing.assert_allclose(d.site_xpos[ids.site], point, rtol=0, atol=POSE_TOL)
    np.testing.assert_allclose(point, brace.target_m, rtol=0, atol=POSTURE_TOL_M)
    np.testing.assert_allclose(d.site_xpos[arm.hand_site], case.initial_hand_m, rtol=0, atol=POSTURE_TOL_M)


#: The case files' rules (their comments): gears k_j = max(3, ceil((max |g_j| + F_j) / (K I_c))).
STALL_CURRENT_A = 2.0
SMALLEST_GEAR = 3.0
#: Points of the circle at which the gear rule's gravity torques were taken (t = 0 .. T_c).
GEAR_RULE_POINTS = 9
#: f_nd is argmin_f ||g(q0) - J_c^T f|| rounded down to a multiple of this [N].
FORCE_ROUNDING_N = 10.0


#: The URDF's pi/2 (rpy="0.0 1.57079632679 0.0" of the shoulder-lift joint) is 4.9e-12 rad short
#: of pi/2, so at lift 0 the upper arm's end is 0.425 m x that below the lift axis's height.
URDF_HALF_PI = 1.57079632679
UR5_UPPER_ARM_M = 0.425


def test_ur5_table_passes_through_the_upper_arms_end_at_lift_0():
    """MuJoCo's kinematics of the URDF (no bracemj edit but the mesh paths): at pan 0, lift 0 the
    brace point (upper_arm_link's end, on its axis) is the target, at the shoulder-lift axis's
    height, and the table's plane passes through it."""
    case = load_case("ur5")
    brace = case.braces[0]
    m = load_urdf_spec(case.mjcf_path()).compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    body = m.body(brace.body).id
    point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ np.asarray(brace.offset_m)
    rounding_m = UR5_UPPER_ARM_M * abs(math.pi / 2 - URDF_HALF_PI)
    np.testing.assert_allclose(brace.target_m, point, rtol=0, atol=rounding_m + POSE_TOL)
    lift_axis_height_m = d.xanchor[m.joint("shoulder_lift_joint").id][2]
    assert abs(brace.target_m[2] - lift_axis_height_m) <= POSE_TOL
    assert brace.surface.point_m[2] == brace.target_m[2]


def test_ur5_brace_is_determined_its_unmovable_direction_horizontal():
    """Pan and lift turn the brace point about the shoulder S (where their axes meet), so the one
    direction they cannot move it along is (p - S) / |p - S|, horizontal at lift 0: its normal
    component is the posture's own residual height over |p - S| (at most the IK's 1e-9 m over it), within the check's
    bound, and f_n is determined at mu 0.5."""
    from bracemj.core.determinacy import brace_determinacy

    case = load_case("ur5")
    arm = build_model(case)
    d = initial_data(case, arm)
    (det,) = brace_determinacy(case, arm.model, d)
    pan, lift = (arm.model.joint(j).id for j in ("shoulder_pan_joint", "shoulder_lift_joint"))
    # S: the point of the pan axis at the lift anchor's height (the lift axis is horizontal and meets it).
    shoulder = d.xanchor[pan] + (d.xanchor[lift][2] - d.xanchor[pan][2]) * d.xaxis[pan]
    radial = d.site_xpos[arm.braces[0].site] - shoulder
    radial /= np.linalg.norm(radial)
    assert abs(abs(det.unmovable[0] @ radial) - 1.0) <= ROUND_OFF
    assert abs(det.normal_component - abs(radial[2])) <= ROUND_OFF
    assert det.determined and det.band_N == (case.braces[0].force_N, case.braces[0].force_N)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_force_is_the_least_torque_force_rounded_down(name):
    case = load_case(name)
    arm = build_model(case)
    d = initial_data(case, arm)
    jac = np.zeros((3, arm.model.nv))
    mujoco.mj_jacSite(arm.model, d, jac, None, arm.braces[0].site)
    jc, g = jac[2], d.qfrc_bias   # the table's normal is z; at rest qfrc_bias is gravity
    best = float(jc @ g / (jc @ jc))
    assert np.floor(best / FORCE_ROUNDING_N) * FORCE_ROUNDING_N == case.braces[0].force_N


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_gears_follow_the_case_files_rule(name):
    case = load_case(name)
    arm = build_model(case)
    m, d = arm.model, mujoco.MjData(arm.model)
    q = initial_data(case, arm).qpos.copy()
    g_max = np.zeros(m.nv)
    for t in np.linspace(0.0, case.trajectory.period_s, GEAR_RULE_POINTS):
        point = tuple(case.trajectory.points(np.array([t]))[0])
        q = solve_posture(m, targets=[SiteTarget(case.braces[0].site, case.braces[0].target_m),
                                      SiteTarget(case.hand, point)], q0=q, joints=case.joints)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        g_max = np.maximum(g_max, np.abs(d.qfrc_bias))
    friction = np.array([j.frictionloss_Nm for j in case.joint_dynamics])
    torque_per_gear = case.motor(0).motorconst_Nm_per_A * STALL_CURRENT_A
    expected = np.maximum(SMALLEST_GEAR, np.ceil((g_max + friction) / torque_per_gear))
    np.testing.assert_array_equal([case.motor(i).gear for i in range(m.nv)], expected)


# --- the UR5's figures: issue 16's targets on the frictionless table ------------------------------

#: Issue 16's targets on an arm with dry joint friction, frictionless table: Eq. 1's residual at
#: most 1e-3 f_nd, the mean normal force within 2 % of f_nd.
EQ1_RESIDUAL_SHARE = 1e-3
MEAN_FORCE_SHARE = 0.02
UR5_BRACE_SITE = "upper_arm_link@(0, 0, 0.425)"


def test_ur5_frictionless_meets_the_issues_targets():
    from bracemj.engine.simulate import simulate

    case = load_case("ur5")
    case = case.replace_brace(0, friction=0.0)
    (b,) = simulate(case).summary.braces
    assert b.eq1_residual_max_N <= EQ1_RESIDUAL_SHARE * b.force_N
    assert abs(b.normal_force_mean_after_3s_N - b.force_N) <= MEAN_FORCE_SHARE * b.force_N
    assert b.contact_lost_s == 0.0


def test_ur5_on_its_table_holds_eq1_to_the_contacts_softness():
    """mu 0.5, as shipped: the brace is determinate, so Eq. 1 with the contact's rows predicts f_n
    to the soft contact's bound for a sticking brace (validate's SOFT_FRACTION_TOL of f_nd; the
    lift-0.9 pose, indeterminate, was 0.77 f_nd off), and the brace never lifts off."""
    from bracemj.engine.simulate import simulate
    from bracemj.validate.eq1 import SOFT_FRACTION_TOL

    s = simulate(load_case("ur5")).summary
    (b,) = s.braces
    assert b.normal_force_determined is True
    assert b.eq1_residual_max_N <= SOFT_FRACTION_TOL * b.force_N
    assert b.contact_lost_s == 0.0


# --- validate on the UR5 and the Panda (validate --quick passes) -------------------------------


@pytest.fixture(scope="module")
def ur5_validation():
    from bracemj.validate import suite

    case = load_case("ur5")
    sections, _ = suite.run_all(case, quick=True)
    return case, {c.name: c for s in sections for c in s.checks}


def test_ur5_validate_quick_passes(ur5_validation):
    _, checks = ur5_validation
    assert [n for n, c in checks.items() if c.passed is False] == []


def test_ur5_sticking_regime_has_rank_2_contact_rows_and_is_reported(ur5_validation):
    """The brace is the upper arm's elbow housing: pan and lift alone move its contact point, so of
    the contact's three rows (normal, two tangents) the arm moves two and A_2 = B_2 J_2^T has rank
    2: the form with tangent rows does not apply. Under validate's normal-only law at mu 0.5 the
    brace reaches the cone (the normal law's tangential task slides it), so the sticking regime's
    checks are reported, not decided."""
    from bracemj.validate import eq1

    _, checks = ur5_validation
    site = UR5_BRACE_SITE
    assert checks["eq1.sticking.tangential.rank_min"].value == 2.0
    assert f"eq1.sticking.tangential.{site}.max_fraction" not in checks
    assert checks[f"eq1.sticking.{site}.cone_ratio_max"].value > eq1.STICK_RATIO_TOL
    assert checks[f"eq1.sticking.{site}.cone_ratio_max"].tolerance is None
    assert checks["eq1.sticking.normal_only.identity_N"].passed


def test_ur5_sliding_bound_is_on_the_contact_point_form(ur5_validation):
    """The slip barely turns (MuJoCo's friction within a few 1e-4 rad of minus the slip), so the
    part of the contact-point residual from its direction is below the bound and the Coulomb form
    at the contact point carries it, as the soft-cone form does."""
    from bracemj.validate import eq1

    case, checks = ur5_validation
    site = UR5_BRACE_SITE
    assert checks["eq1.sliding.contact_point_jt.direction_N"].value <= eq1.SOFT_FRACTION_TOL * case.braces[0].force_N
    for form in ("contact_point_jt", "soft_cone_jt"):
        check = checks[f"eq1.sliding.{form}.{site}.max_fraction"]
        assert check.tolerance == eq1.SOFT_FRACTION_TOL and check.passed
        assert checks[f"eq1.sliding.{form}.identity_N"].passed


def test_ur5_has_no_step_part_and_its_timestep_checks_are_reported(ur5_validation):
    """No joint damping: M + hD = M, so the two rigid predictions coincide and the time-step
    checks (first order in h of the h D term) have nothing to decide."""
    _, checks = ur5_validation
    for name in ("soft.timestep.monotone_ratio", "soft.timestep.slope_error"):
        assert checks[name].tolerance is None



def test_panda_validate_quick_passes_with_the_solver_converged():
    """The Panda's rebuilt contact forces, (A + R)^-1 (a_ref - J qacc_smooth), equal MuJoCo's to the
    1e-9 N bound once the solver runs to convergence (validate sets opt.tolerance = 0; at MuJoCo's
    default 1e-8 they were 8e-4 N off), and every other check passes."""
    from bracemj.validate import suite
    from bracemj.validate.trace import build_validation_arm

    case = load_case("panda")
    assert build_validation_arm(case).model.opt.tolerance == 0.0
    sections, _ = suite.run_all(case, quick=True)
    checks = {c.name: c for s in sections for c in s.checks}
    assert [n for n, c in checks.items() if c.passed is False] == []
    assert any(n.startswith("soft.reconstruction.") for n in checks)
