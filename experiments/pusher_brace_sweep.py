"""Where the pusher's elbow should brace relative to its hand's circle: a 2-D energy map and
its optimum (the paper's Figs. 10-16 for a 3-D arm).

Why the grid is not one of elbow targets (x, y) on the table: the elbow is 0.4 m from the
shoulder-lift joint, so it meets the table only on one circle about the vertical pan axis,
and gravity is the same at every point of it. The wrist (the hand site) is 0.321 m from the
elbow, so with the elbow braced the hand moves on the sphere of that radius about it, and its
circle must be a small circle of that sphere: centre = elbow + sqrt(L^2 - rho^2) nu. What
is left to choose is the direction nu of the circle's axis seen from the braced elbow, two
angles:

- the elevation alpha of nu above the table;
- its azimuth psi from the upper arm's horizontal direction (0: straight ahead, psi > 0
  towards +y).

Equivalently the elbow's table position relative to the foot of the circle's centre is
-sqrt(L^2 - rho^2) cos(alpha) (cos psi, sin psi) (the JSON lists it for every point).

Grid: alpha = 10 ... 70 deg x psi = -60 ... 60 deg (7 x 7), runs of 3 s settling plus one
period (the "after 3 s" energy E* is then over one whole circle), through
:func:`bracemj.engine.batch.run_batch`. The optimum: ``scipy.optimize.minimize`` (COBYLA) of E* in
(alpha, psi), one run through ``run_batch`` per evaluation, under the constraint that the
circle's static postures keep :data:`LIMIT_MARGIN_RAD` from every joint limit (limit rows are
forces Eq. 1 does not model), from the grid's best point. Beside each measured E* the static
prediction: the copper loss R (g_j - J_c^T f_nd)_j^2 / (k_j K)^2 of holding the circle's
postures at rest, over the same window.

Writes ``pusher_sweep.json`` into ``--out`` and the map to ``--figure``; ``--bench`` also times
the grid against bare ``mujoco.batch`` stepping of the same models (``benchmarks/bench_sweep.py``).

    python experiments/pusher_brace_sweep.py [--out DIR] [--figure PNG] [--no-optimize] [--bench]
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np
from scipy.optimize import minimize

from bracemj.atomic import atomic_path, atomic_write_text
from bracemj.cli.main import _Parser
from bracemj.core.case import SETTLE_TIME_S, Case, load_case
from bracemj.engine.batch import ModelCache, run_batch
from bracemj.errors import BracemjError, CaseError
from bracemj.law.build import initial_qpos

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pusher_braced_vs_free import circle_postures, gravity_torques_Nm, limit_steps, normal_rows

#: The case this experiment is about.
CASE = "pusher"
#: The grid's elevations and azimuths of the circle's axis seen from the elbow [deg].
ELEVATIONS_DEG = tuple(range(10, 71, 10))
AZIMUTHS_DEG = tuple(range(-60, 61, 20))
#: Closest a static posture of the circle may come to a joint limit [rad] (about 6 deg).
LIMIT_MARGIN_RAD = 0.1
#: Points of the circle at which the static postures are taken [-].
STATIC_SAMPLES = 24
#: COBYLA's first step and final trust radius [deg], and its evaluation budget.
OPT_STEP_DEG = 5.0
OPT_TOL_DEG = 0.25
OPT_MAX_EVALUATIONS = 40
#: Bounds of the optimizer [deg]: the grid's azimuths; elevations up to 85 deg (the joint-limit
#: constraint ends the feasible set below that, where the elbow-flex range runs out).
OPT_BOUNDS_DEG = ((ELEVATIONS_DEG[0], 85.0), (AZIMUTHS_DEG[0], AZIMUTHS_DEG[-1]))


def forearm_m(case: Case) -> float:
    """L: the hand's distance from the braced elbow, ||hand0 - elbow target|| [m]."""
    return float(np.linalg.norm(np.subtract(case.initial_hand_m, case.braces[0].target_m)))


