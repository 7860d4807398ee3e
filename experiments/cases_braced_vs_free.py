"""The shipped cases beside ``paper``, braced against free.

For each case (default: ``six-link-two-braces``, ``incline``, ``drum``) three runs of the
case's duration (30 s): braced with the case's own friction, braced on frictionless surfaces
(every brace's mu = 0), and the same arm free (``case.replace(braced=False)``, v = K_v l).
Both braced runs are then stepped again to split the Eq. 1 residual, per step after 3 s,
into what it is made of:

.. math::
    A f_n = a - B\\tau - B Q_t + \\ddot c,\\qquad Q_t = Q_{constraint} - J_c^T f_n,

with Q_t the generalized force of MuJoCo's friction (its constraint force less the normal
forces it measures), which the paper's 1-D form with K = 0 (every shipped case's
``controller_friction``) leaves out, and c̈ the braced
points' acceleration through their surfaces (zero on a rigid one; MuJoCo's soft contact and
implicit step leave a little). It also measures the curvature term ṙ^T H ṙ / A of a curved
surface.

Writes ``cases_<name>.png`` (hand path, E_sum(t), f_n(t) per brace, Eq. 1 residual per brace)
and ``cases_<name>.json`` into ``--out``, and a still of the braced initial posture
(``case_<name>.png``: the ``side`` and ``oblique`` cameras when the MJCF has them) into
``--stills``; prints the figures. The stills need OpenGL (EGL or OSMesa, found as
``bracemj render`` finds it); without it they are skipped with a message.

    python experiments/cases_braced_vs_free.py [--case NAME ...] [--out DIR]
        [--stills DIR] [--duration S]
"""

from __future__ import annotations

import itertools
import json
import sys
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np

from bracemj.atomic import atomic_path, atomic_write_text
from bracemj.cli.main import _Parser
from bracemj.core.case import SETTLE_TIME_S, Case, load_case
from bracemj.core.model import build_model
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import Result, simulate
from bracemj.errors import BracemjError, ContactLostWarning
from bracemj.law.build import initial_data, trajectory_reachable
from bracemj.view.gl import RenderError, gl_backend

#: The cases this experiment is about (the shipped ones beside ``paper``).
CASES = ("six-link-two-braces", "incline", "drum")
#: A contact force counts as on the friction cone (sliding) when |f_t| >= (1 - this) mu f_n;
#: MuJoCo's elliptic cone puts a sliding force on the cone to round-off.
CONE_SLACK = 1e-6
#: Every this many steps go into the figure (the JSON uses every step).
PLOT_EVERY = 10
#: Size of each view of a still [px] (the scenes allow up to 1920 x 1080 offscreen) and the
#: cameras drawn side by side (the shipped scenes' profile and 3-D views).
STILL_WIDTH_PX, STILL_HEIGHT_PX = 720, 480
STILL_CAMERAS = ("side", "oblique")
#: Segments and width of the drawn target circle [-, px]; radius of a brace-target dot [m]
#: (larger than the links' 0.018 m capsules, which meet at a braced joint).
CIRCLE_SEGMENTS = 96
CIRCLE_WIDTH_PX = 3.0
TARGET_DOT_M = 0.03
CIRCLE_RGBA = np.array([0.1, 0.75, 0.2, 1.0], np.float32)
TARGET_RGBA = np.array([0.95, 0.05, 0.05, 1.0], np.float32)


def frictionless(case: Case) -> Case:
    """``case`` with every brace's surface friction mu = 0 (condim 1)."""
    for i in range(len(case.braces)):
        case = case.replace_brace(i, friction=0.0)
    return case


def _late(result: Result) -> np.ndarray:
    t = result.series["t_s"]
    return t >= SETTLE_TIME_S - 0.5 * result.case.timestep_s


def brace_figures(result: Result) -> list[dict]:
    """Per brace: the summary's figures, Eq. 1's mean and the friction regime after 3 s."""
    s, late = result.series, _late(result)
    out = []
    for j, (b, brace) in enumerate(zip(result.summary.braces, result.case.braces, strict=True)):
        fn, ft = s["normal_force_N"][late, j], np.linalg.norm(s["tangential_force_N"][late, j], axis=-1)
        on_cone = (fn > 0.0) & (ft >= (1.0 - CONE_SLACK) * brace.friction * fn)
        out.append({
            "site": b.site, "force_N": b.force_N, "friction": brace.friction,
            "normal_force_mean_after_3s_N": b.normal_force_mean_after_3s_N,
            "normal_force_mean_minus_force_N": b.normal_force_mean_after_3s_N - b.force_N,
            "normal_force_min_after_3s_N": b.normal_force_min_after_3s_N,
            "eq1_normal_force_mean_after_3s_N": float(np.mean(s["normal_force_eq1_N"][late, j])),
            "eq1_residual_max_N": b.eq1_residual_max_N,
            "eq1_residual_max_over_force": b.eq1_residual_max_N / b.force_N,
            "eq1_residual_rms_N": b.eq1_residual_rms_N,
            "contact_lost_after_3s_s": b.contact_lost_after_3s_s,
            "contact_lost_s": b.contact_lost_s,
            "contact_lost_first_s": b.contact_lost_first_s,
            "drift_max_m": b.drift_max_m,
            "tangential_force_mean_after_3s_N": float(np.mean(ft)),
            "sliding_fraction_after_3s": float(np.mean(on_cone)) if brace.friction > 0.0 else None,
        })
    return out


