"""The paper's controller for n joints and p braces (Eqs. 16-19, 23-25), a pure computation.

State in (:class:`State`: joint state, MuJoCo's bias forces, site positions and Jacobians,
and M^-1 as an operator), torques, voltages and diagnostics out (:class:`Command`); it never
touches MjData. Every array has a leading batch axis (n runs), so one implementation serves
the single run (n = 1), the batched engine and the viewer.

With J_i the translational Jacobian of brace i's site (3 x n), n_i the unit surface normal at
it and H_i its curvature (:mod:`bracemj.core.surfaces`):

.. math::
    J_c = [n_i^T J_i]_i,\\quad B = J_c M^{-1},\\quad
    a = B(h + g + D\\dot q) - [n_i^T \\dot J_i \\dot q + \\dot r_i^T H_i \\dot r_i]_i,

.. math::
    A = B J_c^T - B J_t^T K,\\qquad A f_n = a - B\\tau \\;\\text{(Eq. 1)},

.. math::
    \\tau = B^+(a - A f_{nd}) + (I - B^+ B)\\,l
          = l + B^T (B B^T)^{-1} (a - A f_{nd} - B l),\\qquad v = K_v \\tau,

where J_t holds t_i^T J_i with t_i the unit slip direction of a sliding brace (zero while it
sticks, :data:`bracemj.core.case.STICK_SPEED_M_PER_S`), and l is the sum of the tasks' J^T e
(:mod:`bracemj.law.tasks`). B B^T is solved by factorization, never inverted. For the free arm,
tau = l. The law runs compiled (:mod:`bracemj.law.compiled`); this class holds its parameters
(:class:`~bracemj.law.params.LawParams`) and its tasks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from bracemj.core.case import Case
from bracemj.core.surfaces import Surface
from bracemj.errors import CaseError
from bracemj.law import kernels
from bracemj.law.compiled import LawState, bind, law_after_mass, law_before_mass, law_outputs
from bracemj.law.params import RANK_RTOL, LawParams, law_params
from bracemj.law.tasks import Task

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
        current_A: The motors' currents I, (n, nv) [A] (None: not measured; the contact law's
            current loop needs them).
    """

    time_s: float
    qpos: np.ndarray
    qvel: np.ndarray
    bias: np.ndarray
    site_pos_m: np.ndarray
    site_jac: np.ndarray
    brace_jdot_qvel: np.ndarray
    current_A: np.ndarray | None = None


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

    The law's parameters are one :class:`~bracemj.law.params.LawParams` (:attr:`params`, built
    once); the law itself is :mod:`bracemj.law.compiled`, which the engines call with
    the state they gather (:func:`bracemj.engine.kernels_step.control_step`) and :meth:`__call__`
    with a state gathered in Python.

    Attributes:
        braced: Force law on (True) or tau = l (False).
        surfaces: The braces' surfaces (shared by the batch).
        force_N: f_nd per run and brace, (n, p) [N].
        friction_K: K of Eq. 19 per run and brace, (n, p) [-].
        stick_speed_m_per_s: Per brace, (p,) [m/s].
        tasks: The tasks whose R^T e make up l; the first is the hand's point task.
        voltage_gain_V_per_Nm: K_v per run and motor, (n, nv) [V/(N m)].
        joint_friction_Nm: The joints' dry friction F (``frictionloss``) the law compensates,
            F tanh(q̇ / v_s) in its bias (:func:`bracemj.law.kernels.dry_friction`), (n, nv) [N m].
        contact_tangents: Per brace, the tangent rows (k_i, 3) [-] its contact law sets
            (:func:`bracemj.law.contact.contact_tangents`; none: the normal law).
        friction_mu: The braces' surfaces' mu per run, (n, p) [-] (the contact law's cone).
        current_loop: The contact law's current loop per run, (3, n, nv)
            (:func:`bracemj.law.contact.current_loop_gains`; None: v = K_v tau).
        params: The compiled law's parameters.
    """

    def __init__(self, *, braced: bool, surfaces: Sequence[Surface], force_N: np.ndarray, friction_K: np.ndarray,
                 stick_speed_m_per_s: np.ndarray, tasks: Sequence[Task], voltage_gain_V_per_Nm: np.ndarray,
                 n_sites: int, joint_friction_Nm: np.ndarray | None = None,
                 contact_tangents: Sequence[np.ndarray] = (), friction_mu: np.ndarray | None = None,
                 current_loop: np.ndarray | None = None) -> None:
        self.braced = braced
        self.surfaces = tuple(surfaces)
        self.force_N = _contiguous(force_N)
        self.friction_K = _contiguous(friction_K)
        self.stick_speed_m_per_s = _contiguous(stick_speed_m_per_s)
        self.tasks = tuple(tasks)
        self.voltage_gain_V_per_Nm = _contiguous(voltage_gain_V_per_Nm)
        self.n_sites = n_sites
        self.joint_friction_Nm = (np.zeros_like(self.voltage_gain_V_per_Nm) if joint_friction_Nm is None
                                  else _contiguous(joint_friction_Nm))
        self.contact_tangents = tuple(contact_tangents)
        self.friction_mu = np.zeros_like(self.force_N) if friction_mu is None else _contiguous(friction_mu)
        self.current_loop = None if current_loop is None else _contiguous(current_loop)
        self.params = self._law_params()
        self._before_mass = self._after_mass = None   # bound on first use (law.compiled.bind)

    def sync_params(self) -> None:
        """Write the controller's f_nd, K and its tasks' targets and gains, changed in place, into
        :attr:`params` in place (every holder of the parameter arrays, a bound compiled step
        included, sees them). Whether any K is non-zero (``sliding``) is fixed when built.

        Raises:
            CaseError: A K became non-zero in a controller built with every K zero.
        """
        fresh = self._law_params()
        if fresh.sliding and not self.params.sliding:
            raise CaseError("a sliding coefficient K > 0 needs a controller built with one (sliding law off)")
        for old, new in zip(self.params, fresh, strict=True):
            if isinstance(old, np.ndarray):
                old[...] = new

    def _law_params(self) -> LawParams:
        """The compiled law's parameters from the controller's attributes."""
        p = self.p
        return law_params(tasks=self.tasks, surfaces=self.surfaces[:p], force_N=self.force_N[:, :p],
                          friction_K=self.friction_K[:, :p], stick_speed_m_per_s=self.stick_speed_m_per_s[:p],
                          voltage_gain_V_per_Nm=self.voltage_gain_V_per_Nm, n_sites=self.n_sites,
                          joint_friction_Nm=self.joint_friction_Nm,
                          contact_tangents=self.contact_tangents if p else (), friction_mu=self.friction_mu[:, :p],
                          current_loop=self.current_loop if p else None)

    @classmethod
    def for_cases(cls, cases: Sequence[Case], *, tasks: Sequence[Task], voltage_gain_V_per_Nm: np.ndarray,
                  joint_friction_Nm: np.ndarray | None = None, contact_tangents: Sequence[np.ndarray] = (),
                  current_loop: np.ndarray | None = None) -> PaperController:
        """The controller of runs that share an arm layout, braces' sites and surfaces;
        ``joint_friction_Nm`` (n, nv) [N m] the joints' dry friction it compensates (None: none),
        ``contact_tangents`` the contact law's tangent rows per brace (empty: the normal law),
        ``current_loop`` (3, n, nv) the contact law's current loop (None: v = K_v tau)."""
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
            joint_friction_Nm=joint_friction_Nm,
            contact_tangents=contact_tangents,
            current_loop=current_loop,
            friction_mu=_stacked(cases, lambda c: [b.friction for b in c.active_braces]).reshape(len(cases), p),
        )

    def free(self) -> PaperController:
        """The same tasks with the force law off (tau = l)."""
        return PaperController(braced=False, surfaces=(), force_N=self.force_N[:, :0],
                               friction_K=self.friction_K[:, :0], stick_speed_m_per_s=np.zeros(0), tasks=self.tasks,
                               voltage_gain_V_per_Nm=self.voltage_gain_V_per_Nm, n_sites=self.n_sites,
                               joint_friction_Nm=self.joint_friction_Nm)

    @property
    def task_rows(self) -> int:
        """Number of the tasks' rows R (the linear tasks' and the curved tangential tasks')."""
        return self.params.w.shape[0] + (0 if self.params.curved is None else self.params.curved.rows)

    @property
    def p(self) -> int:
        """Number of braces under force control."""
        return len(self.surfaces) if self.braced else 0

    def normals(self, brace_pos_m: np.ndarray) -> np.ndarray:
        """Unit surface normals at the brace sites, (n, p, 3) [-]."""
        return np.stack([s.normal_at(brace_pos_m[:, i]) for i, s in enumerate(self.surfaces)], axis=1)

    def __call__(self, state: State, solve_mass: MassSolver) -> Command:
        """The law (:mod:`bracemj.law.compiled`) at a state gathered in Python, B = J_c M^-1 by
        ``solve_mass`` (the engines gather their state and solve in the compiled call instead)."""
        n, nv = state.qvel.shape
        p = self.p
        c = _contiguous
        if self.params.current_loop is not None and state.current_A is None:
            raise CaseError("the contact law's current loop needs the motors' currents (State.current_A)")
        current = _NO_CURRENT if state.current_A is None else c(state.current_A)
        law_state = LawState(c(state.qpos), c(state.qvel), c(state.bias), c(state.site_pos_m), c(state.site_jac),
                             _site_jdot_qvel(state), _NO_MASS, _NO_MASS, _NO_INDEX, _NO_INDEX, _NO_INDEX, current)
        out = law_outputs(n=n, nv=nv, p=p)
        t = float(state.time_s)
        if self._before_mass is None:
            self._before_mass = bind(law_before_mass, t, self.params, law_state, out)
        terms = self._before_mass(t, self.params, law_state, out)
        if p:
            b = solve_mass(terms[-1])   # J_c M^-1 of every row (the contact law's tangents too)
            if b.shape[1] == p:
                out.b[:] = b
                b = out.b
            b = _contiguous(b)
            if self._after_mass is None:
                self._after_mass = bind(law_after_mass, self.params, law_state, terms, b, out)
            self._after_mass(self.params, law_state, terms, b, out)
        return Command(out.tau, out.volt, out.b, out.a, out.big_a, out.rank, out.target, out.err)


