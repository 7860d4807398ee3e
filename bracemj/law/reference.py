"""The paper's law in Python, stage by stage: the reference the compiled law
(:mod:`bracemj.law.compiled`) is tested against (``tests/test_law_reference.py``); nothing
else calls it.

The curved surfaces' normals and curvature terms come from :mod:`bracemj.core.surfaces`, the
curved tangential tasks and the posture task evaluate themselves (:mod:`bracemj.law.tasks`),
J_c and the task rows are NumPy products, and M^-1 is applied by the given solver; only the
linear tasks' terms and Eq. 25's small solve are the kernels of :mod:`bracemj.law.kernels`.
"""

from __future__ import annotations

import numpy as np

from bracemj.law import kernels
from bracemj.law.controller import Command, MassSolver, PaperController, State


def _c(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float)


def reference_command(controller: PaperController, state: State, solve_mass: MassSolver) -> Command:
    """The command of ``controller``'s law at ``state``, computed in Python (see the module)."""
    prm = controller.params
    n, nv = state.qvel.shape
    k, p, ns = prm.w.shape[0], controller.p, controller.n_sites
    site_jac, qvel = _c(state.site_jac), _c(state.qvel)
    rows = np.empty((n, k, nv))
    e, l, target, err, rdot = np.empty((n, k)), np.empty((n, nv)), np.empty((n, 3)), np.empty(n), np.empty((n, ns, 3))
    kernels.task_terms(prm.w, prm.k_hand, site_jac, _c(state.site_pos_m), qvel, float(state.time_s),
                       prm.omega, prm.reference, prm.gains, prm.circle, rows, e, l, target, err, rdot)
    prior = rows
    for task in controller.tasks:
        if task.linear:
            continue
        rows_g, e_g = task.evaluate(state, rdot, prior)
        # Rows None: a joint-space task (the posture, last), e a joint torque.
        l = l + (e_g if rows_g is None else np.matmul(e_g[:, None, :], rows_g)[:, 0])
        if rows_g is not None:
            prior = np.concatenate([prior, rows_g], axis=1)
    l = l + prm.bias_gain[:, None] * state.bias   # the hand task's gravity compensation
    if not p:
        return Command(l, controller.voltage_gain_V_per_Nm * l, np.zeros((n, 0, nv)), np.zeros((n, 0)),
                       np.zeros((n, 0, 0)), np.zeros(n, dtype=np.int64), target, err)
    brace_pos = state.site_pos_m[:, 1:]
    nrm = _c(controller.normals(brace_pos))
    jc = _c(np.matmul(nrm[:, :, None, :], state.site_jac[:, 1:])[:, :, 0])
    curvature = _c(np.stack([s.curvature_term(brace_pos[:, i], rdot[:, 1 + i])
                             for i, s in enumerate(controller.surfaces)], axis=1))
    b = _c(solve_mass(jc))
    tau, volt, a = np.empty((n, nv)), np.empty((n, nv)), np.empty((n, p))
    big_a, rank_b = np.empty((n, p, p)), np.empty(n, dtype=np.int64)
    # The law's dry-friction model, F tanh(q̇ / v_s), in its bias; a then without it (as Eq. 1 reads it).
    friction = 0.0 if prm.joint_friction is None else prm.joint_friction   # None: no dry friction
    comp = friction * np.tanh(_c(state.qvel) / prm.friction_speed)
    kernels.force_law(b, jc, 0, l, _c(state.bias + comp), _c(state.brace_jdot_qvel), nrm, curvature, prm.force[0],
                      prm.force[1], prm.sliding, prm.stick_speed, _c(rdot), site_jac, prm.rank_rtol, prm.gain, tau,
                      volt, a, big_a, rank_b)
    a = a - np.matmul(b, comp[:, :, None])[..., 0]
    return Command(tau, volt, b, a, big_a, rank_b, target, err)
