r"""MuJoCo's soft contact explained: its force rebuilt from its own quantities, and the
rigid prediction's residual as the contact stiffens and the time step shrinks.

(a) While every force is inside its friction cone, MuJoCo's contact forces are the
unconstrained minimizer of its quadratic (Gauss) problem over all constraint rows together,

.. math::
    f = (A + R)^{-1}\,(a_{ref} - J\,\ddot q_{smooth}),\qquad A = J M^{-1} J^T,

with J the rows of ``efc_J``, R = ``efc_R`` and a_ref = ``efc_aref``. Rebuilding f this way and
comparing it with ``efc_force`` row by row (per brace) checks that the solver converged and
that the reading of its quantities is right; the two agree to round-off.

(b) The residual of a rigid prediction has two sources. Eq. 1 is the continuous-time rigid
limit; MuJoCo's ``implicitfast`` step advances the velocity with :math:`M + hD`, so its rigid
limit is Eq. 1 with that matrix (:func:`bracemj.validate.mujoco_contact.discrete_rigid`). The
two rigid predictions differ by the step's h D term alone, which falls in proportion to h
(first-order integrator), while the residual of the discrete rigid prediction is the contacts'
softness alone and falls as the contacts are stiffened (solref time constant, solimp
impedance). The time-step checks therefore take the step part, Eq. 1's minus the discrete
rigid prediction's residual: Eq. 1's own residual is that part plus the softness, and falls
with h only where the step part dominates it. An arm without joint damping (D = 0: the UR5,
whose URDF gives none) has no step part, M + hD = M, and its Eq. 1 residual is softness
alone, which does not scale with h: the time-step checks are reported there, not decided. The
studies run the case's frictionless regime; the figures are the RMS over its braces after the
transient.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from bracemj.core import compat
from bracemj.core.case import Case
from bracemj.validate.common import RUNS, Check, Plot, Section, Table, figure_png, max_rms, new_figure
from bracemj.validate.eq1 import CONE_SLACK, RECONTACT_TIMECONSTS
from bracemj.validate.trace import ContactParams, Trace, record

#: Rebuilt and reported force agree to round-off: 30 N x 1e-16 x cond(A + R) (< 1e3 here)
#: is ~1e-12 N; the bound set for it is 1e-9 N.
RECONSTRUCTION_TOL_N = 1e-9

#: The step part of Eq. 1's residual (Eq. 1's minus the discrete rigid prediction's: the implicit
#: integrator's h D term) is first order in h: its fitted log-log slope against h must be 1 within this.
STEP_SLOPE_TOL = 0.1

#: Contact time constants [s] (solref[0], dampratio 1) of the stiffness study, MuJoCo's default
#: first; the last full-report point is MuJoCo's floor 2 h (smaller values are clamped unless
#: refsafe is disabled).
TIMECONSTS_S = {False: (0.02, 0.01, 0.005), True: (0.02, 0.005)}

#: solimp (d_min, d_max) of the impedance study (MuJoCo's default first).
IMPEDANCES = {False: ((0.9, 0.95), (0.95, 0.99), (0.99, 0.999)), True: ((0.9, 0.95), (0.99, 0.999))}

#: Time steps of the step study, as multiples of the case's h.
TIMESTEP_FACTORS = {False: (2.0, 1.0, 0.5, 0.25), True: (2.0, 1.0)}

#: A reduction check (stiffer contact against MuJoCo's default) compares RMS softness residuals
#: over the window past the transients. The residual follows the forcing along the trajectory, so
#: its ratio varies from one part of the run to another (blocks where the forcing is quiet sit
#: at the time step's floor, where stiffening gains nothing); the full run's 7 s average over it,
#: the quick run's 1 s does not. The quick run therefore decides a reduction only when the ratio is
#: on the same side of the tolerance in each of at least this many blocks of
#: :data:`RECONTACT_TIMECONSTS` default contact time constants (a soft-contact transient decays as
#: (1 + t/t_c) e^(-t/t_c), to 5e-4 of its jump in 10 t_c, so the blocks share none): a sign test;
#: were each block as likely above as below, all would agree by chance with probability
#: 2^(1 - MIN_BLOCKS) = 1/16.
MIN_BLOCKS = 5


@dataclasses.dataclass(frozen=True)
class StudyPoint:
    """The residuals of one run of a study after the transient, with every brace in contact.

    Attributes:
        t_s: Times of the window's steps, (k,) [s].
        eq1_N: MuJoCo's minus Eq. 1's normal force, (k, p) [N].
        disc_N: MuJoCo's minus the discrete rigid prediction's, (k, p) [N].
        timestep_s: The run's h [s] (a step at t stands for [t, t + h)).
    """

    t_s: np.ndarray
    eq1_N: np.ndarray
    disc_N: np.ndarray
    timestep_s: float

    @classmethod
    def of(cls, tr: Trace, settle_s: float) -> StudyPoint:
        """The window of ``tr`` from ``settle_s`` [s]."""
        w = tr.window(settle_s) & tr.in_contact.all(axis=1)
        return cls(tr.t_s[w], (tr.fn_N - tr.f_eq1_N)[w], (tr.fn_N - tr.f_disc_N)[w], tr.case.timestep_s)

    @property
    def rms_eq1_N(self) -> float:
        """RMS of Eq. 1's residual over the braces [N]."""
        return max_rms(self.eq1_N)[1]

    @property
    def rms_step_N(self) -> float:
        """RMS of the step part, the difference of the two rigid predictions, over the braces [N]."""
        return max_rms(self.eq1_N - self.disc_N)[1]

    @property
    def rms_disc_N(self) -> float:
        """RMS of the discrete rigid prediction's residual over the braces [N]."""
        return max_rms(self.disc_N)[1]

    def block_rms_disc_N(self, *, start_s: float, block_s: float) -> np.ndarray:
        """RMS of the discrete rigid residual in each whole block of ``block_s`` [s] from ``start_s`` [s]."""
        steps = round(block_s / self.timestep_s)
        index = np.round((self.t_s - start_s) / self.timestep_s).astype(int) // steps
        whole = [b for b in np.unique(index) if np.count_nonzero(index == b) == steps]
        return np.array([max_rms(self.disc_N[index == b])[1] for b in whole])


