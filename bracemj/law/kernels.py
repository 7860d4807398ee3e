"""The control law's arithmetic, compiled (numba), over a leading batch axis of runs.

:class:`bracemj.law.controller.PaperController` is the law; these kernels are its loops. One
call does a stage of the law for every run of the batch, so the single run (n = 1), the
batched engine and the viewer execute the same code, and a step of the single run costs a few
kernel calls instead of some sixty numpy calls (each 0.3-1.5 us at n = 1, docs/benchmarks.md).
Every array argument is float64 (int64 for ranks and indices); the compiled law types the
arrays it is bound with as of any layout (:func:`bracemj.law.compiled.bind`) and passes the
ones it allocates as such where a kernel also takes bound ones (:func:`unspecialized`), so
that each kernel is compiled once and then loaded from numba's on-disk cache.

- :func:`task_terms`: the linear tasks' rows R = W J, their PD forces e, l = R^T e, the hand's
  target and error, and the sites' velocities J qdot;
- :func:`force_law`: from B = J_c M^-1, A, a, rank(B) and the torque of Eq. 25;
- :func:`posture_torque` and :func:`null_space_torque`: the posture task's joint PD and its
  projection tau_p = (I - R^+ R) raw;
- :func:`rank`: the numerical rank of B;
- :func:`site_jacobians` and :func:`ld_solve`: the batched engine's state (site Jacobians and
  J̇ q̇ from ``cdof``, M^-1 applied to rows by MuJoCo's factorization ``qLD``).

``tests/test_controller.py``, ``tests/test_tasks.py`` and ``tests/test_batch.py`` check each
against an independent NumPy computation or MuJoCo's own functions.
"""

from __future__ import annotations

import numba
import numpy as np
from numba.core import types
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic

from bracemj.core.jit import JIT_OPTIONS

#: Compiled once and cached on disk; float division by zero gives inf/NaN as in numpy (a
#: brace whose B row vanishes is caught by the rank, not by an exception).
_JIT = JIT_OPTIONS


@intrinsic
def unspecialized(typingctx, x):  # pragma: no cover - compiled
    """``x`` itself, typed as the arguments the law is bound with: an array as one of any layout
    ('A', as :func:`bracemj.law.compiled.bind` types MjData's and a ``Batch``'s arrays), a
    literal as its plain type. A kernel called with an array the law allocated (layout 'C') or
    a constant is otherwise compiled once more for those types."""
    typ = x.copy(layout="A") if isinstance(x, types.Array) else types.unliteral(x)

    def codegen(context, builder, signature, args):
        value = context.cast(builder, args[0], signature.args[0], signature.return_type)
        return impl_ret_borrowed(context, builder, signature.return_type, value)

    return typ(x), codegen


@numba.njit(**_JIT)
def task_terms(w, k_hand, jac, site_pos, qvel, time_s, omega, reference, gains, circle,
               rows, e, l, target, err, rdot):  # pragma: no cover - compiled
    """The linear tasks at one instant, for every run.

    Args:
        w: W, (k, 3S): the linear task rows' weights on the sites' stacked coordinates.
        k_hand: The hand task's rows (the first k_hand of the k).
        jac: Sites' translational Jacobians, (n, S, 3, nv) [m/rad].
        site_pos: Sites' positions, (n, S, 3) [m].
        qvel: (n, nv) [rad/s].
        time_s: t [s].
        omega: The hand circle's w per run, (n,) [rad/s].
        reference: X0, XU, XV, VU, VV along the rows, (5, n, k) [m; m/s]
            (:class:`bracemj.law.params.LawParams`).
        gains: K_p, K_d per row, (2, n, k) [N/m; N s/m].
        circle: The hand's circle (centre, rho u, rho v), (3, n, 3) [m].
        rows: Out, W J in its first k rows, (n, >= k, nv) [m/rad].
        e: Out, (n, k) [N].
        l: Out, R^T e, (n, nv) [N m].
        target: Out, r_d(t), (n, 3) [m].
        err: Out, ||r_d - r|| along the hand rows, (n,) [m].
        rdot: Out, J qdot, (n, S, 3) [m/s].
    """
    n, ns, nv = jac.shape[0], jac.shape[1], jac.shape[3]
    k = w.shape[0]
    cs, sn = 1.0, 0.0
    for r in range(n):
        for i in range(k):  # W is sparse (a row weighs one site's x, y, z): skip its zeros
            for j in range(nv):
                rows[r, i, j] = 0.0
            for s in range(ns):
                for c in range(3):
                    wic = w[i, 3 * s + c]
                    if wic != 0.0:
                        for j in range(nv):
                            rows[r, i, j] += wic * jac[r, s, c, j]
        for s in range(ns):
            for c in range(3):
                acc = 0.0
                for j in range(nv):
                    acc += jac[r, s, c, j] * qvel[r, j]
                rdot[r, s, c] = acc
        if r == 0 or omega[r] != omega[r - 1]:   # (runs of one period share the phase)
            wt = omega[r] * time_s
            cs, sn = np.cos(wt), np.sin(wt)
        sq = 0.0
        for i in range(k):
            pos = 0.0
            for s in range(ns):
                for c in range(3):
                    wci = w[i, 3 * s + c]
                    if wci != 0.0:
                        pos += site_pos[r, s, c] * wci
            diff = reference[0, r, i] + cs * reference[1, r, i] + sn * reference[2, r, i] - pos
            if i < k_hand:
                sq += diff * diff
            vel = 0.0
            for j in range(nv):
                vel += rows[r, i, j] * qvel[r, j]
            e[r, i] = gains[0, r, i] * diff + gains[1, r, i] * (cs * reference[4, r, i] - sn * reference[3, r, i] - vel)
        err[r] = np.sqrt(sq)
        for j in range(nv):
            acc = 0.0
            for i in range(k):
                acc += e[r, i] * rows[r, i, j]
            l[r, j] = acc
        for c in range(3):
            target[r, c] = circle[0, r, c] + cs * circle[1, r, c] + sn * circle[2, r, c]


