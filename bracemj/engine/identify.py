r"""Identification of the controller's model from the robot's own sensors (``bracemj identify``,
the first phase of ``robust = true``).

On the FREE arm (no surfaces: the braces off and out of reach), an excitation motion is tracked
on the controller's MODEL while only the plant's sensors are read
(:class:`bracemj.engine.measured.MeasuredSide`: encoder angles, filtered velocities, measured
currents; the voltage is the controller's own command). Two linear least-squares fits follow.

**Excitation** (:class:`Excitation`). Per joint a sum of sines of the harmonics l = 1..L of
f_0 (phases spread per joint), around a centre posture q_c that lifts the braced sites off
their surfaces, faded in from q0 by a quintic smoothstep w(t):

.. math::
    q_d(t) = q_0 + w(t)\,\big(q_c - q_0 + \sum_l a\,\sin(2\pi l f_0 t + \phi_{jl})\big).

It is tracked by computed torque on the model, τ = M̂(q̂)(q̈_d + K_p e + K_d ė) + b̂(q̂, q̂̇), and a
current loop, V = R̂ I_d + k K̂ q̂̇ + L̂ ω_c (I_d − Î), I_d = τ / (k K̂).

**Signals.** The recorded angles, currents and voltages (one sample per control period T) pass
through one zero-phase low-pass (Butterworth of order :data:`SMOOTHING_ORDER`, corner
:data:`SMOOTHING_HZ`, forward and backward: no lag), the same filter on every signal (a linear
filter commutes with the linear relations below). The velocity and acceleration are the
differences of the filtered angle, as the physics integrates them:
v_k = (q_k − q_{k−1}) / T, a_k = (q_{k+1} − 2 q_k + q_{k−1}) / T². With ideal sensors (no
filter) and T equal to the physics step they are MuJoCo's own: the fit is exact.

**Electrical fit** (per motor). The winding over one period with the voltage held (zero-order
hold), L İ = V − R I − k K q̇, is exactly

.. math::
    I_{k+1} - I_k = \alpha\,I_k + \beta\,V_k + \gamma\,k\,v_k,\qquad
    \alpha = e^{-T R/L} - 1,\ \beta = -\alpha / R,\ \gamma = -\beta K,

so R = −α/β, K = −γ/β, L = −T R / ln(1 + α). The back EMF gives K: the mechanics alone cannot
(scaling K and every inertial and friction parameter together leaves the currents unchanged).

**Mechanical fit.** With the motor torque τ_k = k K̂ I_{k+1} (MuJoCo's ``<dcmotor>`` acts with
the current at the step's end), the inverse dynamics of the model (discrete, ``mj_inverse``
with ``mjENBL_INVDISCRETE``) is linear in each body's mass, first moment and inertia, in each
joint's damping and Coulomb friction:

.. math::
    \tau_k - \tau_{inv}(q_k, v_k, a_k;\ \hat\pi_0) = Y_k\,z + D\,v + F\,\mathrm{sign}(v_{k+1}),

with z per arm body (mass relative to the model's, centre-of-mass shift, principal inertia)
and every column of Y a difference of ``mj_inverse`` on the model with a unit change of one
parameter (exact: the mass and the inertia enter linearly, the centre of mass quadratically, so
a central difference is its exact derivative). Rows of a joint slower than
:data:`MIN_SPEED_RAD_PER_S` or within the smoothing's reach of a turn (:data:`TURN_TOLERANCE`:
where MuJoCo's soft friction is not ±F) are left out.

**What a planar arm shows.** Of each body's mass m, first moment m c and inertia, the joint
torques of a planar arm (parallel joint axes, gravity in the plane) see 3 base parameters per
link: the first moments in the plane grouped with the masses beyond (MY_j + l_j Σ_{i>j} m_i,
MZ_j) and the inertia about the joint axis grouped likewise (XX_j + l_j² Σ_{i>j} m_i). The
masses themselves, the first moment along the axis and the other inertias are not
identifiable. The fit resolves the null space by the smallest deviation from the model in the
scaled coordinates above, a centre-of-mass shift weighted :data:`COM_SHIFT_WEIGHT` and a relative
change of a principal inertia :data:`INERTIA_WEIGHT` times a relative mass change: of the
dynamically equal models, the one that changes masses and keeps the centres of mass and the
inertias about them. Any of them gives the same joint-space dynamics, all the law reads.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Any

import mujoco
import numpy as np
from scipy import signal

from bracemj.core import compat
from bracemj.core.case import IDENTITY, Case
from bracemj.core.model import Arm, build_model
from bracemj.core.plant import BodyCorrection, Corrections
from bracemj.engine.measured import MeasuredSide
from bracemj.engine.summary import RunSummary
from bracemj.errors import CaseError, ModelError
from bracemj.law.build import initial_data

#: Fundamental of the excitation f_0 [Hz] (its period 5 s is the common period of every joint).
EXCITATION_BASE_HZ = 0.2
#: Harmonics per joint (the highest, L f_0 = 1 Hz, stays a decade below the tracking loop's
#: Nyquist frequency and inside the smoothing filter's pass band).
EXCITATION_HARMONICS = 5
#: Amplitude a of each harmonic [rad] (the sum stays within ±0.3 rad of q_c).
EXCITATION_AMPLITUDE_RAD = 0.06
#: Fade-in of the excitation from q0 [s].
RAMP_S = 2.0
#: Clearance of each braced site from its surface at the centre posture [m].
LIFT_CLEARANCE_M = 0.25
#: Smallest clearance of a braced site along the planned motion [m].
MIN_CLEARANCE_M = 0.05
#: A braced site starts on its surface: a gap this far below it is still "on" it [m].
CONTACT_TOLERANCE_M = 1e-9
#: Gauss-Newton steps that lift the braced sites to the centre posture.
LIFT_ITERATIONS = 20
#: Natural frequency of the joint tracking [Hz] (damping ratio 1).
TRACKING_HZ = 1.5
#: Bandwidth of the current loop ω_c / 2π [Hz].
CURRENT_LOOP_HZ = 20.0
#: Corner of the zero-phase smoothing of the recorded signals [Hz]: 5x the excitation's highest
#: harmonic (its gain there 1 − 1.6e-3 forward and backward).
SMOOTHING_HZ = 5.0
#: Order of the smoothing Butterworth filter (applied twice: forward and backward).
SMOOTHING_ORDER = 2
#: Samples dropped at each end, where the zero-phase filter has its transients [s].
EDGE_S = 0.5
#: One regression row every this long [s] (the filtered signals hold nothing above 10 Hz).
ROW_PERIOD_S = 0.005
#: Rows of a joint slower than this are left out (the stiction band) [rad/s].
MIN_SPEED_RAD_PER_S = 0.05
#: A row is near a joint's turn while its smoothed sign of the velocity is off ±1 by more than this [-].
TURN_TOLERANCE = 1e-3
#: Weight of a centre-of-mass shift of 1 m against a relative mass change of 1 in the
#: minimum-deviation resolution of the unidentifiable directions [1/m].
COM_SHIFT_WEIGHT = 1.0e4
#: Weight of a relative change of a principal inertia (about the centre of mass, relative to the
#: body's largest) against a relative mass change, likewise [-].
INERTIA_WEIGHT = 1.0e2
#: Smallest inertia scale written: an inertia about the centre of mass fitted below this share of
#: the MJCF's is the noise of a weakly excited parameter (it must stay > 0), not a body [-].
MIN_INERTIA_SCALE = 0.1
#: Relative cut-off of the singular values: smaller ones are the unidentifiable directions [-].
RANK_RCOND = 1.0e-9
#: Relative step of the mass and inertia columns and the centre-of-mass step [m] (the columns
#: are exact for any step: the inverse dynamics is linear or quadratic in them).
COLUMN_STEP = 1.0e-3
#: Default length of the identification [s] (three periods after the fade-in).
DEFAULT_DURATION_S = 17.0


def _fade(t_s: float) -> tuple[float, float, float]:
    """The fade-in w(t) = 10 s³ − 15 s⁴ + 6 s⁵, s = min(t / :data:`RAMP_S`, 1), and its first two
    time derivatives [1, 1/s, 1/s²] (zero at both ends of the fade)."""
    s = min(t_s / RAMP_S, 1.0)
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    w = s**3 * (10 - 15 * s + 6 * s * s)
    return w, 30 * s * s * (1 - s) ** 2 / RAMP_S, 60 * s * (1 - s) * (1 - 2 * s) / RAMP_S**2


@dataclasses.dataclass(frozen=True)
class Excitation:
    """The excitation motion (the module docstring).

    Attributes:
        q0_rad: The start posture [rad].
        center_rad: The centre posture q_c [rad].
        phases_rad: φ per joint and harmonic, (n, L) [rad].
    """

    q0_rad: np.ndarray
    center_rad: np.ndarray
    phases_rad: np.ndarray

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_d, q̇_d, q̈_d at ``t_s`` [rad, rad/s, rad/s²]."""
        w, dw, ddw = _fade(t_s)
        omega = 2 * math.pi * EXCITATION_BASE_HZ * np.arange(1, EXCITATION_HARMONICS + 1)
        arg = omega * t_s + self.phases_rad
        a = EXCITATION_AMPLITUDE_RAD
        x = self.center_rad - self.q0_rad + a * np.sin(arg).sum(axis=1)
        dx = a * (omega * np.cos(arg)).sum(axis=1)
        ddx = -a * (omega**2 * np.sin(arg)).sum(axis=1)
        return self.q0_rad + w * x, dw * x + w * dx, ddw * x + 2 * dw * dx + w * ddx


