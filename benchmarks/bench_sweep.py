"""Wall time of the batched engine (``bracemj.engine.batch.run_batch``) against bare ``mujoco.batch``
stepping of the same work.

Both are measured in this process, interleaved block by block, on the same compiled models
(from one ``bracemj.engine.batch.ModelCache``), the same initial postures, numbers of simulations and
of steps, and the same batch layout (one persistent ``Batch`` per model layout, ``set_models``
within it, stepped with ``stage=mjSTAGE_VEL``). The bare loop applies zero voltage; the engine
adds the controller, the Jacobians, the energy and the summary bookkeeping. Model building
and the initial-posture IK are done once, before either is timed, and reported on their own.

Grids:

- ``paper``: the paper's Sec. 4.3 sweep, 357 runs: loads 0:1.2:0.2 kg x circle centres
  y = 0.8, 0.9, 1.0 m at z = 0.5 m x elbow targets y = 0.2:1.0:0.05 m;
- ``six-link``: the shipped case ``six-link-two-braces`` (the six-link arm with elbow and wrist
  braced on the table), 32 runs: elbow targets y = 0.55:0.7:0.05 m x wrist targets
  y = 1.15:1.3:0.05 m x loads 0 and 0.5 kg;
- ``pusher``: the shipped case ``pusher`` (7 dofs, a posture task), the 49-run grid of
  ``experiments/pusher_brace_sweep.py`` (elevation x azimuth of the circle's axis about the
  braced elbow).

End to end (``--end-to-end``): bare ``mujoco.batch`` stepping of the grid (models and postures
built before it is timed), then the command's whole code path in this process, then bare again,
``--repeats`` times; the ratio is the command's wall time over the mean of the two bare times
around it. For the paper grid the command is ``bracemj sweep --no-optimize --no-progress
--duration D --out <fresh folder>`` (through :func:`bracemj.cli.main.main`: the parse, the
checks of every run, the models, the runs, the result cache, ``sweep.csv``, the figures and the
tables); the pusher's grid has no CLI spelling (it turns the circle's axis), so for it the
command's runner is timed: :func:`bracemj.studies.sweep.runner.run_into` into a fresh folder
(checks, models, runs, result cache). The first repeat also imports the command's modules
(matplotlib, ...), which a fresh ``bracemj sweep`` process pays too.

Units (``--units``): the grid split as the command splits it in one process (one unit of
consecutive runs per CPU, each ``run_batch`` on its own thread with one MuJoCo thread), each
unit's ``Batch.step`` calls timed on its own thread; the ratio of each unit's wall time to its own
stepping, and of all the units' wall time to the slower unit's stepping. Both halves of each
ratio are measured in the same seconds, so the host's speed, which moves the end-to-end repeats
by up to a third here, cancels out.

Run::

    python benchmarks/bench_sweep.py                          # every grid, 30 s runs
    python benchmarks/bench_sweep.py --grid paper --duration 5
    python benchmarks/bench_sweep.py --end-to-end --grid paper --repeats 2
    python benchmarks/bench_sweep.py --units --grid paper --duration 5

The targets (docs/benchmarks.md): a ratio of at most 1.4 for the paper grid, 1.5 for the pusher's;
end to end 1.2 for the paper's grid through the CLI, 1.5 for the pusher's.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import statistics
import tempfile
import threading
import time
from pathlib import Path

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from bracemj.core.case import Case, load_case, paper_case
from bracemj.engine.batch import ModelCache, engine_key, layout_key, run_batch
from bracemj.law.build import initial_qpos

#: The paper's sweep axes (Sec. 4.3): hand loads [kg], circle centres y [m], elbow targets y [m].
PAPER_LOADS_KG = np.round(np.arange(0.0, 1.2 + 1e-9, 0.2), 10)
PAPER_CENTERS_Y_M = (0.8, 0.9, 1.0)
PAPER_CENTER_Z_M = 0.5
PAPER_BRACES_Y_M = np.round(np.arange(0.2, 1.0 + 1e-9, 0.05), 10)

#: The six-link grid's axes: elbow and wrist targets y [m] on the table, hand loads [kg].
SIX_ELBOW_Y_M = (0.55, 0.6, 0.65, 0.7)
SIX_WRIST_Y_M = (1.15, 1.2, 1.25, 1.3)
SIX_LOADS_KG = (0.0, 0.5)


def paper_grid(duration_s: float) -> list[Case]:
    """The paper's 357-run grid (load x centre x elbow target)."""
    base = paper_case().replace(duration_s=duration_s)
    return [base.replace(load_kg=float(load)).replace_trajectory(center_m=(0.0, yc, PAPER_CENTER_Z_M))
            .replace_brace(0, target_m=(0.0, float(y), 0.0))
            for load in PAPER_LOADS_KG for yc in PAPER_CENTERS_Y_M for y in PAPER_BRACES_Y_M]


