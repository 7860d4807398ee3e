"""One run: the closed loop, energy integration, recording and the :class:`Result`.

Each step is split as ``mj_step1`` / ``mj_step2``: after ``mj_step1`` the position- and
velocity-dependent quantities (M and its factorization, qfrc_bias, qfrc_passive, Jacobians,
sensors) describe the state x_k; the controller reads them and sets the voltage; ``mj_step2``
computes the actuator torque, the contact force and the acceleration at the same state x_k and
integrates to x_{k+1}. So the controller, the Eq. 1 prediction (from ``qfrc_actuator``) and
MuJoCo's contact force (``elbow_contact`` sensor) all belong to one and the same state.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from bracemj import __version__, mjcompat
from bracemj.atomic import atomic_path, atomic_write_bytes
from bracemj.controller import ControlParams, Products, control_law, eq1_normal_force
from bracemj.energy import step_energy
from bracemj.errors import ContactLostWarning, SimulationDiverged
from bracemj.model import Arm, build_model, initial_data
from bracemj.scenario import SETTLE_TIME_S, Scenario
from bracemj.trajectory import hand_target

#: MuJoCo's warning counters are checked every this many steps; a divergence is reported with
#: this resolution in time.
CHECK_EVERY_STEPS = 10


def versions() -> dict[str, str]:
    """Versions of bracemj, mujoco and numpy."""
    return {"bracemj": __version__, "mujoco": mjcompat.MUJOCO_VERSION, "numpy": np.__version__}


@dataclasses.dataclass(frozen=True)
class Result:
    """What one run produced.

    Attributes:
        scenario: The inputs.
        summary: The figures also written to ``summary.json`` (see README for every key).
        series: Time series, name -> array; the first axis is time (every
            ``record_every``-th step). Names carry units: ``t_s``, ``q_rad``,
            ``qdot_rad_per_s``, ``current_A``, ``voltage_V``, ``power_W``, ``energy_J``
            (cumulative per motor), ``hand_m``, ``target_m``, ``elbow_m``, ``hand_error_m``,
            ``normal_force_N`` (MuJoCo), ``normal_force_eq1_N`` (Eq. 1 from the applied torque).
    """

    scenario: Scenario
    summary: dict[str, Any]
    series: dict[str, np.ndarray]

    def save(self, out_dir: str | os.PathLike[str]) -> Path:
        """Write ``timeseries.npz`` and then ``summary.json`` into ``out_dir``, each atomically.

        Each file is written to a temporary name in the same folder and renamed into place, so
        a reader never sees a half-written file.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "timeseries.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **self.series)
        # The summary goes last: its presence means the run's outputs are complete.
        atomic_write_bytes(out / "summary.json", (json.dumps(self.summary, indent=2) + "\n").encode())
        return out


def _diverged(data: mujoco.MjData, before: list[int], t: float) -> SimulationDiverged | None:
    counts = mjcompat.warning_counts(data)
    for i, (now, then) in enumerate(zip(counts, before, strict=True)):
        if now > then:
            name = mjcompat.WARNING_NAMES[i]
            info = data.warning[i].lastinfo
            return SimulationDiverged(
                f"simulation diverged at t = {t:.3f} s (checked every {CHECK_EVERY_STEPS} steps): "
                f"MuJoCo warning {name} (info {info}); try a smaller --timestep or lower gains",
                time_s=t,
                cause=name,
            )
    return None


