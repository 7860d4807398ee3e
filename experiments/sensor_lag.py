"""Why set A loses the brace (docs/robustness.md, "Set A: the lag of its velocity"): the growing
mode of A's run (its frequency and growth rate, from the plant's joint velocities), then A with
one of its sensor parts changed at a time, each run's velocity lag at that mode's frequency
(:func:`bracemj.core.sensors.velocity_lag_rad`: difference, filter, delay, hold) and its outcome,
and the filter corners that are stable against the noise they pass; ``--force-law contact``.

    python experiments/sensor_lag.py [--duration S]

Prints two Markdown tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import warnings

import numpy as np
from robust_variants import SETS
from scipy import signal

import bracemj.engine.simulate as sim
from bracemj.cli.main import build_parser, case_from_args
from bracemj.core.case import Case
from bracemj.core.model import build_model, site_plane_normal, task_axes
from bracemj.core.sensors import Sensors, velocity_lag_rad
from bracemj.engine.loop import ClosedLoop
from bracemj.errors import ContactLostWarning, ControllabilityLost, SimulationDiverged
from bracemj.law.build import initial_data
from bracemj.law.gains import task_inertia

#: The band the mode is looked for in [Hz]: above the hand task's 3 Hz (1 / (2 pi 52 ms)), below
#: the 2 ms period's Nyquist frequency's tenth.
MODE_BAND_HZ = (4.0, 25.0)
#: The window of A's trace the mode is measured in [s]: after the start-up, before the loss.
MODE_WINDOW_S = (1.0, 2.4)
#: The joint whose velocity shows the mode (joint 4: the hand's distal link) [-].
MODE_JOINT = 3
#: Zero padding of the periodogram (frequency resolution 1000 / 2^16 = 0.015 Hz at 1 kHz) [-].
NFFT = 2**16


def trace_velocity(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """The plant's time [s] and joint velocities [rad/s] of ``case`` stepped until its end or the loss."""
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    t, v = [], []
    try:
        for _ in range(case.steps):
            loop.step()
            t.append(loop.data.time)
            v.append(loop.data.qvel.copy())
    except (ControllabilityLost, SimulationDiverged):
        pass
    t, v = np.asarray(t), np.asarray(v)
    good = np.flatnonzero(np.diff(t) <= 0.0)   # MuJoCo resets the data after a divergence: cut there
    end = good[0] + 1 if good.size else len(t)
    return t[:end], v[:end]


def mode(t: np.ndarray, v: np.ndarray) -> tuple[float, float, float]:
    """The mode in :data:`MODE_WINDOW_S`: its frequency [Hz] (the periodogram's peak in
    :data:`MODE_BAND_HZ`), growth rate [1/s] (the slope of the log of the band's Hilbert envelope)
    and the band's rms at the window's start [rad/s]."""
    h = float(t[1] - t[0])
    sos = signal.butter(2, MODE_BAND_HZ, btype="band", fs=1.0 / h, output="sos")
    band = signal.sosfiltfilt(sos, v[:, MODE_JOINT])
    w = (t >= MODE_WINDOW_S[0]) & (t < min(MODE_WINDOW_S[1], t[-1] - 0.1))
    f, p = signal.periodogram(signal.detrend(band[w]), fs=1.0 / h, nfft=NFFT)
    inside = (f >= MODE_BAND_HZ[0]) & (f <= MODE_BAND_HZ[1])
    envelope = np.abs(signal.hilbert(band))[w]
    growth = float(np.polyfit(t[w], np.log(envelope), 1)[0])
    first = t[w] < t[w][0] + 0.2
    return float(f[inside][np.argmax(p[inside])]), growth, float(np.sqrt((band[w][first] ** 2).mean()))


def task_frequencies_Hz(case: Case) -> dict[str, float]:
    """The natural frequencies sqrt(K_p / Lambda) / (2 pi) at q0 [Hz] of the hand task and of the first
    brace's tangential task (along y, the paper's table), on the MJCF's arm (the contact law's
    current loop has its corner at the hand's: T_c = 1 / omega_h on a measured state)."""
    ideal = case.replace(plant=type(case.plant)(), model=type(case.model)(), sensors=Sensors())
    arm = build_model(ideal)
    data = initial_data(ideal, arm)
    hand = task_inertia(arm.model, data, site=arm.hand_site,
                        rows=task_axes(site_plane_normal(arm.model, data, arm.hand_site)))
    brace = case.braces[0]
    site = arm.model.site(brace.site).id
    along = task_inertia(arm.model, data, site=site, rows=np.array([[0.0, 1.0, 0.0]]))
    return {"hand": math.sqrt(case.trajectory.kp_N_per_m / hand) / (2 * math.pi),
            "brace (tangential)": math.sqrt(brace.kp_N_per_m / along) / (2 * math.pi)}


