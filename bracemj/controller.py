"""The paper's controller, Eqs. 23-25, as a pure computation.

State in, coefficients and diagnostics out; it never touches MjData. Every dynamic quantity
comes from MuJoCo (see :mod:`bracemj.simulate` and :func:`products_from_arrays`):

- B = J_c M^-1 with M from MuJoCo's factorization (rotor inertia k^2 I_m included),
- h + g + D qdot = qfrc_bias - qfrc_passive (joint damping D and reflected reducer friction),
- J_c = dz_2/dq, the elbow's vertical Jacobian row (||dC/dr|| = 1 for C = z_2),
- qdot^T (d^2 C / dq^2) qdot = Jdot_c qdot from ``mj_jacDot``.

Because B is 1 x 4, B^+ = B^T / (B B^T) and the command collapses to four coefficients on
four row vectors:

.. math::
    \\tau = B^+(a - A f_{nd}) + (I - B^+ B)\\,l
         = s\\,B^T + e_2\\,\\tilde j_{2y}^T + e_{4y}\\,j_{4y}^T + e_{4z}\\,j_{4z}^T,
    \\qquad s = \\frac{a - A f_{nd} - B l}{B B^T},

with the null-space input of Eq. 24, :math:`l = \\tilde j_{2y}^T e_2 + J_4^T e_4`,
:math:`e_2 = K_{p2y}(y_{d2} - y_2) - K_{d2y} \\dot y_2` and
:math:`e_4 = K_{p4}(r_{d4} - r_4) + K_{d4}(\\dot r_{d4} - \\dot r_4)`. The voltage is
Eq. 25, :math:`v = K_v \\tau`. For the free arm, :math:`\\tau = l`.

The functions use only arithmetic on their arguments, so the same code serves one run
(Python floats) and a batch of runs (numpy arrays of shape (n,)).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from bracemj.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class ControlParams:
    """Gains and set-points of Eqs. 23-25.

    Attributes:
        braced: Use the force law (True) or tau = l (False).
        force_N: f_nd [N].
        brace_y_m: y_d2 [m] (constant, so ydot_d2 = 0).
        kp_hand_N_per_m: K_p4 [N/m].
        kd_hand_Ns_per_m: K_d4 [N s/m].
        kp_elbow_N_per_m: K_p2y [N/m].
        kd_elbow_Ns_per_m: K_d2y [N s/m].
        friction_K: K of Eq. 13 [-]; 0 drops the sliding-friction term from A.
    """

    braced: bool
    force_N: float
    brace_y_m: float
    kp_hand_N_per_m: float
    kd_hand_Ns_per_m: float
    kp_elbow_N_per_m: float
    kd_elbow_Ns_per_m: float
    friction_K: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ControlParams:
        """The controller settings of a scenario."""
        return cls(
            braced=scenario.braced,
            force_N=scenario.force_N,
            brace_y_m=scenario.brace_y_m,
            kp_hand_N_per_m=scenario.kp_hand_N_per_m,
            kd_hand_Ns_per_m=scenario.kd_hand_Ns_per_m,
            kp_elbow_N_per_m=scenario.kp_elbow_N_per_m,
            kd_elbow_Ns_per_m=scenario.kd_elbow_Ns_per_m,
            friction_K=scenario.controller_friction,
        )


class Products(NamedTuple):
    """Inner products at one state (floats, or arrays over a batch).

    Attributes:
        b_f: B (h + g + D qdot) [m/s^2].
        b_b: B B^T [1/(kg^2 m^2)].
        b_ez: B j_2z^T = M_c [1/kg].
        b_ey: B j_2y^T [1/kg].
        b_hy: B j_4y^T [1/kg].
        b_hz: B j_4z^T [1/kg].
        jdot_qdot: Jdot_c qdot = qdot^T (d^2 C/dq^2) qdot [m/s^2].
        elbow_vy: ydot_2 [m/s].
        elbow_vz: zdot_2 [m/s].
        hand_vy: ydot_4 [m/s].
        hand_vz: zdot_4 [m/s].
    """

    b_f: float
    b_b: float
    b_ez: float
    b_ey: float
    b_hy: float
    b_hz: float
    jdot_qdot: float
    elbow_vy: float
    elbow_vz: float
    hand_vy: float
    hand_vz: float


class Command(NamedTuple):
    """Output of :func:`control_law`.

    Attributes:
        s: Coefficient of B^T [N kg m^2] (B is in 1/(kg m), so s B^T is in N m); 0 for the
            free arm.
        e_elbow: e_2, coefficient of j_2y^T [N].
        e_hand_y: e_4y, coefficient of j_4y^T [N].
        e_hand_z: e_4z, coefficient of j_4z^T [N].
        A: A of Eq. 19 [1/kg] (nan for the free arm).
        a: a of Eq. 17 [m/s^2] (nan for the free arm).
    """

    s: float
    e_elbow: float
    e_hand_y: float
    e_hand_z: float
    A: float
    a: float


def control_law(
    p: Products,
    *,
    elbow_y: float,
    hand_y: float,
    hand_z: float,
    target: tuple[float, float, float, float],
    params: ControlParams,
) -> Command:
    """Eqs. 23-24 in coefficient form (see the module docstring).

    Args:
        p: Inner products at the current state.
        elbow_y: y_2 [m].
        hand_y: y_4 [m].
        hand_z: z_4 [m].
        target: (y_d4, z_d4, ydot_d4, zdot_d4) [m, m, m/s, m/s].
        params: Gains and set-points.

    Returns:
        The coefficients of tau on (B^T, j_2y^T, j_4y^T, j_4z^T) and A, a.
    """
    yd, zd, vyd, vzd = target
    e2 = params.kp_elbow_N_per_m * (params.brace_y_m - elbow_y) - params.kd_elbow_Ns_per_m * p.elbow_vy
    ehy = params.kp_hand_N_per_m * (yd - hand_y) + params.kd_hand_Ns_per_m * (vyd - p.hand_vy)
    ehz = params.kp_hand_N_per_m * (zd - hand_z) + params.kd_hand_Ns_per_m * (vzd - p.hand_vz)
    if not params.braced:
        nan = float("nan")
        return Command(0.0 * e2, e2, ehy, ehz, nan, nan)
    big_a = p.b_ez - params.friction_K * sliding_b_jt(p) if params.friction_K else p.b_ez
    a = p.b_f - p.jdot_qdot
    b_l = e2 * p.b_ey + ehy * p.b_hy + ehz * p.b_hz
    s = (a - big_a * params.force_N - b_l) / p.b_b
    return Command(s, e2, ehy, ehz, big_a, a)


def sliding_b_jt(p: Products) -> float:
    """B j_t^T with j_t^T = J_2^T rdot_2 / ||rdot_2|| (Eq. 6) [1/kg]; 0 while the elbow is still.

    Eq. 6 is undefined at zero sliding speed; there the sliding law f_t = K f_n does not apply
    (the contact sticks), so the friction term is dropped.
    """
    speed = np.hypot(p.elbow_vy, p.elbow_vz)
    num = p.elbow_vy * p.b_ey + p.elbow_vz * p.b_ez
    return np.divide(num, speed, out=np.zeros_like(speed, dtype=float), where=speed > 0.0)


def eq1_normal_force(*, a: float, A: float, b_tau: float) -> float:
    """Eq. 1 solved for the normal force from an applied torque: f_n = (a - B tau) / A [N].

    Args:
        a: a of Eq. 17 [m/s^2].
        A: A of Eq. 19 [1/kg].
        b_tau: B tau for the torque actually applied (``qfrc_actuator``) [m/s^2].
    """
    return (a - b_tau) / A


def products_from_arrays(
    *,
    b: np.ndarray,
    jac_elbow: np.ndarray,
    jac_hand: np.ndarray,
    jacdot_elbow: np.ndarray,
    bias_minus_passive: np.ndarray,
    qvel: np.ndarray,
) -> Products:
    """Inner products from full arrays over a leading batch axis.

    Args:
        b: B = j_2z M^-1, shape (n, nv).
        jac_elbow: Elbow translational Jacobian, (n, 3, nv) [m/rad].
        jac_hand: Hand translational Jacobian, (n, 3, nv) [m/rad].
        jacdot_elbow: Its time derivative, (n, 3, nv) [m/(rad s)].
        bias_minus_passive: qfrc_bias - qfrc_passive = h + g + D qdot, (n, nv) [N m].
        qvel: Joint velocities, (n, nv) [rad/s].

    Returns:
        Products with fields of shape (n,).
    """

    def dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", x, y)

    return Products(
        b_f=dot(b, bias_minus_passive),
        b_b=dot(b, b),
        b_ez=dot(b, jac_elbow[:, 2]),
        b_ey=dot(b, jac_elbow[:, 1]),
        b_hy=dot(b, jac_hand[:, 1]),
        b_hz=dot(b, jac_hand[:, 2]),
        jdot_qdot=dot(jacdot_elbow[:, 2], qvel),
        elbow_vy=dot(jac_elbow[:, 1], qvel),
        elbow_vz=dot(jac_elbow[:, 2], qvel),
        hand_vy=dot(jac_hand[:, 1], qvel),
        hand_vz=dot(jac_hand[:, 2], qvel),
    )


def torque(cmd: Command, *, b: np.ndarray, jac_elbow: np.ndarray, jac_hand: np.ndarray) -> np.ndarray:
    """Joint torque tau [N m], shape (n, nv), from a batched :class:`Command`."""
    return (
        np.asarray(cmd.s)[:, None] * b
        + np.asarray(cmd.e_elbow)[:, None] * jac_elbow[:, 1]
        + np.asarray(cmd.e_hand_y)[:, None] * jac_hand[:, 1]
        + np.asarray(cmd.e_hand_z)[:, None] * jac_hand[:, 2]
    )
