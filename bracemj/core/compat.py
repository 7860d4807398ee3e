"""The MuJoCo calls whose signatures or fields changed between versions, in one place.

bracemj targets MuJoCo >= 4.0.1 (``<dcmotor>`` with inductance, ``mj_jacDot``,
``mj_fullM(m, d, dst)``). Everything else in the package calls these wrappers, so a future
signature change is mended here only. The MuJoCo functions compiled code calls (``mj_step1``,
``mj_step2``, ``mj_getState``, ``mj_mulJacTVec`` by their C symbols) and the ``mjData`` fields it
reads are in :mod:`bracemj.core.compat_compiled`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import mujoco
import numpy as np

MUJOCO_VERSION: str = mujoco.__version__

#: dcmotor parameter layout of MuJoCo 4.0: gainprm = (R [Ohm], K [N m/A], ...),
#: dynprm = (L/R [s], ...). Read by :func:`dcmotor_constants`.
_GAIN_R, _GAIN_K, _DYN_TAU = 0, 1, 0


def full_mass_matrix(model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray) -> np.ndarray:
    """Dense joint-space inertia M(q) [kg m^2], including reflected rotor inertia k^2 I_m.

    Args:
        model: The compiled model.
        data: Data after at least ``mj_fwdPosition`` (e.g. after ``mj_step1``).
        out: (nv, nv) array to fill.

    Returns:
        ``out``.
    """
    mujoco.mj_fullM(model, data, out)
    return out


def solve_mass(model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray, rhs: np.ndarray) -> None:
    """Solve M x = rhs row by row with MuJoCo's factorization of M (no explicit inverse).

    Args:
        model: The compiled model.
        data: Data after ``mj_fwdPosition`` (the factorization qLD is current).
        out: (k, nv) C-contiguous array receiving x.
        rhs: (k, nv) C-contiguous right-hand sides.
    """
    mujoco.mj_solveM(model, data, out, rhs)


def site_jacobian(model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray, site_id: int) -> None:
    """Translational Jacobian of a site, d(x, y, z)/dq [m/rad], into ``out`` (3, nv)."""
    mujoco.mj_jacSite(model, data, out, None, site_id)


def site_jacobian_dot(model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray, site_id: int) -> None:
    """Time derivative of the site's translational Jacobian [m/(rad s)] into ``out`` (3, nv).

    Needs ``mj_kinematics``, ``mj_comPos`` and ``mj_comVel`` at the current state
    (``mj_step1`` runs all three).
    """
    mujoco.mj_jacDot(model, data, out, None, data.site_xpos[site_id], model.site_bodyid[site_id])


def contact_force(model: mujoco.MjModel, data: mujoco.MjData, contact_id: int) -> np.ndarray:
    """Force of one contact in its contact frame (normal, tangent1, tangent2, torques) [N, N m]."""
    out = np.zeros(6)
    mujoco.mj_contactForce(model, data, contact_id, out)
    return out


def dcmotor_constants(model: mujoco.MjModel, actuator_id: int) -> dict[str, float]:
    """Electrical constants of a ``<dcmotor>`` actuator as the compiler stored them.

    Returns:
        ``resistance_ohm`` R [Ohm], ``motorconst_Nm_per_A`` K [N m/A = V s/rad],
        ``inductance_H`` L [H], ``gear`` k [-], ``armature_kgm2`` rotor inertia I_m [kg m^2]
        and ``damping_Nms`` rotor-side viscous friction [N m s/rad].
    """
    if model.actuator_dyntype[actuator_id] != mujoco.mjtDyn.mjDYN_DCMOTOR:
        from bracemj.errors import ModelError

        raise ModelError(f"actuator {model.actuator(actuator_id).name!r} is not a <dcmotor>")
    resistance = float(model.actuator_gainprm[actuator_id, _GAIN_R])
    tau = float(model.actuator_dynprm[actuator_id, _DYN_TAU])
    return {
        "resistance_ohm": resistance,
        "motorconst_Nm_per_A": float(model.actuator_gainprm[actuator_id, _GAIN_K]),
        "inductance_H": tau * resistance,
        "gear": float(model.actuator_gear[actuator_id, 0]),
        "armature_kgm2": float(model.actuator_armature[actuator_id]),
        "damping_Nms": float(model.actuator_damping[actuator_id]),
    }


def add_dcmotor(spec: mujoco.MjSpec, *, name: str, joint: str, resistance_ohm: float, motorconst_Nm_per_A: float,
                inductance_H: float, gear: float, armature_kgm2: float, damping_Nms: float) -> None:
    """Add a ``<dcmotor>`` on ``joint`` to ``spec``: voltage input, winding current as its
    state (inductance L), joint torque k K I, back-EMF K k qdot, rotor inertia I_m and rotor-side
    viscous friction d_m reflected by k^2 (MuJoCo 4.0's ``set_to_dcmotor``; the compiled
    parameters equal those of the XML element, ``tests/test_model.py``)."""
    actuator = spec.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    actuator.set_to_dcmotor(motorconst=[motorconst_Nm_per_A, 0.0], resistance=resistance_ohm,
                            inductance=[inductance_H, 0.0])
    actuator.gear[0] = gear
    actuator.armature = armature_kgm2
    actuator.damping[0] = damping_Nms
    # No limits: the file's own actuator defaults (e.g. a position servo's ctrlrange) must not clip it.
    actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    actuator.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE


def set_joint_dynamics(joint: mujoco.MjsJoint, *, frictionloss_Nm: float | None, damping_Nms_per_rad: float | None,
                       armature_kgm2: float | None) -> None:
    """Set a spec joint's dry friction [N m], linear viscous damping [N m s/rad] and armature
    [kg m^2]; None leaves a value as it is (MuJoCo 4's joint damping is a polynomial: its
    first coefficient is the linear one)."""
    if frictionloss_Nm is not None:
        joint.frictionloss = frictionloss_Nm
    if damping_Nms_per_rad is not None:
        joint.damping[0] = damping_Nms_per_rad
    if armature_kgm2 is not None:
        joint.armature = armature_kgm2


def scale_dcmotor(actuator: mujoco.MjsActuator, *, motorconst_scale: float, resistance_scale: float,
                  inductance_scale: float) -> None:
    """Scale the motor constant K, the resistance R and the inductance L of a ``<dcmotor>`` in a spec.

    MuJoCo 4.0 stores them as gainprm = (R, K, ...) and dynprm = (L/R, ...) (see
    :func:`dcmotor_constants`), so L/R scales by ``inductance_scale / resistance_scale``.

    Raises:
        ModelError: The actuator is not a ``<dcmotor>``.
    """
    if actuator.dyntype != mujoco.mjtDyn.mjDYN_DCMOTOR:
        from bracemj.errors import ModelError

        raise ModelError(f"actuator {actuator.name!r} is not a <dcmotor>")
    actuator.gainprm[_GAIN_R] *= resistance_scale
    actuator.gainprm[_GAIN_K] *= motorconst_scale
    actuator.dynprm[_DYN_TAU] *= inductance_scale / resistance_scale


def joint_damping_spec(joint: mujoco.MjsJoint) -> float:
    """The viscous damping [N m s/rad] of a spec joint (MuJoCo 4.0: the first of ``damping``'s three values)."""
    return float(joint.damping[0])



#: ``intprm`` of a contact sensor reporting (found, force): data bits found | force, reduce
#: none, one contact (MuJoCo 4.0's encoding of ``data="found force" num="1"``).
_CONTACT_FOUND_FORCE = (3, 0, 1)


def add_contact_sensor(spec: mujoco.MjSpec, *, name: str, geom1: str, geom2: str) -> None:
    """Add a contact sensor between two geoms reporting (found, normal, tangent1, tangent2)
    [-, N, N, N] in the contact frame."""
    sensor = spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_GEOM,
                             objname=geom1, reftype=mujoco.mjtObj.mjOBJ_GEOM, refname=geom2)
    sensor.intprm[:3] = _CONTACT_FOUND_FORCE