def ahead(case: Case) -> np.ndarray:
    """The upper arm's horizontal direction at the elbow target: from the pan axis (the first
    joint's anchor) to the target, projected on the table, unit [-]."""
    arm = ModelCache().arm(case)
    data = mujoco.MjData(arm.model)
    data.qpos[:] = initial_qpos(case, arm)
    mujoco.mj_kinematics(arm.model, data)
    pan = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_JOINT, case.joints[0])
    d = np.asarray(case.braces[0].target_m) - data.xanchor[pan]
    d[2] = 0.0
    return d / np.linalg.norm(d)


def axis_direction(*, elevation_deg: float, azimuth_deg: float, forward: np.ndarray) -> np.ndarray:
    """nu at elevation alpha and azimuth psi from ``forward`` (horizontal, unit) [-]."""
    a, p = math.radians(elevation_deg), math.radians(azimuth_deg)
    left = np.cross([0.0, 0.0, 1.0], forward)
    return math.cos(a) * (math.cos(p) * forward + math.sin(p) * left) + np.array([0.0, 0.0, math.sin(a)])


def placement(case: Case, *, elevation_deg: float, azimuth_deg: float, forward: np.ndarray) -> Case:
    """``case`` with its circle (same radius, period, gains) about the axis nu(alpha, psi)
    through the braced elbow, on the sphere the hand can reach, the hand starting at r_d(0)."""
    rho, elbow = case.trajectory.radius_m, np.asarray(case.braces[0].target_m)
    nu = axis_direction(elevation_deg=elevation_deg, azimuth_deg=azimuth_deg, forward=forward)
    centre = elbow + math.sqrt(forearm_m(case) ** 2 - rho**2) * nu
    moved = case.replace_trajectory(center_m=tuple(centre), normal=tuple(nu))
    return moved.replace(hand0_m=tuple(moved.trajectory.points(np.zeros(1))[0]))


def window_case(case: Case) -> Case:
    """``case`` run for 3 s of settling plus one period of its circle."""
    return case.replace(duration_s=SETTLE_TIME_S + case.trajectory.period_s)


def grid(case: Case) -> list[tuple[float, float, Case]]:
    """(alpha, psi, case) for every grid point, row by row in alpha."""
    forward = ahead(case)
    return [(a, p, placement(case, elevation_deg=a, azimuth_deg=p, forward=forward))
            for a in ELEVATIONS_DEG for p in AZIMUTHS_DEG]


def static_figures(case: Case, models: ModelCache) -> dict:
    """The circle's static postures: their smallest distance to a joint limit [rad] and the
    predicted holding energy over the window after 3 s [J] (see the module docstring); both
    None when a point of the circle cannot be reached within the joint ranges."""
    arm = models.arm(case)
    try:
        q = circle_postures(case, arm, samples=STATIC_SAMPLES)
    except CaseError:
        return {"limit_margin_rad": None, "static_energy_J": None}
    jnt = [mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in case.joints]
    lo, hi = arm.model.jnt_range[jnt].T
    qa = q[:, arm.qpos_adr]
    margin = float(np.minimum(qa - lo, hi - qa).min())
    g = gravity_torques_Nm(arm, q)
    net = np.stack([g[k] - normal_rows(case, arm, q[k]).T @ [b.force_N for b in case.braces] for k in range(len(q))])
    current = net / (arm.gear * arm.motorconst_Nm_per_A)
    power = (arm.resistance_ohm * current**2).sum(axis=1).mean()
    return {"limit_margin_rad": margin, "static_energy_J": float(power * case.trajectory.period_s)}


def run_point(cases: list[Case], models: ModelCache) -> list[dict]:
    """The summaries of ``cases`` from one ``run_batch`` call."""
    return [s.to_dict() for s in run_batch(cases, models=models)]