#: The report section of this family: its anchor and JSON key, and its heading.
KEY, TITLE = "soft_contact", "Soft contact versus rigid surfaces"


def loglog_slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of log y against log x (the order of convergence)."""
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def _monotone(values: list[float]) -> float:
    """Largest ratio of consecutive values; < 1 means strictly falling."""
    return float(max(b / a for a, b in itertools.pairwise(values)))


def _inside_cones(tr: Trace) -> np.ndarray:
    """Steps where every brace in contact is strictly inside its friction cone (all, if frictionless)."""
    ft = np.linalg.norm(np.nan_to_num(tr.ft_N), axis=-1)
    mu = np.nan_to_num(tr.mu)
    inside = ~tr.in_contact | (mu == 0.0) | (ft < (1.0 - CONE_SLACK) * mu * np.nan_to_num(tr.fn_N))
    return inside.all(axis=1) & tr.in_contact.any(axis=1)


def reconstruction(traces: dict[str, Trace]) -> list[Check]:
    """(a): the rebuilt forces against MuJoCo's at every contact step of each run, per brace."""
    checks = []
    for name, tr in traces.items():
        inside = _inside_cones(tr)
        for i, site in enumerate(tr.sites):
            err = tr.recon_err_N[inside & tr.in_contact[:, i], i]
            checks.append(Check(f"soft.reconstruction.{name}.{site}_N",
                                f"{name}, brace {site}: max |(A + R)^-1 (a_ref - J qacc_smooth) - MuJoCo's force| "
                                f"over its rows at the {err.size} contact steps inside the friction cones (of "
                                f"{int(tr.in_contact[:, i].sum())}, transient included; on a cone the solver "
                                "projects and the formula does not apply)",
                                float(np.max(err)) if err.size else float("nan"), "N", tolerance=RECONSTRUCTION_TOL_N))
    return checks


def _model_contact(tr: Trace) -> ContactParams:
    """The contact parameters the trace's first pad has (what its run used)."""
    m, g = tr.arm.model, tr.arm.braces[0].pad_geom
    return ContactParams(timeconst_s=float(m.geom_solref[g, 0]), dampratio=float(m.geom_solref[g, 1]),
                         impedance=(float(m.geom_solimp[g, 0]), float(m.geom_solimp[g, 1])))