def warning_counts(data: mujoco.MjData) -> np.ndarray:
    """How many times each MuJoCo warning (mjtWarning order) has fired on this data (a copy).

    Uses the vectorized ``data.warning.number`` view (about 1 us) rather than one struct per
    warning (about 80 us).
    """
    return data.warning.number.copy()


WARNING_NAMES: tuple[str, ...] = tuple(
    name for name, _ in sorted(mujoco.mjtWarning.__members__.items(), key=lambda kv: int(kv[1]))
    if name != "mjNWARNING"
)


@contextlib.contextmanager
def captured_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warning messages instead of letting MuJoCo print them and append to
    ``MUJOCO_LOG.TXT`` in the working directory; the previous handler is restored on exit.

    Yields:
        The list that receives each warning's text (e.g. "Nan, Inf or huge value in QACC at
        DOF 1. The simulation is unstable. Time = 0.0200.").
    """
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


#: Index of ``number`` in the last axis of ``mujoco.batch.Batch.warning`` (nsim, mjNWARNING, 2):
#: the rows hold mjWarningStat as (lastinfo, number).
BATCH_WARNING_NUMBER: int = 1


def batch_warning_counts(warning: np.ndarray) -> np.ndarray:
    """How many times each MuJoCo warning has fired per simulation of a batch, (nsim, mjNWARNING) (a copy).

    Args:
        warning: ``Batch.warning``, (nsim, mjNWARNING, 2) int32.
    """
    return warning[..., BATCH_WARNING_NUMBER].copy()


def point_jacobian(
    model: mujoco.MjModel, data: mujoco.MjData, point: np.ndarray, body_id: int
) -> tuple[np.ndarray, np.ndarray]:
    """Translational [m/rad] and rotational [rad/rad] Jacobians, each (3, nv), of a point
    fixed to ``body_id`` that currently sits at the world position ``point`` [m]."""
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jac(model, data, jacp, jacr, np.asarray(point, dtype=float), int(body_id))
    return jacp, jacr


def point_jacobian_dot(model: mujoco.MjModel, data: mujoco.MjData, point: np.ndarray, body_id: int) -> np.ndarray:
    """Time derivative of :func:`point_jacobian`'s translational part [m/(rad s)], (3, nv).

    Needs ``mj_kinematics``, ``mj_comPos`` and ``mj_comVel`` at the current state.
    """
    out = np.zeros((3, model.nv))
    mujoco.mj_jacDot(model, data, out, None, np.asarray(point, dtype=float), int(body_id))
    return out


def constraint_jacobian(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The constraint Jacobian ``efc_J`` as a dense (nefc, nv) array, whichever storage
    (dense or sparse, ``opt.jacobian``) MuJoCo chose for this model."""
    nefc, nv = int(data.nefc), model.nv
    if not mujoco.mj_isSparse(model):
        return np.array(data.efc_J[: nefc * nv]).reshape(nefc, nv)
    dense = np.zeros((nefc, nv))
    for row in range(nefc):
        adr, nnz = int(data.efc_J_rowadr[row]), int(data.efc_J_rownnz[row])
        dense[row, data.efc_J_colind[adr : adr + nnz]] = data.efc_J[adr : adr + nnz]
    return dense


