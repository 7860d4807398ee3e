"""The energy floor over the bracing positions beside the paper's and the optimal controller's
sweeps.

For each curve (a centre and a hand load) and each bracing position of the paper's grid
(0.20 ... 1.00 m), runs the paper's controller and ``--controller optimal`` for 30 s with the
batched engine, computes the floor's three variants (``bracemj floor``), and writes

- ``OUT/floor_vs_sweep.json`` and ``OUT/floor_vs_sweep.md`` (the table per curve: E* of each
  controller and floor, the best brace of each, the optimal controller's share of the paper's);
- ``DOCS/floor_<centre><load>.png``: E* against the bracing position, one figure per curve.

A third series runs the optimal controller with MuJoCo's ``impratio`` at 100 (the models are
compiled as usual, then that one option is set), where the table's soft friction creeps
about 100 times less: the floor assumes a sticking table that does not creep.

Finished runs and floors are cached in ``--cache`` (one JSON per case, shared with
``experiments/readings.py``), so a rerun only computes what is missing.

    python experiments/floor_vs_sweep.py [--out DIR] [--docs DIR] [--curves B:0,A:1.2] [--nthread N]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from bracemj.atomic import atomic_write_bytes
from bracemj.core.case import Case, paper_case
from bracemj.errors import CaseError
from bracemj.studies.floor import energy_floor
from bracemj.studies.sweep import sweep_status

#: The paper's centres (Sec. 4.3) [m].
CENTRES = {"A": 0.8, "B": 0.9, "C": 1.0}
#: The paper's bracing positions y_d2 = y_2(0) (Fig. 9) [m].
BRACES = tuple(round(0.2 + 0.05 * i, 2) for i in range(17))
#: Instants per period of the floors (converged: 201 and 801 agree to 1e-5 J).
FLOOR_SAMPLES = 201
#: MuJoCo's frictional-to-normal impedance ratio of the third series: with 100 the soft
#: friction creeps about 100 times less than with the default 1 (closer to Coulomb sticking,
#: which the floor assumes), docs/floor.md.
STIFF_IMPRATIO = 100.0
#: The name of that series.
STIFF = "optimal, impratio 100"
#: The cache shared with experiments/readings.py (one JSON per run or floor).
CACHE = "bracemj_out/issue11_cache"


def grid_case(*, centre: str, load_kg: float, brace_m: float, controller: str = "paper", base: Case | None = None
              ) -> Case:
    """The paper's Sec. 4.3 run at one grid point (hand starting at the centre)."""
    base = paper_case() if base is None else base
    return (base.replace(load_kg=load_kg, controller=controller)
            .replace_trajectory(center_m=(0.0, CENTRES[centre], 0.5))
            .replace_brace(0, target_m=(0.0, brace_m, 0.0)))