#: A surface's code in the first entry of its geometry row (:func:`bracemj.law.params.surface_row`).
PLANE, SPHERE, CYLINDER = 0.0, 1.0, 2.0
#: A geometry row: the code, then a point (plane point, sphere centre, a point of a cylinder's
#: axis) [m], a unit direction (plane normal, cylinder axis) [-] and a radius [m].
GEOMETRY_SIZE = 8
_POINT, _DIRECTION, _RADIUS = 1, 4, 7


@numba.njit(**_JIT)
def surface_normal(geometry, pos, out):  # pragma: no cover - compiled
    """The unit normal of a surface (one geometry row, (8,)) at ``pos`` (3,) into ``out`` (3,),
    as :meth:`bracemj.core.surfaces.Plane.normal_at` and its siblings; returns ||r - c|| (the
    distance to a sphere's centre or a cylinder's axis) [m], 1.0 on a plane."""
    if geometry[0] == PLANE:
        for c in range(3):
            out[c] = geometry[_DIRECTION + c]
        return 1.0
    for c in range(3):
        out[c] = pos[c] - geometry[_POINT + c]
    if geometry[0] == CYLINDER:
        along = out[0] * geometry[_DIRECTION] + out[1] * geometry[_DIRECTION + 1] + out[2] * geometry[_DIRECTION + 2]
        for c in range(3):
            out[c] = out[c] - along * geometry[_DIRECTION + c]
    dist = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    for c in range(3):
        out[c] = out[c] / dist
    return dist


@numba.njit(**_JIT)
def surface_curvature(geometry, nrm, dist, rdot):  # pragma: no cover - compiled
    r"""The curvature term rdot^T H rdot of a surface [m/s^2] (:mod:`bracemj.core.surfaces`),
    given its normal ``nrm`` and ``dist`` from :func:`surface_normal`:

    .. math::
        \dot r^T H \dot r = 0\ \text{(plane)},\quad
        \frac{\lVert\dot r\rVert^2 - (n^T\dot r)^2}{\lVert r - c\rVert}\ \text{(sphere)},\quad
        \frac{\lVert\dot r\rVert^2 - (a^T\dot r)^2 - (n^T\dot r)^2}{\lVert d\rVert}\ \text{(cylinder)}.
    """
    if geometry[0] == PLANE:
        return 0.0
    vv = rdot[0] * rdot[0] + rdot[1] * rdot[1] + rdot[2] * rdot[2]
    vn = rdot[0] * nrm[0] + rdot[1] * nrm[1] + rdot[2] * nrm[2]
    if geometry[0] == CYLINDER:
        va = rdot[0] * geometry[_DIRECTION] + rdot[1] * geometry[_DIRECTION + 1] + rdot[2] * geometry[_DIRECTION + 2]
        return (vv - va * va - vn * vn) / dist
    return (vv - vn * vn) / dist


@numba.njit(**_JIT)
def surface_tangents(nrm, plane_normal, planar, out):  # pragma: no cover - compiled
    """The tangent rows T of :meth:`bracemj.law.tasks.TangentialTask.tangents` at a point whose
    unit normal is ``nrm``: t = n x w / ||n x w|| in a planar arm's plane (w, one row), else
    t1 = the world axis least aligned with n, projected and normalized, and t2 = n x t1 (two
    rows); out (2, 3). Returns the number of rows."""
    if planar:
        w = plane_normal
        out[0, 0] = nrm[1] * w[2] - nrm[2] * w[1]
        out[0, 1] = nrm[2] * w[0] - nrm[0] * w[2]
        out[0, 2] = nrm[0] * w[1] - nrm[1] * w[0]
        norm = np.sqrt(out[0, 0] * out[0, 0] + out[0, 1] * out[0, 1] + out[0, 2] * out[0, 2])
        for c in range(3):
            out[0, c] = out[0, c] / norm
        return 1
    axis = 0
    for c in range(1, 3):
        if abs(nrm[c]) < abs(nrm[axis]):
            axis = c
    along = nrm[axis]
    for c in range(3):
        out[0, c] = (1.0 if c == axis else 0.0) - along * nrm[c]
    norm = np.sqrt(out[0, 0] * out[0, 0] + out[0, 1] * out[0, 1] + out[0, 2] * out[0, 2])
    for c in range(3):
        out[0, c] = out[0, c] / norm
    out[1, 0] = nrm[1] * out[0, 2] - nrm[2] * out[0, 1]
    out[1, 1] = nrm[2] * out[0, 0] - nrm[0] * out[0, 2]
    out[1, 2] = nrm[0] * out[0, 1] - nrm[1] * out[0, 0]
    return 2