#: Constraint rows that act on the joints rather than at a contact: dry joint and tendon
#: friction (``frictionloss``), joint and tendon limits, equality constraints.
JOINT_SIDE_ROWS = (mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF, mujoco.mjtConstraint.mjCNSTR_FRICTION_TENDON,
                   mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT, mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON,
                   mujoco.mjtConstraint.mjCNSTR_EQUALITY)


def has_joint_side_rows(model: mujoco.MjModel) -> bool:
    """Whether ``model`` can make any row of :data:`JOINT_SIDE_ROWS` (dry friction on a dof or
    tendon, a limited joint or tendon, an equality constraint), so that
    :func:`joint_side_force` can be non-zero."""
    return bool(np.any(model.dof_frictionloss > 0.0) or np.any(model.tendon_frictionloss > 0.0)
                or np.any(model.jnt_limited) or np.any(model.tendon_limited) or model.neq > 0)


def joint_side_force(model: mujoco.MjModel, data: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
    r"""Generalized force of MuJoCo's constraint rows that are not contacts [N m], (nv,).

    .. math::
        Q_j = \sum_{r \in \text{joint side}} J_r^T f_r

    over the rows of :data:`JOINT_SIDE_ROWS` (``efc_type``), by ``mj_mulJacTVec`` (dense or
    sparse ``efc_J``). With the actuators and the passive forces these are every generalized
    force MuJoCo applies besides the contacts', so Eq. 1's "applied torque" is
    ``qfrc_actuator + Q_j`` (the passive forces are in its a). Zero on an arm without joint
    friction, limits or equalities.

    Args:
        model: The compiled model.
        data: Data after the constraint solver (``mj_step`` or ``mj_forward``).
        out: (nv,) array to fill, or None for a new one.

    Returns:
        ``out`` (or the new array).
    """
    res = np.zeros(model.nv) if out is None else out
    # MuJoCo 4 orders the rows equality (ne), friction (nf), limit (nl), then contact: the joint-side
    # rows are the first ne + nf + nl (tests/test_compat.py checks the order on every row type).
    k = int(data.ne + data.nf + data.nl)
    if k == 0:
        res[:] = 0.0
        return res
    force = np.zeros(int(data.nefc))
    force[:k] = data.efc_force[:k]
    mujoco.mj_mulJacTVec(model, data, res, force)
    return res


def enable_energy(model: mujoco.MjModel) -> None:
    """Make MuJoCo compute ``data.energy`` = (potential, kinetic) [J] at every step.

    The flag adds a diagnostic only; the dynamics are unchanged.
    """
    model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)


def total_mass(model: mujoco.MjModel) -> float:
    """Sum of all body masses [kg]."""
    return float(mujoco.mj_getTotalmass(model))


# --- Rendering (bracemj.view.render, bracemj.view.viewer): OpenGL backend, offscreen buffer, viewer text. ---


