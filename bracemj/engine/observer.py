"""``robust = true``: the brace's normal force observed from the motors' measured currents and the
encoders on the controller's MODEL, and an integral correction of the commanded f_nd.

Nothing here reads the plant: the inputs are the controller-side MjData (the model at the
measured q, q̇, :class:`bracemj.engine.measured.MeasuredSide`) and the measured winding currents.

**Observer.** The model's dynamics with the joint torques of the motors τ = k K I (the model's
gear and torque constant, the measured current) and the external torque τ_ext,

.. math::
    M(q)\\,\\ddot q + b(q, \\dot q) = \\tau + \\tau_{ext},\\qquad b = h + g + D\\dot q,

give τ_ext from one control period to the next (q̈ from the differenced measured velocity over
the period T, M, b and τ of the period's start); a first-order low-pass of corner f_o,
r_k = r_{k-1} + α_o (τ̂_ext − r_{k-1}), α_o = 1 − exp(−2π f_o T), is the discrete form of the
generalized-momentum observer's ṙ = K_o (τ_ext − r) (De Luca & Mattone, ICRA 2005; Haddadin,
De Luca, Albu-Schäffer, IEEE T-RO 33(6), 2017), K_o = 2π f_o.

**The contact force.** r is the torque of the brace's contact force on its site through the
site's whole translational Jacobian, r = J_iᵀ f_i (normal and tangential parts: the tangential
friction force of a sticking brace is what Eq. 1's normal rows leave out). f̂_i is the least-
squares solution (the Jacobian's pseudo-inverse) and f̂_n = n_iᵀ f̂_i.

**The correction.** f_cmd = f_nd + K_i ∫ (f_nd − f̂_n) dt, clamped to [0, :data:`MAX_COMMAND_SHARE` f_nd],
written in place into the law's parameters (``LawParams.force[0]``) once per control period.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from bracemj.core import compat
from bracemj.law.params import RANK_RTOL, LawParams

#: Corner of the observer's low-pass f_o [Hz]: a decade below the 1 kHz rate's Nyquist frequency
#: and above the correction's bandwidth K_i / (2 pi) (0.8 Hz).
OBSERVER_HZ = 5.0
#: Gain K_i of the integral correction of f_nd [1/s] (time constant 1/K_i = 0.2 s, settled well
#: inside the 3 s before the figures start).
INTEGRAL_PER_S = 5.0
#: The corrected command stays within [0, this * f_nd] (anti-windup) [-].
MAX_COMMAND_SHARE = 2.0


class ForceObserver:
    """The observer and the correction of one run's p braces (the module docstring).

    Args:
        model: The controller's model.
        data: The controller-side MjData (set to the measurement, stages run, before :meth:`update`).
        params: The bound law's parameters (their ``force[0]`` is corrected in place).
        torque_per_A: k K per motor of the model [N m/A].
        sites: The braced sites' ids.
        normals: Each brace's surface normal at its target, (p, 3) [-].
        period_s: The control period T [s].
    """

    def __init__(self, *, model: mujoco.MjModel, data: mujoco.MjData, params: LawParams, torque_per_A: np.ndarray,
                 sites: list[int], normals: np.ndarray, period_s: float) -> None:
        self.model, self.data, self.params = model, data, params
        self.force_nd_N = params.force[0, 0].copy()
        self._torque_per_A = np.asarray(torque_per_A, dtype=float)
        self._sites, self._normals, self._t = list(sites), np.asarray(normals, dtype=float), period_s
        self._alpha = -math.expm1(-2.0 * math.pi * OBSERVER_HZ * period_s)
        nv = model.nv
        self._mass = np.zeros((nv, nv))
        self._jac = np.zeros((3, nv))
        self.reset()

    def reset(self) -> None:
        """No estimate yet; the command back to f_nd."""
        nv = self.model.nv
        self.residual_Nm = np.zeros(nv)
        #: The latest f̂_n per brace [N].
        self.force_hat_N = np.zeros(len(self._sites))
        self._integral = np.zeros(len(self._sites))
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], np.ndarray] | None = None
        self.params.force[0, 0] = self.force_nd_N

    def update(self, current_A: np.ndarray) -> None:
        """One control period: the residual from the last period to this one, f̂_n, the command."""
        m, d = self.model, self.data
        qvel = d.qvel.copy()
        if self._previous is not None:
            mass, bias, tau, jacs, qvel0 = self._previous
            raw = mass @ ((qvel - qvel0) / self._t) + bias - tau
            self.residual_Nm += self._alpha * (raw - self.residual_Nm)
            for i, (jac, n) in enumerate(zip(jacs, self._normals, strict=True)):
                f = np.linalg.lstsq(jac.T, self.residual_Nm, rcond=RANK_RTOL)[0]
                self.force_hat_N[i] = n @ f
            self._integral += self._t * (self.force_nd_N - self.force_hat_N)
            command = self.force_nd_N + INTEGRAL_PER_S * self._integral
            clamped = np.clip(command, 0.0, MAX_COMMAND_SHARE * self.force_nd_N)
            self._integral += (clamped - command) / INTEGRAL_PER_S   # anti-windup: the integral that gives the clamp
            self.params.force[0, 0] = clamped
        compat.full_mass_matrix(m, d, self._mass)
        jacs = []
        for site in self._sites:
            mujoco.mj_jacSite(m, d, self._jac, None, site)
            jacs.append(self._jac.copy())
        self._previous = (self._mass.copy(), d.qfrc_bias - d.qfrc_passive, self._torque_per_A * current_A, jacs,
                          qvel)
