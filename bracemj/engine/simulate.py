"""One run: the closed loop stepped to the end by the run driver (:func:`bracemj.engine.driver.run`)
with three probes: :class:`StepRows` copies each step's results into the block's buffers,
:class:`SummaryProbe` reduces each block into the summary (exact energy, every step) and
:class:`SeriesProbe` keeps every ``record_every``-th step, so memory is bounded by the recorded
samples."""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bracemj.atomic import atomic_path, atomic_write_bytes
from bracemj.core import compat
from bracemj.core.case import SETTLE_TIME_S, Case, paper_case
from bracemj.core.model import Arm, build_model, check_arm
from bracemj.engine import driver
from bracemj.engine.block import BlockRecord, words
from bracemj.engine.driver import BLOCK_STEPS
from bracemj.engine.identify import identified
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.summary import RunningSummary, RunSummary, motor_constants, tangential_drift
from bracemj.errors import ContactLostWarning, SimulationDiverged
from bracemj.law.controller import Command, eq1_normal_force

#: Largest time step [s] without a warning: half of the contact's time constant (MuJoCo's
#: default solref 0.02 s, which MuJoCo needs to be at least twice the step). The motors' L/R
#: (0.17 s) does not limit it: the winding current is integrated exactly.
STABLE_STEP_S = 0.01
#: Share of physical memory a run's recording may take; a longer one is refused up front.
MAX_RECORDING_SHARE = 0.5


