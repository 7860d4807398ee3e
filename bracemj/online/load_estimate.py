"""The hand load estimated from what the arm measures: the torque residual.

The controller's model has no load. With the joint states (q, qdot, and qddot from
consecutive velocities), the motors' measured torque tau = k K I (winding current I) and the
nominal model's discrete inverse dynamics (MuJoCo's ``mj_inverse`` with
``mjENBL_INVDISCRETE``, the exact inverse of one ``mj_step`` of the plant, constraints off),
the residual r = tau_inv - tau is what the model lacks: the braces' contact wrenches and the
load M at the hand,

.. math::
    r = \\sum_i [J_i^T\\;J_{r,i}^T]\\,w_i + M\\,\\varphi,\\qquad
    \\varphi = J_h^T (g - \\ddot r_h),

with w_i the unknown wrench (force and moment) on brace i's body, J_h the hand site's
Jacobian and r_h its acceleration. The wrenches are eliminated by projecting onto the
orthogonal complement of the columns C = [J_i^T J_{r,i}^T]_i (P = I - C C^+), which leaves
the joints beyond the braces, and M is the least-squares fit over a window of samples:

.. math::
    \\hat M = \\frac{\\sum_k \\varphi_k^T P_k r_k}{\\sum_k \\varphi_k^T P_k \\varphi_k}.

If the load cannot move any joint beyond the braces (the denominator vanishes relative to its
scale) the load is not observable and the estimate is None.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from bracemj.core.model import Arm
from bracemj.law.params import RANK_RTOL
from bracemj.online.load_schedule import HAND_LOAD_BODY, set_hand_load

#: The load counts as unobservable when sum phi^T P phi falls below this share of sum phi^T phi.
OBSERVABLE_RTOL = 1e-6
#: With encoders (a robot that is not its model), the acceleration of a sample is the filtered
#: velocity's difference over this span [s], not over one control period: one encoder count
#: per 1 ms period is ~1e2 rad/s^2 of acceleration noise (docs/robot.md), over 50 ms it is 50 times
#: less, while the paper's hand accelerates by omega^2 rho = 0.03 m/s^2 (the sample's own lag is
#: negligible at that rate).
MEASURED_SPAN_S = 0.05


class LoadEstimator:
    """Accumulates torque-residual samples and returns one load estimate per window.

    Attributes:
        model: The nominal model (no load, no constraints), the estimator's own copy.
        estimates: (time [s], estimate [kg] or None) of every window closed so far.
    """

    def __init__(self, arm: Arm, *, brace_bodies: list[int]) -> None:
        """Args:
            arm: The run's arm (its model is copied, never changed).
            brace_bodies: Body ids of the braced sites (their wrenches are unknown).
        """
        m = copy.copy(arm.model)
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HAND_LOAD_BODY) >= 0:
            set_hand_load(m, 0.0)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_INVDISCRETE)
        self.model = m
        self._data = mujoco.MjData(m)
        self._hand = arm.hand_site
        self._hand_body = int(m.site_bodyid[arm.hand_site])
        self._brace_bodies = list(brace_bodies)
        self._dofs = np.asarray(arm.dof_adr)
        self._torque_per_A = np.asarray(arm.gear) * np.asarray(arm.motorconst_Nm_per_A)
        self._gravity = m.opt.gravity.copy()
        nv = m.nv
        self._jh = np.zeros((3, nv))
        self._jdot = np.zeros((3, nv))
        self._jb = np.zeros((3, nv))
        self._jr = np.zeros((3, nv))
        self._num = self._den = self._scale = 0.0
        self._count = 0
        self.estimates: list[tuple[float, float | None]] = []

    def add(self, *, qpos: np.ndarray, qvel: np.ndarray, qvel_next: np.ndarray, current_next_A: np.ndarray,
            timestep_s: float) -> None:
        """One sample: the state of a step, the velocity after it and the winding currents
        that drove it (MuJoCo's ``<dcmotor>`` applies k K I of the step's end)."""
        m, d = self.model, self._data
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qacc[:] = (qvel_next - qvel) / timestep_s
        mujoco.mj_inverse(m, d)
        tau = np.zeros(m.nv)
        tau[self._dofs] = self._torque_per_A * current_next_A
        r = d.qfrc_inverse - tau
        mujoco.mj_jacSite(m, d, self._jh, None, self._hand)
        mujoco.mj_jacDot(m, d, self._jdot, None, d.site_xpos[self._hand], self._hand_body)
        phi = self._jh.T @ (self._gravity - (self._jh @ d.qacc + self._jdot @ qvel))
        cols = []
        for body in self._brace_bodies:
            mujoco.mj_jacBody(m, d, self._jb, self._jr, body)
            cols += [self._jb.T.copy(), self._jr.T.copy()]
        if cols:
            c = np.hstack(cols)
            c_pinv = np.linalg.pinv(c, rcond=RANK_RTOL)
            p_phi = phi - c @ (c_pinv @ phi)
        else:
            p_phi = phi
        # P is symmetric and idempotent: phi^T P r = (P phi)^T r and phi^T P phi = |P phi|^2.
        self._num += float(p_phi @ r)
        self._den += float(p_phi @ p_phi)
        self._scale += float(phi @ phi)
        self._count += 1

    def close_window(self, time_s: float) -> float | None:
        """The estimate of the samples since the last window [kg] (None: no samples or not
        observable); recorded in :attr:`estimates`."""
        est = None
        if self._count and self._den > OBSERVABLE_RTOL * self._scale:
            est = self._num / self._den
        self.estimates.append((time_s, est))
        self._num = self._den = self._scale = 0.0
        self._count = 0
        return est
