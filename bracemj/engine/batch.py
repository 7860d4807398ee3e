"""The batched engine: many closed loops stepped together on ``mujoco.batch``.

Every run executes the controller of :func:`bracemj.engine.simulate.simulate`
(:func:`bracemj.law.build.make_controller`, evaluated once per step over all runs of an
engine as arrays with a leading run axis), and MuJoCo steps them all in one call on its
thread pool. The step mirrors :class:`bracemj.engine.loop.ClosedLoop`: a persistent ``Batch`` is
advanced with ``step(stage=mjSTAGE_VEL)``, which leaves the position- and velocity-dependent
quantities current at the new state, as ``mj_step1`` does. From the bound fields the engine
builds the controller's :class:`~bracemj.law.controller.State`:

- M^-1 applied to rows by MuJoCo's own factorization ``qLD`` (:func:`bracemj.engine.state.mass_ld_kernel_solver`);
- h + g + D qdot = ``qfrc_bias`` - ``qfrc_passive``;
- each site's translational Jacobian and J̇ q̇ from ``cdof``, ``cdof_dot``, ``subtree_com`` and
  ``site_xpos`` (:func:`site_jacobians`, the formulas of MuJoCo's ``mj_jac`` and ``mj_jacDot``
  for any tree of hinge and slide joints; ``tests/test_batch.py`` proves them against
  ``mj_jacSite`` and ``mj_jacDot`` on planar and 3-D arms).

For the paper's law, while each layout's runs are contiguous, all of this and the law are one
compiled call per ``Batch`` (:func:`bracemj.engine.kernels_step.control_step`, the single run's);
otherwise, and once a run has stopped, the controller runs on the gathered :class:`State`.

Energy, tracking error, normal forces, drift and rank are reduced on the fly, a block of steps
at a time, by the same :class:`bracemj.engine.summary.RunningSummary` as the single run, so a batch
summary is the single run's :class:`~bracemj.engine.summary.RunSummary` (without the Eq. 1 residual
and the wall time). A run that diverges (MuJoCo raised, warned, or the state became
non-finite) or loses force controllability (rank(B) < p) is marked diverged and stops; the
others go on unaffected.

Cases that differ in load, gravity, motors or friction have different models: an engine groups
its runs by model layout (a hand load adds a body) into one ``Batch`` each, and within a group
each run steps on its own compiled model (``Batch.set_models``), built once per
:func:`cache_key` by :func:`bracemj.core.model.build_model` exactly as for a single run.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numba
import numpy as np
from mujoco import batch as mjbatch

from bracemj.core import compat
from bracemj.core.case import Case, resolve_mjcf
from bracemj.core.jit import JIT_OPTIONS
from bracemj.core.model import Arm, build_model
from bracemj.engine import block
from bracemj.engine.loop import CHECK_EVERY_STEPS
from bracemj.engine.state import (
    batch_arrays,
    dof_chains,
    gathered_buffers,
    mass_ld_kernel_solver,
    site_jacobians,
    state_layout,
    tree_roots,
)
from bracemj.engine.summary import RunningSummary, RunSummary, motor_constants, tangential_drift
from bracemj.errors import CaseError
from bracemj.law.build import brace_site_ids, initial_qpos, make_controller
from bracemj.law.compiled import law_outputs
from bracemj.law.controller import PaperController, State

#: Steps per block of on-the-fly reduction (the block's records, some 4 x block x n x nv
#: doubles plus the sensors, stay in cache for a few hundred runs); also the granularity of
#: progress reports and of cancellation.
BLOCK_STEPS = 100

#: The ``diverged_cause`` of a run whose B lost rank (the single run raises ControllabilityLost).
RANK_LOST_CAUSE = "rank(B) < p"

#: A progress callback: receives the run-equivalents done since its last call.
ProgressFn = Callable[[float], None]

_STAGE_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)
_STAGE_NONE = int(mujoco.mjtStage.mjSTAGE_NONE)
#: Joint types whose cdof_dot MuJoCo stores ready for mj_jacDot (ball and free joints'
#: quaternion dofs get theirs from cvel inside mj_jacDot).


# --- models ----------------------------------------------------------------------------------


@functools.cache
def _mjcf_path(mjcf: str, base_dir: Path | None) -> str:
    """``Case.mjcf_path()`` once per spelling (it searches the file system: ~0.4 ms a call)."""
    return str(resolve_mjcf(mjcf, base=base_dir))


def cache_key(case: Case) -> tuple:
    """What :func:`bracemj.core.model.build_spec` reads of a case, so equal keys build equal models.

    The inputs of ``build_spec``: the resolved MJCF path, the bodies removed, joints, hand and
    brace sites (or bodies and offsets), the joints' own dynamics, braced flag, load, time step,
    gravity, each joint's motor, the reducer side,
    the pad radius and, for a braced case, each brace's surface and friction. Gains,
    set-points, forces, the trajectory, the initial posture and the duration do not enter the
    model. ``tests/test_batch.py`` checks, field by field, that the key changes exactly when
    :func:`bracemj.core.model.model_key` does. It costs microseconds where ``model_key`` compiles
    the model (about 15 ms per case); it assumes the MJCF files do not change while a cache lives.
    """
    surfaces = tuple((b.surface, b.friction) for b in case.braces) if case.braced else ()
    return (_mjcf_path(case.mjcf, case.base_dir), case.remove_bodies, case.joints, case.hand,
            tuple((b.site, b.body, b.offset_m) for b in case.braces), case.joint_dynamics,
            case.braced, case.load_kg, case.timestep_s, case.gravity_m_per_s2,
            tuple(case.motor(i) for i in range(len(case.joints))), case.reducer_friction_side, case.pad_radius_m,
            surfaces, case.plant, case.model)


class ModelCache:
    """Compiled arms by :func:`cache_key`, each built once with :func:`bracemj.core.model.build_model`."""

    def __init__(self) -> None:
        self._arms: dict[tuple, Arm] = {}

    def arm(self, case: Case) -> Arm:
        """The compiled arm of ``case`` (built on first use)."""
        key = cache_key(case)
        if key not in self._arms:
            self._arms[key] = build_model(case)
        return self._arms[key]

    def __len__(self) -> int:
        return len(self._arms)


def engine_key(case: Case) -> tuple:
    """Cases with equal keys can share one :class:`BatchEngine`: the same arm file, joints,
    sites and surfaces (so one controller's tasks serve all), braced flag, time step and
    number of steps, control law and task list. Loads, motors, gains, forces, targets and
    trajectories may differ."""
    braces = tuple((b.site, b.surface, b.stick_speed_m_per_s) for b in case.braces)
    return (_mjcf_path(case.mjcf, case.base_dir), case.remove_bodies, case.joints, case.hand, braces, case.braced,
            case.timestep_s, case.steps, case.controller, case.posture.active)


def layout_key(model: mujoco.MjModel) -> tuple:
    """The sizes that fix MjData's layout (models with equal layouts can share a Batch)."""
    return tuple((name, getattr(model, name)) for name in dir(model)
                 if name.startswith("n") and isinstance(getattr(model, name), int))


# --- the engine ------------------------------------------------------------------------------


@dataclasses.dataclass
class _Group:
    """One ``mujoco.batch.Batch``: the runs whose models share a layout."""

    sims: np.ndarray            # indices into the engine's runs
    index: slice | np.ndarray   # the same, as a slice when contiguous (cheaper to copy through)
    batch: mjbatch.Batch
    fields: dict[str, np.ndarray]
    sites: np.ndarray                # the engine's sites (hand, then braces) in this layout
    roots: np.ndarray                # tree_roots of those sites
    live: np.ndarray | None = None   # local ids still stepping (None: all)


#: The fields each Batch binds.
_BOUND = ("qpos", "qvel", "qLD", "qLDiagInv", "qfrc_bias", "qfrc_passive", "cdof", "cdof_dot", "site_xpos",
          "subtree_com", "sensordata", "act", "ctrl")
#: What the controller's state is built from besides qvel: bound fields and, taken per layout
#: (a hand load's body may shift body ids), "site_pos" (``site_xpos`` of the engine's sites),
#: "tree_com" (``subtree_com`` of their trees' roots) and "bias" (``qfrc_bias - qfrc_passive``).
_STATE_FIELDS = ("qpos", "qLD", "qLDiagInv", "cdof", "cdof_dot", "bias", "site_pos", "tree_com", "act")


class BatchEngine:
    """Cases with one :func:`engine_key`, stepped together.

    Attributes:
        cases: The runs, in order.
        arms: Each run's compiled arm (from the model cache).
        n: Number of runs.
        p: Braces under force control.
    """

    def __init__(self, cases: Sequence[Case], *, models: ModelCache, nthread: int = 0) -> None:
        self.cases = list(cases)
        keys = {engine_key(c) for c in self.cases}
        if len(keys) != 1:
            raise CaseError(f"one BatchEngine runs cases with one engine_key; got {len(keys)} (run_batch splits them)")
        self.arms = [models.arm(c) for c in self.cases]
        case0, arm0 = self.cases[0], self.arms[0]
        model = arm0.model
        self.n, self.nv, self.p = len(self.cases), model.nv, len(case0.active_braces)
        self.steps, self.h = case0.steps, case0.timestep_s
        self.chain = dof_chains(model, brace_site_ids(case0, arm0))
        self._solve = mass_ld_kernel_solver(model)
        self._motor = motor_constants(self.arms)
        self._found = np.array([b.contact.start for b in arm0.braces], dtype=int)   # then the normal force
        shape = (self.n, self.p, 3)
        self._targets = np.asarray([[b.target_m for b in c.active_braces] for c in self.cases]).reshape(shape)
        self._normals = np.asarray([[b.surface.normal_at(np.asarray(b.target_m)) for b in c.active_braces]
                                    for c in self.cases]).reshape(shape)
        self._live: np.ndarray | None = None   # runs still stepping (None: all)
        self._controller = make_controller(self.cases, self.arms)
        self._groups = self._make_groups(nthread)
        self._buf: dict[str, np.ndarray] = {}
        self._fused = self._fused_args()

    def _make_groups(self, nthread: int) -> list[_Group]:
        by_layout: dict[tuple, list[int]] = {}
        layouts: dict[int, tuple] = {}   # by model: many runs share one compiled arm
        for i, arm in enumerate(self.arms):
            key = layouts.get(id(arm.model))
            if key is None:
                key = layouts[id(arm.model)] = layout_key(arm.model)
            by_layout.setdefault(key, []).append(i)
        groups = []
        for sims in by_layout.values():
            b = mjbatch.Batch(self.arms[sims[0]].model, len(sims), nthread, persistent=True)
            b.set_models([self.arms[i].model for i in sims])
            b.reset(stage=_STAGE_NONE)
            b.bind("qpos")[:] = [initial_qpos(self.cases[i], self.arms[i]) for i in sims]
            b.forward(stage=_STAGE_VEL)
            fields = {name: b.bind(name) for name in _BOUND}
            sims = np.asarray(sims)
            contiguous = bool((np.diff(sims) == 1).all())
            index = slice(int(sims[0]), int(sims[-1]) + 1) if contiguous else sims
            sites = np.array(brace_site_ids(self.cases[sims[0]], self.arms[sims[0]]))
            roots = tree_roots(self.arms[sims[0]].model, sites)
            groups.append(_Group(sims=sims, index=index, batch=b, fields=fields, sites=sites, roots=roots))
        return groups

    def _fused_args(self) -> list[tuple] | None:
        """Per group, (the group, its law bound once by :func:`bracemj.engine.block.bind_control`, the
        arguments of :func:`bracemj.engine.kernels_step.control_step` after the time: the law's
        parameters from a controller of the group's runs; :meth:`_block_plan` puts the block's rows in
        place of their q̇, sites and outputs); None where the step is not one compiled call per group:
        a group whose runs are not contiguous, or another law than the paper's."""
        if not isinstance(self._controller, PaperController):
            return None
        if any(not isinstance(g.index, slice) for g in self._groups):
            return None
        out = []
        nq, ns = self.arms[0].model.nq, len(self._groups[0].sites)
        for g in self._groups:
            ctl = self._controller if len(self._groups) == 1 else make_controller(
                [self.cases[i] for i in g.sims], [self.arms[i] for i in g.sims])
            layout = state_layout(self.arms[g.sims[0]].model, g.sites)
            gathered = gathered_buffers(n=len(g.sims), nq=nq, nv=self.nv, na=g.fields["act"].shape[1], sites=ns)
            law_out = law_outputs(n=len(g.sims), nv=self.nv, p=self.p)
            args = (layout, batch_arrays(g.fields), ctl.params, gathered, law_out)
            out.append((g, block.bind_control(*args), args))
        return out

    def _block_plan(self, rec: dict[str, np.ndarray], sites: np.ndarray) -> list[tuple[list, list]] | None:
        """Per step i of a block: each group's law call (:meth:`_fused_args`) with the law's
        outputs the block's rows i (q̇, the sites' positions, the motors' current before the step,
        the voltages, the hand's error and rank(B) written there by the law, not copied after it),
        and the (row i, bound field) pairs that take ``sensordata`` after the step; None where the
        step is not one compiled call per group (then every copy goes through :meth:`_field`)."""
        if self._fused is None:
            return None
        plan = []
        for i in range(rec["volt"].shape[0]):
            laws = []
            for g, step_law, (layout, arrays, params, gathered, law_out) in self._fused:
                j = g.index
                rows = (gathered._replace(qvel=rec["qvel"][i, j], site_pos=sites[i, j], current=rec["cur"][i, j]),
                        law_out._replace(volt=rec["volt"][i, j], err=rec["err"][i, j], rank=rec["rank"][i, j]))
                laws.append((step_law, (layout, arrays, params, *rows)))
            copies = [(rec["sens"][i, g.index], g.fields["sensordata"]) for g in self._groups]
            plan.append((laws, copies))
        return plan

    @staticmethod
    def _bound(g: _Group, name: str) -> np.ndarray:
        f = g.fields
        if name == "site_pos":
            return f["site_xpos"][:, g.sites]
        if name == "tree_com":
            return f["subtree_com"][:, g.roots]
        if name == "bias":
            return f["qfrc_bias"] - f["qfrc_passive"]
        return f[name]

    def _field(self, name: str, out: np.ndarray | None = None) -> np.ndarray:
        """Field ``name`` of every run, (n, ...): copied into ``out`` if given, else (for one
        group) the bound array itself or an engine buffer."""
        if out is None and len(self._groups) == 1:
            return self._bound(self._groups[0], name)
        if out is None:
            out = self._buf.get(name)
        for g in self._groups:
            part = self._bound(g, name)
            if out is None:
                out = self._buf[name] = np.zeros((self.n, *part.shape[1:]), dtype=part.dtype)
            out[g.index] = part
        return out

    def run(self, *, progress: ProgressFn | None = None) -> list[RunSummary]:
        """Step every run to the end and return one summary per case.

        Args:
            progress: Called after each block with the run-equivalents done in it
                (n x block / steps); it may raise to cancel the run.

        Returns:
            The summaries of :func:`bracemj.engine.simulate.simulate` (Eq. 1 residuals and wall time
            None). A diverged run has status ``"diverged"``, None figures, ``diverged_s`` and
            ``diverged_cause`` (a MuJoCo warning or error, ``"non-finite state"`` or
            :data:`RANK_LOST_CAUSE`).
        """
        n, nv, p, steps, h = self.n, self.nv, self.p, self.steps, self.h
        acc = RunningSummary(n=n, nu=nv, p=p, h=h, surfaces=[[b.surface for b in c.active_braces] for c in self.cases])
        block = min(BLOCK_STEPS, steps)
        z = np.zeros
        rec = {"volt": z((block, n, nv)), "cur": z((block + 1, n, nv)), "qvel": z((block, n, nv)),
               "err": z((block, n)), "found": z((block, n, p)), "normal": z((block, n, p)),
               "drift": z((block, n, p)), "rank": z((block, n), dtype=int),
               # per step, turned into found, normal and drift once per block:
               "sens": z((block, n, self._groups[0].fields["sensordata"].shape[1]))}
        # the hand's and every brace's positions, as the law gathers them; the active braces' after the hand's
        sites = z((block, n, len(self._groups[0].sites), 3))
        rec["brace"] = sites[:, :, 1:1 + p]
        plan = self._block_plan(rec, sites)
        warn0 = [g.batch.warning.copy() for g in self._groups]
        # Simulation time, accumulated as MuJoCo accumulates data.time (every run steps with the
        # same h, so one float serves all; the single run reads data.time).
        t = 0.0
        k0 = 0
        with np.errstate(divide="ignore", invalid="ignore"), compat.captured_warnings():
            while k0 < steps and acc.count < n:
                kb = min(block, steps - k0)
                for i in range(kb):
                    self._step(rec, i, acc, time_s=t, plan=None if plan is None else plan[i])
                    t += h
                    if (k0 + i) % CHECK_EVERY_STEPS == CHECK_EVERY_STEPS - 1:
                        self._check(warn0, acc, (k0 + i + 1) * h)
                self._check(warn0, acc, (k0 + kb) * h)
                self._field("act", out=rec["cur"][kb])   # (each step's law took the current before it)
                rec["found"][:kb] = rec["sens"][:kb, :, self._found]
                rec["normal"][:kb] = rec["sens"][:kb, :, self._found + 1]
                tangential_drift(rec["brace"][:kb], target_m=self._targets, normal=self._normals, out=rec["drift"][:kb])
                acc.reduce(rec, k0=k0, count=kb, motor=self._motor)
                self._set_live(acc)   # runs found non-finite
                k0 += kb
                if progress is not None:
                    progress(n * kb / steps)
        if k0 < steps and progress is not None:   # every run diverged early
            progress(n * (steps - k0) / steps)
        return acc.summaries(self.cases, self.arms, steps=steps)

    def _state(self, fields: dict[str, np.ndarray], time_s: float) -> State:
        """The controller's state of the live runs, from the gathered ``fields``."""
        f = fields if self._live is None else {name: v[self._live] for name, v in fields.items()}
        jac, jdot_qvel = site_jacobians(self.chain, cdof=f["cdof"], cdof_dot=f["cdof_dot"], tree_com=f["tree_com"],
                                        site_pos=f["site_pos"], qvel=f["qvel"])
        self._qld = f["qLD"], f["qLDiagInv"]
        return State(time_s=time_s, qpos=f["qpos"], qvel=f["qvel"], bias=f["bias"], site_pos_m=f["site_pos"],
                     site_jac=jac, brace_jdot_qvel=jdot_qvel[:, 1:], current_A=f["act"])

    def _solve_rows(self, rows: np.ndarray) -> np.ndarray:
        """M^-1 applied to rows (m, k, nv) of the live runs."""
        return self._solve(*self._qld, rows)

    def _set_live(self, acc: RunningSummary) -> None:
        """Stop stepping and controlling the runs that ``acc`` marks diverged."""
        if not acc.count or (self._live is not None and len(self._live) == self.n - acc.count):
            return
        self._live = np.flatnonzero(~acc.diverged)
        for g in self._groups:
            g.live = np.flatnonzero(~acc.diverged[g.sims])
        if len(self._live):
            self._controller = make_controller([self.cases[i] for i in self._live],
                                               [self.arms[i] for i in self._live])

    def _step(self, rec: dict[str, np.ndarray], i: int, acc: RunningSummary, *, time_s: float,
              plan: tuple[list, list] | None) -> None:
        """Control, step and record step ``i`` of the block for every live run (``plan``: the
        block's step i of :meth:`_block_plan`)."""
        if plan is not None and self._live is None:   # one compiled call per Batch, its outputs in the rows
            lost = 0
            for step_law, args in plan[0]:
                lost += step_law(time_s, *args)[0]
            if lost:
                volt = rec["volt"][i]
                self._rank_lost(np.flatnonzero(rec["rank"][i] < self.p), volt, acc, time_s=time_s)
                for g in self._groups:
                    g.fields["ctrl"][:] = volt[g.index]
        elif not self._control(rec, i, rec["volt"][i], acc, time_s=time_s):
            return
        for g in self._groups:
            if g.live is not None and not len(g.live):
                continue
            try:
                g.batch.step(g.live, stage=_STAGE_VEL)
            except mjbatch.SimulationError as exc:
                acc.diverge(g.sims[exc.ids], time_s=time_s, cause=str(exc))   # ids: the batch's own
        if acc.count:
            self._set_live(acc)
        if plan is None:
            self._field("sensordata", out=rec["sens"][i])
        else:
            for row, field in plan[1]:
                np.copyto(row, field)

    def _control(self, rec: dict[str, np.ndarray], i: int, volt: np.ndarray, acc: RunningSummary, *,
                 time_s: float) -> bool:
        """The controller of the live runs evaluated in Python (several layouts, a law with
        Python per step, or stopped runs); their voltages into ``ctrl``. False: none is live."""
        fields = {name: self._field(name) for name in _STATE_FIELDS}
        fields["qvel"] = self._field("qvel", out=rec["qvel"][i])
        self._field("act", out=rec["cur"][i])
        if self._live is not None:   # stopped runs: no voltage, and no rank for rank_B_min
            volt[:] = 0.0
            rec["rank"][i] = self.p
            if not len(self._live):
                return False
        live = slice(None) if self._live is None else self._live
        state = self._state(fields, time_s)
        cmd = self._controller(state, self._solve_rows)
        volt[live] = cmd.voltage_V
        rec["err"][i, live] = cmd.hand_error_m
        rec["rank"][i, live] = cmd.rank_B
        rec["brace"][i, live] = state.site_pos_m[:, 1:]
        lost = cmd.rank_B < self.p
        if lost.any():
            self._rank_lost(np.arange(self.n)[live][lost], volt, acc, time_s=time_s)
        for g in self._groups:
            g.fields["ctrl"][:] = volt[g.index]
        return True

    def _rank_lost(self, stopped: np.ndarray, volt: np.ndarray, acc: RunningSummary, *, time_s: float) -> None:
        """Stop the runs whose B lost rank: no force law there (the single run raises
        ControllabilityLost)."""
        acc.diverge(stopped, time_s=time_s, cause=RANK_LOST_CAUSE)
        volt[stopped] = 0.0
        self._set_live(acc)

    def _check(self, warn0: list[np.ndarray], acc: RunningSummary, time_s: float) -> None:
        """Mark runs diverged whose MuJoCo warning counters rose since ``warn0`` (each group's
        ``Batch.warning`` at the start; the single run raises there)."""
        for g, w0 in zip(self._groups, warn0, strict=True):
            if not _differs(g.batch.warning, w0):
                continue
            rose = compat.batch_warning_counts(g.batch.warning) != compat.batch_warning_counts(w0)
            for j in np.flatnonzero(rose.any(axis=1)):
                names = [compat.WARNING_NAMES[w] for w in np.flatnonzero(rose[j])]
                acc.diverge(g.sims[[j]], time_s=time_s, cause=f"MuJoCo warning {', '.join(names)}")
        self._set_live(acc)


@numba.njit(**JIT_OPTIONS)
def _differs(a, b):  # pragma: no cover - compiled
    """Whether two int32 arrays of one shape (3-d) differ anywhere (one pass, no temporaries:
    NumPy's comparison costs several times more right after a batch step)."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            for k in range(a.shape[2]):
                if a[i, j, k] != b[i, j, k]:
                    return True
    return False


def run_batch(cases: Sequence[Case], *, nthread: int = 0, models: ModelCache | None = None,
              progress: ProgressFn | None = None) -> list[RunSummary]:
    """Run many cases together and return one summary per case, in order.

    Cases are split into engines by :func:`engine_key`; each engine steps its runs in one
    ``mujoco.batch`` batch per model layout.

    Args:
        cases: The runs.
        nthread: Threads of MuJoCo's batch pool (0: all CPUs).
        models: A model cache to reuse (default: a new one).
        progress: See :meth:`BatchEngine.run`.

    Returns:
        The summaries (see :meth:`BatchEngine.run`).

    Raises:
        ModelError: A model cannot be built, or has ball or free joints.
        CaseError: A case's initial posture cannot be reached.
    """
    cases = list(cases)
    models = ModelCache() if models is None else models
    parts: dict[tuple, list[int]] = {}
    out: list[RunSummary | None] = [None] * len(cases)
    for i, c in enumerate(cases):
        if c.model_is_plant and c.sensors.is_ideal:
            parts.setdefault(engine_key(c), []).append(i)
        else:   # a robot that is not its model: the single run's measured loop (engine.measured.MeasuredSide)
            from bracemj.engine.simulate import simulate

            out[i] = simulate(c, arm=models.arm(c), record_every=c.steps, progress=progress).summary
    for idx in parts.values():
        engine = BatchEngine([cases[i] for i in idx], models=models, nthread=nthread)
        for i, summary in zip(idx, engine.run(progress=progress), strict=True):
            out[i] = summary
    return out  # type: ignore[return-value]