@dataclasses.dataclass(frozen=True)
class Result:
    """What one run produced.

    Attributes:
        case: The inputs.
        summary: The figures, also written to ``summary.json``.
        series: Time series, name -> array, first axis time (every ``record_every``-th step):
            ``t_s``, ``q_rad``, ``qdot_rad_per_s``, ``current_A``, ``voltage_V``,
            ``torque_Nm`` (commanded), ``power_W``, ``energy_J`` (cumulative per motor),
            ``hand_m``, ``target_m``, ``hand_error_m``, ``brace_m`` (n, p, 3),
            ``normal_force_N`` (MuJoCo, (n, p)), ``tangential_force_N`` (MuJoCo, (n, p, 2)),
            ``normal_force_eq1_N`` (Eq. 1 from the applied torque, (n, p)), ``rank_B``.
    """

    case: Case
    summary: RunSummary
    series: dict[str, np.ndarray]

    def save(self, out_dir: str | os.PathLike[str]) -> Path:
        """Write ``timeseries.npz`` and then ``summary.json`` into ``out_dir``, each atomically."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "timeseries.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **self.series)
        # The summary goes last: its presence means the run's outputs are complete.
        text = json.dumps(self.summary.to_dict(), indent=2) + "\n"
        atomic_write_bytes(out / "summary.json", text.encode())
        return out


class StepRows:
    """Probe: each step's results copied into the block's buffers (one structured copy of the
    loop's :attr:`~bracemj.engine.loop.ClosedLoop.record` row, and MuJoCo's current, sensors and
    applied generalized force after the step: ``qfrc_actuator`` plus the joint-side constraint
    rows', :func:`bracemj.core.compat.joint_side_force`).

    ``rec`` and ``extra`` name views of the buffers in the controller's shapes (a run axis of
    1); ``rec`` is the block of :meth:`bracemj.engine.summary.RunningSummary.reduce` (row 0 of
    ``cur`` the current before the block).
    """

    def __init__(self, loop: ClosedLoop, *, block: int) -> None:
        m, d = loop.arm.model, loop.data
        nu, p = m.nu, loop.controller.p
        z = np.zeros
        self.rows = rows = np.zeros(block, dtype=loop.record.dtype)
        self.rec = {"volt": rows["voltage"][:, None], "cur": z((block + 1, 1, nu)), "qvel": rows["qvel"][:, None],
                    "err": rows["err"][:, None], "found": z((block, 1, p)), "normal": z((block, 1, p)),
                    "drift": z((block, 1, p)), "rank": rows["rank"][:, None]}
        self.extra = {"q": rows["q"][:, None], "tau": rows["torque"][:, None], "sites": rows["sites"][:, None],
                      "target": rows["target"][:, None], "sens": z((block, m.nsensordata)), "a": rows["a"][:, None],
                      "B": rows["B"][:, None], "A": rows["A"][:, None], "applied": z((block, nu))}
        self.rec["cur"][0, 0] = d.act
        self._row, self._data, self._braced = loop.record[0], d, p > 0
        self._model, self._joint_side = m, compat.has_joint_side_rows(m)
        self._q_j = np.zeros(m.nv)
        self._cur, self._sens, self._applied = self.rec["cur"], self.extra["sens"], self.extra["applied"]
        self._i = 0
        self._carry = 0   # steps of the last block: its current after them is the next block's row 0
        #: The same buffers for a compiled block of steps (:mod:`bracemj.engine.block`).
        self.block_record = BlockRecord(words(loop.record)[0], words(rows), self._cur[:, 0], self._sens, self._applied)

    def begin(self) -> int:
        """The buffers' row of the next step (at a block's first step, the current carried into row 0)."""
        if self._i == 0 and self._carry:
            self._cur[0] = self._cur[self._carry]
        return self._i

    def took(self, steps: int) -> None:
        """``steps`` more steps recorded (from the row :meth:`begin` gave)."""
        self._i += steps

    def after_step(self, k: int) -> None:
        i, d = self.begin(), self._data
        self.rows[i] = self._row
        self._cur[i + 1] = d.act
        if self._braced:
            self._sens[i] = d.sensordata
            self._applied[i] = d.qfrc_actuator
            if self._joint_side:   # Eq. 1's applied torque: the motors' and the joint-side rows' (compat)
                self._applied[i] += compat.joint_side_force(self._model, d, self._q_j)
        self.took(1)

    def after_block(self, k0: int, count: int) -> None:
        self._i, self._carry = 0, count


class Eq1Residuals:
    r"""The residual of Eq. 1's normal forces against MuJoCo's after the settling time
    (:data:`~bracemj.core.case.SETTLE_TIME_S`), per brace: its maximum and RMS [N]; and, where
    the joints have dry friction, the band of normal force their stiction leaves undetermined.

    With the joint friction torques Q_k anywhere in [-F_k, F_k] (a sticking joint), Eq. 1,
    A f = a - B(tau + Q), puts brace i's force within f_i(Q = 0) -+ w_i,

    .. math::
        w_i = \max_{|Q_k| \le F_k} |(A^{-1} B Q)_i| = \sum_k |(A^{-1} B)_{ik}|\,F_k,

    and f_i(Q = 0) is f_nd where the law holds (its friction model is zero at rest).
    ``friction_band_N`` = [f_nd - max_t w_i, f_nd + max_t w_i] over the steps after 3 s.

    Args:
        p: Braces.
        frictionloss_Nm: F_k per joint, (nv,) [N m] (None or all zero: no band).
    """

    def __init__(self, p: int, *, frictionloss_Nm: np.ndarray | None = None) -> None:
        self.max_N = np.zeros(p)
        self._sq = np.zeros(p)
        self._n = 0
        dry = frictionloss_Nm is not None and bool(np.any(np.asarray(frictionloss_Nm) > 0.0))
        self._friction = np.asarray(frictionloss_Nm, dtype=float) if dry else None
        self.band_halfwidth_N = np.zeros(p)

    def add(self, *, t_s: np.ndarray, h: float, eq1_N: np.ndarray, mujoco_N: np.ndarray,
            b: np.ndarray | None = None, big_a: np.ndarray | None = None) -> None:
        """Steps at times ``t_s`` (count,) [s]: Eq. 1's forces and MuJoCo's, each (count, p) [N];
        with joint friction, their B (count, p, nv) [1/(kg m)] and A (count, p, p) [1/kg]."""
        late = t_s >= SETTLE_TIME_S - 0.5 * h
        r = eq1_N[late] - mujoco_N[late]
        if r.size:
            self.max_N = np.maximum(self.max_N, np.abs(r).max(axis=0))
            self._sq += (r * r).sum(axis=0)
            self._n += r.shape[0]
        if self._friction is not None and r.size:
            a_inv_b = np.linalg.solve(big_a[late], b[late])          # (late, p, nv)
            w = np.abs(a_inv_b) @ self._friction                     # (late, p)
            self.band_halfwidth_N = np.maximum(self.band_halfwidth_N, w.max(axis=0))

    def write(self, summary: RunSummary) -> None:
        """The figures into ``summary`` and its braces (nothing before the settling time)."""
        if not self._n:
            return
        rms = np.sqrt(self._sq / self._n)
        for j, b in enumerate(summary.braces):
            b.eq1_residual_max_N, b.eq1_residual_rms_N = float(self.max_N[j]), float(rms[j])
            if self._friction is not None:
                w = float(self.band_halfwidth_N[j])
                b.friction_band_N = [b.force_N - w, b.force_N + w]
        summary.eq1_residual_max_N = float(self.max_N.max())
        summary.eq1_residual_rms_N = float(np.sqrt(self._sq.sum() / (self._n * len(rms))))


class SummaryProbe:
    """Probe: each block of :class:`StepRows` reduced into the run's summary (exact energy, every
    step), Eq. 1's forces from the applied torque and their residual.

    After a block, ``energy_J`` (count, nu) holds each step's motor energy [J], ``normal_N``
    (count, p) MuJoCo's normal forces, ``eq1_N`` (count, p) Eq. 1's and ``tangential_N``
    (count, p, 2) MuJoCo's tangential forces [N], for the series.

    Raises (from ``after_block``):
        SimulationDiverged: The state became non-finite.
    """

    def __init__(self, rows: StepRows, *, loop: ClosedLoop) -> None:
        case, arm = loop.case, loop.arm
        braces = arm.braces if case.braced else ()
        self.rows, self.h = rows, case.timestep_s
        self.p = p = len(braces)
        self.running = RunningSummary(n=1, nu=arm.model.nu, p=p, h=self.h,
                                      surfaces=[[b.surface for b in case.active_braces]])
        self.residuals = Eq1Residuals(p, frictionloss_Nm=arm.model.dof_frictionloss)
        self._motor = motor_constants([arm])
        self._contact = [b.contact for b in braces]
        self._targets = np.asarray([b.target_m for b in case.active_braces]).reshape(p, 3)
        self._normals = np.asarray([b.surface.normal_at(np.asarray(b.target_m)) for b in case.active_braces]
                                   ).reshape(p, 3)

    def after_block(self, k0: int, count: int) -> None:
        rec, x, contact = self.rows.rec, self.rows.extra, self._contact
        sens = x["sens"][:count]
        self.tangential_N = np.zeros((count, len(contact), 2))
        for j, sl in enumerate(contact):
            rec["found"][:count, 0, j] = sens[:, sl.start]
            rec["normal"][:count, 0, j] = sens[:, sl.start + 1]
            self.tangential_N[:, j] = sens[:, sl.start + 2: sl.start + 4]
        if contact:
            brace = x["sites"][:count, 0, 1:1 + len(contact)]
            tangential_drift(brace[:, None], target_m=self._targets[None], normal=self._normals[None],
                             out=rec["drift"][:count])
            rec["brace"] = brace[:, None]
        e, normal = self.running.reduce(rec, k0=k0, count=count, motor=self._motor)
        self.energy_J, self.normal_N = e[:, 0], normal[:, 0]
        self.eq1_N = np.zeros((count, len(contact)))
        if self.p:
            # The block's steps as the runs of one Command: Eq. 1 for all of them in one call.
            steps = Command(x["tau"][:count, 0], rec["volt"][:count, 0], x["B"][:count, 0], x["a"][:count, 0],
                            x["A"][:count, 0], rec["rank"][:count, 0], x["target"][:count, 0], rec["err"][:count, 0])
            self.eq1_N = eq1_normal_force(steps, applied_torque_Nm=x["applied"][:count])
            self.residuals.add(t_s=(k0 + np.arange(count)) * self.h, h=self.h, eq1_N=self.eq1_N,
                               mujoco_N=self.normal_N, b=steps.B, big_a=steps.A)
        if self.running.count:
            t_bad = float(self.running.diverged_s[0])
            raise SimulationDiverged(f"simulation diverged at t = {t_bad:.3f} s: non-finite state",
                                     time_s=t_bad, cause="non-finite state")

    def summary(self, *, case: Case, arm: Arm, steps: int, wall_time_s: float) -> RunSummary:
        """The run's :class:`~bracemj.engine.summary.RunSummary` after ``steps`` steps."""
        (summary,) = self.running.summaries([case], [arm], steps=steps)
        summary.wall_time_s = wall_time_s
        if self.p:
            self.residuals.write(summary)
        return summary


