r"""Energy balances of the motors and of the arm, step by step as MuJoCo integrates them.

Motor i (Eq. 21 with the gear, :math:`L\dot I = v - RI - Kk\dot q_i`, q_i its joint): over a step MuJoCo holds
v and the back-EMF :math:`e = Kk\dot q_k`, so the current is an exponential towards
:math:`I_\infty = (v - e)/R` with time constant :math:`\tau = L/R`, and

.. math::
    \int v I\,dt = \int R I^2\,dt + \tfrac12 L (I_{k+1}^2 - I_k^2) + \int e I\,dt

holds exactly; the copper loss is the integral of the exponential started at :math:`I_k`,
while the input and the magnetic energy use MuJoCo's :math:`I_{k+1}`. The balance closes to
round-off only if MuJoCo's current update is the exact solution of the motor equation.

Arm: shaft work (``qfrc_actuator``) = change of kinetic + potential energy (MuJoCo's
``energy``, rotor inertia included) + viscous loss (joint damping and reflected reducer
friction) - work of the contact forces - work of the joint-side constraint rows (dry joint
friction, limits, equalities: ``qfrc_joint_side``; the two make ``qfrc_constraint``). Powers
are taken at the step's mean velocity (v_k + v_{k+1}) / 2. MuJoCo's semi-implicit step is first order, so the
balance closes to O(h): the gap halves with h, which the report shows by running at h / 2. It
does so at every instant, G_{h/2}(t) = G_h(t) / 2 + O(h^2) for the gap G accumulated up to t, so
the order is read off the whole history (:func:`order_ratio`), not off the run's last instant,
where a signed gap that crosses zero (the UR5's quick run: 2.2 mJ at 1.5 s, -1.2 uJ at its end)
leaves only the O(h^2) rest.

The run is the case as given (its own friction and controller), braced or free, over the
report's run length.
"""

from __future__ import annotations

import numpy as np

from bracemj.core import compat
from bracemj.core.case import Case
from bracemj.core.energy import step_energy
from bracemj.validate.common import RUNS, Check, Plot, Section, Table, figure_png, new_figure
from bracemj.validate.trace import Trace, record

#: The closure bound: each balance within 0.5 % of its input.
CLOSURE_TOL = 5e-3

#: Exact motor balance: per-step round-off (~1e-16 x |v I h|) summed over the run stays far
#: below 1e-9 of the input.
MOTOR_TOL = 1e-9

#: First-order integrator: halving h must halve the arm's gap history; the ratio (:func:`order_ratio`)
#: must be 0.5 within this.
ORDER_TOL = 0.1


#: The report section of this family: its anchor and JSON key, and its heading.
KEY, TITLE = "energy", "Energy balance"


def motor_terms(tr: Trace) -> dict[str, np.ndarray]:
    """Per-step, per-motor energies [J]: input, copper, magnetic, shaft (steps, nu); motor i
    drives the case's joint i (dof ``arm.dof_adr[i]``)."""
    arm, h = tr.arm, tr.case.timestep_s
    r, ell, k_m, gear = arm.resistance_ohm, arm.inductance_H, arm.motorconst_Nm_per_A, arm.gear
    v, i0, i1 = tr.ctrl_V, tr.act_before, tr.act_after
    qdot = tr.qvel_before[:, arm.dof_adr]
    e = k_m * gear * qdot
    e_in = step_energy(voltage_V=v, current_before_A=i0, current_after_A=i1, joint_velocity_rad_per_s=qdot,
                       resistance_ohm=r, inductance_H=ell, motorconst_Nm_per_A=k_m, gear=gear, timestep_s=h)
    charge = ((v - e) * h - ell * (i1 - i0)) / r  # the step's charge [C]; e_in = v * charge
    tau = ell / r
    i_inf = (v - e) / r
    c = i0 - i_inf
    decay1 = tau * (1.0 - np.exp(-h / tau))
    decay2 = 0.5 * tau * (1.0 - np.exp(-2.0 * h / tau))
    copper = r * (i_inf**2 * h + 2.0 * i_inf * c * decay1 + c**2 * decay2)
    magnetic = 0.5 * ell * (i1**2 - i0**2)
    return {"input": e_in, "copper": copper, "magnetic": magnetic, "shaft": e * charge}


