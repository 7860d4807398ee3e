"""The readings study: the paper's controller under each alternative reading of
what the paper leaves open, with the energy floor of each reading beside it.

Readings (:data:`READINGS`; the project's defaults do not change, this is an explanation):

- ``default``: the project's reading (docs/parameters.md);
- ``kv-current``: Eq. 25's K_v read as an ideal current drive, v = R I_d + K k qdot + L dI_d/dt
  with I_d = tau / (k K) (back-EMF and winding lag compensated; the motor delivers tau);
- ``fnd-load``: f_nd grows with the hand load, f_nd = 30 N + M g (the table takes the load);
- ``dm-joint``: the reducer friction d_m on the joint side (0.1 instead of 0.9 N m s/rad);
- ``mu-0``: a frictionless table, as in the paper's Eq. 22 (the table gives f_n only);
- ``mass-tip``: each link's mass at its distal end (point masses) instead of uniform rods;
- ``mass-root``: each link's mass at its own joint (the other bracket of the distribution);
- combinations of the above that move the figures most.

Grid: centres A and B, loads 0, 0.6 and 1.2 kg, the paper's 17 bracing positions, 30 s, the
hand starting at the centre (the paper's Sec. 4.3); R2's hand error is read at the Sec. 4.1
case (centre B, M = 0, brace 0.4, start 5 of Fig. 5: after 3 s the error is the steady
tracking error, the same from every start, docs/results.md). Writes ``OUT/readings.json`` and
``OUT/readings.md``; runs and floors are cached with ``experiments/floor_vs_sweep.py``'s.

    python experiments/readings.py [--out DIR] [--readings default,kv-current,...] [--nthread N]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from floor_vs_sweep import BRACES, CACHE, best, floor_energy, floors, grid_case, ok_energy, run_summaries

from bracemj.atomic import atomic_write_bytes
from bracemj.core.case import Case, paper_case
from bracemj.core.files import mjcf_dir
from bracemj.law.build import register_controller
from bracemj.law.controller import Command, MassSolver, PaperController, State
from bracemj.law.optimal import MotorDrive
from bracemj.law.tasks import Task
from bracemj.studies.sweep import sweep_status

#: Gravity [m/s^2] (the case's).
G_M_PER_S2 = 9.81
#: The paper's figures (docs/results.md): R2's bound [m], optimal S [m] and E*min [kJ] per load [kg].
PAPER_R2_M = 0.019
PAPER_S_M = {0.0: 0.40, 0.6: 0.25, 1.2: 0.15}
PAPER_EMIN_KJ = {0.0: 0.8, 0.6: 2.0, 1.2: 3.8}
LOADS = (0.0, 0.6, 1.2)
CENTRES = ("A", "B")
#: The Sec. 4.1 case of R2: centre B, M = 0, y_d2 = 0.4 m.
R2_POINT = ("B", 0.0, 0.4)


class CurrentDrivenPaper(PaperController):
    """The paper's torque law (Eqs. 23-24) with the voltage of an ideal current drive
    (:class:`bracemj.law.optimal.MotorDrive`) instead of v = K_v tau."""

    drive: MotorDrive

    @classmethod
    def for_cases(cls, cases: Sequence[Case], *, tasks: Sequence[Task], voltage_gain_V_per_Nm) -> CurrentDrivenPaper:
        """The paper's controller of the batch, with the cases' motor drive."""
        out = super().for_cases(cases, tasks=tasks, voltage_gain_V_per_Nm=voltage_gain_V_per_Nm)
        out.drive = MotorDrive.for_cases(cases)
        return out

    def __call__(self, state: State, solve_mass: MassSolver) -> Command:
        """The paper's torque, the drive's voltage."""
        cmd = super().__call__(state, solve_mass)
        return cmd._replace(voltage_V=self.drive.voltage(time_s=state.time_s, torque_Nm=cmd.torque_Nm,
                                                         qvel=state.qvel))


#: The registry name of :class:`CurrentDrivenPaper` (registered for this study only).
CURRENT_DRIVEN = "paper-current-drive"
register_controller(CURRENT_DRIVEN, CurrentDrivenPaper, description="the paper's law with the motor drive of a study")


def point_mass_mjcf(folder: Path, *, along_m: float) -> Path:
    """The shipped scene with each link's mass a point ``along_m`` from its joint along the
    link (0.5: at its distal end, 0: at its own joint), written to ``folder``; returns the
    scene's path."""
    folder.mkdir(parents=True, exist_ok=True)
    src = mjcf_dir()
    arm = (src / "arm.xml").read_text()
    arm, count = re.subn(r'<inertial pos="0 0\.25 0" mass="1\.0" diaginertia="[^"]*"/>',
                         f'<inertial pos="0 {along_m:g} 0" mass="1.0" diaginertia="1e-9 1e-9 1e-9"/>', arm)
    if count != 4:
        raise SystemExit(f"point masses: expected the 4 link inertials of {src / 'arm.xml'}, found {count}")
    (folder / "arm.xml").write_text(arm)
    (folder / "scene.xml").write_text((src / "scene.xml").read_text())
    return folder / "scene.xml"


@dataclasses.dataclass(frozen=True)
class Reading:
    """One reading: what it changes in a grid case.

    Attributes:
        name: Its key.
        doc: One line.
        apply: Case -> case (the load is already set).
    """

    name: str
    doc: str
    apply: Callable[[Case], Case]


def _fnd_load(case: Case) -> Case:
    return case.replace_brace(0, force_N=30.0 + case.load_kg * G_M_PER_S2)


def _compose(*parts: Callable[[Case], Case]) -> Callable[[Case], Case]:
    def apply(case: Case) -> Case:
        for part in parts:
            case = part(case)
        return case
    return apply


