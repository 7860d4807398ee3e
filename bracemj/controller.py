"""The paper's controller for n joints and p braces (Eqs. 16-19, 23-25), a pure computation.

State in (:class:`State`: joint state, MuJoCo's bias forces, site positions and Jacobians,
and M^-1 as an operator), torques, voltages and diagnostics out (:class:`Command`); it never
touches MjData. Every array has a leading batch axis (n runs), so one implementation serves
the single run (n = 1), the batched engine and the viewer.

With J_i the translational Jacobian of brace i's site (3 x n), n_i the unit surface normal at
it and H_i its curvature (:mod:`bracemj.surfaces`):

.. math::
    J_c = [n_i^T J_i]_i,\\quad B = J_c M^{-1},\\quad
    a = B(h + g + D\\dot q) - [n_i^T \\dot J_i \\dot q + \\dot r_i^T H_i \\dot r_i]_i,

.. math::
    A = B J_c^T - B J_t^T K,\\qquad A f_n = a - B\\tau \\;\\text{(Eq. 1)},

.. math::
    \\tau = B^+(a - A f_{nd}) + (I - B^+ B)\\,l
          = l + B^T (B B^T)^{-1} (a - A f_{nd} - B l),\\qquad v = K_v \\tau,

where J_t holds t_i^T J_i with t_i the unit slip direction of a sliding brace (zero while it
sticks, :data:`bracemj.case.STICK_SPEED_M_PER_S`), and l is the sum of the tasks' J^T e
(:mod:`bracemj.tasks`). B B^T is solved by factorization, never inverted. For the free arm,
tau = l.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from bracemj.case import Case
from bracemj.errors import CaseError
from bracemj.surfaces import Surface
from bracemj.tasks import Task

#: A brace's row of B counts as independent while its singular value is above this fraction
#: of the largest (rank(B) below p means a brace's force is not controllable).
RANK_RTOL = 1e-6

#: M^-1 applied to rows: (n, k, nv) -> (n, k, nv).
MassSolver = Callable[[np.ndarray], np.ndarray]


class State(NamedTuple):
    """What the engine measures at one instant (leading axis: runs).

    Attributes:
        time_s: Simulation time t [s] (one value for the batch).
        qpos: Joint positions q, (n, nv) [rad or m].
        qvel: Joint velocities, (n, nv) [rad/s or m/s].
        bias: h + g + D qdot = ``qfrc_bias - qfrc_passive``, (n, nv) [N m].
        site_pos_m: Positions of the hand and brace sites (in that order), (n, 1 + p, 3) [m].
        site_jac: Their translational Jacobians, (n, 1 + p, 3, nv) [m/rad].
        brace_jdot_qvel: Jdot_i qdot of each brace site, (n, p, 3) [m/s^2].
    """

    time_s: float
    qpos: np.ndarray
    qvel: np.ndarray
    bias: np.ndarray
    site_pos_m: np.ndarray
    site_jac: np.ndarray
    brace_jdot_qvel: np.ndarray


class Command(NamedTuple):
    """The controller's output (leading axis: runs).

    Attributes:
        torque_Nm: Commanded joint torque tau, (n, nv) [N m].
        voltage_V: Motor voltages v = K_v tau, (n, nv) [V].
        B: J_c M^-1, (n, p, nv) [1/(kg m)].
        a: a of Eq. 17, (n, p) [m/s^2].
        A: A of Eq. 19, (n, p, p) [1/kg].
        rank_B: Numerical rank of B (:data:`RANK_RTOL`), (n,).
        hand_target_m: The hand's target r_d(t), (n, 3) [m].
        hand_error_m: ||r_d - r|| along the hand task's axes, (n,) [m].
    """

    torque_Nm: np.ndarray
    voltage_V: np.ndarray
    B: np.ndarray
    a: np.ndarray
    A: np.ndarray
    rank_B: np.ndarray
    hand_target_m: np.ndarray
    hand_error_m: np.ndarray


def batch_surfaces(cases: Sequence[Case]) -> list[Surface]:
    """The surfaces of the active braces that every run of a controller batch shares.

    Raises:
        CaseError: The runs differ in their braced flag or surfaces.
    """
    first = cases[0]
    surfaces = [b.surface for b in first.active_braces]
    for c in cases[1:]:
        if c.braced != first.braced or [b.surface for b in c.active_braces] != surfaces:
            raise CaseError("one controller batch needs the same braced flag and surfaces in every run")
    return surfaces


def _stacked(cases: Sequence[Case], get: Callable[[Case], object]) -> np.ndarray:
    return np.asarray([get(c) for c in cases], dtype=float)


class PaperController:
    """Eqs. 23-25 for p braces and a list of tasks, over a batch of runs.

    The linear tasks (:mod:`bracemj.tasks`) and, on planes, the constraint rows are one
    constant weight matrix W on the sites' stacked Jacobian rows, so that one matrix product
    per step gives every task row and J_c; the force law then works on small (n, p, ...) arrays.

    Attributes:
        braced: Force law on (True) or tau = l (False).
        surfaces: The braces' surfaces (shared by the batch).
        force_N: f_nd per run and brace, (n, p) [N].
        friction_K: K of Eq. 19 per run and brace, (n, p) [-].
        stick_speed_m_per_s: Per brace, (p,) [m/s].
        tasks: The tasks whose R^T e make up l; the first is the hand's point task.
        voltage_gain_V_per_Nm: K_v per run and motor, (n, nv) [V/(N m)].
    """

    def __init__(self, *, braced: bool, surfaces: Sequence[Surface], force_N: np.ndarray, friction_K: np.ndarray,
                 stick_speed_m_per_s: np.ndarray, tasks: Sequence[Task], voltage_gain_V_per_Nm: np.ndarray,
                 n_sites: int) -> None:
        self.braced = braced
        self.surfaces = tuple(surfaces)
        self.force_N = np.asarray(force_N, dtype=float)
        self.friction_K = np.asarray(friction_K, dtype=float)
        self.stick_speed_m_per_s = np.asarray(stick_speed_m_per_s, dtype=float)
        self.tasks = tuple(tasks)
        self.voltage_gain_V_per_Nm = np.asarray(voltage_gain_V_per_Nm, dtype=float)
        self.n_sites = n_sites
        p = len(self.surfaces) if braced else 0
        self._flat = all(s.flat for s in self.surfaces)
        self._sliding = bool(np.any(self.friction_K > 0.0))
        linear = [t for t in self.tasks if t.linear]
        self._general = [t for t in self.tasks if not t.linear]
        w_tasks = np.vstack([t.site_weights(n_sites) for t in linear])
        self._k = w_tasks.shape[0]
        self._k_hand = linear[0].axes.shape[0]
        sizes = [t.site_weights(n_sites).shape[0] for t in linear]
        self._kp = np.hstack([np.repeat(t.kp_N_per_m[:, None], k, axis=1) for t, k in zip(linear, sizes, strict=True)])
        self._kd = np.hstack([np.repeat(t.kd_Ns_per_m[:, None], k, axis=1) for t, k in zip(linear, sizes, strict=True)])
        terms = [t.reference_terms() for t in linear]
        self._x0, self._xu, self._xv, self._vu, self._vv = (np.hstack([t[j] for t in terms]) for j in range(5))
        hand = linear[0]
        self._omega = hand.omega_rad_per_s[:, None]
        self._c3 = hand.center_m
        self._u3 = hand.radius_m[:, None] * hand.u
        self._v3 = hand.radius_m[:, None] * hand.v
        self._w_pos = w_tasks.T.copy()
        self._normals = np.asarray([s.normal for s in self.surfaces]) if self._flat and p else None
        if self._normals is not None:
            w_c = np.zeros((p, 3 * n_sites))
            for i, nrm in enumerate(self._normals):
                w_c[i, 3 * (1 + i): 3 * (2 + i)] = nrm
            w_tasks = np.vstack([w_tasks, w_c])
        self._w = w_tasks

    @classmethod
    def for_cases(cls, cases: Sequence[Case], *, tasks: Sequence[Task], voltage_gain_V_per_Nm: np.ndarray
                  ) -> PaperController:
        """The controller of runs that share an arm layout, braces' sites and surfaces."""
        first = cases[0]
        surfaces = batch_surfaces(cases)
        p = len(surfaces)
        return cls(
            braced=first.braced and p > 0,
            surfaces=surfaces,
            force_N=_stacked(cases, lambda c: [b.force_N for b in c.active_braces]).reshape(len(cases), p),
            friction_K=_stacked(cases, lambda c: [b.controller_friction for b in c.active_braces]).reshape(
                len(cases), p),
            stick_speed_m_per_s=np.asarray([b.stick_speed_m_per_s for b in first.active_braces], dtype=float),
            tasks=tasks,
            voltage_gain_V_per_Nm=voltage_gain_V_per_Nm,
            n_sites=1 + len(first.braces),
        )

    def free(self) -> PaperController:
        """The same tasks with the force law off (tau = l)."""
        return PaperController(braced=False, surfaces=(), force_N=self.force_N[:, :0],
                               friction_K=self.friction_K[:, :0], stick_speed_m_per_s=np.zeros(0), tasks=self.tasks,
                               voltage_gain_V_per_Nm=self.voltage_gain_V_per_Nm, n_sites=self.n_sites)

    @property
    def p(self) -> int:
        """Number of braces under force control."""
        return len(self.surfaces) if self.braced else 0

    def normals(self, brace_pos_m: np.ndarray) -> np.ndarray:
        """Unit surface normals at the brace sites, (n, p, 3) [-]."""
        if self._normals is not None:
            return np.broadcast_to(self._normals, brace_pos_m.shape)
        return np.stack([s.normal_at(brace_pos_m[:, i]) for i, s in enumerate(self.surfaces)], axis=1)

    def __call__(self, state: State, solve_mass: MassSolver) -> Command:
        """One evaluation of the law at ``state``."""
        n, nv = state.qvel.shape
        k, p = self._k, self.p
        jac = state.site_jac.reshape(n, 3 * self.n_sites, nv)
        rows_all = np.matmul(self._w, jac)                                    # task rows, then J_c on planes
        rows = rows_all[:, :k]
        qv = state.qvel[:, :, None]
        # Linear tasks: e = K_p (x_d - x) + K_d (v_d - v) along their rows, l = R^T e.
        wt = self._omega * state.time_s
        c, s = np.cos(wt), np.sin(wt)
        diff = self._x0 + c * self._xu + s * self._xv - state.site_pos_m.reshape(n, -1) @ self._w_pos
        e = self._kp * diff + self._kd * (c * self._vv - s * self._vu - np.matmul(rows, qv)[..., 0])
        l_linear = np.matmul(e[:, None, :], rows)[:, 0]
        l = l_linear
        target = self._c3 + c * self._u3 + s * self._v3
        dh = diff[:, : self._k_hand]
        err = np.sqrt((dh * dh).sum(axis=1))
        rdot = None
        if self._general or not self._flat or self._sliding:
            rdot = np.matmul(state.site_jac, qv[:, None])[..., 0]                # (n, S, 3)
        if self._general:
            prior = rows
            for task in self._general:
                rows_g, e_g = task.evaluate(state, rdot, prior)
                l = l + np.matmul(e_g[:, None, :], rows_g)[:, 0]
                prior = np.concatenate([prior, rows_g], axis=1)
        if not p:
            tau = l
            return Command(tau, self.voltage_gain_V_per_Nm * tau, np.zeros((n, 0, nv)), np.zeros((n, 0)),
                           np.zeros((n, 0, 0)), np.zeros(n, dtype=int), target, err)
        if self._normals is not None:
            nrm = self._normals
            jc = rows_all[:, k:]
            normal_acc = (state.brace_jdot_qvel * nrm).sum(axis=-1)
        else:
            nrm = self.normals(state.site_pos_m[:, 1:])
            jc = np.matmul(nrm[:, :, None, :], state.site_jac[:, 1:])[:, :, 0]
            normal_acc = np.sum(nrm * state.brace_jdot_qvel, axis=-1) + self._curvature(state.site_pos_m[:, 1:],
                                                                                       rdot[:, 1:])
            rows_all = np.concatenate([rows, jc], axis=1)
        b = solve_mass(jc)
        b_rows = np.matmul(b, np.swapaxes(rows_all, 1, 2))                      # B R^T and B J_c^T, (n, p, k + p)
        big_a = b_rows[:, :, k:]
        if self._sliding:
            big_a = big_a - self._sliding_term(b, state, nrm, rdot)
        a = np.matmul(b, state.bias[:, :, None])[..., 0] - normal_acc
        b_l = np.matmul(b_rows[:, :, :k], e[:, :, None])[..., 0]
        if self._general:
            b_l = np.matmul(b, (l - l_linear)[:, :, None])[..., 0] + b_l
        rhs = a - np.matmul(big_a, self.force_N[:, :, None])[..., 0] - b_l
        bbt = np.matmul(b, np.swapaxes(b, 1, 2))
        rank_b = rank(jc, state.site_jac[:, 1:])
        full = rank_b == p
        if p == 1:
            with np.errstate(divide="ignore", invalid="ignore"):  # B = 0 is caught by rank_b
                sol = rhs / bbt[:, 0]
        elif full.all():
            sol = np.linalg.solve(bbt, rhs[..., None])[..., 0]
        else:  # a brace lost force controllability: no force law for that run (NaN torque)
            sol = np.full_like(rhs, np.nan)
            sol[full] = np.linalg.solve(bbt[full], rhs[full][..., None])[..., 0]
        tau = l + np.matmul(sol[:, None, :], b)[:, 0]
        return Command(tau, self.voltage_gain_V_per_Nm * tau, b, a, big_a, rank_b, target, err)

    def _sliding_term(self, b: np.ndarray, state: State, nrm: np.ndarray, rdot: np.ndarray) -> np.ndarray:
        """B J_t^T K, (n, p, p) [1/kg]: J_t rows t_i^T J_i of sliding braces (zero while sticking)."""
        v = rdot[:, 1:]
        nrm = np.broadcast_to(nrm, v.shape)
        tangential = v - np.sum(v * nrm, axis=-1, keepdims=True) * nrm
        speed = np.linalg.norm(tangential, axis=-1, keepdims=True)
        sliding = speed > self.stick_speed_m_per_s[:, None]
        t = np.divide(tangential, speed, out=np.zeros_like(tangential), where=sliding)
        jt = np.matmul(t[:, :, None, :], state.site_jac[:, 1:])[:, :, 0]        # (n, p, nv)
        return np.matmul(b, np.swapaxes(jt, 1, 2)) * self.friction_K[:, None, :]

    def _curvature(self, pos: np.ndarray, rdot: np.ndarray) -> np.ndarray:
        return np.stack([s.curvature_term(pos[:, i], rdot[:, i]) for i, s in enumerate(self.surfaces)], axis=1)


