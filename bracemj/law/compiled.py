r"""The control law, compiled (numba): the one implementation of its whole sequence.

The law runs, for every run of a batch at one gathered state (:class:`LawState`) and the law's
parameters (:class:`bracemj.law.params.LawParams`), in three calls: :func:`task_torque`
(stages 1-5), the mass solve (6) and :func:`force_torque` (7):

1. the linear tasks' rows R = W J, their PD forces and l = R^T e
   (:func:`bracemj.law.kernels.task_terms`);
2. the tangential tasks on curved surfaces (:func:`bracemj.law.kernels.curved_task_terms`);
3. the posture task, projected off the rows of all tasks before it
   (:func:`bracemj.law.kernels.posture_torque`);
4. the free arm (p = 0): tau = l;
5. the braces' normals n_i, curvature terms and J_c = [n_i^T J_i]_i
   (:func:`bracemj.law.kernels.surface_normal`, :func:`~bracemj.law.kernels.surface_curvature`);
6. the mass solve B = J_c M^-1, by MuJoCo's factorization ``qLD``
   (:func:`bracemj.law.kernels.ld_solve`);
7. the force law (Eqs. 17-19, 25; :func:`bracemj.law.kernels.force_law`), with the joints' dry
   friction as the law models it (:func:`bracemj.law.kernels.dry_friction`) in its bias where
   the model file states any (``LawParams.joint_friction``), or the contact law
   (``LawParams.contact``: the tangential forces set too, :func:`_contact_torque`).

The curved tasks, the posture task, the dry friction and the contact law are chosen by type:
their fields of ``LawParams`` are None where a case has none, and numba drops a branch on
``x is None`` of an argument x typed None before it types the rest, so the paper's case
compiles none of their code (numba compiles a function once per signature; the
specialization for None arguments holds only what the case uses). Both force laws call
:func:`bracemj.law.kernels.force_law` with the same argument types
(:func:`bracemj.law.kernels.unspecialized`): one compiled force law.
8. the voltage: v = K_v tau, or under the contact law its current loop
   (:func:`bracemj.law.contact.current_loop_voltage`; ``LawParams.current_loop``, None: v = K_v tau).

Two compiled callers run them: :func:`bracemj.engine.kernels_step.control_step` gathers the state
from MjData's arrays first and solves with ``qLD`` (the single run, the batched engine), and
:meth:`bracemj.law.controller.PaperController.__call__` runs its two halves around the mass
solve of its caller (:func:`law_before_mass`, :func:`law_after_mass`) on a state gathered in
Python. ``bracemj.law.reference`` is the same
law in Python, for the tests only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numba
import numpy as np

from bracemj.core.jit import compile_notice
from bracemj.law import kernels
from bracemj.law.contact import current_loop_voltage

_JIT = kernels._JIT


def bind(dispatcher, *args) -> Callable:
    """``dispatcher``'s compiled function for arguments like ``args``, compiled (or loaded from
    numba's on-disk cache) now, called afterwards without numba's per-call type dispatch.

    Every array is typed with any layout and writable (:func:`_any_layout`), so one MjData's
    contiguous views and a ``Batch``'s strided or read-only bound arrays share one compiled
    function. The caller passes arguments of those kinds on every call (arrays bound once, a
    float time): the entry point does not check them. Where it had to compile, a
    :class:`~bracemj.core.jit.CompileNotice` says so and for how long.
    """
    with compile_notice(dispatcher, what="the control law"):
        return dispatcher.compile(tuple(_any_layout(numba.typeof(a)) for a in args))


def _any_layout(t: numba.types.Type) -> numba.types.Type:
    """``t`` with every array in it of layout 'A' and writable (the law writes only its outputs)."""
    if isinstance(t, numba.types.Array):
        return numba.types.Array(t.dtype, t.ndim, "A")
    if isinstance(t, numba.types.BaseNamedTuple):
        return numba.types.NamedTuple([_any_layout(x) for x in t.types], t.instance_class)
    if isinstance(t, numba.types.BaseTuple):
        return numba.types.Tuple([_any_layout(x) for x in t.types])
    return t


class LawState(NamedTuple):
    """The state the law reads, for n runs of S sites (the hand, then the braces).

    Attributes:
        qpos: (n, nq) [rad or m].
        qvel: (n, nv) [rad/s or m/s].
        bias: h + g + D qdot = ``qfrc_bias - qfrc_passive``, (n, nv) [N m].
        site_pos: The sites' positions, (n, S, 3) [m].
        jac: Their translational Jacobians, (n, S, 3, nv) [m/rad].
        jdot_qvel: Their J̇ q̇, (n, S, 3) [m/s^2].
        qld, qld_diag_inv: MuJoCo's ``qLD`` and ``qLDiagInv``, (n, nM), (n, nv) (read by
            :func:`bracemj.engine.kernels_step.control_step` only: :func:`law_before_mass` leaves the
            mass solve to its caller).
        rowadr, rownnz, colind: The model's ``M_rowadr``, ``M_rownnz``, ``M_colind`` (of ``qLD``).
        current: The motors' currents I, (n, nv) [A] (MuJoCo's ``act``; read by the contact law's
            current loop only, :func:`bracemj.law.contact.current_loop_voltage`).
    """

    qpos: np.ndarray
    qvel: np.ndarray
    bias: np.ndarray
    site_pos: np.ndarray
    jac: np.ndarray
    jdot_qvel: np.ndarray
    qld: np.ndarray
    qld_diag_inv: np.ndarray
    rowadr: np.ndarray
    rownnz: np.ndarray
    colind: np.ndarray
    current: np.ndarray


class LawOut(NamedTuple):
    """The law's outputs for n runs (the fields of :class:`bracemj.law.controller.Command`).

    Attributes:
        tau: (n, nv) [N m] (NaN for a run with p > 1 whose B lost rank).
        volt: v = K_v tau (the contact law: its current loop's), (n, nv) [V].
        target: r_d(t), (n, 3) [m].
        err: ||r_d - r|| along the hand's rows, (n,) [m].
        b: B = J_c M^-1, (n, p, nv) [1/(kg m)].
        a: (n, p) [m/s^2].
        big_a: A, (n, p, p) [1/kg].
        rank: rank(B), (n,).
    """

    tau: np.ndarray
    volt: np.ndarray
    target: np.ndarray
    err: np.ndarray
    b: np.ndarray
    a: np.ndarray
    big_a: np.ndarray
    rank: np.ndarray


def law_outputs(*, n: int, nv: int, p: int) -> LawOut:
    """Zeroed :class:`LawOut` arrays for n runs, nv joints and p braces."""
    z = np.zeros
    return LawOut(z((n, nv)), z((n, nv)), z((n, 3)), z(n), z((n, p, nv)), z((n, p)), z((n, p, p)),
                  z(n, dtype=np.int64))


@numba.njit(**_JIT)
def task_torque(time_s, params, state, out, curved, posture, contact):  # pragma: no cover - compiled
    """The law up to the mass solve: the tasks' torque l (n, nv) [N m] and J q̇ (n, S, 3) [m/s];
    for p > 0 the braces' normals (n, p, 3), curvature terms (n, p) [m/s^2] and J_c (n, p, nv)
    [m/rad], followed by the contact law's tangent rows; for p = 0 (the free arm) tau = l is
    written into ``out``. ``curved``, ``posture`` and ``contact`` are those fields of ``params``
    (None: compiled without)."""
    prm, s = params, state
    n, ns, nv = s.jac.shape[0], s.jac.shape[1], s.jac.shape[3]
    k, p = prm.w.shape[0], prm.surfaces.shape[0]
    rows = np.empty((n, k + (0 if curved is None else curved.rows), nv))
    e, l, rdot = np.empty((n, k)), np.empty((n, nv)), np.empty((n, ns, 3))
    kernels.task_terms(prm.w, prm.k_hand, s.jac, s.site_pos, s.qvel, time_s, prm.omega, prm.reference,
                       prm.gains, prm.circle, rows, e, l, out.target, out.err, rdot)
    if curved is not None:
        kernels.curved_task_terms(curved.sites, curved.geometry, curved.target, curved.gains, s.jac, s.site_pos, rdot,
                                  k, rows, l)
    if posture is not None:   # last: l + (I - R^+ R) raw over the rows of all the others
        projected = np.empty((n, nv))
        kernels.posture_torque(posture.qref, posture.gains[0], posture.gains[1], s.qpos, s.qvel, rows, posture.rtol,
                               projected)
        for r in range(n):
            for j in range(nv):
                l[r, j] = l[r, j] + projected[r, j]
    for r in range(n):   # the hand task's bias feedforward (gravity compensation), unprojected
        if prm.bias_gain[r] != 0.0:
            for j in range(nv):
                l[r, j] = l[r, j] + prm.bias_gain[r] * s.bias[r, j]
    m = 0 if contact is None else contact.tangent_dirs.shape[0]   # the contact law's tangent rows,
    rows_c = p + m if p else 0                                    # after the normal ones
    nrm, curvature, jc = np.empty((n, rows_c, 3)), np.empty((n, rows_c)), np.empty((n, rows_c, nv))
    if p == 0:
        for r in range(n):
            out.rank[r] = 0
            for j in range(nv):
                out.tau[r, j] = l[r, j]
                out.volt[r, j] = prm.gain[r, j] * l[r, j]
    else:
        _constraint_rows(prm.surfaces, s.site_pos, s.jac, rdot, nrm[:, :p], curvature[:, :p], jc[:, :p])
        if contact is not None:
            kernels.tangent_rows(contact.tangent_dirs, contact.tangent_brace, s.jac, nrm, curvature, jc, p)
    return l, rdot, nrm, curvature, jc


@numba.njit(**_JIT)
def force_torque(params, state, l, rdot, nrm, curvature, jc, b, out, friction, contact,  # pragma: no cover
                 current_loop):
    """The force law (:func:`bracemj.law.kernels.force_law`) after the mass solve, ``b`` = J_c M^-1
    of all the rows of ``jc`` (``out.b`` itself under the normal law); ``friction`` and
    ``contact`` and ``current_loop`` are ``params.joint_friction``, ``params.contact`` and
    ``params.current_loop`` (None: compiled without)."""
    prm = params
    p = out.b.shape[1]
    bias = state.bias
    if friction is not None:   # the law's model of the joints' dry friction in its bias (kernels.dry_friction)
        comp = np.empty(bias.shape)
        kernels.dry_friction(state.qvel, friction, prm.friction_speed, comp)
        bias = bias + comp
    if contact is None:
        kernels.force_law(b, jc, 0, l, bias, state.jdot_qvel[:, 1:], nrm, curvature, prm.force[0], prm.force[1],
                          prm.sliding, prm.stick_speed, rdot, state.jac, prm.rank_rtol, prm.gain, out.tau, out.volt,
                          out.a, out.big_a, out.rank)
    else:
        _contact_torque(prm, contact, state, l, rdot, nrm, curvature, jc, b, bias, out)
    if friction is not None:   # a restored to the physical one (Eq. 1's prediction adds the friction MuJoCo applied)
        n, nv = out.b.shape[0], out.b.shape[2]
        for r in range(n):
            for i in range(p):
                for j in range(nv):
                    out.a[r, i] -= out.b[r, i, j] * comp[r, j]
    if current_loop is not None:   # the contact law's voltage stage
        current_loop_voltage(current_loop, state.qvel, state.current, out.tau, out.volt)


@numba.njit(**_JIT)
def _contact_torque(prm, contact, state, l, rdot, nrm, curvature, jc, b, bias, out):  # pragma: no cover - compiled
    """The contact law (``contact``: :class:`bracemj.law.params.ContactParams`): Eq. 25 on the
    normal and tangent rows, the normal forces at f_nd and the tangential ones at
    :func:`bracemj.law.kernels.contact_targets`, no sliding friction (the contact sticks); B, a,
    A of the normal rows out, the tangent rows eliminated (:func:`bracemj.law.kernels.normal_schur`)."""
    n, rows, nv = b.shape
    p = out.b.shape[1]
    force = np.empty((n, rows))
    jdot = np.empty((n, rows, 3))
    row_jac = np.empty((n, 1 + rows, 3, nv))   # each row's site Jacobian (the rank's scale)
    for r in range(n):
        for q in range(rows):
            site = 1 + (q if q < p else contact.tangent_brace[q - p])
            for c in range(3):
                jdot[r, q, c] = state.jdot_qvel[r, site, c]
                for j in range(nv):
                    row_jac[r, 1 + q, c, j] = state.jac[r, site, c, j]
        for i in range(p):
            force[r, i] = prm.force[0, r, i]
    kernels.contact_targets(contact.tangent_dirs, contact.tangent_brace, contact.tangent_target,
                            contact.tangent_gains, contact.cone_limit, state.site_pos, rdot, force, p)
    a, big_a, rank = np.empty((n, rows)), np.empty((n, rows, rows)), np.empty(n, dtype=np.int64)
    g = kernels.unspecialized   # the normal law's argument types (one compiled force_law)
    kernels.force_law(b, jc, 0, l, bias, g(jdot), nrm, curvature, g(force), g(np.zeros((n, rows))), g(False),
                      g(np.zeros(rows)), rdot, g(row_jac), prm.rank_rtol, prm.gain, out.tau, out.volt, g(a), g(big_a),
                      g(rank))
    kernels.normal_schur(b, a, big_a, p, out.b, out.a, out.big_a)
    for r in range(n):
        out.rank[r] = rank[r] - (rows - p)


@numba.njit(**_JIT)
def _constraint_rows(surfaces, site_pos, jac, rdot, nrm, curvature, jc):  # pragma: no cover - compiled
    """Per run and brace i (site 1 + i): n_i, rdot_i^T H_i rdot_i and the row n_i^T J_i of J_c."""
    n, p, nv = jc.shape
    for r in range(n):
        for i in range(p):
            dist = kernels.surface_normal(surfaces[i], site_pos[r, 1 + i], nrm[r, i])
            curvature[r, i] = kernels.surface_curvature(surfaces[i], nrm[r, i], dist, rdot[r, 1 + i])
            for j in range(nv):
                jc[r, i, j] = 0.0
            for c in range(3):   # a normal's zero components are skipped (a plane's rows stay exact)
                nc = nrm[r, i, c]
                if nc != 0.0:
                    for j in range(nv):
                        jc[r, i, j] += nc * jac[r, 1 + i, c, j]


@numba.njit(**_JIT)
def law_before_mass(time_s, params, state, out):  # pragma: no cover - compiled
    """:func:`task_torque` as an entry point (:func:`bind`), for a state gathered in Python whose
    caller applies M^-1 itself."""
    return task_torque(time_s, params, state, out, params.curved, params.posture, params.contact)


@numba.njit(**_JIT)
def law_after_mass(params, state, terms, b, out):  # pragma: no cover - compiled
    """:func:`force_torque` as an entry point, ``terms`` those :func:`law_before_mass` returned and
    ``b`` = J_c M^-1 of their J_c."""
    l, rdot, nrm, curvature, jc = terms
    force_torque(params, state, l, rdot, nrm, curvature, jc, b, out, params.joint_friction, params.contact,
                 params.current_loop)
