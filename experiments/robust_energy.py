"""Where the energy of an error set goes (docs/robustness.md, "Where C's energy goes"): per run of
one set (``--force-law contact``, 30 s, the figures after 3 s) E*_sum per joint, split into the
copper loss R I² and the mechanical work k K q̇ I, the copper of the current's part above
:data:`NOISE_HZ` (the torque noise the sensors put into the motors), the brace force error and the
observer's correction of f_nd; and the model the identification found beside the plant.

The runs separate the plant from the sensors and the mitigation:

- the exact arm (the issue's reference);
- the plant with its exact model and ideal sensors (:func:`plant_reference`: the energy the plant
  itself needs for the task under this law);
- the same at the mean brace force the set reaches without ``--robust`` (what pressing harder saves);
- the plant with its exact model and the set's sensors, without and with ``--robust``;
- the plant with ideal sensors and ``--robust`` (the model identified from exact readings);
- the set without and with ``--robust``;
- the exact arm with the set's sensors and ``--robust``.

    python experiments/robust_energy.py [--set C] [--duration S]

Prints two Markdown tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import warnings
from typing import ClassVar

import numpy as np
from robust_variants import SETS
from scipy import signal

import bracemj.engine.loop as loop_module
import bracemj.engine.simulate as sim
from bracemj.cli.main import build_parser, case_from_args
from bracemj.core.case import MODEL_REFUSED, Case
from bracemj.core.energy import step_energy
from bracemj.core.model import build_model
from bracemj.core.sensors import Sensors
from bracemj.engine.identify import identify
from bracemj.engine.observer import ForceObserver
from bracemj.errors import ContactLostWarning, ControllabilityLost, SimulationDiverged

#: Corner of the split of the motor current into its slow part (the task's torques: the circle's
#: 0.1 Hz and its harmonics, the hand task's 3 Hz) and the noise above it [Hz]; the
#: identification's smoothing corner (bracemj/engine/identify.py, SMOOTHING_HZ).
NOISE_HZ = 5.0
#: Order of the zero-phase Butterworth of the split (run forward and backward) [-].
NOISE_ORDER = 2
#: Start of the figures [s] (the summary's settling time).
SETTLE_S = 3.0


def plant_reference(case: Case) -> Case:
    """``case``'s plant controlled with its exact model and ideal sensors, without ``robust``: the
    ``[model]`` is the ``[plant]``'s inertial, joint and motor keys and the plant's hand load is the
    case's own (known to the model); the surfaces and the true mu stay the plant's (a ``[model]``
    cannot hold them: MODEL_REFUSED)."""
    plant = case.plant
    model = dataclasses.replace(plant, **{k: getattr(type(plant)(), k) for k in MODEL_REFUSED})
    return case.replace(model=model, plant=dataclasses.replace(plant, load_kg=0.0), sensors=Sensors(),
                        robust=False, load_kg=case.load_kg + plant.load_kg)


class _RecordingObserver(ForceObserver):
    """The run's :class:`ForceObserver`, keeping the commanded f_cmd of every control period [N]."""

    commands: ClassVar[list[float]] = []

    def update(self, current_A: np.ndarray) -> None:
        super().update(current_A)
        _RecordingObserver.commands.append(float(self.params.force[0, 0, 0]))


def _run(case: Case) -> tuple[sim.Result, float] | Exception:
    """The run and the mean correction f_cmd − f_nd after :data:`SETTLE_S` [N] (nan without observer),
    or the exception that stopped it (the contact lost, a divergence)."""
    _RecordingObserver.commands = []
    loop_module.ForceObserver = _RecordingObserver
    try:
        result = sim.simulate(case)
    except (ControllabilityLost, SimulationDiverged) as stop:
        return stop
    finally:
        loop_module.ForceObserver = ForceObserver
    commands = np.asarray(_RecordingObserver.commands)
    period = (case.sensors.control_period_s or case.timestep_s)
    late = commands[round(SETTLE_S / period):]
    correction = float(late.mean() - case.braces[0].force_N) if late.size else math.nan
    return result, correction


def energy_split(result: sim.Result) -> dict[str, np.ndarray | float]:
    """E* per joint [J], its copper R I² and mechanical k K q̇ I parts [J] (their sum is E* up to the
    windings' stored ½ L I² and the current's curvature within a step), the copper of the current
    above :data:`NOISE_HZ` [J] and that part's rms per joint [A], the law's torque above it (rms per
    joint [N m]), all after :data:`SETTLE_S` on the PLANT's motors, and E*_sum per lap of the
    trajectory from :data:`SETTLE_S` [J] (the last lap may be short)."""
    arm, x, h = build_model(result.case), result.series, result.case.timestep_s
    resistance, inductance, constant, gear = arm.resistance_ohm, arm.inductance_H, arm.motorconst_Nm_per_A, arm.gear
    t, current = x["t_s"], x["current_A"]
    late = t >= SETTLE_S - 0.5 * h
    before = np.vstack([np.zeros((1, current.shape[1])), current[:-1]])
    energy = step_energy(voltage_V=x["voltage_V"], current_before_A=before, current_after_A=current,
                         joint_velocity_rad_per_s=x["qdot_rad_per_s"], resistance_ohm=resistance,
                         inductance_H=inductance, motorconst_Nm_per_A=constant, gear=gear, timestep_s=h)
    copper = resistance * (before**2 + before * current + current**2) / 3.0 * h   # I linear over the step
    mechanical = gear * constant * x["qdot_rad_per_s"] * 0.5 * (before + current) * h
    sos = signal.butter(NOISE_ORDER, NOISE_HZ, fs=1.0 / h, output="sos")

    def above(y: np.ndarray) -> np.ndarray:
        return (y - signal.sosfiltfilt(sos, y, axis=0))[late]

    noise, torque_noise = above(current), above(x["torque_Nm"])
    lap = np.floor((t[late] - SETTLE_S + 0.5 * h) / result.case.trajectory.period_s).astype(int)
    return {"energy_J": energy[late].sum(axis=0), "copper_J": copper[late].sum(axis=0),
            "mechanical_J": mechanical[late].sum(axis=0), "noise_copper_J": (resistance * noise**2 * h).sum(),
            "noise_rms_A": np.sqrt((noise**2).mean(axis=0)),
            "torque_noise_rms_Nm": np.sqrt((torque_noise**2).mean(axis=0)),
            "lap_energy_J": np.bincount(lap, weights=energy[late].sum(axis=1))}