def rank(jc: np.ndarray, brace_jac: np.ndarray) -> np.ndarray:
    """Numerical rank of B = J_c M^-1, which is that of J_c (M is invertible), (n,).

    A singular value of J_c counts while it exceeds :data:`RANK_RTOL` times the largest
    Frobenius norm of the braces' site Jacobians, so a single brace whose site cannot move
    along its normal (p = 1) is caught as well as dependent rows (p > 1).

    Args:
        jc: J_c, (n, p, nv) [m/rad].
        brace_jac: The brace sites' translational Jacobians, (n, p, 3, nv) [m/rad].
    """
    scale_sq = (brace_jac * brace_jac).sum(axis=(2, 3)).max(axis=1)
    if jc.shape[1] == 1:
        sv_sq = (jc * jc).sum(axis=2)
    else:
        sv_sq = np.clip(np.linalg.eigvalsh(np.matmul(jc, np.swapaxes(jc, 1, 2))), 0.0, None)
    return (sv_sq > RANK_RTOL**2 * scale_sq[:, None]).sum(axis=1)


def eq1_normal_force(command: Command, *, applied_torque_Nm: np.ndarray) -> np.ndarray:
    """Eq. 1 solved for the normal forces from the torque actually applied: A f = a - B tau, (n, p) [N]."""
    rhs = command.a - np.matmul(command.B, applied_torque_Nm[:, :, None])[..., 0]
    if rhs.shape[1] == 1:
        return rhs / command.A[:, 0]
    return np.linalg.solve(command.A, rhs[..., None])[..., 0]