def plan_excitation(case: Case, arm: Arm) -> Excitation:
    """The excitation of ``case``'s arm: the centre lifts every brace's site
    :data:`LIFT_CLEARANCE_M` off its surface (Gauss-Newton on the model's kinematics), phases
    spread per joint (Schroeder's), and the planned motion checked against the joint ranges and
    :data:`MIN_CLEARANCE_M`.

    Raises:
        CaseError: The motion would leave a joint's range or bring a braced site near its surface.
    """
    m = arm.model
    d = mujoco.MjData(m)
    q0 = np.asarray(initial_data(case, arm).qpos, dtype=float).copy()
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, b.site) for b in case.braces]
    center = q0.copy()
    jac = np.zeros((3, m.nv))
    for _ in range(LIFT_ITERATIONS if sites else 0):
        d.qpos[:] = center
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        rows, gaps = [], []
        for b, s in zip(case.braces, sites, strict=True):
            r = d.site_xpos[s]
            mujoco.mj_jacSite(m, d, jac, None, s)
            rows.append(np.asarray(b.surface.normal_at(r)) @ jac)
            gaps.append(LIFT_CLEARANCE_M - float(b.surface.value(r)))
        center = center + np.linalg.lstsq(np.asarray(rows), np.asarray(gaps), rcond=None)[0]
    n, harmonics = m.nv, np.arange(1, EXCITATION_HARMONICS + 1)
    phases = np.pi * harmonics[None, :] * (harmonics[None, :] - 1) / EXCITATION_HARMONICS \
        + 2 * np.pi * np.arange(n)[:, None] / n
    plan = Excitation(q0_rad=q0, center_rad=center, phases_rad=phases)
    _check_plan(case, arm, plan, sites)
    return plan


