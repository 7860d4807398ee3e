"""Gymnasium's 7-dof pusher braced on its table against the same arm free.

Derivation of the case's numbers (``bracemj/cases/pusher.toml``), from the compiled model:

- the static gravity torque g_j of every joint with the elbow at its target and the wrist at
  each of ``SAMPLES`` points of the circle (initial-posture IK from one point to the next),
  and the gear rule k_j = max(k_paper, ceil(max |g_j| / (K I_c))) with I_c =
  :data:`CONTINUOUS_CURRENT_A`;
- f* = argmin_f ||g(q0) - J_c^T f||, the normal force that takes the most static torque off
  the joints at the initial posture.

Runs of the case's duration (30 s): braced (the case: frictionless, see the case file), free
(v = K_v l, no table), braced on tables with friction :data:`FRICTIONS`, and two variants that
split the hand's error (a circle 100 times slower; twice the hand gains). A closed loop stepped alongside the
braced and the free run counts the steps with an active joint-limit row (``data.efc_type``),
which Eq. 1 does not model.

Writes ``pusher_braced_vs_free.json`` into ``--out`` and the figure (hand error, E_sum(t) per
motor, f_n against Eq. 1, energy against friction) to ``--figure``; prints the figures.

    python experiments/pusher_braced_vs_free.py [--out DIR] [--figure PNG] [--duration S]
"""

from __future__ import annotations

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
from bracemj.core.ik import SiteTarget, solve_posture
from bracemj.core.model import Arm, build_model
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import Result, simulate
from bracemj.errors import BracemjError, ContactLostWarning
from bracemj.law.build import initial_qpos

#: The case this experiment is about.
CASE = "pusher"
#: Continuous motor current the gears are sized for [A]: I^2 R = 2.4 W of copper loss per
#: motor of the paper's Table 1 (R = 0.6 Ohm), a loss a small motor sheds without a fan.
CONTINUOUS_CURRENT_A = 2.0
#: The paper's reduction ratio (Table 1), the smallest gear the rule gives [-].
PAPER_GEAR = 3.0
#: Points of the hand's circle at which the static torques are taken [-].
SAMPLES = 36
#: Table frictions of the friction study [-]: a PTFE pad, the paper's table, the file's table
#: (its geoms' default friction 0.8).
FRICTIONS = (0.05, 0.5, 0.8)
#: Factor of the hand gains in the error-budget variant [-].
GAIN_FACTOR = 2.0
#: Factor of the circle's period in the quasi-static error-budget variant [-]: at 100 T_c the
#: hand creeps 0.15 % of its circle per second, so its error is the static one.
SLOW_FACTOR = 100.0
#: Every this many steps go into the figure (the JSON uses every step).
PLOT_EVERY = 10
#: MuJoCo's constraint type of a joint-limit row.
LIMIT_ROW = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT)


def circle_postures(case: Case, arm: Arm, *, samples: int = SAMPLES) -> np.ndarray:
    """qpos [rad] with every brace at its target and the hand at ``samples`` points of its
    circle (t = k T_c / samples), each IK started from the previous posture, (samples, nq)."""
    q = initial_qpos(case, arm)
    braces = [SiteTarget(b.site, b.target_m) for b in case.braces]
    out = []
    for t in np.arange(samples) * case.trajectory.period_s / samples:
        hand = case.trajectory.points(np.array([t]))[0]
        q = solve_posture(arm.model, targets=[*braces, SiteTarget(case.hand, tuple(hand))], q0=q,
                          joints=case.joints)
        out.append(q)
    return np.asarray(out)


def gravity_torques_Nm(arm: Arm, qpos: np.ndarray) -> np.ndarray:
    """The joint torques that hold each posture at rest, g(q) = qfrc_bias at qvel = 0, (k, nv) [N m]."""
    data = mujoco.MjData(arm.model)
    out = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_forward(arm.model, data)
        out.append(data.qfrc_bias[arm.dof_adr].copy())
    return np.asarray(out)


def normal_rows(case: Case, arm: Arm, qpos: np.ndarray) -> np.ndarray:
    """J_c = n^T J of every brace at ``qpos``, (p, nv) [m/rad]."""
    m = arm.model
    data = mujoco.MjData(m)
    data.qpos[:] = qpos
    mujoco.mj_forward(m, data)
    rows = []
    for b in case.braces:
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, b.site)
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, data, jac, None, site)
        rows.append(b.surface.normal_at(data.site_xpos[site]) @ jac[:, arm.dof_adr])
    return np.asarray(rows)


def gear_rule(max_torque_Nm: np.ndarray, *, motorconst_Nm_per_A: float) -> np.ndarray:
    """k_j = max(k_paper, ceil(max |g_j| / (K I_c))): the smallest whole gear at which the
    motor holds the free arm's static load at no more than I_c [-]."""
    need = np.abs(max_torque_Nm) / (motorconst_Nm_per_A * CONTINUOUS_CURRENT_A)
    return np.maximum(PAPER_GEAR, np.ceil(need))


