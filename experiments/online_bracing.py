"""The bracing position optimized while the arm runs, against the offline optimum.

The paper's arm, centre B (0.9, 0.5) m, brace starting at y = 0.25 m:

1. the offline optimum per load from the batched sweep (``run_batch``, y = 0.20 .. 1.00 m step
   0.05, 30 s, E* from 3 s) and the parabola through the grid minimum and its neighbours;
2. no load, 60 s: look-ahead and extremum seeking, the brace at the end against the optimum,
   the last period's energy against a fixed brace at the optimum (the same period);
3. ``--load-schedule "0:0,40:1.2"``, 120 s: the load estimate after the change, the brace at
   the end against the 1.2 kg optimum, and the captured share of the possible saving
   (E_stay - E_online) / (E_stay - E_oracle) over 3 s .. T, where "stay" keeps the starting
   brace and "oracle" starts at the 0 kg optimum and moves to the 1.2 kg one at 40 s (both with
   the same re-bracing motion and re-seating as the online runs).

Writes ``online_bracing.json`` into ``--out`` and the figures ``docs/online.png`` (the load
schedule) and ``docs/online_noload.png`` (``--figures``).

    python experiments/online_bracing.py [--out DIR] [--figures DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bracemj.atomic import atomic_path, atomic_write_text
from bracemj.core.case import paper_case
from bracemj.engine.batch import run_batch
from bracemj.online.load_schedule import LoadSchedule
from bracemj.online.optimizers import Planned, parabola_vertex
from bracemj.online.run import OnlineResult, run_online

START_Y_M = 0.25            # the starting brace of docs/online.md
GRID_Y_M = np.round(np.arange(0.20, 1.0001, 0.05), 3)   # the paper's Fig. 9 grid
LOADS_KG = (0.0, 1.2)
SWITCH_S, HEAVY_KG = 40.0, 1.2
SHORT_S, LONG_S = 60.0, 120.0
BRACE_TOL_M = 0.05          # the bound on the final brace (docs/online.md)
ENERGY_TOL = 0.03           # ... on the last period's energy
LOAD_TOL = 0.05             # ... on the load estimate
SHARE_MIN = 0.90            # ... on the captured share (look-ahead)
RECORD_EVERY = 10           # series samples for the figures (every 10 ms)


def offline_optimum() -> dict:
    """The sweep per load and its optimum (grid and parabola)."""
    base = paper_case()
    out = {}
    for load in LOADS_KG:
        cases = [base.replace(load_kg=load).replace_brace(0, target_m=(0.0, float(y), 0.0)) for y in GRID_Y_M]
        summaries = run_batch(cases)
        e = np.array([s.energy_after_3s_J if s.energy_after_3s_J is not None else np.nan for s in summaries])
        i = int(np.nanargmin(e))
        y_opt = parabola_vertex(GRID_Y_M[i - 1: i + 2], e[i - 1: i + 2]) if 0 < i < len(e) - 1 else float(GRID_Y_M[i])
        out[load] = {"y_m": GRID_Y_M.tolist(), "energy_after_3s_J": e.tolist(),
                     "status": [s.status for s in summaries], "grid_optimum_y_m": float(GRID_Y_M[i]),
                     "optimum_y_m": y_opt}
    return out


def case_at(y: float, duration_s: float):
    """The paper's case braced at y [m] for ``duration_s``."""
    return paper_case().replace(duration_s=duration_s).replace_brace(0, target_m=(0.0, float(y), 0.0))


def timed(label: str, fn):
    t0 = time.perf_counter()
    r = fn()
    dt = time.perf_counter() - t0
    print(f"  {label}: {dt:.1f} s wall", flush=True)
    return r, dt


def brace_y(r: OnlineResult) -> tuple[float, float]:
    """(final target y, final site y) [m]."""
    return float(r.brace_optimizer["final_brace_target_m"][0][1]), float(r.series["brace_m"][-1, 0, 1])


def wrist_flipped_s(r: OnlineResult) -> float:
    """Time with joint 4 bent the other way (q4 > 0: links 3-4 on the IK branch whose wrist is
    below the table) [s]."""
    return float(np.mean(r.series["q_rad"][:, 3] > 0.0) * r.case.duration_s)