def _row(label: str, run: tuple[sim.Result, float] | Exception, reference_J: float) -> str:
    """One run's row of the table (:func:`energy_split`, the force errors, the correction), or where it stopped."""
    if isinstance(run, Exception):
        return f"| {label} | stops: {run} |"
    result, correction = run
    split, b = energy_split(result), result.summary.braces[0]
    e = float(split["energy_J"].sum())
    joints = ", ".join(f"{v:.0f}" for v in split["energy_J"])
    noise = ", ".join(f"{v:.2f}" for v in split["noise_rms_A"])
    torque = ", ".join(f"{v:.2f}" for v in split["torque_noise_rms_Nm"])
    laps = ", ".join(f"{v:.0f}" for v in split["lap_energy_J"])
    return (f"| {label} | {e:.1f} ({100 * (e / reference_J - 1):+.1f} %) | {joints} | {split['copper_J'].sum():.1f} | "
            f"{split['mechanical_J'].sum():.1f} | {split['noise_copper_J']:.1f} | {noise} | {torque} | {laps} | "
            f"{b.normal_force_error_mean_after_3s_N:+.2f} | {b.normal_force_error_max_after_3s_N:.2f} | "
            f"{'' if math.isnan(correction) else f'{correction:+.2f}'} |")


def _identified(case: Case) -> str:
    """The ``[model]`` the identification finds for ``case`` beside its ``[plant]`` (one Markdown table)."""
    found, plant = identify(case).corrections, case.plant
    names = [name for name, _ in found.body]
    truth = plant.body_corrections(names)
    lines = ["| parameter | plant | identified |", "|---|---|---|"]
    for name, body in found.body:
        true_scale = truth[name].mass_scale if name in truth else 1.0
        lines.append(f"| {name} mass_scale | {true_scale:.4f} | {body.mass_scale:.4f} |")
    for key in ("motorconst_scale", "resistance_scale", "inductance_scale"):
        lines.append(f"| {key} | {getattr(plant, key):.4f} | {getattr(found, key):.4f} |")
    for key in ("frictionloss_Nm", "damping_Nms_per_rad"):
        cells = [", ".join(f"{v:+.3f}" for v in c.joint_values(key, case.joints)) for c in (plant, found)]
        lines.append(f"| {key} (per joint) | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--set", choices=sorted(SETS), default="C", help="the error set (docs/robustness.md)")
    parser.add_argument("--duration", type=float, default=30.0, help="each run's simulated time [s] (> 3)")
    args = parser.parse_args()
    if not (math.isfinite(args.duration) and args.duration > SETTLE_S):
        parser.error(f"--duration must be a number > {SETTLE_S:g} s, got {args.duration:g}")
    warnings.simplefilter("ignore", ContactLostWarning)
    options = ["--force-law", "contact", "--duration", str(args.duration)]
    exact = case_from_args(build_parser().parse_args(["simulate", *options]))
    case = case_from_args(build_parser().parse_args(["simulate", *SETS[args.set].split(), *options]))
    reference = plant_reference(case)
    print(_identified(case), "\n", flush=True)
    print("| run | E*_sum [J] (vs the plant's reference) | E* per joint [J] | copper [J] | mechanical [J] | "
          f"copper above {NOISE_HZ:g} Hz [J] | current rms above {NOISE_HZ:g} Hz [A] | the law's torque rms above "
          f"{NOISE_HZ:g} Hz [N m] | E*_sum per lap [J] | mean f err [N] | max f err [N] | f_cmd − f_nd [N] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    ref = _run(reference)
    ref_J = ref[0].summary.energy_after_3s_J
    plain = _run(case)
    pressed = 0.0 if isinstance(plain, Exception) else plain[0].summary.braces[0].normal_force_error_mean_after_3s_N
    runs = (("exact arm", exact), ("the plant, its exact model, ideal sensors", ref),
            (f"the same at f_nd {pressed:+.2f} N (the set's mean force without --robust)",
             reference.replace_brace(0, force_N=reference.braces[0].force_N + pressed)),
            ("the plant, its exact model, the set's sensors", reference.replace(sensors=case.sensors)),
            ("the same, --robust", reference.replace(sensors=case.sensors, robust=True)),
            ("the plant, ideal sensors, --robust (the model identified)", case.replace(sensors=Sensors(), robust=True)),
            (args.set, plain), (f"{args.set} --robust", case.replace(robust=True)),
            ("exact arm, the set's sensors, --robust", exact.replace(sensors=case.sensors, robust=True)))
    for label, run in runs:
        print(_row(label, _run(run) if isinstance(run, Case) else run, ref_J), flush=True)


if __name__ == "__main__":
    main()