def derivation(case: Case) -> dict:
    """The case's gears and f_nd derived from the model (see the module docstring)."""
    arm = build_model(case)
    q0 = initial_qpos(case, arm)
    g_circle = gravity_torques_Nm(arm, circle_postures(case, arm))
    g0 = gravity_torques_Nm(arm, q0[None])[0]
    jc = normal_rows(case, arm, q0)
    force = np.linalg.lstsq(jc.T, g0, rcond=None)[0]
    # The links the brace's joint (the only non-zero entry of J_c) lifts: its body's subtree
    # without the body itself, whose mass sits on the joint's axis.
    lift = int(arm.model.jnt_bodyid[mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_JOINT,
                                                      case.joints[int(np.argmax(np.abs(jc[0])))])])
    carried_kg = arm.model.body_subtreemass[lift] - arm.model.body_mass[lift]
    weight = float(carried_kg * np.linalg.norm(case.gravity_m_per_s2))
    max_g = np.abs(g_circle).max(axis=0)
    return {
        "joints": list(case.joints),
        "gravity_q0_Nm": g0.tolist(),
        "gravity_max_over_circle_Nm": max_g.tolist(),
        "gear_rule": gear_rule(max_g, motorconst_Nm_per_A=case.motor(0).motorconst_Nm_per_A).tolist(),
        "gear_case": [case.motor(i).gear for i in range(len(case.joints))],
        "continuous_current_A": CONTINUOUS_CURRENT_A,
        "holding_current_free_A": (max_g / (np.array([case.motor(i).gear for i in range(len(case.joints))])
                                            * case.motor(0).motorconst_Nm_per_A)).tolist(),
        "normal_row_q0_m_per_rad": jc.tolist(),
        "force_least_torque_N": force.tolist(),
        "force_case_N": [b.force_N for b in case.braces],
        "weight_carried_by_braced_joint_N": weight,
        "residual_torque_q0_Nm": (g0 - jc.T @ force).tolist(),
    }


def limit_steps(case: Case) -> int:
    """Steps of a run of ``case`` whose constraints include a joint-limit row."""
    loop = ClosedLoop(build_model(case), case)
    count = 0
    for _ in range(case.steps):
        loop.step()
        count += int(np.any(loop.data.efc_type[: loop.data.nefc] == LIMIT_ROW))
    return count


def run_figures(result: Result) -> dict:
    """The figures of one run (the summary's, per motor and per brace)."""
    s = result.summary.to_dict()
    keys = ("status", "energy_J", "energy_after_3s_J", "energy_per_motor_J", "energy_per_motor_after_3s_J",
            "hand_error_max_after_3s_m", "hand_error_rms_after_3s_m", "rank_B_min", "braces")
    return {k: s[k] for k in keys}


def variants(case: Case) -> dict[str, Case]:
    """The runs: the case, free, on frictional tables, and the error-budget variants."""
    out = {"braced": case, "free": case.replace(braced=False)}
    for mu in FRICTIONS:
        out[f"braced_mu_{mu:g}"] = case.replace_brace(0, friction=mu)
    t = case.trajectory
    out["braced_quasi_static"] = case.replace_trajectory(period_s=SLOW_FACTOR * t.period_s)
    out["braced_hand_gain_x2"] = case.replace_trajectory(kp_N_per_m=GAIN_FACTOR * t.kp_N_per_m,
                                                         kd_Ns_per_m=GAIN_FACTOR * t.kd_Ns_per_m)
    return out


