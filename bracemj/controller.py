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


def _stacked(cases: Sequence[Case], get: Callable[[Case], object]) -> np.ndarray:
    return np.asarray([get(c) for c in cases], dtype=float)


class PaperController:
    """Eqs. 23-25 for p braces and a list of tasks, over a batch of runs.

    Attributes:
        braced: Force law on (True) or tau = l (False).
        surfaces: The braces' surfaces (shared by the batch).
        force_N: f_nd per run and brace, (n, p) [N].
        friction_K: K of Eq. 19 per run and brace, (n, p) [-].
        stick_speed_m_per_s: Per brace, (p,) [m/s].
        tasks: The tasks whose J^T e make up l; the first is the hand's.
        voltage_gain_V_per_Nm: K_v per run and motor, (n, nv) [V/(N m)].
    """

    def __init__(self, *, braced: bool, surfaces: Sequence[Surface], force_N: np.ndarray, friction_K: np.ndarray,
                 stick_speed_m_per_s: np.ndarray, tasks: Sequence[Task], voltage_gain_V_per_Nm: np.ndarray) -> None:
        self.braced = braced
        self.surfaces = tuple(surfaces)
        self.force_N = np.asarray(force_N, dtype=float)
        self.friction_K = np.asarray(friction_K, dtype=float)
        self.stick_speed_m_per_s = np.asarray(stick_speed_m_per_s, dtype=float)
        self.tasks = tuple(tasks)
        self.voltage_gain_V_per_Nm = np.asarray(voltage_gain_V_per_Nm, dtype=float)
        self._flat = all(s.flat for s in self.surfaces)
        self._sliding = bool(np.any(self.friction_K > 0.0))
        self._normals = np.asarray([s.normal for s in self.surfaces]) if self._flat and self.surfaces else None

    @classmethod
    def for_cases(cls, cases: Sequence[Case], *, tasks: Sequence[Task], voltage_gain_V_per_Nm: np.ndarray
                  ) -> PaperController:
        """The controller of runs that share an arm layout, braces' sites and surfaces."""
        first = cases[0]
        surfaces = [b.surface for b in first.active_braces]
        for c in cases[1:]:
            if c.braced != first.braced or [b.surface for b in c.active_braces] != surfaces:
                raise CaseError("one controller batch needs the same braced flag and surfaces in every run")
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
        )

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
        qvel = state.qvel
        rdot = np.matmul(state.site_jac, qvel[:, None, :, None])[..., 0]        # (n, 1 + p, 3)
        l = np.zeros_like(qvel)
        for task in self.tasks:
            rows, e = task.evaluate(state, rdot)
            l += np.matmul(e[:, None, :], rows)[:, 0]
        target, err = self.tasks[0].target_and_error(state)
        if not self.braced:
            nan = np.full((qvel.shape[0], 0), np.nan)
            tau = l
            return Command(tau, self.voltage_gain_V_per_Nm * tau, np.zeros((len(qvel), 0, qvel.shape[1])), nan,
                           nan[..., None], np.zeros(len(qvel), dtype=int), target, err)
        jb = state.site_jac[:, 1:]                                                # (n, p, 3, nv)
        nrm = self.normals(state.site_pos_m[:, 1:])
        jc = np.matmul(nrm[:, :, None, :], jb)[:, :, 0]                           # (n, p, nv)
        b = solve_mass(jc)
        b_jb = np.matmul(b[:, :, None, None, :], np.swapaxes(jb, -1, -2)[:, None])[:, :, :, 0]   # (n, p, p, 3)
        big_a = np.matmul(b_jb, nrm[:, None, :, :, None])[..., 0]               # B J_c^T, (n, p, p)
        if self._sliding:
            big_a = big_a - np.matmul(b_jb, self._slip(nrm, rdot[:, 1:])[:, None, :, :, None])[..., 0] \
                * self.friction_K[:, None, :]
        a = np.matmul(b, state.bias[:, :, None])[..., 0] - np.sum(nrm * state.brace_jdot_qvel, axis=-1)
        if not self._flat:
            a = a - self._curvature(state.site_pos_m[:, 1:], rdot[:, 1:])
        bbt = np.matmul(b, np.swapaxes(b, -1, -2))
        rhs = a - np.matmul(big_a, self.force_N[:, :, None])[..., 0] - np.matmul(b, l[:, :, None])[..., 0]
        s = np.linalg.solve(bbt, rhs[..., None])
        tau = l + np.matmul(np.swapaxes(b, -1, -2), s)[..., 0]
        return Command(tau, self.voltage_gain_V_per_Nm * tau, b, a, big_a, rank(bbt), target, err)

    def _slip(self, nrm: np.ndarray, rdot: np.ndarray) -> np.ndarray:
        """Unit slip directions t_i of sliding braces, zero for sticking ones, (n, p, 3) [-]."""
        tangential = rdot - np.sum(rdot * nrm, axis=-1, keepdims=True) * nrm
        speed = np.linalg.norm(tangential, axis=-1, keepdims=True)
        sliding = speed > self.stick_speed_m_per_s[:, None]
        return np.divide(tangential, speed, out=np.zeros_like(tangential), where=sliding)

    def _curvature(self, pos: np.ndarray, rdot: np.ndarray) -> np.ndarray:
        return np.stack([s.curvature_term(pos[:, i], rdot[:, i]) for i, s in enumerate(self.surfaces)], axis=1)


def rank(bbt: np.ndarray) -> np.ndarray:
    """Numerical rank of B from B B^T, (n, p, p) -> (n,): singular values of B above
    :data:`RANK_RTOL` of the largest."""
    p = bbt.shape[-1]
    if p == 1:
        return (bbt[:, 0, 0] > 0.0).astype(int)
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(bbt), 0.0, None))
    return np.sum(sv > RANK_RTOL * sv[:, -1:], axis=-1)


def eq1_normal_force(command: Command, *, applied_torque_Nm: np.ndarray) -> np.ndarray:
    """Eq. 1 solved for the normal forces from the torque actually applied: A f = a - B tau, (n, p) [N]."""
    b_tau = np.matmul(command.B, applied_torque_Nm[:, :, None])[..., 0]
    return np.linalg.solve(command.A, (command.a - b_tau)[..., None])[..., 0]
