"""The closed loop: the paper's controller around one MjData, one physics step at a time.

Each :meth:`ClosedLoop.step` is split as ``mj_step1`` / ``mj_step2``: after ``mj_step1`` the
position- and velocity-dependent quantities (M and its factorization, qfrc_bias,
qfrc_passive, Jacobians, sensors) describe the state x_k; the controller reads them and sets
the voltage; ``mj_step2`` computes the actuator torque, the contact force and the
acceleration at the same state x_k and integrates to x_{k+1}. So the controller, the Eq. 1
prediction (from ``qfrc_actuator``) and MuJoCo's contact force all belong to one state.

The step is written for speed (one fused matrix product per step, see
:class:`bracemj.controller.Products`); the control law itself is
:func:`bracemj.controller.control_law`, shared with the batched engine.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.controller import Command, ControlParams, Products, control_law, eq1_normal_force
from bracemj.errors import SimulationDiverged
from bracemj.model import Arm, initial_data
from bracemj.scenario import Scenario
from bracemj.trajectory import Circle

# Rows of the work buffer U: h + g + D qdot, qdot, B, elbow J (x, y, z), hand J (x, y, z),
# elbow Jdot (x, y, z). Products are rows[2:] @ rows[:3]^T.
_F, _QD, _B, _EJ, _HJ, _EJD = 0, 1, 2, 3, 6, 9


class ClosedLoop:
    """The paper's controller (Eqs. 23-25) closed around one simulation.

    Attributes:
        arm: The compiled model and its ids.
        data: The MjData being stepped.
        params: Controller gains and set-points.
        circle: The hand's target circle.
        command: The :class:`~bracemj.controller.Command` of the last step.
        target: The target (y, z, vy, vz) of the last step [m, m/s].
    """

    def __init__(self, arm: Arm, scenario: Scenario, *, data: mujoco.MjData | None = None) -> None:
        self.arm = arm
        self.scenario = scenario
        self.data = initial_data(arm, scenario) if data is None else data
        self.params = ControlParams.from_scenario(scenario)
        self.circle = Circle.from_scenario(scenario)
        self._u = np.zeros((12, arm.model.nv))
        self._rows = self._u[2:]
        self._coeff = np.zeros(10)
        self._tau = np.zeros(arm.model.nv)
        self._kv = arm.voltage_gain_V_per_Nm
        self._e_body = int(arm.model.site_bodyid[arm.elbow_site])
        u = self._u
        # Views made once: slicing costs more than the arithmetic of a step.
        self._views = (u[_F], u[_QD], u[_B:_B + 1], u[_EJ:_EJ + 3], u[_HJ:_HJ + 3], u[_EJD:_EJD + 3],
                       u[_EJ + 2:_EJ + 3], u[:3].T)
        self._sites = (self.data.site_xpos[arm.elbow_site], self.data.site_xpos[arm.hand_site])
        self._warnings = mjcompat.warning_counts(self.data)
        self.command: Command | None = None
        self.target: tuple[float, float, float, float] | None = None

    @property
    def b(self) -> np.ndarray:
        """B = J_c M^-1 of the last step (a view; copy to keep) [1/(kg m)] (per rad)."""
        return self._u[_B]

    @property
    def torque_Nm(self) -> np.ndarray:
        """Commanded joint torque tau of the last step [N m] (a view)."""
        return self._tau

    def set_braced(self, braced: bool) -> None:
        """Switch between the braced law and tau = l; the table's collisions follow."""
        self.params = dataclasses.replace(self.params, braced=braced)
        table = self.arm.table_geom
        if table >= 0:
            self.arm.model.geom_conaffinity[table] = 1 if braced else 0

    def reset(self) -> None:
        """Back to the scenario's initial posture, zero velocity and current, t = 0."""
        initial_data(self.arm, self.scenario, data=self.data)
        self._warnings = mjcompat.warning_counts(self.data)

    def step(self) -> Command:
        """One physics step with the voltage computed at the current state."""
        m, d = self.arm.model, self.data
        f, qd, b, ej, hj, ejd, ejz, cols = self._views
        e_pos, h_pos = self._sites
        mujoco.mj_step1(m, d)
        mujoco.mj_jacSite(m, d, ej, None, self.arm.elbow_site)
        mujoco.mj_jacSite(m, d, hj, None, self.arm.hand_site)
        mujoco.mj_jacDot(m, d, ejd, None, e_pos, self._e_body)
        mujoco.mj_solveM(m, d, b, ejz)
        np.subtract(d.qfrc_bias, d.qfrc_passive, out=f)
        qd[:] = d.qvel
        g = (self._rows @ cols).tolist()
        g0, g2, g3, g5, g6 = g[0], g[2], g[3], g[5], g[6]
        p = Products(g0[0], g0[2], g3[2], g2[2], g5[2], g6[2], g[9][1], g2[1], g3[1], g5[1], g6[1])
        self.target = target = self.circle.at(d.time)
        _, ey, _, _, hy, hz = e_pos.tolist() + h_pos.tolist()
        cmd = control_law(p, elbow_y=ey, hand_y=hy, hand_z=hz, target=target, params=self.params)
        c = self._coeff
        c[0], c[2], c[5], c[6] = cmd.s, cmd.e_elbow, cmd.e_hand_y, cmd.e_hand_z
        np.dot(c, self._rows, out=self._tau)
        np.multiply(self._kv, self._tau, out=d.ctrl)
        mujoco.mj_step2(m, d)
        self.command = cmd
        return cmd

    def eq1_normal_force(self) -> float:
        """Eq. 1's normal force [N] from the torque applied in the last step (qfrc_actuator)."""
        cmd = self.command
        b_tau = float(np.dot(self._u[_B], self.data.qfrc_actuator))
        return eq1_normal_force(a=cmd.a, A=cmd.A, b_tau=b_tau)

    def check(self, messages: list[str] | None = None, *, time_s: float | None = None) -> None:
        """Raise :class:`SimulationDiverged` if MuJoCo raised a warning since the last check.

        Args:
            messages: MuJoCo's warning texts, if they were captured
                (:func:`bracemj.mjcompat.captured_warnings`); the first one names the exact
                time and cause and goes into the error message.
            time_s: The time of this check [s] (default ``data.time``, which MuJoCo resets when
                it resets a diverged simulation).
        """
        counts = self.data.warning.number
        if (counts == self._warnings).all():
            return
        names = [mjcompat.WARNING_NAMES[i] for i in np.flatnonzero(counts != self._warnings)]
        t = float(self.data.time) if time_s is None else time_s
        detail = f" ({messages[0].strip()})" if messages else ""
        raise SimulationDiverged(
            f"simulation diverged by t = {t:.3f} s: MuJoCo warning {', '.join(names)}{detail}; "
            "try a smaller --timestep or lower gains",
            time_s=t,
            cause=names[0],
        )
