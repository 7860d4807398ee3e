"""One closed-loop run recorded for validation: Eq. 1, MuJoCo's contact solution and the
energy terms of every brace, all at the same state.

The run is :func:`bracemj.engine.driver.run` with one probe (this module's buffers), so MuJoCo's
warnings stop it as they stop every run (:class:`~bracemj.errors.SimulationDiverged`).

Timing (which state a number belongs to): :meth:`bracemj.engine.loop.ClosedLoop.step` runs
``mj_step1`` (positions, velocities, M, Jacobians of the state x_k), the controller, then
``mj_step2`` (actuator force, contact force, qacc of the same x_k, then integration to
x_{k+1}). After ``step()`` the derived arrays of ``data`` (``qfrc_*``, ``efc_*``, ``contact``,
``qacc``, ``qacc_smooth``, ``energy``, the kinematics) still describe x_k while
``qpos``/``qvel``/``act``/``time`` already hold x_{k+1}. The recorder reads the velocity and
current of x_k before stepping and everything else right after, so every row of a
:class:`Trace` belongs to one state.

Per brace i (site r_i, surface normal n_i, curvature H_i, pad contact point r_ci):

- the constraint row j_ci = n_i^T J_i and its drift n_i^T Jdot_i qdot + rdot_i^T H_i rdot_i
  (the paper's qdot^T (d^2 C/dq^2) qdot, :mod:`bracemj.core.surfaces`), so that the brace's
  normal acceleration through its surface is c''_i = j_ci qacc + drift_i (0 on a rigid surface);
- MuJoCo's contact force (``mj_contactForce``) and the Jacobian of the contact point, where
  MuJoCo applies it (a pad radius from the site, along -n_i).

The contact parameters can be changed (stiffer or softer contact) for the convergence study.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from bracemj.core import compat
from bracemj.core.case import Case
from bracemj.core.model import Arm, build_model
from bracemj.engine import driver
from bracemj.engine.loop import ClosedLoop
from bracemj.law.controller import Command, PaperController, State, eq1_normal_force
from bracemj.validate import mujoco_contact


@dataclasses.dataclass(frozen=True)
class ContactParams:
    """MuJoCo's soft-contact parameters of every pad-surface contact.

    Attributes:
        timeconst_s: solref[0], the contact's time constant [s] (MuJoCo default 0.02).
        dampratio: solref[1], its damping ratio [-] (default 1).
        impedance: solimp (d_min, d_max) [-] (default 0.9, 0.95); width, midpoint and power
            keep MuJoCo's defaults (0.001 m, 0.5, 2).
    """

    timeconst_s: float = 0.02
    dampratio: float = 1.0
    impedance: tuple[float, float] = (0.9, 0.95)


#: solimp's width [m], midpoint and power: MuJoCo's defaults, kept by :class:`ContactParams`.
_SOLIMP_SHAPE = (0.001, 0.5, 2.0)


def build_validation_arm(case: Case, *, contact: ContactParams | None = None) -> Arm:
    """The case's arm (:func:`bracemj.core.model.build_model`), optionally with other contact
    parameters, with MuJoCo's energy computation on and its constraint solver run to convergence
    (``opt.tolerance`` = 0: the solver stops when an iteration no longer improves, or at the
    model's iteration limit). The checks compare closed forms with MuJoCo's solution; a solver
    stopped at the default tolerance 1e-8 of its cost improvement leaves the forces off by what
    it did not converge (the Panda's rebuilt contact force by 8e-4 N against the 1e-9 N bound;
    3.6e-13 N converged), an error of the solver, not of the physics the checks test.

    Args:
        case: What to run.
        contact: solref/solimp for every pad and surface geom (MuJoCo mixes the two geoms'
            values; equal values make the mix exact); None keeps the model's.

    Returns:
        The compiled :class:`~bracemj.core.model.Arm` (its own model: the edits stay with it).
    """
    arm = build_model(case)
    m = arm.model
    if contact is not None:
        for b in arm.braces:
            for g in (b.pad_geom, b.surface_geom):
                m.geom_solref[g] = (contact.timeconst_s, contact.dampratio)
                m.geom_solimp[g] = (*contact.impedance, *_SOLIMP_SHAPE)
    compat.enable_energy(m)
    m.opt.tolerance = 0.0
    return arm


@dataclasses.dataclass(frozen=True)
class Trace:
    """Per-step record of one run (first axis: step k, state x_k at ``t_s[k]``; p braces,
    m = p + the braces' tangent rows; the contact arrays are nan while a brace has no contact).

    Attributes:
        case: The inputs.
        arm: The model that ran.
        tangent_counts: Tangent rows of each brace in the normal + tangential form (its
            tangential task's: 1 on a planar arm, 2 in 3-D).
        t_s: Time of the state, (T,) [s].
        f_eq1_N: Eq. 1's normal forces from the applied generalized force, (T, p) [N]: the
            actuators' ``qfrc_actuator`` plus ``qfrc_joint_side`` (the passive forces are in
            Eq. 1's a), so that every force MuJoCo applies besides the contacts' is in it.
        big_a_per_kg: Eq. 1's A (with the controller's K and slip directions), (T, p, p) [1/kg].
        mc_per_kg: M_c = B J_c^T, (T, p, p) [1/kg].
        in_contact: Whether MuJoCo has brace i's pad-surface contact, (T, p).
        fn_N: MuJoCo's normal force, (T, p) [N].
        ft_N: MuJoCo's tangential force on the pad in world axes, (T, p, 3) [N].
        mu: Friction coefficient of each contact, (T, p) [-] (0 when frictionless).
        gap_m: C_i(r_i), how far each braced site is off its surface, (T, p) [m] (negative:
            the pad presses into MuJoCo's soft surface; positive: lifted off).
        normal_acc_m_per_s2: c''_i = j_ci qacc + drift_i, the brace's actual acceleration
            through its surface, (T, p) [m/s^2] (0 on a rigid surface).
        b_qt_m_per_s2: B Q_t, with Q_t = qfrc_constraint - qfrc_joint_side - J_c^T f_n the
            generalized force of MuJoCo's contacts beyond the normal forces (their friction),
            (T, p) [m/s^2].
        b_gap_m_per_s2: B g, with g = M qacc - qfrc_smooth - qfrc_constraint what MuJoCo's
            constraint solver leaves of Newton's law when it stops at its tolerance (its cost's
            gradient; 0 at convergence), (T, p) [m/s^2].
        slip_m_per_s: Tangential velocity of each pad's contact point, (T, p, 3) [m/s].
        site_speed_m_per_s: Tangential speed of each braced site, the controller's slip measure
            (its K is on above the brace's stick speed), (T, p) [m/s].
        b_jslip_per_kg: B J_s^T, with row i of J_s the contact point's Jacobian along its unit
            slip direction (zero while it does not slip), (T, p, p) [1/kg].
        b_jfric_per_kg: B J_u^T, the same along the direction u_i against which MuJoCo's soft
            elliptic cone puts the sliding friction
            (:func:`~bracemj.validate.mujoco_contact.soft_friction_direction`; zero while it does not
            slip), (T, p, p) [1/kg].
        fric_dir_err: |f_t / |f_t| + u_i|, how far MuJoCo's friction direction is from
            :func:`~bracemj.validate.mujoco_contact.soft_friction_direction`'s, (T, p) [-] (nan without friction).
        fric_slip_angle_rad: Angle between MuJoCo's friction and minus the slip, (T, p) [rad]
            (nan without friction or slip).
        f_disc_N: Rigid prediction of MuJoCo's time stepping: Eq. 1 (K = 0) with M replaced
            by the implicit integrator's M + h D (D: total joint damping), (T, p) [N].
        fnt_pred_N: Normal + tangential rigid prediction (normal rows at the sites, tangent
            rows at the contact points, the tangential task's directions), (T, m) [N]; nan
            unless recorded with ``tangential_rows`` and every brace is in contact.
        fnt_mujoco_N: MuJoCo's forces along the same rows, (T, m) [N].
        acc_nt_m_per_s2: Actual acceleration along those rows, (T, m) [m/s^2].
        gap_nt_m_per_s2: B_2 g along those rows (g as in ``b_gap_m_per_s2``), (T, m) [m/s^2].
        a_nt_inv_kg: Inverse of their A, (T, m, m) [kg].
        a_nt_rank: Rank of that A, (T,) [-] (-1 where not recorded); below m the arm cannot move
            every row (e.g. a brace on a link whose one joint moves it only along its normal),
            the system is singular and the prediction is nan.
        recon_err_N: max |(A + R)^-1 (a_ref - J qacc_smooth) - efc_force| over brace i's
            rows, the whole constraint system solved together, (T, p) [N].
        qpos_before: Joint positions of x_k, (T, nv) [rad].
        qvel_before, qvel_after: Joint velocity at x_k and x_{k+1}, (T, nv) [rad/s].
        act_before, act_after: Winding current at x_k and x_{k+1}, (T, nu) [A].
        ctrl_V: Voltage held over the step, (T, nu) [V].
        qfrc_actuator, qfrc_passive, qfrc_constraint: Generalized forces at x_k, (T, nv) [N m].
        qfrc_joint_side: Generalized force of the constraint rows that are not contacts (joint
            friction, limits, equalities; :func:`~bracemj.validate.mujoco_contact.joint_side_force`),
            (T, nv) [N m].
        energy_J: MuJoCo's (potential, kinetic) energy at x_k, (T, 2) [J].
    """

    case: Case
    arm: Arm
    tangent_counts: tuple[int, ...]
    t_s: np.ndarray
    f_eq1_N: np.ndarray
    big_a_per_kg: np.ndarray
    mc_per_kg: np.ndarray
    in_contact: np.ndarray
    fn_N: np.ndarray
    ft_N: np.ndarray
    mu: np.ndarray
    gap_m: np.ndarray
    normal_acc_m_per_s2: np.ndarray
    b_qt_m_per_s2: np.ndarray
    b_gap_m_per_s2: np.ndarray
    slip_m_per_s: np.ndarray
    site_speed_m_per_s: np.ndarray
    b_jslip_per_kg: np.ndarray
    b_jfric_per_kg: np.ndarray
    fric_dir_err: np.ndarray
    fric_slip_angle_rad: np.ndarray
    f_disc_N: np.ndarray
    fnt_pred_N: np.ndarray
    fnt_mujoco_N: np.ndarray
    acc_nt_m_per_s2: np.ndarray
    gap_nt_m_per_s2: np.ndarray
    a_nt_inv_kg: np.ndarray
    a_nt_rank: np.ndarray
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
    qfrc_joint_side: np.ndarray
    energy_J: np.ndarray

    @property
    def sites(self) -> tuple[str, ...]:
        """The braced sites, in the order of the brace axis."""
        return tuple(b.site for b in self.case.active_braces)

    @property
    def force_N(self) -> np.ndarray:
        """f_nd of each brace, (p,) [N]."""
        return np.array([b.force_N for b in self.case.active_braces])

    def window(self, start_s: float) -> np.ndarray:
        """Boolean mask of the steps at or after ``start_s`` [s] (half a step of slack)."""
        return self.t_s >= start_s - 0.5 * self.case.timestep_s


@dataclasses.dataclass(frozen=True)
class Slide:
    """Brace set-points that move along their surfaces at constant speed (the sliding regime).

    Target i moves from its ``target_m`` along the first tangent of its tangential task at the
    target (on a planar arm the tangent in the arm's plane), projected back onto the surface:
    r_ti(t) = project(r_ti(0) + v max(0, t - t_0) t_i).

    Attributes:
        speed_m_per_s: v [m/s].
        start_s: t_0 [s].
    """

    speed_m_per_s: float
    start_s: float

    def schedule(self, loop: ClosedLoop) -> Callable[[float], np.ndarray]:
        """t [s] -> the (p, 3) targets [m] for ``loop``'s braces and tangential tasks."""
        braces = loop.case.active_braces
        start = np.array([b.target_m for b in braces]).reshape(len(braces), 3)
        directions = [loop.controller.tasks[1 + i].tangents(start[i][None])[0, 0] for i in range(len(braces))]

        def at(t_s: float) -> np.ndarray:
            shift = self.speed_m_per_s * max(0.0, t_s - self.start_s)
            return np.stack([b.surface.project(start[i] + shift * directions[i]) for i, b in enumerate(braces)])

        return at


class _MovingTargets:
    """The loop's controller with its tangential tasks' set-points moved by ``schedule``.

    A tangential task's force e = K_p T (r_t - r) - K_d T rdot is linear in its target r_t, so
    moving the targets by d_i adds l' = sum_i R_i^T K_p,i T_i d_i to l, and the law
    tau = l + B^+(a - A f_nd - B l) adds its null-space part (I - B^+ B) l' to the torque (the
    controller still assumes rdot_t = 0, as the paper does). B, a and A do not depend on the
    targets, so Eq. 1 is unchanged.
    """

    def __init__(self, controller: PaperController, schedule: Callable[[float], np.ndarray], start: np.ndarray) -> None:
        self.base = controller
        self.schedule = schedule
        self.start = start
        self.tangential = controller.tasks[1:1 + len(start)]

    def __getattr__(self, name: str):
        return getattr(self.base, name)

    def __call__(self, state: State, solve_mass) -> Command:
        cmd = self.base(state, solve_mass)
        shift = self.schedule(state.time_s) - self.start                          # (p, 3)
        extra = np.zeros(state.qvel.shape[1])
        for i, task in enumerate(self.tangential):
            t = task.tangents(state.site_pos_m[:, task.site_index])[0]           # (k, 3)
            rows = t @ state.site_jac[0, task.site_index]
            extra += rows.T @ (task.kp_N_per_m[0] * (t @ shift[i]))
        b = cmd.B[0]
        if b.shape[0]:
            extra -= b.T @ np.linalg.solve(b @ b.T, b @ extra)
        tau = cmd.torque_Nm + extra
        return cmd._replace(torque_Nm=tau, voltage_V=self.base.voltage_gain_V_per_Nm * tau)


def record(
    case: Case,
    *,
    contact: ContactParams | None = None,
    slide: Slide | None = None,
    forces_only: bool = False,
    reconstruction: bool = False,
    discrete_rigid: bool = False,
    tangential_rows: bool = False,
) -> Trace:
    """Run ``case`` with :class:`~bracemj.engine.loop.ClosedLoop` and record every step.

    Args:
        case: What to run.
        contact: Contact parameters for the convergence study (None: the model's).
        slide: Move the braces' set-points before each step (None: they stay at the case's).
        forces_only: Of the brace arrays record only ``f_eq1_N``, ``big_a_per_kg``,
            ``in_contact``, ``fn_N`` (and the optional parts below); the others stay at their
            fill values (0 or nan). For runs that need no more (convergence study, energy).
        reconstruction: Also rebuild MuJoCo's constraint forces (``recon_err_N``).
        discrete_rigid: Also record the discrete rigid prediction (``f_disc_N``).
        tangential_rows: Also record the normal + tangential rigid prediction (the sticking
            regime's; a second mass solve per step). It needs no more rows than dofs.

    The optional parts are nan where not recorded.

    Returns:
        The :class:`Trace`.

    Raises:
        SimulationDiverged: MuJoCo warned (e.g. a contact too stiff for the step).
    """
    arm = build_validation_arm(case, contact=contact)
    loop = ClosedLoop(arm, case)
    if slide is not None:
        start = np.array([b.target_m for b in case.active_braces]).reshape(-1, 3)
        loop.controller = _MovingTargets(loop.controller, slide.schedule(loop), start)
    rec = _Buffers(case, arm, loop, forces_only=forces_only, reconstruction=reconstruction,
                   discrete_rigid=discrete_rigid, tangential_rows=tangential_rows)
    driver.run(loop, case.steps, probes=(rec,))
    return Trace(case=case, arm=arm, tangent_counts=rec.tangent_counts, **rec.arrays)


class _Buffers:
    """Probe of the run driver: the per-step arrays of :class:`Trace` and the code that fills one row."""

    def __init__(self, case: Case, arm: Arm, loop: ClosedLoop, *, forces_only: bool, reconstruction: bool,
                 discrete_rigid: bool, tangential_rows: bool) -> None:
        m = arm.model
        n, nv, nu = case.steps, m.nv, m.nu
        self.loop = loop
        self.p = p = len(arm.braces)
        self.braces = case.active_braces
        self.ids = arm.braces
        self.tangent_tasks = loop.controller.tasks[1:1 + p]
        self.tangent_counts = tuple(t.tangents(np.asarray(b.target_m)[None]).shape[1]
                                    for t, b in zip(self.tangent_tasks, self.braces, strict=True))
        rows = p + sum(self.tangent_counts)
        self.forces_only, self.reconstruction, self.discrete_rigid = forces_only, reconstruction, discrete_rigid
        self.tangential_rows = tangential_rows and not forces_only and p > 0 and rows <= nv
        self.h_damping = case.timestep_s * np.diag(compat.joint_damping(m))
        self.mass = np.zeros((nv, nv))
        z, nan = np.zeros, (lambda *shape: np.full(shape, np.nan))
        self.arrays: dict[str, np.ndarray] = {
            "t_s": z(n), "f_eq1_N": z((n, p)), "big_a_per_kg": z((n, p, p)), "mc_per_kg": z((n, p, p)),
            "in_contact": z((n, p), bool), "fn_N": nan(n, p), "ft_N": nan(n, p, 3), "mu": nan(n, p),
            "gap_m": z((n, p)),
            "normal_acc_m_per_s2": z((n, p)), "b_qt_m_per_s2": z((n, p)), "b_gap_m_per_s2": z((n, p)),
            "slip_m_per_s": nan(n, p, 3),
            "site_speed_m_per_s": z((n, p)),
            "b_jslip_per_kg": z((n, p, p)), "b_jfric_per_kg": z((n, p, p)), "fric_dir_err": nan(n, p),
            "fric_slip_angle_rad": nan(n, p), "f_disc_N": nan(n, p), "fnt_pred_N": nan(n, rows),
            "fnt_mujoco_N": nan(n, rows), "acc_nt_m_per_s2": nan(n, rows),
            "gap_nt_m_per_s2": nan(n, rows), "a_nt_inv_kg": nan(n, rows, rows), "a_nt_rank": np.full(n, -1),
            "recon_err_N": nan(n, p), "energy_J": z((n, 2)),
        }
        for name in ("qpos_before", "qvel_before", "qvel_after", "qfrc_actuator", "qfrc_passive", "qfrc_constraint",
                     "qfrc_joint_side"):
            self.arrays[name] = z((n, nv))
        for name in ("act_before", "act_after", "ctrl_V"):
            self.arrays[name] = z((n, nu))

    def before_step(self, k: int) -> None:
        a, d = self.arrays, self.loop.data
        a["t_s"][k] = d.time
        a["qpos_before"][k] = d.qpos
        a["qvel_before"][k] = d.qvel
        a["act_before"][k] = d.act

    def after_step(self, k: int) -> None:
        a, loop = self.arrays, self.loop
        m, d = loop.arm.model, loop.data
        a["qvel_after"][k] = d.qvel
        a["act_after"][k] = d.act
        a["ctrl_V"][k] = d.ctrl
        a["qfrc_actuator"][k] = d.qfrc_actuator
        a["qfrc_passive"][k] = d.qfrc_passive
        a["qfrc_constraint"][k] = d.qfrc_constraint
        a["qfrc_joint_side"][k] = mujoco_contact.joint_side_force(m, d)
        a["energy_J"][k] = d.energy
        if self.p:
            self._braces(k, m, d, loop)

    def _braces(self, k: int, m: mujoco.MjModel, d: mujoco.MjData, loop: ClosedLoop) -> None:
        a, p = self.arrays, self.p
        applied = a["qfrc_actuator"][k] + a["qfrc_joint_side"][k]
        a["f_eq1_N"][k] = eq1_normal_force(loop.command, applied_torque_Nm=applied[None])[0]
        a["big_a_per_kg"][k] = loop.command.A[0]
        contacts = [mujoco_contact.active_contact(d, ids) for ids in self.ids]
        fn = np.zeros(p)
        local = np.zeros((p, 3))
        for i, c in enumerate(contacts):
            if c is not None:
                local[i] = compat.contact_force(m, d, c)[:3]
                fn[i] = local[i, 0]
                a["in_contact"][k, i] = True
                a["fn_N"][k, i] = fn[i]
        if self.forces_only and not self.discrete_rigid:
            return
        st = loop.last_state
        pos, jac = st.site_pos_m[0, 1:], st.site_jac[0, 1:]                       # (p, 3), (p, 3, nv)
        rdot = jac @ a["qvel_before"][k]
        nrm = np.stack([b.surface.normal_at(pos[i]) for i, b in enumerate(self.braces)])
        jc = np.einsum("pi,piv->pv", nrm, jac)
        drift = np.einsum("pi,pi->p", nrm, st.brace_jdot_qvel[0]) + np.array(
            [b.surface.curvature_term(pos[i], rdot[i]) for i, b in enumerate(self.braces)])
        if self.discrete_rigid:
            a["f_disc_N"][k] = mujoco_contact.discrete_rigid(m, d, jc, drift,
                                               compat.full_mass_matrix(m, d, self.mass) + self.h_damping)
        if self.forces_only:
            return
        b_mat = loop.command.B[0]
        a["mc_per_kg"][k] = b_mat @ jc.T
        a["gap_m"][k] = [b.surface.value(pos[i]) for i, b in enumerate(self.braces)]
        a["site_speed_m_per_s"][k] = np.linalg.norm(rdot - np.sum(rdot * nrm, axis=1, keepdims=True) * nrm, axis=1)
        a["normal_acc_m_per_s2"][k] = jc @ d.qacc + drift
        a["b_qt_m_per_s2"][k] = b_mat @ (d.qfrc_constraint - a["qfrc_joint_side"][k] - jc.T @ fn)
        gap = mujoco_contact.solver_gap(m, d)
        a["b_gap_m_per_s2"][k] = b_mat @ gap
        cp_jac = self._contact_points(k, m, d, contacts, local, nrm, b_mat)
        if self.reconstruction and any(c is not None for c in contacts):
            a["recon_err_N"][k] = mujoco_contact.reconstruct_forces(m, d, self.ids, contacts)
        if self.tangential_rows and all(c is not None for c in contacts):
            self._normal_tangential(k, m, d, jc, drift, pos, cp_jac, [d.contact[c].pos for c in contacts], gap)

    def _contact_points(self, k: int, m: mujoco.MjModel, d: mujoco.MjData, contacts: list[int | None],
                        local: np.ndarray, nrm: np.ndarray, b_mat: np.ndarray) -> np.ndarray:
        """Fill row k of the friction, slip and contact-point arrays; return the contact points'
        Jacobians (p, 3, nv) [m/rad] (zero without contact)."""
        a = self.arrays
        qvel = a["qvel_before"][k]
        cp_jac = np.zeros((self.p, 3, m.nv))
        for i, c in enumerate(contacts):
            if c is None:
                continue
            con = d.contact[c]
            frame = np.array(con.frame).reshape(3, 3)
            # The frame's force acts on geom2 (its normal points from geom1 to geom2).
            on_pad = 1.0 if con.geom2 == self.ids[i].pad_geom else -1.0
            a["ft_N"][k, i] = on_pad * (frame[1:].T @ local[i, 1:])
            a["mu"][k, i] = float(con.mu) if con.dim > 1 else 0.0
            cp_jac[i] = compat.point_jacobian(m, d, con.pos, self.ids[i].body)[0]
            v = cp_jac[i] @ qvel
            slip = v - (v @ nrm[i]) * nrm[i]
            a["slip_m_per_s"][k, i] = slip
            speed = float(np.linalg.norm(slip))
            if speed > 0.0:
                a["b_jslip_per_kg"][k, :, i] = b_mat @ (slip / speed @ cp_jac[i])
            if a["mu"][k, i] > 0.0 and speed > 0.0:
                u = mujoco_contact.soft_friction_direction(m, con, nrm[i], v, cp_jac[i] @ d.qacc)
                a["b_jfric_per_kg"][k, :, i] = b_mat @ (u @ cp_jac[i])
                ft = a["ft_N"][k, i]
                size = float(np.linalg.norm(ft))
                if size > 0.0:   # (no tangential force: no direction to compare; left NaN)
                    f_hat = ft / size
                    a["fric_dir_err"][k, i] = float(np.linalg.norm(f_hat + u))
                    a["fric_slip_angle_rad"][k, i] = float(np.arccos(np.clip(-f_hat @ slip / speed, -1.0, 1.0)))
        return cp_jac

    def _normal_tangential(self, k: int, m: mujoco.MjModel, d: mujoco.MjData, jc: np.ndarray, drift: np.ndarray,
                           pos: np.ndarray, cp_jac: np.ndarray, cp_pos: list[np.ndarray], gap: np.ndarray) -> None:
        r"""Eq. 1 generalized to normal and tangential rows (sticking braces).

        .. math::
            A_2 f_2 = a_2 - B_2 (\tau + Q_j),\quad B_2 = J_2 M^{-1},\quad A_2 = B_2 J_2^T,\quad
            a_2 = B_2 (h + g + D\dot q) - \text{drift}_2,

        with J_2 the braces' normal rows j_ci and, for each brace, its tangent rows t^T J_cp at
        the pad's contact point (the tangential task's directions): the normal rows are the
        paper's C_i = 0, the tangent rows say the contact points do not slip.
        :math:`Q_j` is the joint-side constraint force (``qfrc_joint_side``).
        """
        a = self.arrays
        qvel = a["qvel_before"][k]
        rows, rdrift, meas = [jc], [drift], [a["fn_N"][k]]
        for i, task in enumerate(self.tangent_tasks):
            t = task.tangents(pos[i][None])[0]                                         # (k_i, 3)
            rows.append(t @ cp_jac[i])
            jdot = compat.point_jacobian_dot(m, d, cp_pos[i], self.ids[i].body)
            rdrift.append(t @ (jdot @ qvel))
            meas.append(t @ a["ft_N"][k, i])
        j2 = np.ascontiguousarray(np.vstack(rows))
        drift2 = np.concatenate(rdrift)
        b2 = np.zeros_like(j2)
        compat.solve_mass(m, d, b2, j2)
        a2 = b2 @ j2.T
        a["fnt_mujoco_N"][k] = np.concatenate(meas)
        a["a_nt_rank"][k] = rank = np.linalg.matrix_rank(a2)
        if rank < a2.shape[0]:  # singular: the prediction stays nan, the rank says why
            return
        a2inv = np.linalg.inv(a2)
        small_a = b2 @ (d.qfrc_bias - d.qfrc_passive) - drift2
        a["a_nt_inv_kg"][k] = a2inv
        a["fnt_pred_N"][k] = a2inv @ (small_a - b2 @ (d.qfrc_actuator + a["qfrc_joint_side"][k]))
        a["acc_nt_m_per_s2"][k] = j2 @ d.qacc + drift2
        a["gap_nt_m_per_s2"][k] = b2 @ gap