def outcome(case: Case) -> str:
    """The run's mean and max f_n − f_nd [N], hand rms [mm] and E*_sum [J] after 3 s, or where it
    stops (a time of a few ms is MuJoCo's reset of a state that diverged first)."""
    try:
        s = sim.simulate(case).summary
    except ControllabilityLost as stop:
        return f"stops at {stop.time_s:.3f} s"
    except SimulationDiverged:
        return "diverges"
    b = s.braces[0]
    return (f"{b.normal_force_error_mean_after_3s_N:+.2f}, {b.normal_force_error_max_after_3s_N:.2f}, "
            f"{1e3 * s.hand_error_rms_after_3s_m:.2f}, {s.energy_after_3s_J:.1f}"
            + ("" if s.status == "ok" else f" ({s.status})"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--duration", type=float, default=30.0, help="each run's simulated time [s] (> 3)")
    args = parser.parse_args()
    if not (math.isfinite(args.duration) and args.duration > 3.0):
        parser.error(f"--duration must be a number > 3 s, got {args.duration:g}")
    warnings.simplefilter("ignore", ContactLostWarning)

    def case_of(options: str) -> Case:
        argv = ["simulate", *options.split(), "--force-law", "contact", "--duration", str(args.duration)]
        return case_from_args(build_parser().parse_args(argv))

    a = case_of(SETS["A"])
    for name in ("A", "C"):
        traced = case_of(SETS[name]).replace(duration_s=min(args.duration, 5.0))
        found = mode(*trace_velocity(traced))
        if name == "A":
            f_mode = found[0]
        print(f"{name}'s band {MODE_BAND_HZ[0]:g}-{MODE_BAND_HZ[1]:g} Hz: peak {found[0]:.2f} Hz, growth "
              f"{found[1]:+.2f} /s, joint {MODE_JOINT + 1}'s rms {found[2]:.3f} rad/s at {MODE_WINDOW_S[0]:g} s")
    print()
    sensors = a.sensors
    variants = (("A", {}), ("1000 counts (C's)", {"encoder_counts_per_rev": 1000}),
                ("8000 counts", {"encoder_counts_per_rev": 8000}), ("20 Hz filter (C's)", {"velocity_filter_Hz": 20.0}),
                ("16 Hz filter", {"velocity_filter_Hz": 16.0}), ("14 Hz filter", {"velocity_filter_Hz": 14.0}),
                ("1 ms period", {"control_period_s": 0.001}), ("no delay", {"delay_periods": 0}),
                ("1 ms period, 13 Hz filter", {"control_period_s": 0.001, "velocity_filter_Hz": 13.0}),
                ("1 ms, no delay", {"control_period_s": 0.001, "delay_periods": 0}),
                ("the 10 Hz filter alone (1 ms, no delay, no encoder)",
                 {"control_period_s": None, "delay_periods": 0, "encoder_counts_per_rev": None}),
                ("1000 counts, 16 Hz filter", {"encoder_counts_per_rev": 1000, "velocity_filter_Hz": 16.0}),
                ("25 Hz filter", {"velocity_filter_Hz": 25.0}), ("30 Hz filter", {"velocity_filter_Hz": 30.0}))
    print(f"| A with | velocity lag at {f_mode:.1f} Hz [deg] | mean, max f err [N], hand rms [mm], E*_sum [J] | "
          "the same with --robust |")
    print("|---|---|---|---|")
    for label, change in variants:
        run = a.replace(sensors=dataclasses.replace(sensors, **change))
        lag = math.degrees(velocity_lag_rad(run.sensors, timestep_s=run.timestep_s, frequency_Hz=f_mode))
        print(f"| {label} | {lag:.1f} | {outcome(run)} | {outcome(run.replace(robust=True))} |", flush=True)
    for label, options in (("the exact arm", ""), ("C", SETS["C"]), ("paper-real", SETS["paper-real"]),
                           ("B", SETS["B"])):
        s = case_of(options).sensors if options else Sensors()
        lag = math.degrees(velocity_lag_rad(s, timestep_s=a.timestep_s, frequency_Hz=f_mode))
        print(f"| ({label}'s sensors) | {lag:.1f} | | |")
    print("\n| task | natural frequency at q0 [Hz] | velocity lag: exact arm, B, paper-real, C, A [deg] |")
    print("|---|---|---|")
    sets = [Sensors(), *(case_of(SETS[n]).sensors for n in ("B", "paper-real", "C", "A"))]
    for task, f in task_frequencies_Hz(a).items():
        lags = ", ".join(f"{math.degrees(velocity_lag_rad(x, timestep_s=a.timestep_s, frequency_Hz=f)):.1f}"
                         for x in sets)
        print(f"| {task} | {f:.2f} | {lags} |")
    half = a.replace_trajectory(kd_Ns_per_m=a.trajectory.kd_Ns_per_m / 2)
    print(f"\nA with the hand's K_d halved ({half.trajectory.kd_Ns_per_m:g} N s/m): {outcome(half)}; --robust: "
          f"{outcome(half.replace(robust=True))}; the exact arm with it: {outcome(case_of('--kd-hand 50'))}")


if __name__ == "__main__":
    main()
