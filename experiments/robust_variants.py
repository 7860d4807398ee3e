"""Which half of ``robust = true`` does what (docs/robustness.md, "Which combination"): per error
set, with ``--force-law contact``, the braced run on the model identified from the sensors with
the observer off, the observer on the model as written, and both (what ``robust = true`` runs);
one identification per set, shared by its three runs.

    python experiments/robust_variants.py [--duration S]

Prints a Markdown table: mean and max f_n − f_nd after 3 s [N], hand rms [mm], E*_sum [J].
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import bracemj.engine.simulate as sim
from bracemj.cli.main import build_parser, case_from_args
from bracemj.engine.identify import identify
from bracemj.errors import ContactLostWarning

#: The error sets of docs/robustness.md ("Against the targets"), as `bracemj simulate` options.
SETS = {
    "paper-real": "--case paper-real",
    "B": "--plant mass_scale=0.95 --plant inertia_scale=0.9 --plant resistance_scale=0.9 --plant surface_tilt_deg=-0.5 "
         "--plant friction=0.3 --plant load_kg=0.1 --plant damping_Nms_per_rad=0.05 "
         "--sensors encoder_counts_per_rev=8000 --sensors current_noise_A=0.05 --sensors control_period_s=0.001 "
         "--sensors delay_periods=2 --sensors velocity_filter_Hz=30",
    "C": "--plant mass_scale=1.05 --plant motorconst_scale=1.03 --plant frictionloss_Nm=0.05 "
         "--plant surface_shift_m=0.002 --plant friction=0.7 --sensors encoder_counts_per_rev=1000 "
         "--sensors control_period_s=0.002 --sensors delay_periods=1 --sensors velocity_filter_Hz=20",
    "A": "--plant mass_scale=1.05 --plant motorconst_scale=1.03 --plant frictionloss_Nm=0.05 "
         "--plant surface_shift_m=0.002 --plant friction=0.7 --sensors encoder_counts_per_rev=500 "
         "--sensors control_period_s=0.002 --sensors delay_periods=1 --sensors velocity_filter_Hz=10",
}


def _row(name: str, variant: str, summary) -> str:
    b = summary.braces[0]
    return (f"| {name} | {variant} | {b.normal_force_error_mean_after_3s_N:+.2f} | "
            f"{b.normal_force_error_max_after_3s_N:.2f} | {1e3 * summary.hand_error_rms_after_3s_m:.2f} | "
            f"{summary.energy_after_3s_J:.1f} | {summary.status} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--duration", type=float, default=30.0, help="each braced run's simulated time [s]")
    args = parser.parse_args()
    warnings.simplefilter("ignore", ContactLostWarning)
    print("| set | variant | mean f err [N] | max f err [N] | hand rms [mm] | E*_sum [J] | status |")
    print("|---|---|---|---|---|---|---|")
    for name, options in SETS.items():
        argv = ["simulate", *options.split(), "--force-law", "contact", "--duration", str(args.duration)]
        case = case_from_args(build_parser().parse_args(argv))
        found = identify(case)
        print(_row(name, "identified, no observer", sim.simulate(case.replace(model=found.corrections)).summary))
        as_written = sim.identify
        sim.identify = lambda c, found=found: dataclasses.replace(found, corrections=c.model)   # on the MJCF's model
        try:
            print(_row(name, "observer only", sim.simulate(case.replace(robust=True)).summary))
        finally:
            sim.identify = as_written
        print(_row(name, "both (robust = true)", sim.simulate(case.replace(robust=True)).summary), flush=True)


if __name__ == "__main__":
    main()
