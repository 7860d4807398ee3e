"""The controller of Eqs. 16-19 and 23-25 against a direct NumPy implementation of the paper's
equations, written here from ``docs``/the paper alone (no bracemj formula is reused):

    J_c = [n_i^T J_i],  B = J_c M^-1,  a = B (h + g + D qdot) - [n_i^T Jdot_i qdot + rdot_i^T H_i rdot_i],
    A = B J_c^T - B J_t^T K,  tau = B^+ (a - A f_nd) + (I - B^+ B) l,   v = K_v tau,

with M dense (``mj_fullM``), B by ``np.linalg.solve``, B^+ = ``np.linalg.pinv(B)``, Jdot qdot by
central differences of ``mj_jacSite`` along qdot, H from the surface's closed form, and l the
hand's PD along the arm's plane (y, z) plus each brace's PD along its in-plane tangent.

Cases: (a) the paper's arm with its elbow on the table (p = 1), (b) the six-link arm with its
elbow and wrist on the table (p = 2), (c) the paper's arm with its elbow on a cylinder and (d) on
a sphere (p = 1, curvature term on), (e) the six-link arm sliding (Eq. 19's K on). All of them
run the compiled law (:func:`bracemj.engine.kernels_step.control_step`).
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
import pytest

from bracemj.core.case import Brace, Case, Trajectory, paper_case
from bracemj.core.model import build_model
from bracemj.core.surfaces import Cylinder, Plane, Sphere
from bracemj.engine.loop import ClosedLoop
from bracemj.errors import ControllabilityLost
from bracemj.law.controller import eq1_normal_force, rank

# Central differences of J along qdot with step EPS [s]: the truncation error is
# EPS^2/6 |d^3 r/ds^3| ~ EPS^2/6 L |qdot|^3 ~ 1e-10 * (2 m * 8 rad^3/s^3)/6 ~ 3e-10 m/s^2, the
# round-off 1e-16 |J qdot| / EPS ~ 1e-16 * 4 m/s / 1e-5 s ~ 4e-11 m/s^2 (EPS near the optimum
# (3 eps_mach)^(1/3) ~ 1e-5). Against |Jdot qdot| ~ L |qdot|^2 ~ 1-10 m/s^2 that is <= 1e-9 relative,
# and the solves (LDL^T of M vs LU and the SVD of B, cond(M) cond(B) < 1e5 here) add < 1e-11: so
# 1e-8 relative on tau holds with an order of magnitude to spare.
EPS = 1e-5
TORQUE_RTOL = 1e-8
# Random states: joint offsets from the initial posture [rad], joint speeds [rad/s], time [s].
DQ_RAD, QDOT_RAD_PER_S, T_MAX_S = 0.3, 2.0, 10.0
N_STATES = 5

X_AXIS = np.array([1.0, 0.0, 0.0])          # the arms' joint axis: normal of their plane
PLANE_AXES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])   # the directions they move in (y, z)
#: The controller's sliding coefficient K of Eq. 13 in the sliding case [-].
SLIDING_K = 0.3
TABLE = Plane(point_m=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))


def six_link_case(**changes) -> Case:
    """The six-link arm, elbow (30 N) and wrist (15 N) on the table z = 0."""
    case = Case(
        name="six-link-test", mjcf="bracemj:six_link_scene.xml", hand="hand",
        joints=("j1", "j2", "j3", "j4", "j5", "j6"), duration_s=1.0,
        trajectory=Trajectory(center_m=(0.0, 1.55, 0.3), radius_m=0.1),
        braces=(Brace("elbow", TABLE, 30.0, (0.0, 0.6, 0.0)), Brace("wrist", TABLE, 15.0, (0.0, 1.3, 0.0))),
        q0_rad=(1.2, -2.4, 2.4, -2.4, 1.8, -1.0),
    )
    return case.replace(**changes) if changes else case


def drum_case() -> Case:
    """The paper's arm with its elbow on a horizontal cylinder of radius 0.25 m along x."""
    drum = Cylinder(point_m=(0.0, 0.4, -0.25), axis=(1.0, 0.0, 0.0), radius_m=0.25)
    return paper_case().replace_brace(0, surface=drum, target_m=(0.0, 0.4, 0.0))


