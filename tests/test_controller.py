"""The controller's inputs (Jacobians, Jdot qdot) against finite differences, the fast
single-run path against the batched form, and the algebra of Eqs. 23-24."""

import copy

import mujoco
import numpy as np
import pytest

from bracemj import Scenario
from bracemj.controller import ControlParams, control_law, products_from_arrays, torque
from bracemj.loop import ClosedLoop
from bracemj.mjcompat import full_mass_matrix, site_jacobian, site_jacobian_dot
from bracemj.model import build_model

# Central differences with step EPS: truncation ~ EPS^2/6 |d^3 x/dq^3| (<= 1 m here) and
# round-off ~ 1e-16 m / EPS, so errors stay below 1e-9 for EPS = 1e-6.
EPS = 1e-6
FD_TOL = 1e-9
# Different but backward-stable solves of M x = y (MuJoCo's LDL^T vs LAPACK's LU) agree to
# cond(M) * 1e-16; cond(M) < 1e4 here.
SOLVE_RTOL = 1e-11


def _state(seed: int, braced: bool = True):
    s = Scenario(braced=braced, load_kg=0.4, duration_s=1.0)
    arm = build_model(s)
    loop = ClosedLoop(arm, s)
    for _ in range(50 + 37 * seed):  # a moving, braced state
        loop.step()
    return arm, loop


def _site_pos(m, d, q, site):
    d2 = copy.copy(d)
    d2.qpos[:] = q
    mujoco.mj_kinematics(m, d2)
    return d2.site_xpos[site].copy()


def _jac(m, d, q, site):
    d2 = copy.copy(d)
    d2.qpos[:] = q
    mujoco.mj_kinematics(m, d2)
    mujoco.mj_comPos(m, d2)
    out = np.zeros((3, m.nv))
    site_jacobian(m, d2, out, site)
    return out


@pytest.mark.parametrize("seed", range(3))
def test_site_jacobians_match_finite_differences(seed):
    arm, loop = _state(seed)
    m, d = arm.model, loop.data
    q = d.qpos.copy()
    for site in (arm.elbow_site, arm.hand_site):
        fd = np.zeros((3, m.nv))
        for j in range(m.nv):
            dq = np.zeros(m.nv)
            dq[j] = EPS
            fd[:, j] = (_site_pos(m, d, q + dq, site) - _site_pos(m, d, q - dq, site)) / (2 * EPS)
        np.testing.assert_allclose(_jac(m, d, q, site), fd, atol=FD_TOL)


@pytest.mark.parametrize("seed", range(3))
def test_jacobian_derivative_matches_finite_differences(seed):
    arm, loop = _state(seed)
    m, d = arm.model, loop.data
    q, qd = d.qpos.copy(), d.qvel.copy()
    mujoco.mj_forward(m, d)
    jdot = np.zeros((3, m.nv))
    site_jacobian_dot(m, d, jdot, arm.elbow_site)
    # dJ/dt = sum_j dJ/dq_j qdot_j: a directional difference along qdot
    fd = (_jac(m, d, q + EPS * qd, arm.elbow_site) - _jac(m, d, q - EPS * qd, arm.elbow_site)) / (2 * EPS)
    np.testing.assert_allclose(jdot, fd, atol=FD_TOL * max(1.0, np.abs(qd).max()))


def _batched_command(arm, d, params, target):
    """The command from full arrays (the batched path), at the state in d."""
    m = arm.model
    mujoco.mj_forward(m, d)
    mass = full_mass_matrix(m, d, np.zeros((m.nv, m.nv)))
    je, jh, jed = (np.zeros((3, m.nv)) for _ in range(3))
    site_jacobian(m, d, je, arm.elbow_site)
    site_jacobian(m, d, jh, arm.hand_site)
    site_jacobian_dot(m, d, jed, arm.elbow_site)
    b = np.linalg.solve(mass, je[2])  # M symmetric: (J_c M^-1)^T = M^-1 J_c^T
    p = products_from_arrays(
        b=b[None], jac_elbow=je[None], jac_hand=jh[None], jacdot_elbow=jed[None],
        bias_minus_passive=(d.qfrc_bias - d.qfrc_passive)[None], qvel=d.qvel[None],
    )
    e, h = d.site_xpos[arm.elbow_site], d.site_xpos[arm.hand_site]
    cmd = control_law(p, elbow_y=e[1:2], hand_y=h[1:2], hand_z=h[2:3], target=target, params=params)
    return cmd, torque(cmd, b=b[None], jac_elbow=je[None], jac_hand=jh[None])[0], b


@pytest.mark.parametrize("braced", [True, False])
def test_fast_path_equals_batched_path(braced):
    arm, loop = _state(1, braced=braced)
    d_copy = copy.copy(loop.data)
    target = loop.circle.at(float(d_copy.time))
    cmd_b, tau_b, _ = _batched_command(arm, d_copy, loop.params, target)
    cmd = loop.step()
    fields = ("s", "e_elbow", "e_hand_y", "e_hand_z", "A", "a") if braced else ("e_elbow", "e_hand_y", "e_hand_z")
    for name in fields:
        np.testing.assert_allclose(getattr(cmd, name), getattr(cmd_b, name)[0], rtol=SOLVE_RTOL, err_msg=name)
    np.testing.assert_allclose(loop.torque_Nm, tau_b, rtol=SOLVE_RTOL, atol=1e-12)


def test_force_law_and_null_space():
    """B tau = a - A f_nd (Eq. 1 at the command), and the null-space input l cannot change it."""
    arm, loop = _state(2)
    d = copy.copy(loop.data)
    target = loop.circle.at(float(d.time))
    cmd, tau, b = _batched_command(arm, d, loop.params, target)
    f_nd = loop.params.force_N
    np.testing.assert_allclose(b @ tau, cmd.a[0] - cmd.A[0] * f_nd, rtol=1e-12)
    # Doubling every gain changes l but not B tau.
    params2 = ControlParams(**{**loop.params.__dict__, "kp_hand_N_per_m": 600.0, "kp_elbow_N_per_m": 300.0})
    _, tau2, _ = _batched_command(arm, copy.copy(loop.data), params2, target)
    assert not np.allclose(tau, tau2)
    np.testing.assert_allclose(b @ tau2, b @ tau, rtol=1e-12)


def test_free_arm_torque_is_l():
    arm, loop = _state(0, braced=False)
    d = copy.copy(loop.data)
    target = loop.circle.at(float(d.time))
    cmd, tau, _ = _batched_command(arm, d, loop.params, target)
    m = arm.model
    je, jh = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    site_jacobian(m, d, je, arm.elbow_site)
    site_jacobian(m, d, jh, arm.hand_site)
    l_expected = je[1] * cmd.e_elbow[0] + jh[1] * cmd.e_hand_y[0] + jh[2] * cmd.e_hand_z[0]
    np.testing.assert_allclose(tau, l_expected, rtol=1e-12)
    assert np.all(cmd.s == 0.0)
