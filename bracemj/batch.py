"""The batched engine: many closed loops stepped together on ``mujoco.batch``.

Every simulation runs the paper's controller exactly as :func:`bracemj.simulate.simulate`
does, through the same :func:`bracemj.controller.control_law`, but the controller is evaluated
once per step over all simulations as numpy arrays of shape (n,), and MuJoCo steps them all in
one call on its thread pool.

The step mirrors :class:`bracemj.loop.ClosedLoop`: a persistent ``Batch`` is advanced with
``step(stage=mjSTAGE_VEL)``, which leaves the position- and velocity-dependent quantities
current at the new state, as ``mj_step1`` does. From the bound fields the engine forms, per
simulation,

- B = J_c M^-1 by solving with MuJoCo's own factorization ``qLD`` (no inverse is formed,
  :func:`bracemj.mjcompat.mass_ld_solver`),
- h + g + D qdot = ``qfrc_bias`` - ``qfrc_passive``,
- the elbow and hand Jacobians and the elbow's Jdot from ``xanchor``, ``site_xpos`` and
  ``qvel`` (:func:`planar_jacobians`; the arm is a planar chain of hinges on the world x axis,
  checked when the engine is built, and the formulas are proven against ``mj_jacSite`` and
  ``mj_jacDot`` in ``tests/test_batch.py``).

Energy (:func:`bracemj.energy.step_energy`), tracking error, normal force and contact
bookkeeping are reduced on the fly, a block of steps at a time, into the same summary keys as
the single run (without the Eq. 1 residual, which the batch does not compute).

Loads differ between runs and change the model: runs are grouped by model layout (a hand load
adds a body), and within a group each simulation runs on its own compiled model
(``Batch.set_models``), built by :func:`bracemj.model.build_model` exactly as for a single run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from bracemj import mjcompat
from bracemj.controller import ControlParams, control_law, products_from_arrays, torque
from bracemj.errors import ModelError, ScenarioError
from bracemj.model import Arm, build_model
from bracemj.scenario import Scenario
from bracemj.simulate import CHECK_EVERY_STEPS
from bracemj.summary import RunningSummary, motor_constants
from bracemj.trajectory import Circle

#: The scenario fields :func:`bracemj.model.apply_scenario` reads: scenarios equal on these
#: build the same model (``tests/test_batch.py`` proves that every other field leaves the
#: model XML unchanged), so each model is compiled once per sweep.
MODEL_FIELDS: tuple[str, ...] = ("braced", "load_kg", "table_friction", "reducer_friction_side", "timestep_s")

#: Steps per block of on-the-fly reduction (memory ~ 5 x block x n x nu doubles, small enough
#: to stay in cache for a few hundred runs); also the granularity of progress reports and of
#: cancellation.
BLOCK_STEPS = 100

#: A progress callback: receives the run-equivalents done since its last call.
ProgressFn = Callable[[float], None]

_YZ = slice(1, 3)
_STAGE_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_X_AXIS = np.array([1.0, 0.0, 0.0])


def model_key(scenario: Scenario, scene: Path | None = None) -> tuple:
    """What decides the compiled model of a scenario: :data:`MODEL_FIELDS` and the scene file."""
    return (str(scene), *(getattr(scenario, f) for f in MODEL_FIELDS))


class ModelCache:
    """Compiled arms by :func:`model_key`, built once each with :func:`bracemj.model.build_model`."""

    def __init__(self, scene: Path | None = None) -> None:
        self.scene = scene
        self._arms: dict[tuple, Arm] = {}

    def arm(self, scenario: Scenario) -> Arm:
        """The compiled arm of ``scenario`` (built on first use)."""
        key = model_key(scenario, self.scene)
        if key not in self._arms:
            self._arms[key] = build_model(scenario, scene=self.scene)
        return self._arms[key]


def ancestor_dofs(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Mask (nv,) of the dofs that move ``body`` (its joints and those of its ancestors)."""
    chain = set()
    b = body
    while b > 0:
        chain.add(b)
        b = int(model.body_parentid[b])
    return np.array([int(model.jnt_bodyid[model.dof_jntid[i]]) in chain for i in range(model.nv)])