def readings(work: Path) -> dict[str, Reading]:
    """Every reading (``mass-tip`` writes its MJCF under ``work``)."""
    tip = str(point_mass_mjcf(work / "mjcf_mass_tip", along_m=0.5))
    root = str(point_mass_mjcf(work / "mjcf_mass_root", along_m=0.0))
    single = {
        "default": ("the project's reading", lambda c: c),
        "kv-current": ("ideal current drive: v = R I_d + K k qdot + L dI_d/dt", lambda c: c.replace(
            controller=CURRENT_DRIVEN)),
        "fnd-load": ("f_nd = 30 N + M g", _fnd_load),
        "dm-joint": ("d_m on the joint side", lambda c: c.replace(reducer_friction_side="joint")),
        "mu-0": ("frictionless table", lambda c: c.replace_brace(0, friction=0.0)),
        "mass-tip": ("link masses at their distal ends", lambda c: c.replace(mjcf=tip, base_dir=None)),
        "mass-root": ("link masses at their own joints (a bracket)", lambda c: c.replace(mjcf=root, base_dir=None)),
    }
    out = {k: Reading(k, doc, f) for k, (doc, f) in single.items()}
    for combo in ("kv-current+mu-0", "kv-current+dm-joint", "kv-current+dm-joint+mu-0", "kv-current+fnd-load+mu-0"):
        parts = combo.split("+")
        out[combo] = Reading(combo, " and ".join(out[p].doc for p in parts), _compose(*(out[p].apply for p in parts)))
    return out


def study(reading: Reading, *, cache: Path, nthread: int) -> dict:
    """The grid of one reading: E* per brace for each centre and load, and its floors."""
    result: dict = {"reading": reading.name, "doc": reading.doc, "curves": []}
    for centre in CENTRES:
        for load in LOADS:
            cases = [reading.apply(grid_case(centre=centre, load_kg=load, brace_m=b, base=paper_case()))
                     for b in BRACES]
            runs = run_summaries(cases, cache=cache, nthread=nthread)
            fl = floors([c.replace(controller="paper") for c in cases], cache=cache)
            result["curves"].append({
                "centre": centre, "load_kg": load,
                "energy_J": [ok_energy(s) for s in runs], "status": [sweep_status(s) for s in runs],
                "hand_error_max_m": [s["hand_error_max_after_3s_m"] for s in runs],
                **{f"floor_{v}_J": [floor_energy(f, v) for f in fl] for v in ("fixed", "normal", "cone")},
            })
    return result


def figures(result: dict) -> dict:
    """The table's figures of one reading."""
    out: dict = {"reading": result["reading"]}
    for c in result["curves"]:
        key = f"{c['centre']}{c['load_kg']:g}"
        brace, energy = best(BRACES, c["energy_J"])
        centre_y = {"A": 0.8, "B": 0.9}[c["centre"]]
        out[f"S_{key}"] = None if brace is None else round(centre_y - brace, 2)
        out[f"Emin_{key}_kJ"] = None if energy is None else energy / 1e3
        for v in ("fixed", "cone"):
            out[f"floor_{v}_{key}_kJ"] = best(BRACES, c[f"floor_{v}_J"])[1] / 1e3
        if (c["centre"], c["load_kg"]) == R2_POINT[:2]:
            out["R2_hand_error_m"] = c["hand_error_max_m"][BRACES.index(R2_POINT[2])]
    return out


def table(rows: Sequence[dict]) -> str:
    """Markdown: per reading, R2's error, optimal S and E*min (A/B) per load, each beside the
    paper's, and the floors' minima (B)."""
    def pair(r, name, fmt):
        vals = [r.get(f"{name.format(c)}") for c in CENTRES]
        return "/".join("-" if v is None else format(v, fmt) for v in vals)

    head = (["reading", f"R2 max e [m] (paper < {PAPER_R2_M})"]
            + [f"S M={m:g} A/B (paper {PAPER_S_M[m]:.2f})" for m in LOADS]
            + [f"E*min M={m:g} A/B [kJ] (paper {PAPER_EMIN_KJ[m]})" for m in LOADS]
            + [f"floor fixed / cone M={m:g}, B [kJ]" for m in LOADS])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["reading"], f"{r['R2_hand_error_m']:.4f}"]
        cells += [pair(r, "S_{}" + f"{m:g}", ".2f") for m in LOADS]
        cells += [pair(r, "Emin_{}" + f"{m:g}_kJ", ".2f") for m in LOADS]
        cells += [f"{r[f'floor_fixed_B{m:g}_kJ']:.2f} / {r[f'floor_cone_B{m:g}_kJ']:.2f}" for m in LOADS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--out", default="bracemj_out/readings", help="output folder")
    parser.add_argument("--cache", default=CACHE, help=f"cache of runs and floors (default: {CACHE})")
    parser.add_argument("--readings", default=None, help="comma-separated names (default: all)")
    parser.add_argument("--nthread", type=int, default=0, help="MuJoCo batch threads (default: all CPUs)")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    every = readings(out)
    names = list(every) if args.readings is None else args.readings.split(",")
    unknown = sorted(set(names) - set(every))
    if unknown:
        raise SystemExit(f"--readings: unknown {unknown}; valid: {sorted(every)}")
    results = []
    for name in names:
        results.append(study(every[name], cache=Path(args.cache), nthread=args.nthread))
        rows = [figures(r) for r in results]
        atomic_write_bytes(out / "readings.json", (json.dumps({"results": results, "figures": rows}, indent=1)
                                                   + "\n").encode())
        atomic_write_bytes(out / "readings.md", (table(rows) + "\n").encode())
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
