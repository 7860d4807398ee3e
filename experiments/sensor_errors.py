"""What the ``paper-real`` sensors make of the exact paper run (docs/robot.md).

Runs the paper case with the plant's exact state (today's run), then feeds every recorded
sample (one per physics step, 1 kHz) through :class:`bracemj.core.sensors.SensorChain` with the
``[sensors]`` table of ``bracemj/cases/paper-real.toml`` and each velocity filter corner given, and prints,
per joint after 3 s, the rms and max error of the angle, the velocity and the current readings.
The readings do not act on the run here: this is the sensors' error on the exact trajectory.

    python experiments/sensor_errors.py [--filter-hz F ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from bracemj.core.case import SETTLE_TIME_S, paper_case
from bracemj.core.model import build_model
from bracemj.core.sensors import SensorChain, Sensors
from bracemj.engine.simulate import simulate

PAPER_REAL = Path(__file__).resolve().parent.parent / "bracemj" / "cases" / "paper-real.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--filter-hz", type=float, nargs="+", default=[5.0, 20.0, 50.0],
                        help="velocity filter corners to try [Hz] (default: 5 20 50)")
    args = parser.parse_args()
    if any(not f > 0.0 for f in args.filter_hz):
        parser.error(f"--filter-hz must be > 0, got {args.filter_hz}")
    base = Sensors.from_dict(tomllib.loads(PAPER_REAL.read_text())["sensors"])
    case = paper_case()
    series = simulate(case).series
    q, qdot, current = series["q_rad"], series["qdot_rad_per_s"], series["current_A"]
    after = series["t_s"] >= SETTLE_TIME_S
    gear = build_model(case).gear
    print(f"true velocity rms after {SETTLE_TIME_S:g} s [rad/s]: {np.sqrt((qdot[after] ** 2).mean(axis=0))}")
    for f in args.filter_hz:
        sensors = dataclasses.replace(base, velocity_filter_Hz=f)
        chain = SensorChain(sensors=sensors, timestep_s=case.timestep_s, gear_ratio=gear, n=len(case.joints))
        readings = [chain.measure(q[k], current[k]) for k in range(len(q))]
        print(f"velocity filter {f:g} Hz")
        for i, (name, true) in enumerate((("angle [rad]", q), ("velocity [rad/s]", qdot), ("current [A]", current))):
            error = (np.stack([r[i] for r in readings]) - true)[after]
            print(f"  {name:17s} error rms {np.sqrt((error**2).mean(axis=0))}  max {np.abs(error).max(axis=0)}")


if __name__ == "__main__":
    main()
