"""Numerical inverse kinematics of the initial posture from any MuJoCo arm model.

Every target :math:`i` asks that a site position :math:`p_i(q)` match :math:`p_i^*` along the
orthonormal rows :math:`P_i` of its axes (all three world axes by default). The residuals are
stacked and solved jointly, in two phases:

.. math::
    r(q) = \\begin{bmatrix} \\vdots \\\\ P_i \\left(p_i^* - p_i(q)\\right) \\\\ \\vdots \\end{bmatrix},\\quad
    J(q) = \\frac{\\partial}{\\partial q} \\begin{bmatrix} \\vdots \\\\ P_i\\, p_i(q) \\\\ \\vdots \\end{bmatrix}

    \\text{mink:}\\quad \\min_{\\Delta q}\\ \\lVert J \\Delta q - r \\rVert^2 + \\mu \\lVert \\Delta q \\rVert^2
    \\ \\text{ s.t. }\\ q_{min} \\le q + \\Delta q \\le q_{max},\\qquad \\mu = \\lVert r \\rVert^2

    \\text{Gauss-Newton:}\\quad \\Delta q = \\arg\\min_{\\Delta q}
    \\left\\lVert \\begin{bmatrix} J \\\\ \\lVert r \\rVert I \\end{bmatrix} \\Delta q
    - \\begin{bmatrix} r \\\\ 0 \\end{bmatrix} \\right\\rVert

mink (a QP per step, daqp, joint ranges as inequalities, each step taking at most 95 % of the
gap to a bound) brings the sites close; it runs only when every target constrains all three
axes, since its ``FrameTask`` cannot drop a world axis. The damped Gauss-Newton steps
(``numpy.linalg.lstsq``, joints that would leave their range pinned at the bound) then converge
quadratically to ``tolerance_m``; the damping :math:`\\lVert r \\rVert` [m] vanishes at the
solution. No randomness: the branch (elbow-up etc.) is the one reached from ``q0``.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence

import mink
import mujoco
import numpy as np

from bracemj.errors import CaseError, ModelError

#: Largest distance [m] the initial posture leaves between a site and its target (the default
#: ``tolerance_m``).
POSTURE_TOLERANCE_M = 1e-9
#: Residual [m] at which the mink phase hands over to Gauss-Newton.
_HANDOVER_M = 1e-6
#: Joint step [rad or m] below which an iteration counts as stalled.
_STALL = 1e-14
#: Models whose work data a thread keeps (:func:`_work`).
_WORK_MODELS = 4
_WORK = threading.local()


@dataclasses.dataclass(frozen=True)
class SiteTarget:
    """A site's position target.

    Attributes:
        site: Site name in the model.
        position_m: World target position [m].
        axes: World directions (rows) along which the site must match the target; ``None`` means
            all three. The rows need not be unit or orthogonal: their span is what counts.
    """

    site: str
    position_m: tuple[float, float, float]
    axes: tuple[tuple[float, float, float], ...] | None = None


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def _fmt(point) -> str:
    """A point as ``(x, y, z)`` with 6 decimals and no negative zeros."""
    return "(" + ", ".join(f"{round(float(x), 6) + 0.0:g}" for x in point) + ")"


def _projector(target: SiteTarget) -> np.ndarray:
    """Orthonormal rows spanning the target's axes, shape (k, 3)."""
    axes = np.eye(3) if target.axes is None else np.asarray(target.axes, dtype=float).reshape(-1, 3)
    if axes.size == 0 or not np.all(np.isfinite(axes)):
        raise CaseError(f"target of site {target.site!r}: axes must be 1 to 3 finite 3-vectors, got {target.axes}")
    _, s, vt = np.linalg.svd(axes)
    rank = int(np.sum(s > 1e-12 * max(s[0], 1e-300)))
    if rank == 0:
        raise CaseError(f"target of site {target.site!r}: axes are all zero")
    return vt[:rank]