def planar_jacobians(
    *,
    anchors_m: np.ndarray,
    point_m: np.ndarray,
    qvel_rad_per_s: np.ndarray,
    moves: np.ndarray,
    out: tuple[np.ndarray, np.ndarray | None] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Translational Jacobian J and its time derivative of a point on a planar chain of hinges.

    Every joint axis is the world x axis, joints are in chain order, and ``moves`` marks the
    joints between the base and the point. With r_j the anchor of joint j, r_{m} = p the
    point (m = number of moving joints), and omega_k = sum_{i <= k} qdot_i the absolute rate of
    link k:

    .. math::
        J_j = \\hat x \\times (p - r_j),\\qquad
        \\dot J_j = \\hat x \\times (\\dot p - \\dot r_j)
                  = -\\sum_{k \\ge j} \\omega_k\\,(r_{k+1} - r_k),

    so that :math:`\\dot J \\dot q = -\\sum_k \\omega_k^2 (r_{k+1} - r_k)`, the centripetal
    acceleration of the point.

    Args:
        anchors_m: Joint anchors (``xanchor``), (n, nv, 3) [m].
        point_m: The point (``site_xpos`` row), (n, 3) [m].
        qvel_rad_per_s: Joint velocities, (n, nv) [rad/s].
        moves: (nv,) bool, the joints that move the point (a prefix of the chain).
        out: Arrays (n, 3, nv) to fill, zero outside the rows y, z and the moving joints (they
            are left untouched there); the second may be None to skip Jdot. Default: new ones.

    Returns:
        (J, Jdot) [m/rad, m/(rad s)], each (n, 3, nv) with zero x rows and zero columns for the
        joints that do not move the point; Jdot is None if ``out`` asked to skip it.
    """
    n, nv = qvel_rad_per_s.shape
    m = int(np.count_nonzero(moves))
    jac, jacdot = (np.zeros((n, 3, nv)), np.zeros((n, 3, nv))) if out is None else out
    dy = point_m[:, 1:2] - anchors_m[:, :m, 1]                 # p - r_j, y and z, (n, m)
    dz = point_m[:, 2:3] - anchors_m[:, :m, 2]
    np.negative(dz, out=jac[:, 1, :m])                          # x × (0, dy, dz) = (0, -dz, dy)
    jac[:, 2, :m] = dy
    if jacdot is not None:
        # Loops over the m <= nv joints: cheaper than cumsum on such short axes, same order of sums.
        omega = qvel_rad_per_s[:, :m].copy()
        for k in range(1, m):
            omega[:, k] += omega[:, k - 1]
        for d, row in ((dy, 1), (dz, 2)):
            t = d.copy()
            t[:, :-1] -= d[:, 1:]                               # r_{k+1} - r_k = d_k - d_{k+1}
            t *= omega
            for k in range(m - 2, -1, -1):                      # sum over k >= j
                t[:, k] += t[:, k + 1]
            np.negative(t, out=jacdot[:, row, :m])
    return jac, jacdot


def _check_planar_x_chain(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Raise :class:`ModelError` unless every joint is a hinge on the world x axis, in chain order."""
    if not (model.jnt_type == _HINGE).all():
        raise ModelError("the batched engine needs a chain of hinge joints; the model has other joint types")
    if not np.allclose(data.xaxis, _X_AXIS, rtol=0.0, atol=1e-12):
        raise ModelError(f"the batched engine needs every joint axis on the world x axis; got {data.xaxis.tolist()}")
    if not (np.diff(model.jnt_bodyid) > 0).all() or model.nv != model.njnt:
        raise ModelError("the batched engine needs one hinge per body along a single chain")


@dataclasses.dataclass
class _Group:
    """One ``mujoco.batch.Batch``: the simulations whose models share a layout."""

    sims: np.ndarray          # indices into the engine's simulations
    index: slice | np.ndarray  # the same as a slice when contiguous (cheaper to copy through)
    batch: mjbatch.Batch
    fields: dict[str, np.ndarray]


def layout_key(model: mujoco.MjModel) -> tuple:
    """The sizes that fix MjData's layout (models with equal layouts can share a Batch)."""
    return tuple((name, getattr(model, name)) for name in dir(model)
                 if name.startswith("n") and isinstance(getattr(model, name), int))


_BOUND = ("qLD", "qLDiagInv", "qfrc_bias", "qfrc_passive", "xanchor", "site_xpos", "sensordata")
#: The bound fields copied into the engine's arrays before each controller evaluation.
_GATHERED = ("qLD", "qLDiagInv", "xanchor", "site_xpos", "qvel")


def _stack(values: Sequence[Any]) -> Any:
    """One value if all are equal (a scalar for the controller), else an (n,) array."""
    first = values[0]
    if all(v == first for v in values):
        return first
    return np.asarray(values, dtype=float)


def _require_uniform(scenarios: Sequence[Scenario], name: str) -> None:
    values = {getattr(s, name) for s in scenarios}
    if len(values) != 1:
        raise ScenarioError(
            f"one BatchEngine runs scenarios with a single {name}; got {sorted(values)} (run_batch splits them)"
        )


class BatchEngine:
    """Scenarios that share ``braced``, ``controller_friction``, ``timestep_s`` and the
    number of steps, stepped together.

    Attributes:
        scenarios: The runs, in order.
        arms: Each run's compiled arm.
        nthread: Threads of MuJoCo's batch pool (0: all CPUs).
    """

    def __init__(self, scenarios: Sequence[Scenario], *, models: ModelCache, nthread: int = 0) -> None:
        self.scenarios = list(scenarios)
        for name in ("braced", "controller_friction", "timestep_s", "steps"):
            _require_uniform(self.scenarios, name)
        self.arms = [models.arm(s) for s in self.scenarios]
        self.nthread = nthread
        s0, arm0 = self.scenarios[0], self.arms[0]
        self.n = len(self.scenarios)
        self.steps = s0.steps
        self.h = s0.timestep_s
        m0 = arm0.model
        probe = mujoco.MjData(m0)
        probe.qpos[:] = s0.initial_q()
        mujoco.mj_forward(m0, probe)
        _check_planar_x_chain(m0, probe)
        self.nv = m0.nv
        self._solve = mjcompat.mass_ld_solver(m0)
        self._elbow, self._hand = arm0.elbow_site, arm0.hand_site
        self._moves_elbow = ancestor_dofs(m0, int(m0.site_bodyid[self._elbow]))
        self._moves_hand = ancestor_dofs(m0, int(m0.site_bodyid[self._hand]))
        contact = arm0.sensor_slices["elbow_contact"]
        self._found, self._fn = contact.start, contact.start + 1
        self.params = ControlParams(
            braced=s0.braced,
            force_N=_stack([s.force_N for s in self.scenarios]),
            brace_y_m=_stack([s.brace_y_m for s in self.scenarios]),
            kp_hand_N_per_m=_stack([s.kp_hand_N_per_m for s in self.scenarios]),
            kd_hand_Ns_per_m=_stack([s.kd_hand_Ns_per_m for s in self.scenarios]),
            kp_elbow_N_per_m=_stack([s.kp_elbow_N_per_m for s in self.scenarios]),
            kd_elbow_Ns_per_m=_stack([s.kd_elbow_Ns_per_m for s in self.scenarios]),
            friction_K=s0.controller_friction,
        )
        self.circle = Circle(
            center_m=(_stack([s.center_m[0] for s in self.scenarios]), _stack([s.center_m[1] for s in self.scenarios])),
            radius_m=_stack([s.radius_m for s in self.scenarios]),
            period_s=_stack([s.period_s for s in self.scenarios]),
        )
        self._motor = motor_constants(self.arms)
        self._kv = np.stack([a.voltage_gain_V_per_Nm for a in self.arms])
        self._groups = self._make_groups()

    def _make_groups(self) -> list[_Group]:
        by_layout: dict[tuple, list[int]] = {}
        for i, arm in enumerate(self.arms):
            by_layout.setdefault(layout_key(arm.model), []).append(i)
        groups = []
        for sims in by_layout.values():
            models = [self.arms[i].model for i in sims]
            b = mjbatch.Batch(models[0], len(sims), self.nthread, persistent=True)
            b.set_models(models)
            b.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))
            b.bind("qpos")[:] = [self.scenarios[i].initial_q() for i in sims]
            b.forward(stage=_STAGE_VEL)
            fields = {name: b.bind(name) for name in (*_BOUND, "qvel", "act", "ctrl")}
            sims = np.asarray(sims)
            contiguous = bool((np.diff(sims) == 1).all())
            index = slice(int(sims[0]), int(sims[-1]) + 1) if contiguous else sims
            groups.append(_Group(sims=sims, index=index, batch=b, fields=fields))
        return groups

    def _gather(self, name: str, out: np.ndarray) -> np.ndarray:
        for g in self._groups:
            out[g.index] = g.fields[name]
        return out

    def run(self, *, progress: ProgressFn | None = None) -> list[dict[str, Any]]:
        """Step every simulation to the end and return one summary per scenario.

        Args:
            progress: Called after each block with the number of run-equivalents done in it
                (n x block / steps); it may raise to cancel the run.

        Returns:
            Summaries with the keys of :func:`bracemj.simulate.simulate` (no Eq. 1 residual, no
            wall time), plus ``contact_lost_after_3s_s`` (the part of ``contact_lost_s`` in the
            E* window), ``diverged_s`` and ``diverged_cause``.
        """
        n, nv, steps, h = self.n, self.nv, self.steps, self.h
        acc = RunningSummary(n=n, nu=nv, h=h, brace_y_m=np.array([s.brace_y_m for s in self.scenarios]))
        block = min(BLOCK_STEPS, steps)
        rec = {
            "volt": np.zeros((block, n, nv)),
            "cur": np.zeros((block + 1, n, nv)),
            "qvel": np.zeros((block, n, nv)),
            "err": np.zeros((block, n)),
            "normal": np.zeros((block, n)),
            "found": np.zeros((block, n)),
            "elbow_y": np.zeros((block, n)),
        }
        buf = {
            "qLD": np.zeros((n, self._groups[0].fields["qLD"].shape[1])),
            "qLDiagInv": np.zeros((n, nv)),
            "bias_minus_passive": np.zeros((n, nv)),
            "xanchor": np.zeros((n, nv, 3)),
            "site_xpos": np.zeros((n, self._groups[0].fields["site_xpos"].shape[1], 3)),
            "sensordata": np.zeros((n, self._groups[0].fields["sensordata"].shape[1])),
            "qvel": np.zeros((n, nv)),
            "jac_elbow": np.zeros((n, 3, nv)),
            "jacdot_elbow": np.zeros((n, 3, nv)),
            "jac_hand": np.zeros((n, 3, nv)),
        }
        warn0 = [mjcompat.batch_warning_counts(g.batch.warning) for g in self._groups]
        self._gather("act", rec["cur"][0])
        # Simulation time, accumulated as MuJoCo accumulates data.time (every run steps with the
        # same h, so one float serves all; the single run reads data.time the same way).
        t = 0.0
        with np.errstate(divide="ignore", invalid="ignore"), mjcompat.captured_warnings():
            k0 = 0
            while k0 < steps:
                kb = min(block, steps - k0)
                for i in range(kb):
                    self._step(buf, rec, i, acc, time_s=t)
                    t += h
                    if (k0 + i) % CHECK_EVERY_STEPS == CHECK_EVERY_STEPS - 1:
                        self._check(warn0, acc, (k0 + i + 1) * h)
                acc.reduce(rec, k0=k0, count=kb, motor=self._motor)
                rec["cur"][0] = rec["cur"][kb]
                k0 += kb
                if progress is not None:
                    progress(n * kb / steps)
            self._check(warn0, acc, steps * h)
        return acc.summaries(self.scenarios, self.arms, steps=steps)

    def _step(self, buf: dict[str, np.ndarray], rec: dict[str, np.ndarray], i: int, acc: RunningSummary, *,
              time_s: float) -> None:
        for name in _GATHERED:
            self._gather(name, buf[name])
        force = buf["bias_minus_passive"]
        for g in self._groups:
            if isinstance(g.index, slice):
                np.subtract(g.fields["qfrc_bias"], g.fields["qfrc_passive"], out=force[g.index])
            else:
                force[g.index] = g.fields["qfrc_bias"] - g.fields["qfrc_passive"]
        qvel = buf["qvel"]
        sx = buf["site_xpos"]
        pe, ph = sx[:, self._elbow], sx[:, self._hand]
        je, jde = planar_jacobians(anchors_m=buf["xanchor"], point_m=pe, qvel_rad_per_s=qvel,
                                   moves=self._moves_elbow, out=(buf["jac_elbow"], buf["jacdot_elbow"]))
        jh, _ = planar_jacobians(anchors_m=buf["xanchor"], point_m=ph, qvel_rad_per_s=qvel,
                                 moves=self._moves_hand, out=(buf["jac_hand"], None))
        b = self._solve(buf["qLD"], buf["qLDiagInv"], je[:, 2])
        p = products_from_arrays(b=b, jac_elbow=je, jac_hand=jh, jacdot_elbow=jde,
                                 bias_minus_passive=force, qvel=qvel)
        target = self.circle.at(time_s)
        cmd = control_law(p, elbow_y=pe[:, 1], hand_y=ph[:, 1], hand_z=ph[:, 2], target=target, params=self.params)
        volt = rec["volt"][i]
        np.multiply(self._kv, torque(cmd, b=b, jac_elbow=je, jac_hand=jh), out=volt)
        if acc.count:
            volt[acc.diverged] = 0.0
        rec["qvel"][i] = qvel
        rec["err"][i] = np.hypot(target[0] - ph[:, 1], target[1] - ph[:, 2])
        rec["elbow_y"][i] = pe[:, 1]
        for g in self._groups:
            g.fields["ctrl"][:] = volt[g.index]
            ids = None if not acc.count else np.flatnonzero(~acc.diverged[g.sims])
            try:
                g.batch.step(ids, stage=_STAGE_VEL)
            except mjbatch.SimulationError as exc:
                acc.diverge(g.sims[exc.ids], time_s=time_s, cause=str(exc))
        self._gather("act", rec["cur"][i + 1])
        sens = self._gather("sensordata", buf["sensordata"])
        rec["found"][i] = sens[:, self._found]
        rec["normal"][i] = sens[:, self._fn]

    def _check(self, warn0: list[np.ndarray], acc: RunningSummary, time_s: float) -> None:
        for g, w0 in zip(self._groups, warn0, strict=True):
            rose = (mjcompat.batch_warning_counts(g.batch.warning) != w0)
            for j in np.flatnonzero(rose.any(axis=1)):
                sim = int(g.sims[j])
                if not acc.diverged[sim]:
                    names = [mjcompat.WARNING_NAMES[w] for w in np.flatnonzero(rose[j])]
                    acc.diverge(np.array([sim]), time_s=time_s, cause=f"MuJoCo warning {', '.join(names)}")