class SeriesProbe:
    """Probe: every ``record_every``-th step of each block kept as :class:`Result`'s series
    (memory bounded by the kept samples)."""

    def __init__(self, rows: StepRows, summary: SummaryProbe, *, record_every: int) -> None:
        self.rows, self.summary_probe, self.record_every = rows, summary, record_every
        self.kept: dict[str, list[np.ndarray]] = {}
        self._energy_total = np.zeros(rows.rec["cur"].shape[2])

    def after_block(self, k0: int, count: int) -> None:
        rec, x, s = self.rows.rec, self.rows.extra, self.summary_probe
        energy = self._energy_total + np.cumsum(s.energy_J, axis=0)
        self._energy_total = energy[-1].copy()
        sites, volt, cur = x["sites"][:count, 0], rec["volt"][:count, 0], rec["cur"][1:count + 1, 0]
        keep = (k0 + np.arange(count)) % self.record_every == 0
        samples = {
            "t_s": (k0 + np.arange(count)) * s.h, "q_rad": x["q"][:count, 0], "qdot_rad_per_s": rec["qvel"][:count, 0],
            "current_A": cur, "voltage_V": volt, "torque_Nm": x["tau"][:count, 0], "power_W": volt * cur,
            "energy_J": energy, "hand_m": sites[:, 0], "target_m": x["target"][:count, 0],
            "hand_error_m": rec["err"][:count, 0], "brace_m": sites[:, 1:1 + s.p], "normal_force_N": s.normal_N,
            "tangential_force_N": s.tangential_N, "normal_force_eq1_N": s.eq1_N, "rank_B": rec["rank"][:count, 0],
        }
        for name, v in samples.items():
            self.kept.setdefault(name, []).append(np.array(v[keep]))

    def series(self) -> dict[str, np.ndarray]:
        """The kept samples, name -> array (first axis time)."""
        return {name: np.concatenate(parts) for name, parts in self.kept.items()}