def _check_plan(case: Case, arm: Arm, plan: Excitation, sites: list[int]) -> None:
    m = arm.model
    d = mujoco.MjData(m)
    for t in np.arange(0.0, RAMP_S + 1.0 / EXCITATION_BASE_HZ, ROW_PERIOD_S):
        q = plan.at(float(t))[0]
        for j in range(m.njnt):
            lo, hi = m.jnt_range[j]
            if m.jnt_limited[j] and not lo <= q[m.jnt_qposadr[j]] <= hi:
                raise CaseError(f"the excitation would leave joint {m.joint(j).name!r}'s range [{lo:g}, {hi:g}] "
                                f"at t = {t:.2f} s")
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        needed = MIN_CLEARANCE_M * _fade(float(t))[0]   # from the start on the surface to full clearance
        for b, s in zip(case.braces, sites, strict=True):
            gap = float(b.surface.value(d.site_xpos[s]))
            if gap < needed - CONTACT_TOLERANCE_M:
                raise CaseError(f"the excitation would bring brace {b.site!r} within {gap:.3f} m of its surface "
                                f"(at least {MIN_CLEARANCE_M:g} m) at t = {t:.2f} s")


@dataclasses.dataclass(frozen=True)
class Recording:
    """What the controller saw and sent, one row per control period.

    Attributes:
        period_s: The control period T [s].
        q_rad: Encoder angles, (K, n) [rad].
        current_A: Measured currents, (K, n) [A].
        voltage_V: The voltage the motors got over each period (the controller's command), (K, n) [V].
        ideal: Whether the sensors were ideal (then nothing is smoothed).
    """

    period_s: float
    q_rad: np.ndarray
    current_A: np.ndarray
    voltage_V: np.ndarray
    ideal: bool