def use_gl_backend(name: str) -> None:
    """Make ``mujoco.Renderer`` open its OpenGL context with backend ``name``.

    MuJoCo picks the backend from ``MUJOCO_GL`` when ``mujoco`` is first imported (in MuJoCo
    4.0, module ``mujoco.rendering.classic.gl_context``); this rebinds the class the Renderer
    instantiates, so the choice can be made after ``import mujoco``.

    Args:
        name: ``"egl"``, ``"osmesa"``, ``"glfw"`` or ``"cgl"`` (the ``mujoco.<name>`` module).

    Raises:
        ImportError: The backend does not load here, or PyOpenGL was already bound to another
            platform in this process (set ``MUJOCO_GL`` before starting Python then).
    """
    import importlib
    import os
    import sys

    from mujoco.rendering.classic import gl_context

    if "OpenGL" not in sys.modules:
        # Only read when PyOpenGL is first imported; the backend module sets it to its own
        # platform, and a value inherited from a parent process would make it refuse.
        os.environ.pop("PYOPENGL_PLATFORM", None)
    context_cls = importlib.import_module(f"mujoco.{name}").GLContext
    gl_context.GLContext = context_cls
    mujoco.GLContext = context_cls


def gl_renderer_name() -> str:
    """``GL_RENDERER`` of a 1x1 context of the current backend, e.g. ``"llvmpipe (LLVM 15.0.6, 256 bits)"``."""
    from OpenGL import GL

    context = mujoco.GLContext(1, 1)
    try:
        context.make_current()
        name = GL.glGetString(GL.GL_RENDERER)
    finally:
        context.free()
    if name is None:
        raise RuntimeError("the backend created no usable OpenGL context")
    return name.decode()


def prepare_offscreen(model: mujoco.MjModel, *, width: int, height: int, samples: int) -> None:
    """Size the offscreen framebuffer [px] for a ``width`` x ``height`` Renderer and set its
    multisampling (0 = none); both must be set before the Renderer is created."""
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    model.vis.quality.offsamples = samples


def viewer_set_text(handle, text: str) -> None:
    """Show ``text`` in the top-left corner of a passive viewer (``Handle.set_texts``, MuJoCo >= 3.3)."""
    handle.set_texts((mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT, text, ""))


def joint_damping(model: mujoco.MjModel) -> np.ndarray:
    """Total viscous damping per dof [N m s/rad]: the joint's own plus the ``<dcmotor>``
    rotor-side damping reflected through the gear (gear^2 d_m), as MuJoCo 4 applies it in
    ``qfrc_passive``."""
    total = np.array(model.dof_damping, dtype=float)
    for i in range(model.nu):
        dof = int(model.jnt_dofadr[model.actuator_trnid[i, 0]])
        total[dof] += float(model.actuator_damping[i]) * float(model.actuator_gear[i, 0]) ** 2
    return total


#: MuJoCo 4.0.1 draws an ``mjGEOM_ARROW`` over half of its ``size[2]`` (measured offscreen:
#: a 0.4 m arrow connector covers the pixels of a 0.2 m cylinder connector).
_ARROW_DRAWN_FRACTION = 0.5


def arrow_connector(geom: mujoco.MjvGeom, *, radius_m: float, start: np.ndarray, end: np.ndarray) -> None:
    """Make ``geom`` an arrow drawn from ``start`` to ``end`` [m] with shaft radius ``radius_m``."""
    start = np.asarray(start, dtype=float)
    stretched = start + (np.asarray(end, dtype=float) - start) / _ARROW_DRAWN_FRACTION
    mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, radius_m, start, stretched)


#: Seconds to wait for the passive viewer's thread to finish after the window is closed.
VIEWER_JOIN_TIMEOUT_S = 10.0


@contextlib.contextmanager
def passive_viewer(model: mujoco.MjModel, data: mujoco.MjData, *, key_callback: Callable[[int], None],
                   show_panels: bool = False) -> Iterator:
    """``mujoco.viewer.launch_passive`` as a context manager that also waits for the viewer's
    thread on exit: in MuJoCo 4.0 ``Handle.close`` only requests the exit, and an interpreter
    that shuts down while that thread still tears the window down crashes (SIGSEGV). The side
    panels start hidden unless ``show_panels`` (Tab and Shift-Tab show them)."""
    import threading

    import mujoco.viewer

    before = set(threading.enumerate())
    handle = mujoco.viewer.launch_passive(model, data, key_callback=key_callback, show_left_ui=show_panels,
                                          show_right_ui=show_panels)
    started = [t for t in threading.enumerate() if t not in before]
    try:
        yield handle
    finally:
        handle.close()
        for thread in started:
            thread.join(VIEWER_JOIN_TIMEOUT_S)