def optimize(start: tuple[float, float], base: Case, forward: np.ndarray, models: ModelCache) -> dict:
    """COBYLA on E*(alpha, psi) from ``start`` [deg] (see the module docstring)."""
    history: list[dict] = []

    def case_at(x: np.ndarray) -> Case:
        return window_case(placement(base, elevation_deg=float(x[0]), azimuth_deg=float(x[1]), forward=forward))

    def margin(x: np.ndarray) -> float:
        value = static_figures(case_at(x), models)["limit_margin_rad"]
        return -LIMIT_MARGIN_RAD if value is None else value - LIMIT_MARGIN_RAD  # None: out of reach

    def energy(x: np.ndarray) -> float:
        (s,) = run_point([case_at(x)], models)
        value = s["energy_after_3s_J"] if s["status"] == "ok" else math.inf
        history.append({"elevation_deg": float(x[0]), "azimuth_deg": float(x[1]), "energy_after_3s_J": value,
                        "hand_error_max_after_3s_m": s["hand_error_max_after_3s_m"], "status": s["status"]})
        return value

    res = minimize(energy, np.asarray(start, dtype=float), method="COBYLA", bounds=OPT_BOUNDS_DEG,
                   constraints=[{"type": "ineq", "fun": margin}],
                   options={"rhobeg": OPT_STEP_DEG, "tol": OPT_TOL_DEG, "maxiter": OPT_MAX_EVALUATIONS})
    best = case_at(res.x)
    return {"elevation_deg": float(res.x[0]), "azimuth_deg": float(res.x[1]), "energy_after_3s_J": float(res.fun),
            "limit_margin_rad": margin(res.x) + LIMIT_MARGIN_RAD, "limit_steps": limit_steps(best),
            "evaluations": len(history),
            "success": bool(res.success), "message": str(res.message), "history": history,
            "center_m": list(best.trajectory.center_m), "normal": list(best.trajectory.normal)}


def _plot(doc: dict, path: Path) -> None:
    a, p = np.asarray(ELEVATIONS_DEG, float), np.asarray(AZIMUTHS_DEG, float)
    energy = np.array([[pt["energy_after_3s_J"] for pt in row] for row in doc["grid"]], dtype=float)
    err = np.array([[pt["hand_error_max_after_3s_m"] for pt in row] for row in doc["grid"]], dtype=float)
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    for k, (z, title, unit) in enumerate(((energy, "E* (energy after 3 s, one circle)", "J"),
                                          (1e3 * err, "hand error max after 3 s", "mm"))):
        im = ax[k].pcolormesh(p, a, z, shading="nearest", cmap="viridis")
        ax[k].contour(p, a, z, colors="w", linewidths=0.6)
        fig.colorbar(im, ax=ax[k], label=unit)
        ax[k].set(xlabel="azimuth psi [deg]", ylabel="elevation alpha [deg]", title=title)
    bad = np.array([[pt["azimuth_deg"], pt["elevation_deg"]] for row in doc["grid"] for pt in row
                    if pt["limit_margin_rad"] is None or pt["limit_margin_rad"] < LIMIT_MARGIN_RAD])
    if bad.size:
        ax[0].plot(bad[:, 0], bad[:, 1], "kx", ms=8, label=f"a posture within {LIMIT_MARGIN_RAD:g} rad of a limit")
    opt = doc.get("optimum")
    if opt:
        ax[0].plot(opt["azimuth_deg"], opt["elevation_deg"], "r*", ms=14, label="COBYLA optimum")
        hist = np.array([[h["azimuth_deg"], h["elevation_deg"]] for h in opt["history"]])
        ax[0].plot(hist[:, 0], hist[:, 1], "r.", ms=4, label="evaluations")
        ax[0].set_ylim(top=max(ELEVATIONS_DEG[-1], hist[:, 1].max()) + 5.0)
    if bad.size or opt:
        ax[0].legend(loc="lower left", fontsize=8)
    centre = len(AZIMUTHS_DEG) // 2
    static = [np.nan if row[centre]["static_energy_J"] is None else row[centre]["static_energy_J"]
              for row in doc["grid"]]
    ax[2].plot(a, energy[:, centre], "o-", label="measured E*")
    ax[2].plot(a, static, "s--", label="static holding loss")
    ax[2].set(xlabel="elevation alpha [deg]", ylabel="J", title=f"psi = {AZIMUTHS_DEG[centre]} deg")
    ax[2].legend()
    fig.suptitle("pusher: the circle's axis seen from the braced elbow")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def sweep(*, optimize_too: bool) -> dict:
    """The grid (and the optimum) as a JSON-ready document."""
    base = load_case(CASE)
    models = ModelCache()
    points = grid(base)
    forward = ahead(base)
    summaries = run_point([window_case(c) for _, _, c in points], models)
    d = math.sqrt(forearm_m(base) ** 2 - base.trajectory.radius_m**2)
    rows: list[list[dict]] = []
    for (a, p, c), s in zip(points, summaries, strict=True):
        if not rows or len(rows[-1]) == len(AZIMUTHS_DEG):
            rows.append([])
        offset = -d * math.cos(math.radians(a)) * axis_direction(elevation_deg=0.0, azimuth_deg=p, forward=forward)
        rows[-1].append({"elevation_deg": a, "azimuth_deg": p, "status": s["status"],
                         "energy_after_3s_J": s["energy_after_3s_J"] if s["status"] == "ok" else None,
                         "hand_error_max_after_3s_m": s["hand_error_max_after_3s_m"],
                         "normal_force_mean_after_3s_N": s["normal_force_mean_after_3s_N"],
                         "elbow_offset_from_circle_foot_m": offset[:2].tolist(),
                         "center_m": list(c.trajectory.center_m), **static_figures(c, models)})
    doc = {"case": base.to_dict(), "duration_s": window_case(base).duration_s, "grid": rows}
    if optimize_too:
        ok = [pt for row in rows for pt in row if pt["energy_after_3s_J"] is not None
              and pt["limit_margin_rad"] is not None and pt["limit_margin_rad"] >= LIMIT_MARGIN_RAD]
        best = min(ok, key=lambda pt: pt["energy_after_3s_J"])
        doc["grid_best"] = {k: best[k] for k in ("elevation_deg", "azimuth_deg", "energy_after_3s_J")}
        doc["optimum"] = optimize((best["elevation_deg"], best["azimuth_deg"]), base, forward, models)
    return doc