def reduction(name: str, description: str, default: StudyPoint, stiffer: StudyPoint, *, quick: bool,
              settle_s: float, block_s: float) -> Check:
    """RMS discrete rigid residual at the stiffer contact / at the default (< 1 passes); on a quick
    run undecided unless every block of the window agrees (:data:`MIN_BLOCKS`).

    Args:
        name: The check's name.
        description: What it compares.
        default: The default contact's residuals.
        stiffer: The stiffer contact's, over the same window.
        quick: Whether the run is the short one (the full run decides on the whole window).
        settle_s: Start of the window [s].
        block_s: Length of a block [s].
    """
    check = Check(name, description, stiffer.rms_disc_N / default.rms_disc_N, "-", tolerance=1.0)
    if not quick:
        return check
    blocks = (stiffer.block_rms_disc_N(start_s=settle_s, block_s=block_s)
              / default.block_rms_disc_N(start_s=settle_s, block_s=block_s))
    below = blocks <= check.tolerance
    if blocks.size >= MIN_BLOCKS and (below.all() or not below.any()):
        return check
    found = (f"its {blocks.size} blocks of {block_s:g} s give ratios {np.min(blocks):.3g} to {np.max(blocks):.3g}"
             if blocks.size else "it has no whole block")
    return dataclasses.replace(check, undecided=(
        f"the quick run cannot decide it: {found}; the ratio follows the forcing along the trajectory, and a 1 s "
        f"window decides only when each of at least {MIN_BLOCKS} blocks is on one side of the tolerance; rerun "
        "without --quick (its 7 s window averages over the forcing)"))


def _step_checks(base: Trace, steps: list[tuple[float, StudyPoint]]) -> list[Check]:
    """The time-step checks on the step part (the difference of the two rigid predictions) of
    the study's runs at each h [s]; reported only where no joint has damping (no h D term)."""
    h = np.array([x for x, _ in steps])
    step_h = [pt.rms_step_N for _, pt in steps]
    damped = bool(np.any(compat.joint_damping(base.arm.model) > 0.0))   # else no h D term: M + hD = M
    no_step = "" if damped else (" (reported only: no joint has damping, D = 0, so M + hD = M and Eq. 1's residual "
                                 "is the softness alone, which does not scale with h)")
    return [
        Check("soft.timestep.monotone_ratio", "largest ratio of consecutive RMS step parts (Eq. 1's minus the "
              f"discrete rigid prediction's residual) as h halves (< 1: falls monotonically){no_step}",
              _monotone(step_h) if damped else float("nan"), "-", tolerance=1.0 if damped else None),
        Check("soft.timestep.slope_error", "|log-log slope of the RMS step part against h - 1|: the implicit step's "
              f"h D term is first order in h{no_step}", abs(loglog_slope(h, step_h) - 1.0) if damped else float("nan"),
              "-", tolerance=STEP_SLOPE_TOL if damped else None),
    ]