def engine_key(scenario: Scenario) -> tuple:
    """Scenarios with equal keys can share one :class:`BatchEngine`."""
    return (scenario.braced, scenario.controller_friction, scenario.timestep_s, scenario.steps)


def run_batch(
    scenarios: Sequence[Scenario],
    *,
    nthread: int = 0,
    scene: Path | None = None,
    models: ModelCache | None = None,
    progress: ProgressFn | None = None,
) -> list[dict[str, Any]]:
    """Run many scenarios together and return one summary per scenario, in order.

    Scenarios are split into engines by :func:`engine_key` (braced, controller friction, time
    step, number of steps); each engine steps its runs in ``mujoco.batch`` batches.

    Args:
        scenarios: The runs.
        nthread: Threads of MuJoCo's batch pool (0: all CPUs).
        scene: The scene file for :func:`bracemj.model.build_model` (default ``mjcf/scene.xml``).
        models: A model cache to reuse (default: a new one for ``scene``).
        progress: See :meth:`BatchEngine.run`.

    Returns:
        Summaries (see :meth:`BatchEngine.run`). A run that diverges gets status
        ``"diverged"`` and None figures; the other runs are unaffected.
    """
    scenarios = list(scenarios)
    models = ModelCache(scene) if models is None else models
    parts: dict[tuple, list[int]] = {}
    for i, s in enumerate(scenarios):
        parts.setdefault(engine_key(s), []).append(i)
    out: list[dict[str, Any] | None] = [None] * len(scenarios)
    for idx in parts.values():
        engine = BatchEngine([scenarios[i] for i in idx], models=models, nthread=nthread)
        for i, summary in zip(idx, engine.run(progress=progress), strict=True):
            out[i] = summary
    return out  # type: ignore[return-value]
