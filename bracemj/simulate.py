"""One run: the closed loop recorded at every step, exact energy integration and the :class:`Result`."""

from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from bracemj import __version__, mjcompat
from bracemj.atomic import atomic_path, atomic_write_bytes
from bracemj.energy import step_energy
from bracemj.errors import ContactLostWarning, SimulationDiverged
from bracemj.loop import ClosedLoop
from bracemj.model import Arm, build_model
from bracemj.scenario import SETTLE_TIME_S, Scenario

#: MuJoCo's warning counters are checked every this many steps (a divergence is reported
#: within this many steps of its time).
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
    loop = ClosedLoop(arm, scenario)
    m, d = arm.model, loop.data
    n = scenario.steps
    h = scenario.timestep_s
    sens = np.zeros((n, m.nsensordata))
    cur = np.zeros((n, m.na))
    volt = np.zeros((n, m.nu))
    f_eq1 = np.full(n, np.nan)
    targets = [None] * n
    ctrl, act, sensordata = d.ctrl, d.act, d.sensordata
    braced = scenario.braced
    step, eq1, check = loop.step, loop.eq1_normal_force, loop.check

    with mjcompat.captured_warnings() as messages:
        wall0 = time.perf_counter()
        for k in range(n):
            step()
            sens[k] = sensordata
            cur[k] = act
            volt[k] = ctrl
            targets[k] = loop.target
            if braced:
                f_eq1[k] = eq1()
            if k % CHECK_EVERY_STEPS == CHECK_EVERY_STEPS - 1:
                check(messages, time_s=(k + 1) * h)
        check(messages, time_s=n * h)
        wall = time.perf_counter() - wall0
    if not (np.isfinite(sens).all() and np.isfinite(cur).all()):
        bad = int(np.argmin(np.isfinite(sens).all(axis=1) & np.isfinite(cur).all(axis=1)))
        raise SimulationDiverged(
            f"simulation diverged at t = {bad * h:.3f} s: non-finite state", time_s=bad * h, cause="non-finite state"
        )
    targets = np.array(targets)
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