def convergence(base: Trace, *, quick: bool) -> tuple[list[Check], list[Plot], list[Table]]:
    """(b): Eq. 1 and discrete-rigid residuals against stiffness, impedance and time step.

    Args:
        base: The frictionless regime's trace (recorded with ``discrete_rigid``); reused for
            the study points that are its own run.
        quick: The short study.
    """
    settle = RUNS[quick]["settle_s"]
    case: Case = base.case
    h0 = case.timestep_s
    own = _model_contact(base)

    def study(c: Case, contact: ContactParams) -> StudyPoint:
        if c == case and contact == own:
            return StudyPoint.of(base, settle)
        return StudyPoint.of(record(c, contact=contact, forces_only=True, discrete_rigid=True), settle)

    floor = () if quick else (2.0 * h0,)
    tcs = [tc for tc in (*TIMECONSTS_S[quick], *floor) if tc >= 2.0 * h0]
    stiff = [(tc, study(case, ContactParams(timeconst_s=tc))) for tc in tcs]
    imp = [(d, study(case, ContactParams(impedance=d))) for d in IMPEDANCES[quick]]
    hs = [f * h0 for f in TIMESTEP_FACTORS[quick]]
    steps = [(h, study(case.replace(timestep_s=h), ContactParams())) for h in hs]
    tc = np.array([x for x, _ in stiff])
    soft_tc = [pt.rms_disc_N for _, pt in stiff]
    h = np.array([x for x, _ in steps])
    eq1_h = [pt.rms_eq1_N for _, pt in steps]
    soft_imp = [pt.rms_disc_N for _, pt in imp]
    slope_tc = loglog_slope(tc, soft_tc)
    slope_h = loglog_slope(h, eq1_h)
    blocks = {"quick": quick, "settle_s": settle, "block_s": RECONTACT_TIMECONSTS * own.timeconst_s}
    checks = [
        reduction("soft.stiffness.reduction", "RMS residual of the discrete rigid prediction at the stiffest contact "
                  "/ at MuJoCo's default (< 1: stiffening the contact removes softness)", stiff[0][1], stiff[-1][1],
                  **blocks),
        Check("soft.stiffness.monotone_ratio", "largest ratio of consecutive RMS residuals of the discrete rigid "
              "prediction as solref's time constant shrinks (< 1: falls monotonically; it flattens at a floor set "
              "by the time step)", _monotone(soft_tc), "-"),
        Check("soft.stiffness.slope", "log-log slope of that residual against the time constant", slope_tc, "-"),
        reduction("soft.impedance.reduction", "RMS residual of the discrete rigid prediction at the highest "
                  "impedance / at MuJoCo's default (< 1)", imp[0][1], imp[-1][1], **blocks),
        Check("soft.impedance.monotone_ratio", "largest ratio of consecutive RMS residuals of the discrete rigid "
              "prediction as solimp's impedance rises towards 1 (< 1: falls monotonically)", _monotone(soft_imp), "-"),
        *_step_checks(base, steps),
        Check("soft.timestep.slope", "log-log slope of Eq. 1's RMS residual against h (the step part plus the "
              "softness)", slope_h, "-"),
    ]
    cols = ("RMS Eq. 1 residual [N]", "RMS discrete-rigid residual [N]")
    step_cols = (*cols, "RMS step part [N]")
    tables = [
        Table(f"Stiffness (solref time constant, dampratio 1, h = {h0:g} s)", ("time constant [s]", *cols),
              tuple((x, pt.rms_eq1_N, pt.rms_disc_N) for x, pt in stiff)),
        Table(f"Impedance (solimp d_min, d_max; h = {h0:g} s)", ("solimp", *cols),
              tuple((f"{d[0]:g}, {d[1]:g}", pt.rms_eq1_N, pt.rms_disc_N) for d, pt in imp)),
        Table("Time step (default contact)", ("h [s]", *step_cols),
              tuple((x, pt.rms_eq1_N, pt.rms_disc_N, pt.rms_step_N) for x, pt in steps)),
    ]
    # Two quantities on two x axes: the time constant [s] and the time step [s] are not one axis.
    fig, (ax1, ax2) = new_figure(rows=2, height=3.0, sharex=False)
    fig.subplots_adjust(hspace=0.45)
    ax1.loglog(tc, [pt.rms_eq1_N for _, pt in stiff], "o-", label="Eq. 1 (continuous rigid)")
    ax1.loglog(tc, soft_tc, "s-", label=f"discrete rigid (softness only), slope {slope_tc:.2f}")
    ax1.set_xlabel("solref time constant t_c [s]")
    ax1.set_ylabel("RMS residual [N]")
    ax1.legend(fontsize=8)
    ax2.loglog(h, eq1_h, "o-", label=f"Eq. 1 (continuous rigid), slope {slope_h:.2f}")
    ax2.loglog(h, [pt.rms_disc_N for _, pt in steps], "s-", label="discrete rigid (softness only)")
    ax2.set_xlabel("time step h [s]")
    ax2.set_ylabel("RMS residual [N]")
    ax2.legend(fontsize=8)
    plot = Plot("Convergence of the rigid predictions", figure_png(fig),
                f"Frictionless surfaces, RMS residual over the braces after the transient. Top: stiffer contact at "
                f"h = {h0:g} s. Bottom: smaller time step at MuJoCo's default contact.")
    return checks, [plot], tables


def run(traces: dict[str, Trace], *, quick: bool) -> Section:
    """The soft-contact family from the Eq. 1 regimes' traces (frictionless and sticking)."""
    if not traces:
        return Section(KEY, TITLE, (), skipped="the case has no braces "
                       "under force control (a free arm): no contact to analyse")
    checks = reconstruction({k: traces[k] for k in ("frictionless", "sticking")})
    more, plots, tables = convergence(traces["frictionless"], quick=quick)
    per_joint = np.unique(np.round(compat.joint_damping(traces["frictionless"].arm.model), 6))
    damping = ", ".join(f"{x:.3g}" for x in per_joint)
    explanation = (
        "MuJoCo's contacts are soft: their forces solve (A + R) f = a_ref - J qacc_smooth, with a regularizer R and "
        "a reference acceleration a_ref = -b v - k r (solref, solimp). Rebuilding f from efc_J, efc_R, efc_aref "
        "and qacc_smooth (all constraint rows together, since the braces' contacts couple through M^-1) reproduces "
        "MuJoCo's forces to round-off at every step of the frictionless and the sticking runs (MuJoCo's solver "
        "labels some elliptic rows CONE; on a planar arm their out-of-plane tangent row is identically zero and "
        "the force is still the quadratic solution).",
        "Eq. 1's residual is mostly not the softness but the time stepping: implicitfast advances the velocity "
        f"with M + h D (D = {damping} N m s/rad per joint), and the contact forces settle at the values that keep "
        "the braces on their surfaces under that step. That part is first order in h. The discrete rigid "
        "prediction, Eq. 1 with M + h D, removes it; what is left is the softness, and it falls as the contact is "
        "stiffened.",
    )
    return Section(KEY, TITLE, explanation, tuple(checks + more),
                   tuple(plots), tuple(tables))
