"""The arm's state from MuJoCo's arrays, for one run or a batch: what the law reads of the model
(:class:`StateLayout`: which dofs move each site, their trees' roots, ``qLD``'s sparsity), the
MjData arrays it is gathered from (:class:`DataArrays`, with a leading run axis: one MjData's
views or a ``mujoco.batch.Batch``'s bound arrays), and the gathered state's buffers
(:class:`GatheredState`). :func:`bracemj.engine.kernels_step.control_step` gathers and runs the law
in one compiled call; :func:`site_jacobians` and :func:`mass_ld_kernel_solver` are its stages
for a state held in Python."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from bracemj.errors import ModelError
from bracemj.law import kernels

#: Joint types with one dof whose J̇ is in ``cdof_dot`` (hinge and slide).
_PLAIN_DOF = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


class StateLayout(NamedTuple):
    """What the compiled step reads of a model for the S sites (the hand, then the braces).

    Attributes:
        chain: :func:`dof_chains`, (S, nv).
        roots: :func:`tree_roots`, (S,).
        sites: The site ids, (S,).
        rowadr, rownnz, colind: The model's ``M_rowadr``, ``M_rownnz``, ``M_colind``.
    """

    chain: np.ndarray
    roots: np.ndarray
    sites: np.ndarray
    rowadr: np.ndarray
    rownnz: np.ndarray
    colind: np.ndarray


class DataArrays(NamedTuple):
    """The MjData arrays the state is gathered from and ``ctrl`` it sets, each (n, ...)."""

    qpos: np.ndarray
    qvel: np.ndarray
    qld: np.ndarray
    qld_diag_inv: np.ndarray
    qfrc_bias: np.ndarray
    qfrc_passive: np.ndarray
    cdof: np.ndarray
    cdof_dot: np.ndarray
    subtree_com: np.ndarray
    site_xpos: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray


#: MjData's names of :class:`DataArrays`' fields.
DATA_FIELDS = ("qpos", "qvel", "qLD", "qLDiagInv", "qfrc_bias", "qfrc_passive", "cdof", "cdof_dot", "subtree_com",
               "site_xpos", "act", "ctrl")


class GatheredState(NamedTuple):
    """The state as gathered (the law's :class:`~bracemj.law.compiled.LawState` without M), n runs.

    Attributes:
        qpos: (n, nq) [rad]; qvel: (n, nv) [rad/s] (copies: MjData's move on with the next step).
        bias: qfrc_bias - qfrc_passive, (n, nv) [N m].
        site_pos: (n, S, 3) [m]; jac: (n, S, 3, nv) [m/rad]; jdot_qvel: (n, S, 3) [m/s^2].
        current: The motors' currents (MuJoCo's ``act``), (n, na) [A].
    """

    qpos: np.ndarray
    qvel: np.ndarray
    bias: np.ndarray
    site_pos: np.ndarray
    jac: np.ndarray
    jdot_qvel: np.ndarray
    current: np.ndarray


def state_layout(model: mujoco.MjModel, sites: Sequence[int]) -> StateLayout:
    """The :class:`StateLayout` of ``sites`` (the hand's, then the braces').

    Raises:
        ModelError: Ball or free joints (see :func:`dof_chains`).
    """
    ints = [np.ascontiguousarray(x, dtype=np.int64) for x in (tree_roots(model, sites), sites, model.M_rowadr,
                                                               model.M_rownnz, model.M_colind)]
    return StateLayout(np.ascontiguousarray(dof_chains(model, sites), dtype=float), *ints)


def data_arrays(data: mujoco.MjData) -> DataArrays:
    """One MjData's arrays as a batch of one run: views (1, ...), valid for the data's life."""
    return DataArrays(*(getattr(data, name)[None] for name in DATA_FIELDS))


def batch_arrays(fields: dict[str, np.ndarray], index: slice = slice(None)) -> DataArrays:
    """A ``mujoco.batch.Batch``'s bound arrays (by MjData name) of the runs ``index``."""
    return DataArrays(*(fields[name][index] for name in DATA_FIELDS))


def gathered_buffers(*, n: int, nq: int, nv: int, na: int, sites: int) -> GatheredState:
    """Zeroed :class:`GatheredState` buffers for n runs (na: the motors with a current state)."""
    z = np.zeros
    return GatheredState(z((n, nq)), z((n, nv)), z((n, nv)), z((n, sites, 3)), z((n, sites, 3, nv)), z((n, sites, 3)),
                         z((n, na)))


def tree_roots(model: mujoco.MjModel, sites: Sequence[int]) -> np.ndarray:
    """The root body of each site's tree, whose ``subtree_com`` MuJoCo's ``cdof`` of that tree
    are taken about, (S,)."""
    return np.array([model.body_rootid[model.site_bodyid[s]] for s in sites], dtype=int)


def dof_chains(model: mujoco.MjModel, sites: Sequence[int]) -> np.ndarray:
    """Which dofs move each site: 1.0 where dof i is in site s's chain, else 0.0, (S, nv).

    The chain is walked as ``mj_jac`` walks it: from the site's body, or its nearest ancestor
    with dofs, along ``dof_parentid``.

    Raises:
        ModelError: The model has ball or free joints (their quaternion dofs' J̇ is not in
            ``cdof_dot``; the batched engine takes hinge and slide joints only).
    """
    other = sorted({mujoco.mjtJoint(int(t)).name[6:].lower() for t in model.jnt_type if int(t) not in _PLAIN_DOF})
    if other:
        raise ModelError(f"the batched engine takes hinge and slide joints only; the model has {', '.join(other)} "
                         "joints (their J̇ is not in cdof_dot)")
    chain = np.zeros((len(sites), model.nv))
    for s, site in enumerate(sites):
        body = int(model.site_bodyid[site])
        while body and not model.body_dofnum[body]:
            body = int(model.body_parentid[body])
        dof = int(model.body_dofadr[body] + model.body_dofnum[body]) - 1 if body else -1
        while dof >= 0:
            chain[s, dof] = 1.0
            dof = int(model.dof_parentid[dof])
    return chain


def site_jacobians(chain: np.ndarray, *, cdof: np.ndarray, cdof_dot: np.ndarray, tree_com: np.ndarray,
                   site_pos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translational Jacobians and J̇ q̇ of sites, over a leading axis of runs.

    MuJoCo's motion axes ``cdof`` = (w_i, v_i) of dof i are expressed at the centre of mass c
    of the site's tree (``subtree_com`` of its root body, :func:`tree_roots`). With o = p - c
    the site's offset and the sums over the dofs i of the site's chain (``mj_jac``, ``mj_jacDot``):

    .. math::
        J_i = v_i + w_i \\times o,\\qquad
        \\dot J \\dot q = \\sum_i \\dot q_i(\\dot v_i + \\dot w_i \\times o + w_i \\times \\dot p)
                      = \\dot V + \\dot W \\times o + W \\times \\dot p,

    where (W, V) = Σ q̇_i (w_i, v_i) is the body's ``cvel``, (Ẇ, V̇) = Σ q̇_i ``cdof_dot``_i,
    and ṗ = V + W × o = J q̇ the site's velocity.

    Args:
        chain: From :func:`dof_chains`, (S, nv).
        cdof: (n, nv, 6) [rad/rad; m/rad] (angular, then linear).
        cdof_dot: (n, nv, 6), their time derivatives [1/s; m/s].
        tree_com: c of each site's tree, ``subtree_com[:, tree_roots(...)]``, (n, S, 3) [m].
        site_pos: The sites' positions p, ``site_xpos[:, sites]``, (n, S, 3) [m].
        qvel: (n, nv) [rad/s or m/s].

    Returns:
        (J (n, S, 3, nv) [m/rad], J̇ q̇ (n, S, 3) [m/s^2]), computed by
        :func:`bracemj.law.kernels.site_jacobians`.
    """
    n, ns, nv = qvel.shape[0], chain.shape[0], qvel.shape[1]
    jac, jdot_qvel = np.empty((n, ns, 3, nv)), np.empty((n, ns, 3))
    c = np.ascontiguousarray
    kernels.site_jacobians(c(chain, dtype=float), c(cdof), c(cdof_dot), c(tree_com), c(site_pos), c(qvel), jac,
                           jdot_qvel)
    return jac, jdot_qvel


def mass_ld_kernel_solver(model: mujoco.MjModel):
    """A batched solver of M x = rhs with MuJoCo's factorization M = L^T D L, for k rows per run,
    compiled (:func:`bracemj.law.kernels.ld_solve`; no inverse formed).

    MuJoCo 4 stores ``qLD`` in the CSR layout of ``M`` (``M_rownnz``, ``M_rowadr``,
    ``M_colind``): row i holds the off-diagonal entries L_ij (j < i, unit diagonal implied)
    followed by D_i; ``qLDiagInv`` holds 1 / D_i. The kernel runs the three sweeps of
    ``mj_solveLD`` over a leading batch axis:

    .. math::
        x \\leftarrow L^{-T} x,\\qquad x \\leftarrow D^{-1} x,\\qquad x \\leftarrow L^{-1} x .

    Args:
        model: Any model of the batch (only its sparsity pattern is read).

    Returns:
        ``solve(qld, qld_diag_inv, rows) -> x``: ``qld`` (n, nM), ``qld_diag_inv`` (n, nv) the
        bound ``qLD`` and ``qLDiagInv``, ``rows`` (n, k, nv); x is a new (n, k, nv) array with
        M x_j = rows_j for each run and row.
    """
    structure = tuple(np.ascontiguousarray(a, dtype=np.int64) for a in (model.M_rowadr, model.M_rownnz,
                                                                        model.M_colind))

    def solve(qld: np.ndarray, qld_diag_inv: np.ndarray, rows: np.ndarray) -> np.ndarray:
        c = np.ascontiguousarray
        out = np.empty(rows.shape)
        kernels.ld_solve(*structure, c(qld, dtype=float), c(qld_diag_inv, dtype=float), c(rows, dtype=float), out)
        return out

    return solve

# --- Validation (bracemj.validate): constraint internals and point Jacobians. ---------------
