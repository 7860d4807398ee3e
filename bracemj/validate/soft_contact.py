r"""MuJoCo's soft contact explained: its force rebuilt from its own quantities, and the
rigid prediction's residual as the contact stiffens and the time step shrinks.

(a) While the force is inside the friction cone, MuJoCo's contact force is the unconstrained
minimizer of its quadratic (Gauss) problem,

.. math::
    f = (A + R)^{-1}\,(a_{ref} - J\,\ddot q_{smooth}),\qquad A = J M^{-1} J^T,

with J the contact rows of ``efc_J``, R = ``efc_R`` and a_ref = ``efc_aref``. Rebuilding f this
way and comparing with ``mj_contactForce`` checks that the solver converged and that the
reading of its quantities is right; the two agree to round-off.

(b) The residual of a rigid prediction has two sources. Eq. 1 is the continuous-time rigid
limit; MuJoCo's ``implicitfast`` step advances the velocity with :math:`M + hD`, so its rigid
limit is Eq. 1 with that matrix (:func:`bracemj.validate.trace._discrete_rigid`). Eq. 1's
residual therefore falls in proportion to h (first-order integrator), while the residual of
the discrete rigid prediction is the contact's softness alone and falls as the contact is
stiffened (solref time constant, solimp impedance).
"""

from __future__ import annotations

import itertools

import numpy as np

from bracemj.scenario import Scenario
from bracemj.validate.common import RUNS, Check, Plot, Section, Table, figure_png, max_rms, new_figure
from bracemj.validate.eq1 import CONE_SLACK
from bracemj.validate.trace import ContactParams, Trace, record

#: Rebuilt and reported force agree to round-off: 30 N x 1e-16 x cond(A + R) (< 1e3 here)
#: is ~1e-12 N; the issue asks for 1e-9 N.
RECONSTRUCTION_TOL_N = 1e-9

#: The residual of Eq. 1 is dominated by the implicit integrator's h D term, first order in h:
#: the fitted log-log slope against h must be 1 within this.
STEP_SLOPE_TOL = 0.1

#: Contact time constants [s] (solref[0], dampratio 1) of the stiffness study; the smallest is
#: MuJoCo's floor 2 h at h = 1 ms (smaller values are clamped unless refsafe is disabled).
TIMECONSTS_S = {False: (0.02, 0.01, 0.005, 0.002), True: (0.02, 0.005)}

#: solimp (d_min, d_max) of the impedance study (MuJoCo's default first).
IMPEDANCES = {False: ((0.9, 0.95), (0.95, 0.99), (0.99, 0.999)), True: ((0.9, 0.95), (0.99, 0.999))}

#: Time steps [s] of the step study.
TIMESTEPS_S = {False: (0.002, 0.001, 0.0005, 0.00025), True: (0.002, 0.001)}