def free_case(case: Case) -> Case:
    """``case``'s arm with its braces off (no surfaces), the same plant, model and sensors."""
    return case.replace(braced=False, robust=False)


def record_excitation(case: Case, *, arm: Arm, duration_s: float) -> Recording:
    """Run the excitation on the free plant of ``case`` and record what its controller sees.

    Args:
        case: The case (its braces are taken off: :func:`free_case`).
        arm: ``build_model(free_case(case))``, the free plant and its controller's model.
        duration_s: Simulated time of the excitation [s].

    Raises:
        CaseError: ``duration_s`` is not > :data:`RAMP_S` + 2 :data:`EDGE_S`, or see :func:`plan_excitation`.
    """
    shortest = RAMP_S + 2 * EDGE_S
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > shortest):
        raise CaseError(f"identification duration must be a number > {shortest:g} s, got {duration_s!r}")
    free = free_case(case)
    model = arm.controller_arm
    plan = plan_excitation(free, model)
    data = initial_data(free, arm)
    side = MeasuredSide(arm, free, plant_data=data)
    t_period = side.chain.period_s
    periods = round(duration_s / t_period)
    kk = model.gear * model.motorconst_Nm_per_A
    omega = 2 * math.pi * TRACKING_HZ
    mass = np.zeros((model.model.nv, model.model.nv))
    rows = np.zeros((3, periods, model.model.nu))
    for k in range(periods):
        side.measure()
        q, qdot, current = side.measurement
        qd, vd, ad = plan.at(k * t_period)
        compat.full_mass_matrix(model.model, side.data, mass)
        cd = side.data
        tau = mass @ (ad + omega**2 * (qd - q) + 2 * omega * (vd - qdot)) + cd.qfrc_bias - cd.qfrc_passive
        wanted = tau / kk
        volt = (model.resistance_ohm * wanted + kk * qdot
                + model.inductance_H * 2 * math.pi * CURRENT_LOOP_HZ * (wanted - current))
        data.ctrl[:] = side.hold.push(volt)
        rows[:, k] = q, current, data.ctrl
        for _ in range(side.steps_per_period):
            mujoco.mj_step(arm.model, data)
    if not np.isfinite(rows).all():
        raise ModelError("the identification's excitation diverged")
    return Recording(period_s=t_period, q_rad=rows[0], current_A=rows[1], voltage_V=rows[2],
                     ideal=free.sensors.is_ideal)


def _smooth(x: np.ndarray, *, period_s: float, ideal: bool) -> np.ndarray:
    """``x`` (first axis: periods) through the zero-phase low-pass (ideal sensors: as it is)."""
    if ideal:
        return x
    sos = signal.butter(SMOOTHING_ORDER, SMOOTHING_HZ, fs=1.0 / period_s, output="sos")
    return signal.sosfiltfilt(sos, x, axis=0)


