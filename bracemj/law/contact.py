r"""The contact force law's rows: which tangents of a brace's contact frame the arm can move.

A brace under ``force_law = "contact"`` sets its tangential force as well as its normal one,
so Eq. 1 takes the contact frame's rows: the normal n and the tangents of its plane that the
arm can move the site along. With J the site's translational Jacobian at the initial posture,
J_n = n^T J and T (3 x 2) the plane's tangents, the tangent rows are those of

.. math::
    J_t' = T^T J - \frac{T^T J J_n^T}{J_n J_n^T} J_n = U S V^T

whose singular values exceed :data:`~bracemj.law.params.RANK_RTOL` times ||J||_F (the rank rule:
a row the arm cannot move, such as the tangent out of a planar arm's plane, is dropped); the
kept directions are T U_k, constant on a plane. The rows of all braces leave the hand task
n - sum_i (1 + k_i) >= d_h joints (:func:`contact_tangents` checks it when the case loads).

The contact law also realizes its torque through the motors' electrical model (its voltage
stage, :func:`current_loop_voltage`): with the paper's v = K_v tau the torque k K I lags the
commanded tau by the winding's L/R (0.17 s) and loses the back EMF k K qdot, which moves the
normal force by up to 0.6 N at f_nd = 30 N on the paper's arm. A current loop on the model's
motor constants (R, L, k K) tracks I_d = tau / (k K) with the time constant T_c instead:

.. math::
    v = R I_d + k K \dot q + K_c (I_d - I),\qquad K_c = \max(0, L / T_c - R),

so that L dI/dt = (R + K_c)(I_d - I): the current follows I_d with T_c = L / (R + K_c), and at
I = I_d the voltage is the steady one, k K I = tau. T_c is :data:`CURRENT_LOOP_TIME_S`, or
:data:`CURRENT_LOOP_PERIODS` control periods where those are longer (:func:`current_loop_gains`),
so halving the physics step keeps the same law. On a MEASURED state (a ``[sensors]`` table) T_c
is at least the hand task's own time scale 1 / omega_h, omega_h = sqrt(K_p / \bar\Lambda) its
natural frequency at q0 (:func:`bracemj.law.gains.task_inertia`; 52 ms on the paper's arm): the
law's torque then carries the sensors' noise above the tasks' frequencies, which a fast loop
passes straight into the motors (paper-real with ``robust = true``: max |f_n - f_nd| 2.4 N at
T_c = 10 ms, 1.0 N at 52 ms), while the winding's own L/R filtered it under v = K_v tau. On an
exact state there is no such noise, and the fast loop keeps a transient's torque (the UR5's
start-up in its earlier pose: contact lost 0.17 s and f_n up to 860 N at T_c = 80 ms, none at
5 ms).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numba
import numpy as np

from bracemj.core.case import Case
from bracemj.core.model import Arm, site_plane_normal, task_axes
from bracemj.core.surfaces import perpendicular
from bracemj.errors import CaseError
from bracemj.law.kernels import _JIT
from bracemj.law.params import RANK_RTOL

#: T_c of the contact law's current loop on an exact state [s]: 33 times shorter than the paper
#: motor's L/R (0.167 s), so the torque lags the law's by T_c d(tau)/dt instead (0.02 N of f_n on
#: the paper's arm against 0.6 N), and 4 times the contact's time constant (0.02 s) shorter.
CURRENT_LOOP_TIME_S = 0.005
#: The shortest T_c in control periods T (times 1 + the command's delay) [-]: the loop's current
#: error decays by 1 - T/T_c per period (the winding integrated exactly with v held, v read at
#: the period's start), 0.8 at 5, monotone and far from the stability limit T_c = T/2.
CURRENT_LOOP_PERIODS = 5.0


def contact_tangents(case: Case, arm: Arm, data: mujoco.MjData) -> list[np.ndarray]:
    """Per active brace, the tangent directions its force law sets, (k_i, 3) [-] (k_i = 0 for
    ``force_law = "normal"`` or a frictionless surface, which can give no tangential force).

    Args:
        case: The braces.
        arm: The compiled model.
        data: MjData at the initial posture (kinematics done).

    Raises:
        CaseError: The contact rows leave the hand task fewer joints than its rows.
    """
    m = arm.model
    out = []
    for b in case.active_braces:
        if b.force_law != "contact" or b.friction == 0.0:
            out.append(np.zeros((0, 3)))
            continue
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, b.site)
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, data, jac, None, site)
        nrm = b.surface.normal_at(np.asarray(b.target_m))
        t1 = perpendicular(nrm)
        tangents = np.stack([t1, np.cross(nrm, t1)])               # (2, 3)
        jn, jt = nrm @ jac, tangents @ jac
        jt = jt - np.outer(jt @ jn, jn) / (jn @ jn)
        u, sv, _ = np.linalg.svd(jt, full_matrices=False)
        keep = sv > RANK_RTOL * np.linalg.norm(jac)
        out.append(np.ascontiguousarray((tangents.T @ u[:, keep]).T))
    _check_rows(case, arm, data, out)
    return out


def _check_rows(case: Case, arm: Arm, data: mujoco.MjData, tangents: Sequence[np.ndarray]) -> None:
    """n - sum_i (1 + k_i) >= d_h, the hand task's rows (2 in a plane, else 3)."""
    if not any(len(t) for t in tangents):
        return
    m = arm.model
    d_h = len(task_axes(site_plane_normal(m, data, arm.hand_site)))
    rows = sum(1 + len(t) for t in tangents)
    n = len(case.joints)
    if n - rows < d_h:
        raise CaseError(f"case {case.name!r}: force_law 'contact' needs n - sum(1 + k_i) >= d_h, here {n} - {rows} = "
                        f"{n - rows} < {d_h} (hand); use force_law 'normal' on a brace or add joints")


