"""The summary figures of runs (``summary.json``), reduced from what the engines record.

One set of rules for both engines (:func:`bracemj.engine.simulate.simulate` and
:mod:`bracemj.engine.batch`): the "after 3 s" window of Eqs. 30-33, when a brace's contact counts as
made and as lost, and the run's status. The result is typed (:class:`RunSummary`, one
:class:`BraceSummary` per brace); :meth:`RunSummary.to_dict` is ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from bracemj import __version__
from bracemj.core import compat
from bracemj.core.case import SETTLE_TIME_S, Case
from bracemj.core.determinacy import brace_determinacy
from bracemj.core.model import Arm
from bracemj.core.surfaces import Surface
from bracemj.engine import fold
from bracemj.law.build import initial_data, trajectory_reachable


def versions() -> dict[str, str]:
    """Versions of bracemj, mujoco and numpy."""
    return {"bracemj": __version__, "mujoco": compat.MUJOCO_VERSION, "numpy": np.__version__}


def motor_constants(arms: Sequence[Arm]) -> fold.Motors:
    """R [Ohm], L [H], K [N m/A] and gear [-] of each run's motors, each (n, nu)."""
    return fold.Motors(*(np.stack([getattr(a, name) for a in arms]) for name in fold.Motors._fields))


def tangential_drift(pos_m: np.ndarray, *, target_m: np.ndarray, normal: np.ndarray,
                     out: np.ndarray | None = None) -> np.ndarray:
    """Distance of brace sites from their targets along the surface, (count, n, p) [m]: the
    offset with its component along the target's normal removed (:func:`bracemj.engine.fold.tangential_drift`).

    Args:
        pos_m: The sites' positions, (count, n, p, 3) [m].
        target_m: Their targets, (n, p, 3) [m].
        normal: The surface's unit normal at each target, (n, p, 3) [-].
        out: Where to write it, contiguous (default: a new array).
    """
    out = np.empty(pos_m.shape[:3]) if out is None else out
    c = np.ascontiguousarray
    fold.tangential_drift(c(pos_m), c(target_m), c(normal), out)
    return out


@dataclasses.dataclass
class BraceSummary:
    """The figures of one brace.

    Attributes:
        site: The braced site.
        force_N: Its f_nd [N].
        normal_force_mean_after_3s_N: Mean MuJoCo normal force after 3 s [N] (0 while lifted).
        normal_force_min_after_3s_N: Its minimum [N].
        normal_force_max_after_3s_N: Its maximum [N].
        eq1_residual_max_N: max |Eq. 1 prediction - MuJoCo| after 3 s [N] (single run only).
        eq1_residual_rms_N: Its RMS [N].
        contact_lost_s: Time without contact after it was first made [s] (all of T if never made).
        contact_lost_after_3s_s: The part of it at t >= 3 s [s].
        contact_lost_first_s: When contact was first lost [s], or None.
        contact_made_s: When contact was first made [s], or None.
        drift_max_m: Largest tangential distance of the site from its target [m].
        separation_max_m: Largest distance of the site from its surface, C(r) [m], at the steps
            after 3 s at which its contact counted as lost (None: none such, or the engine gave
            no site positions). Micrometres mean MuJoCo's soft contact parting while the site
            is dragged along the surface, not a lift-off.
        friction_band_N: [low, high] [N], the band of normal force that the joints' stiction
            leaves undetermined after 3 s (single run only; None without joint friction):
            f_nd -+ max_t sum_k |(A^-1 B)_ik| F_k, Eq. 1 with the joint friction torques at
            +-frictionloss F_k (:meth:`bracemj.engine.simulate.Eq1Residuals.add`).
        normal_force_error_mean_after_3s_N: Mean of f_n - f_nd after 3 s, signed [N].
        normal_force_error_max_after_3s_N: max |f_n - f_nd| after 3 s [N].
        normal_force_determined: Whether the joint torques fix f_n at q0 (False: the friction
            along a direction the joints cannot move the site acts like normal force;
            :mod:`bracemj.core.determinacy`).
        normal_force_band_N: [low, high] [N], the normal forces the friction cone allows at f_nd
            at q0 (high None: unbounded); [f_nd, f_nd] when determined.
    """

    site: str
    force_N: float
    normal_force_mean_after_3s_N: float | None
    normal_force_min_after_3s_N: float | None
    normal_force_max_after_3s_N: float | None
    eq1_residual_max_N: float | None
    eq1_residual_rms_N: float | None
    contact_lost_s: float
    contact_lost_after_3s_s: float
    contact_lost_first_s: float | None
    contact_made_s: float | None
    drift_max_m: float | None
    separation_max_m: float | None = None
    friction_band_N: list[float] | None = None
    normal_force_error_mean_after_3s_N: float | None = None
    normal_force_error_max_after_3s_N: float | None = None
    normal_force_determined: bool | None = None
    normal_force_band_N: list[float | None] | None = None


