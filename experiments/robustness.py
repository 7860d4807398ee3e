"""What each error of a real robot, alone, does to the brace force, the hand error and the energy
(docs/robustness.md).

Runs the paper case (``paper``) with one ``[plant]`` or ``[sensors]`` key set at a time over a
realistic range (the ranges bracket ``paper-real``'s values, docs/robot.md), each run
``--duration`` long (default 10 s, to finish on a shared machine: the figures are after 3 s, so
a 10 s run has 7 s of them), and writes

- ``docs/figures/robustness.json``: every run's figures;
- ``docs/robustness.png``: per error, the brace's mean and max force error, the hand error and
  E*_sum against the error's size;
- a Markdown table on stdout (docs/robustness.md holds it): each error's force-error slope per
  unit of error, at its largest value, and which hurts the brace force most.

    python experiments/robustness.py [--duration S] [--robust]

``--robust`` runs every case with ``robust = true`` (the identification of the model from the
sensors first, bracemj/engine/identify.py, then the force observer and the correction of f_nd,
bracemj/engine/observer.py) and writes ``robustness_robust.json`` and ``robustness_robust.png``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

from bracemj.cli.text import fmt
from bracemj.core.case import paper_case
from bracemj.core.plant import Corrections
from bracemj.core.sensors import Sensors
from bracemj.engine.simulate import simulate
from bracemj.errors import ContactLostWarning

ROOT = Path(__file__).resolve().parent.parent

#: (table, key, unit of the slope, values, the key's identity value): each swept alone.
ERRORS = (
    ("plant", "mass_scale", "1 %", (0.95, 0.98, 1.02, 1.05), 1.0),
    ("plant", "inertia_scale", "1 %", (0.9, 1.1, 1.2), 1.0),
    ("plant", "motorconst_scale", "1 %", (0.94, 0.97, 1.03), 1.0),
    ("plant", "resistance_scale", "1 %", (0.9, 1.05, 1.1, 1.2), 1.0),
    ("plant", "frictionloss_Nm", "0.1 N m", (0.05, 0.1, 0.2), 0.0),
    ("plant", "surface_shift_m", "1 mm", (-0.005, -0.002, 0.002), 0.0),
    ("plant", "surface_tilt_deg", "1 deg", (-0.5, 0.1, 0.5, 1.0), 0.0),
    ("plant", "friction", "0.1 of mu", (0.3, 0.4, 0.7), 0.5),
    ("plant", "load_kg", "0.1 kg", (0.1, 0.3), 0.0),
    ("sensors", "encoder_counts_per_rev", "x2 counts", (500, 2000, 8000), None),
    ("sensors", "current_noise_A", "10 mA", (0.01, 0.05), 0.0),
    ("sensors", "control_period_s", "1 ms", (0.002, 0.005), 0.001),
    ("sensors", "delay_periods", "1 period", (1, 2), 0),
)
#: How many of a key's units its value is (the slope's denominator): percent, mm, ...
UNITS = {"1 %": 0.01, "0.1 N m": 0.1, "1 mm": 0.001, "1 deg": 1.0, "0.1 of mu": 0.1, "0.1 kg": 0.1, "10 mA": 0.01,
         "1 ms": 0.001, "1 period": 1.0}


def figures(summary) -> dict[str, float]:
    """The run's figures: mean and max force error [N], hand error rms [m], E*_sum [J], status."""
    b = summary.braces[0]
    return {"force_error_mean_N": b.normal_force_error_mean_after_3s_N,
            "force_error_max_N": b.normal_force_error_max_after_3s_N,
            "hand_error_rms_m": summary.hand_error_rms_after_3s_m, "energy_after_3s_J": summary.energy_after_3s_J,
            "status": summary.status}


def run(case) -> dict[str, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)
        return figures(simulate(case, record_every=case.steps).summary)


def one_error(base, table: str, key: str, value) -> object:
    """``base`` with ``table.key = value`` alone (the delay with a 1 kHz controller)."""
    if table == "plant":
        return base.replace(plant=Corrections(**{key: value}))
    extra = {"control_period_s": base.timestep_s} if key == "delay_periods" else {}
    return base.replace(sensors=Sensors(**{key: value}, **extra))


