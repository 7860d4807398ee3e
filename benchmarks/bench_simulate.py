"""Cost of one 30 s braced run against bare MuJoCo stepping of the same model.

Both are timed in this process, interleaved, several times; the machine is noisy, so the
ratio of medians is the figure to compare between runs, not the absolute times.

    python benchmarks/bench_simulate.py [--repeats 5] [--duration 30]

"closed loop" is :func:`bracemj.simulate` (controller every step, recording, energy and
Eq. 1 prediction); "bare" is ``mj_step`` on the same compiled model from the same initial
state with zero voltage.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from bracemj import Scenario, simulate
from bracemj.model import build_model, initial_data


def bare_seconds(arm, scenario: Scenario) -> float:
    """Wall time of ``scenario.steps`` bare ``mj_step`` calls [s]."""
    d = initial_data(arm, scenario)
    m, n = arm.model, scenario.steps
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description="closed-loop run vs bare mj_step, same model and process")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time per run [s]")
    args = parser.parse_args()
    scenario = Scenario(duration_s=args.duration)
    arm = build_model(scenario)
    simulate(scenario.replace(duration_s=1.0), arm=build_model(scenario.replace(duration_s=1.0)))  # warm-up
    bare, loop, total = [], [], []
    for _ in range(args.repeats):
        bare.append(bare_seconds(arm, scenario))
        t0 = time.perf_counter()
        r = simulate(scenario, arm=arm)
        total.append(time.perf_counter() - t0)
        loop.append(r.summary["wall_time_s"])
    n = scenario.steps
    b, lp, tt = statistics.median(bare), statistics.median(loop), statistics.median(total)
    print(f"{n} steps of h = {scenario.timestep_s} s, median of {args.repeats}")
    print(f"  bare mj_step           {b:7.3f} s  ({b / n * 1e6:5.2f} us/step)")
    print(f"  closed loop (stepping) {lp:7.3f} s  ({lp / n * 1e6:5.2f} us/step)  ratio {lp / b:.2f}")
    print(f"  simulate() end to end  {tt:7.3f} s  ({tt / n * 1e6:5.2f} us/step)  ratio {tt / b:.2f}")


if __name__ == "__main__":
    main()