@dataclasses.dataclass
class RunSummary:
    """The figures of one run (every key of ``summary.json``; see ``docs/usage.md``).

    ``status`` is "ok", "contact-lost" (a brace lost its contact at t >= 3 s, inside the E*
    window of Eq. 32; for a run shorter than 3 s, at any time after contact was made),
    "unreachable" (part of the hand's circle is beyond the reach of the links after the last
    brace: ``trajectory_reachable`` false; it takes precedence over the two below),
    "not-tracking" (the hand error after 3 s exceeded the case's ``hand_error_limit_m``; it
    outranks a lost contact, which a flailing arm also shows) or "diverged"; ``contact_lost_s``
    keeps every lift-off, the start-up transient's included, and :meth:`whole_run_status` says
    whether there was any.
    """

    status: str
    energy_J: float | None
    energy_after_3s_J: float | None
    energy_per_motor_J: list[float] | None
    energy_per_motor_after_3s_J: list[float] | None
    hand_error_max_after_3s_m: float | None
    hand_error_rms_after_3s_m: float | None
    normal_force_mean_after_3s_N: float | None
    normal_force_min_after_3s_N: float | None
    eq1_residual_max_N: float | None
    eq1_residual_rms_N: float | None
    contact_lost_s: float | None
    contact_lost_after_3s_s: float | None
    contact_lost_first_s: float | None
    contact_made_s: float | None
    elbow_drift_max_m: float | None
    rank_B_min: int | None
    diverged_s: float | None
    diverged_cause: str | None
    steps: int
    timestep_s: float
    wall_time_s: float | None
    model_sha256: str
    trajectory_reachable: bool
    braces: list[BraceSummary]
    scenario: dict[str, Any]
    versions: dict[str, str]

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``."""
        return dataclasses.asdict(self)

    @staticmethod
    def whole_run_status(summary: dict[str, Any]) -> str:
        """"contact-lost" if a brace lifted off at any time after contact was made (the
        start-up transient included), else the run's ``status``; from a ``to_dict()``."""
        return "contact-lost" if summary["status"] == "ok" and summary.get("contact_lost_s") else summary["status"]


def finite_or_none(value: float) -> float | None:
    """``value`` as a float, or None for an unbounded or undefined one (JSON has no infinity or NaN)."""
    return float(value) if math.isfinite(value) else None