def loglog_slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of log y against log x (the order of convergence)."""
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def _monotone(values: list[float]) -> float:
    """Largest ratio of consecutive values; < 1 means strictly falling."""
    return float(max(b / a for a, b in itertools.pairwise(values)))


def reconstruction(traces: dict[str, Trace]) -> list[Check]:
    """(a): the rebuilt force against ``mj_contactForce`` at every contact step of each run."""
    checks = []
    for name, tr in traces.items():
        inside = tr.in_contact & (np.abs(tr.ft_N) < (1.0 - CONE_SLACK) * tr.mu * tr.fn_N) if name != "frictionless" \
            else tr.in_contact
        err = tr.recon_err_N[inside]
        checks.append(Check(f"soft.reconstruction.{name}_N",
                            f"{name}: max |(A + R)^-1 (a_ref - J qacc_smooth) - MuJoCo's force| over the {err.size} "
                            f"contact steps inside the friction cone (of {int(tr.in_contact.sum())}, transient "
                            "included; on the cone the solver projects and the formula does not apply)",
                            float(np.max(err)), "N", tolerance=RECONSTRUCTION_TOL_N))
    return checks


def _study_run(scenario: Scenario, contact: ContactParams, settle_s: float) -> tuple[float, float]:
    tr = record(scenario, contact=contact)
    w = tr.window(settle_s) & tr.in_contact
    return max_rms((tr.fn_N - tr.f_eq1_N)[w])[1], max_rms((tr.fn_N - tr.f_disc_N)[w])[1]


def convergence(*, quick: bool) -> tuple[list[Check], list[Plot], list[Table]]:
    """(b): Eq. 1 and discrete-rigid residuals against stiffness, impedance and time step."""
    r = RUNS[quick]
    base = Scenario(table_friction=0.0, controller_friction=0.0, duration_s=r["duration_s"])
    default = ContactParams()
    stiff = [(tc, *_study_run(base, ContactParams(timeconst_s=tc), r["settle_s"])) for tc in TIMECONSTS_S[quick]]
    imp = [(d, *_study_run(base, ContactParams(impedance=d), r["settle_s"])) for d in IMPEDANCES[quick]]
    steps = [(h, *_study_run(base.replace(timestep_s=h), default, r["settle_s"])) for h in TIMESTEPS_S[quick]]
    tc = np.array([s[0] for s in stiff])
    soft_tc = [s[2] for s in stiff]
    h = np.array([s[0] for s in steps])
    eq1_h = [s[1] for s in steps]
    soft_imp = [s[2] for s in imp]
    slope_tc = loglog_slope(tc, soft_tc)
    slope_h = loglog_slope(h, eq1_h)
    checks = [
        Check("soft.stiffness.monotone_ratio", "largest ratio of consecutive RMS residuals of the discrete rigid "
              "prediction as solref's time constant shrinks (< 1: falls monotonically)", _monotone(soft_tc), "-",
              tolerance=1.0),
        Check("soft.stiffness.slope", "log-log slope of that residual against the time constant", slope_tc, "-"),
        Check("soft.impedance.monotone_ratio", "largest ratio of consecutive RMS residuals of the discrete rigid "
              "prediction as solimp's impedance rises towards 1 (< 1: falls monotonically)", _monotone(soft_imp), "-",
              tolerance=1.0),
        Check("soft.timestep.monotone_ratio", "largest ratio of consecutive RMS residuals of Eq. 1 as h halves "
              "(< 1: falls monotonically)", _monotone(eq1_h), "-", tolerance=1.0),
        Check("soft.timestep.slope_error", "|log-log slope of Eq. 1's RMS residual against h - 1|: the implicit "
              "step's h D term is first order in h", abs(slope_h - 1.0), "-", tolerance=STEP_SLOPE_TOL),
        Check("soft.timestep.slope", "log-log slope of Eq. 1's RMS residual against h", slope_h, "-"),
    ]
    cols = ("RMS Eq. 1 residual [N]", "RMS discrete-rigid residual [N]")
    tables = [
        Table("Stiffness (solref time constant, dampratio 1, h = 1 ms)", ("time constant [s]", *cols),
              tuple(stiff)),
        Table("Impedance (solimp d_min, d_max; h = 1 ms)", ("solimp", *cols),
              tuple((f"{d[0]:g}, {d[1]:g}", a, b) for d, a, b in imp)),
        Table("Time step (default contact)", ("h [s]", *cols), tuple(steps)),
    ]
    fig, (ax1, ax2) = new_figure(rows=2, height=3.0)
    fig.subplots_adjust(hspace=0.4)
    ax1.loglog(tc, [s[1] for s in stiff], "o-", label="Eq. 1 (continuous rigid)")
    ax1.loglog(tc, soft_tc, "s-", label=f"discrete rigid (softness only), slope {slope_tc:.2f}")
    ax1.set_xlabel("solref time constant [s]")
    ax1.set_ylabel("RMS residual [N]")
    ax1.legend(fontsize=8)
    ax1.xaxis.set_tick_params(labelbottom=True)
    ax2.loglog(h, eq1_h, "o-", label=f"Eq. 1 (continuous rigid), slope {slope_h:.2f}")
    ax2.loglog(h, [s[2] for s in steps], "s-", label="discrete rigid (softness only)")
    ax2.set_xlabel("time step h [s]")
    ax2.set_ylabel("RMS residual [N]")
    ax2.legend(fontsize=8)
    plot = Plot("Convergence of the rigid predictions", figure_png(fig),
                "Frictionless table, RMS residual after the transient. Top: stiffer contact at h = 1 ms. Bottom: "
                "smaller time step at MuJoCo's default contact.")
    return checks, [plot], tables


def run(*, quick: bool, traces: dict[str, Trace]) -> Section:
    """The soft-contact family; ``traces`` are the frictionless and sticking runs of Eq. 1's."""
    checks = reconstruction(traces)
    more, plots, tables = convergence(quick=quick)
    explanation = (
        "MuJoCo's contact is soft: its force solves (A + R) f = a_ref - J qacc_smooth, with a regularizer R and "
        "a reference acceleration a_ref = -b v - k r (solref, solimp). Rebuilding f from efc_J, efc_R, efc_aref "
        "and qacc_smooth reproduces mj_contactForce to round-off, at every step of the frictionless and the "
        "sticking runs (MuJoCo's solver labels some of the elliptic rows CONE; in this planar model their second "
        "tangent row is identically zero and the force is still the quadratic solution).",
        "Eq. 1's residual is mostly not the softness but the time stepping: implicitfast advances the velocity "
        "with M + h D (D = 3.8 N m s/rad per joint), and the contact force settles at the value that keeps the "
        "elbow on the table under that step. That part is first order in h. The discrete rigid prediction, Eq. 1 "
        "with M + h D, removes it; what is left is the softness, and it falls as the contact is stiffened.",
    )
    return Section("soft_contact", "Soft contact versus the rigid table", explanation, tuple(checks + more),
                   tuple(plots), tuple(tables))