@numba.njit(**_JIT)
def curved_task_terms(sites, geometry, target, gains, jac, site_pos, rdot, k0, rows, l):  # pragma: no cover
    r"""The tangential tasks on curved surfaces (rows that follow the site), for every run:

    .. math::
        R = T J,\qquad e = K_p\,T(r_t - r) - K_d\,T\dot r,\qquad l \mathrel{+}= R^T e,

    with T from :func:`surface_tangents` at the site's normal (:func:`surface_normal`).

    Args:
        sites: Per task, (site index, planar flag, first row), (m, 3).
        geometry: Per task, the surface's geometry row and the plane normal w, (m, 11).
        target: r_t, (n, m, 3) [m].
        gains: K_p, K_d, (2, n, m) [N/m; N s/m].
        jac: The sites' Jacobians, (n, S, 3, nv) [m/rad].
        site_pos: (n, S, 3) [m].
        rdot: J qdot, (n, S, 3) [m/s].
        k0: The row of ``rows`` where the tasks' rows begin.
        rows: Out, their rows R at k0 + first row, (n, K, nv) [m/rad].
        l: R^T e added in place, (n, nv) [N m].
    """
    n, nv = l.shape
    nrm, tang = np.empty(3), np.empty((2, 3))
    for r in range(n):
        for t in range(sites.shape[0]):
            site = sites[t, 0]
            surface_normal(geometry[t, :GEOMETRY_SIZE], site_pos[r, site], nrm)
            count = surface_tangents(nrm, geometry[t, GEOMETRY_SIZE:], sites[t, 1], tang)
            for q in range(count):
                along_err, along_vel = 0.0, 0.0
                for c in range(3):
                    along_err += tang[q, c] * (target[r, t, c] - site_pos[r, site, c])
                    along_vel += tang[q, c] * rdot[r, site, c]
                e = gains[0, r, t] * along_err - gains[1, r, t] * along_vel
                row = rows[r, k0 + sites[t, 2] + q]
                for j in range(nv):
                    acc = 0.0
                    for c in range(3):
                        acc += tang[q, c] * jac[r, site, c, j]
                    row[j] = acc
                    l[r, j] += e * acc


@numba.njit(**_JIT)
def dry_friction(qvel, friction, speed, out):  # pragma: no cover - compiled
    r"""The law's model of the joints' dry friction, for every run: Coulomb with a smoothed sign,

    .. math::
        \hat\tau_{f,j} = F_j \tanh(\dot q_j / v_s),

    the torque [N m] with which joint j's friction (``frictionloss`` F_j) resists its motion;
    MuJoCo's joint-side rows apply :math:`-\hat\tau_f` once the joint slides faster than v_s.

    Args:
        qvel: q̇, (n, nv) [rad/s].
        friction: F, (n, nv) [N m].
        speed: v_s [rad/s].
        out: Out, (n, nv) [N m].
    """
    n, nv = qvel.shape
    for r in range(n):
        for j in range(nv):
            out[r, j] = friction[r, j] * np.tanh(qvel[r, j] / speed)


@numba.njit(**_JIT)
def tangent_rows(dirs, brace, jac, nrm, curvature, jc, p):  # pragma: no cover - compiled
    """The contact law's tangent rows after the p normal rows, for every run: row p + t is
    u_t^T J of its brace's site, its "normal" u_t and its curvature term 0 (a plane).

    Args:
        dirs: u_t, (m, 3) [-].
        brace: The brace of each, (m,).
        jac: The sites' Jacobians, (n, S, 3, nv) [m/rad].
        nrm, curvature, jc: (n, p + m, 3), (n, p + m), (n, p + m, nv): rows p.. written.
        p: The normal rows.
    """
    n, nv = jc.shape[0], jc.shape[2]
    for r in range(n):
        for t in range(dirs.shape[0]):
            q = p + t
            curvature[r, q] = 0.0
            for c in range(3):
                nrm[r, q, c] = dirs[t, c]
            for j in range(nv):
                acc = 0.0
                for c in range(3):
                    acc += dirs[t, c] * jac[r, 1 + brace[t], c, j]
                jc[r, q, j] = acc