class RunningSummary:
    """The summary figures of n runs with p braces, reduced block by block.

    Both engines use it: the batched engine folds blocks of steps of all its runs, the single
    run folds its whole recording at once (n = 1).

    A block ``rec`` holds, for ``count`` steps and n runs: ``volt`` (count, n, nu) [V],
    ``cur`` (count + 1, n, nu) [A] (row 0 the current before the block), ``qvel`` (count, n, nu)
    [rad/s], ``err`` hand error (count, n) [m], ``found`` and ``normal`` of each brace's contact
    sensor (count, n, p) [-, N], ``drift`` each brace site's tangential distance from its target
    (count, n, p) [m], ``rank`` of B (count, n) and, when ``surfaces`` are given, ``brace`` the
    brace sites' positions (count, n, p, 3) [m], from which the separation C_i(r_i) of a brace
    whose contact counts as lost after 3 s is taken.

    Args:
        n: Runs.
        nu: Motors per run.
        p: Braces per run.
        h: Time step [s].
        surfaces: Per run, the surface of each brace (None: no separation figure).
    """

    def __init__(self, *, n: int, nu: int, p: int, h: float,
                 surfaces: Sequence[Sequence[Surface]] | None = None) -> None:
        fold.compile_once()
        self.h = h
        self.p = p
        self.surfaces = surfaces
        self.separation_max = np.full((n, p), -np.inf)
        self.energy = np.zeros((n, nu))
        self.energy_late = np.zeros((n, nu))
        self.err_max = np.full(n, -np.inf)
        self.err_sq = np.zeros(n)
        self.normal_sum = np.zeros((n, p))
        self.normal_min = np.full((n, p), np.inf)
        self.normal_max = np.full((n, p), -np.inf)
        self.late_steps = 0
        # Per brace and, in column p, for "every brace touching".
        self.made = np.full((n, p + 1), -1)
        self.lost_steps = np.zeros((n, p + 1), dtype=int)
        self.lost_late_steps = np.zeros((n, p + 1), dtype=int)
        self.lost_first = np.full((n, p + 1), -1)
        self.drift_max = np.zeros((n, p))
        self.rank_min = np.full(n, np.iinfo(int).max)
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

    def reduce(self, rec: dict[str, np.ndarray], *, k0: int, count: int, motor: fold.Motors
               ) -> tuple[np.ndarray, np.ndarray]:
        """Fold steps k0 .. k0 + count - 1 of the block into the running figures
        (:func:`bracemj.engine.fold.fold_block`).

        Returns:
            (energy, normal): the input energy of each motor in each step (count, n, nu) [J]
            and the normal forces (count, n, p) [N], 0 where a sensor found no contact.
        """
        block = fold.Block(*(np.ascontiguousarray(rec[name][:count + 1 if name == "cur" else count])
                             for name in fold.Block._fields))
        figures = fold.Figures(*(getattr(self, name) for name in fold.Figures._fields))
        n, nu = self.energy.shape
        out = fold.Folded(np.empty(count, dtype=bool), np.empty((count, n, nu)), np.empty((count, n, self.p)),
                          np.empty((count, n, self.p), dtype=bool), np.empty(n, dtype=np.int64))
        late_steps, counted = fold.fold_block(block, motor, self.h, k0, SETTLE_TIME_S - 0.5 * self.h, figures, out)
        e = out.energy
        self.energy += e.sum(axis=0)
        if late_steps:
            late = slice(None) if late_steps == count else out.late   # (a view where every step is late)
            self.energy_late += e[late].sum(axis=0)
            err = block.err[late]
            self.err_sq += (err * err).sum(axis=0)
            self.normal_sum += out.normal[late].sum(axis=0)
            self.late_steps += late_steps
        if self.surfaces is not None and counted:
            self._fold_separation(rec["brace"][:count], out.counted)
        for s in np.flatnonzero((out.first_bad >= 0) & ~self.diverged):
            self.diverge(np.array([s]), time_s=float((k0 + out.first_bad[s]) * self.h), cause="non-finite state")
        return out.energy, out.normal

    def _fold_separation(self, brace_m: np.ndarray, counted: np.ndarray) -> None:
        """Fold max C_i(r_i) [m] over the steps whose contact counts as lost, (count, n, p) mask."""
        for i, j in zip(*np.nonzero(counted.any(axis=0)), strict=True):
            gap = self.surfaces[i][j].value(brace_m[counted[:, i, j], i, j])
            self.separation_max[i, j] = max(self.separation_max[i, j], float(np.max(gap)))

    def _contact(self, i: int, j: int, steps: int) -> tuple[float, float, float | None, float | None]:
        """(lost_s, lost_after_3s_s, first_lost_s, made_s) of run i, column j."""
        h = self.h
        never = self.made[i, j] < 0
        lost = steps if never else int(self.lost_steps[i, j])
        lost_late = self.late_steps if never else int(self.lost_late_steps[i, j])
        first = 0 if never else int(self.lost_first[i, j])
        return (float(lost * h), float(lost_late * h), float(first * h) if lost > 0 else None,
                None if never else float(self.made[i, j] * h))

    def summaries(self, cases: Sequence[Case], arms: Sequence[Arm], *, steps: int) -> list[RunSummary]:
        """One :class:`RunSummary` per run (Eq. 1 residuals and wall time None: the caller adds them)."""
        h = self.h
        out = []
        has_late = self.late_steps > 0
        # One MjData per compiled model, reset to each run's initial posture: the determinacy and
        # the reach are read from it.
        postures: dict[int, mujoco.MjData] = {}
        for i, (case, arm) in enumerate(zip(cases, arms, strict=True)):
            braced = case.braced and self.p > 0
            diverged = bool(self.diverged[i])

            def ok(x, diverged=diverged):
                return None if diverged else x

            braces = []
            data = postures[id(arm.model)] = initial_data(case, arm, data=postures.get(id(arm.model)))
            statics = brace_determinacy(case, arm.model, data) if braced else []
            for j, b in enumerate(case.active_braces):
                lost, lost_late, first, made = self._contact(i, j, steps)
                braces.append(BraceSummary(
                    site=b.site, force_N=b.force_N,
                    normal_force_mean_after_3s_N=ok(
                        float(self.normal_sum[i, j] / self.late_steps) if has_late else None),
                    normal_force_min_after_3s_N=ok(float(self.normal_min[i, j]) if has_late else None),
                    normal_force_max_after_3s_N=ok(float(self.normal_max[i, j]) if has_late else None),
                    eq1_residual_max_N=None, eq1_residual_rms_N=None,
                    contact_lost_s=lost, contact_lost_after_3s_s=lost_late, contact_lost_first_s=first,
                    contact_made_s=made, drift_max_m=ok(float(self.drift_max[i, j])),
                    separation_max_m=ok(finite_or_none(self.separation_max[i, j])),
                    normal_force_error_mean_after_3s_N=ok(
                        float(self.normal_sum[i, j] / self.late_steps - b.force_N) if has_late else None),
                    normal_force_error_max_after_3s_N=ok(
                        float(max(self.normal_max[i, j] - b.force_N, b.force_N - self.normal_min[i, j]))
                        if has_late else None),
                    normal_force_determined=statics[j].determined if statics else None,
                    normal_force_band_N=([statics[j].band_N[0], finite_or_none(statics[j].band_N[1])]
                                         if statics else None),
                ))
            lost, lost_late, first, made = self._contact(i, self.p, steps) if braced else (None, None, None, None)
            # One rule everywhere: a lift-off counts once the E* window has started (t >= 3 s); one
            # only in the start-up transient stays in contact_lost_s but leaves the run "ok".
            lost_counted = lost_late if has_late else lost
            reachable = trajectory_reachable(case, arm, data=data)
            status = ("diverged" if diverged else "unreachable" if not reachable
                      else "not-tracking" if has_late and self.err_max[i] > case.hand_error_limit_m
                      else "contact-lost" if braced and lost_counted > 0 else "ok")
            means = [b.normal_force_mean_after_3s_N for b in braces]
            mins = [b.normal_force_min_after_3s_N for b in braces]
            out.append(RunSummary(
                status=status,
                energy_J=ok(float(self.energy[i].sum())),
                energy_after_3s_J=ok(float(self.energy_late[i].sum()) if has_late else None),
                energy_per_motor_J=ok(self.energy[i].tolist()),
                energy_per_motor_after_3s_J=ok(self.energy_late[i].tolist() if has_late else None),
                hand_error_max_after_3s_m=ok(float(self.err_max[i]) if has_late else None),
                hand_error_rms_after_3s_m=ok(math.sqrt(self.err_sq[i] / self.late_steps) if has_late else None),
                normal_force_mean_after_3s_N=(sum(means) / len(means)
                                              if braced and None not in means else None),
                normal_force_min_after_3s_N=min(mins) if braced and None not in mins else None,
                eq1_residual_max_N=None, eq1_residual_rms_N=None,
                contact_lost_s=lost, contact_lost_after_3s_s=lost_late, contact_lost_first_s=first,
                contact_made_s=made,
                elbow_drift_max_m=ok(float(self.drift_max[i].max())) if braced else None,
                rank_B_min=int(self.rank_min[i]) if braced else None,
                diverged_s=float(self.diverged_s[i]) if diverged else None,
                diverged_cause=self.diverged_cause[i],
                steps=int(steps), timestep_s=h, wall_time_s=None,
                model_sha256=arm.xml_sha256, trajectory_reachable=reachable, braces=braces,
                scenario=case.to_dict(), versions=versions(),
            ))
        return out
