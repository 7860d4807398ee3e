"""One closed-loop run recorded for validation: Eq. 1, MuJoCo's contact solution and the
energy terms, all at the same state.

Timing (which state a number belongs to): :meth:`bracemj.loop.ClosedLoop.step` runs
``mj_step1`` (positions, velocities, M, Jacobians of the state x_k), the controller, then
``mj_step2`` (actuator force, contact force, qacc of the same x_k, then integration to
x_{k+1}). After ``step()`` the derived arrays of ``data`` (``qfrc_*``, ``efc_*``, ``contact``,
``qacc``, ``qacc_smooth``, ``energy``) still describe x_k while ``qpos``/``qvel``/``act``/``time``
already hold x_{k+1}. The recorder reads the velocity and current of x_k before stepping, and
everything else right after, so every row of a :class:`Trace` belongs to one state.

The table's contact parameters can be changed (stiffer or softer contact) for the convergence
study; the scenario's own fields are applied first, exactly as :func:`bracemj.model.build_model`
does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.loop import ClosedLoop
from bracemj.model import Arm, apply_scenario, compile_arm, load_spec
from bracemj.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class ContactParams:
    """MuJoCo's soft-contact parameters for the pad-table contact.

    Attributes:
        timeconst_s: solref[0], the contact's time constant [s] (MuJoCo default 0.02).
        dampratio: solref[1], its damping ratio [-] (default 1).
        impedance: solimp (d_min, d_max) [-] (default 0.9, 0.95); width, midpoint and power
            keep MuJoCo's defaults (0.001 m, 0.5, 2).
    """

    timeconst_s: float = 0.02
    dampratio: float = 1.0
    impedance: tuple[float, float] = (0.9, 0.95)


def build_validation_arm(scenario: Scenario, *, contact: ContactParams | None = None) -> Arm:
    """The scenario's arm, optionally with other contact parameters, energy computation on.

    Args:
        scenario: What to run.
        contact: solref/solimp for both the pad and the table geom (MuJoCo mixes the two; equal
            values make the mix exact); None keeps the MJCF's.

    Returns:
        The compiled :class:`~bracemj.model.Arm`.
    """
    spec = apply_scenario(load_spec(), scenario)
    if contact is not None:
        for name in ("elbow_pad", "table"):
            geom = spec.geom(name)
            if geom is None:
                continue
            geom.solref = [contact.timeconst_s, contact.dampratio]
            geom.solimp = [contact.impedance[0], contact.impedance[1], 0.001, 0.5, 2.0]
    arm = compile_arm(spec)
    mjcompat.enable_energy(arm.model)
    return arm


@dataclasses.dataclass(frozen=True)
class Trace:
    """Per-step record of one run (first axis: step k, state x_k at time ``t_s[k]``).

    Attributes:
        scenario: The inputs.
        arm: The model that ran.
        t_s: Time of the state [s].
        f_eq1_N: Eq. 1's normal force from the applied torque (``qfrc_actuator``) [N].
        big_a_per_kg: Eq. 1's A (with the controller's K) [1/kg].
        in_contact: Whether MuJoCo has the pad-table contact at this state.
        fn_N: MuJoCo's normal force (``mj_contactForce``) [N].
        ft_N: MuJoCo's tangential force along world +y [N].
        mu: Friction coefficient of the contact [-] (0 when frictionless).
        elbow_zacc_m_per_s2: Actual vertical acceleration of the elbow axis,
            J_z qacc + Jdot_z qdot [m/s^2] (0 for a rigid table).
        b_qt_m_per_s2: B Q_t, with Q_t = qfrc_constraint - j_c^T f_n the generalized force of
            MuJoCo's friction [m/s^2].
        b_jt_per_kg: B j_t^T of the paper's Eq. 6 (j_t along the elbow velocity) [1/kg].
        mc_per_kg: M_c = B j_c^T [1/kg].
        b_jtc_per_kg: B j_y^T with j_y the +y row of the pad's contact point [1/kg].
        slip_m_per_s: Velocity of the pad's contact point along +y [m/s].
        f_disc_N: Rigid prediction of MuJoCo's time stepping: Eq. 1 with M replaced by the
            implicit integrator's M + h D (D: total joint damping) [N].
        f2_pred_N: 2 x 2 rigid prediction (normal, tangential along +y) [N].
        acc2_m_per_s2: Actual acceleration of the two constrained directions (normal at the
            elbow axis, tangential at the pad's contact point) [m/s^2].
        a2inv_kg: Inverse of the 2 x 2 A [kg].
        recon_err_N: max |(A + R)^-1 (a_ref - J qacc_smooth) - efc_force| over the contact's
            rows [N] (nan without contact).
        qpos_before: Joint angles of x_k [rad].
        qvel_before, qvel_after: Joint velocity at x_k and x_{k+1} [rad/s].
        act_before, act_after: Winding current at x_k and x_{k+1} [A].
        ctrl_V: Voltage held over the step [V].
        qfrc_actuator, qfrc_passive, qfrc_constraint: Generalized forces at x_k [N m].
        energy_J: MuJoCo's (potential, kinetic) energy at x_k [J].
    """

    scenario: Scenario
    arm: Arm
    t_s: np.ndarray
    f_eq1_N: np.ndarray
    big_a_per_kg: np.ndarray
    in_contact: np.ndarray
    fn_N: np.ndarray
    ft_N: np.ndarray
    mu: np.ndarray
    elbow_zacc_m_per_s2: np.ndarray
    b_qt_m_per_s2: np.ndarray
    b_jt_per_kg: np.ndarray
    mc_per_kg: np.ndarray
    b_jtc_per_kg: np.ndarray
    slip_m_per_s: np.ndarray
    f_disc_N: np.ndarray
    f2_pred_N: np.ndarray
    acc2_m_per_s2: np.ndarray
    a2inv_kg: np.ndarray
    recon_err_N: np.ndarray
    qpos_before: np.ndarray
    qvel_before: np.ndarray
    qvel_after: np.ndarray
    act_before: np.ndarray
    act_after: np.ndarray
    ctrl_V: np.ndarray
    qfrc_actuator: np.ndarray
    qfrc_passive: np.ndarray
    qfrc_constraint: np.ndarray
    energy_J: np.ndarray

    def window(self, start_s: float) -> np.ndarray:
        """Boolean mask of the steps at or after ``start_s`` [s] (half a step of slack)."""
        return self.t_s >= start_s - 0.5 * self.scenario.timestep_s


def brace_schedule(*, start_m: float, speed_m_per_s: float, start_s: float) -> Callable[[float], float]:
    """y_d2(t) = y_0 + v max(0, t - t_0) [m]: a bracing set-point that moves at constant speed."""

    def at(t_s: float) -> float:
        return start_m + speed_m_per_s * max(0.0, t_s - start_s)

    return at


def record(
    scenario: Scenario,
    *,
    contact: ContactParams | None = None,
    brace: Callable[[float], float] | None = None,
) -> Trace:
    """Run ``scenario`` with :class:`~bracemj.loop.ClosedLoop` and record every step.

    Args:
        scenario: What to run (braced).
        contact: Contact parameters for the convergence study (None: the MJCF's).
        brace: Optional callable t [s] -> y_d2 [m] (see :func:`brace_schedule`); the
            controller's set-point is moved before each step. The controller still assumes
            ydot_d2 = 0, as in the paper.

    Returns:
        The :class:`Trace`.
    """
    arm = build_validation_arm(scenario, contact=contact)
    m = arm.model
    loop = ClosedLoop(arm, scenario)
    d = loop.data
    n, nv = scenario.steps, m.nv
    pad_body = int(m.geom_bodyid[arm.pad_geom])
    rec = {name: np.zeros(n) for name in (
        "t_s", "f_eq1_N", "big_a_per_kg", "fn_N", "ft_N", "mu", "elbow_zacc_m_per_s2", "b_qt_m_per_s2",
        "b_jt_per_kg", "mc_per_kg", "b_jtc_per_kg", "slip_m_per_s", "f_disc_N")}
    rec["recon_err_N"] = np.full(n, np.nan)
    rec["in_contact"] = np.zeros(n, bool)
    rec["f2_pred_N"] = np.full((n, 2), np.nan)
    rec["acc2_m_per_s2"] = np.full((n, 2), np.nan)
    rec["a2inv_kg"] = np.full((n, 2, 2), np.nan)
    for name in ("qpos_before", "qvel_before", "qvel_after", "qfrc_actuator", "qfrc_passive", "qfrc_constraint"):
        rec[name] = np.zeros((n, nv))
    for name in ("act_before", "act_after", "ctrl_V"):
        rec[name] = np.zeros((n, m.nu))
    rec["energy_J"] = np.zeros((n, 2))
    jac_e = np.zeros((3, nv))
    jacdot_e = np.zeros((3, nv))
    h_damping = scenario.timestep_s * np.diag(mjcompat.joint_damping(m))
    mass = np.zeros((nv, nv))
    for k in range(n):
        t = float(d.time)
        if brace is not None:
            loop.params = dataclasses.replace(loop.params, brace_y_m=brace(t))
        rec["t_s"][k] = t
        rec["qpos_before"][k] = d.qpos
        rec["qvel_before"][k] = d.qvel
        rec["act_before"][k] = d.act
        loop.step()
        rec["f_eq1_N"][k] = loop.eq1_normal_force()
        rec["big_a_per_kg"][k] = loop.command.A
        rec["qvel_after"][k] = d.qvel
        rec["act_after"][k] = d.act
        rec["ctrl_V"][k] = d.ctrl
        rec["qfrc_actuator"][k] = d.qfrc_actuator
        rec["qfrc_passive"][k] = d.qfrc_passive
        rec["qfrc_constraint"][k] = d.qfrc_constraint
        rec["energy_J"][k] = d.energy
        _contact_row(m, d, arm, loop, k, rec, jac_e, jacdot_e, pad_body)
        rec["f_disc_N"][k] = _discrete_rigid(m, d, jac_e[2], jacdot_e[2] @ rec["qvel_before"][k],
                                             mjcompat.full_mass_matrix(m, d, mass) + h_damping)
    return Trace(scenario=scenario, arm=arm, **rec)


def _contact_row(m, d, arm: Arm, loop: ClosedLoop, k: int, rec: dict, jac_e, jacdot_e, pad_body: int) -> None:
    """Fill row k of the contact quantities (the state x_k is still in ``d``'s derived arrays)."""
    qvel = rec["qvel_before"][k]
    mujoco.mj_jacSite(m, d, jac_e, None, arm.elbow_site)
    mujoco.mj_jacDot(m, d, jacdot_e, None, d.site_xpos[arm.elbow_site], int(m.site_bodyid[arm.elbow_site]))
    b = loop.b.copy()
    rec["mc_per_kg"][k] = mc = float(b @ jac_e[2])
    rec["elbow_zacc_m_per_s2"][k] = float(jac_e[2] @ d.qacc + jacdot_e[2] @ qvel)
    vy, vz = float(jac_e[1] @ qvel), float(jac_e[2] @ qvel)
    speed = np.hypot(vy, vz)
    rec["b_jt_per_kg"][k] = (vy * float(b @ jac_e[1]) + vz * mc) / speed if speed > 0 else 0.0
    contact = _pad_contact(d, arm)
    if contact is None:
        return
    rec["in_contact"][k] = True
    con = d.contact[contact]
    frame = np.array(con.frame).reshape(3, 3)
    f_local = mjcompat.contact_force(m, d, contact)[:3]
    f_world = frame.T @ f_local
    rec["fn_N"][k] = f_local[0]
    rec["ft_N"][k] = f_world[1]
    rec["mu"][k] = float(con.mu) if con.dim > 1 else 0.0
    q_t = d.qfrc_constraint - jac_e[2] * f_local[0]
    rec["b_qt_m_per_s2"][k] = float(b @ q_t)
    jp, _ = mjcompat.point_jacobian(m, d, con.pos, pad_body)
    rec["slip_m_per_s"][k] = float(jp[1] @ qvel)
    rec["b_jtc_per_kg"][k] = float(b @ jp[1])
    _reconstruct(m, d, con, k, rec)
    if con.dim > 1:
        _two_by_two(m, d, jac_e, jacdot_e, jp, con.pos, pad_body, qvel, k, rec)


def _discrete_rigid(m, d, jac_z: np.ndarray, jdot_qdot: float, mass_implicit: np.ndarray) -> float:
    r"""Normal force that keeps the elbow on a rigid table under MuJoCo's implicit step.

    ``implicitfast`` advances the velocity with :math:`\tilde M = M + hD` in place of M (the
    joint damping treated implicitly), so the rigid limit of the simulated arm is Eq. 1 with
    :math:`\tilde B = j_c \tilde M^{-1}`:

    .. math::
        f = -\frac{\dot j_c \dot q + \tilde B\,(\tau + \text{passive} - \text{bias})}{\tilde B j_c^T}.
    """
    b_tilde = np.linalg.solve(mass_implicit, jac_z)
    smooth = d.qfrc_actuator + d.qfrc_passive - d.qfrc_bias
    return float(-(jdot_qdot + b_tilde @ smooth) / (b_tilde @ jac_z))


def _pad_contact(d: mujoco.MjData, arm: Arm) -> int | None:
    for i in range(d.ncon):
        if arm.pad_geom in (d.contact.geom1[i], d.contact.geom2[i]) and d.contact.efc_address[i] >= 0:
            return i
    return None


def _reconstruct(m, d, con, k: int, rec: dict) -> None:
    r"""MuJoCo's soft force from its own quantities, for the contact's rows.

    .. math::
        f = (A + R)^{-1}\,(a_{ref} - J\,\ddot q_{smooth}),\qquad A = J M^{-1} J^T,

    valid while the force is inside the friction cone (the solver's quadratic solution; in
    this planar model also the rows MuJoCo labels CONE whose second tangent row is zero).
    """
    adr, dim = int(con.efc_address), int(con.dim)
    jac = mjcompat.constraint_jacobian(m, d)[adr : adr + dim]
    minv_jt = np.zeros_like(jac)
    mjcompat.solve_mass(m, d, minv_jt, np.ascontiguousarray(jac))
    big_a = jac @ minv_jt.T + np.diag(d.efc_R[adr : adr + dim])
    rhs = d.efc_aref[adr : adr + dim] - jac @ d.qacc_smooth
    f = np.linalg.lstsq(big_a, rhs, rcond=None)[0] if dim > 1 else rhs / big_a[0]
    rec["recon_err_N"][k] = float(np.max(np.abs(f - d.efc_force[adr : adr + dim])))


def _two_by_two(m, d, jac_e, jacdot_e, jp, pos, pad_body: int, qvel, k: int, rec: dict) -> None:
    r"""Eq. 1 generalized to a normal and a tangential row (a sticking contact).

    .. math::
        A_2 f_2 = a_2 - B_2 \tau,\quad B_2 = J_2 M^{-1},\quad A_2 = B_2 J_2^T,\quad
        a_2 = B_2 (h + g + D\dot q) - \dot J_2 \dot q,

    with J_2 = (j_z at the elbow axis; j_y at the pad's contact point). The normal row is the
    paper's C = z_2; the tangential row says the pad's contact point does not slip.
    """
    jdp = mjcompat.point_jacobian_dot(m, d, pos, pad_body)
    j2 = np.ascontiguousarray(np.vstack([jac_e[2], jp[1]]))
    jd2q = np.array([jacdot_e[2] @ qvel, jdp[1] @ qvel])
    b2 = np.zeros_like(j2)
    mjcompat.solve_mass(m, d, b2, j2)
    a2 = b2 @ j2.T
    bias_minus_passive = d.qfrc_bias - d.qfrc_passive
    small_a = b2 @ bias_minus_passive - jd2q
    a2inv = np.linalg.inv(a2)
    rec["a2inv_kg"][k] = a2inv
    rec["f2_pred_N"][k] = a2inv @ (small_a - b2 @ d.qfrc_actuator)
    rec["acc2_m_per_s2"][k] = j2 @ d.qacc + jd2q

