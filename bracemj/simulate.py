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

from bracemj import mjcompat
from bracemj.atomic import atomic_path, atomic_write_bytes
from bracemj.errors import ContactLostWarning, SimulationDiverged
from bracemj.loop import ClosedLoop
from bracemj.model import Arm, build_model
from bracemj.scenario import SETTLE_TIME_S, Scenario
from bracemj.summary import RunningSummary, motor_constants

#: MuJoCo's warning counters are checked every this many steps (a divergence is reported
#: within this many steps of its time).
CHECK_EVERY_STEPS = 10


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
    err = np.hypot(targets[:, 0] - hand[:, 0], targets[:, 1] - hand[:, 1])
    # The whole recording is one block of RunningSummary (n = 1 run), as the batch folds its own.
    block = {
        "volt": volt[:, None],
        "cur": np.concatenate([np.zeros((1, 1, cur.shape[1])), cur[:, None]]),
        "qvel": qdot[:, None],
        "err": err[:, None],
        "found": contact[:, None, 0],
        "normal": contact[:, None, 1],
        "elbow_y": elbow[:, None, 0],
    }
    running = RunningSummary(n=1, nu=cur.shape[1], h=h, brace_y_m=np.array([scenario.brace_y_m]))
    e_step, normal = running.reduce(block, k0=0, count=n, motor=motor_constants([arm]))
    e_step, normal = e_step[:, 0], normal[:, 0]
    energy = np.cumsum(e_step, axis=0)
    (summary,) = running.summaries([scenario], [arm], steps=n)
    late = t >= SETTLE_TIME_S - 0.5 * h
    residual = f_eq1[late] - normal[late]
    braced_late = scenario.braced and bool(late.any())
    summary["eq1_residual_max_N"] = float(np.max(np.abs(residual))) if braced_late else None
    summary["eq1_residual_rms_N"] = float(np.sqrt(np.mean(residual * residual))) if braced_late else None
    summary["wall_time_s"] = wall_s
    lost_s = summary["contact_lost_s"]
    if lost_s:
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