def _physical_memory_bytes() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _check_before_run(case: Case, arm: Arm, *, record_every: int) -> None:
    """Refuse, before any step, an arm with too few joints for its tasks
    (:func:`~bracemj.core.model.check_task_rows`), a circle wholly out of reach or a recording
    that cannot fit; warn about a time step above :data:`STABLE_STEP_S`."""
    from bracemj.core.model import check_task_rows
    from bracemj.errors import CaseError, StepSizeWarning
    from bracemj.law.build import reachable_fraction

    check_task_rows(case, arm)
    if reachable_fraction(case, arm) == 0.0:
        t = case.trajectory
        raise CaseError(f"case {case.name!r}: no point of the hand's circle (centre {list(t.center_m)} m, "
                        f"radius {t.radius_m:g} m) is within reach of the links beyond the last brace")
    p, nv = len(case.active_braces), arm.model.nv
    per_sample = 8 * (9 + 7 * nv + 7 * p + 2 * p)  # float64s of the recorded series per kept step
    samples = -(-case.steps // record_every)
    need, have = samples * per_sample, _physical_memory_bytes()
    if need > MAX_RECORDING_SHARE * have:
        raise CaseError(f"the recording would take {need / 2**30:.3g} GiB ({samples} samples), more than "
                        f"{MAX_RECORDING_SHARE:.0%} of this machine's {have / 2**30:.3g} GiB: raise --record-every "
                        f"to at least {-(-samples * record_every * per_sample // int(MAX_RECORDING_SHARE * have))}")
    if case.timestep_s > STABLE_STEP_S:
        warnings.warn(f"time step {case.timestep_s:g} s is above the stable step {STABLE_STEP_S:g} s (half the "
                      "contact's 0.02 s time constant); results may be inaccurate or diverge", StepSizeWarning,
                      stacklevel=3)


class _Progress:
    """Probe: ``report(share)`` after each block, the share of the run's steps it held."""

    def __init__(self, report: Callable[[float], None], *, steps: int) -> None:
        self.report, self.steps = report, steps

    def after_block(self, k0: int, count: int) -> None:
        self.report(count / self.steps)


def simulate(case: Case | None = None, *, record_every: int = 1, arm: Arm | None = None,
             progress: Callable[[float], None] | None = None) -> Result:
    """Run one case to its end.

    With ``case.robust`` the run starts with the identification phase
    (:func:`bracemj.engine.identify.identify` on the free arm, the plant's sensors only): the
    braced run's controller then has the ``[model]`` found (``Result.case.model``), its wall time
    is added to the summary's and its duration, fit and residual are in the summary's
    ``scenario["identification"]``; the energy and every other figure are the braced run's alone.

    Args:
        case: What to run (default: the paper's Sec. 4.1 braced case).
        record_every: Keep every k-th step in ``Result.series`` (the summary uses every step).
        arm: A model already built for this case (checked: a model of another case is refused).
        progress: Called after each block of steps with the share of the run done in it (the
            run-equivalents of :data:`bracemj.engine.batch.ProgressFn`).

    Returns:
        The :class:`Result`.

    Raises:
        SimulationDiverged: MuJoCo raised a warning or the state became non-finite.
        ControllabilityLost: rank(B) fell below p.
        ModelError: ``arm`` was not built for ``case``.
    """
    from bracemj.errors import CaseError

    case = paper_case() if case is None else case
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise CaseError(f"record_every must be a whole number >= 1, got {record_every!r}")
    if arm is None:
        arm = build_model(case)
    else:
        check_arm(arm, case)
    _check_before_run(case, arm, record_every=record_every)   # (the identification changes no kinematics)
    case, found = identified(case)   # robust = true: the identification phase first (the plant's sensors)
    if found is not None:
        arm = build_model(case)
    loop = ClosedLoop(arm, case)
    rows = StepRows(loop, block=min(BLOCK_STEPS, case.steps))
    summary_probe = SummaryProbe(rows, loop=loop)
    series = SeriesProbe(rows, summary_probe, record_every=record_every)
    probes = (rows, summary_probe, series) + (() if progress is None else (_Progress(progress, steps=case.steps),))
    wall = driver.run(loop, case.steps, probes=probes, block_steps=BLOCK_STEPS)
    summary = summary_probe.summary(case=case, arm=arm, steps=case.steps, wall_time_s=wall)
    if found is not None:
        found.add_to(summary)
    if summary.contact_lost_s:
        warnings.warn(f"brace contact lost for {summary.contact_lost_s:.3f} s of the braced run "
                      f"(first at t = {summary.contact_lost_first_s:.3f} s)", ContactLostWarning, stacklevel=2)
    return Result(case=case, summary=summary, series=series.series())