@numba.njit(**_JIT)
def contact_targets(dirs, brace, target, gains, cone, site_pos, rdot, force, p):  # pragma: no cover - compiled
    r"""The contact law's tangential forces, for every run: each brace's PD force toward its
    target along its tangent rows, scaled into the shrunk cone of its brace,

    .. math::
        f_t = K_p\,(u^T r_t - u^T r) - K_d\,u^T \dot r,\qquad
        f_t \leftarrow f_t \min(1, c / |f_{t,\text{brace}}|),\quad c = 0.8\,\mu f_{nd}.

    Args:
        dirs, brace: The m tangent rows and their braces.
        target: u^T r_t, (n, m) [m].
        gains: K_p, K_d, (2, n, m) [N/m; N s/m].
        cone: c per brace, (n, p) [N].
        site_pos, rdot: The sites' positions and velocities, (n, S, 3) [m; m/s].
        force: Out, rows p.. of the forces Eq. 1 is solved at, (n, p + m) [N].
        p: The normal rows.
    """
    n, m = target.shape
    norm2 = np.zeros(p)
    for r in range(n):
        norm2[:] = 0.0
        for t in range(m):
            i = brace[t]
            x, v = 0.0, 0.0
            for c in range(3):
                x += dirs[t, c] * site_pos[r, 1 + i, c]
                v += dirs[t, c] * rdot[r, 1 + i, c]
            f = gains[0, r, t] * (target[r, t] - x) - gains[1, r, t] * v
            force[r, p + t] = f
            norm2[i] += f * f
        for t in range(m):
            size = np.sqrt(norm2[brace[t]])
            limit = cone[r, brace[t]]
            if size > limit:
                force[r, p + t] *= limit / size


@numba.njit(**_JIT)
def normal_schur(b, a, big_a, p, b_out, a_out, big_a_out):  # pragma: no cover - compiled
    r"""Eq. 1 of every row (a stuck contact: no acceleration along any) reduced to the normal
    forces, for every run: with the rows split into normal (n) and tangent (t) ones,

    .. math::
        (A_{nn} - A_{nt} A_{tt}^{-1} A_{tn}) f_n
          = (a_n - A_{nt} A_{tt}^{-1} a_t) - (B_n - A_{nt} A_{tt}^{-1} B_t)\,\tau,

    written as B, a, A of p rows (so Eq. 1's prediction reads them as the normal law's).
    A_tt = B_t J_t^T is symmetric positive definite while the tangent rows are independent.

    Args:
        b, a, big_a: B (n, P, nv), a (n, P), A (n, P, P) of all P rows.
        p: The normal rows (the first p).
        b_out, a_out, big_a_out: Out, (n, p, nv), (n, p), (n, p, p).
    """
    n, rows, nv = b.shape
    m = rows - p
    att, low = np.empty((m, m)), np.empty((m, m))
    rhs, sol = np.empty(m), np.empty(m)
    coef = np.empty((p, m))   # A_nt A_tt^-1
    for r in range(n):
        for i in range(m):
            for q in range(m):
                att[i, q] = big_a[r, p + i, p + q]
        for i in range(p):
            for q in range(m):
                rhs[q] = big_a[r, p + q, i]   # A_tt^-1 A_tn's column i, A_tt symmetric: (A_nt A_tt^-1)^T
            _cholesky_solve(att, rhs, low, sol)
            for q in range(m):
                coef[i, q] = sol[q]
        for i in range(p):
            acc = a[r, i]
            for q in range(m):
                acc -= coef[i, q] * a[r, p + q]
            a_out[r, i] = acc
            for k in range(p):
                acc = big_a[r, i, k]
                for q in range(m):
                    acc -= coef[i, q] * big_a[r, p + q, k]
                big_a_out[r, i, k] = acc
            for j in range(nv):
                acc = b[r, i, j]
                for q in range(m):
                    acc -= coef[i, q] * b[r, p + q, j]
                b_out[r, i, j] = acc