def run_figures(result: Result) -> dict:
    """The run's energy, hand error, status, rank and per-brace figures."""
    s = result.summary
    return {
        "status": s.status, "energy_J": s.energy_J, "energy_after_3s_J": s.energy_after_3s_J,
        "hand_error_max_after_3s_m": s.hand_error_max_after_3s_m,
        "hand_error_rms_after_3s_m": s.hand_error_rms_after_3s_m,
        "rank_B_min": s.rank_B_min, "braces": brace_figures(result) if s.braces else [],
    }


def contact_split(case: Case) -> dict:
    """Re-step the braced ``case`` and split each brace's Eq. 1 residual after 3 s (module docstring).

    Returns:
        ``t_s`` and, per brace (axis 1): ``eq1_residual_N`` (MuJoCo - Eq. 1),
        ``with_friction_residual_N`` (MuJoCo - Eq. 1 with MuJoCo's Q_t added) and
        ``curvature_force_N`` (A^-1 [ṙ^T H ṙ]), each (T, p) [N].
    """
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    d = loop.data
    k0 = round(SETTLE_TIME_S / case.timestep_s)
    surfaces = [b.surface for b in case.braces]
    rows: dict[str, list[np.ndarray]] = {"t_s": [], "eq1": [], "friction": [], "curvature": []}
    for k in range(case.steps):
        cmd = loop.step()
        if k < k0:
            continue
        st = loop.last_state
        fn = np.array([d.sensordata[b.contact.start + 1] if d.sensordata[b.contact.start] > 0 else 0.0
                       for b in arm.braces])
        pos, jac = st.site_pos_m[0, 1:], st.site_jac[0, 1:]
        normals = np.stack([s.normal_at(pos[i]) for i, s in enumerate(surfaces)])
        jc = np.einsum("pk,pkn->pn", normals, jac)
        friction_q = d.qfrc_constraint - jc.T @ fn
        a_mat, b_mat = cmd.A[0], cmd.B[0]
        eq1 = loop.eq1_normal_force()
        rdot = jac @ st.qvel[0]
        curv = np.array([s.curvature_term(pos[i], rdot[i]) for i, s in enumerate(surfaces)])
        rows["t_s"].append(np.array(st.time_s))
        rows["eq1"].append(fn - eq1)
        rows["friction"].append(fn - (eq1 - np.linalg.solve(a_mat, b_mat @ friction_q)))
        rows["curvature"].append(np.linalg.solve(a_mat, curv))
    loop.check()
    return {"t_s": np.stack(rows["t_s"]), "eq1_residual_N": np.stack(rows["eq1"]),
            "with_friction_residual_N": np.stack(rows["friction"]), "curvature_force_N": np.stack(rows["curvature"])}


def split_figures(case: Case, split: dict) -> list[dict]:
    """Per brace: the largest 1-D residual, the largest once MuJoCo's friction is added, and the curvature share."""
    return [{
        "site": b.site,
        "eq1_residual_max_N": float(np.max(np.abs(split["eq1_residual_N"][:, j]))),
        "with_mujoco_friction_residual_max_N": float(np.max(np.abs(split["with_friction_residual_N"][:, j]))),
        "with_mujoco_friction_residual_max_over_force": float(
            np.max(np.abs(split["with_friction_residual_N"][:, j])) / b.force_N),
        "curvature_force_max_N": float(np.max(np.abs(split["curvature_force_N"][:, j]))),
    } for j, b in enumerate(case.braces)]


def _polyline(scene: mujoco.MjvScene, points: np.ndarray, *, width_px: float, rgba: np.ndarray) -> None:
    for p0, p1 in itertools.pairwise(points):
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width_px, p0, p1)
        scene.ngeom += 1


def _dot(scene: mujoco.MjvScene, point: np.ndarray, *, radius_m: float, rgba: np.ndarray) -> None:
    if scene.ngeom < scene.maxgeom:
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, radius_m),
                            np.asarray(point, dtype=float), np.eye(3).ravel(), rgba)
        scene.ngeom += 1


