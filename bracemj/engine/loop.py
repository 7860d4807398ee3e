"""The closed loop: the controller around one MjData, one physics step at a time.

Each :meth:`ClosedLoop.step` is split as ``mj_step1`` / ``mj_step2``: after ``mj_step1`` the
position- and velocity-dependent quantities (M and its factorization, qfrc_bias,
qfrc_passive, Jacobians) describe the state x_k; the controller reads them and sets the
voltage; ``mj_step2`` computes the actuator torque, the contact force and the acceleration at
the same state x_k and integrates to x_{k+1}. So the controller, the Eq. 1 prediction (from
``qfrc_actuator``) and MuJoCo's contact force all belong to one state.

**A robot that is not its model** (a case with ``[plant]``/``[model]`` corrections,
``[sensors]`` or ``robust = true``): the loop keeps a controller-side MjData of the controller's
MODEL (:attr:`~bracemj.core.model.Arm.controller_arm`; :class:`bracemj.engine.measured.MeasuredSide`).
At the start of each control period it measures the plant (:class:`~bracemj.core.sensors.SensorChain`:
encoder angles, filtered velocities, currents), writes the readings into that MjData, runs the
MuJoCo stages the law reads (:func:`bracemj.engine.measured.controller_stages`) and the law on
THAT data; the voltage goes through :class:`~bracemj.core.sensors.CommandHold` (delay,
zero-order hold) into the plant's ``ctrl``. The law never reads the plant's MjData;
:attr:`ClosedLoop.record` holds the plant's true
state, the applied voltage and the true hand error (what the summary reports).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re

import mujoco
import numpy as np

from bracemj.core import compat
from bracemj.core.case import Case
from bracemj.core.model import Arm
from bracemj.engine import block
from bracemj.engine.measured import MeasuredSide
from bracemj.engine.observer import ForceObserver
from bracemj.engine.state import GatheredState, data_arrays, state_layout
from bracemj.errors import CaseError, ControllabilityLost, ModelError, SimulationDiverged
from bracemj.law.build import brace_site_ids, initial_data, make_controller
from bracemj.law.compiled import LawOut
from bracemj.law.controller import Command, PaperController, State, eq1_normal_force

#: The trailing "Time = 0.0200." of MuJoCo's warning texts.
_MUJOCO_TIME = re.compile(r"\s*Time = [-+0-9.eE]+\.?\s*$")

#: MuJoCo's warning counters are checked every this many steps (a divergence is reported
#: within this many steps of its time).
CHECK_EVERY_STEPS = 10


class ClosedLoop:
    """The controller closed around one simulation.

    Attributes:
        arm: The compiled model and its ids.
        case: What runs.
        data: The MjData being stepped.
        controller: The pure control law.
        command: The :class:`~bracemj.law.controller.Command` of the last step.
        record: What a step leaves to record, one structured row (:meth:`record_dtype`): the
            state q, qdot, the sites' positions, and the command; overwritten by the next step.
    """

    def __init__(self, arm: Arm, case: Case, *, data: mujoco.MjData | None = None,
                 controller: PaperController | None = None) -> None:
        self.arm = arm
        self.case = case
        self.data = initial_data(case, arm) if data is None else data
        m = arm.model
        nv = m.nv
        #: The controller's side (None: the controller reads the plant's data, the ideal robot).
        self.measured = (None if case.model_is_plant and case.sensors.is_ideal and not case.robust
                         else MeasuredSide(arm, case, plant_data=self.data))
        self._sites = brace_site_ids(case, arm)
        self._site_index = np.asarray(self._sites)
        self._jac = np.zeros((1, len(self._sites), 3, nv))
        self._jacdot = np.zeros((len(case.braces), 3, nv))
        self._bind_views()
        self._layout = self._state_layout()
        if self.measured is not None and self._layout is None:
            raise CaseError("[plant], [model] and [sensors] need hinge and slide joints (the compiled step)")
        self._data_arrays = data_arrays(self.data if self.measured is None else self.measured.data)
        self._warnings = compat.warning_counts(self.data)
        self.controller = make_controller([case], [arm.controller_arm]) if controller is None else controller
        self._braced_controller = self.controller
        self._own_model = False
        self._surface_affinity = m.geom_conaffinity.copy()
        #: The force observer of ``robust = true`` (None: f_nd as the case gives it).
        self.observer = None
        if case.robust and case.active_braces:
            model_arm = arm.controller_arm
            self.observer = ForceObserver(
                model=model_arm.model, data=self.measured.data, params=self.controller.params,
                torque_per_A=model_arm.gear * model_arm.motorconst_Nm_per_A, sites=self._sites[1:],
                normals=np.asarray([b.surface.normal_at(np.asarray(b.target_m)) for b in case.active_braces]),
                period_s=self.measured.chain.period_s)
        self.command: Command | None = None
        self._last_state: State | None = None
        self._time_s = float(self.data.time)  # of the last command [s]

    @property
    def controller(self) -> PaperController:
        """The pure control law (assigning one binds the loop's buffers to it)."""
        return self._controller

    @controller.setter
    def controller(self, controller: PaperController) -> None:
        self._controller = controller
        self._bind_record()

    @property
    def last_state(self) -> State | None:
        """The :class:`~bracemj.law.controller.State` the last command was computed from (its arrays
        are this loop's buffers, overwritten by the next step)."""
        if self._last_state is None and self.command is not None:
            g = self._gathered
            self._last_state = State(self._time_s, g.qpos, g.qvel, g.bias, g.site_pos, g.jac, g.jdot_qvel[:, 1:],
                                     g.current)
        return self._last_state

    @property
    def compiled_step(self) -> tuple | None:
        """The arguments of :func:`bracemj.engine.kernels_step.control_step` where the law runs
        compiled on the plant's own data (the ideal robot), bound once; None otherwise (a robot
        that is not its model, another law, ball or free joints)."""
        return self._fused if self.measured is None else None

    @property
    def compiled_entry(self):
        """numba's entry point of :func:`bracemj.engine.block.run_block` for :attr:`compiled_step`'s
        types, bound once (None where :attr:`compiled_step` is)."""
        return None if self.compiled_step is None else self._step_law.func

    @property
    def warning_baseline(self) -> np.ndarray:
        """MuJoCo's warning counts at the last :meth:`check` (or reset) that passed."""
        return self._warnings

    def took_steps(self, steps: int, *, status: int, time_s: float) -> None:
        """After ``steps`` steps taken by a compiled block (:func:`bracemj.engine.block.run_block`,
        its ``status`` and the time of the law's last state [s]): the command and its time are the
        last step's, as :meth:`control` leaves them.

        Raises:
            ControllabilityLost: The block ended at a step whose B lost its rank.
        """
        self._time_s, self._last_state = time_s, None
        if steps:
            self.command = self._fused_command
        if status == block.LOST:
            self._lost(self._fused_command)

    def record_dtype(self) -> np.dtype:
        """The structured row of :attr:`record` for the current controller (p braces under control)."""
        m, p = self.arm.model, self.controller.p
        nv, f8 = m.nv, np.float64
        return np.dtype([("q", f8, (m.nq,)), ("qvel", f8, (nv,)), ("sites", f8, (len(self._sites), 3)),
                         ("torque", f8, (nv,)), ("voltage", f8, (nv,)), ("target", f8, (3,)), ("err", f8),
                         ("rank", np.int64), ("a", f8, (p,)), ("B", f8, (p, nv)), ("A", f8, (p, p))])

    def _state_layout(self) -> tuple | None:
        """The model's :class:`~bracemj.engine.state.StateLayout` (None for ball or
        free joints, whose J̇ is not in ``cdof_dot``: their state is gathered by :meth:`state`)."""
        try:
            return state_layout(self.arm.controller_arm.model, self._sites)
        except ModelError:
            return None

    def _bind_record(self) -> None:
        """The record row, the command's views of it and, where the compiled step applies (the
        paper's law on hinge and slide joints), the arguments of
        :func:`bracemj.engine.kernels_step.control_step` (taken once)."""
        ctl, m = self.controller, self.arm.model
        self.record = r = np.zeros(1, dtype=self.record_dtype())
        #: The record's views the measured loop writes the plant's truth into (q, qvel, voltage, sites, target).
        self._truth = tuple(r[name][0] for name in ("q", "qvel", "voltage", "sites", "target"))
        self._fused = self._one_step = None
        if self._layout is None or not isinstance(ctl, PaperController):  # (not another law)
            return
        self._fused_command = Command(r["torque"], r["voltage"], r["B"], r["a"], r["A"], r["rank"], r["target"],
                                      r["err"])
        ns = len(self._sites)
        self._gathered = GatheredState(r["q"], r["qvel"], np.zeros((1, m.nv)), r["sites"], np.zeros((1, ns, 3, m.nv)),
                                       np.zeros((1, ns, 3)), np.zeros((1, m.na)))
        out = LawOut(r["torque"], r["voltage"], r["target"], r["err"], r["B"], r["a"], r["A"], r["rank"])
        self._fused = (self._layout, self._data_arrays, ctl.params, self._gathered, out)
        self._step_law = block.bind_control(*self._fused)
        #: :meth:`step` as one compiled call (mj_step1, the law, mj_step2) where the law reads the plant's data.
        self._one_step = None if self.measured is not None else block.CompiledBlock(self, record=None, check_every=0)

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
                     d.site_xpos.take(self._site_index, axis=0)[None], self._jac, self._jacdot.dot(qvel)[None],
                     d.act.copy()[None])

    def set_braced(self, braced: bool) -> None:
        """Switch the force law on or off (the viewer's F9), the surfaces' collisions with it.

        The loop first takes its own copy of the compiled model, so the switch never leaks into
        other runs that share the :class:`~bracemj.core.model.Arm`.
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
        self._warnings = compat.warning_counts(self.data)
        if self.measured is not None:
            self.measured.reset()
        if self.observer is not None:
            self.observer.reset()

    def step(self) -> Command:
        """One physics step with the voltage computed at the current state (:meth:`control`); for
        the compiled law on the plant's own data one compiled call
        (:class:`~bracemj.engine.block.CompiledBlock`, one step, no warning check: the driver's)."""
        if self._one_step is not None:
            steps, status, time_s = self._one_step.step()
            self.took_steps(steps, status=status, time_s=time_s)
            return self.command
        m, d = self.arm.model, self.data
        mujoco.mj_step1(m, d)
        cmd = self.control()
        mujoco.mj_step2(m, d)
        return cmd

    def control(self) -> Command:
        """The command at the current data (after ``mj_step1`` or ``mj_forward``), its voltage
        set in ``ctrl``, the step recorded in :attr:`record`; nothing is stepped.

        For the paper's law on hinge and slide joints the state, the law and ``ctrl`` are one
        compiled call (:func:`bracemj.engine.kernels_step.control_step`) and the returned
        command's arrays are views of :attr:`record`, overwritten by the next call.

        Raises:
            ControllabilityLost: rank(B) < p (``ctrl`` is left as it was).
        """
        if self.measured is not None:
            return self._control_measured()
        d = self.data
        self._time_s = t = d.time
        if self._fused is not None:
            lost = self._step_law(t, *self._fused)[0]   # (sets ctrl where rank(B) = p)
            self._last_state, cmd = None, self._fused_command
        else:
            self._last_state = state = self.state()
            cmd = self.controller(state, self._solve)
            self._fill_record(state, cmd)
            lost = self.controller.p and cmd.rank_B[0] < self.controller.p
            if not lost:
                d.ctrl[:] = cmd.voltage_V[0]
        if lost:
            self._lost(cmd)
        self.command = cmd
        return cmd

    def _control_measured(self) -> Command:
        """:meth:`control` of a robot that is not its model (the module docstring): at a period's
        start the law on the measured model, its voltage into the hold; at every step the held
        voltage into the plant's ``ctrl`` and the plant's true state into :attr:`record`."""
        side, d, r = self.measured, self.data, self.record[0]
        if side.due():
            side.measure()
            if self.observer is not None:
                self.observer.update(side.measurement.current_A)
            self._time_s = t = side.data.time
            if self._step_law(t, *self._fused)[0]:
                self._lost(self._fused_command)
            d.ctrl[:] = side.hold.push(side.data.ctrl)
            self.command = self._fused_command
        q, qvel, voltage, sites, target = self._truth
        np.copyto(q, d.qpos)
        np.copyto(qvel, d.qvel)
        np.copyto(voltage, d.ctrl)
        d.site_xpos.take(self._site_index, axis=0, out=sites)
        r["err"] = math.dist(target, sites[0])
        self._last_state = None
        return self.command

    def _lost(self, cmd: Command) -> None:
        """Raise :class:`ControllabilityLost` for ``cmd``'s rank."""
        d, p, rank = self.data, self.controller.p, int(cmd.rank_B[0])
        why = ("no joint moves the brace along its surface's normal in this posture (singular for it)" if p == 1 else
               "a brace's row of B vanishes or depends on the others'; move the braces apart")
        raise ControllabilityLost(f"rank(B) = {rank} < p = {p} at t = {d.time:.3f} s: the normal force is not "
                                  f"controllable there: {why}", time_s=float(d.time), rank=rank)

    def _fill_record(self, state: State, cmd: Command) -> None:
        """:attr:`record` from a step computed by the controller in Python."""
        r = self.record
        for name, value in (("q", state.qpos), ("qvel", state.qvel), ("sites", state.site_pos_m),
                            ("torque", cmd.torque_Nm), ("voltage", cmd.voltage_V), ("target", cmd.hand_target_m),
                            ("err", cmd.hand_error_m), ("rank", cmd.rank_B), ("a", cmd.a), ("B", cmd.B), ("A", cmd.A)):
            r[name] = value

    def eq1_normal_force(self) -> np.ndarray:
        """Eq. 1's normal forces (p,) [N] from the generalized force applied in the last step
        (``qfrc_actuator`` and the joint-side rows', :func:`bracemj.core.compat.joint_side_force`)."""
        applied = self.data.qfrc_actuator + compat.joint_side_force(self.arm.model, self.data)
        return eq1_normal_force(self.command, applied_torque_Nm=applied[None])[0]

    def check(self, messages: list[str] | None = None, *, time_s: float | None = None) -> None:
        """Raise :class:`SimulationDiverged` if MuJoCo raised a warning since the last check.

        Args:
            messages: MuJoCo's warning texts, if captured (:func:`bracemj.core.compat.captured_warnings`);
                the first one goes into the error message.
            time_s: The time of this check [s] (default ``data.time``, which MuJoCo resets when it
                resets a diverged simulation).
        """
        counts = self.data.warning.number
        if (counts == self._warnings).all():
            return
        names = [compat.WARNING_NAMES[i] for i in np.flatnonzero(counts != self._warnings)]
        t = float(self.data.time) if time_s is None else time_s
        # MuJoCo's text ends with its own "Time = ..." (reset to 0 with the data): keep ours only.
        detail = f" ({_MUJOCO_TIME.sub('', messages[0]).strip()})" if messages else ""
        raise SimulationDiverged(
            f"simulation diverged by t = {t:.3f} s: MuJoCo warning {', '.join(names)}{detail}; "
            "try a smaller --timestep or lower gains",
            time_s=t,
            cause=names[0],
        )
