r"""Eq. 1 against MuJoCo's contact force, per step and at the same state, in three regimes.

Eq. 1 solved for the normal force from the torque actually applied,
:math:`f_{n,1} = (a - B\tau)/A` with :math:`\tau` = ``qfrc_actuator``
(:meth:`bracemj.loop.ClosedLoop.eq1_normal_force`), is compared with MuJoCo's normal force
(``mj_contactForce``) of the same state x_k (see :mod:`bracemj.validate.trace` for the timing).

Why they differ, exactly. MuJoCo's solution satisfies
:math:`M\ddot q = \tau + \text{passive} - \text{bias} + j_c^T f_n + Q_t` with :math:`Q_t` the
generalized force of its friction. Multiplying by :math:`B = j_c M^{-1}` and subtracting Eq. 1
(:math:`A f_{n,1} = a - B\tau`, :math:`A = M_c + B q_m`, model friction :math:`Q = q_m f_n`):

.. math::
    f_n - f_{n,1} = \frac{\ddot z_2 - B\,(Q_t - q_m f_n)}{A}

- :math:`\ddot z_2 = j_c \ddot q + \dot j_c \dot q` is the elbow's vertical acceleration, zero
  for the paper's rigid table and small but nonzero in MuJoCo (its implicit time step and its
  soft contact, see :mod:`bracemj.validate.soft_contact`);
- :math:`Q_t - q_m f_n` is the friction MuJoCo applies minus the friction Eq. 1 assumes: all
  of MuJoCo's friction when K = 0 (sticking), the lever arm of the pad's contact point below
  the elbow axis when the elbow slides with K = mu.

Regimes: frictionless table (K = 0, condim 1); sticking elbow (mu = 0.5, elbow held at y_d2),
where the 1-D form misses the tangential force and the 2 x 2 generalization predicts both;
sliding elbow (mu = K = 0.1, y_d2 moving at 0.03 m/s) against MuJoCo's elliptic cone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from bracemj.scenario import Scenario
from bracemj.validate.common import RUNS, Check, Plot, Section, figure_png, max_rms, new_figure
from bracemj.validate.trace import Trace, brace_schedule, record

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Eq. 1's residual in a frictionless or sticking contact must stay below this fraction of
#: f_nd: the issue's 0.1 %. The residual is exactly z''_2 / A, the elbow's vertical acceleration
#: through the table; at h = 1 ms it comes mostly from the implicit step's h D term (first order
#: in h, see :mod:`bracemj.validate.soft_contact`), the softness adds microNewtons.
SOFT_FRACTION_TOL = 1e-3

#: Exact identities (Newton's law in MuJoCo's solution rearranged) close to round-off:
#: forces of 30 N carry ~1e-14 N of double round-off times the conditioning of A (~10);
#: 1e-9 N leaves five orders of margin and is far below any physical effect.
IDENTITY_TOL_N = 1e-9

#: A contact force is on the friction cone when |f_t| >= (1 - this) mu f_n. MuJoCo's elliptic
#: cone puts the sliding force on the cone to round-off.
CONE_SLACK = 1e-6

#: Below this slip speed [m/s] a step on the cone is not counted as sliding.
SLIP_MIN_M_PER_S = 1e-4

#: Sticking requires the force strictly inside the cone, |f_t| / (mu f_n) <= this.
STICK_RATIO_TOL = 0.999

#: The sliding run: table and controller friction, set-point speed and start.
SLIDE_MU = 0.1
SLIDE_SPEED_M_PER_S = 0.03
SLIDE_START_S = 0.5


#: Figure captions of the frictionless and sticking plots.
_CAPTIONS = {
    "Frictionless table": (
        "Top: normal force of MuJoCo and of Eq. 1 (same state, applied torque). Bottom: their "
        "difference after the transient and the elbow's vertical acceleration over M_c, which "
        "explains it exactly."
    ),
    "Sticking elbow": (
        "Friction mu = 0.5 holds the elbow. The paper's 1-D Eq. 1 (K = 0) leaves out the tangential "
        "force, which couples into the normal direction through B Q_t; the 2 x 2 form (normal and "
        "tangential constraint rows) predicts both forces."
    ),
}


def scenarios(*, quick: bool) -> dict[str, Scenario]:
    """The three regimes' scenarios (paper's defaults otherwise)."""
    r = RUNS[quick]
    return {
        "frictionless": Scenario(table_friction=0.0, controller_friction=0.0, duration_s=r["duration_s"]),
        "sticking": Scenario(table_friction=0.5, controller_friction=0.0, duration_s=r["duration_s"]),
        "sliding": Scenario(table_friction=SLIDE_MU, controller_friction=SLIDE_MU, duration_s=r["slide_duration_s"]),
    }


def residual_split(tr: Trace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MuJoCo-minus-Eq.-1 residual and its two exact parts [N] (see the module docstring).

    Returns:
        (residual, soft part z''_2 / A, friction-model part -B (Q_t - q_m f_n) / A).
    """
    k = tr.scenario.controller_friction
    resid = tr.fn_N - tr.f_eq1_N
    soft = tr.elbow_zacc_m_per_s2 / tr.big_a_per_kg
    fric = -(tr.b_qt_m_per_s2 + k * tr.b_jt_per_kg * tr.fn_N) / tr.big_a_per_kg
    return resid, soft, fric