def arm_step_terms(tr: Trace) -> dict[str, np.ndarray]:
    """Arm energies of each step k = 0 .. n-2 (so that x_{k+1} is recorded), (n - 1,) [J]."""
    h = tr.case.timestep_s
    vbar = 0.5 * (tr.qvel_before + tr.qvel_after)[:-1]
    damping = compat.joint_damping(tr.arm.model)
    pe, ke = tr.energy_J[:, 0], tr.energy_J[:, 1]
    return {
        "shaft": h * np.sum(tr.qfrc_actuator[:-1] * vbar, axis=1),
        "kinetic": np.diff(ke),
        "potential": np.diff(pe),
        "viscous": h * np.sum(damping * vbar * vbar, axis=1),
        "contact": h * np.sum((tr.qfrc_constraint - tr.qfrc_joint_side)[:-1] * vbar, axis=1),
        "joint_side": h * np.sum(tr.qfrc_joint_side[:-1] * vbar, axis=1),
    }


def arm_terms(tr: Trace) -> dict[str, float]:
    """Arm energies over the run [J] (:func:`arm_step_terms` summed)."""
    return {name: float(np.sum(e)) for name, e in arm_step_terms(tr).items()}


def _arm_gap(terms):
    """Shaft work minus where it went [J], of the run (floats) or of each step (arrays)."""
    return terms["shaft"] - (terms["kinetic"] + terms["potential"] + terms["viscous"] - terms["contact"]
                             - terms["joint_side"])


def order_ratio(tr: Trace, tr_half: Trace) -> float:
    r"""How the arm's gap history scales as h halves: the least-squares ratio over the instants
    t_k = k h both runs share,

    .. math::
        \rho = \frac{\sum_k G_{h/2}(t_k)\,G_h(t_k)}{\sum_k G_h(t_k)^2},

    with G the gap accumulated up to t_k; 1/2 for a first-order step (``tr_half`` the run at h / 2).
    """
    gap = np.cumsum(_arm_gap(arm_step_terms(tr)))
    gap_half = np.cumsum(_arm_gap(arm_step_terms(tr_half)))[1::2][:gap.size]
    return float(gap_half @ gap[:gap_half.size] / (gap[:gap_half.size] @ gap[:gap_half.size]))


def energy_case(case: Case, *, quick: bool) -> Case:
    """The case the energy family runs: the case as given, over the report's run length."""
    return case.replace(duration_s=RUNS[quick]["duration_s"])