def simulate(scenario: Scenario | None = None, *, record_every: int = 1, arm: Arm | None = None) -> Result:
    """Run one scenario to its end.

    Args:
        scenario: What to run (default: the paper's Sec. 4.1 braced case).
        record_every: Keep every k-th step in ``Result.series`` (the summary always uses
            every step).
        arm: A model already built for this scenario (default: built here).

    Returns:
        The :class:`Result`.

    Raises:
        SimulationDiverged: MuJoCo raised a warning (bad qacc, qpos, ...) or the state became
            non-finite; the message names the time and the warning.
    """
    scenario = Scenario() if scenario is None else scenario
    if not isinstance(record_every, int) or record_every < 1:
        raise ValueError(f"record_every must be a whole number >= 1, got {record_every!r}")
    arm = build_model(scenario) if arm is None else arm
    m = arm.model
    d = initial_data(arm, scenario)
    params = ControlParams.from_scenario(scenario)
    n = scenario.steps
    h = scenario.timestep_s
    targets = hand_target(scenario, np.arange(n) * h)
    target_rows = targets.tolist()

    nv = m.nv
    # U rows: 0 = h + g + D qdot, 1 = qdot, 2 = B, 3:6 = elbow J, 6:9 = hand J, 9:12 = elbow Jdot.
    u = np.zeros((12, nv))
    rows = u[2:]
    coeff = np.zeros(10)
    kv = arm.voltage_gain_V_per_Nm
    tau = np.zeros(nv)
    sens = np.zeros((n, m.nsensordata))
    cur = np.zeros((n, m.na))
    volt = np.zeros((n, m.nu))
    f_eq1 = np.full(n, np.nan)
    e_id, h_id = arm.elbow_site, arm.hand_site
    e_body = m.site_bodyid[e_id]
    xpos = d.site_xpos
    e_pos, h_pos = xpos[e_id], xpos[h_id]
    bias, passive, qvel, qfrc_act = d.qfrc_bias, d.qfrc_passive, d.qvel, d.qfrc_actuator
    ctrl, act, sensordata = d.ctrl, d.act, d.sensordata
    braced = scenario.braced
    step1, step2 = mujoco.mj_step1, mujoco.mj_step2
    jac_site, solve_m, jac_dot = mujoco.mj_jacSite, mujoco.mj_solveM, mujoco.mj_jacDot
    subtract, dot, multiply = np.subtract, np.dot, np.multiply
    warn0 = mjcompat.warning_counts(d)

    wall0 = time.perf_counter()
    for k in range(n):
        step1(m, d)
        jac_site(m, d, u[3:6], None, e_id)
        jac_site(m, d, u[6:9], None, h_id)
        jac_dot(m, d, u[9:12], None, e_pos, e_body)
        solve_m(m, d, u[2:3], u[5:6])
        subtract(bias, passive, out=u[0])
        u[1] = qvel
        g = (rows @ u[:3].T).tolist()
        p = Products(
            b_f=g[0][0], b_b=g[0][2], b_ez=g[3][2], b_ey=g[2][2], b_hy=g[5][2], b_hz=g[6][2],
            jdot_qdot=g[9][1], elbow_vy=g[2][1], elbow_vz=g[3][1], hand_vy=g[5][1], hand_vz=g[6][1],
        )
        cmd = control_law(
            p, elbow_y=float(e_pos[1]), hand_y=float(h_pos[1]), hand_z=float(h_pos[2]),
            target=target_rows[k], params=params,
        )
        coeff[0], coeff[2], coeff[5], coeff[6] = cmd.s, cmd.e_elbow, cmd.e_hand_y, cmd.e_hand_z
        dot(coeff, rows, out=tau)
        multiply(kv, tau, out=ctrl)
        step2(m, d)
        sens[k] = sensordata
        cur[k] = act
        volt[k] = ctrl
        if braced:
            f_eq1[k] = eq1_normal_force(a=cmd.a, A=cmd.A, b_tau=float(dot(u[2], qfrc_act)))
        if k % CHECK_EVERY_STEPS == CHECK_EVERY_STEPS - 1 or k == n - 1:
            err = _diverged(d, warn0, (k + 1) * h)
            if err is not None:
                raise err
    wall = time.perf_counter() - wall0
    if not (np.isfinite(sens).all() and np.isfinite(cur).all()):
        bad = int(np.argmin(np.isfinite(sens).all(axis=1) & np.isfinite(cur).all(axis=1)))
        raise SimulationDiverged(
            f"simulation diverged at t = {bad * h:.3f} s: non-finite state", time_s=bad * h, cause="non-finite state"
        )
    return _result(scenario, arm, sens=sens, cur=cur, volt=volt, f_eq1=f_eq1, targets=targets,
                   wall_s=wall, record_every=record_every)