def solve_posture(
    model: mujoco.MjModel,
    *,
    targets: Sequence[SiteTarget],
    q0: np.ndarray,
    joints: Sequence[str] | None = None,
    tolerance_m: float = POSTURE_TOLERANCE_M,
    max_iterations: int = 500,
) -> np.ndarray:
    """qpos [rad] putting every target site at its target along its axes, starting from q0.

    Args:
        model: Compiled MuJoCo model.
        targets: Site targets, solved jointly (stacked residuals, least squares).
        q0: Full starting qpos (length ``model.nq``) [rad or m]; picks the branch (elbow-up etc.).
            Movable limited joints are first clipped into their range.
        joints: Names of the joints that move (hinge or slide); default all hinge/slide joints.
        tolerance_m: Largest distance left between any site and its target, along its axes [m].
        max_iterations: Iteration budget of each phase (mink, then Gauss-Newton).

    Returns:
        qpos (copy, length ``model.nq``); coordinates of the other joints are those of ``q0``.

    Raises:
        ModelError: An unknown site or joint name (the message lists the valid names).
        CaseError: Malformed input, or the targets cannot be met to ``tolerance_m``
            within the joint ranges (unreachable).
    """
    if not targets or not tolerance_m > 0.0 or max_iterations < 1:
        raise CaseError(f"solve_posture needs >= 1 target, tolerance_m > 0 [m] and max_iterations >= 1; got "
                            f"{len(targets)} targets, tolerance_m={tolerance_m}, max_iterations={max_iterations}")
    data, configuration = _work(model)
    sites = _Sites(model, targets, data=data)
    names, chain = _joint_chain(model, joints)
    q = np.array(q0, dtype=float).reshape(-1)
    if q.shape != (model.nq,) or not np.all(np.isfinite(q)):
        raise CaseError(f"q0 must be {model.nq} finite numbers (the model's nq), got shape {np.shape(q0)}")
    q[chain.qadr] = np.clip(q[chain.qadr], chain.lo, chain.hi)
    if all(t.axes is None for t in targets) and len(names):
        # Take only the movable coordinates: the QP holds frozen dofs only to round-off.
        q[chain.qadr] = np.clip(_mink_phase(configuration, q, targets, sites.goals, chain.dofs, chain.limited.any(),
                                            max_iterations)[chain.qadr], chain.lo, chain.hi)
    if len(names):
        q = _gauss_newton(sites, chain, q, tolerance_m=tolerance_m, max_iterations=max_iterations)
    _, parts = sites.residual(q)
    misses = [(t, np.linalg.norm(p), sites.data.site_xpos[s].copy(), _moving(model, s, names))
              for t, p, s in zip(targets, parts, sites.ids, strict=True) if np.linalg.norm(p) > tolerance_m]
    if misses:
        raise CaseError("; ".join(
            f"site {t.site!r} stays {d:.3g} m from its target {_fmt(t.position_m)} m "
            f"(along its axes) after IK from q0; the nearest it reached is {_fmt(p)} m: "
            f"the target is out of reach of joints {moving} within their ranges, move it toward that point"
            for t, d, p, moving in misses))
    return q


class _Sites:
    """The targets' sites, projectors and goals, and the stacked residual and Jacobian on ``data``.

    Raises:
        ModelError: A target names no site of the model (the message lists the valid names).
        CaseError: A goal is not 3 finite numbers, or the axes are degenerate.
    """

    def __init__(self, model: mujoco.MjModel, targets: Sequence[SiteTarget], *, data: mujoco.MjData) -> None:
        site_names = _names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite)
        self.ids, self.projectors, self.goals = [], [], []
        for t in targets:
            if t.site not in site_names:
                valid = sorted(n for n in site_names if n)
                raise ModelError(f"no site named {t.site!r} in the model; valid names: {valid}")
            goal = np.asarray(t.position_m, dtype=float)
            if goal.shape != (3,) or not np.all(np.isfinite(goal)):
                raise CaseError(f"target of site {t.site!r}: position_m must be 3 finite numbers [m], "
                                    f"got {t.position_m}")
            self.ids.append(site_names.index(t.site))
            self.projectors.append(_projector(t))
            self.goals.append(goal)
        self.model, self.data = model, data
        self._jacp = np.zeros((3, model.nv))

    def residual(self, qpos: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Stacked residual r(q) [m] and its per-target parts, the sites placed at ``qpos``."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        xpos = self.data.site_xpos
        parts = [p @ (g - xpos[s]) for s, p, g in zip(self.ids, self.projectors, self.goals, strict=True)]
        return np.concatenate(parts), parts

    def jacobian(self, dofs: np.ndarray) -> np.ndarray:
        """J(q) [m/rad or -] on the columns ``dofs``, at the last :meth:`residual`'s qpos."""
        mujoco.mj_comPos(self.model, self.data)
        rows = []
        for s, p in zip(self.ids, self.projectors, strict=True):
            mujoco.mj_jacSite(self.model, self.data, self._jacp, None, s)
            rows.append(p @ self._jacp[:, dofs])
        return np.vstack(rows)


@dataclasses.dataclass(frozen=True)
class _Chain:
    """The moving joints' dof and qpos addresses and ranges [rad or m] (infinite where unlimited)."""

    dofs: np.ndarray
    qadr: np.ndarray
    limited: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def _joint_chain(model: mujoco.MjModel, joints: Sequence[str] | None) -> tuple[list[str], _Chain]:
    """The names of the joints that move (default: every hinge and slide joint) and their addresses.

    Raises:
        ModelError: A name that is no hinge or slide joint (the message lists the valid names).
    """
    sliding = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    movable = {n: j for j, n in enumerate(_names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt))
               if int(model.jnt_type[j]) in sliding and n}
    names = list(movable) if joints is None else list(joints)
    for n in names:
        if n not in movable:
            raise ModelError(f"no hinge or slide joint named {n!r} in the model; valid names: {sorted(movable)}")
    jnt = np.array([movable[n] for n in names], dtype=int)
    limited = model.jnt_limited[jnt].astype(bool)
    return names, _Chain(dofs=model.jnt_dofadr[jnt], qadr=model.jnt_qposadr[jnt], limited=limited,
                         lo=np.where(limited, model.jnt_range[jnt, 0], -np.inf),
                         hi=np.where(limited, model.jnt_range[jnt, 1], np.inf))