def current_loop_gains(*, resistance_ohm: np.ndarray, inductance_H: np.ndarray, torque_per_A: np.ndarray,
                       period_s: float, delay_periods: int, task_time_s: float = 0.0) -> np.ndarray:
    r"""The contact law's current loop (:func:`current_loop_voltage`) for one run's motors.

    .. math::
        T_c = \max(T_0, N T (1 + d), T_h),\qquad K_c = \max(0, L / T_c - R)

    with T_0 = :data:`CURRENT_LOOP_TIME_S`, N = :data:`CURRENT_LOOP_PERIODS`, T the control
    period, d the command's delay in periods (a delayed loop needs the longer T_c to stay
    monotone) and T_h the hand task's time scale on a measured state (the module).

    Args:
        resistance_ohm: R per motor, (nv,) [Ohm].
        inductance_H: L per motor, (nv,) [H].
        torque_per_A: k K per motor, (nv,) [N m/A = V s/rad].
        period_s: T [s].
        delay_periods: d [-].
        task_time_s: T_h [s], >= 0 (0 on an exact state; inf: K_c = 0, the feed-forward
            v = R I_d + k K qdot alone).

    Returns:
        (3, nv): (R + K_c) / (k K) [V/(N m)], k K [V s/rad], K_c [Ohm].
    """
    tc = max(CURRENT_LOOP_TIME_S, CURRENT_LOOP_PERIODS * period_s * (1 + delay_periods), task_time_s)
    loop = np.maximum(0.0, np.asarray(inductance_H, dtype=float) / tc - resistance_ohm)
    return np.stack([(resistance_ohm + loop) / torque_per_A, np.asarray(torque_per_A, dtype=float), loop])


@numba.njit(**_JIT)
def current_loop_voltage(loop, qvel, current, tau, volt):  # pragma: no cover - compiled
    r"""The contact law's voltage stage, for every run: the current loop toward I_d = tau / (k K),

    .. math::
        v = \frac{R + K_c}{k K}\,\tau + k K \dot q - K_c I.

    Args:
        loop: :func:`current_loop_gains` per run, (3, n, nv).
        qvel: q̇, (n, nv) [rad/s].
        current: The motors' currents I, (n, nv) [A].
        tau: The law's torque, (n, nv) [N m].
        volt: Out, (n, nv) [V].
    """
    n, nv = tau.shape
    for r in range(n):
        for j in range(nv):
            volt[r, j] = loop[0, r, j] * tau[r, j] + loop[1, r, j] * qvel[r, j] - loop[2, r, j] * current[r, j]
