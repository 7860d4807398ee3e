"""Cost of one braced run against bare MuJoCo stepping of the same model.

Both are timed in this process, interleaved, several times; the machine is noisy, so the
ratios are the figures to compare between runs, not the absolute times: the ratio of the
medians and, less sensitive to load that changes between repeats, the median of each repeat's
closed loop over the bare stepping just before it.

    python benchmarks/bench_simulate.py [--case paper] [--repeats 5] [--duration 30]
    python benchmarks/bench_simulate.py --sensors [--case paper-real] [--repeats 5] [--duration 30]

"closed loop" is :func:`bracemj.engine.simulate` (controller every step, recording, energy and
Eq. 1 prediction); "bare" is ``mj_step`` on the same compiled model from the same initial
state with zero voltage. "control" is :meth:`ClosedLoop.control` alone (state, law, mass solve,
rank check and ``ctrl``; for the paper's law one compiled call,
:func:`bracemj.engine.kernels_step.control_step`), at one state. The last lines
split a step into stages, each timed right after a bare stepping and given as its ratio to it:
``mj_step1`` + ``mj_step2`` from Python; the controlled step from Python (:meth:`ClosedLoop.step`,
the per-step path of the viewer and the online runs); the run driver with the recorder alone
(:class:`~bracemj.engine.simulate.StepRows`: for the ideal robot one compiled call per block of
steps, :mod:`bracemj.engine.block`, with the recording); then ``simulate`` (the block
reductions into the summary and the series on top).

``--sensors``: the case as given (default ``paper-real``: its plant, model and
sensors with a 1 kHz controller) against the same case with ideal sensors (its ``[sensors]``
table removed; the controller still runs on its own model's MjData when the model is not the
plant), and both against the bare stepping, interleaved in one process; the ratio "with / without
sensors" is the cost of the sensors, the hold and the controller's period.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from bracemj.core.case import IDEAL, load_case
from bracemj.core.model import build_model
from bracemj.engine import driver
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import StepRows, simulate
from bracemj.law.build import initial_data


def bare_seconds(arm, case) -> float:
    """Wall time of ``case.steps`` bare ``mj_step`` calls [s]."""
    d = initial_data(case, arm)
    m, n = arm.model, case.steps
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def staged_seconds(arm, case) -> dict[str, float]:
    """Wall times [s] of ``case.steps`` steps built up stage by stage: ``mj_step1`` + ``mj_step2``;
    the whole :meth:`ClosedLoop.step` (plus the state, the law, its mass solve, the rank check);
    the run driver with the recorder alone (the compiled block where it applies)."""
    m, n = arm.model, case.steps
    d = initial_data(case, arm)
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step1(m, d)
        mujoco.mj_step2(m, d)
    t1 = time.perf_counter()
    loop = ClosedLoop(arm, case)
    t2 = time.perf_counter()
    for _ in range(n):
        loop.step()
    t3 = time.perf_counter()
    loop = ClosedLoop(arm, case)
    recorded = driver.run(loop, n, probes=(StepRows(loop, block=driver.BLOCK_STEPS),))
    return {"split step": t1 - t0, "+ law, per step (step)": t3 - t2, "+ recording (driver)": recorded}


def control_seconds(arm, case, calls: int) -> float:
    """Wall time of one :meth:`ClosedLoop.control` [s] (a typical state: after 1 s of the run)."""
    loop = ClosedLoop(arm, case)
    for _ in range(round(1.0 / case.timestep_s)):
        loop.step()
    mujoco.mj_forward(arm.model, loop.data)
    t0 = time.perf_counter()
    for _ in range(calls):
        loop.control()
    return (time.perf_counter() - t0) / calls


def sensors_main(case, repeats: int) -> None:
    """``--sensors``: the case with its sensors against the same case without them, and bare stepping."""
    ideal = case.replace(sensors=IDEAL)
    arms = {"with sensors": build_model(case), "without sensors": build_model(ideal)}
    cases = {"with sensors": case, "without sensors": ideal}
    for name, c in cases.items():
        simulate(c.replace(duration_s=1.0), arm=arms[name])   # warm-up (compiles or loads the law)
    bare: list[float] = []
    wall: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        bare.append(bare_seconds(arms["with sensors"], case))
        for name, c in cases.items():
            wall[name].append(simulate(c, arm=arms[name], record_every=c.steps).summary.wall_time_s)
    b = statistics.median(bare)
    print(f"case {case.name}: {case.steps} steps of h = {case.timestep_s} s, median of {repeats}")
    print(f"  bare mj_step          {b:7.3f} s  ({b / case.steps * 1e6:6.2f} us/step)")
    for name, seconds in wall.items():
        s = statistics.median(seconds)
        print(f"  {name:21s} {s:7.3f} s  ({s / case.steps * 1e6:6.2f} us/step)  ratio to bare {s / b:.2f}")
    pairs = [x / y for x, y in zip(wall["with sensors"], wall["without sensors"], strict=True)]
    print(f"  with / without sensors: median {statistics.median(pairs):.3f}, min {min(pairs):.3f}, "
          f"max {max(pairs):.3f} (per repeat)")


def main() -> None:
    parser = argparse.ArgumentParser(description="closed-loop run vs bare mj_step, same model and process",
                                     allow_abbrev=False)
    parser.add_argument("--case", default=None,
                        help="shipped case name or case file (default: paper; with --sensors: paper-real)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time per run [s]")
    parser.add_argument("--sensors", action="store_true", help="the case's sensors against the same case without")
    args = parser.parse_args()
    if args.repeats < 1 or not args.duration > 0.0:
        parser.error(f"--repeats must be >= 1 and --duration > 0, got {args.repeats} and {args.duration:g}")
    case = load_case(args.case or ("paper-real" if args.sensors else "paper")).replace(duration_s=args.duration)
    if args.sensors:
        sensors_main(case, args.repeats)
        return
    arm = build_model(case)
    simulate(case.replace(duration_s=1.0), arm=arm)  # warm-up (the same model: duration is not in it)
    bare, loop, total = [], [], []
    stages: dict[str, list[float]] = {}
    for _ in range(args.repeats):
        bare.append(bare_seconds(arm, case))
        for name, seconds in staged_seconds(arm, case).items():
            stages.setdefault(name, []).append(seconds / bare[-1])
        t0 = time.perf_counter()
        r = simulate(case, arm=arm)
        total.append(time.perf_counter() - t0)
        loop.append(r.summary.wall_time_s)
    n = case.steps
    pairs = [x / y for x, y in zip(loop, bare, strict=True)]   # each repeat's loop against its own bare
    b, lp, tt = statistics.median(bare), statistics.median(loop), statistics.median(total)
    law = control_seconds(arm, case, 2000)
    print(f"case {case.name}: {n} steps of h = {case.timestep_s} s, median of {args.repeats}")
    print(f"  bare mj_step           {b:7.3f} s  ({b / n * 1e6:6.2f} us/step)")
    print(f"  closed loop (stepping) {lp:7.3f} s  ({lp / n * 1e6:6.2f} us/step)  ratio {lp / b:.2f}"
          f"  (per repeat: median {statistics.median(pairs):.2f}, min {min(pairs):.2f})")
    print(f"  simulate() end to end  {tt:7.3f} s  ({tt / n * 1e6:6.2f} us/step)  ratio {tt / b:.2f}")
    print(f"  control alone                    ({law * 1e6:6.2f} us/call)  ratio {law / (b / n):.2f}")
    print("  where a step goes (ratios to the bare stepping of the same repeat, median):")
    for name, ratios in stages.items():
        print(f"    {name:22s} {statistics.median(ratios):5.2f}")
    print(f"    {'+ reductions (simulate)':22s} {statistics.median(pairs):5.2f}")


if __name__ == "__main__":
    main()
