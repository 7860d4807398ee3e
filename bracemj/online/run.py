"""Optimizing the bracing position while the arm runs (the paper's future work).

``bracemj simulate --brace-optimizer lookahead|extremum [--load-schedule "0:0,40:1.2"]``.
The plant is the closed loop of :mod:`bracemj.engine.loop` on its own copy of the model; the hand
load changes at the schedule's times in that copy (:mod:`bracemj.online.load_schedule`) without
telling the controller. Every control tick (10 steps) the optimizer
(:mod:`bracemj.online.optimizers`) may propose a new target for one brace; the brace then moves
there (:mod:`bracemj.online.moves`): the move's controller is built once and each tick's target,
f_nd and gains are written into it in place. The run is :func:`bracemj.engine.driver.run` with
four probes: the load switches, the recorder and running summary, the brace mover (optimizer and
moves) and the load estimator. The load is estimated from the torque residual (:mod:`bracemj.online.load_estimate`) in
windows of :attr:`OnlineSettings.estimate_window_s`.

The run's figures are the single run's (:class:`~bracemj.engine.summary.RunSummary`, reduced by the
same :class:`~bracemj.engine.summary.RunningSummary`, with the drift measured from the brace's current
target and no Eq. 1 residual) plus ``brace_optimizer`` in ``summary.json`` and the details in
``online.json``: every move (its time, way, hand error, contact lost, normal forces), every
decision (with the look-ahead's candidates, their energies and why any failed) and every load
estimate.

Real time: a decision is applied at the simulated time at which it was asked for; on a real
arm it would be applied ``wall_s`` of that decision later (``online.json`` lists them), and
``realtime_ratio`` = the optimizer's wall time / simulated time says whether it keeps up.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from bracemj.atomic import atomic_path, atomic_write_bytes
from bracemj.core import compat
from bracemj.core.case import Case
from bracemj.core.model import build_model
from bracemj.engine import driver
from bracemj.engine.identify import identified
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import Eq1Residuals
from bracemj.engine.summary import RunningSummary, RunSummary, motor_constants, tangential_drift
from bracemj.errors import CaseError, SimulationDiverged
from bracemj.law.build import make_controller
from bracemj.law.controller import eq1_normal_force
from bracemj.online.load_estimate import MEASURED_SPAN_S, LoadEstimator
from bracemj.online.load_schedule import HAND_LOAD_BODY, LoadSchedule, set_hand_load
from bracemj.online.moves import Move, MovePlan, Rebrace, brace_targets, tangent_in_plane
from bracemj.online.optimizers import (
    ExtremumSeeker,
    ExtremumSettings,
    Lookahead,
    LookaheadSettings,
    Measurements,
    Optimizer,
)

#: The optimizers ``--brace-optimizer`` selects.
METHODS = ("lookahead", "extremum")


@dataclasses.dataclass(frozen=True)
class OnlineSettings:
    """How an online run decides and moves.

    Attributes:
        brace: Index of the brace the optimizer moves.
        estimate_window_s: Length of one load-estimate window [s].
        sample_every_steps: Torque-residual samples are taken every this many steps.
        tick_steps: Control tick (optimizer, move updates, energy bookkeeping) in steps.
        move: How the brace moves.
        lookahead: The look-ahead's settings.
        extremum: The extremum seeker's settings.
        reseat_drift_m: With an optimizer, a brace whose site has crept this far from its
            target along the surface is moved back to it [m]; None (default): never, as in the
            paper's fixed-brace runs. MuJoCo's soft friction lets a sticking brace creep until
            the tangential task alone holds the arm's tangential load (on the paper's arm at
            1.2 kg, 0.047 m beyond the target in 75 s); the offline sweep creeps the same way.
    """

    brace: int = 0
    estimate_window_s: float = 0.25
    sample_every_steps: int = 10
    tick_steps: int = 10
    move: MovePlan = dataclasses.field(default_factory=MovePlan)
    lookahead: LookaheadSettings = dataclasses.field(default_factory=LookaheadSettings)
    extremum: ExtremumSettings = dataclasses.field(default_factory=ExtremumSettings)
    reseat_drift_m: float | None = None


@dataclasses.dataclass
class OnlineResult:
    """What an online run produced.

    Attributes:
        case: The inputs (its ``load_kg`` is the load before the schedule's first switch).
        summary: The run's figures.
        series: Time series as :class:`bracemj.engine.simulate.Result`'s, plus ``brace_target_m``
            (T, p, 3), ``brace_force_N`` (T, p) commanded f_nd, ``load_kg`` (T,) true load and
            ``moving`` (T,) whether a move runs.
        brace_optimizer: The ``summary.json`` entry.
        report: ``online.json``: moves, decisions, estimates, wall times.
    """

    case: Case
    summary: RunSummary
    series: dict[str, np.ndarray]
    brace_optimizer: dict[str, Any]
    report: dict[str, Any]

    def summary_dict(self) -> dict[str, Any]:
        """``summary.json``: the run's summary plus ``brace_optimizer``."""
        out = self.summary.to_dict()
        out["brace_optimizer"] = self.brace_optimizer
        return out

    def save(self, out_dir: str | Path) -> Path:
        """Write ``timeseries.npz``, ``online.json`` and then ``summary.json``, each atomically."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "timeseries.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **self.series)
        atomic_write_bytes(out / "online.json", (json.dumps(self.report, indent=1) + "\n").encode())
        atomic_write_bytes(out / "summary.json", (json.dumps(self.summary_dict(), indent=2) + "\n").encode())
        return out


def make_optimizer(method: str, *, case: Case, arm, settings: OnlineSettings) -> Optimizer:
    """The optimizer named ``method`` (one of :data:`METHODS`) for the plant's case and arm.

    Raises:
        CaseError: Unknown method, or the case has no such brace.
    """
    check_method(method)
    check_brace(case, settings.brace)
    direction = tangent_in_plane(make_controller([case], [arm]), brace=settings.brace,
                                 at_m=case.braces[settings.brace].target_m)
    if method == "lookahead":
        return Lookahead(case=case, arm=arm, brace=settings.brace, plan=settings.move, direction=direction,
                         settings=settings.lookahead)
    return ExtremumSeeker(case=case, arm=arm, brace=settings.brace, direction=direction,
                          period_s=case.trajectory.period_s, settings=settings.extremum)


def check_method(method: str) -> None:
    """Raise CaseError unless ``method`` is one of :data:`METHODS`."""
    if method not in METHODS:
        raise CaseError(f"--brace-optimizer must be one of {', '.join(METHODS)}, got {method!r}")


def check_brace(case: Case, brace: int) -> None:
    """Raise CaseError unless the case is braced and has brace ``brace``."""
    if not case.braced or not case.braces:
        raise CaseError("--brace-optimizer needs a braced case (not --free, and at least one [[brace]])")
    if not 0 <= brace < len(case.braces):
        raise CaseError(f"brace index {brace} out of range: the case has {len(case.braces)} braces")


@dataclasses.dataclass
class _MoveLog:
    """Figures of one move while it runs."""

    move: Move
    reason: str
    err_max: float = 0.0
    err_sq: float = 0.0
    steps: int = 0
    lost_steps: int = 0
    fn_min: float = np.inf
    fn_max: float = 0.0

    def add(self, *, err: float, found: float, normal: float) -> None:
        """One step of the move: hand error [m], contact found [-] and normal force [N]."""
        self.err_max = max(self.err_max, err)
        self.err_sq += err * err
        self.steps += 1
        if found > 0:
            self.fn_min, self.fn_max = min(self.fn_min, normal), max(self.fn_max, normal)
        else:
            self.lost_steps += 1

    def to_dict(self, *, h: float, end_pos_m: np.ndarray) -> dict[str, Any]:
        mv = self.move
        return {"reason": self.reason, "t_start_s": mv.t0_s, "t_end_s": mv.end_s,
                "from_m": [float(x) for x in mv.start_m], "to_m": [float(x) for x in mv.end_m],
                "distance_m": mv.distance_m, "site_at_end_m": end_pos_m.tolist(),
                "hand_error_max_m": self.err_max,
                "hand_error_rms_m": float(np.sqrt(self.err_sq / max(self.steps, 1))),
                "contact_lost_s": self.lost_steps * h,
                "normal_force_min_N": None if not np.isfinite(self.fn_min) else self.fn_min,
                "normal_force_max_N": self.fn_max}


class _LoadSwitches:
    """Probe: the plant's hand load set at the schedule's times (the controller is not told).

    Attributes:
        load_kg: The load now [kg].
    """

    def __init__(self, model: mujoco.MjModel, *, schedule: LoadSchedule | None, load_kg: float, h: float) -> None:
        self._model, self._h = model, h
        self._scratch = mujoco.MjData(model)
        self._switches = [] if schedule is None else list(zip(schedule.times_s, schedule.loads_kg, strict=True))
        self.load_kg = load_kg
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND_LOAD_BODY) >= 0:
            set_hand_load(model, load_kg, scratch=self._scratch)

    def before_step(self, k: int) -> None:
        t, switches = k * self._h, self._switches
        while switches and t >= switches[0][0] - 0.5 * self._h:
            self.load_kg = switches.pop(0)[1]
            set_hand_load(self._model, self.load_kg, scratch=self._scratch)


class _Estimates:
    """Probe: torque-residual samples into the load estimator, one estimate per window.

    Attributes:
        estimator: The :class:`~bracemj.online.load_estimate.LoadEstimator`.
        wall_s: Wall time spent in it [s].
    """

    def __init__(self, loop: ClosedLoop, *, settings: OnlineSettings) -> None:
        m, case = loop.arm.model, loop.case
        bodies = [int(m.site_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, b.site)])
                  for b in case.active_braces]
        self.estimator = LoadEstimator(loop.arm.controller_arm, brace_bodies=bodies)   # the model, not the plant
        self.wall_s = 0.0
        self._loop, self._h = loop, case.timestep_s
        self._every = settings.sample_every_steps
        self._window = max(1, round(settings.estimate_window_s / self._h))

    def after_step(self, k: int) -> None:
        if self._loop.measured is not None:
            self._after_measured_step(k)
        elif k % self._every == 0:
            w0 = time.perf_counter()
            st, d = self._loop.last_state, self._loop.data
            self.estimator.add(qpos=st.qpos[0], qvel=st.qvel[0], qvel_next=d.qvel, current_next_A=d.act,
                               timestep_s=self._h)
            self.wall_s += time.perf_counter() - w0
        if (k + 1) % self._window == 0:
            self.estimator.close_window((k + 1) * self._h)

    def _after_measured_step(self, k: int) -> None:
        """A robot that is not its model: samples from consecutive control periods' readings only
        (the controller-side MjData, :class:`~bracemj.engine.measured.MeasuredSide`)."""
        side = self._loop.measured
        if k % side.steps_per_period:
            return
        if not hasattr(self, "_readings"):
            self._readings = collections.deque(maxlen=max(1, round(MEASURED_SPAN_S / side.chain.period_s)) + 1)
        self._readings.append((side.data.qpos.copy(), side.data.qvel.copy(), side.measurement.current_A.copy()))
        if len(self._readings) == self._readings.maxlen and (k // side.steps_per_period) % self._every == 0:
            w0 = time.perf_counter()
            (qpos, qvel, _), (_, qvel_next, current) = self._readings[0], self._readings[-1]
            self.estimator.add(qpos=qpos, qvel=qvel, qvel_next=qvel_next, current_next_A=current,
                               timestep_s=(self._readings.maxlen - 1) * side.chain.period_s)
            self.wall_s += time.perf_counter() - w0


class _BraceMover:
    """Probe: every control tick, the optimizer's proposal (or a reseat) becomes a move, and a
    running move's setting is written into the loop's controller (:class:`~bracemj.online.moves.Rebrace`).

    Attributes:
        targets_m: Every brace's current target, (1, p, 3) [m].
        force_N: The commanded f_nd, (1, p) [N].
        move: The running move's log (None: no move runs).
        moves: The finished moves (``online.json``'s entries).
    """

    def __init__(self, loop: ClosedLoop, *, optimizer: Optimizer | None, settings: OnlineSettings,
                 rows: _OnlineRows, estimates: _Estimates) -> None:
        case, m = loop.case, loop.arm.model
        self._loop, self._optimizer, self._settings = loop, optimizer, settings
        self._rows, self._estimates = rows, estimates
        self._h, self._tick = case.timestep_s, settings.tick_steps
        moved = case.active_braces[settings.brace] if 0 <= settings.brace < len(case.active_braces) else None
        self._site = -1 if moved is None else mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, moved.site)
        base = loop.controller
        self.targets_m = brace_targets(base).copy() if rows.p else np.zeros((1, 0, 3))
        self.force_N = base.force_N.copy()
        self.move: _MoveLog | None = None
        self.moves: list[dict] = []
        self._rebrace: Rebrace | None = None
        self._moved_s: float | None = None

    def before_step(self, k: int) -> None:
        if k % self._tick:
            return
        t = k * self._h
        if self.move is None and self._optimizer is not None:
            self.move = self._proposal(t)
        if self.move is not None:
            self._advance(t)

    def after_step(self, k: int) -> None:
        if self.move is not None:
            rows, i, j = self._rows, k % self._tick, self._settings.brace
            self.move.add(err=float(rows.err[i, 0]), found=float(rows.found[i, 0, j]),
                          normal=float(rows.normal[i, 0, j]))

    def _proposal(self, t: float) -> _MoveLog | None:
        """The optimizer's new target, or a reseat of a crept brace, as a move from the site's place."""
        settings, j = self._settings, self._settings.brace
        # What the look-ahead clones: the controller's model at the readings (its own data), else the plant.
        d = self._loop.data if self._loop.measured is None else self._loop.measured.data
        pos = d.site_xpos[self._site].copy()
        target = self._optimizer.propose(Measurements(
            time_s=t, data=d, brace_pos_m=pos, targets_m=self.targets_m[0], energy_J=self._rows.energy_total_J,
            estimates=self._estimates.estimator.estimates, moved_s=self._moved_s))
        reason = "optimizer"
        if target is None and settings.reseat_drift_m is not None and \
                self._rows.drift_now(pos, self.targets_m[0, j], self._rows.normals[j]) > settings.reseat_drift_m:
            target, reason = self.targets_m[0, j].copy(), "reseat"
        if target is None:
            return None
        brace = self._loop.case.braces[j]
        return _MoveLog(Move(index=j, brace=brace, start_m=tuple(brace.surface.project(pos)), end_m=tuple(target),
                             t0_s=t, plan=settings.move), reason=reason)

    def _advance(self, t: float) -> None:
        """The running move's setting at ``t`` into the controller; its log closed once it is done."""
        if self._rebrace is None:
            self._rebrace = Rebrace(self._loop.controller, move=self.move.move)
            self._loop.controller = self._rebrace.controller
        setting = self.move.move.at(t)
        self._rebrace.apply(setting)
        self.targets_m[0, self._settings.brace] = setting.target_m
        self.force_N = self._rebrace.controller.force_N.copy()
        if setting.phase == "done":
            self.moves.append(self.move.to_dict(h=self._h, end_pos_m=self._loop.data.site_xpos[self._site]))
            self.move, self._rebrace, self._moved_s = None, None, t

    def unfinished(self) -> list[dict]:
        """The finished moves and, marked ``unfinished``, the one still running."""
        if self.move is None:
            return self.moves
        last = self.move.to_dict(h=self._h, end_pos_m=self._loop.data.site_xpos[self._site])
        return [*self.moves, {**last, "unfinished": True}]


def run_online(case: Case, *, optimizer: Optimizer | str | None = None, schedule: LoadSchedule | None = None,
               settings: OnlineSettings = OnlineSettings(), record_every: int = 1) -> OnlineResult:
    """Run ``case`` with the brace placed by ``optimizer`` while the load follows ``schedule``.

    Args:
        case: What runs; the brace starts at its target.
        optimizer: A name of :data:`METHODS`, an :class:`~bracemj.online.optimizers.Optimizer`
            built for this case (e.g. :class:`~bracemj.online.optimizers.Planned`), or None (the
            brace stays).
        schedule: Load changes (None: the case's load throughout).
        settings: How it decides and moves.
        record_every: Keep every k-th step in the series.

    Raises:
        CaseError: Bad input (unknown method, no brace, bad ``record_every``).
        SimulationDiverged: The plant diverged.
    """
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise CaseError(f"record_every must be a whole number >= 1, got {record_every!r}")
    if isinstance(optimizer, str):
        check_method(optimizer)
    if optimizer is not None:
        check_brace(case, settings.brace)
    case, found = identified(case)   # robust = true: the identification phase first
    model_case = schedule.model_case(case) if schedule is not None else case
    built = build_model(model_case)
    if built.internal is not None:   # the controller's model knows the case's load, not the schedule's
        set_hand_load(built.internal.model, case.load_kg)
    arm = dataclasses.replace(built, model=copy.copy(built.model))   # the plant's own model: loads change in it
    loads = _LoadSwitches(arm.model, schedule=schedule, load_kg=case.load_kg, h=case.timestep_s)
    if isinstance(optimizer, str):
        optimizer = make_optimizer(optimizer, case=case, arm=arm, settings=settings)
    loop = ClosedLoop(arm, model_case)
    rows = _OnlineRows(loop, case=case, tick=settings.tick_steps, record_every=record_every, loads=loads)
    estimates = _Estimates(loop, settings=settings)
    mover = _BraceMover(loop, optimizer=optimizer, settings=settings, rows=rows, estimates=estimates)
    rows.mover = mover
    wall = driver.run(loop, case.steps, probes=(loads, rows, mover, estimates), block_steps=settings.tick_steps)
    (summary,) = rows.running.summaries([case], [arm], steps=case.steps)
    summary.wall_time_s = wall
    if found is not None:
        found.add_to(summary)
    rows.residuals.write(summary)
    opt_wall = (optimizer.wall_s if optimizer is not None else 0.0) + \
        (estimates.wall_s if isinstance(optimizer, Lookahead) else 0.0)
    method = "fixed" if optimizer is None else optimizer.method
    brace_optimizer = {
        "method": method,
        "final_brace_target_m": mover.targets_m[0].tolist(),
        "energy_per_period_J": rows.complete_periods_J(),
        "load_estimate_kg": [e for _, e in estimates.estimator.estimates],
        "optimizer_wall_s": opt_wall,
        "realtime_ratio": opt_wall / case.duration_s,
    }
    report = {
        "method": method,
        "schedule": None if schedule is None else {"times_s": list(schedule.times_s),
                                                   "loads_kg": list(schedule.loads_kg)},
        "moves": mover.unfinished(),
        "decisions": [] if optimizer is None else optimizer.decisions,
        "load_estimates": [{"t_s": t_e, "load_kg": e} for t_e, e in estimates.estimator.estimates],
        "failed_candidates": getattr(optimizer, "failed_candidates", 0),
        "failed_candidate_reasons": dict(getattr(optimizer, "failure_reasons", {})),
        "optimizer_wall_s": opt_wall,
        "decision_wall_s": 0.0 if optimizer is None else optimizer.wall_s,
        "estimator_wall_s": estimates.wall_s,
        "plant_wall_s": wall - opt_wall,
        "move_plan": dataclasses.asdict(settings.move),
    }
    return OnlineResult(case=case, summary=summary, series=rows.series(), brace_optimizer=brace_optimizer,
                        report=report)


class _OnlineRows:
    """Probe: each step's results in the tick's buffers; each tick folded into the running
    summary, the per-period energy and the series.

    Attributes:
        running: The :class:`~bracemj.engine.summary.RunningSummary`.
        residuals: The Eq. 1 residual after the settling time (as ``simulate``'s).
        energy_total_J: Motor input energy through the last tick [J].
        normals: The braces' surface normals at their case targets, (p, 3) [-].
        mover: The :class:`_BraceMover` whose targets, f_nd and move state are recorded.
    """

    def __init__(self, loop: ClosedLoop, *, case: Case, tick: int, record_every: int, loads: _LoadSwitches) -> None:
        arm = loop.arm
        nu = arm.model.nu
        self.p = p = len(case.active_braces)
        self._loop, self._tick, self._record_every, self._loads = loop, tick, record_every, loads
        self._h = h = case.timestep_s
        self.running = RunningSummary(n=1, nu=nu, p=p, h=h, surfaces=[[b.surface for b in case.active_braces]])
        self.residuals = Eq1Residuals(p)
        self._motor = motor_constants([arm])
        self._contact = [b.contact for b in arm.braces] if p else []
        self.normals = np.asarray([b.surface.normal_at(np.asarray(b.target_m)) for b in case.active_braces]
                                  ).reshape(p, 3)
        self._period_steps = case.trajectory.period_s / h
        self._period_energy = np.zeros(int(np.ceil(case.steps / self._period_steps)) + 1)
        self._steps = case.steps
        self.energy_total_J = 0.0
        self._energy_motor = np.zeros(nu)
        self.kept: dict[str, list[np.ndarray]] = {}
        self.mover: _BraceMover | None = None
        z = np.zeros
        self.volt, self.cur, self.qvel = z((tick, 1, nu)), z((tick + 1, 1, nu)), z((tick, 1, nu))
        self.err, self.found, self.normal = z((tick, 1)), z((tick, 1, p)), z((tick, 1, p))
        self.drift, self.rank = z((tick, 1, p)), z((tick, 1), dtype=int)
        self.extra = {"q": z((tick, nu)), "tau": z((tick, nu)), "hand": z((tick, 3)), "target": z((tick, 3)),
                      "brace": z((tick, p, 3)), "tangential": z((tick, p, 2)), "eq1": z((tick, p)),
                      "brace_target": z((tick, p, 3)), "force": z((tick, p)), "load": z(tick), "moving": z(tick)}
        self.cur[0] = loop.data.act

    def after_step(self, k: int) -> None:
        """Step k (``data`` holds the new current, ``last_state`` the state it started from)."""
        i, x, loop, mover = k % self._tick, self.extra, self._loop, self.mover
        d, st, cmd = loop.data, loop.last_state, loop.command
        self.volt[i, 0] = d.ctrl
        self.cur[i + 1, 0] = d.act
        self.qvel[i, 0] = st.qvel[0]
        self.err[i, 0] = cmd.hand_error_m[0]
        x["q"][i], x["tau"][i] = st.qpos[0], cmd.torque_Nm[0]
        x["hand"][i], x["target"][i] = st.site_pos_m[0, 0], cmd.hand_target_m[0]
        x["load"][i], x["moving"][i] = self._loads.load_kg, mover.move is not None
        if self._contact:
            targets = mover.targets_m[0]
            sens = d.sensordata
            for j, sl in enumerate(self._contact):
                self.found[i, 0, j], self.normal[i, 0, j] = sens[sl.start], sens[sl.start + 1]
                x["tangential"][i, j] = sens[sl.start + 2: sl.start + 4]
            brace = st.site_pos_m[0, 1:]
            tangential_drift(brace[None, None], target_m=targets[None], normal=self.normals[None],
                             out=self.drift[i:i + 1])
            self.rank[i, 0] = cmd.rank_B[0]
            x["brace"][i], x["brace_target"][i], x["force"][i] = brace, targets, mover.force_N[0]
            applied = d.qfrc_actuator + compat.joint_side_force(loop.arm.model, d)   # with the joint-side rows
            x["eq1"][i] = eq1_normal_force(cmd, applied_torque_Nm=applied[None])[0]

    @staticmethod
    def drift_now(pos_m: np.ndarray, target_m: np.ndarray, normal: np.ndarray) -> float:
        """Distance of a site from its target along the surface [m]
        (:func:`~bracemj.engine.summary.tangential_drift`)."""
        return float(tangential_drift(pos_m[None, None, None], target_m=target_m[None, None],
                                      normal=normal[None, None])[0, 0, 0])

    def after_block(self, k0: int, count: int) -> None:
        """The tick's steps reduced (energy per step and period, Eq. 1 residual) and kept.

        Raises:
            SimulationDiverged: The state became non-finite.
        """
        rec = {"volt": self.volt, "cur": self.cur, "qvel": self.qvel, "err": self.err, "found": self.found,
               "normal": self.normal, "drift": self.drift, "rank": self.rank, "brace": self.extra["brace"][:, None]}
        e, normal = self.running.reduce(rec, k0=k0, count=count, motor=self._motor)
        if self.p:
            self.residuals.add(t_s=(k0 + np.arange(count)) * self._h, h=self._h, eq1_N=self.extra["eq1"][:count],
                               mujoco_N=normal[:, 0])
        idx = ((k0 + np.arange(count)) / self._period_steps).astype(int)
        np.add.at(self._period_energy, idx, e[:, 0].sum(axis=1))
        cum_motor = self._energy_motor + np.cumsum(e[:, 0], axis=0)
        self._energy_motor = cum_motor[-1].copy()
        self.energy_total_J = float(self._energy_motor.sum())
        self._keep(k0=k0, count=count, energy=cum_motor)
        if self.running.count:
            t_bad = float(self.running.diverged_s[0])
            raise SimulationDiverged(f"simulation diverged at t = {t_bad:.3f} s: non-finite state",
                                     time_s=t_bad, cause="non-finite state")
        self.cur[0] = self.cur[count]

    def complete_periods_J(self) -> list[float]:
        """Motor input energy of each complete trajectory period [J]."""
        complete = int(np.floor(self._steps / self._period_steps + 1e-9))
        return self._period_energy[:complete].tolist()

    def _keep(self, *, k0: int, count: int, energy: np.ndarray) -> None:
        """Append the recorded steps of the tick to the series."""
        steps = k0 + np.arange(count)
        sel = steps % self._record_every == 0
        if not sel.any():
            return
        x = self.extra
        volt, cur = self.volt[:count, 0], self.cur[1:count + 1, 0]
        normal = np.where(self.found[:count, 0] > 0, self.normal[:count, 0], 0.0)
        samples = {
            "t_s": steps * self._h, "q_rad": x["q"][:count], "qdot_rad_per_s": self.qvel[:count, 0],
            "current_A": cur, "voltage_V": volt, "torque_Nm": x["tau"][:count], "power_W": volt * cur,
            "energy_J": energy, "hand_m": x["hand"][:count], "target_m": x["target"][:count],
            "hand_error_m": self.err[:count, 0], "brace_m": x["brace"][:count], "normal_force_N": normal,
            "tangential_force_N": x["tangential"][:count], "normal_force_eq1_N": x["eq1"][:count],
            "rank_B": self.rank[:count, 0], "brace_target_m": x["brace_target"][:count],
            "brace_force_N": x["force"][:count], "load_kg": x["load"][:count], "moving": x["moving"][:count] > 0,
        }
        for name, v in samples.items():
            self.kept.setdefault(name, []).append(np.array(v[sel]))

    def series(self) -> dict[str, np.ndarray]:
        """The kept samples, name -> array (first axis time)."""
        return {name: np.concatenate(parts) for name, parts in self.kept.items()}