def _prepare(tr: Trace, settle_s: float) -> tuple[np.ndarray, float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Steps after the transient with contact, f_nd [N] and :func:`residual_split`."""
    return tr.window(settle_s) & tr.in_contact, tr.scenario.force_N, residual_split(tr)


def _finish(fig: Figure, ax: Axes, title: str, caption: str) -> Plot:
    """Label the bottom (time) axis, add its legend and render the figure."""
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    return Plot(title, figure_png(fig), caption)


def _residual_checks(prefix: str, label: str, resid: np.ndarray, f_nd: float, *, tol: float | None) -> list[Check]:
    mx, rms = max_rms(resid)
    return [
        Check(f"{prefix}.max_N", f"{label}: max |f_n(MuJoCo) - f_n(Eq. 1)| after the transient", mx, "N"),
        Check(f"{prefix}.rms_N", f"{label}: RMS residual after the transient", rms, "N"),
        Check(f"{prefix}.max_fraction", f"{label}: max residual / f_nd", mx / f_nd, "-", tolerance=tol),
        Check(f"{prefix}.rms_fraction", f"{label}: RMS residual / f_nd", rms / f_nd, "-"),
    ]


def _contact_check(prefix: str, tr: Trace, w: np.ndarray) -> Check:
    return Check(f"{prefix}.contact_fraction", "share of the steps after the transient with the elbow on the table",
                 float(np.mean(tr.in_contact[w])), "-", tolerance=1.0, at_least=True)


def _identity_check(prefix: str, what: str, err: np.ndarray) -> Check:
    return Check(f"{prefix}.identity_N", f"max |{what}|: the residual is exactly explained (Newton's law in "
                 "MuJoCo's solution); round-off only", float(np.max(np.abs(err))), "N", tolerance=IDENTITY_TOL_N)


def frictionless(tr: Trace, *, settle_s: float) -> tuple[list[Check], Plot]:
    """Frictionless table: Eq. 1 with K = 0 is the paper's model; only the softness remains."""
    w, f_nd, (resid, soft, fric) = _prepare(tr, settle_s)
    checks = [_contact_check("eq1.frictionless", tr, tr.window(settle_s))]
    checks += _residual_checks("eq1.frictionless", "frictionless", resid[w], f_nd, tol=SOFT_FRACTION_TOL)
    checks.append(_identity_check("eq1.frictionless", "residual - z''_2/M_c", (resid - soft - fric)[w]))
    fig, (ax1, ax2) = new_figure(rows=2)
    ax1.plot(tr.t_s, tr.fn_N, label="MuJoCo f_n")
    ax1.plot(tr.t_s, tr.f_eq1_N, "--", label="Eq. 1 f_n")
    ax1.set_ylabel("force [N]")
    ax1.set_ylim(0.8 * f_nd, 1.2 * f_nd)
    ax1.legend()
    ax2.plot(tr.t_s[w], 1e3 * resid[w], label="MuJoCo - Eq. 1")
    ax2.plot(tr.t_s[w], 1e3 * soft[w], ":", label="z''_2 / M_c")
    ax2.set_ylabel("residual [mN]")
    return checks, _finish(fig, ax2, "Frictionless table", _CAPTIONS["Frictionless table"])


def sticking(tr: Trace, *, settle_s: float) -> tuple[list[Check], Plot]:
    """Sticking elbow: the 1-D Eq. 1 (K = 0) misses the tangential force; the 2 x 2 form does not."""
    w, f_nd, (resid, soft, fric) = _prepare(tr, settle_s)
    ratio = np.abs(tr.ft_N[w]) / (tr.mu[w] * tr.fn_N[w])
    r2 = tr.fn_N - tr.f2_pred_N[:, 0]
    rt = tr.ft_N - tr.f2_pred_N[:, 1]
    explained2 = np.einsum("kij,kj->ki", tr.a2inv_kg, tr.acc2_m_per_s2)
    _, rms1 = max_rms(resid[w])
    _, rms2 = max_rms(r2[w])
    mxt, rmst = max_rms(rt[w])
    checks = [
        _contact_check("eq1.sticking", tr, tr.window(settle_s)),
        Check("eq1.sticking.cone_ratio_max", "max |f_t| / (mu f_n) after the transient: the contact sticks "
              "(strictly inside the friction cone)", float(np.max(ratio)), "-", tolerance=STICK_RATIO_TOL),
    ]
    checks += _residual_checks("eq1.sticking.1d", "sticking, paper's 1-D Eq. 1 (K = 0)", resid[w], f_nd, tol=None)
    checks.append(_identity_check("eq1.sticking.1d", "residual - z''_2/M_c + B Q_t/M_c", (resid - soft - fric)[w]))
    checks += _residual_checks("eq1.sticking.2x2", "sticking, 2 x 2 Eq. 1 (normal)", r2[w], f_nd, tol=SOFT_FRACTION_TOL)
    checks += [
        Check("eq1.sticking.2x2.tangential_max_N", "sticking, 2 x 2 Eq. 1: max |f_t(MuJoCo) - f_t(2 x 2)|", mxt, "N"),
        Check("eq1.sticking.2x2.tangential_rms_N", "sticking, 2 x 2 Eq. 1: RMS tangential residual", rmst, "N"),
        Check("eq1.sticking.2x2_over_1d_rms", "RMS residual of the 2 x 2 form / of the 1-D form: the "
              "generalization must beat the paper's 1-D Eq. 1", rms2 / rms1, "-", tolerance=1.0),
        _identity_check("eq1.sticking.2x2", "residual - A_2^-1 (J_2 qacc + Jdot_2 qdot)",
                        np.hstack([(r2 - explained2[:, 0])[w], (rt - explained2[:, 1])[w]])),
    ]
    fig, (ax1, ax2, ax3) = new_figure(rows=3, height=2.6)
    ax1.plot(tr.t_s, tr.fn_N, label="MuJoCo f_n")
    ax1.plot(tr.t_s, tr.f_eq1_N, "--", label="Eq. 1, 1-D")
    ax1.plot(tr.t_s, tr.f2_pred_N[:, 0], ":", label="Eq. 1, 2 x 2")
    ax1.set_ylim(0.8 * f_nd, 1.2 * f_nd)
    ax1.set_ylabel("normal [N]")
    ax1.legend(fontsize=8)
    ax2.plot(tr.t_s, tr.ft_N, label="MuJoCo f_t")
    ax2.plot(tr.t_s, tr.f2_pred_N[:, 1], ":", label="2 x 2 f_t")
    ax2.set_ylabel("tangential [N]")
    ax2.legend(fontsize=8)
    ax3.plot(tr.t_s[w], resid[w], label="1-D residual")
    ax3.plot(tr.t_s[w], r2[w], label="2 x 2 residual")
    ax3.set_ylabel("MuJoCo - model [N]")
    return checks, _finish(fig, ax3, "Sticking elbow", _CAPTIONS["Sticking elbow"])


def sliding(tr: Trace, *, settle_s: float) -> tuple[list[Check], Plot]:
    """Sliding elbow: Eq. 1 with K = mu and j_t along the elbow's velocity."""
    w, f_nd, (resid, soft, fric) = _prepare(tr, settle_s)
    mu = tr.scenario.controller_friction
    on_cone = np.abs(tr.ft_N) >= (1.0 - CONE_SLACK) * tr.mu * tr.fn_N
    slides = w & on_cone & (np.abs(tr.slip_m_per_s) > SLIP_MIN_M_PER_S)
    a_times_f = tr.big_a_per_kg * tr.f_eq1_N  # = a - B tau
    f_k0 = a_times_f / tr.mc_per_kg
    a_contact = tr.mc_per_kg - mu * np.sign(tr.slip_m_per_s) * tr.b_jtc_per_kg
    f_contact_jt = a_times_f / a_contact
    _, rms_k = max_rms(resid[slides])
    _, rms_0 = max_rms((tr.fn_N - f_k0)[slides])
    mxc, rmsc = max_rms((tr.fn_N - f_contact_jt)[slides])
    opposes = np.mean(tr.ft_N[slides] * tr.slip_m_per_s[slides] < 0) if slides.any() else float("nan")
    checks = [
        _contact_check("eq1.sliding", tr, tr.window(settle_s)),
        Check("eq1.sliding.sliding_fraction", f"share of the steps after {settle_s:g} s on MuJoCo's friction cone "
              f"and slipping faster than {SLIP_MIN_M_PER_S:g} m/s", float(np.mean(slides[tr.window(settle_s)])),
              "-", tolerance=0.95, at_least=True),
        Check("eq1.sliding.friction_opposes_slip", "share of the sliding steps whose friction opposes the slip",
              float(opposes), "-", tolerance=1.0, at_least=True),
    ]
    checks += _residual_checks("eq1.sliding", f"sliding, Eq. 1 with K = mu = {mu:g}", resid[slides], f_nd, tol=None)
    checks += [
        Check("eq1.sliding.k0_rms_N", "sliding, Eq. 1 with K = 0 (friction ignored): RMS residual", rms_0, "N"),
        Check("eq1.sliding.k_over_k0_rms", "RMS residual with K = mu / with K = 0: the paper's friction term must "
              "help", rms_k / rms_0, "-", tolerance=1.0),
        Check("eq1.sliding.contact_point_jt.max_N", "sliding, Eq. 1 with K = mu and j_t at the pad's contact "
              "point (the lever arm included): max residual", mxc, "N"),
        Check("eq1.sliding.contact_point_jt.rms_N", "sliding, j_t at the contact point: RMS residual", rmsc, "N"),
        Check("eq1.sliding.contact_point_jt.max_fraction", "sliding, j_t at the contact point: max residual / f_nd; "
              "with the lever arm in, only z''_2/A is left, the frictionless bound applies", mxc / f_nd, "-",
              tolerance=SOFT_FRACTION_TOL),
        _identity_check("eq1.sliding.contact_point_jt", "residual - z''_2/A_c with j_t at the contact point: MuJoCo's "
                        "sliding friction is mu f_n against the slip, at the contact point",
                        (tr.fn_N - f_contact_jt - tr.elbow_zacc_m_per_s2 / a_contact)[slides]),
        _identity_check("eq1.sliding", "residual - z''_2/A + B (Q_t - q_m f_n)/A", (resid - soft - fric)[slides]),
    ]
    fig, (ax1, ax2, ax3) = new_figure(rows=3, height=2.6)
    ax1.plot(tr.t_s, tr.fn_N, label="MuJoCo f_n")
    ax1.plot(tr.t_s, tr.f_eq1_N, "--", label="Eq. 1, K = mu")
    ax1.set_ylim(0.8 * f_nd, 1.2 * f_nd)
    ax1.set_ylabel("normal [N]")
    ax1.legend(fontsize=8)
    ax2.plot(tr.t_s, tr.slip_m_per_s, label="slip velocity")
    ax2.set_ylabel("slip [m/s]")
    ax2.legend(fontsize=8)
    t = np.where(slides, tr.t_s, np.nan)
    ax3.plot(t, resid, label="K = mu, j_t at the elbow axis (paper)")
    ax3.plot(t, tr.fn_N - f_k0, label="K = 0")
    ax3.plot(t, tr.fn_N - f_contact_jt, label="K = mu, j_t at the contact point")
    ax3.set_ylabel("MuJoCo - Eq. 1 [N]")
    return checks, _finish(fig, ax3, "Sliding elbow",
                           f"mu = K = {mu:g}; y_d2 moves at {SLIDE_SPEED_M_PER_S:g} m/s from {SLIDE_START_S:g} s. "
                        "Residuals on the sliding steps after the transient.")


def record_regimes(*, quick: bool) -> dict[str, Trace]:
    """Run the three regimes (frictionless, sticking, sliding) and record them."""
    sc = scenarios(quick=quick)
    slide = brace_schedule(start_m=sc["sliding"].brace_y_m, speed_m_per_s=SLIDE_SPEED_M_PER_S, start_s=SLIDE_START_S)
    return {name: record(s, brace=slide if name == "sliding" else None) for name, s in sc.items()}


def run(*, quick: bool, traces: dict[str, Trace]) -> Section:
    """The Eq. 1 family from :func:`record_regimes`'s traces: checks and plots."""
    r = RUNS[quick]
    tr_free, tr_stick, tr_slide = traces["frictionless"], traces["sticking"], traces["sliding"]
    checks, plots = [], []
    for fn, tr, settle in ((frictionless, tr_free, r["settle_s"]), (sticking, tr_stick, r["settle_s"]),
                           (sliding, tr_slide, r["slide_settle_s"])):
        c, p = fn(tr, settle_s=settle)
        checks += c
        plots.append(p)
    explanation = (
        "Each step, Eq. 1 is solved for f_n from the torque MuJoCo actually applied (qfrc_actuator) and compared "
        "with MuJoCo's normal force of the same state: the controller, qfrc_actuator, efc_force and mj_contactForce "
        "are read between mj_step1 and the end of mj_step2, before the integration's new state is evaluated.",
        "The difference is exactly (z''_2 - B (Q_t - q_m f_n)) / A: the elbow's vertical acceleration (zero on a "
        "rigid table; in MuJoCo mostly from the implicit step's h D term, first order in h, plus the contact's "
        "softness, see the next section) plus the friction MuJoCo applies minus the friction Eq. 1 assumes. "
        "The identity rows check this decomposition to round-off.",
        "Sticking: Eq. 13 (f_t = K f_n) describes sliding only; a held elbow carries whatever tangential force the "
        "arm needs, and the 1-D form with K = 0 misses its coupling -B Q_t / M_c into the normal direction. Adding "
        "the tangential row (A becomes 2 x 2) removes it, leaving only the soft-contact part.",
        "Sliding: with K = mu the paper's j_t is taken at the elbow axis, while MuJoCo applies friction at the pad's "
        "contact point r_pad = 5 mm below it; that lever arm is what remains. Taking j_t at the contact point leaves "
        "only the soft-contact part again.",
    )
    return Section("eq1", "Eq. 1 against MuJoCo's contact force", explanation, tuple(checks), tuple(plots))