def still(case: Case, path: Path) -> None:
    """Render the braced initial posture with the surfaces, the target circle (green) and the
    brace targets (red) to a PNG: the cameras of :data:`STILL_CAMERAS` the MJCF has, side by
    side (the free camera if it has none)."""
    arm = build_model(case)
    data = initial_data(case, arm)
    m = arm.model
    cameras = [c for c in STILL_CAMERAS if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) >= 0] or [-1]
    circle = case.trajectory.points(np.linspace(0.0, case.trajectory.period_s, CIRCLE_SEGMENTS + 1))
    views = []
    with mujoco.Renderer(m, STILL_HEIGHT_PX, STILL_WIDTH_PX) as renderer:
        for camera in cameras:
            renderer.update_scene(data, camera=camera)
            _polyline(renderer.scene, circle, width_px=CIRCLE_WIDTH_PX, rgba=CIRCLE_RGBA)
            for b in case.braces:
                _dot(renderer.scene, np.asarray(b.target_m), radius_m=TARGET_DOT_M, rgba=TARGET_RGBA)
            views.append(renderer.render())
    with atomic_path(path) as tmp:
        plt.imsave(tmp, np.concatenate(views, axis=1), format="png")


def _plot(name: str, runs: dict[str, Result], split: dict, path: Path) -> None:
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5))
    braced, free = runs["braced"], runs["free"]
    ref = braced.series
    ax = axes[0, 0]
    u, v = braced.case.trajectory.basis
    c = np.asarray(braced.case.trajectory.center_m)

    def plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (points - c) @ u + c @ u, (points - c) @ v + c @ v

    ax.plot(*plane(ref["target_m"]), "k--", lw=1, label="target")
    for label, r in (("braced", braced), ("free", free)):
        ax.plot(*plane(r.series["hand_m"]), lw=1, label=label)
    ax.set(xlabel="hand along u [m]", ylabel="hand along v [m]", title=f"{name}: hand path", aspect="equal")
    ax = axes[0, 1]
    for label, r in runs.items():
        t, e = r.series["t_s"][1::PLOT_EVERY], r.series["energy_J"][1::PLOT_EVERY].sum(axis=1)
        ax.semilogy(t, e, label=label)
    ax.set(xlabel="t [s]", ylabel="E_sum [J]", title="energy consumption, Eq. 29")
    ax = axes[1, 0]
    t = ref["t_s"][::PLOT_EVERY]
    for j, b in enumerate(braced.case.braces):
        line, = ax.plot(t, ref["normal_force_N"][::PLOT_EVERY, j], lw=1, label=f"{b.site}, mu = {b.friction:g}")
        ax.plot(t, runs["braced, mu = 0"].series["normal_force_N"][::PLOT_EVERY, j], "--", lw=1,
                color=line.get_color(), label=f"{b.site}, mu = 0")
        ax.axhline(b.force_N, color=line.get_color(), lw=0.8, ls=":")
    ax.set(xlabel="t [s]", ylabel="f_n (MuJoCo) [N]", title="normal force per brace (dotted: f_nd)")
    ax = axes[1, 1]
    late = _late(braced)
    for j, b in enumerate(braced.case.braces):
        zero = runs["braced, mu = 0"].series
        res0 = np.abs(zero["normal_force_N"][:, j] - zero["normal_force_eq1_N"][:, j])[late][::PLOT_EVERY]
        res = np.abs(ref["normal_force_N"][:, j] - ref["normal_force_eq1_N"][:, j])[late][::PLOT_EVERY]
        line, = ax.semilogy(ref["t_s"][late][::PLOT_EVERY], res, lw=1, label=f"{b.site}, mu = {b.friction:g}")
        ax.semilogy(ref["t_s"][late][::PLOT_EVERY], res0, "--", lw=1, color=line.get_color(),
                    label=f"{b.site}, mu = 0")
        ax.semilogy(split["t_s"][::PLOT_EVERY], np.abs(split["with_friction_residual_N"][::PLOT_EVERY, j]), ":",
                    lw=1, color=line.get_color(), label=f"{b.site}, mu = {b.friction:g} + MuJoCo's friction")
        ax.axhline(1e-3 * b.force_N, color=line.get_color(), lw=0.6, ls="-.")
    ax.set(xlabel="t [s]", ylabel="|f_n(MuJoCo) - f_n(Eq. 1)| [N]",
           title="Eq. 1 residual after 3 s (dash-dot: 1e-3 f_nd)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def run_case(case: Case, *, out: Path, stills: Path | None) -> dict:
    """The runs, figures, JSON and still (unless ``stills`` is None) of one case; returns the JSON document."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)  # reported in the figures
        runs = {"braced": simulate(case), "braced, mu = 0": simulate(frictionless(case)),
                "free": simulate(case.replace(braced=False))}
    split = {"braced": contact_split(case), "braced_frictionless": contact_split(frictionless(case))}
    b, f = runs["braced"].summary, runs["free"].summary
    doc = {
        "case": case.name, "duration_s": case.duration_s,
        "trajectory_reachable": trajectory_reachable(case, build_model(case)),
        "runs": {"braced": run_figures(runs["braced"]), "braced_frictionless": run_figures(runs["braced, mu = 0"]),
                 "free": run_figures(runs["free"])},
        "energy_ratio_free_over_braced": {"E_sum": f.energy_J / b.energy_J,
                                          "E_star_sum": f.energy_after_3s_J / b.energy_after_3s_J},
        "eq1_split": {label: split_figures(case, x) for label, x in split.items()},
    }
    _plot(case.name, runs, split["braced"], out / f"cases_{case.name}.png")
    atomic_write_text(out / f"cases_{case.name}.json", json.dumps(doc, indent=2) + "\n")
    if stills is not None:
        still(case, stills / f"case_{case.name}.png")
    return doc


def _print(doc: dict) -> None:
    print(f"== {doc['case']} ({doc['duration_s']:g} s, trajectory reachable: {doc['trajectory_reachable']})")
    for label, r in doc["runs"].items():
        print(f"  {label:20s} {r['status']:12s} E_sum {r['energy_J']:8.1f} J  E*_sum {r['energy_after_3s_J']:8.1f} J"
              f"  hand error max after 3 s {r['hand_error_max_after_3s_m']:.4f} m  rank(B) min {r['rank_B_min']}")
        for b in r["braces"]:
            print(f"    {b['site']:6s} f_nd {b['force_N']:5.1f} N  mean f_n {b['normal_force_mean_after_3s_N']:7.3f} N"
                  f" (Eq. 1 mean {b['eq1_normal_force_mean_after_3s_N']:7.3f})"
                  f"  min {b['normal_force_min_after_3s_N']:7.3f}"
                  f"  Eq. 1 residual max {b['eq1_residual_max_N']:.3e} N = {b['eq1_residual_max_over_force']:.2e} f_nd"
                  f"  lost after 3 s {b['contact_lost_after_3s_s']:g} s (all {b['contact_lost_s']:g} s)"
                  f"  drift {b['drift_max_m']:.4f} m  |f_t| mean {b['tangential_force_mean_after_3s_N']:.2f} N"
                  + ("" if b["sliding_fraction_after_3s"] is None else
                     f"  sliding {100 * b['sliding_fraction_after_3s']:.1f} % of steps"))
    e = doc["energy_ratio_free_over_braced"]
    print(f"  free / braced: E_sum {e['E_sum']:.2f}, E*_sum {e['E_star_sum']:.2f}")
    for label, split in doc["eq1_split"].items():
        for s in split:
            print(f"  {label:20s} {s['site']:6s} Eq. 1 residual max {s['eq1_residual_max_N']:.3e} N, with MuJoCo's "
                  f"friction force added {s['with_mujoco_friction_residual_max_N']:.3e} N "
                  f"({s['with_mujoco_friction_residual_max_over_force']:.2e} f_nd); curvature term max "
                  f"{s['curvature_force_max_N']:.2e} N")


def main() -> int:
    parser = _Parser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--case", nargs="+", default=list(CASES), metavar="NAME_OR_FILE",
                        help=f"cases to run (default: {' '.join(CASES)})")
    parser.add_argument("--out", type=Path, default=Path("experiments/out/cases"), help="figures and JSON")
    parser.add_argument("--stills", type=Path, default=None, help="folder of the stills (default: --out)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated time [s] (default: each case's own)")
    args = parser.parse_args()
    try:
        cases = [load_case(name) for name in args.case]
        if args.duration is not None:
            if not args.duration > SETTLE_TIME_S:
                raise BracemjError(f"--duration must be > {SETTLE_TIME_S:g} s (the figures are after "
                                   f"{SETTLE_TIME_S:g} s), got {args.duration:g}")
            cases = [c.replace(duration_s=args.duration) for c in cases]
        for c in cases:
            if not c.braces:
                raise BracemjError(f"case {c.name!r} has no braces; this experiment compares braced with free")
    except BracemjError as exc:
        parser.error(str(exc))
    stills = args.out if args.stills is None else args.stills
    try:
        gl_backend()
    except RenderError as exc:
        print(f"no stills: {exc}", file=sys.stderr)
        stills = None
    for folder in (args.out, stills):
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
    for case in cases:
        _print(run_case(case, out=args.out, stills=stills))
    print(f"wrote cases_<name>.png and cases_<name>.json into {args.out}"
          + ("" if stills is None else f", the stills case_<name>.png into {stills}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