@numba.njit(**_JIT)
def force_law(b, jc_rows, k0, l, bias, jdot_qvel, nrm, curvature, force, friction_k, sliding, stick_speed, rdot,
              site_jac, rank_rtol, gain, tau, volt, a, big_a, rank):  # pragma: no cover - compiled
    """Eqs. 17-19 and 25 for every run: a, A, rank(B), tau and v = K_v tau.

    Args:
        b: B = J_c M^-1, (n, p, nv) [1/(kg m)].
        jc_rows: Rows whose rows k0 .. k0 + p - 1 are J_c, (n, k0 + p, nv) [m/rad].
        k0: See ``jc_rows``.
        l: The tasks' torque l, (n, nv) [N m].
        bias: h + g + D qdot, (n, nv) [N m].
        jdot_qvel: Jdot_i qdot of the brace sites, (n, p, 3) [m/s^2].
        nrm: Unit normals at the brace sites, (n, p, 3) [-].
        curvature: rdot_i^T H_i rdot_i, (n, p) [m/s^2] (zero on planes).
        force: f_nd, (n, p) [N].
        friction_k: K of Eq. 19, (n, p) [-].
        sliding: Whether any K is non-zero (else J_t is not formed).
        stick_speed: Per brace, (p,) [m/s].
        rdot: Velocities of the hand and brace sites, (n, 1 + p, 3) [m/s].
        site_jac: Their Jacobians, (n, 1 + p, 3, nv) [m/rad].
        rank_rtol: :data:`bracemj.law.controller.RANK_RTOL`.
        gain: K_v, (n, nv) [V/(N m)].
        tau: Out, (n, nv) [N m] (NaN for a run with p > 1 whose B lost rank).
        volt: Out, (n, nv) [V].
        a: Out, (n, p) [m/s^2].
        big_a: Out, A = B J_c^T - B J_t^T K, (n, p, p) [1/kg].
        rank: Out, numerical rank of B, (n,).
    """
    n, p, nv = b.shape
    bbt, low = np.empty((p, p)), np.empty((p, p))
    rhs, sol = np.empty(p), np.empty(p)
    jt = np.empty((p, nv))
    for r in range(n):
        for i in range(p):
            for q in range(p):
                acc = 0.0
                acc2 = 0.0
                for j in range(nv):
                    acc += b[r, i, j] * jc_rows[r, k0 + q, j]
                    acc2 += b[r, i, j] * b[r, q, j]
                big_a[r, i, q] = acc
                bbt[i, q] = acc2
        if sliding:
            for q in range(p):
                v = rdot[r, 1 + q]
                vn = v[0] * nrm[r, q, 0] + v[1] * nrm[r, q, 1] + v[2] * nrm[r, q, 2]
                t0 = v[0] - vn * nrm[r, q, 0]
                t1 = v[1] - vn * nrm[r, q, 1]
                t2 = v[2] - vn * nrm[r, q, 2]
                speed = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                if speed > stick_speed[q]:
                    t0, t1, t2 = t0 / speed, t1 / speed, t2 / speed
                else:
                    t0, t1, t2 = 0.0, 0.0, 0.0
                jq = site_jac[r, 1 + q]
                for j in range(nv):
                    jt[q, j] = t0 * jq[0, j] + t1 * jq[1, j] + t2 * jq[2, j]
            for i in range(p):
                for q in range(p):
                    acc = 0.0
                    for j in range(nv):
                        acc += b[r, i, j] * jt[q, j]
                    big_a[r, i, q] -= acc * friction_k[r, q]
        for i in range(p):
            ab = 0.0
            bl = 0.0
            for j in range(nv):
                ab += b[r, i, j] * bias[r, j]
                bl += b[r, i, j] * l[r, j]
            jd, ni = jdot_qvel[r, i], nrm[r, i]
            a[r, i] = ab - ((jd[0] * ni[0] + jd[1] * ni[1] + jd[2] * ni[2]) + curvature[r, i])
            af = 0.0
            for q in range(p):
                af += big_a[r, i, q] * force[r, q]
            rhs[i] = a[r, i] - af - bl
        rank[r] = _rank(jc_rows[r, k0:], site_jac[r, 1:], rank_rtol)
        if p == 1:
            sol[0] = rhs[0] / bbt[0, 0]
        elif rank[r] == p:   # B B^T is then symmetric positive definite
            _cholesky_solve(bbt, rhs, low, sol)
        else:
            for i in range(p):
                sol[i] = np.nan
        for j in range(nv):
            acc = l[r, j]
            for i in range(p):
                acc += sol[i] * b[r, i, j]
            tau[r, j] = acc
            volt[r, j] = gain[r, j] * acc


@numba.njit(**_JIT)
def rank(jc, brace_jac, rank_rtol, out):  # pragma: no cover - compiled
    """:func:`bracemj.law.controller.rank`: J_c (n, p, nv), the braces' Jacobians (n, p, 3, nv), out (n,)."""
    for r in range(jc.shape[0]):
        out[r] = _rank(jc[r], brace_jac[r], rank_rtol)


@numba.njit(**_JIT)
def _rank(jc, brace_jac, rank_rtol):  # pragma: no cover - compiled
    """Numerical rank of J_c (p, nv) of one run against its braces' Jacobians (p, 3, nv)."""
    p, nv = jc.shape
    scale = 0.0
    for q in range(p):
        s = 0.0
        for c in range(3):
            for j in range(nv):
                s += brace_jac[q, c, j] * brace_jac[q, c, j]
        scale = max(scale, s)
    bound = rank_rtol * rank_rtol * scale
    if p == 1:
        s = 0.0
        for j in range(nv):
            s += jc[0, j] * jc[0, j]
        return 1 if s > bound else 0
    gram, work, vec, values = np.empty((p, p)), np.empty((p, p)), np.empty((p, p)), np.empty(p)
    for i in range(p):
        for q in range(p):
            acc = 0.0
            for j in range(nv):
                acc += jc[i, j] * jc[q, j]
            gram[i, q] = acc
    symmetric_eigen(gram, work, values, vec)
    count = 0
    for ev in values:
        if max(ev, 0.0) > bound:
            count += 1
    return count