def six_link_grid(duration_s: float) -> list[Case]:
    """The shipped case ``six-link-two-braces`` (elbow and wrist braced on the table):
    elbow target x wrist target x load."""
    base = load_case("six-link-two-braces").replace(duration_s=duration_s)
    return [base.replace(load_kg=load).replace_brace(0, target_m=(0.0, ye, 0.0))
            .replace_brace(1, target_m=(0.0, yw, 0.0))
            for load in SIX_LOADS_KG for ye in SIX_ELBOW_Y_M for yw in SIX_WRIST_Y_M]


def pusher_grid(duration_s: float) -> list[Case]:
    """The pusher's 7 x 7 grid of circle axes (``experiments/pusher_brace_sweep.py``'s ``grid``)."""
    path = Path(__file__).resolve().parents[1] / "experiments" / "pusher_brace_sweep.py"
    spec = importlib.util.spec_from_file_location("pusher_brace_sweep", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return [c.replace(duration_s=duration_s) for _, _, c in module.grid(load_case(module.CASE))]


GRIDS = {"paper": paper_grid, "six-link": six_link_grid, "pusher": pusher_grid}
_STAGE_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)


class BareStepping:
    """Every case's model stepped from its initial posture with zero control, grouped by
    layout as the engine groups them; :meth:`step` times itself."""

    def __init__(self, cases: list[Case], models: ModelCache, nthread: int) -> None:
        arms = [models.arm(c) for c in cases]
        groups: dict[tuple, list[int]] = {}
        for i, arm in enumerate(arms):
            groups.setdefault(layout_key(arm.model), []).append(i)
        self.batches = []
        for sims in groups.values():
            b = mjbatch.Batch(arms[sims[0]].model, len(sims), nthread, persistent=True)
            b.set_models([arms[i].model for i in sims])
            b.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))
            b.bind("qpos")[:] = [initial_qpos(cases[i], arms[i]) for i in sims]
            b.forward(stage=_STAGE_VEL)
            self.batches.append(b)
        self.seconds = 0.0
        self._step = mjbatch.Batch.step   # unaffected by the engine's timing patch below

    def step(self, count: int) -> None:
        """Advance every simulation ``count`` steps."""
        t0 = time.perf_counter()
        for _ in range(count):
            for b in self.batches:
                self._step(b, stage=_STAGE_VEL)
        self.seconds += time.perf_counter() - t0


def measure(name: str, cases: list[Case], nthread: int) -> float:
    """Print the timings of one grid and return the ratio engine / bare.

    The bare stepping runs interleaved with the engine, the same number of steps after each of
    the engine's blocks (from its progress callback), so that both see the same load of a
    shared machine; its time is taken out of the engine's.
    """
    models = ModelCache()
    t0 = time.perf_counter()
    for c in cases:
        initial_qpos(c, models.arm(c))
    setup_s = time.perf_counter() - t0
    steps, n = cases[0].steps, len(cases)
    if len({engine_key(c) for c in cases}) != 1:
        raise SystemExit(f"grid {name}: the interleaving needs one engine")
    bare = BareStepping(cases, models, nthread)
    in_step = [0.0]
    step = mjbatch.Batch.step

    def timed_step(self, *a, **k):
        t = time.perf_counter()
        try:
            step(self, *a, **k)
        finally:
            in_step[0] += time.perf_counter() - t

    def interleave(done_runs: float) -> None:
        bare.step(round(done_runs * steps / n))

    mjbatch.Batch.step = timed_step  # to split the engine's time into physics and the rest
    try:
        t0 = time.perf_counter()
        summaries = run_batch(cases, nthread=nthread, models=models, progress=interleave)
        engine_s = time.perf_counter() - t0 - bare.seconds
    finally:
        mjbatch.Batch.step = step
    rest = engine_s - in_step[0]
    status = {s: sum(x.status == s for x in summaries) for s in sorted({x.status for x in summaries})}
    print(f"[{name}] {n} simulations x {steps} steps, {len(models)} models; status {status}")
    print(f"  models + initial postures (once, before the timing): {setup_s:.2f} s")
    print(f"  bare mujoco.batch stepping (zero control, interleaved): {bare.seconds:.2f} s")
    print(f"  run_batch: {engine_s:.2f} s, of which inside Batch.step {in_step[0]:.2f} s and the rest "
          f"{rest:.2f} s ({rest / steps * 1e6:.0f} us/step)")
    ratio = engine_s / bare.seconds
    print(f"  ratio run_batch / bare: {ratio:.3f} (its own Batch.step time / bare: {in_step[0] / bare.seconds:.3f}; "
          f"run_batch / its own Batch.step time: {engine_s / in_step[0]:.3f})")
    return ratio


