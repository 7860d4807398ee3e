"""The closed loop: the controller around one MjData, one physics step at a time.

Each :meth:`ClosedLoop.step` is split as ``mj_step1`` / ``mj_step2``: after ``mj_step1`` the
position- and velocity-dependent quantities (M and its factorization, qfrc_bias,
qfrc_passive, Jacobians) describe the state x_k; the controller reads them and sets the
voltage; ``mj_step2`` computes the actuator torque, the contact force and the acceleration at
the same state x_k and integrates to x_{k+1}. So the controller, the Eq. 1 prediction (from
``qfrc_actuator``) and MuJoCo's contact force all belong to one state.
"""

from __future__ import annotations

import copy
import dataclasses
import re

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.case import Case
from bracemj.controller import Command, PaperController, State, eq1_normal_force
from bracemj.errors import ControllabilityLost, SimulationDiverged
from bracemj.formulation import brace_site_ids, initial_data, make_controller
from bracemj.model import Arm

#: The trailing "Time = 0.0200." of MuJoCo's warning texts.
_MUJOCO_TIME = re.compile(r"\s*Time = [-+0-9.eE]+\.?\s*$")


class ClosedLoop:
    """The controller closed around one simulation.

    Attributes:
        arm: The compiled model and its ids.
        case: What runs.
        data: The MjData being stepped.
        controller: The pure control law.
        command: The :class:`~bracemj.controller.Command` of the last step.
        last_state: The :class:`~bracemj.controller.State` it was computed from.
    """

    def __init__(self, arm: Arm, case: Case, *, data: mujoco.MjData | None = None,
                 controller: PaperController | None = None) -> None:
        self.arm = arm
        self.case = case
        self.data = initial_data(case, arm) if data is None else data
        self.controller = make_controller([case], [arm]) if controller is None else controller
        m = arm.model
        nv = m.nv
        self._sites = brace_site_ids(case, arm)
        self._site_index = np.asarray(self._sites)
        self._jac = np.zeros((1, len(self._sites), 3, nv))
        self._jacdot = np.zeros((len(case.braces), 3, nv))
        self._bind_views()
        self._warnings = mjcompat.warning_counts(self.data)
        self._braced_controller = self.controller
        self._own_model = False
        self._surface_affinity = m.geom_conaffinity.copy()
        self.command: Command | None = None
        self.last_state: State | None = None

    def _solve(self, rows: np.ndarray) -> np.ndarray:
        """M^-1 applied to rows (1, k, nv) with MuJoCo's factorization of the current state."""
        rhs = np.ascontiguousarray(rows[0], dtype=float)
        out = np.empty(rhs.shape)
        mujoco.mj_solveM(self.arm.model, self.data, out, rhs)
        return out[None]

    def _bind_views(self) -> None:
        """The per-site arguments of ``mj_jacSite`` and ``mj_jacDot``, taken once: views of this
        loop's buffers and of ``data`` (whose memory stays put for its life)."""
        m, d = self.arm.model, self.data
        self._jac_args = [(self._jac[0, k], site) for k, site in enumerate(self._sites)]
        self._jacdot_args = [(self._jacdot[i], d.site_xpos[site], int(m.site_bodyid[site]))
                             for i, site in enumerate(self._sites[1:])]

    def state(self) -> State:
        """The controller's view of the current data (after ``mj_step1`` or ``mj_forward``).

        Its ``site_jac`` is this loop's buffer, overwritten by the next call; the other arrays
        are copies."""
        m, d = self.arm.model, self.data
        for jac, site in self._jac_args:
            mujoco.mj_jacSite(m, d, jac, None, site)
        for jacdot, pos, body in self._jacdot_args:
            mujoco.mj_jacDot(m, d, jacdot, None, pos, body)
        qvel = d.qvel.copy()
        # Positional, and ndarray methods rather than numpy functions: a few hundred ns each per step.
        return State(float(d.time), d.qpos.copy()[None], qvel[None], (d.qfrc_bias - d.qfrc_passive)[None],
                     d.site_xpos.take(self._site_index, axis=0)[None], self._jac, self._jacdot.dot(qvel)[None])

    def set_braced(self, braced: bool) -> None:
        """Switch the force law on or off (the viewer's F9), the surfaces' collisions with it.

        The loop first takes its own copy of the compiled model, so the switch never leaks into
        other runs that share the :class:`~bracemj.model.Arm`.
        """
        if braced == self.controller.braced or not self.arm.braces:
            return
        if not self._own_model:
            self.arm = dataclasses.replace(self.arm, model=copy.copy(self.arm.model))
            self._own_model = True
        self.controller = self._braced_controller if braced else self._braced_controller.free()
        for b in self.arm.braces:
            self.arm.model.geom_conaffinity[b.surface_geom] = self._surface_affinity[b.surface_geom] if braced else 0

    def reset(self) -> None:
        """Back to the initial posture, zero velocity and current, t = 0."""
        initial_data(self.case, self.arm, data=self.data)
        self._warnings = mjcompat.warning_counts(self.data)

    def step(self) -> Command:
        """One physics step with the voltage computed at the current state."""
        m, d = self.arm.model, self.data
        mujoco.mj_step1(m, d)
        self.last_state = state = self.state()
        cmd = self.controller(state, self._solve)
        p = self.controller.p
        if p and cmd.rank_B[0] < p:
            raise ControllabilityLost(
                f"rank(B) = {int(cmd.rank_B[0])} < p = {p} at t = {d.time:.3f} s: a brace's normal "
                "force is not controllable there (its row of B depends on the others'); move the braces apart",
                time_s=float(d.time), rank=int(cmd.rank_B[0]))
        d.ctrl[:] = cmd.voltage_V[0]
        mujoco.mj_step2(m, d)
        self.command = cmd
        return cmd

    def eq1_normal_force(self) -> np.ndarray:
        """Eq. 1's normal forces (p,) [N] from the torque applied in the last step (qfrc_actuator)."""
        return eq1_normal_force(self.command, applied_torque_Nm=self.data.qfrc_actuator[None])[0]

    def check(self, messages: list[str] | None = None, *, time_s: float | None = None) -> None:
        """Raise :class:`SimulationDiverged` if MuJoCo raised a warning since the last check.

        Args:
            messages: MuJoCo's warning texts, if captured (:func:`bracemj.mjcompat.captured_warnings`);
                the first one goes into the error message.
            time_s: The time of this check [s] (default ``data.time``, which MuJoCo resets when it
                resets a diverged simulation).
        """
        counts = self.data.warning.number
        if (counts == self._warnings).all():
            return
        names = [mjcompat.WARNING_NAMES[i] for i in np.flatnonzero(counts != self._warnings)]
        t = float(self.data.time) if time_s is None else time_s
        # MuJoCo's text ends with its own "Time = ..." (reset to 0 with the data): keep ours only.
        detail = f" ({_MUJOCO_TIME.sub('', messages[0]).strip()})" if messages else ""
        raise SimulationDiverged(
            f"simulation diverged by t = {t:.3f} s: MuJoCo warning {', '.join(names)}{detail}; "
            "try a smaller --timestep or lower gains",
            time_s=t,
            cause=names[0],
        )