def slope_row(table: str, key: str, unit: str, values, zero, rows: list[dict], exact: dict) -> str:
    """One line of the table: the force-error slopes per unit (the largest value against the exact run)."""
    far = max(rows, key=lambda r: abs(r["value"] - zero) if zero is not None else -r["value"])
    size = (abs(far["value"] - zero) / UNITS[unit]) if zero is not None else abs(np.log2(far["value"] / 2000.0)) or 1.0
    d_mean = far["force_error_mean_N"] - exact["force_error_mean_N"]
    d_max = far["force_error_max_N"] - exact["force_error_max_N"]
    d_hand = (far["hand_error_rms_m"] - exact["hand_error_rms_m"]) * 1e3
    d_e = (far["energy_after_3s_J"] / exact["energy_after_3s_J"] - 1.0) * 100
    cells = " | ".join(_signed(x / size) for x in (d_mean, d_max, d_hand, d_e))
    return f"| `{table}.{key}` | {', '.join(f'{v:g}' for v in values)} | {far['value']:g} | {unit} | {cells} |"


def _signed(x: float) -> str:
    """Three significant figures with a sign, never ``-0``."""
    text = fmt(x, figures=3)
    return text if text.startswith("-") or text == "0" else "+" + text


def draw(results: list[dict], exact: dict, out: Path, *, robust: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [f"{e[0]}.{e[1]}" for e in ERRORS]
    fig, axes = plt.subplots(4, len(names), figsize=(2.2 * len(names), 9), sharey="row", squeeze=False)
    rows = (("force_error_mean_N", "mean f_n - f_nd [N]", 1.0), ("force_error_max_N", "max |f_n - f_nd| [N]", 1.0),
            ("hand_error_rms_m", "hand error rms [mm]", 1e3), ("energy_after_3s_J", "E*_sum [J]", 1.0))
    for j, (table, key, _unit, _values, zero) in enumerate(ERRORS):
        mine = [r for r in results if r["error"] == f"{table}.{key}"]
        x = [r["value"] for r in mine]
        for i, (field, label, scale) in enumerate(rows):
            ax = axes[i, j]
            ax.plot(x, [r[field] * scale for r in mine], "o-")
            ax.axhline(exact[field] * scale, color="0.6", lw=0.8)
            if zero is not None:
                ax.axvline(zero, color="0.85", lw=0.8)
            if j == 0:
                ax.set_ylabel(label)
        axes[-1, j].set_xlabel(names[j], fontsize=8)
        if table == "sensors" and key == "encoder_counts_per_rev":
            for i in range(4):
                axes[i, j].set_xscale("log", base=2)
    law = "robust = true" if robust else "the paper's law"
    fig.suptitle(f"one error at a time on the paper case, {law} (grey: the exact robot, same law)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--duration", type=float, default=10.0, help="each run's simulated time [s] (> 3)")
    parser.add_argument("--robust", action="store_true", help="every run with robust = true")
    args = parser.parse_args()
    if not args.duration > 3.0:
        parser.error(f"--duration must be > 3 s (the figures are after 3 s), got {args.duration:g}")
    base = paper_case().replace(duration_s=args.duration, robust=args.robust)
    stem = "robustness_robust" if args.robust else "robustness"
    exact = run(base)
    results = []
    for table, key, _unit, values, _zero in ERRORS:
        for v in values:
            results.append({"error": f"{table}.{key}", "value": v, **run(one_error(base, table, key, v))})
            print(results[-1], flush=True)
    (ROOT / "docs" / "figures" / f"{stem}.json").write_text(
        json.dumps({"duration_s": args.duration, "exact": exact, "runs": results}, indent=1) + "\n")
    draw(results, exact, ROOT / "docs" / f"{stem}.png", robust=args.robust)
    print("| error | values | largest | unit | d mean f err [N/unit] | d max f err [N/unit] | "
          "d hand rms [mm/unit] | d E* [%/unit] |")
    print("|---|---|---|---|---|---|---|---|")
    for table, key, unit, values, zero in ERRORS:
        print(slope_row(table, key, unit, values, zero, [r for r in results if r["error"] == f"{table}.{key}"], exact))
    print(f"exact: {exact}")


if __name__ == "__main__":
    main()