#: The mass arrays of a state whose caller applies M^-1 (:func:`bracemj.law.compiled.law_before_mass`).
_NO_MASS = np.zeros((1, 0))
#: The currents of a state that has none (read only by the contact law's current loop).
_NO_CURRENT = np.zeros((1, 0))
#: The empty index arrays of a state whose M^-1 is given (no ``qLD`` structure).
_NO_INDEX = np.zeros(0, dtype=np.int64)


def _site_jdot_qvel(state: State) -> np.ndarray:
    """J̇ q̇ of every site, (n, S, 3): the hand's (row 0) is not read by the law (zero here)."""
    n = state.qvel.shape[0]
    return _contiguous(np.concatenate([np.zeros((n, 1, 3)), state.brace_jdot_qvel], axis=1))


def _contiguous(x: np.ndarray) -> np.ndarray:
    """``x`` as a C-contiguous float64 array (itself if it is one): what the kernels take."""
    return np.ascontiguousarray(x, dtype=float)


def rank(jc: np.ndarray, brace_jac: np.ndarray) -> np.ndarray:
    """Numerical rank of B = J_c M^-1, which is that of J_c (M is invertible), (n,).

    A singular value of J_c counts while it exceeds :data:`RANK_RTOL` times the largest
    Frobenius norm of the braces' site Jacobians, so a single brace whose site cannot move
    along its normal (p = 1) is caught as well as dependent rows (p > 1).

    Args:
        jc: J_c, (n, p, nv) [m/rad].
        brace_jac: The brace sites' translational Jacobians, (n, p, 3, nv) [m/rad].
    """
    out = np.empty(jc.shape[0], dtype=np.int64)
    kernels.rank(_contiguous(jc), _contiguous(brace_jac), RANK_RTOL, out)
    return out


def eq1_normal_force(command: Command, *, applied_torque_Nm: np.ndarray) -> np.ndarray:
    """Eq. 1 solved for the normal forces from the torque actually applied: A f = a - B tau, (n, p) [N]."""
    rhs = command.a - np.matmul(command.B, applied_torque_Nm[:, :, None])[..., 0]
    if rhs.shape[1] == 1:
        return rhs / command.A[:, 0]
    return np.linalg.solve(command.A, rhs[..., None])[..., 0]