@numba.njit(**_JIT)
def posture_torque(qref, kp, kd, qpos, qvel, rows, rtol, out):  # pragma: no cover - compiled
    r"""The posture task's torque for every run: its joint PD projected off the other tasks' rows,

    .. math::
        \tau_p = (I - R^+ R)\,\bigl(K_p (q_{ref} - q) - K_d \dot q\bigr)

    (the projection: :func:`null_space_torque`).

    Args:
        qref: q_ref, (n, nv) [rad].
        kp, kd: K_p (n,) [N m/rad] and K_d (n,) [N m s/rad].
        qpos, qvel: (n, nv) [rad, rad/s].
        rows: R, the rows of the tasks before it, (n, k, nv).
        rtol: The projection's relative rank threshold.
        out: tau_p, (n, nv) [N m].
    """
    n, nv = qvel.shape
    raw = np.empty((n, nv))
    for r in range(n):
        for j in range(nv):
            raw[r, j] = kp[r] * (qref[r, j] - qpos[r, j]) - kd[r] * qvel[r, j]
    null_space_torque(rows, raw, rtol, out)


@numba.njit(**_JIT)
def null_space_torque(rows, raw, rtol, out):  # pragma: no cover - compiled
    """tau_p = (I - R^+ R) raw for every run, R^+ over the span of R's rows.

    The rule: an eigenvalue of G = R R^T at or below ``rtol`` times the largest belongs to a
    direction that is a combination of the others and adds nothing. A Cholesky factorization
    of G with diagonal pivoting picks the r independent rows S and leaves the Schur complement
    C of the others. With lambda_max(G) <= trace(G), lambda_max(G) >= max diag(G), Cauchy's
    interlacing (the r-th largest eigenvalue of G >= lambda_min(G_SS) >= 1 / ||G_SS^-1||_F)
    and Courant-Fischer (the (r+1)-th largest <= lambda_max(C) <= trace(C)), the tests

        1 / ||G_SS^-1||_F > rtol trace(G)   and   trace(C) <= rtol max diag(G)

    prove that the rule keeps exactly r directions, spanned by the rows S, so the projection is
    R_S^T G_SS^-1 R_S raw (two triangular solves). Only where a test fails is G decomposed by
    eigenvalues and the rule applied directly.

    Args:
        rows: R, (n, k, nv).
        raw: (n, nv).
        rtol: :data:`bracemj.law.tasks.PROJECTOR_RTOL`.
        out: Out, (n, nv).
    """
    n, k, nv = rows.shape
    g, y, coef, xs = np.empty((k, k)), np.empty(k), np.empty(k), np.empty(k)
    work, low, inv = np.empty((k, k)), np.empty((k, k)), np.empty((k, k))
    values, vectors = np.empty(k), np.empty((k, k))
    perm = np.empty(k, dtype=np.int64)
    for r in range(n):
        rr = rows[r]
        for i in range(k):
            acc = 0.0
            for j in range(nv):
                acc += rr[i, j] * raw[r, j]
            y[i] = acc
            for q in range(i + 1):
                acc = 0.0
                for j in range(nv):
                    acc += rr[i, j] * rr[q, j]
                g[i, q] = acc
                g[q, i] = acc
        trace, diag_max = 0.0, 0.0
        for i in range(k):
            trace += g[i, i]
            diag_max = max(diag_max, g[i, i])
        rank, schur = _pivoted_cholesky(g, rtol * diag_max, work, low, perm)
        proven = schur <= rtol * diag_max
        for i in range(k):
            coef[i] = 0.0
        if proven and rank:
            proven = 1.0 / np.sqrt(_inverse_frobenius_sq(low, rank, inv)) > rtol * trace
        if proven:
            _chol_solve_perm(low, perm, rank, y, coef, xs)
        else:
            symmetric_eigen(g, work, values, vectors)
            for i in range(k):
                if values[i] > rtol * values[k - 1]:
                    z = 0.0
                    for q in range(k):
                        z += vectors[q, i] * y[q]
                    for q in range(k):
                        coef[q] += vectors[q, i] * (z / values[i])
        for j in range(nv):
            acc = raw[r, j]
            for i in range(k):
                acc -= rr[i, j] * coef[i]
            out[r, j] = acc


#: Sweeps of :func:`symmetric_eigen` at most (cyclic Jacobi converges quadratically: a few
#: sweeps reach round-off for the small matrices here).
_JACOBI_SWEEPS = 50
#: Machine epsilon of float64 [-].
_EPS = float(np.finfo(np.float64).eps)