def _smoothed(rec: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The angles, currents and voltages through the zero-phase low-pass (ideal sensors: as recorded)."""
    return tuple(_smooth(x, period_s=rec.period_s, ideal=rec.ideal) for x in (rec.q_rad, rec.current_A, rec.voltage_V))


def _rows(rec: Recording, *, stride: int) -> np.ndarray:
    """The periods k used (1 <= k <= K - 2, :data:`EDGE_S` off each end), every ``stride``-th."""
    edge = max(1, round(EDGE_S / rec.period_s))
    return np.arange(edge, rec.q_rad.shape[0] - 1 - edge, stride)


def _delta_se(fun, theta: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Standard errors of ``fun(theta)`` by the delta method (central-difference Jacobian)."""
    step = 1e-6 * np.maximum(np.abs(theta), 1e-12)
    jac = np.stack([(fun(theta + e) - fun(theta - e)) / (2 * e[i]) for i, e in enumerate(np.diag(step))], axis=1)
    return np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", jac, cov, jac), 0.0))


@dataclasses.dataclass(frozen=True)
class MotorFit:
    """The electrical fit, per motor: values and standard errors, and the residual of ΔI.

    Attributes:
        resistance_ohm: R [Ohm]; ``resistance_se_ohm`` its standard error.
        motorconst_Nm_per_A: K [N m/A]; ``motorconst_se_Nm_per_A`` its standard error.
        inductance_H: L [H]; ``inductance_se_H`` its standard error.
        residual_rms_A: RMS of the fit's residual of I_{k+1} − I_k [A].
    """

    resistance_ohm: np.ndarray
    resistance_se_ohm: np.ndarray
    motorconst_Nm_per_A: np.ndarray
    motorconst_se_Nm_per_A: np.ndarray
    inductance_H: np.ndarray
    inductance_se_H: np.ndarray
    residual_rms_A: float


def fit_motors(q_rad: np.ndarray, current_A: np.ndarray, voltage_V: np.ndarray, *, period_s: float,
               gear: np.ndarray, rows: np.ndarray) -> MotorFit:
    """R, K, L per motor from the winding's zero-order-hold relation (the module docstring).

    Raises:
        ModelError: The fit gives no finite positive R, K, L (the currents did not move enough).
    """
    t = period_s

    def physical(theta: np.ndarray) -> np.ndarray:
        alpha, beta, gamma = theta
        r = -alpha / beta
        return np.array([r, -gamma / beta, -t * r / math.log1p(alpha) if -1.0 < alpha < 0.0 else math.nan])

    v = (q_rad[rows] - q_rad[rows - 1]) / t
    values, errors, squares = [], [], []
    for j in range(q_rad.shape[1]):
        x = np.column_stack([current_A[rows, j], voltage_V[rows, j], gear[j] * v[:, j]])
        y = current_A[rows + 1, j] - current_A[rows, j]
        theta = np.linalg.lstsq(x, y, rcond=None)[0]
        r = y - x @ theta
        cov = (r @ r) / max(len(y) - 3, 1) * np.linalg.inv(x.T @ x)
        values.append(physical(theta))
        errors.append(_delta_se(physical, theta, cov))
        squares.append(r @ r / len(y))
    values, errors = np.array(values), np.array(errors)
    if not (np.isfinite(values).all() and (values > 0.0).all()):
        raise ModelError(f"the electrical fit found no positive R, K, L (R, K, L per motor: {values.tolist()}); "
                         "the excitation did not move the currents enough")
    return MotorFit(values[:, 0], errors[:, 0], values[:, 1], errors[:, 1], values[:, 2], errors[:, 2],
                    float(math.sqrt(np.mean(squares))))


#: Per identified body, its z-coordinates in order: the mass (relative), the centre-of-mass
#: shift x, y, z (times COM_SHIFT_WEIGHT) and the principal inertias about the centre of mass
#: (relative to the largest, times INERTIA_WEIGHT).
BODY_COORDINATES = ("mass", "com_x", "com_y", "com_z", "inertia_1", "inertia_2", "inertia_3")


def identified_bodies(model: mujoco.MjModel) -> list[int]:
    """The bodies whose parameters are fitted: those that carry a joint (a body welded to one, e.g.
    the hand load, is part of its carrier's parameters)."""
    return [b for b in range(1, model.nbody) if model.body_jntnum[b] > 0 and model.body_mass[b] > 0.0]


def _inverse(model: mujoco.MjModel, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The discrete inverse dynamics ``qfrc_inverse`` at each row's q, v, a, (rows, nv) [N m]."""
    d = mujoco.MjData(model)
    out = np.empty(q.shape)
    for i in range(q.shape[0]):
        d.qpos[:], d.qvel[:], d.qacc[:] = q[i], v[i], a[i]
        mujoco.mj_inverse(model, d)
        out[i] = d.qfrc_inverse
    return out


def _changed(base: mujoco.MjModel, change) -> mujoco.MjModel:
    m = copy.copy(base)
    change(m)
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def regression_base(model: mujoco.MjModel) -> mujoco.MjModel:
    """The model the columns are taken on: discrete inverse dynamics, no dry friction (fitted)."""
    base = copy.copy(model)
    base.dof_frictionloss[:] = 0.0
    base.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_INVDISCRETE
    return base


def regressor(base: mujoco.MjModel, q: np.ndarray, v: np.ndarray, a: np.ndarray, friction_sign: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """τ_inv of ``base`` and the columns Y, (rows, nv) and (rows, nv, p) [N m per unit]: per body
    of :func:`identified_bodies` its :data:`BODY_COORDINATES`, then per joint the damping
    [N m s/rad] and the Coulomb friction [N m] (its column ``friction_sign``, (rows, nv): sign(v_{k+1}),
    smoothed like the currents)."""
    tau0 = _inverse(base, q, v, a)
    cols = []
    for b in identified_bodies(base):
        m0, ref = float(base.body_mass[b]), float(base.body_inertia[b].max())

        def mass(m, b=b, m0=m0):
            m.body_mass[b] = m0 * (1.0 + COLUMN_STEP)

        cols.append((_inverse(_changed(base, mass), q, v, a) - tau0) / COLUMN_STEP)
        for k in range(3):
            pair = []
            for sign in (1.0, -1.0):
                def com(m, b=b, k=k, sign=sign):
                    m.body_ipos[b, k] += sign * COLUMN_STEP
                pair.append(_inverse(_changed(base, com), q, v, a))
            cols.append((pair[0] - pair[1]) / (2 * COLUMN_STEP * COM_SHIFT_WEIGHT))
        for k in range(3):
            def inertia(m, b=b, k=k, ref=ref):
                m.body_inertia[b, k] += COLUMN_STEP * ref
            cols.append((_inverse(_changed(base, inertia), q, v, a) - tau0) / (COLUMN_STEP * INERTIA_WEIGHT))
    for j in range(base.nv):
        def damping(m, j=j):
            m.dof_damping[j] += 1.0
        cols.append(_inverse(_changed(base, damping), q, v, a) - tau0)
    eye = np.eye(base.nv)
    for j in range(base.nv):
        cols.append(friction_sign[:, j][:, None] * eye[j])
    return tau0, np.stack(cols, axis=2)


@dataclasses.dataclass(frozen=True)
class LinearFit:
    """A minimum-norm least-squares fit y ≈ X z.

    Attributes:
        z: The solution of smallest norm among the best fits.
        se: Standard errors of z in the identifiable subspace (rows taken as independent).
        identifiable: Per coordinate, the norm of its unit vector's projection on the row space of
            X: 1 identifiable alone, 0 not at all, between: only in combination [-].
        rank: The rank of X (singular values above :data:`RANK_RCOND` times the largest).
        residual_rms: RMS of y − X z.
    """

    z: np.ndarray
    se: np.ndarray
    identifiable: np.ndarray
    rank: int
    residual_rms: float


def minimum_norm_fit(x: np.ndarray, y: np.ndarray) -> LinearFit:
    """The minimum-norm least-squares solution of ``x`` z = ``y`` with its statistics."""
    u, s, vt = np.linalg.svd(x, full_matrices=False)
    rank = int((s > RANK_RCOND * s[0]).sum())
    u, s, vt = u[:, :rank], s[:rank], vt[:rank]
    z = vt.T @ ((u.T @ y) / s)
    r = y - x @ z
    sigma2 = (r @ r) / max(len(y) - rank, 1)
    se = np.sqrt(sigma2 * ((vt.T / s) ** 2).sum(axis=1))
    return LinearFit(z=z, se=se, identifiable=np.sqrt((vt**2).sum(axis=0)), rank=rank,
                     residual_rms=float(math.sqrt(r @ r / len(y))))


def _parallel_axis(c: np.ndarray) -> np.ndarray:
    """P(c) = |c|² 1 − c cᵀ: the inertia of a unit point mass at c about the origin [m²]."""
    return (c @ c) * np.eye(3) - np.outer(c, c)


def _rotation(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float))
    return out.reshape(3, 3)


def _body_physical(base: mujoco.MjModel, b: int, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Body ``b``'s mass [kg], centre of mass (body frame) [m] and the diagonal of its inertia about
    it in the principal frame of ``base`` [kg m²], from its fitted z: z maps linearly (at ``base``)
    to the mass, first moment and inertia about the body's origin, which are then read exactly."""
    m0, c0, i0 = float(base.body_mass[b]), base.body_ipos[b].copy(), base.body_inertia[b].copy()
    rot = _rotation(base.body_iquat[b])
    dm, dc, di = z[0] * m0, z[1:4] / COM_SHIFT_WEIGHT, z[4:7] * i0.max() / INERTIA_WEIGHT
    m = m0 + dm
    first = m0 * c0 + c0 * dm + m0 * dc
    two_c0_dc = 2 * (c0 @ dc) * np.eye(3) - np.outer(c0, dc) - np.outer(dc, c0)
    about_origin = rot @ np.diag(i0 + di) @ rot.T + _parallel_axis(c0) * (m0 + dm) + m0 * two_c0_dc
    c = first / m
    about_com = rot.T @ (about_origin - m * _parallel_axis(c)) @ rot
    return m, c, np.diag(about_com).copy()


@dataclasses.dataclass(frozen=True)
class Identification:
    """What :func:`identify` found.

    Attributes:
        corrections: The ``[model]`` table found (relative to the MJCF).
        duration_s: Simulated time of the excitation [s].
        wall_time_s: Wall-clock time of the excitation and the fits [s].
        report: Parameters, their standard errors and identifiability, the fits' ranks and
            residuals (``identification.json``).
    """

    corrections: Corrections
    duration_s: float
    wall_time_s: float
    report: dict[str, Any]

    def summary(self) -> dict[str, Any]:
        """What a run's ``scenario["identification"]`` states: the phase's simulated and wall
        time [s], the fit's rank and residuals (the ``[model]`` found is the scenario's ``model``)."""
        keys = ("period_s", "rows", "parameters_fitted", "rank", "torque_residual_rms_Nm",
                "current_step_residual_rms_A")
        return {"duration_s": self.duration_s, "wall_time_s": self.wall_time_s, **{k: self.report[k] for k in keys}}

    def add_to(self, summary: RunSummary) -> None:
        """The phase in a run's summary: its wall time [s] added, :meth:`summary` as
        ``scenario["identification"]`` (every other figure is the braced run's alone)."""
        summary.wall_time_s += self.wall_time_s
        summary.scenario["identification"] = self.summary()


def fit_mechanics(q_rad: np.ndarray, current_A: np.ndarray, *, period_s: float, ideal: bool, rows: np.ndarray,
                  base: mujoco.MjModel, torque_per_A: np.ndarray) -> tuple[LinearFit, np.ndarray]:
    """The mechanical fit (the module docstring) on ``base`` (:func:`regression_base`) with the
    motor torque ``torque_per_A`` k K̂ [N m/A] per motor; also returns the regressor's rows used."""
    t = period_s
    v, v_next = (q_rad[rows] - q_rad[rows - 1]) / t, (q_rad[rows + 1] - q_rad[rows]) / t
    a = (v_next - v) / t
    # The friction's sign jumps where a joint turns: smoothed like the current it is read from.
    sign = _smooth(np.sign(np.diff(q_rad, axis=0, append=q_rad[-1:])), period_s=t, ideal=ideal)[rows]
    tau0, cols = regressor(base, q_rad[rows], v, a, sign)
    y = torque_per_A * current_A[rows + 1] - tau0
    # Rows of a turning joint are left out: slower than MIN_SPEED_RAD_PER_S, or so near a turn that the
    # smoothing spreads the friction's jump into them (where MuJoCo's soft friction is not the sign's).
    moving = ((np.abs(v) > MIN_SPEED_RAD_PER_S) & (np.abs(v_next) > MIN_SPEED_RAD_PER_S) & (v * v_next > 0)
              & (np.abs(sign) >= 1.0 - TURN_TOLERANCE))
    x = cols[moving]
    return minimum_norm_fit(x, y[moving]), x


def _body_corrections(fit: LinearFit, x: np.ndarray, *, base: mujoco.MjModel, file: mujoco.MjModel
                      ) -> tuple[dict[str, BodyCorrection], dict[str, Any]]:
    """Each identified body's correction relative to the MJCF (``file``) and its report rows.

    The mass and the centre of mass are read exactly; the one inertia scale s of a body is the
    least-squares fit, on the regressor's inertia columns, of s times the MJCF's principal
    inertia to the identified one (a planar arm sees one inertia per body: exact there)."""
    out, report = {}, {}
    for i, b in enumerate(identified_bodies(base)):
        z, se = fit.z[7 * i:7 * i + 7], fit.se[7 * i:7 * i + 7]
        m, c, principal = _body_physical(base, b, z)
        ref = float(base.body_inertia[b].max())
        cols = x[:, 7 * i + 4:7 * i + 7]
        u, w = (cols @ file.body_inertia[b], cols @ principal)   # (the columns' common scale cancels)
        scale = float(u @ w / (u @ u)) if u @ u > 0.0 else float(base.body_inertia[b, 0] / file.body_inertia[b, 0])
        name = base.body(b).name
        if not m > 0.0:
            raise ModelError(f"the identification found a mass of {m:g} kg for body {name!r}; the excitation did not "
                             "show its weight (a longer duration excites it better)")
        report[f"{name}.inertia_scale_fitted"] = scale
        scale = max(scale, MIN_INERTIA_SCALE)
        out[name] = BodyCorrection(mass_scale=m / float(file.body_mass[b]), inertia_scale=scale,
                                   com_shift_m=tuple((c - file.body_ipos[b]).tolist()))
        units = (float(base.body_mass[b]), *(1.0 / COM_SHIFT_WEIGHT,) * 3, *(ref / INERTIA_WEIGHT,) * 3)
        for k, coordinate in enumerate(BODY_COORDINATES):
            report[f"{name}.{coordinate}"] = {"change": float(z[k] * units[k]), "se": float(se[k] * units[k]),
                                              "identifiable": float(fit.identifiable[7 * i + k])}
        report[f"{name}.mass_kg"] = m
        report[f"{name}.com_m"] = c.tolist()
        report[f"{name}.inertia_kgm2"] = principal.tolist()
    return out, report


def identified(case: Case) -> tuple[Case, Identification | None]:
    """The case a run steps and its identification phase: with ``robust = true`` :func:`identify`
    first and the case with the ``[model]`` it found; else ``case`` as given and None."""
    if not case.robust:
        return case, None
    found = identify(case)
    return case.replace(model=found.corrections), found


def identify(case: Case, *, duration_s: float = DEFAULT_DURATION_S) -> Identification:
    """Excite ``case``'s free arm, fit its model from the sensors and return the ``[model]`` found.

    Raises:
        CaseError: A bad ``duration_s`` or excitation (:func:`record_excitation`).
        ModelError: A fit found no physical motor (:func:`fit_motors`).
    """
    start = time.perf_counter()
    free = free_case(case)
    free_arm = build_model(free)
    rec = record_excitation(case, arm=free_arm, duration_s=duration_s)
    model = free_arm.controller_arm
    file_arm = build_model(free.replace(plant=IDENTITY, model=IDENTITY))
    q, current, voltage = _smoothed(rec)
    motors = fit_motors(q, current, voltage, period_s=rec.period_s, gear=model.gear, rows=_rows(rec, stride=1))
    base = regression_base(model.model)
    rows = _rows(rec, stride=max(1, round(ROW_PERIOD_S / rec.period_s)))
    fit, x = fit_mechanics(q, current, period_s=rec.period_s, ideal=rec.ideal, rows=rows, base=base,
                           torque_per_A=model.gear * motors.motorconst_Nm_per_A)
    bodies, report = _body_corrections(fit, x, base=base, file=file_arm.model)
    nb, n = 7 * len(identified_bodies(base)), base.nv
    damping = np.maximum(base.dof_damping + fit.z[nb:nb + n], 0.0) - file_arm.model.dof_damping
    friction = np.maximum(fit.z[nb + n:nb + 2 * n], 0.0) - file_arm.model.dof_frictionloss
    joints = list(case.joints)
    corrections = Corrections(
        body=bodies, frictionloss_Nm=dict(zip(joints, friction.tolist(), strict=True)),
        damping_Nms_per_rad=dict(zip(joints, damping.tolist(), strict=True)),
        motorconst_scale=float(np.mean(motors.motorconst_Nm_per_A / file_arm.motorconst_Nm_per_A)),
        resistance_scale=float(np.mean(motors.resistance_ohm / file_arm.resistance_ohm)),
        inductance_scale=float(np.mean(motors.inductance_H / file_arm.inductance_H)))
    for j, name in enumerate(joints):   # the fit's change of the damping is relative to the base's
        for key, k, start in (("damping_Nms_per_rad", nb + j, float(base.dof_damping[j])),
                              ("frictionloss_Nm", nb + n + j, 0.0)):
            report[f"{name}.{key}"] = {"value": float(fit.z[k]) + start, "se": float(fit.se[k]),
                                       "identifiable": float(fit.identifiable[k])}
    motor_report = {f: getattr(motors, f).tolist() for f in ("resistance_ohm", "resistance_se_ohm",
                                                              "motorconst_Nm_per_A", "motorconst_se_Nm_per_A",
                                                              "inductance_H", "inductance_se_H")}
    return Identification(
        corrections=corrections, duration_s=rec.q_rad.shape[0] * rec.period_s,
        wall_time_s=time.perf_counter() - start,
        report={"duration_s": rec.q_rad.shape[0] * rec.period_s, "period_s": rec.period_s,
                "smoothing_Hz": None if rec.ideal else SMOOTHING_HZ, "rows": int(x.shape[0]),
                "parameters_fitted": int(x.shape[1]), "rank": fit.rank,
                "torque_residual_rms_Nm": fit.residual_rms, "current_step_residual_rms_A": motors.residual_rms_A,
                "motors": motor_report, "parameters": report, "model": corrections.to_dict()})