def _gauss_newton(sites: _Sites, chain: _Chain, q: np.ndarray, *, tolerance_m: float,
                  max_iterations: int) -> np.ndarray:
    """Damped Gauss-Newton from ``q`` until every target is within ``tolerance_m`` [m], the
    budget is spent or no step shrinks |r| (backtracking halves the step)."""
    r, parts = sites.residual(q)
    for _ in range(max_iterations):
        if max(np.linalg.norm(p) for p in parts) <= tolerance_m:
            break
        step = _pinned_step(sites.jacobian(chain.dofs), r, q[chain.qadr], chain.lo, chain.hi)
        while np.max(np.abs(step)) >= _STALL:  # backtracking: accept only steps that shrink |r|
            trial = q.copy()
            trial[chain.qadr] += step
            r_new, parts_new = sites.residual(trial)
            if np.linalg.norm(r_new) < np.linalg.norm(r):
                break
            step = 0.5 * step
        else:
            break  # no descent left: converged as far as it goes
        q, r, parts = trial, r_new, parts_new
    return q


def _moving(model: mujoco.MjModel, site: int, names: Sequence[str]) -> list[str]:
    """The joints of ``names`` that move ``site``: those of its body and the bodies above it."""
    chain, body = set(), int(model.site_bodyid[site])
    while body > 0:
        chain.add(body)
        body = int(model.body_parentid[body])
    return [n for n in names if int(model.jnt_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)]) in chain]


def _pinned_step(J: np.ndarray, r: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Damped least-squares step of the movable joints; joints that would leave their range stop at the bound."""
    n = J.shape[1]
    free, step = np.ones(n, dtype=bool), np.zeros(n)
    lam = float(np.linalg.norm(r))
    for _ in range(n):
        rhs = np.concatenate([r - J[:, ~free] @ step[~free], np.zeros(int(free.sum()))])
        A = np.vstack([J[:, free], lam * np.eye(int(free.sum()))])
        step[free] = np.linalg.lstsq(A, rhs, rcond=None)[0] if free.any() else step[free]
        over = free & ((q + step < lo) | (q + step > hi))
        if not over.any():
            break
        step[over] = np.clip(q + step, lo, hi)[over] - q[over]
        free &= ~over
    return step


def _work(model: mujoco.MjModel) -> tuple[mujoco.MjData, mink.Configuration]:
    """An MjData and a mink Configuration of ``model`` for this thread, reset to a new MjData's
    defaults: kept for the thread's last :data:`_WORK_MODELS` models (a sweep solves one model's
    postures many times; allocating the two costs about 3 ms for a 7-dof arm, more than its solve)."""
    kept = _WORK.__dict__.setdefault("models", {})
    work = kept.pop(id(model), None)
    if work is None or work[0] is not model:
        work = (model, mujoco.MjData(model), mink.Configuration(model))
    kept[id(model)] = work   # (the model held: its id is not reused while kept)
    while len(kept) > _WORK_MODELS:
        del kept[next(iter(kept))]
    mujoco.mj_resetData(model, work[1])
    mujoco.mj_resetData(model, work[2].data)
    return work[1], work[2]


def _mink_phase(configuration: mink.Configuration, q: np.ndarray, targets: Sequence[SiteTarget],
                goals: list[np.ndarray], dofs: np.ndarray, has_limits: bool, max_iterations: int) -> np.ndarray:
    """mink differential IK with full steps (dt = 1) until every site is within ``_HANDOVER_M``, on
    ``configuration`` (reset: :func:`_work`) from q."""
    model = configuration.model
    configuration.update(q)
    tasks = [mink.FrameTask(t.site, "site", position_cost=1.0, orientation_cost=0.0, lm_damping=1.0) for t in targets]
    frozen = sorted(set(range(model.nv)) - {int(d) for d in dofs})
    constraints = [mink.DofFreezingTask(model, dof_indices=frozen)] if frozen else None
    limits = [mink.ConfigurationLimit(model)] if has_limits else []
    for _ in range(max_iterations):
        worst = 0.0
        for task, t, goal in zip(tasks, targets, goals, strict=True):
            # Target orientation = current site orientation: with orientation cost 0 the position
            # part of mink's se(3) log error is then exactly R^T (p* - p), not coupled to rotation.
            site = configuration.data.site(t.site)
            task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(site.xmat.reshape(3, 3)), goal))
            worst = max(worst, float(np.linalg.norm(goal - site.xpos)))
        if worst < _HANDOVER_M:
            break
        v = mink.solve_ik(configuration, tasks, dt=1.0, solver="daqp", limits=limits, constraints=constraints)
        if np.max(np.abs(v)) < _STALL:
            break
        configuration.integrate_inplace(v, 1.0)
    return configuration.q.copy()
