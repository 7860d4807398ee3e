"""The summary figures of runs (``summary.json``), reduced from what the loop records.

One set of rules for both engines (:func:`bracemj.simulate.simulate` and
:mod:`bracemj.batch`): the "after 3 s" window of Eqs. 30-33, when elbow contact counts as made
and as lost, and the run's status.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from bracemj import __version__, mjcompat
from bracemj.energy import step_energy
from bracemj.model import Arm
from bracemj.scenario import SETTLE_TIME_S, Scenario


def versions() -> dict[str, str]:
    """Versions of bracemj, mujoco and numpy."""
    return {"bracemj": __version__, "mujoco": mjcompat.MUJOCO_VERSION, "numpy": np.__version__}


def motor_constants(arms: Sequence[Arm]) -> dict[str, np.ndarray]:
    """R [Ohm], L [H], K [N m/A] and gear [-] of each run's motors, each (n, nu)."""
    return {
        name: np.stack([getattr(a, name) for a in arms])
        for name in ("resistance_ohm", "inductance_H", "motorconst_Nm_per_A", "gear")
    }


class RunningSummary:
    """The summary figures of n runs, reduced block by block from what the loop records.

    Both engines use it: the batched engine folds 100-step blocks of all its runs, the single
    run folds its whole recording at once (n = 1), so the rules behind every figure (the
    "after 3 s" window, when contact is made and lost, the status) exist once.

    A block ``rec`` holds, for ``count`` steps and n runs: ``volt`` (count, n, nu) [V],
    ``cur`` (count + 1, n, nu) [A] (row 0 the current before the block), ``qvel`` (count, n, nu)
    [rad/s], ``err`` hand error e(t) (count, n) [m], ``found`` and ``normal`` of the
    ``elbow_contact`` sensor (count, n) [-, N], and ``elbow_y`` (count, n) [m].
    """

    def __init__(self, *, n: int, nu: int, h: float, brace_y_m: np.ndarray) -> None:
        self.h = h
        self.brace_y_m = brace_y_m
        self.energy = np.zeros((n, nu))
        self.energy_late = np.zeros((n, nu))
        self.err_max = np.full(n, -np.inf)
        self.err_sq = np.zeros(n)
        self.normal_sum = np.zeros(n)
        self.normal_min = np.full(n, np.inf)
        self.late_steps = 0
        self.made = np.full(n, -1)
        self.lost_steps = np.zeros(n, dtype=int)
        self.lost_late_steps = np.zeros(n, dtype=int)
        self.lost_first = np.full(n, -1)
        self.drift_max = np.zeros(n)
        self.diverged = np.zeros(n, dtype=bool)
        self.count = 0  # how many have diverged
        self.diverged_s = np.full(n, np.nan)
        self.diverged_cause: list[str | None] = [None] * n

    def diverge(self, sims: np.ndarray, *, time_s: float, cause: str) -> None:
        """Mark simulations as diverged (first cause kept); they stop stepping."""
        for s in sims:
            if not self.diverged[s]:
                self.diverged[s] = True
                self.count += 1
                self.diverged_s[s] = time_s
                self.diverged_cause[s] = cause

    def reduce(
        self, rec: dict[str, np.ndarray], *, k0: int, count: int, motor: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fold steps k0 .. k0 + count - 1 of the block into the running figures.

        Args:
            rec: The block (see the class docstring).
            k0: Index of the block's first step.
            count: Steps of the block to fold.
            motor: :func:`motor_constants` of the runs.

        Returns:
            (energy, normal): the input energy of each motor in each step (count, n, nu) [J]
            and the normal force (count, n) [N], 0 where the sensor found no contact.
        """
        h = self.h
        e = step_energy(
            voltage_V=rec["volt"][:count], current_before_A=rec["cur"][:count], current_after_A=rec["cur"][1:count + 1],
            joint_velocity_rad_per_s=rec["qvel"][:count], resistance_ohm=motor["resistance_ohm"][None],
            inductance_H=motor["inductance_H"][None], motorconst_Nm_per_A=motor["motorconst_Nm_per_A"][None],
            gear=motor["gear"][None], timestep_s=h,
        )
        self.energy += e.sum(axis=0)
        t = (k0 + np.arange(count)) * h
        late = t >= SETTLE_TIME_S - 0.5 * h
        normal = np.where(rec["found"][:count] > 0, rec["normal"][:count], 0.0)
        if late.any():
            self.energy_late += e[late].sum(axis=0)
            err = rec["err"][:count][late]
            self.err_max = np.maximum(self.err_max, err.max(axis=0))
            self.err_sq += (err * err).sum(axis=0)
            self.normal_sum += normal[late].sum(axis=0)
            self.normal_min = np.minimum(self.normal_min, normal[late].min(axis=0))
            self.late_steps += int(late.sum())
        touching = normal > 0.0
        steps = k0 + np.arange(count)[:, None]
        first_touch = np.where(touching.any(axis=0), k0 + np.argmax(touching, axis=0), -1)
        self.made = np.where((self.made < 0) & (first_touch >= 0), first_touch, self.made)
        lost = (~touching) & (self.made >= 0) & (steps >= self.made)
        first_lost = np.where(lost.any(axis=0), k0 + np.argmax(lost, axis=0), -1)
        self.lost_first = np.where((self.lost_first < 0) & (first_lost >= 0), first_lost, self.lost_first)
        self.lost_steps += lost.sum(axis=0)
        self.lost_late_steps += lost[late].sum(axis=0)
        self.drift_max = np.maximum(self.drift_max, np.abs(rec["elbow_y"][:count] - self.brace_y_m).max(axis=0))
        bad = ~(np.isfinite(rec["volt"][:count]).all(axis=2) & np.isfinite(rec["cur"][1:count + 1]).all(axis=2))
        for s in np.flatnonzero(bad.any(axis=0) & ~self.diverged):
            self.diverge(np.array([s]), time_s=float((k0 + np.argmax(bad[:, s])) * h), cause="non-finite state")
        return e, normal

    def summaries(self, scenarios: Sequence[Scenario], arms: Sequence[Arm], *, steps: int) -> list[dict[str, Any]]:
        """One summary dict per simulation, keys as in :func:`bracemj.simulate.simulate`."""
        h = self.h
        out = []
        has_late = self.late_steps > 0
        for i, (sc, arm) in enumerate(zip(scenarios, arms, strict=True)):
            braced = sc.braced
            never = self.made[i] < 0
            lost_steps = steps if (braced and never) else int(self.lost_steps[i])
            lost_late = self.late_steps if never else int(self.lost_late_steps[i])
            lost_s = float(lost_steps * h) if braced else 0.0
            first_lost = 0 if never else int(self.lost_first[i])

            def late(x, i=i):
                return float(x[i]) if has_late else None

            diverged = bool(self.diverged[i])
            status = "diverged" if diverged else ("contact-lost" if lost_s > 0 else "ok")

            def unless_diverged(x, diverged=diverged):
                return None if diverged else x

            out.append({
                "status": status,
                "energy_J": unless_diverged(float(self.energy[i].sum())),
                "energy_after_3s_J": unless_diverged(float(self.energy_late[i].sum()) if has_late else None),
                "energy_per_motor_J": unless_diverged(self.energy[i].tolist()),
                "energy_per_motor_after_3s_J": unless_diverged(self.energy_late[i].tolist() if has_late else None),
                "hand_error_max_after_3s_m": unless_diverged(late(self.err_max)),
                "hand_error_rms_after_3s_m": unless_diverged(
                    math.sqrt(self.err_sq[i] / self.late_steps) if has_late else None),
                "normal_force_mean_after_3s_N": unless_diverged(
                    float(self.normal_sum[i] / self.late_steps) if braced and has_late else None),
                "normal_force_min_after_3s_N": unless_diverged(late(self.normal_min) if braced else None),
                "contact_lost_s": lost_s if braced else None,
                "contact_lost_after_3s_s": float(lost_late * h) if braced else None,
                "contact_lost_first_s": float(first_lost * h) if braced and lost_s > 0 else None,
                "contact_made_s": float(self.made[i] * h) if braced and not never else None,
                "elbow_drift_max_m": unless_diverged(float(self.drift_max[i])),
                "diverged_s": float(self.diverged_s[i]) if diverged else None,
                "diverged_cause": self.diverged_cause[i],
                "trajectory_reachable": sc.trajectory_reachable(),
                "steps": int(steps),
                "timestep_s": h,
                "model_sha256": arm.xml_sha256,
                "scenario": sc.to_dict(),
                "versions": versions(),
            })
        return out