def _plot(runs: dict[str, Result], path: Path) -> None:
    braced, free = runs["braced"], runs["free"]
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    for res, label in ((braced, "braced"), (free, "free")):
        s = res.series
        ax[0, 0].plot(s["t_s"][::PLOT_EVERY], 1e3 * s["hand_error_m"][::PLOT_EVERY], label=label)
    ax[0, 0].axhline(20.0, color="k", lw=0.8, ls=":", label="goal 20 mm")
    ax[0, 0].set(xlabel="t [s]", ylabel="hand error [mm]", title="Hand error")
    ax[0, 0].legend()
    names = [j.removeprefix("r_").removesuffix("_joint") for j in braced.case.joints]
    for res, ls in ((braced, "-"), (free, "--")):
        e = res.series["energy_J"][::PLOT_EVERY]
        for j in np.argsort(-e[-1])[:3]:
            ax[0, 1].plot(res.series["t_s"][::PLOT_EVERY], e[:, j], ls=ls,
                          label=f"{'braced' if res.case.braced else 'free'} {names[j]}")
        ax[0, 1].plot(res.series["t_s"][::PLOT_EVERY], e.sum(axis=1), ls=ls, color="k",
                      label=f"{'braced' if res.case.braced else 'free'} E_sum")
    ax[0, 1].set(xlabel="t [s]", ylabel="energy [J]", title="E_sum(t) and its three largest motors")
    ax[0, 1].legend(fontsize=8)
    s = braced.series
    late = s["t_s"] >= SETTLE_TIME_S
    ax[1, 0].plot(s["t_s"][::PLOT_EVERY], s["normal_force_N"][::PLOT_EVERY, 0], label="MuJoCo f_n")
    ax[1, 0].plot(s["t_s"][::PLOT_EVERY], s["normal_force_eq1_N"][::PLOT_EVERY, 0], "--", label="Eq. 1")
    ax[1, 0].axhline(braced.case.braces[0].force_N, color="k", lw=0.8, ls=":", label="f_nd")
    lo, hi = s["normal_force_N"][late, 0].min(), s["normal_force_N"][late, 0].max()
    ax[1, 0].set(xlabel="t [s]", ylabel="normal force [N]", title="Elbow on the table (frictionless)",
                 ylim=(lo - 1.0, hi + 1.0))
    ax[1, 0].legend()
    mus = [0.0, *FRICTIONS]
    energies = [runs["braced"].summary.energy_J] + [runs[f"braced_mu_{mu:g}"].summary.energy_J for mu in FRICTIONS]
    ax[1, 1].plot(mus, energies, "o-", label="braced")
    ax[1, 1].axhline(free.summary.energy_J, color="C1", ls="--", label="free")
    ax[1, 1].set(xlabel="table friction mu [-]", ylabel="E_sum(T) [J]", title="Energy against table friction")
    ax[1, 1].legend()
    fig.suptitle(f"pusher, {braced.case.duration_s:g} s: braced on its table against free")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def _print(doc: dict) -> None:
    d = doc["derivation"]
    print("joint                 max|g| [N m]  gear (rule)  gear (case)  free holding current [A]")
    for j, g, k, kc, i in zip(d["joints"], d["gravity_max_over_circle_Nm"], d["gear_rule"], d["gear_case"],
                              d["holding_current_free_A"], strict=True):
        print(f"  {j:24s} {g:8.4f} {k:9.0f} {kc:12.0f} {i:14.3f}")
    print(f"f* = argmin ||g(q0) - J_c^T f|| = {d['force_least_torque_N'][0]:.3f} N (case {d['force_case_N'][0]:g} N); "
          f"weight beyond the lift {d['weight_carried_by_braced_joint_N']:.2f} N")
    for name, r in doc["runs"].items():
        b = r["braces"][0] if r["braces"] else None
        extra = (f"  f_n mean {b['normal_force_mean_after_3s_N']:.3f} N, Eq. 1 max {b['eq1_residual_max_N']:.2e} N, "
                 f"lost after 3 s {b['contact_lost_after_3s_s']:.3f} s" if b else "")
        print(f"{name:22s} {r['status']:8s} E {r['energy_J']:8.3f} J  E* {r['energy_after_3s_J']:8.3f} J  hand max "
              f"{1e3 * r['hand_error_max_after_3s_m']:6.2f} mm rms {1e3 * r['hand_error_rms_after_3s_m']:6.2f} mm"
              f"{extra}")
    print(f"energy ratio braced / free: E {doc['ratio_energy']:.3f}, E* {doc['ratio_energy_after_3s']:.3f}")
    print(f"steps with a joint-limit row: braced {doc['limit_steps']['braced']}, free {doc['limit_steps']['free']}")


def main() -> int:
    parser = _Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bracemj_out/pusher", help="output folder for the JSON")
    parser.add_argument("--figure", default="docs/pusher_braced_vs_free.png", help="the figure (PNG)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds per run (default: the case's)")
    args = parser.parse_args()
    try:
        case = load_case(CASE)
        if args.duration is not None:
            case = case.replace(duration_s=args.duration)
        out, figure = Path(args.out), Path(args.figure)
        out.mkdir(parents=True, exist_ok=True)
        figure.parent.mkdir(parents=True, exist_ok=True)
        runs = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ContactLostWarning)  # reported in the figures
            for name, c in variants(case).items():
                runs[name] = simulate(c)
        doc = {
            "case": case.to_dict(),
            "derivation": derivation(case),
            "runs": {name: run_figures(r) for name, r in runs.items()},
            "limit_steps": {"braced": limit_steps(case), "free": limit_steps(case.replace(braced=False))},
        }
    except BracemjError as exc:
        sys.stderr.write(f"pusher_braced_vs_free: error: {exc}\n")
        return 2
    doc["ratio_energy"] = doc["runs"]["braced"]["energy_J"] / doc["runs"]["free"]["energy_J"]
    doc["ratio_energy_after_3s"] = doc["runs"]["braced"]["energy_after_3s_J"] / doc["runs"]["free"]["energy_after_3s_J"]
    atomic_write_text(out / "pusher_braced_vs_free.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    _plot(runs, figure)
    _print(doc)
    print(f"wrote {out / 'pusher_braced_vs_free.json'} and {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
