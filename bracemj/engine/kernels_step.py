"""One controlled step in one compiled call (numba): the state gathered from MjData's arrays,
the law, ``ctrl``; for one run or a batch.

:func:`control_step` is what :class:`bracemj.engine.loop.ClosedLoop` (a batch of one run, views
of its MjData) and :class:`bracemj.engine.batch.BatchEngine` (a ``mujoco.batch.Batch``'s bound
arrays) call once per step: it copies q, q̇, the sites' positions and their trees' centres of
mass and the bias forces out of MjData's arrays, builds the sites' Jacobians and J̇ q̇ from
``cdof`` and ``cdof_dot`` (:func:`bracemj.law.kernels.site_jacobians`), runs the law
(:mod:`bracemj.law.compiled`, B from MuJoCo's factorization ``qLD``) and sets ``ctrl``
to the voltages of every run whose B kept its rank. Its arguments are the
:class:`~bracemj.engine.state.StateLayout`, :class:`~bracemj.engine.state.DataArrays`,
:class:`~bracemj.law.params.LawParams`, :class:`~bracemj.engine.state.GatheredState` and
:class:`~bracemj.law.compiled.LawOut` of the caller, bound once (:func:`bracemj.law.compiled.bind`).
"""

from __future__ import annotations

import numba
import numpy as np

from bracemj.law import kernels
from bracemj.law.compiled import LawState, force_torque, task_torque

_JIT = kernels._JIT


@numba.njit(**{**_JIT, "inline": "always"})   # (into its one entry point, bracemj.engine.block.run_block)
def control_step(time_s, layout, data, params, gathered, out):  # pragma: no cover - compiled
    """The state of every run gathered from ``data``, the law at it, ``ctrl`` set where rank(B) = p.

    Args:
        time_s: t [s].
        layout, data, params, gathered, out: The named structures (see the module).

    Returns:
        The number of runs whose rank(B) < p (their ``ctrl`` is left as it was).
    """
    lay, d, g, o, prm = layout, data, gathered, out, params
    n, ns, nv = d.qvel.shape[0], lay.sites.shape[0], d.qvel.shape[1]
    tree_com = np.empty((n, ns, 3))
    for r in range(n):
        for j in range(d.qpos.shape[1]):
            g.qpos[r, j] = d.qpos[r, j]
        for s in range(ns):
            for c in range(3):
                g.site_pos[r, s, c] = d.site_xpos[r, lay.sites[s], c]
                tree_com[r, s, c] = d.subtree_com[r, lay.roots[s], c]
        for j in range(nv):
            g.qvel[r, j] = d.qvel[r, j]
            g.bias[r, j] = d.qfrc_bias[r, j] - d.qfrc_passive[r, j]
        for j in range(d.act.shape[1]):
            g.current[r, j] = d.act[r, j]
    kernels.site_jacobians(lay.chain, d.cdof, d.cdof_dot, tree_com, g.site_pos, g.qvel, g.jac, g.jdot_qvel)
    state = LawState(g.qpos, g.qvel, g.bias, g.site_pos, g.jac, g.jdot_qvel, d.qld, d.qld_diag_inv, lay.rowadr,
                     lay.rownnz, lay.colind, g.current)
    l, rdot, nrm, curvature, jc = task_torque(time_s, prm, state, o, prm.curved, prm.posture, prm.contact)
    p, lost = o.b.shape[1], 0
    if p:   # B straight into the output under the normal law; the contact law's tangent rows too
        b = o.b if jc.shape[1] == p else kernels.unspecialized(np.empty(jc.shape))
        kernels.ld_solve(lay.rowadr, lay.rownnz, lay.colind, d.qld, d.qld_diag_inv, jc, b)
        force_torque(prm, state, l, rdot, nrm, curvature, jc, b, o, prm.joint_friction, prm.contact,
                     prm.current_loop)
    for r in range(n):
        if o.rank[r] < p:
            lost += 1
        else:
            for j in range(o.volt.shape[1]):
                d.ctrl[r, j] = o.volt[r, j]
    return lost