def run(case: Case, *, quick: bool, traces: dict[str, Trace]) -> Section:
    """The energy family: the case at h and h / 2 (a recorded trace of the same run is reused).

    Args:
        case: The case.
        quick: Short runs.
        traces: Already recorded runs (the Eq. 1 regimes); one whose case is
            :func:`energy_case` is reused.
    """
    base = energy_case(case, quick=quick)
    tr = next((t for t in traces.values() if t.case == base), None)
    if tr is None:
        tr = record(base)
    tr_half = record(base.replace(timestep_s=base.timestep_s / 2), forces_only=True)
    mt = {k: v.sum(axis=0) for k, v in motor_terms(tr).items()}
    motor_gap = mt["input"] - mt["copper"] - mt["magnetic"] - mt["shaft"]
    total_in = float(mt["input"].sum())
    at, at_half = arm_terms(tr), arm_terms(tr_half)
    gap, gap_half = _arm_gap(at), _arm_gap(at_half)
    shaft_e = float(mt["shaft"].sum())
    checks = [
        Check("energy.motor.closure_fraction", "max over motors of |input - copper - magnetic - shaft| / total "
              "electrical input: MuJoCo's current update is the exact solution of the motor equation",
              float(np.max(np.abs(motor_gap)) / abs(total_in)), "-", tolerance=MOTOR_TOL),
        Check("energy.motor.input_J", "electrical input of all motors, E_sum(T)", total_in, "J"),
        Check("energy.arm.closure_fraction", "|shaft work - (dKE + dPE + viscous - contact work - joint-side "
              "constraint work)| / shaft work",
              abs(gap) / abs(at["shaft"]), "-", tolerance=CLOSURE_TOL),
        Check("energy.arm.gap_J", "arm balance gap at h", gap, "J"),
        Check("energy.arm.gap_half_step_J", "arm balance gap at h / 2", gap_half, "J"),
        Check("energy.arm.order_error", "|rho - 1/2|, rho the least-squares ratio of the gap accumulated up to "
              "each instant at h / 2 to that at h: the gap is the first-order integrator's",
              abs(order_ratio(tr, tr_half) - 0.5), "-", tolerance=ORDER_TOL),
        Check("energy.shaft.electrical_vs_mechanical_fraction", "|motor shaft work (e I) - arm shaft work "
              "(qfrc_actuator . qdot)| / arm shaft work: the same power sampled at different instants of a step",
              abs(shaft_e - at["shaft"]) / abs(at["shaft"]), "-", tolerance=CLOSURE_TOL),
    ]
    names = ("input", "copper", "magnetic", "shaft")
    motor_table = Table("Motor energies over the run [J]", ("motor", *names, "input - rest"),
                        tuple((f"motor_{j}", *(float(mt[n][i]) for n in names), float(motor_gap[i]))
                              for i, j in enumerate(case.joints)))
    arm_names = ("shaft", "kinetic", "potential", "viscous", "contact", "joint_side")
    arm_table = Table("Arm energies over the run [J]", ("h [s]", *arm_names, "gap"),
                      tuple((t.case.timestep_s, *(a[n] for n in arm_names), _arm_gap(a))
                            for t, a in ((tr, at), (tr_half, at_half))))
    e_steps = motor_terms(tr)
    fig, (ax,) = new_figure(rows=1, height=3.4)
    for name in names:
        ax.plot(tr.t_s, np.cumsum(e_steps[name].sum(axis=1)), label=f"{name} (all motors)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("cumulative energy [J]")
    ax.legend(fontsize=8)
    kind = "braced" if case.active_braces else "free"
    plot = Plot("Where the electrical energy goes", figure_png(fig),
                f"Cumulative input, copper loss, magnetic energy and shaft work of the {len(case.joints)} motors, "
                f"{kind} case {case.name!r}.")
    explanation = (
        "Motors: within a step MuJoCo holds v and the back-EMF and integrates the winding current exactly, so "
        "input = copper loss + magnetic energy + shaft work closes to round-off when the copper loss is the "
        "integral of the exponential current started at I_k and the input uses MuJoCo's I_{k+1}; the table gives "
        "each motor's balance.",
        "Arm: shaft work = d(kinetic + potential) + viscous loss - contact work - work of the constraint rows that "
        "are not contacts (dry joint friction, limits, equalities; negative: dry friction dissipates). The step is "
        "semi-implicit (first order): forces of x_k, damping at v_{k+1}, positions advanced with v_{k+1}; any "
        "quadrature of the powers therefore closes only to O(h). The report runs the case again at h / 2 and the "
        "gap halves.",
        "Motor shaft work e Q (back-EMF of x_k times the step's charge) and arm shaft work (k K I_{k+1} at the "
        "mean velocity) are the same power sampled at different instants of the step; they too differ by O(h).",
    )
    return Section(KEY, TITLE, explanation, tuple(checks), (plot,), (motor_table, arm_table))