def figures(runs: dict[str, OnlineResult], *, path: Path, title: str, optimum: dict, switch_s: float | None) -> None:
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    colors = {"lookahead": "C0", "extremum": "C1", "stay": "C7", "oracle": "C2"}
    for name, r in runs.items():
        s = r.series
        flipped = wrist_flipped_s(r)
        note = f", wrist flipped {flipped:.0f} s" if flipped else ""
        axes[0].plot(s["t_s"], s["brace_m"][:, 0, 1], color=colors[name], label=f"{name} (site; target dotted{note})")
        axes[0].plot(s["t_s"], s["brace_target_m"][:, 0, 1], color=colors[name], ls=":", lw=1)
        est = r.report["load_estimates"]
        axes[1].plot([e["t_s"] for e in est], [np.nan if e["load_kg"] is None else e["load_kg"] for e in est],
                     color=colors[name], marker=".", ms=3, lw=0.8, label=name)
        per = np.asarray(r.brace_optimizer["energy_per_period_J"])
        t_per = r.case.trajectory.period_s * np.arange(len(per) + 1)
        axes[2].stairs(per, t_per, color=colors[name], label=name, baseline=None)
    some = next(iter(runs.values()))
    axes[1].plot(some.series["t_s"], some.series["load_kg"], "k--", lw=1, label="true load")
    for load, o in optimum.items():
        axes[0].axhline(o["optimum_y_m"], color="k", lw=0.6, ls="--")
        axes[0].annotate(f"offline optimum, {load:g} kg", (0, o["optimum_y_m"]), fontsize=8, va="bottom")
    if switch_s is not None:
        for ax in axes:
            ax.axvline(switch_s, color="r", lw=0.6)
    axes[0].set(ylabel="brace y [m]", title=title)
    top = max(float(np.max(some.series["load_kg"])), 0.5)
    axes[1].set(ylabel="load estimate [kg]", ylim=(-0.1 * top, 1.15 * top))
    axes[2].set(ylabel="energy per period [J]", xlabel="t [s]", yscale="log")
    for ax in axes:
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--out", type=Path, default=Path("experiments/out/online"))
    parser.add_argument("--figures", type=Path, default=Path("docs"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    walls: dict[str, float] = {}

    print("offline sweep (run_batch, 2 x 17 runs of 30 s)", flush=True)
    optimum, walls["sweep"] = timed("sweep", offline_optimum)
    y0, y1 = optimum[0.0]["optimum_y_m"], optimum[HEAVY_KG]["optimum_y_m"]
    print(f"  optimum 0 kg {y0:.4f} m, {HEAVY_KG:g} kg {y1:.4f} m", flush=True)

    print(f"no load, {SHORT_S:g} s", flush=True)
    short = {}
    for name, make in (("lookahead", lambda: "lookahead"), ("extremum", lambda: "extremum"),
                       ("stay", lambda: Planned([]))):
        short[name], walls[f"short_{name}"] = timed(name, lambda make=make: run_online(
            case_at(START_Y_M, SHORT_S), optimizer=make(), record_every=RECORD_EVERY))
    short["oracle"], walls["short_oracle"] = timed("oracle", lambda: run_online(
        case_at(y0, SHORT_S), optimizer=Planned([]), record_every=RECORD_EVERY))
    fixed, walls["short_fixed"] = timed("fixed at the optimum", lambda: run_online(
        case_at(y0, SHORT_S), optimizer=None, record_every=RECORD_EVERY))

    schedule = LoadSchedule(times_s=(0.0, SWITCH_S), loads_kg=(0.0, HEAVY_KG))
    print(f"load schedule 0:0,{SWITCH_S:g}:{HEAVY_KG:g}, {LONG_S:g} s", flush=True)
    long = {}
    for name, make in (("lookahead", lambda: "lookahead"), ("extremum", lambda: "extremum"),
                       ("stay", lambda: Planned([]))):
        long[name], walls[f"long_{name}"] = timed(name, lambda make=make: run_online(
            case_at(START_Y_M, LONG_S), optimizer=make(), schedule=schedule, record_every=RECORD_EVERY))
    long["oracle"], walls["long_oracle"] = timed("oracle", lambda: run_online(
        case_at(y0, LONG_S), optimizer=Planned([(SWITCH_S, np.array([0.0, y1, 0.0]))]), schedule=schedule,
        record_every=RECORD_EVERY))

    def share(runs: dict[str, OnlineResult], name: str) -> dict:
        e = {k: r.summary.energy_after_3s_J for k, r in runs.items()}
        full = {k: r.summary.energy_J for k, r in runs.items()}
        return {"after_3s": (e["stay"] - e[name]) / (e["stay"] - e["oracle"]),
                "whole_run": (full["stay"] - full[name]) / (full["stay"] - full["oracle"])}

    def describe(r: OnlineResult, *, y_opt: float) -> dict:
        target, site = brace_y(r)
        bo, rep = r.brace_optimizer, r.report
        moves = rep["moves"]
        return {"final_target_y_m": target, "final_site_y_m": site, "target_off_optimum_m": target - y_opt,
                "site_off_optimum_m": site - y_opt, "energy_per_period_J": bo["energy_per_period_J"],
                "energy_after_3s_J": r.summary.energy_after_3s_J, "energy_J": r.summary.energy_J,
                "optimizer_wall_s": bo["optimizer_wall_s"], "realtime_ratio": bo["realtime_ratio"],
                "moves": len(moves), "reseats": sum(m["reason"] == "reseat" for m in moves),
                "move_hand_error_max_m": max((m["hand_error_max_m"] for m in moves), default=None),
                "move_contact_lost_s": sum(m["contact_lost_s"] for m in moves),
                "contact_lost_s": r.summary.contact_lost_s,
                "contact_lost_after_3s_s": r.summary.contact_lost_after_3s_s,
                "hand_error_max_after_3s_m": r.summary.hand_error_max_after_3s_m,
                "failed_candidates": rep["failed_candidates"], "decisions": len(rep["decisions"]),
                "decision_wall_s": [d.get("evaluation", {}).get("wall_s") for d in rep["decisions"]],
                "wrist_flipped_s": wrist_flipped_s(r), "status": r.summary.status}

    report: dict = {"offline": {str(k): v for k, v in optimum.items()}, "short": {}, "long": {}}
    last_fixed = fixed.brace_optimizer["energy_per_period_J"][-1]
    report["short"]["fixed_at_optimum_energy_per_period_J"] = fixed.brace_optimizer["energy_per_period_J"]
    for name in ("lookahead", "extremum", "stay", "oracle"):
        d = describe(short[name], y_opt=y0)
        d["last_period_vs_fixed"] = d["energy_per_period_J"][-1] / last_fixed - 1.0
        if name in ("lookahead", "extremum"):
            d["share"] = share(short, name)
        report["short"][name] = d
    for name in ("lookahead", "extremum", "stay", "oracle"):
        d = describe(long[name], y_opt=y1)
        if name in ("lookahead", "extremum"):
            d["share"] = share(long, name)
            est = long[name].report["load_estimates"]
            after = [e for e in est if e["t_s"] > SWITCH_S + 1e-9 and e["load_kg"] is not None]
            good = [abs(e["load_kg"] - HEAVY_KG) <= LOAD_TOL * HEAVY_KG for e in after]
            first = next((i for i in range(len(good)) if all(good[i:])), None)
            d["load_estimate_within_tol_after_s"] = None if first is None else after[first]["t_s"] - SWITCH_S
            d["load_estimate_last_kg"] = after[-1]["load_kg"] if after else None
        report["long"][name] = d
    report["wall_s"] = walls
    report["total_wall_s"] = time.perf_counter() - wall0
    report["criteria"] = {
        "short_brace_within_tol": abs(report["short"]["lookahead"]["target_off_optimum_m"]) <= BRACE_TOL_M,
        "short_last_period_within_tol": abs(report["short"]["lookahead"]["last_period_vs_fixed"]) <= ENERGY_TOL,
        "long_load_estimate_within_one_period": (report["long"]["lookahead"]["load_estimate_within_tol_after_s"]
                                                 or np.inf) <= paper_case().trajectory.period_s,
        "long_brace_within_tol": abs(report["long"]["lookahead"]["target_off_optimum_m"]) <= BRACE_TOL_M,
        "long_share_lookahead": report["long"]["lookahead"]["share"]["after_3s"] >= SHARE_MIN,
        "realtime_ratio_lookahead": max(report["short"]["lookahead"]["realtime_ratio"],
                                        report["long"]["lookahead"]["realtime_ratio"]) <= 0.5,
    }
    atomic_write_text(args.out / "online_bracing.json", json.dumps(report, indent=1) + "\n")
    args.figures.mkdir(parents=True, exist_ok=True)
    figures(long, path=args.figures / "online.png", optimum=optimum, switch_s=SWITCH_S,
            title=f"brace start {START_Y_M} m, load 0 -> {HEAVY_KG:g} kg at {SWITCH_S:g} s, centre B")
    figures(short, path=args.figures / "online_noload.png", optimum={0.0: optimum[0.0]}, switch_s=None,
            title=f"brace start {START_Y_M} m, no load, centre B")
    _print(report)


def _print(rep: dict) -> None:
    off = rep["offline"]
    print(f"\noffline optimum: 0 kg {off['0.0']['optimum_y_m']:.4f} m (grid {off['0.0']['grid_optimum_y_m']}), "
          f"{HEAVY_KG:g} kg {off[str(HEAVY_KG)]['optimum_y_m']:.4f} m (grid {off[str(HEAVY_KG)]['grid_optimum_y_m']})")
    for part, label in (("short", f"no load, {SHORT_S:g} s"), ("long", f"0 -> {HEAVY_KG:g} kg at {SWITCH_S:g} s")):
        print(f"\n{label}")
        for name in ("lookahead", "extremum", "stay", "oracle"):
            d = rep[part][name]
            line = (f"  {name:9s} target {d['final_target_y_m']:.4f} m (site {d['final_site_y_m']:.4f}), "
                    f"last period {d['energy_per_period_J'][-1]:8.1f} J, E*(3 s..T) {d['energy_after_3s_J']:9.1f} J, "
                    f"moves {d['moves']} ({d['reseats']} re-seats), ratio {d['realtime_ratio']:.3f}, "
                    f"flipped {d['wrist_flipped_s']:.1f} s")
            if "share" in d:
                line += f", share {d['share']['after_3s']:.3f}"
            if "last_period_vs_fixed" in d:
                line += f", last period vs fixed {d['last_period_vs_fixed']:+.2%}"
            if d.get("load_estimate_within_tol_after_s") is not None:
                line += f", estimate within 5 % {d['load_estimate_within_tol_after_s']:.2f} s after the change"
            print(line)
    print(f"\ncriteria: {rep['criteria']}")
    print(f"total wall {rep['total_wall_s']:.0f} s")


if __name__ == "__main__":
    main()