def ball_case() -> Case:
    """The paper's arm with its elbow on a sphere of radius 0.3 m centred below its target."""
    ball = Sphere(center_m=(0.0, 0.4, -0.3), radius_m=0.3)
    return paper_case().replace_brace(0, surface=ball, target_m=(0.0, 0.4, 0.0))


CASES = {
    "paper": paper_case,
    "six-link": six_link_case,
    "drum": drum_case,
    "ball": ball_case,
    # Eq. 19's sliding term on: K = 0.3 on both braces of the six-link arm.
    "six-link-sliding": lambda: six_link_case().replace(
        braces=tuple(dataclasses.replace(b, controller_friction=SLIDING_K) for b in six_link_case().braces)),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def loop(request) -> ClosedLoop:
    case = CASES[request.param]()
    return ClosedLoop(build_model(case), case)


# --- the reference implementation -------------------------------------------------------------


def _radial(surface, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d = r - c (sphere) or its part normal to the axis a (cylinder), and the projector removed (a a^T or 0)."""
    if isinstance(surface, Sphere):
        return r - surface.center_m, np.zeros((3, 3))
    a = np.asarray(surface.axis)
    d = r - surface.point_m
    return d - (d @ a) * a, np.outer(a, a)


def _normal(surface, r: np.ndarray) -> np.ndarray:
    """grad C / |grad C| of a plane, cylinder or sphere, from their definitions."""
    if isinstance(surface, Plane):
        return np.asarray(surface.normal)
    d, _ = _radial(surface, r)
    return d / np.linalg.norm(d)


def _curvature(surface, r: np.ndarray, rdot: np.ndarray) -> float:
    """rdot^T H rdot with H = grad^2 C / |grad C|: 0 on a plane, (I - a a^T - n n^T)/|d| on a
    cylinder, (I - n n^T)/|r - c| on a sphere."""
    if isinstance(surface, Plane):
        return 0.0
    d, along_axis = _radial(surface, r)
    n = d / np.linalg.norm(d)
    hess = (np.eye(3) - along_axis - np.outer(n, n)) / np.linalg.norm(d)
    return float(rdot @ hess @ rdot)


def _jac(model, data, q, site) -> np.ndarray:
    d = copy.copy(data)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    mujoco.mj_comPos(model, d)
    jac = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, d, jac, None, site)
    return jac


def _site(model, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)


def reference(case: Case, model, data) -> dict[str, np.ndarray]:
    """Eqs. 16-19, 23-25 at the state in ``data`` (forwarded), straight from the equations."""
    nv = model.nv
    q, qdot, t = data.qpos.copy(), data.qvel.copy(), float(data.time)
    mass = np.zeros((nv, nv))
    mujoco.mj_fullM(model, data, mass)
    bias = data.qfrc_bias - data.qfrc_passive                    # h + g + D qdot
    # l: the hand's PD along y, z (Eq. 24, circle of Eqs. 26-27: u = y, v = z) ...
    tr = case.trajectory
    w = 2.0 * np.pi / tr.period_s
    r_d = np.asarray(tr.center_m) + tr.radius_m * np.array([0.0, np.cos(w * t), np.sin(w * t)])
    rdot_d = tr.radius_m * w * np.array([0.0, -np.sin(w * t), np.cos(w * t)])
    j_hand = _jac(model, data, q, _site(model, case.hand))
    r_hand = data.site_xpos[_site(model, case.hand)]
    e = tr.kp_N_per_m * PLANE_AXES @ (r_d - r_hand) + tr.kd_Ns_per_m * PLANE_AXES @ (rdot_d - j_hand @ qdot)
    l = (PLANE_AXES @ j_hand).T @ e
    rows_c, rows_t, curv, k_slide = [], [], [], []
    for b in case.braces:
        site = _site(model, b.site)
        r = data.site_xpos[site].copy()
        jac = _jac(model, data, q, site)
        rdot = jac @ qdot
        n = _normal(b.surface, r)
        # ... plus each brace's PD along its tangent in the arm's plane, t = n x x (the free
        # arm keeps it: the same l, Eq. 24, without the force law) ...
        tan = np.cross(n, X_AXIS)
        tan /= np.linalg.norm(tan)
        l += (tan @ jac) * (b.kp_N_per_m * tan @ (np.asarray(b.target_m) - r) - b.kd_Ns_per_m * tan @ rdot)
        if not case.braced:
            continue
        # ... and, braced, its constraint row, Jdot qdot and curvature term.
        jdot = (_jac(model, data, q + EPS * qdot, site) - _jac(model, data, q - EPS * qdot, site)) / (2 * EPS)
        jdot_qdot = jdot @ qdot
        rows_c.append(n @ jac)
        curv.append(n @ jdot_qdot + _curvature(b.surface, r, rdot))
        slip = rdot - (rdot @ n) * n            # Eq. 6 on the tangent plane; K off while sticking
        speed = np.linalg.norm(slip)
        rows_t.append((slip / speed if speed > b.stick_speed_m_per_s else 0.0 * slip) @ jac)
        k_slide.append(b.controller_friction)
    motor = case.motor(0)
    out = {"l": l, "voltage_gain": motor.resistance_ohm / (motor.gear * motor.motorconst_Nm_per_A)}
    if not rows_c:
        out["tau"] = l
        return out
    j_c, j_t = np.array(rows_c), np.array(rows_t)
    b_mat = np.linalg.solve(mass, j_c.T).T                       # J_c M^-1 (M symmetric)
    a = b_mat @ bias - np.array(curv)
    big_a = b_mat @ j_c.T - b_mat @ j_t.T @ np.diag(k_slide)
    f_nd = np.array([b.force_N for b in case.braces])
    b_plus = np.linalg.pinv(b_mat)
    tau = b_plus @ (a - big_a @ f_nd) + (np.eye(nv) - b_plus @ b_mat) @ l
    out.update(tau=tau, B=b_mat, a=a, A=big_a, M_c=b_mat @ j_c.T, f_nd=f_nd)
    return out


def _random_state(loop: ClosedLoop, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    loop.reset()
    q0 = loop.data.qpos.copy()
    return (q0 + rng.uniform(-DQ_RAD, DQ_RAD, q0.shape), rng.uniform(-QDOT_RAD_PER_S, QDOT_RAD_PER_S, q0.shape),
            float(rng.uniform(0.0, T_MAX_S)))


def _command_and_reference(loop: ClosedLoop, q, qdot, t):
    """The loop's command at (q, qdot, t) (``ClosedLoop.step`` evaluates before integrating) and
    the reference at the same state on a separate MjData."""
    model = loop.arm.model
    ref_data = mujoco.MjData(model)
    for d in (loop.data, ref_data):
        d.qpos[:], d.qvel[:], d.time = q, qdot, t
    mujoco.mj_forward(model, ref_data)
    cmd = loop.step()
    return cmd, reference(loop.case, model, ref_data)


def _rel(x, y) -> float:
    return float(np.linalg.norm(x - y) / np.linalg.norm(y))


# --- tests ---------------------------------------------------------------------------------------


def test_torque_equals_direct_implementation_of_eq23(loop):
    rng = np.random.default_rng(23)
    for _ in range(N_STATES):
        cmd, ref = _command_and_reference(loop, *_random_state(loop, rng))
        assert _rel(cmd.torque_Nm[0], ref["tau"]) <= TORQUE_RTOL
        np.testing.assert_allclose(cmd.B[0], ref["B"], rtol=TORQUE_RTOL, atol=TORQUE_RTOL * np.abs(ref["B"]).max())
        assert _rel(cmd.a[0], ref["a"]) <= TORQUE_RTOL
        assert _rel(cmd.A[0], ref["A"]) <= TORQUE_RTOL
        # Eq. 25 with K_v = R / (k K) (1 V/(N m) for the paper's motor)
        np.testing.assert_allclose(cmd.voltage_V[0], ref["voltage_gain"] * cmd.torque_Nm[0], rtol=1e-15)
        assert int(cmd.rank_B[0]) == len(loop.case.braces)


def test_sliding_term_is_exercised():
    """The random states of the sliding case do slide, so Eq. 19's B J_t^T K is part of A there."""
    case = CASES["six-link-sliding"]()
    loop = ClosedLoop(build_model(case), case)
    rng = np.random.default_rng(23)
    for _ in range(N_STATES):
        _, ref = _command_and_reference(loop, *_random_state(loop, rng))
        assert np.abs(ref["A"] - ref["M_c"]).max() > 1e-2 * np.abs(ref["M_c"]).max()


def test_eq1_prediction_equals_direct_solve(loop):
    """Eq. 1, A f_n = a - B tau, solved for f_n from an arbitrary applied torque; at the
    commanded torque it returns f_nd (that is what Eq. 23 is built for)."""
    rng = np.random.default_rng(1)
    cmd, ref = _command_and_reference(loop, *_random_state(loop, rng))
    applied = cmd.torque_Nm[0] + rng.normal(0.0, 5.0, cmd.torque_Nm.shape[1])    # [N m]
    f_direct = np.linalg.solve(ref["A"], ref["a"] - ref["B"] @ applied)
    f = eq1_normal_force(cmd, applied_torque_Nm=applied[None])[0]
    assert _rel(f, f_direct) <= TORQUE_RTOL
    f_cmd = eq1_normal_force(cmd, applied_torque_Nm=cmd.torque_Nm)[0]
    np.testing.assert_allclose(f_cmd, ref["f_nd"], rtol=TORQUE_RTOL)


def test_null_space_input_does_not_change_the_force():
    """Doubling the task gains changes l, hence tau, but not B tau (so not f_n)."""
    base = six_link_case()
    stiff = base.replace_trajectory(kp_N_per_m=600.0, kd_Ns_per_m=200.0)
    taus, b = [], None
    for case in (base, stiff):
        loop = ClosedLoop(build_model(case), case)
        cmd, ref = _command_and_reference(loop, *_random_state(loop, np.random.default_rng(7)))
        taus.append(cmd.torque_Nm[0])
        b = ref["B"]
    assert _rel(taus[0], taus[1]) > 1e-3
    assert _rel(b @ taus[1], b @ taus[0]) <= TORQUE_RTOL


def test_free_arm_torque_is_the_task_force():
    """Without braces the law is tau = l (Eq. 24 alone)."""
    case = paper_case().replace(braced=False)
    loop = ClosedLoop(build_model(case), case)
    rng = np.random.default_rng(3)
    for _ in range(N_STATES):
        cmd, ref = _command_and_reference(loop, *_random_state(loop, rng))
        assert _rel(cmd.torque_Nm[0], ref["l"]) <= TORQUE_RTOL
        assert cmd.B.shape[1] == 0


# --- rank(B) < p ----------------------------------------------------------------------------------


def test_rank_of_constructed_jc():
    """rank(B) = rank(J_c): two independent rows, a row that is twice another, and one that is
    dependent up to 1e-9 relative (below RANK_RTOL's 1e-6) are told apart; a single normal row
    that vanishes against its site's Jacobian (the site cannot move along the normal) has rank 0."""
    rng = np.random.default_rng(0)
    b1, b2 = rng.normal(size=6), rng.normal(size=6)
    jcs = np.stack([np.stack([b1, b2]), np.stack([b1, 2.0 * b1]), np.stack([b1, b1 + 1e-9 * b2])])
    site_jac = np.broadcast_to(np.stack([b1, b2, b1 + b2]), (3, 2, 3, 6))
    np.testing.assert_array_equal(rank(jcs, site_jac), [2, 1, 1])
    single = np.stack([b1[None], 1e-12 * b1[None]])
    np.testing.assert_array_equal(rank(single, site_jac[:2, :1]), [1, 0])


@pytest.mark.parametrize("fold_offset_rad", [0.0, 1e-9])
def test_dependent_braces_raise_controllability_lost(fold_offset_rad):
    """Fold the six-link arm so the wrist lies on the elbow's joint axis with link 3 vertical:
    then d(z_wrist)/dq3 = d(z_wrist)/dq4 = 0 and both braces' rows of J_c are the elbow's, so
    rank(B) = 1 < p = 2 and the loop refuses to step: exactly folded (B B^T singular) and
    folded to 1e-9 rad (rows dependent to ~1e-9, below RANK_RTOL)."""
    case = six_link_case()
    loop = ClosedLoop(build_model(case), case)
    m, d = loop.arm.model, loop.data
    q1, q2 = 1.2, -2.4
    d.qpos[:] = [q1, q2, np.pi / 2 - (q1 + q2), np.pi - fold_offset_rad, 0.3, -0.5]
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[_site(m, "wrist")], d.site_xpos[_site(m, "elbow")], atol=1e-9)
    with pytest.raises(ControllabilityLost, match=r"rank\(B\) = 1 < p = 2") as err:
        loop.step()
    assert err.value.rank == 1 and err.value.time_s == 0.0


def test_a_brace_with_no_normal_motion_raises_controllability_lost():
    """p = 1: links 1 and 2 of the paper's arm upright put the elbow and joint 2 on the z axis,
    so no joint moves the elbow along the table's normal: J_c = 0, rank(B) = 0 < 1."""
    case = paper_case()
    loop = ClosedLoop(build_model(case), case)
    d = loop.data
    d.qpos[:] = [np.pi / 2, 0.0, -np.pi / 2, 0.0]
    d.qvel[:] = 0.0
    with pytest.raises(ControllabilityLost, match=r"rank\(B\) = 0 < p = 1"):
        loop.step()


def test_bandwidth_gains_follow_the_task_space_inertia():
    """bandwidth_Hz f, damping_ratio zeta: K_p = L w^2, K_d = 2 zeta L w with L the mean eigenvalue of
    (W J M^-1 J^T W^T)^-1 at q0, by a dense NumPy computation (mj_fullM, mj_jacSite, np.linalg.inv)."""
    from bracemj.core.model import site_plane_normal, task_axes
    from bracemj.law.build import initial_data, make_controller

    f_hz, zeta = 2.0, 0.7
    case = paper_case().replace_trajectory(bandwidth_Hz=f_hz, damping_ratio=zeta)
    case = case.replace_brace(0, bandwidth_Hz=f_hz, damping_ratio=zeta)
    arm = build_model(case)
    ctrl = make_controller([case], [arm])
    m = arm.model
    d = initial_data(case, arm)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    omega = 2.0 * np.pi * f_hz
    brace_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, case.braces[0].site)
    hand_rows = task_axes(site_plane_normal(m, d, arm.hand_site))
    brace_rows = np.array([[0.0, 1.0, 0.0]])   # the table's tangent in the arm's y-z plane
    for task, site, rows in ((ctrl.tasks[0], arm.hand_site, hand_rows), (ctrl.tasks[1], brace_site, brace_rows)):
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jac, None, site)
        wj = rows @ jac
        lam = np.trace(np.linalg.inv(wj @ np.linalg.inv(mass) @ wj.T)) / rows.shape[0]
        np.testing.assert_allclose(task.kp_N_per_m, [lam * omega ** 2], rtol=1e-10)
        np.testing.assert_allclose(task.kd_Ns_per_m, [2.0 * zeta * lam * omega], rtol=1e-10)


def test_bandwidth_gains_refuse_a_row_no_joint_moves():
    """The paper's arm moves in the y-z plane: along x its hand has no mobility (W J M^-1 J^T W^T = 0
    to round-off), so no K_p = Λ ω² exists there; the y row beside it has one."""
    from bracemj.errors import ModelError
    from bracemj.law.build import initial_data
    from bracemj.law.gains import task_inertia

    case = paper_case()
    arm = build_model(case)
    d = initial_data(case, arm)
    assert task_inertia(arm.model, d, site=arm.hand_site, rows=np.array([[0.0, 1.0, 0.0]])) > 0.0
    with pytest.raises(ModelError, match="no joint moves it along a direction of its task rows"):
        task_inertia(arm.model, d, site=arm.hand_site, rows=np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
