"""The bracing-position sweep of Secs. 4.3 (Figs. 9-16): grids, cached units of work on an
Executor, ``sweep.csv``, the horseshoe figures, the table against the paper and the optimum
between grid points.

The sweep knows nothing about controllers: a unit of work is a list of scenarios handed to
:func:`bracemj.batch.run_batch` (module-level :func:`run_unit`, so any
``concurrent.futures.Executor`` can run it: the local default, a process pool, or Dask
distributed's ``Client.get_executor()``). Each finished run is stored in the
:class:`bracemj.cache.ResultCache` as its unit completes, so an interrupted sweep resumes with
only the missing runs.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import io
import json
import math
import os
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bracemj.atomic import atomic_path, atomic_write_text
from bracemj.batch import ModelCache, run_batch
from bracemj.cache import ResultCache, result_key
from bracemj.errors import ScenarioError
from bracemj.scenario import Scenario

#: Digits kept when a grid value is formed as start + k * step, so that 0.2 + 2 * 0.05 is 0.3
#: and not 0.30000000000000004 (grid values are inputs, and they key the cache).
GRID_DECIMALS = 9

#: Fraction of a step by which a range's stop may fall short of start + k * step through
#: rounding and still count as reached (0.2:1.0:0.05 has 17 values, not 16).
_STEP_SLACK = 1e-6

#: The paper's Fig. 9 grid: bracing positions, centres A, B, C and hand loads.
PAPER_BRACES_M: tuple[float, ...] = tuple(round(0.20 + 0.05 * k, GRID_DECIMALS) for k in range(17))
PAPER_CENTERS_Y_M: tuple[float, ...] = (0.8, 0.9, 1.0)
PAPER_CENTER_Z_M: float = 0.5
PAPER_LOADS_KG: tuple[float, ...] = tuple(round(0.2 * k, GRID_DECIMALS) for k in range(7))
CENTER_NAMES: dict[float, str] = {0.8: "A", 0.9: "B", 1.0: "C"}

#: R5: optimal S = y_c - y_d2 [m] by load [kg]; R6: minimum E*_sum [J] by load (the same for
#: A, B and C). From ``reported-results.md``.
PAPER_OPTIMAL_S_M: dict[float, float] = {0.0: 0.40, 0.2: 0.35, 0.4: 0.30, 0.6: 0.25, 0.8: 0.20, 1.0: 0.15, 1.2: 0.15}
PAPER_MIN_ENERGY_J: dict[float, float] = {0.0: 800.0, 0.2: 1100.0, 0.4: 1600.0, 0.6: 2000.0, 0.8: 2500.0,
                                          1.0: 3100.0, 1.2: 3800.0}

#: The columns of ``sweep.csv``, in order (the issue fixes the first seven names).
CSV_COLUMNS: tuple[str, ...] = (
    "load_kg", "center_y_m", "center_z_m", "brace_y_m", "energy_after_3s_J", "energy_J", "status",
    "S_m", "duration_s", "run_status",
    "energy_motor1_J", "energy_motor2_J", "energy_motor3_J", "energy_motor4_J",
    "energy_after_3s_motor1_J", "energy_after_3s_motor2_J", "energy_after_3s_motor3_J", "energy_after_3s_motor4_J",
    "hand_error_max_after_3s_m", "hand_error_rms_after_3s_m", "normal_force_mean_after_3s_N",
    "normal_force_min_after_3s_N", "contact_lost_s", "contact_lost_after_3s_s", "contact_lost_first_s",
    "contact_made_s", "elbow_drift_max_m",
    "trajectory_reachable", "diverged_s", "diverged_cause", "cache_key",
)

#: The paper's Sec. 4.1 scenario, the base of every grid run.
_PAPER = Scenario()

#: Statuses of a sweep run; only "ok" runs enter the optima. "contact-lost" means the elbow left
#: the table inside the E* window (t >= 3 s), where the energy is no longer a braced energy. A
#: lift-off only during the start-up transient (before 3 s, while the motor currents build up)
#: keeps "ok": E*_sum excludes that time, as the paper's Eq. 32 does; ``run_status`` and
#: ``contact_lost_s`` still record it.
STATUSES = ("ok", "contact-lost", "diverged")


def sweep_status(summary: dict[str, Any]) -> str:
    """The sweep status of a run summary (see :data:`STATUSES`)."""
    if summary["status"] == "diverged":
        return "diverged"
    lost = summary.get("contact_lost_after_3s_s")
    return "contact-lost" if lost else "ok"


# ---------------------------------------------------------------------------------------------
# Grids and their parsing


def parse_values(text: str, *, name: str) -> tuple[float, ...]:
    """Parse ``"a,b,c"`` or an inclusive ``"start:stop:step"`` into floats.

    Raises:
        ScenarioError: Empty, not numeric, a reversed range or a step <= 0; the message names
            the option and the two accepted forms.
    """
    forms = "a comma-separated list (0,0.2,1.2) or an inclusive range start:stop:step (0.2:1.0:0.05)"
    text = text.strip()
    if not text:
        raise ScenarioError(f"{name} is empty; give {forms}")
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not all(math.isfinite(p) for p in parts):
                raise ValueError
            if step <= 0.0:
                raise ScenarioError(f"{name}: the step of {text!r} must be > 0")
            if stop < start:
                raise ScenarioError(f"{name}: the range {text!r} is reversed (stop < start); give start <= stop")
            count = math.floor((stop - start) / step + _STEP_SLACK) + 1
            return tuple(round(start + k * step, GRID_DECIMALS) for k in range(count))
        values = tuple(float(p) for p in text.split(","))
        if not all(math.isfinite(v) for v in values):
            raise ValueError
    except ScenarioError:
        raise  # a specific message (it is also a ValueError)
    except ValueError:
        raise ScenarioError(f"{name}: cannot read {text!r}; give {forms}") from None
    if len(set(values)) != len(values):
        raise ScenarioError(f"{name}: {text!r} repeats a value")
    return values


@dataclasses.dataclass(frozen=True)
class Grid:
    """A sweep grid: every combination of load, centre and bracing position.

    Attributes:
        loads_kg: Hand loads M [kg], each >= 0.
        centers_y_m: Trajectory centres y_c [m].
        center_z_m: The centres' z_c [m].
        braces_y_m: Bracing positions y_d2 = y_2(0) [m].
        duration_s: Simulated time of each run [s].
        base: The scenario every run starts from (gains, force, friction, time step, ...).
    """

    loads_kg: tuple[float, ...] = PAPER_LOADS_KG
    centers_y_m: tuple[float, ...] = PAPER_CENTERS_Y_M
    center_z_m: float = PAPER_CENTER_Z_M
    braces_y_m: tuple[float, ...] = PAPER_BRACES_M
    duration_s: float = _PAPER.duration_s
    base: Scenario = _PAPER

    def scenarios(self) -> list[Scenario]:
        """The runs, load-major then centre then bracing position (the CSV's row order).

        Raises:
            ScenarioError: An empty axis, a negative load, or a run whose elbow or hand cannot
                be placed (the message names the run).
        """
        for name in ("loads_kg", "centers_y_m", "braces_y_m"):
            if not getattr(self, name):
                raise ScenarioError(f"the sweep grid has no {name}; give at least one value")
        negative = [m for m in self.loads_kg if m < 0.0]
        if negative:
            raise ScenarioError(f"hand loads must be >= 0 kg, got {negative}")
        out = []
        for load in self.loads_kg:
            for yc in self.centers_y_m:
                for yb in self.braces_y_m:
                    try:
                        out.append(self.base.replace(load_kg=load, center_m=(yc, self.center_z_m), brace_y_m=yb,
                                                     hand0_m=None, duration_s=self.duration_s))
                    except ScenarioError as exc:
                        raise ScenarioError(
                            f"run (load {load:g} kg, centre ({yc:g}, {self.center_z_m:g}) m, brace {yb:g} m): {exc}"
                        ) from None
        return out


# ---------------------------------------------------------------------------------------------
# Units of work


def run_unit(
    scenario_dicts: Sequence[dict[str, Any]],
    nthread: int,
    scene: str | None,
    progress: Callable[[float], None] | None = None,
) -> list[dict[str, Any]]:
    """A unit of work for any Executor: plain data in, plain summaries out (picklable).

    Args:
        scenario_dicts: :meth:`Scenario.to_dict` of each run.
        nthread: Threads of MuJoCo's batch pool in the worker (0: all its CPUs).
        scene: The scene file, or None for ``mjcf/scene.xml``.
        progress: For a unit run in this process only: see :meth:`bracemj.batch.BatchEngine.run`.
    """
    scenarios = [Scenario.from_dict(d) for d in scenario_dicts]
    return run_batch(scenarios, nthread=nthread, scene=None if scene is None else Path(scene), progress=progress)


class SweepCancelled(Exception):
    """Raised inside a local unit of work when the sweep was interrupted."""


@dataclasses.dataclass
class SweepRun:
    """What :func:`run_sweep` produced.

    Attributes:
        scenarios: The runs, in order.
        summaries: One summary per run (from the cache or computed).
        keys: The cache key of each run.
        computed: How many runs were computed (the rest came from the cache).
        rejected: Cache entries found but not trusted (recomputed).
    """

    scenarios: list[Scenario]
    summaries: list[dict[str, Any]]
    keys: list[str]
    computed: int
    rejected: int


def _check_units(*, workers: int, batch_size: int | None) -> None:
    if workers < 1:
        raise ScenarioError(f"workers must be >= 1, got {workers}")
    if batch_size is not None and batch_size < 1:
        raise ScenarioError(f"batch size must be >= 1, got {batch_size}")


def default_nthread(workers: int) -> int:
    """MuJoCo threads per unit so that ``workers`` concurrent units fill the machine's CPUs."""
    return max(1, (os.cpu_count() or 1) // workers)


def run_sweep(
    scenarios: Sequence[Scenario],
    *,
    cache_dir: str | os.PathLike[str],
    executor: cf.Executor | None = None,
    workers: int = 1,
    batch_size: int | None = None,
    scene: Path | None = None,
    models: ModelCache | None = None,
    progress: bool = True,
    on_stored: Callable[[int], None] | None = None,
) -> SweepRun:
    """Run (or fetch from the cache) every scenario.

    Args:
        scenarios: The runs.
        cache_dir: The result cache folder.
        executor: Where units of work run. None: local: a thread for ``workers == 1`` (MuJoCo's
            batch then uses every CPU), else a process pool of ``workers``. Any other
            ``concurrent.futures.Executor`` (e.g. ``distributed.Client.get_executor()``) runs
            the units with one MuJoCo thread each.
        workers: Units run at once (sets the default executor and unit size).
        batch_size: Runs per unit (default: the missing runs split evenly over ``workers``).
            Larger units step more simulations per batch call (faster); smaller ones are stored
            sooner.
        scene: The scene file (default ``mjcf/scene.xml``).
        models: A model cache to reuse.
        progress: Show a tqdm bar (runs done, rate, time left) on stderr.
        on_stored: Called with the number of runs stored after each unit is cached.

    Returns:
        The :class:`SweepRun`.

    Raises:
        ScenarioError: ``workers`` or ``batch_size`` < 1.
        KeyboardInterrupt: Interrupted; every unit finished before it is in the cache.
    """
    from tqdm import tqdm

    _check_units(workers=workers, batch_size=batch_size)
    scenarios = list(scenarios)
    models = ModelCache(scene) if models is None else models
    cache = ResultCache(cache_dir)
    keys = [result_key(s, model_sha256=models.arm(s).xml_sha256) for s in scenarios]
    summaries: list[dict[str, Any] | None] = [cache.get(k) for k in keys]
    missing = [i for i, s in enumerate(summaries) if s is None]
    size = batch_size or max(1, math.ceil(len(missing) / workers))
    units = [missing[j:j + size] for j in range(0, len(missing), size)]
    owned = executor is None
    if owned:
        executor = cf.ThreadPoolExecutor(max_workers=1) if workers == 1 else cf.ProcessPoolExecutor(workers)
    local = isinstance(executor, cf.ThreadPoolExecutor)
    # One unit in this process: MuJoCo's pool takes every CPU. A local process pool: the CPUs
    # shared among its workers. Someone else's executor (Dask, ...) runs units side by side on
    # its own threads or processes: one MuJoCo thread per unit, so they do not oversubscribe.
    if owned:
        nthread = 0 if workers == 1 else default_nthread(workers)
    else:
        nthread = 1
    scene_arg = None if scene is None else str(scene)
    cancel = threading.Event()
    # Local units report fractions of runs as they step; the counter shows whole runs.
    bar = tqdm(total=len(scenarios), initial=len(scenarios) - len(missing), unit="run", desc="sweep",
               disable=not progress, dynamic_ncols=True,
               bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} runs [{elapsed}<{remaining}, {rate_fmt}]")
    lock = threading.Lock()
    credited: dict[int, float] = {}

    def make_progress(u: int):
        def report(done: float) -> None:
            if cancel.is_set():
                raise SweepCancelled("sweep interrupted")
            with lock:
                credited[u] = credited.get(u, 0.0) + done
                bar.update(done)
        return report

    futures: dict[cf.Future, int] = {}
    try:
        for u, idx in enumerate(units):
            dicts = [scenarios[i].to_dict() for i in idx]
            if local:
                fut = executor.submit(run_unit, dicts, nthread, scene_arg, make_progress(u))
            else:
                fut = executor.submit(run_unit, dicts, nthread, scene_arg)
            futures[fut] = u
        for fut in cf.as_completed(futures):
            u = futures[fut]
            for i, summary in zip(units[u], fut.result(), strict=True):
                cache.put(keys[i], scenario=scenarios[i], model_sha256=summary["model_sha256"], summary=summary)
                summaries[i] = summary
            with lock:
                bar.update(len(units[u]) - credited.get(u, 0.0))
            if on_stored is not None:
                on_stored(len(units[u]))
    except BaseException:
        cancel.set()
        for fut in futures:
            fut.cancel()
        raise
    finally:
        bar.close()
        if owned:
            executor.shutdown(wait=True, cancel_futures=True)
    return SweepRun(scenarios=scenarios, summaries=summaries, keys=keys, computed=len(missing),
                    rejected=len(cache.rejected))


# ---------------------------------------------------------------------------------------------
# Rows, CSV, tables


def csv_row(scenario: Scenario, summary: dict[str, Any], *, key: str) -> dict[str, Any]:
    """One ``sweep.csv`` row (values as Python objects; None for not applicable)."""
    per = summary["energy_per_motor_J"] or [None] * 4
    late = summary["energy_per_motor_after_3s_J"] or [None] * 4
    row = {
        "load_kg": scenario.load_kg,
        "center_y_m": scenario.center_m[0],
        "center_z_m": scenario.center_m[1],
        "brace_y_m": scenario.brace_y_m,
        "energy_after_3s_J": summary["energy_after_3s_J"],
        "energy_J": summary["energy_J"],
        "status": sweep_status(summary),
        "run_status": summary["status"],
        "S_m": round(scenario.center_m[0] - scenario.brace_y_m, GRID_DECIMALS),
        "duration_s": scenario.duration_s,
        "hand_error_max_after_3s_m": summary["hand_error_max_after_3s_m"],
        "hand_error_rms_after_3s_m": summary["hand_error_rms_after_3s_m"],
        "normal_force_mean_after_3s_N": summary["normal_force_mean_after_3s_N"],
        "normal_force_min_after_3s_N": summary["normal_force_min_after_3s_N"],
        "contact_lost_s": summary["contact_lost_s"],
        "contact_lost_after_3s_s": summary["contact_lost_after_3s_s"],
        "contact_lost_first_s": summary["contact_lost_first_s"],
        "contact_made_s": summary["contact_made_s"],
        "elbow_drift_max_m": summary["elbow_drift_max_m"],
        "trajectory_reachable": summary["trajectory_reachable"],
        "diverged_s": summary.get("diverged_s"),
        "diverged_cause": summary.get("diverged_cause"),
        "cache_key": key,
    }
    for j in range(4):
        row[f"energy_motor{j + 1}_J"] = per[j]
        row[f"energy_after_3s_motor{j + 1}_J"] = late[j]
    return row


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def csv_text(rows: Sequence[dict[str, Any]]) -> str:
    """``sweep.csv`` as text: :data:`CSV_COLUMNS`, floats at full precision (repr), "" for None."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows:
        writer.writerow([_cell(row[c]) for c in CSV_COLUMNS])
    return buf.getvalue()


def read_csv(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The rows of a ``sweep.csv`` as strings."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@dataclasses.dataclass(frozen=True)
class GridOptimum:
    """The best "ok" grid point of one (centre, load) curve.

    Attributes:
        load_kg: M [kg].
        center_y_m: y_c [m].
        brace_y_m: The best y_d2 [m] (None if no run was ok).
        S_m: y_c - y_d2 [m].
        energy_after_3s_J: Its E*_sum [J].
        spread_J: max - min E*_sum over the ok runs of the curve [J] (R7).
        excluded: Bracing positions [m] whose runs lost contact or diverged (kept out of optima).
    """

    load_kg: float
    center_y_m: float
    brace_y_m: float | None
    S_m: float | None
    energy_after_3s_J: float | None
    spread_J: float | None
    excluded: tuple[tuple[float, str], ...]


def grid_optima(rows: Sequence[dict[str, Any]]) -> list[GridOptimum]:
    """Per (load, centre): the minimum of E*_sum over the runs with status "ok"."""
    curves: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for r in rows:
        curves.setdefault((r["load_kg"], r["center_y_m"]), []).append(r)
    out = []
    for (load, yc), curve in curves.items():
        ok = [r for r in curve if r["status"] == "ok" and r["energy_after_3s_J"] is not None]
        excluded = tuple((r["brace_y_m"], r["status"]) for r in curve if r["status"] != "ok")
        if not ok:
            out.append(GridOptimum(load, yc, None, None, None, None, excluded))
            continue
        best = min(ok, key=lambda r: r["energy_after_3s_J"])
        energies = [r["energy_after_3s_J"] for r in ok]
        out.append(GridOptimum(load, yc, best["brace_y_m"], best["S_m"], best["energy_after_3s_J"],
                               max(energies) - min(energies), excluded))
    return out


# ---------------------------------------------------------------------------------------------
# The optimum between grid points


class _LockstepEvaluator:
    """Lets several sequential optimizers (one thread each) share batched evaluations.

    Each optimizer thread calls :meth:`__call__` with a scenario and blocks; when every still
    running optimizer has asked, the last one runs all requests as one batch and wakes the rest.
    """

    def __init__(self, clients: int, evaluate: Callable[[list[Scenario]], list[dict[str, Any]]]) -> None:
        self._active = clients
        self._evaluate = evaluate
        self._cond = threading.Condition()
        self._pending: dict[int, Scenario] = {}
        self._results: dict[int, dict[str, Any]] = {}
        self._error: BaseException | None = None

    def __call__(self, client: int, scenario: Scenario) -> dict[str, Any]:
        with self._cond:
            self._pending[client] = scenario
            self._flush_if_ready()
            while client not in self._results and self._error is None:
                self._cond.wait()
            if self._error is not None:
                raise self._error
            return self._results.pop(client)

    def done(self) -> None:
        """An optimizer finished: the others no longer wait for it."""
        with self._cond:
            self._active -= 1
            self._flush_if_ready()

    def fail(self, exc: BaseException) -> None:
        """An optimizer failed: wake everyone with the error."""
        with self._cond:
            self._error = exc
            self._cond.notify_all()

    def _flush_if_ready(self) -> None:
        if not self._pending or len(self._pending) < self._active:
            return
        order = sorted(self._pending)
        try:
            results = self._evaluate([self._pending[c] for c in order])
        except BaseException as exc:
            self._error = exc
            self._cond.notify_all()
            return
        self._pending.clear()
        self._results.update(zip(order, results, strict=True))
        self._cond.notify_all()


@dataclasses.dataclass(frozen=True)
class TrueOptimum:
    """The bounded scalar optimum of E*_sum over y_d2 for one (centre, load).

    Attributes:
        load_kg: M [kg].
        center_y_m: y_c [m].
        brace_y_m: The optimizer's y_d2 [m].
        S_m: y_c - y_d2 [m].
        energy_after_3s_J: E*_sum there [J].
        status: The status of the run at the optimum.
        evaluations: Runs the optimizer used.
        bounds_m: The bracket searched [m] (the grid optimum's neighbours).
    """

    load_kg: float
    center_y_m: float
    brace_y_m: float
    S_m: float
    energy_after_3s_J: float
    status: str
    evaluations: int
    bounds_m: tuple[float, float]


#: Tolerance on y_d2 of the bounded optimizer [m]: a tenth of the paper's 0.05 m grid step.
OPTIMUM_XATOL_M = 0.005


def true_optima(
    optima: Sequence[GridOptimum],
    *,
    grid: Grid,
    evaluate: Callable[[list[Scenario]], list[dict[str, Any]]],
    xatol_m: float = OPTIMUM_XATOL_M,
) -> list[TrueOptimum]:
    """``scipy.optimize.minimize_scalar(method="bounded")`` per curve, between the grid
    optimum's neighbouring grid points, all curves evaluated in lockstep batches.

    A run that is not "ok" counts as +inf for the optimizer (it is excluded, as on the grid).

    Args:
        optima: The grid optima (curves with no ok run are skipped).
        grid: The grid they came from (its braces give the brackets, its base the scenario).
        evaluate: Runs scenarios and returns their summaries (e.g. through the sweep's cache).
        xatol_m: Absolute tolerance on y_d2 [m].
    """
    from scipy.optimize import minimize_scalar

    todo = [o for o in optima if o.brace_y_m is not None]
    braces = sorted(grid.braces_y_m)
    lockstep = _LockstepEvaluator(len(todo), evaluate)
    results: list[TrueOptimum | None] = [None] * len(todo)

    def optimize(c: int, o: GridOptimum) -> None:
        try:
            j = braces.index(o.brace_y_m)
            lo, hi = braces[max(0, j - 1)], braces[min(len(braces) - 1, j + 1)]
            runs: dict[float, dict[str, Any]] = {}

            def objective(y: float) -> float:
                sc = grid.base.replace(load_kg=o.load_kg, center_m=(o.center_y_m, grid.center_z_m), brace_y_m=float(y),
                                       hand0_m=None, duration_s=grid.duration_s)
                s = lockstep(c, sc)
                runs[float(y)] = s
                return s["energy_after_3s_J"] if sweep_status(s) == "ok" else math.inf

            if lo == hi:
                y = lo
                objective(y)
                res_x = y
                nfev = 1
            else:
                # An excluded run is +inf: Brent's parabolic step through it is nan (numpy warns)
                # and the method falls back to a golden-section step, as intended.
                with np.errstate(invalid="ignore"):
                    res = minimize_scalar(objective, bounds=(lo, hi), method="bounded", options={"xatol": xatol_m})
                res_x, nfev = float(res.x), int(res.nfev)
            best = runs[res_x]
            results[c] = TrueOptimum(o.load_kg, o.center_y_m, res_x, o.center_y_m - res_x,
                                     best["energy_after_3s_J"], sweep_status(best), nfev, (lo, hi))
            lockstep.done()
        except BaseException as exc:
            lockstep.fail(exc)
            raise

    threads = [threading.Thread(target=optimize, args=(c, o), daemon=True) for c, o in enumerate(todo)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if any(r is None for r in results):
        raise RuntimeError("an optimizer failed; see the error above")
    return results  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# The comparison with the paper


def comparison_rows(grid_opt: Sequence[GridOptimum], *, true_opt: Sequence[TrueOptimum]) -> list[dict[str, Any]]:
    """Cell by cell against R5/R6: per load and centre, grid and optimizer S and E*_sum, the
    paper's values and the differences (ours - paper)."""
    by_curve = {(t.load_kg, t.center_y_m): t for t in true_opt}
    rows = []
    for o in sorted(grid_opt, key=lambda o: (o.load_kg, o.center_y_m)):
        paper_s = PAPER_OPTIMAL_S_M.get(o.load_kg)
        paper_e = PAPER_MIN_ENERGY_J.get(o.load_kg)
        t = by_curve.get((o.load_kg, o.center_y_m))
        e = o.energy_after_3s_J
        rows.append({
            "load_kg": o.load_kg,
            "center": CENTER_NAMES.get(o.center_y_m, f"{o.center_y_m:g}"),
            "center_y_m": o.center_y_m,
            "grid_S_m": o.S_m,
            "paper_S_m": paper_s,
            "diff_S_m": None if (o.S_m is None or paper_s is None) else round(o.S_m - paper_s, GRID_DECIMALS),
            "grid_min_energy_after_3s_J": o.energy_after_3s_J,
            "paper_min_energy_after_3s_J": paper_e,
            "diff_energy_J": None if (e is None or paper_e is None) else e - paper_e,
            "ratio_energy": None if (e is None or paper_e is None) else e / paper_e,
            "opt_S_m": None if t is None else t.S_m,
            "opt_min_energy_after_3s_J": None if t is None else t.energy_after_3s_J,
            "opt_status": None if t is None else t.status,
            "spread_J": o.spread_J,
            "excluded": [f"{y:g} m ({status})" for y, status in o.excluded],
        })
    return rows


def comparison_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The comparison as a Markdown table (energies in kJ, as the paper states them)."""

    def f(x: Any, fmt: str) -> str:
        return "n/a" if x is None else format(x, fmt)

    def kj(x: Any) -> Any:
        return None if x is None else x / 1000.0

    head = ("| M [kg] | centre | S grid [m] | S paper [m] | ΔS [m] | S optimizer [m] | E*min grid [kJ] | "
            "E*min paper [kJ] | ΔE* [kJ] | ratio | E* optimizer [kJ] | spread [kJ] | excluded runs |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['load_kg']:g} | {r['center']} | {f(r['grid_S_m'], '.2f')} | {f(r['paper_S_m'], '.2f')} | "
            f"{f(r['diff_S_m'], '+.2f')} | {f(r['opt_S_m'], '.3f')} | "
            f"{f(kj(r['grid_min_energy_after_3s_J']), '.3f')} | "
            f"{f(kj(r['paper_min_energy_after_3s_J']), '.1f')} | {f(kj(r['diff_energy_J']), '+.3f')} | "
            f"{f(r['ratio_energy'], '.3f')} | {f(kj(r['opt_min_energy_after_3s_J']), '.3f')} | "
            f"{f(kj(r['spread_J']), '.3f')} | {', '.join(r['excluded']) or '-'} |"
        )
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Figures


_STATUS_MARKERS = {"ok": ("o", "full"), "contact-lost": ("x", "none"), "diverged": ("v", "none")}


def plot_load(rows: Sequence[dict[str, Any]], *, load_kg: float, path: str | os.PathLike[str],
              optima: Sequence[TrueOptimum] = ()) -> Path:
    """One figure (Figs. 10-16): E*_sum against bracing position for each centre of one load.

    Runs that lost contact after 3 s are drawn as crosses at their energy, runs that lifted off
    only before 3 s as squares, diverged runs as triangles on the axis floor; hollow circles
    mark runs whose target circle leaves the reach of links 3-4; stars are the optimizer's
    optima. Written atomically (PNG).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    mine = [r for r in rows if r["load_kg"] == load_kg]
    finite = [r["energy_after_3s_J"] for r in mine if r["energy_after_3s_J"] is not None]
    floor = min(finite) if finite else 0.0
    for yc in sorted({r["center_y_m"] for r in mine}):
        curve = sorted((r for r in mine if r["center_y_m"] == yc), key=lambda r: r["brace_y_m"])
        name = CENTER_NAMES.get(yc, f"y_c = {yc:g}")
        ok = [r for r in curve if r["status"] == "ok"]
        line, = ax.plot([r["brace_y_m"] for r in ok], [r["energy_after_3s_J"] / 1000.0 for r in ok], "-",
                        label=f"{name} ({yc:g}, {mine[0]['center_z_m']:g}) m")
        color = line.get_color()
        for r in curve:
            marker, fill = _STATUS_MARKERS[r["status"]]
            if r["status"] == "ok" and r["run_status"] == "contact-lost":
                marker = "s"
            y = floor if r["energy_after_3s_J"] is None else r["energy_after_3s_J"]
            face = color if (fill == "full" and r["trajectory_reachable"]) else "none"
            ax.plot([r["brace_y_m"]], [y / 1000.0], marker, color=color, markerfacecolor=face, markersize=6)
        for t in optima:
            if t.load_kg == load_kg and t.center_y_m == yc:
                ax.plot([t.brace_y_m], [t.energy_after_3s_J / 1000.0], "*", color=color, markersize=12,
                        markeredgecolor="k")
    paper = PAPER_MIN_ENERGY_J.get(load_kg)
    if paper is not None:
        ax.axhline(paper / 1000.0, color="0.5", ls=":", lw=1, label=f"paper min E* = {paper / 1000:.1f} kJ")
    ax.plot([], [], "s", color="k", label="lift-off before 3 s only (included)")
    ax.plot([], [], "x", color="k", label="contact lost after 3 s (excluded)")
    ax.plot([], [], "v", color="k", markerfacecolor="none", label="diverged (excluded)")
    ax.plot([], [], "o", color="k", markerfacecolor="none", label="circle partly out of reach")
    ax.plot([], [], "*", color="k", markersize=10, label="optimizer optimum")
    ax.set_xlabel("bracing position y_d2 = y_2(0) [m]")
    ax.set_ylabel("E*_sum (3 s to T) [kJ]")
    ax.set_title(f"Energy against bracing position, M = {load_kg:g} kg")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# The whole study


@dataclasses.dataclass
class SweepReport:
    """Everything :func:`sweep` wrote.

    Attributes:
        run: The :class:`SweepRun`.
        rows: The CSV rows.
        comparison: :func:`comparison_rows`.
        files: Paths written.
    """

    run: SweepRun
    rows: list[dict[str, Any]]
    comparison: list[dict[str, Any]]
    files: list[Path]


def sweep(
    grid: Grid | None = None,
    *,
    out_dir: str | os.PathLike[str] = "bracemj_sweep",
    executor: cf.Executor | None = None,
    workers: int = 1,
    batch_size: int | None = None,
    optimize: bool = True,
    scene: Path | None = None,
    progress: bool = True,
) -> SweepReport:
    """The study of Sec. 4.3: run the grid, write ``sweep.csv``, the figures and the tables.

    Files in ``out_dir``: ``sweep.csv``; ``energy_M<load>.png`` per load; ``summary.md`` and
    ``summary.json`` (grid optima, optimizer optima, the paper's R5/R6 and the differences);
    ``cache/`` (one entry per run, the optimizer's runs included).

    Args:
        grid: The grid (default: the paper's, 357 runs of 30 s).
        out_dir: Output folder.
        executor: See :func:`run_sweep`.
        workers: See :func:`run_sweep`.
        batch_size: See :func:`run_sweep`.
        optimize: Also run the bounded optimizer per (centre, load).
        scene: The scene file (default ``mjcf/scene.xml``).
        progress: Show progress bars.

    Raises:
        ScenarioError: A bad grid (nothing is written then).
    """
    grid = Grid() if grid is None else grid
    scenarios = grid.scenarios()  # validates before anything is written
    _check_units(workers=workers, batch_size=batch_size)
    out = Path(out_dir)
    models = ModelCache(scene)
    cache_dir = out / "cache"
    common = dict(cache_dir=cache_dir, executor=executor, workers=workers, scene=scene, models=models)
    out.mkdir(parents=True, exist_ok=True)
    run = run_sweep(scenarios, batch_size=batch_size, progress=progress, **common)
    rows = [csv_row(s, m, key=k) for s, m, k in zip(run.scenarios, run.summaries, run.keys, strict=True)]
    files = [out / "sweep.csv"]
    atomic_write_text(files[0], csv_text(rows))
    g_opt = grid_optima(rows)
    t_opt: list[TrueOptimum] = []
    if optimize:
        def evaluate(batch: list[Scenario]) -> list[dict[str, Any]]:
            return run_sweep(batch, progress=False, **common).summaries

        t_opt = true_optima(g_opt, grid=grid, evaluate=evaluate)
    comparison = comparison_rows(g_opt, true_opt=t_opt)
    for load in grid.loads_kg:
        files.append(plot_load(rows, load_kg=load, path=out / f"energy_M{load:.1f}.png", optima=t_opt))
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    md = (f"# Bracing-position sweep\n\n{len(rows)} runs of {grid.duration_s:g} s: "
          + ", ".join(f"{v} {k}" for k, v in counts.items())
          + f"; {run.computed} computed, {len(rows) - run.computed} from the cache, {run.rejected} cache entries "
            "rejected.\n\nE*_sum from 3 s; S = y_c - y_d2; differences are ours - paper (R5, R6).\n\n"
          + comparison_markdown(comparison))
    files.append(out / "summary.md")
    atomic_write_text(files[-1], md)
    files.append(out / "summary.json")
    atomic_write_text(files[-1], json.dumps({
        "grid": {"loads_kg": list(grid.loads_kg), "centers_y_m": list(grid.centers_y_m),
                 "center_z_m": grid.center_z_m, "braces_y_m": list(grid.braces_y_m), "duration_s": grid.duration_s},
        "status_counts": counts,
        "computed": run.computed,
        "rejected_cache_entries": run.rejected,
        "comparison": comparison,
        "optimizer": [dataclasses.asdict(t) for t in t_opt],
    }, indent=2) + "\n")
    return SweepReport(run=run, rows=rows, comparison=comparison, files=files)