def _result(
    scenario: Scenario,
    arm: Arm,
    *,
    sens: np.ndarray,
    cur: np.ndarray,
    volt: np.ndarray,
    f_eq1: np.ndarray,
    targets: np.ndarray,
    wall_s: float,
    record_every: int,
) -> Result:
    sl = arm.sensor_slices
    n = sens.shape[0]
    h = scenario.timestep_s
    t = np.arange(n) * h
    q = sens[:, sl["q1"].start : sl["q4"].stop]
    qdot = sens[:, sl["qdot1"].start : sl["qdot4"].stop]
    elbow = sens[:, sl["elbow_pos"]][:, 1:]
    hand = sens[:, sl["hand_pos"]][:, 1:]
    contact = sens[:, sl["elbow_contact"]]
    normal = np.where(contact[:, 0] > 0, contact[:, 1], 0.0)
    cur_before = np.vstack([np.zeros((1, cur.shape[1])), cur[:-1]])
    e_step = step_energy(
        voltage_V=volt, current_before_A=cur_before, current_after_A=cur, joint_velocity_rad_per_s=qdot,
        resistance_ohm=arm.resistance_ohm, inductance_H=arm.inductance_H,
        motorconst_Nm_per_A=arm.motorconst_Nm_per_A, gear=arm.gear, timestep_s=h,
    )
    energy = np.cumsum(e_step, axis=0)
    err = np.hypot(targets[:, 0] - hand[:, 0], targets[:, 1] - hand[:, 1])
    late = t >= SETTLE_TIME_S - 0.5 * h
    has_late = bool(late.any())

    def late_stat(fn, x):
        return float(fn(x[late])) if has_late else None

    # The elbow starts exactly on the table (distance 0), where MuJoCo's contact carries no
    # force yet; contact is "made" at the first step with a positive normal force, and "lost"
    # is every later step without one. A braced run that never makes contact loses it all.
    touching = normal > 0.0
    made = int(np.argmax(touching)) if touching.any() else n
    lost = np.zeros(n, bool)
    if scenario.braced:
        lost[made:] = ~touching[made:]
        lost[:made] = made == n
    lost_s = float(lost.sum() * h)
    summary: dict[str, Any] = {
        "status": "contact-lost" if lost_s > 0 else "ok",
        "energy_J": float(energy[-1].sum()),
        "energy_after_3s_J": late_stat(np.sum, e_step.sum(axis=1)),
        "energy_per_motor_J": energy[-1].tolist(),
        "energy_per_motor_after_3s_J": e_step[late].sum(axis=0).tolist() if has_late else None,
        "hand_error_max_after_3s_m": late_stat(np.max, err),
        "hand_error_rms_after_3s_m": late_stat(lambda x: np.sqrt(np.mean(x * x)), err),
        "normal_force_mean_after_3s_N": late_stat(np.mean, normal) if scenario.braced else None,
        "normal_force_min_after_3s_N": late_stat(np.min, normal) if scenario.braced else None,
        "eq1_residual_max_N": late_stat(np.max, np.abs(f_eq1 - normal)) if scenario.braced else None,
        "eq1_residual_rms_N": late_stat(lambda x: np.sqrt(np.mean(x * x)), f_eq1 - normal) if scenario.braced else None,
        "contact_lost_s": lost_s if scenario.braced else None,
        "contact_lost_first_s": float(t[np.argmax(lost)]) if lost_s > 0 else None,
        "contact_made_s": float(t[made]) if scenario.braced and made < n else None,
        "elbow_drift_max_m": float(np.max(np.abs(elbow[:, 0] - scenario.brace_y_m))),
        "trajectory_reachable": scenario.trajectory_reachable(),
        "steps": int(n),
        "timestep_s": h,
        "wall_time_s": wall_s,
        "model_sha256": arm.xml_sha256,
        "scenario": scenario.to_dict(),
        "versions": versions(),
    }
    if lost_s > 0:
        warnings.warn(
            f"elbow contact lost for {lost_s:.3f} s of the braced run "
            f"(first at t = {summary['contact_lost_first_s']:.3f} s)",
            ContactLostWarning,
            stacklevel=3,
        )
    keep = slice(None, None, record_every)
    series = {
        "t_s": t[keep],
        "q_rad": q[keep],
        "qdot_rad_per_s": qdot[keep],
        "current_A": cur[keep],
        "voltage_V": volt[keep],
        "power_W": (volt * cur)[keep],
        "energy_J": energy[keep],
        "hand_m": hand[keep],
        "target_m": targets[keep, :2],
        "elbow_m": elbow[keep],
        "hand_error_m": err[keep],
        "normal_force_N": normal[keep],
        "normal_force_eq1_N": f_eq1[keep],
    }
    return Result(scenario=scenario, summary=summary, series=series)