def case_key(case: Case, tag: str = "") -> str:
    """A file name for a case's cached result (the case's full description, hashed)."""
    text = json.dumps({"case": case.to_dict(), "tag": tag}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def cached(cache: Path, keys: Sequence[str], compute: Callable[[list[int]], list[dict]]) -> list[dict]:
    """The cached entries for ``keys``; the missing ones computed (by index) and stored."""
    cache.mkdir(parents=True, exist_ok=True)
    missing = [i for i, k in enumerate(keys) if not (cache / f"{k}.json").is_file()]
    if missing:
        for i, entry in zip(missing, compute(missing), strict=True):
            atomic_write_bytes(cache / f"{keys[i]}.json", (json.dumps(entry) + "\n").encode())
    return [json.loads((cache / f"{k}.json").read_text()) for k in keys]


def run_summaries(cases: Sequence[Case], *, cache: Path, nthread: int, impratio: float | None = None) -> list[dict]:
    """summary.json of every case (batched engine), cached; ``impratio`` overrides MuJoCo's
    frictional-to-normal impedance ratio of the compiled models (default: the model's, 1)."""
    from bracemj.engine.batch import ModelCache, run_batch

    def compute(idx: list[int]) -> list[dict]:
        models = ModelCache()
        if impratio is not None:
            for i in idx:
                models.arm(cases[i]).model.opt.impratio = impratio
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return [s.to_dict() for s in run_batch([cases[i] for i in idx], nthread=nthread, models=models)]

    tag = "" if impratio is None else f"impratio={impratio:g}"
    return cached(cache, [case_key(c, tag) for c in cases], compute)


def floor_or_none(case: Case) -> dict:
    """floor.json of a case, or ``{"unreachable": why}`` where the circle leaves the arm's reach."""
    try:
        return energy_floor(case, samples_per_period=FLOOR_SAMPLES).to_dict()
    except CaseError as exc:
        return {"unreachable": str(exc)}


def floors(cases: Sequence[Case], *, cache: Path) -> list[dict]:
    """floor.json of every case (or why it has none), cached."""
    return cached(cache, [case_key(c, "floor") for c in cases], lambda idx: [floor_or_none(cases[i]) for i in idx])


def floor_energy(floor: dict, variant: str) -> float | None:
    """E* of a floor's variant [J], None where the floor does not exist."""
    return None if "unreachable" in floor else floor["variants"][variant]["energy_J"]


def best(braces: Sequence[float], energies: Sequence[float | None]) -> tuple[float | None, float | None]:
    """(brace, E*) of the smallest E* (None entries skipped)."""
    pairs = [(e, b) for b, e in zip(braces, energies, strict=True) if e is not None]
    if not pairs:
        return None, None
    e, b = min(pairs)
    return b, e


def ok_energy(summary: dict) -> float | None:
    """E* of a run that kept its contact after 3 s (the sweep's status "ok"), else None."""
    return summary["energy_after_3s_J"] if sweep_status(summary) == "ok" else None


def curve(centre: str, load: float, *, cache: Path, nthread: int) -> dict:
    """Every brace of one curve: both controllers' summaries and the floors."""
    cases = {ctrl: [grid_case(centre=centre, load_kg=load, brace_m=b, controller=ctrl) for b in BRACES]
             for ctrl in ("paper", "optimal")}
    runs = {ctrl: run_summaries(cs, cache=cache, nthread=nthread) for ctrl, cs in cases.items()}
    runs[STIFF] = run_summaries(cases["optimal"], cache=cache, nthread=nthread, impratio=STIFF_IMPRATIO)
    fl = floors(cases["paper"], cache=cache)
    out = {"centre": centre, "load_kg": load, "braces_m": list(BRACES)}
    for ctrl, summaries in runs.items():
        out[ctrl] = {"energy_J": [s["energy_after_3s_J"] for s in summaries],
                     "status": [sweep_status(s) for s in summaries],
                     "reachable": [s["trajectory_reachable"] for s in summaries],
                     "hand_error_max_m": [s["hand_error_max_after_3s_m"] for s in summaries],
                     "drift_max_m": [s["elbow_drift_max_m"] for s in summaries]}
    for variant in ("fixed", "normal", "cone"):
        out[f"floor_{variant}"] = {"energy_J": [floor_energy(f, variant) for f in fl]}
    return out


def table(curves: Sequence[dict]) -> str:
    """The markdown table: per curve, the best brace and E* of each controller and floor."""
    lines = ["| centre | M [kg] | paper: brace, E* [kJ] | optimal: brace, E* [kJ] | optimal / paper | "
             "floor fixed | floor normal | floor cone | optimal / cone floor | optimal, impratio 100 |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in curves:
        cells = {}
        for name in ("paper", "optimal", STIFF):
            cells[name] = best(c["braces_m"], [e if s == "ok" else None for e, s in
                                               zip(c[name]["energy_J"], c[name]["status"], strict=True)])
        for v in ("fixed", "normal", "cone"):
            cells[v] = best(c["braces_m"], c[f"floor_{v}"]["energy_J"])
        (bp, ep), (bo, eo) = cells["paper"], cells["optimal"]
        lines.append(f"| {c['centre']} | {c['load_kg']:g} | {bp:.2f}, {ep / 1e3:.3f} | {bo:.2f}, {eo / 1e3:.3f} | "
                     f"{eo / ep:.2f} | " + " | ".join(f"{cells[v][0]:.2f}, {cells[v][1] / 1e3:.3f}"
                                                      for v in ("fixed", "normal", "cone"))
                     + f" | {eo / cells['cone'][1]:.3f} | {cells[STIFF][0]:.2f}, {cells[STIFF][1] / 1e3:.3f} |")
    return "\n".join(lines)


def plot(c: dict, path: Path) -> None:
    """E* [kJ] against the bracing position: floors as lines, controllers as markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    y = np.asarray(c["braces_m"])
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    for v, style in (("fixed", ":"), ("normal", "--"), ("cone", "-")):
        ax.plot(y, np.asarray(c[f"floor_{v}"]["energy_J"], dtype=float) / 1e3, style, color="0.3",
                label=f"floor, {v}")
    for name, colour in (("paper", "tab:red"), ("optimal", "tab:blue"), (STIFF, "tab:green")):
        reach = np.asarray(c[name]["reachable"])                     # where the circle is out of reach: not drawn
        e = np.where(reach, np.asarray(c[name]["energy_J"], dtype=float), np.nan) / 1e3
        ok = np.asarray([s == "ok" for s in c[name]["status"]])
        lost = ~ok & reach
        marker = "s" if name == STIFF else "o"
        ax.plot(y[ok], e[ok], marker, ms=4 if name == STIFF else 6, color=colour, label=name)
        if lost.any():
            ax.plot(y[lost], e[lost], marker, mfc="none", color=colour, label=f"{name}, contact lost after 3 s")
    ax.set_xlabel("bracing position y_d2 [m]")
    ax.set_ylabel("E*_sum (3 s to 30 s) [kJ]")
    title = f"centre {c['centre']} ({CENTRES[c['centre']]:g}, 0.5) m, hand load {c['load_kg']:g} kg"
    out_of_reach = [b for b, r in zip(y, c["paper"]["reachable"], strict=True) if not r]
    if out_of_reach:
        title += f"\n(circle out of reach at y_d2 = {', '.join(f'{b:.2f}' for b in out_of_reach)} m: not drawn)"
    ax.set_title(title, fontsize=10)
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_curves(text: str) -> list[tuple[str, float]]:
    """``B:0,A:1.2`` -> [("B", 0.0), ("A", 1.2)]."""
    out = []
    for part in text.split(","):
        centre, _, load = part.partition(":")
        if centre not in CENTRES or not load:
            raise SystemExit(f"--curves: each entry is CENTRE:LOAD with CENTRE in {sorted(CENTRES)}, got {part!r}")
        out.append((centre, float(load)))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--out", default="bracemj_out/floor_vs_sweep", help="output and cache folder")
    parser.add_argument("--docs", default="docs", help="folder of the figures (default: docs)")
    parser.add_argument("--curves", default="B:0,A:1.2", help="CENTRE:LOAD,... (default: B:0,A:1.2)")
    parser.add_argument("--cache", default=CACHE, help=f"cache of runs and floors (default: {CACHE})")
    parser.add_argument("--nthread", type=int, default=0, help="MuJoCo batch threads (default: all CPUs)")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    curves = [curve(c, m, cache=Path(args.cache), nthread=args.nthread) for c, m in parse_curves(args.curves)]
    for c in curves:
        plot(c, Path(args.docs) / f"floor_{c['centre']}{c['load_kg']:g}.png")
    text = table(curves)
    atomic_write_bytes(out / "floor_vs_sweep.json", (json.dumps(curves, indent=1) + "\n").encode())
    atomic_write_bytes(out / "floor_vs_sweep.md", (text + "\n").encode())
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