@numba.njit(**_JIT)
def symmetric_eigen(a, m, values, vectors):  # pragma: no cover - compiled
    """Eigenvalues (ascending, into ``values``) and unit eigenvectors (the columns of
    ``vectors``) of the small symmetric matrix ``a``, by cyclic Jacobi rotations of its copy
    ``m`` (work space), stopped once the off-diagonal part is below round-off of the diagonal."""
    k = a.shape[0]
    for i in range(k):
        for j in range(k):
            m[i, j] = a[i, j]
            vectors[i, j] = 1.0 if i == j else 0.0
    for _ in range(_JACOBI_SWEEPS):
        off, diag = 0.0, 0.0
        for i in range(k):
            diag += m[i, i] * m[i, i]
            for q in range(i + 1, k):
                off += m[i, q] * m[i, q]
        if off <= _EPS * _EPS * diag:
            break
        for i in range(k):
            for q in range(i + 1, k):
                if m[i, q] == 0.0:
                    continue
                theta = (m[q, q] - m[i, i]) / (2.0 * m[i, q])
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for j in range(k):   # m <- m G (columns i, q), then G^T m (rows i, q); V <- V G
                    mi, mq = m[j, i], m[j, q]
                    m[j, i], m[j, q] = c * mi - s * mq, s * mi + c * mq
                for j in range(k):
                    mi, mq = m[i, j], m[q, j]
                    m[i, j], m[q, j] = c * mi - s * mq, s * mi + c * mq
                for j in range(k):
                    vi, vq = vectors[j, i], vectors[j, q]
                    vectors[j, i], vectors[j, q] = c * vi - s * vq, s * vi + c * vq
    for i in range(k):
        values[i] = m[i, i]
    for i in range(1, k):   # insertion sort, ascending, the columns with them
        j = i
        while j > 0 and values[j - 1] > values[j]:
            values[j - 1], values[j] = values[j], values[j - 1]
            for q in range(k):
                vectors[q, j - 1], vectors[q, j] = vectors[q, j], vectors[q, j - 1]
            j -= 1


@numba.njit(**_JIT)
def _cholesky_solve(a, rhs, low, x):  # pragma: no cover - compiled
    """x with a x = rhs for a small symmetric positive definite a (L L^T; ``low`` is work space)."""
    p = a.shape[0]
    for i in range(p):
        for q in range(i + 1):
            acc = a[i, q]
            for j in range(q):
                acc -= low[i, j] * low[q, j]
            low[i, q] = np.sqrt(acc) if i == q else acc / low[q, q]
    for i in range(p):
        x[i] = rhs[i]
    _triangular_solves(low, p, x)


@numba.njit(**_JIT)
def _triangular_solves(low, r, x):  # pragma: no cover - compiled
    """x <- (L L^T)^-1 x in place for the leading r x r block of the lower-triangular ``low``
    (forward, then back substitution)."""
    for i in range(r):
        acc = x[i]
        for j in range(i):
            acc -= low[i, j] * x[j]
        x[i] = acc / low[i, i]
    for i in range(r - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, r):
            acc -= low[j, i] * x[j]
        x[i] = acc / low[i, i]


@numba.njit(**_JIT)
def _pivoted_cholesky(g, stop, a, low, perm):  # pragma: no cover - compiled
    """Cholesky of a positive semi-definite g with diagonal pivoting, stopped once the largest
    remaining diagonal is at or below ``stop``; ``a`` is work space.

    Returns:
        (r, trace C): ``low`` holds L with L[:r, :r] L[:r, :r]^T = g[perm[:r]][:, perm[:r]];
        trace C is that of the Schur complement of the rows left out.
    """
    k = g.shape[0]
    for i in range(k):
        for j in range(k):
            a[i, j] = g[i, j]
            low[i, j] = 0.0
    for i in range(k):
        perm[i] = i
    rank = 0
    for step in range(k):
        best = step
        for i in range(step + 1, k):
            if a[perm[i], perm[i]] > a[perm[best], perm[best]]:
                best = i
        if not a[perm[best], perm[best]] > stop:
            break
        perm[step], perm[best] = perm[best], perm[step]
        for i in range(step):  # the rows' factors follow the permutation
            low[step, i], low[best, i] = low[best, i], low[step, i]
        piv = perm[step]
        low[step, step] = np.sqrt(a[piv, piv])
        for i in range(step + 1, k):
            low[i, step] = a[perm[i], piv] / low[step, step]
        for i in range(step + 1, k):
            for j in range(step + 1, k):
                a[perm[i], perm[j]] -= low[i, step] * low[j, step]
        rank += 1
    schur = 0.0
    for i in range(rank, k):
        schur += max(a[perm[i], perm[i]], 0.0)
    return rank, schur


@numba.njit(**_JIT)
def _inverse_frobenius_sq(low, rank, x):  # pragma: no cover - compiled
    """||(L L^T)^-1||_F^2 for the leading rank x rank block L of ``low``: with X = L^-1 (in
    ``x``, work space), (L L^T)^-1 = X^T X."""
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            x[i, j] = 0.0
    for c in range(rank):  # column c of L^-1 by forward substitution
        for i in range(c, rank):
            acc = 1.0 if i == c else 0.0
            for q in range(c, i):
                acc -= low[i, q] * x[q, c]
            x[i, c] = acc / low[i, i]
    total = 0.0
    for i in range(rank):
        for j in range(rank):
            acc = 0.0
            for q in range(max(i, j), rank):
                acc += x[q, i] * x[q, j]
            total += acc * acc
    return total


