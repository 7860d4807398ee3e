"""The control law's parameters as one named structure of arrays over runs (:class:`LawParams`),
built once from the tasks, the braces' surfaces and the force law's settings.

The compiled law (:mod:`bracemj.law.compiled`) reads nothing else, so the single run,
the batched engine and the look-ahead hand it the same structure. Linear tasks (a point task, a
tangential task on a plane) are a constant weight matrix W on the sites' stacked Jacobian rows;
tangential tasks on curved surfaces and the braces' surfaces are geometry rows
(:func:`surface_row`) that the law evaluates at the sites' positions; the posture task, if any,
is its q_ref and gains.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from bracemj.core.surfaces import Cylinder, Plane, Sphere, Surface
from bracemj.errors import CaseError
from bracemj.law.kernels import CYLINDER, GEOMETRY_SIZE, PLANE, SPHERE
from bracemj.law.tasks import PROJECTOR_RTOL, PointTask, PostureTask, TangentialTask

#: A brace's row of B counts as independent while its singular value is above this fraction
#: of the largest (rank(B) below p means a brace's force is not controllable).
RANK_RTOL = 1e-6
#: v_s of the law's dry-friction model F tanh(q̇ / v_s) [rad/s] (:func:`bracemj.law.kernels.dry_friction`):
#: the joint speed above which the model gives 76 % of the friction torque (tanh 1), small
#: against the arms' joint speeds (~0.5 rad/s on the paper's circle) so that a sliding joint's
#: friction is compensated, and the band |q̇| < v_s where the friction is undetermined (stiction).
FRICTION_SPEED_RAD_PER_S = 0.05
#: The contact law keeps a brace's tangential force within this share of the friction cone,
#: |f_t| <= 0.8 mu f_nd [-]: the margin against MuJoCo's soft cone, whose force leaves the
#: cone's edge only through its regularization.
CONTACT_CONE_SHARE = 0.8


class CurvedParams(NamedTuple):
    """The m tangential tasks on curved surfaces (rows that follow the site), for n runs.

    Attributes:
        sites: Per task: its site, 1 if planar (one tangent in the arm's plane) else 0 (two
            tangents), its first row among the curved tasks' rows, (m, 3).
        geometry: Per task: its surface's geometry row and the plane normal w, (m, 11).
        target: r_t, (n, m, 3) [m].
        gains: K_p, K_d, (2, n, m) [N/m; N s/m].
        rows: Rows of the curved tasks in all.
    """

    sites: np.ndarray
    geometry: np.ndarray
    target: np.ndarray
    gains: np.ndarray
    rows: int


class PostureParams(NamedTuple):
    """The posture task (last: it acts in the other tasks' null space), for n runs.

    Attributes:
        qref: q_ref, (n, nv) [rad].
        gains: K_p [N m/rad], K_d [N m s/rad], (2, n).
        rtol: The projection's rank threshold, :data:`bracemj.law.tasks.PROJECTOR_RTOL`.
    """

    qref: np.ndarray
    gains: np.ndarray
    rtol: float


class ContactParams(NamedTuple):
    """The contact law's m tangent rows, for n runs.

    Attributes:
        tangent_dirs: World directions u_t, (m, 3) [-] (:func:`bracemj.law.contact.contact_tangents`).
        tangent_brace: The brace of each, (m,).
        tangent_target: u^T r_t of its brace's target, (n, m) [m].
        tangent_gains: K_p, K_d of its brace's tangential task, (2, n, m) [N/m; N s/m].
        cone_limit: Per brace, :data:`CONTACT_CONE_SHARE` mu f_nd, (n, p) [N].
    """

    tangent_dirs: np.ndarray
    tangent_brace: np.ndarray
    tangent_target: np.ndarray
    tangent_gains: np.ndarray
    cone_limit: np.ndarray


class LawParams(NamedTuple):
    """Everything the law needs besides the state, for n runs (S sites: the hand, then the braces).

    Attributes:
        w: W of the k linear task rows, R = W J_sites, (k, 3S) [-].
        k_hand: The hand task's rows (the first k_hand of the k).
        omega: The hand circle's w per run, (n,) [rad/s].
        reference: Along the linear rows, X0, XU, XV, VU, VV of r_d = X0 + cos(wt) XU + sin(wt) XV
            [m] and rdot_d = cos(wt) VV - sin(wt) VU [m/s], (5, n, k).
        gains: K_p, K_d per linear row, (2, n, k) [N/m; N s/m].
        circle: The hand's circle c, rho u, rho v, (3, n, 3) [m].
        curved: The tangential tasks on curved surfaces (:class:`CurvedParams`); None: none.
        surfaces: The p braces' surfaces under force control, geometry rows, (p, 8).
        force: f_nd and K of Eq. 19 per run and brace, (2, n, p) [N; -].
        sliding: Whether any K is non-zero (else J_t is not formed).
        stick_speed: Per brace, (p,) [m/s].
        rank_rtol: :data:`RANK_RTOL`.
        gain: K_v per run and motor, (n, nv) [V/(N m)].
        posture: The posture task (:class:`PostureParams`); None: none.
        bias_gain: The hand task's g per run: 1 adds the bias h + g(q) + D q̇ to l, (n,) [-].
        joint_friction: The joints' dry friction F (``frictionloss``) per run, (n, nv) [N m]; None
            where every F is zero (the law's bias is then MuJoCo's alone).
        friction_speed: v_s of the dry-friction model, :data:`FRICTION_SPEED_RAD_PER_S` [rad/s].
        contact: The contact law's tangent rows (:class:`ContactParams`); None: every brace's law
            is "normal".
        current_loop: The contact law's current loop per run and motor, (3, n, nv)
            (:func:`bracemj.law.contact.current_loop_gains`); None: v = K_v tau.

    The fields that may be None choose, by their type, what the law is compiled with
    (:mod:`bracemj.law.compiled`): a case without curved tasks, a posture task, dry friction or
    the contact law compiles none of their code.
    """

    w: np.ndarray
    k_hand: int
    omega: np.ndarray
    reference: np.ndarray
    gains: np.ndarray
    circle: np.ndarray
    curved: CurvedParams | None
    surfaces: np.ndarray
    force: np.ndarray
    sliding: bool
    stick_speed: np.ndarray
    rank_rtol: float
    gain: np.ndarray
    posture: PostureParams | None
    bias_gain: np.ndarray
    joint_friction: np.ndarray | None
    friction_speed: float
    contact: ContactParams | None
    current_loop: np.ndarray | None


def surface_row(surface: Surface) -> np.ndarray:
    """A surface as the law's geometry row (8,): code, point [m], direction [-], radius [m]."""
    row = np.zeros(GEOMETRY_SIZE)
    if isinstance(surface, Plane):
        row[0], row[1:4], row[4:7] = PLANE, surface.point_m, surface.normal
    elif isinstance(surface, Sphere):
        row[0], row[1:4], row[7] = SPHERE, surface.center_m, surface.radius_m
    elif isinstance(surface, Cylinder):
        row[0], row[1:4], row[4:7], row[7] = CYLINDER, surface.point_m, surface.axis, surface.radius_m
    else:
        raise CaseError(f"the law takes planes, spheres and cylinders, got {type(surface).__name__}")
    return row


def _c(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float)


def _per_row(values: Sequence[np.ndarray], sizes: Sequence[int]) -> np.ndarray:
    """Per-task values (n,) repeated over each task's rows, (n, k)."""
    return np.hstack([np.repeat(v[:, None], k, axis=1) for v, k in zip(values, sizes, strict=True)])


def law_params(*, tasks: Sequence, surfaces: Sequence[Surface], force_N: np.ndarray, friction_K: np.ndarray,
               stick_speed_m_per_s: np.ndarray, voltage_gain_V_per_Nm: np.ndarray, n_sites: int,
               joint_friction_Nm: np.ndarray | None = None, contact_tangents: Sequence[np.ndarray] = (),
               friction_mu: np.ndarray | None = None, current_loop: np.ndarray | None = None) -> LawParams:
    """The :class:`LawParams` of a task list (the first the hand's point task; a posture task,
    if any, last) and the p braces under force control; ``joint_friction_Nm`` (n, nv) [N m] the
    joints' dry friction the law compensates (None: none); ``contact_tangents`` per brace the
    tangent directions (k_i, 3) of the contact law (empty: the normal law) and ``friction_mu``
    (n, p) [-] the surfaces' mu, which bounds their force; ``current_loop`` (3, n, nv) the contact
    law's current loop (None: v = K_v tau).

    Raises:
        CaseError: A task the compiled law does not know, or a posture task that is not last.
    """
    for i, t in enumerate(tasks):
        if not isinstance(t, (PointTask, TangentialTask, PostureTask)):
            raise CaseError(f"the law takes point, tangential and posture tasks, got {type(t).__name__}")
        if isinstance(t, PostureTask) and i + 1 < len(tasks):
            raise CaseError("the posture task must be the last task (it acts in the others' null space)")
    n = force_N.shape[0]
    linear = [t for t in tasks if t.linear]
    weights = [t.site_weights(n_sites) for t in linear]
    sizes = [w.shape[0] for w in weights]
    w = np.vstack(weights)
    hand = linear[0]
    terms = [t.reference_terms() for t in linear]
    nv = voltage_gain_V_per_Nm.shape[1]
    friction = np.zeros((n, nv)) if joint_friction_Nm is None else np.asarray(joint_friction_Nm, dtype=float)
    return LawParams(
        w=_c(w), k_hand=int(hand.axes.shape[0]), omega=_c(hand.omega_rad_per_s),
        reference=_c([np.hstack([t[j] for t in terms]) for j in range(5)]),
        gains=_c([_per_row([t.kp_N_per_m for t in linear], sizes), _per_row([t.kd_Ns_per_m for t in linear], sizes)]),
        circle=_c([hand.center_m, hand.radius_m[:, None] * hand.u, hand.radius_m[:, None] * hand.v]),
        curved=_curved_params(tasks),
        surfaces=_c(np.reshape([surface_row(s) for s in surfaces], (len(surfaces), GEOMETRY_SIZE))),
        force=_c([force_N, friction_K]), sliding=bool(np.any(friction_K > 0.0)),
        stick_speed=_c(stick_speed_m_per_s), rank_rtol=RANK_RTOL, gain=_c(voltage_gain_V_per_Nm),
        posture=_posture_params(tasks),
        bias_gain=_c(np.zeros(n) if hand.bias_gain is None else hand.bias_gain),
        joint_friction=_c(friction) if np.any(friction > 0.0) else None, friction_speed=FRICTION_SPEED_RAD_PER_S,
        contact=_contact_params(tasks, contact_tangents, force_N, friction_mu),
        current_loop=None if current_loop is None else _c(current_loop),
    )


def _curved_params(tasks: Sequence) -> CurvedParams | None:
    """The :class:`CurvedParams` of the tangential tasks on curved surfaces (None without any)."""
    curved = [t for t in tasks if isinstance(t, TangentialTask) and not t.linear]
    if not curved:
        return None
    first, sites, geometry = 0, [], []
    for t in curved:
        planar = t.plane_normal is not None
        sites.append((t.site_index, int(planar), first))
        geometry.append(np.concatenate([surface_row(t.surface), t.plane_normal if planar else np.zeros(3)]))
        first += 1 if planar else 2
    return CurvedParams(sites=np.asarray(sites, dtype=np.int64), geometry=_c(geometry),
                        target=_c(np.stack([t.target_m for t in curved], axis=1)),
                        gains=_c([np.stack([getattr(t, g) for t in curved], axis=1)
                                  for g in ("kp_N_per_m", "kd_Ns_per_m")]), rows=first)


def _posture_params(tasks: Sequence) -> PostureParams | None:
    """The posture task's :class:`PostureParams` (None without one)."""
    posture = [t for t in tasks if isinstance(t, PostureTask)]
    if not posture:
        return None
    t = posture[0]
    return PostureParams(qref=_c(t.qref_rad), gains=_c([t.kp_Nm_per_rad, t.kd_Nms_per_rad]), rtol=PROJECTOR_RTOL)


def _contact_params(tasks: Sequence, contact_tangents: Sequence[np.ndarray], force_N: np.ndarray,
                    friction_mu: np.ndarray | None) -> ContactParams | None:
    """The contact law's :class:`ContactParams` (None with every brace's law "normal")."""
    p = force_N.shape[1]
    rows = [(i, u) for i, dirs in enumerate(contact_tangents[:p]) for u in dirs]
    if not rows:
        return None
    by_site = {t.site_index: t for t in tasks if isinstance(t, TangentialTask)}
    target, kp, kd = [], [], []
    for i, u in rows:
        task = by_site[1 + i]
        target.append(task.target_m @ u)
        kp.append(task.kp_N_per_m)
        kd.append(task.kd_Ns_per_m)
    return ContactParams(tangent_dirs=_c([u for _, u in rows]),
                         tangent_brace=np.asarray([i for i, _ in rows], dtype=np.int64),
                         tangent_target=_c(np.stack(target, axis=1)),
                         tangent_gains=_c([np.stack(kp, axis=1), np.stack(kd, axis=1)]),
                         cone_limit=_c(CONTACT_CONE_SHARE * friction_mu * force_N))
