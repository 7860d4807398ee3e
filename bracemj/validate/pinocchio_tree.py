"""A Pinocchio model built from MuJoCo's compiled kinematic tree instead of from the MJCF file.

Pinocchio's MJCF parser cannot stand in for MuJoCo's compiler on every file (Pinocchio 4.1 takes
a geom's inertia only from geoms that collide, ``contype`` or ``conaffinity`` nonzero, while
MuJoCo's ``inertiafromgeom`` takes every geom: on Gymnasium's pusher, whose geoms default to
``contype="0" conaffinity="0"``, it finds 0.18 of the arm's 13.67 kg). This route takes the
*parameters* from the compiled ``MjModel`` and leaves the *algorithms* to Pinocchio:

- taken from MuJoCo: the tree (``body_parentid``), each body's placement in its parent
  (``body_pos``, ``body_quat``), its joints (``jnt_type``, ``jnt_axis``, ``jnt_pos``), its
  inertia (``body_mass``, ``body_ipos``, ``body_iquat``, ``body_inertia``: the compiler's,
  geom-derived ones and bracemj's hand load included), the sites (``site_bodyid``,
  ``site_pos``, ``site_quat``), the joint armature (``dof_armature``) and gravity;
- computed by Pinocchio alone: forward kinematics, the mass matrix (CRBA), the bias forces
  (RNEA), the frame Jacobians and classical accelerations (J̇q̇) and the constrained dynamics.

So it checks MuJoCo's dynamics algorithms, not the compiler's reading of the file (the MJCF
route of :class:`bracemj.validate.pinocchio_arm.PinocchioArm` checks both where the parser
reads the file). Joint damping is a passive force (``qfrc_passive``), in neither M nor the
bias, and is not part of the comparison.

MuJoCo's joint kinematics, reproduced as a chain of Pinocchio joints: a body's joints act in
order, joint k rotating (hinge) or translating (slide) the body about the axis ``jnt_axis``
through its anchor ``jnt_pos`` (both in the body frame). The body frame is therefore
``X T(p_1) J_1 T(p_2 - p_1) J_2 ... J_n T(-p_n)`` with X the body's placement in its parent:
joint 1 sits at ``X T(p_1)`` in its parent joint's frame, joint k at ``T(p_k - p_{k-1})`` in
joint k-1's, and the body (its inertia, its sites and its children) at ``T(-p_n)`` in the last.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

#: Joint types the chain reproduces (one dof each).
_HINGE, _SLIDE = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE


def _rotation(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of MuJoCo's unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def model_from_compiled(pin: Any, m: mujoco.MjModel, site_names: tuple[str, ...]) -> tuple[Any, dict[str, int]]:
    """The Pinocchio model of MuJoCo's compiled tree (module docstring).

    Args:
        pin: The ``pinocchio`` module.
        m: The compiled model.
        site_names: Sites to add as Pinocchio frames.

    Returns:
        (pinocchio Model with MuJoCo's joint names, armature and gravity; frame id of each site).

    Raises:
        ValueError: A joint is neither a hinge nor a slide (the message names it).
    """
    model = pin.Model()
    joint_of = {0: 0}                      # body -> Pinocchio joint it moves with
    in_joint = {0: pin.SE3.Identity()}     # body frame in that joint's frame
    for b in range(1, m.nbody):
        parent = int(m.body_parentid[b])
        x = in_joint[parent] * pin.SE3(_rotation(m.body_quat[b]), np.array(m.body_pos[b]))
        jid, anchor = joint_of[parent], np.zeros(3)
        for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b] + m.body_jntnum[b])):
            axis = np.array(m.jnt_axis[j])
            if m.jnt_type[j] == _HINGE:
                joint = pin.JointModelRevoluteUnaligned(axis)
            elif m.jnt_type[j] == _SLIDE:
                joint = pin.JointModelPrismaticUnaligned(axis)
            else:
                raise ValueError(f"joint {m.joint(j).name!r} is neither a hinge nor a slide")
            pos = np.array(m.jnt_pos[j])
            jid = model.addJoint(jid, joint, x * pin.SE3(np.eye(3), pos - anchor), m.joint(j).name)
            x, anchor = pin.SE3.Identity(), pos
        joint_of[b] = jid
        in_joint[b] = x * pin.SE3(np.eye(3), -anchor)
        rot = _rotation(m.body_iquat[b])
        inertia = pin.Inertia(float(m.body_mass[b]), np.array(m.body_ipos[b]),
                              rot @ np.diag(m.body_inertia[b]) @ rot.T)
        model.appendBodyToJoint(jid, inertia, in_joint[b])
    frames = {}
    for name in site_names:
        s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
        body = int(m.site_bodyid[s])
        placement = in_joint[body] * pin.SE3(_rotation(m.site_quat[s]), np.array(m.site_pos[s]))
        frames[name] = model.addFrame(pin.Frame(name, joint_of[body], placement, pin.FrameType.OP_FRAME))
    armature = np.zeros(model.nv)
    for j in range(1, model.njoints):
        armature[model.joints[j].idx_v] = m.dof_armature[m.jnt_dofadr[m.joint(model.names[j]).id]]
    model.armature = armature
    model.gravity.linear = np.array(m.opt.gravity)
    return model, frames