@numba.njit(**_JIT)
def _chol_solve_perm(low, perm, rank, y, coef, x):  # pragma: no cover - compiled
    """coef[perm[:r]] = G_SS^-1 y[perm[:r]] with G_SS = L L^T (the leading r x r block); ``x``
    is work space."""
    for i in range(rank):
        x[i] = y[perm[i]]
    _triangular_solves(low, rank, x)
    for i in range(rank):
        coef[perm[i]] = x[i]


@numba.njit(**_JIT)
def site_jacobians(chain, cdof, cdof_dot, tree_com, site_pos, qvel, jac, jdot_qvel):  # pragma: no cover - compiled
    """Sites' translational Jacobians and Jdot qdot from MuJoCo's ``cdof`` and ``cdof_dot``
    (the formulas of :func:`bracemj.engine.state.site_jacobians`), for every run.

    Args:
        chain: (S, nv), 1.0 where a dof moves the site.
        cdof, cdof_dot: (n, nv, 6) (angular, then linear).
        tree_com: (n, S, 3) [m].
        site_pos: (n, S, 3) [m].
        qvel: (n, nv) [rad/s].
        jac: Out, (n, S, 3, nv) [m/rad].
        jdot_qvel: Out, (n, S, 3) [m/s^2].
    """
    n, ns, _, nv = jac.shape
    o = np.empty(3)
    vel = np.empty(6)
    acc = np.empty(6)
    for r in range(n):
        for s in range(ns):
            for c in range(3):
                o[c] = site_pos[r, s, c] - tree_com[r, s, c]
            for c in range(6):
                vel[c] = 0.0
                acc[c] = 0.0
            for i in range(nv):
                if chain[s, i] == 0.0:
                    for c in range(3):
                        jac[r, s, c, i] = 0.0
                    continue
                w = cdof[r, i]
                jac[r, s, 0, i] = (w[3] + (w[1] * o[2] - w[2] * o[1])) * chain[s, i]
                jac[r, s, 1, i] = (w[4] + (w[2] * o[0] - w[0] * o[2])) * chain[s, i]
                jac[r, s, 2, i] = (w[5] + (w[0] * o[1] - w[1] * o[0])) * chain[s, i]
                along = chain[s, i] * qvel[r, i]
                for c in range(6):
                    vel[c] += w[c] * along
                    acc[c] += cdof_dot[r, i, c] * along
            pd0 = vel[3] + (vel[1] * o[2] - vel[2] * o[1])
            pd1 = vel[4] + (vel[2] * o[0] - vel[0] * o[2])
            pd2 = vel[5] + (vel[0] * o[1] - vel[1] * o[0])
            jdot_qvel[r, s, 0] = acc[3] + (acc[1] * o[2] - acc[2] * o[1]) + (vel[1] * pd2 - vel[2] * pd1)
            jdot_qvel[r, s, 1] = acc[4] + (acc[2] * o[0] - acc[0] * o[2]) + (vel[2] * pd0 - vel[0] * pd2)
            jdot_qvel[r, s, 2] = acc[5] + (acc[0] * o[1] - acc[1] * o[0]) + (vel[0] * pd1 - vel[1] * pd0)


@numba.njit(**_JIT)
def ld_solve(rowadr, rownnz, colind, qld, qld_diag_inv, rhs, out):  # pragma: no cover - compiled
    """x with M x = rhs for k right-hand sides per run, by MuJoCo's M = L^T D L (``mj_solveLD``).

    Row i of ``qld`` (CSR: ``M_rowadr``, ``M_rownnz``, ``M_colind``) holds L_ij (j < i) and
    then D_i; ``qld_diag_inv`` holds 1 / D_i (:func:`bracemj.engine.state.mass_ld_kernel_solver`).

    Args:
        rowadr, rownnz, colind: The model's ``M_rowadr``, ``M_rownnz``, ``M_colind``.
        qld: (n, nM).
        qld_diag_inv: (n, nv).
        rhs: (n, k, nv).
        out: Out, x, (n, k, nv).
    """
    n, k, nv = rhs.shape
    for r in range(n):
        for q in range(k):
            x = out[r, q]
            for j in range(nv):
                x[j] = rhs[r, q, j]
            for i in range(nv - 1, -1, -1):
                for a in range(rowadr[i], rowadr[i] + rownnz[i] - 1):
                    x[colind[a]] -= qld[r, a] * x[i]
            for j in range(nv):
                x[j] *= qld_diag_inv[r, j]
            for i in range(nv):
                for a in range(rowadr[i], rowadr[i] + rownnz[i] - 1):
                    x[i] -= qld[r, a] * x[colind[a]]