def measure_units(name: str, cases: list[Case]) -> float:
    """Print how the command's units of work spend their time; return the ratio of their steps'
    wall time to the slower unit's own stepping.

    The runs are split as ``bracemj sweep`` splits them in one process (one unit of consecutive
    runs per CPU, each on its own thread with one MuJoCo thread), and each unit's set-up
    (``BatchEngine``), ``Batch.step`` calls and summaries are timed on its thread: a unit's wall
    time over its own stepping is what the engine adds to MuJoCo at that moment, whatever the
    host's speed then (both are measured together). Set-up and summaries are a unit's fixed part.
    """
    from concurrent.futures import ThreadPoolExecutor

    from bracemj.engine.batch import BatchEngine
    from bracemj.engine.summary import RunningSummary
    from bracemj.studies.sweep.runner import local_cpus

    models = ModelCache()
    for c in cases:
        initial_qpos(c, models.arm(c))
    size = -(-len(cases) // local_cpus())
    units = [cases[j:j + size] for j in range(0, len(cases), size)]
    spent: dict[tuple[int, str], float] = {}

    def timed(f, what: str):
        def call(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                key = (threading.get_ident(), what)
                spent[key] = spent.get(key, 0.0) + time.perf_counter() - t
        return call

    def unit(runs: list[Case]) -> tuple[float, float, float, float]:
        t = time.perf_counter()
        engine = BatchEngine(runs, models=models, nthread=1)
        t1 = time.perf_counter()
        engine.run()
        me = threading.get_ident()
        return t1 - t, time.perf_counter() - t1, spent[me, "step"], spent.get((me, "summaries"), 0.0)

    step, summaries = mjbatch.Batch.step, RunningSummary.summaries
    mjbatch.Batch.step, RunningSummary.summaries = timed(step, "step"), timed(summaries, "summaries")
    try:
        t0 = time.perf_counter()
        with ThreadPoolExecutor(len(units)) as pool:
            done = list(pool.map(unit, units))
        wall = time.perf_counter() - t0
    finally:
        mjbatch.Batch.step, RunningSummary.summaries = step, summaries
    print(f"[{name}] units: {len(cases)} runs x {cases[0].steps} steps in {len(units)} units on their own threads")
    for (setup_s, run_s, step_s, summary_s), runs in zip(done, units, strict=True):
        print(f"  {len(runs)} runs: set-up {setup_s:.2f} s, steps {run_s - summary_s:.2f} s of which Batch.step "
              f"{step_s:.2f} s ({(run_s - summary_s) / step_s:.4f}), summaries {summary_s:.2f} s")
    fixed = max(setup_s + summary_s for setup_s, _, _, summary_s in done)
    slower = max(step_s for _, _, step_s, _ in done)
    ratio = (wall - fixed) / slower
    print(f"  all: {wall:.2f} s, less the larger set-up + summaries {fixed:.2f} s, over the slower unit's "
          f"stepping {slower:.2f} s = {ratio:.4f}")
    return ratio


def bare_seconds(cases: list[Case], models: ModelCache, nthread: int) -> tuple[float, float]:
    """Wall and CPU time (this process's, every thread) of bare stepping of every case to its end [s]
    (the models and postures built first)."""
    bare = BareStepping(cases, models, nthread)
    cpu = time.process_time()
    bare.step(cases[0].steps)
    return bare.seconds, time.process_time() - cpu


def command_seconds(name: str, cases: list[Case], duration_s: float) -> tuple[float, float]:
    """Wall and CPU time (this process's, every thread) of the command's code path for the grid [s],
    into a fresh folder."""
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        t0, cpu = time.perf_counter(), time.process_time()
        if name == "paper":
            from bracemj.cli.main import main as cli

            with contextlib.redirect_stdout(io.StringIO()):
                code = cli(["sweep", "--no-optimize", "--no-progress", "--duration", f"{duration_s:g}",
                            "--out", str(Path(tmp) / "out")])
            if code:
                raise SystemExit(f"bracemj sweep exited with {code}")
        else:
            from bracemj.studies.sweep.runner import run_into

            run_into(cases, out_dir=Path(tmp) / "out", executor=None, workers=1, batch_size=None, progress=False)
        return time.perf_counter() - t0, time.process_time() - cpu


def measure_end_to_end(name: str, cases: list[Case], *, duration_s: float, nthread: int, repeats: int) -> float:
    """Print bare / command / bare for each repeat; return the median ratio command / bare.

    Beside the wall-time ratio, the ratio of CPU seconds (the same mean of the two bare ones):
    other jobs on the machine move it less, as a job that takes a CPU from one of them delays its
    wall time but not its CPU time (bare and command both keep every CPU busy).
    """
    models = ModelCache()
    for c in cases:
        initial_qpos(c, models.arm(c))
    ratios, cpu_ratios, bares, commands = [], [], [], []
    print(f"[{name}] end to end: {len(cases)} runs x {cases[0].steps} steps")
    for r in range(repeats):
        (before, before_cpu) = bare_seconds(cases, models, nthread)
        (command, command_cpu) = command_seconds(name, cases, duration_s)
        (after, after_cpu) = bare_seconds(cases, models, nthread)
        ratios.append(command / (0.5 * (before + after)))
        cpu_ratios.append(command_cpu / (0.5 * (before_cpu + after_cpu)))
        bares += [before, after]
        commands.append(command)
        print(f"  repeat {r + 1}: bare {before:.2f} s, command {command:.2f} s, bare {after:.2f} s; "
              f"ratio {ratios[-1]:.3f} (CPU {before_cpu:.2f} / {command_cpu:.2f} / {after_cpu:.2f} s: "
              f"{cpu_ratios[-1]:.3f})")
    ratio = statistics.median(ratios)
    print(f"  median CPU ratio command / bare: {statistics.median(cpu_ratios):.3f}")
    # Other jobs only ever slow a measurement down: the fastest of each is the least disturbed.
    print(f"  median ratio command / bare: {ratio:.3f}; fastest command / fastest bare: "
          f"{min(commands):.2f} / {min(bares):.2f} s = {min(commands) / min(bares):.3f}")
    return ratio


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     allow_abbrev=False)
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per run (default 30)")
    parser.add_argument("--nthread", type=int, default=0, help="MuJoCo batch threads (0: all CPUs)")
    parser.add_argument("--grid", choices=[*GRIDS, "all"], default="all", help="which grid (default all)")
    parser.add_argument("--end-to-end", action="store_true",
                        help="time the command's whole code path against bare stepping (paper and pusher grids)")
    parser.add_argument("--repeats", type=int, default=2, help="end to end: bare/command/bare rounds (default 2)")
    parser.add_argument("--units", action="store_true",
                        help="the command's units of work on their own threads, each against its own stepping")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.end_to_end and args.grid == "six-link":
        parser.error("--end-to-end times the paper and pusher grids (choose --grid paper, pusher or all)")
    for name, grid in GRIDS.items():
        if args.grid not in (name, "all"):
            continue
        if args.units:
            measure_units(name, grid(args.duration))
        elif not args.end_to_end:
            measure(name, grid(args.duration), args.nthread)
        elif name != "six-link":
            measure_end_to_end(name, grid(args.duration), duration_s=args.duration, nthread=args.nthread,
                               repeats=args.repeats)


if __name__ == "__main__":
    main()
