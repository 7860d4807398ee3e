"""Wall time of the full paper sweep against bare ``mujoco.batch`` stepping of the same work.

Both are measured in this process, on the same compiled models (one per load, built by
``bracemj.model.build_model``), the same number of simulations and of steps, and the same
batch layout (one persistent ``Batch`` per model layout, ``set_models`` within it, stepped
with ``stage=mjSTAGE_VEL``). The bare loop applies zero voltage; the sweep adds the
controller, the energy and the bookkeeping, the result cache and the CSV.

Run::

    python benchmarks/bench_sweep.py                 # the paper grid, 357 runs x 30 s
    python benchmarks/bench_sweep.py --duration 5    # shorter runs, same grid

The issue's target is a ratio of at most 1.5.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import mujoco
from mujoco import batch as mjbatch

from bracemj.batch import ModelCache, layout_key
from bracemj.sweep import Grid, run_sweep


def bare_stepping(arms: list, initial_q: list, steps: int, nthread: int) -> float:
    """Seconds to step every simulation ``steps`` times with zero control, grouped as the engine groups them."""
    groups: dict[tuple, list[int]] = {}
    for i, arm in enumerate(arms):
        groups.setdefault(layout_key(arm.model), []).append(i)
    batches = []
    for sims in groups.values():
        b = mjbatch.Batch(arms[sims[0]].model, len(sims), nthread, persistent=True)
        b.set_models([arms[i].model for i in sims])
        b.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))
        b.bind("qpos")[:] = [initial_q[i] for i in sims]
        b.forward(stage=int(mujoco.mjtStage.mjSTAGE_VEL))
        batches.append(b)
    stage = int(mujoco.mjtStage.mjSTAGE_VEL)
    t0 = time.perf_counter()
    for _ in range(steps):
        for b in batches:
            b.step(stage=stage)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=Grid().duration_s, help="seconds per run (default 30)")
    parser.add_argument("--nthread", type=int, default=0, help="MuJoCo batch threads (0: all CPUs)")
    args = parser.parse_args()
    base = Grid().base.replace(duration_s=args.duration)
    grid = Grid(duration_s=args.duration, base=base)
    scenarios = grid.scenarios()
    models = ModelCache()
    arms = [models.arm(s) for s in scenarios]
    steps = scenarios[0].steps
    q0 = [s.initial_q() for s in scenarios]

    bare_before = bare_stepping(arms, q0, steps, args.nthread)
    in_step = [0.0]
    step = mjbatch.Batch.step

    def timed_step(self, *a, **k):
        t = time.perf_counter()
        step(self, *a, **k)
        in_step[0] += time.perf_counter() - t

    mjbatch.Batch.step = timed_step  # to split the sweep's time into physics and the rest
    try:
        with tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            run = run_sweep(scenarios, cache_dir=cache, models=models, progress=False)
            sweep_s = time.perf_counter() - t0
    finally:
        mjbatch.Batch.step = step
    bare_after = bare_stepping(arms, q0, steps, args.nthread)
    bare_s = 0.5 * (bare_before + bare_after)
    print(f"{len(scenarios)} simulations x {steps} steps ({run.computed} computed)")
    print(f"bare mujoco.batch stepping: {bare_before:.2f} s before, {bare_after:.2f} s after, mean {bare_s:.2f} s")
    rest = sweep_s - in_step[0]
    print(f"full sweep (controller, energy, result cache): {sweep_s:.2f} s, of which inside Batch.step "
          f"{in_step[0]:.2f} s and the rest {rest:.2f} s ({rest / steps * 1e6:.0f} us/step)")
    print(f"ratio sweep / bare: {sweep_s / bare_s:.3f} (target <= 1.5)")


if __name__ == "__main__":
    main()