def bench() -> float:
    """run_batch over the grid against bare mujoco.batch stepping (ratio engine / bare)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_sweep import measure

    return measure("pusher", [window_case(c) for _, _, c in grid(load_case(CASE))], 0)


def main() -> int:
    parser = _Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bracemj_out/pusher_sweep", help="output folder for the JSON")
    parser.add_argument("--figure", default="docs/pusher_sweep_energy.png", help="the map (PNG)")
    parser.add_argument("--no-optimize", action="store_true", help="the grid only")
    parser.add_argument("--bench", action="store_true", help="also time the grid against bare mujoco.batch")
    args = parser.parse_args()
    out, figure = Path(args.out), Path(args.figure)
    try:
        out.mkdir(parents=True, exist_ok=True)
        figure.parent.mkdir(parents=True, exist_ok=True)
        doc = sweep(optimize_too=not args.no_optimize)
        if args.bench:
            doc["bench_ratio_run_batch_over_bare"] = bench()
    except BracemjError as exc:
        sys.stderr.write(f"pusher_brace_sweep: error: {exc}\n")
        return 2
    atomic_write_text(out / "pusher_sweep.json", json.dumps(doc, indent=2) + "\n")
    _plot(doc, figure)
    for row in doc["grid"]:
        print(f"alpha {row[0]['elevation_deg']:3.0f}: " + " ".join(
            f"{pt['energy_after_3s_J']:6.2f}" if pt["energy_after_3s_J"] is not None else "   -  " for pt in row))
    if "optimum" in doc:
        o = doc["optimum"]
        print(f"grid best: alpha {doc['grid_best']['elevation_deg']:g}, psi {doc['grid_best']['azimuth_deg']:g} deg, "
              f"E* {doc['grid_best']['energy_after_3s_J']:.3f} J")
        print(f"optimum (COBYLA, {o['evaluations']} runs): alpha {o['elevation_deg']:.2f} deg, psi "
              f"{o['azimuth_deg']:.2f} deg, E* {o['energy_after_3s_J']:.3f} J, limit margin "
              f"{o['limit_margin_rad']:.3f} rad, steps with a limit row {o['limit_steps']} ({o['message']})")
    print(f"wrote {out / 'pusher_sweep.json'} and {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
