"""From cases to what the engines run: the initial posture (inverse kinematics) and the
controller with its tasks, stacked over a batch of runs that share one arm layout."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from bracemj.core.case import CONTROLLERS, Case
from bracemj.core.ik import SiteTarget, solve_posture
from bracemj.core.kinematics import initial_posture
from bracemj.core.model import Arm, site_plane_normal, task_axes
from bracemj.errors import CaseError, ModelError
from bracemj.law.contact import contact_tangents, current_loop_gains
from bracemj.law.controller import PaperController
from bracemj.law.gains import task_gains, task_inertia
from bracemj.law.tasks import PointTask, PostureTask, TangentialTask


def _seed(case: Case, arm: Arm) -> np.ndarray:
    m = arm.model
    q0 = m.key_qpos[0].copy() if m.nkey else np.zeros(m.nq)
    if case.q0_rad is not None:
        q0[arm.qpos_adr] = case.q0_rad
    return q0


def closed_form_posture(case: Case, arm: Arm) -> np.ndarray | None:
    """The exact posture of a planar arm made of two 2-link sub-chains (the paper's arm, any
    link lengths), or None for any other arm.

    It applies when the arm has 4 hinges about the world x axis in one chain from the origin,
    one brace whose site is joint 3's anchor, and the hand on link 4's body
    (:func:`bracemj.core.kinematics.initial_posture`, both sub-chains elbow-up).
    """
    m = arm.model
    if m.nv != 4 or len(case.braces) != 1 or not (m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE).all():
        return None
    bodies = [int(m.jnt_bodyid[j]) for j in range(4)]
    chain_ok = all(int(m.body_parentid[bodies[k + 1]]) == bodies[k] for k in range(3))
    if not chain_ok or not (m.jnt_axis == (1.0, 0.0, 0.0)).all() or m.jnt_pos.any():
        return None
    if not ((m.body_quat[bodies] == (1.0, 0.0, 0.0, 0.0)).all() and not m.body_pos[bodies[0]].any()):
        return None
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, case.braces[0].site)
    if int(m.site_bodyid[site]) != bodies[1] or not np.array_equal(m.site_pos[site], m.body_pos[bodies[2]]):
        return None
    if int(m.site_bodyid[arm.hand_site]) != bodies[3]:
        return None
    offsets = [m.body_pos[bodies[1]], m.body_pos[bodies[2]], m.body_pos[bodies[3]], m.site_pos[arm.hand_site]]
    if any(o[0] != 0.0 for o in offsets):
        return None
    lengths = tuple(float(np.hypot(o[1], o[2])) for o in offsets)
    if any(o[2] != 0.0 or o[1] <= 0.0 for o in offsets):
        return None
    elbow, hand = case.braces[0].target_m, case.initial_hand_m
    if elbow[0] != 0.0 or hand[0] != 0.0:
        return None
    q = m.qpos0.copy()
    hand_name = "the hand's start hand0_m" if case.hand0_m is not None else "the hand's start (trajectory.center_m)"
    q[arm.qpos_adr] = initial_posture(elbow=(elbow[1], elbow[2]), hand=(hand[1], hand[2]), lengths=lengths,
                                      elbow_name=f"[[brace]] {case.braces[0].site!r} target_m", hand_name=hand_name)
    return q


#: Postures kept (a sweep's grid cycles through all of its cases).
_POSTURE_CACHE_SIZE = 4096


@functools.lru_cache(maxsize=_POSTURE_CACHE_SIZE)
def _posture(case: Case, arm: Arm) -> tuple[float, ...]:
    try:
        exact = closed_form_posture(case, arm)
    except CaseError as exc:
        raise CaseError(f"case {case.name!r}: initial posture: {exc}") from None
    if exact is not None:
        return tuple(exact.tolist())
    targets = [SiteTarget(b.site, b.target_m) for b in case.braces]
    targets.append(SiteTarget(case.hand, case.initial_hand_m))
    try:
        q = solve_posture(arm.model, targets=targets, q0=_seed(case, arm), joints=case.joints)
    except CaseError as exc:
        raise CaseError(f"case {case.name!r}: initial posture: {exc}") from None
    except ModelError as exc:
        raise ModelError(f"case {case.name!r}: {exc}") from None
    return tuple(q.tolist())


def initial_qpos(case: Case, arm: Arm) -> np.ndarray:
    """qpos at t = 0 [rad]: every brace site at its target, the hand at its start (IK from
    ``q0_rad``, else the model's first keyframe, else zeros).

    Raises:
        CaseError: A target cannot be reached; the message names the site.
    """
    return np.array(_posture(case, arm))


def initial_data(case: Case, arm: Arm, *, data: mujoco.MjData | None = None) -> mujoco.MjData:
    """MjData at the initial posture, zero velocity and current, t = 0, forwarded.

    Args:
        case: Gives the posture.
        arm: Its compiled model.
        data: An MjData of ``arm.model`` to reset in place (default: a new one).
    """
    if data is None:
        data = mujoco.MjData(arm.model)
    else:
        mujoco.mj_resetData(arm.model, data)
    data.qpos[:] = initial_qpos(case, arm)
    mujoco.mj_forward(arm.model, data)
    return data


def _column(cases: Sequence[Case], get) -> np.ndarray:
    return np.asarray([get(c) for c in cases], dtype=float)


def make_controller(cases: Sequence[Case], arms: Sequence[Arm]) -> PaperController:
    """The controller of a batch (runs sharing the first arm's layout, sites and surfaces).

    The hand task drives the directions the hand can move in (the arm's plane for a planar
    arm, else x, y, z); each brace's tangential task the tangents it can move along.
    """
    case0, arm0 = cases[0], arms[0]
    data = initial_data(case0, arm0)
    m = arm0.model
    hand_plane = site_plane_normal(m, data, arm0.hand_site)
    traj = [c.trajectory for c in cases]
    bases = [t.basis for t in traj]
    hand = PointTask(
        site_index=0,
        axes=task_axes(hand_plane),
        center_m=np.asarray([t.center_m for t in traj]),
        radius_m=_column(cases, lambda c: c.trajectory.radius_m),
        omega_rad_per_s=2.0 * np.pi / _column(cases, lambda c: c.trajectory.period_s),
        u=np.asarray([b[0] for b in bases]),
        v=np.asarray([b[1] for b in bases]),
        kp_N_per_m=_column(cases, lambda c: c.trajectory.kp_N_per_m),
        kd_Ns_per_m=_column(cases, lambda c: c.trajectory.kd_Ns_per_m),
        bias_gain=_column(cases, lambda c: float(c.trajectory.gravity_compensation)),
    )
    _bandwidth_gains(hand, [c.trajectory for c in cases], arms, cases, site=arm0.hand_site, rows=hand.axes)
    tasks: list = [hand]
    for i, brace in enumerate(case0.braces):
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, brace.site)
        task = TangentialTask(
            site_index=1 + i,
            surface=brace.surface,
            plane_normal=site_plane_normal(m, data, site),
            target_m=np.asarray([c.braces[i].target_m for c in cases]),
            kp_N_per_m=_column(cases, lambda c, i=i: c.braces[i].kp_N_per_m),
            kd_Ns_per_m=_column(cases, lambda c, i=i: c.braces[i].kd_Ns_per_m),
        )
        _bandwidth_gains(task, [c.braces[i] for c in cases], arms, cases, site=site,
                         rows=task.tangents(np.asarray(brace.target_m)[None])[0])
        tasks.append(task)
    if case0.posture.active:
        tasks.append(PostureTask(
            qref_rad=np.stack([initial_qpos(c, a)[a.qpos_adr] for c, a in zip(cases, arms, strict=True)]),
            kp_Nm_per_rad=_column(cases, lambda c: c.posture.kp_Nm_per_rad),
            kd_Nms_per_rad=_column(cases, lambda c: c.posture.kd_Nms_per_rad),
        ))
    if any(c.controller != case0.controller for c in cases):
        raise CaseError("one controller batch needs the same controller in every run")
    cls = controller_class(case0.controller)
    gains = np.stack([a.voltage_gain_V_per_Nm for a in arms])
    if cls is PaperController:   # the compiled law compensates the joints' dry friction the model states
        return cls.for_cases(cases, tasks=tasks, voltage_gain_V_per_Nm=gains,
                             joint_friction_Nm=np.stack([a.model.dof_frictionloss for a in arms]),
                             contact_tangents=contact_tangents(case0, arm0, data) if case0.braced else (),
                             current_loop=_current_loop(cases, arms, hand=hand))
    return cls.for_cases(cases, tasks=tasks, voltage_gain_V_per_Nm=gains)


def _current_loop(cases: Sequence[Case], arms: Sequence[Arm], *, hand: PointTask) -> np.ndarray | None:
    """The contact law's current loop on each run's MODEL motors (:func:`bracemj.law.contact.current_loop_gains`),
    no faster than the hand task's 1 / sqrt(K_p / Lambda) at q0 where the run's state is measured
    (a ``[sensors]`` table), (3, n, nv); None where the first case's braces are all under the
    normal law (v = K_v tau)."""
    if not any(b.force_law == "contact" for b in cases[0].active_braces):
        return None
    loops = []
    for r, (case, arm) in enumerate(zip(cases, arms, strict=True)):
        period = case.sensors.control_period_s or case.timestep_s
        task_time_s = 0.0
        if not case.sensors.is_ideal:
            inertia_kg = task_inertia(arm.model, initial_data(case, arm), site=arm.hand_site, rows=hand.axes)
            stiffness = hand.kp_N_per_m[r] / inertia_kg
            task_time_s = 1.0 / math.sqrt(stiffness) if stiffness > 0 else math.inf
        loops.append(current_loop_gains(resistance_ohm=arm.resistance_ohm, inductance_H=arm.inductance_H,
                                        torque_per_A=arm.gear * arm.motorconst_Nm_per_A, period_s=period,
                                        delay_periods=case.sensors.delay_periods, task_time_s=task_time_s))
    return np.stack(loops, axis=1)


def _bandwidth_gains(task, tables: Sequence, arms: Sequence[Arm], cases: Sequence[Case], *, site: int,
                     rows: np.ndarray) -> None:
    """Where a run's table (its trajectory or brace) gives ``bandwidth_Hz``, the task's K_p and K_d
    of that run from it and the free arm's task-space inertia at q0 (:func:`bracemj.law.gains.task_gains`)."""
    for r, (table, arm, case) in enumerate(zip(tables, arms, cases, strict=True)):
        if table.bandwidth_Hz is not None:
            task.kp_N_per_m[r], task.kd_Ns_per_m[r] = task_gains(
                arm.model, initial_data(case, arm), site=site, rows=rows, bandwidth_Hz=table.bandwidth_Hz,
                damping_ratio=table.damping_ratio)


#: Controllers registered beyond the shipped two, name -> class.
_REGISTERED: dict[str, type] = {}


def register_controller(name: str, cls: type, *, description: str) -> None:
    """Make ``cls`` a control law cases may name (``controller = name``).

    ``cls`` has ``for_cases(cases, *, tasks, voltage_gain_V_per_Nm)``, ``__call__(state,
    solve_mass) -> Command``, ``braced``, ``p`` and ``free()`` (as
    :class:`~bracemj.law.controller.PaperController`).
    """
    _REGISTERED[name] = cls
    CONTROLLERS[name] = description


def controller_class(name: str) -> type:
    """The class of the control law a case names (one of :data:`bracemj.core.case.CONTROLLERS`)."""
    if name == "paper":
        return PaperController
    if name == "optimal":
        from bracemj.law.optimal import OptimalController  # qpsolvers only when asked for

        return OptimalController
    if name not in _REGISTERED:
        raise CaseError(f"controller must be one of {sorted(CONTROLLERS)}, got {name!r}")
    return _REGISTERED[name]


def brace_site_ids(case: Case, arm: Arm) -> list[int]:
    """Site ids of the hand and of every brace of the case, in the controller's order."""
    m = arm.model
    return [arm.hand_site, *(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, b.site) for b in case.braces)]


def reachable_fraction(case: Case, arm: Arm, *, data: mujoco.MjData | None = None) -> float:
    """The share of the hand's circle within reach of the links beyond the last brace (from
    that brace's target), the condition of the paper's Sec. 4.3 grid [-] (the mean of
    :func:`circle_in_reach`).

    Args:
        case: The circle, the braces and the posture.
        arm: Its compiled model.
        data: MjData of ``arm.model`` at the case's initial posture, forwarded
            (:func:`initial_data`); default: one built here, and the share kept per case and arm.
    """
    if data is None:
        return _reachable_fraction(case, arm)
    return float(np.mean(circle_in_reach(case, arm, data=data)))


@functools.lru_cache(maxsize=_POSTURE_CACHE_SIZE)
def _reachable_fraction(case: Case, arm: Arm) -> float:
    """:func:`reachable_fraction` from a fresh :func:`initial_data` [-]."""
    return reachable_fraction(case, arm, data=initial_data(case, arm))


def circle_in_reach(case: Case, arm: Arm, *, data: mujoco.MjData | None = None) -> np.ndarray:
    """Whether each of :data:`CIRCLE_SAMPLES` points of the hand's circle, at t = k T_c / N,
    is within reach of the links beyond the last brace (from that brace's target), (N,) bool.

    The reach is the sum of the distances between consecutive joint anchors from the last
    braced site to the hand at the initial posture (the free arm: from the first joint), an
    upper bound of the distance the chain can span [m].

    Args:
        case: The circle, the braces and the posture.
        arm: Its compiled model.
        data: MjData of ``arm.model`` at the case's initial posture, forwarded
            (:func:`initial_data`, read only); default: one built here.
    """
    m = arm.model
    if data is None:
        data = initial_data(case, arm)
    hand_body = int(m.site_bodyid[arm.hand_site])
    if case.braces:
        start_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, case.braces[-1].site)
        start, start_body = np.asarray(case.braces[-1].target_m), int(m.site_bodyid[start_site])
        first = data.site_xpos[start_site]
    else:
        start_body = 0
        start = first = data.xanchor[0].copy()
    chain = []
    b = hand_body
    while b > 0 and b != start_body:
        chain.append(b)
        b = int(m.body_parentid[b])
    anchors = [data.xanchor[j] for body in reversed(chain) for j in range(m.njnt) if m.jnt_bodyid[j] == body]
    points = np.asarray([first, *anchors, data.site_xpos[arm.hand_site]])
    reach = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    circle = case.trajectory.points(np.linspace(0.0, case.trajectory.period_s, CIRCLE_SAMPLES, endpoint=False))
    return np.linalg.norm(circle - start, axis=1) <= reach + 1e-12


#: Points of the circle tested by :func:`circle_in_reach`.
CIRCLE_SAMPLES = 360


def trajectory_reachable(case: Case, arm: Arm, *, data: mujoco.MjData | None = None) -> bool:
    """Whether the whole circle is within reach (:func:`reachable_fraction` = 1).

    Args:
        case: The circle, the braces and the posture.
        arm: Its compiled model.
        data: MjData of ``arm.model`` at the case's initial posture, forwarded
            (:func:`initial_data`); default: one built here.
    """
    return reachable_fraction(case, arm, data=data) == 1.0
