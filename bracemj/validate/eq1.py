r"""Eq. 1 against MuJoCo's contact forces, per brace, per step and at the same state, in three
regimes.

Eq. 1 solved for the normal forces from the generalized force actually applied,
:math:`f_{n,1} = A^{-1}(a - B\tau)` with :math:`\tau` = ``qfrc_actuator`` + :math:`Q_j`, the
constraint rows that are not contacts (joint friction ``frictionloss``, joint and tendon limits,
equality constraints: :func:`bracemj.validate.mujoco_contact.joint_side_force`; the passive
forces are in a), is compared with MuJoCo's normal force of each brace (``mj_contactForce``) at
the same state x_k (see :mod:`bracemj.validate.trace`).

Why they differ, exactly. MuJoCo's solution satisfies
:math:`M\ddot q = \tau + \text{passive} - \text{bias} + J_c^T f_n + Q_t + g` with :math:`Q_t` the
generalized force of its contacts beyond the normal forces (friction) and g what its
constraint solver leaves of Newton's law when it stops at its tolerance (0 at convergence,
:attr:`bracemj.validate.trace.Trace.b_gap_m_per_s2`). Multiplying by
:math:`B = J_c M^{-1}`, adding the drift and subtracting Eq. 1
(:math:`A f_{n,1} = a - B\tau`, :math:`A = M_c - B J_t^T K`, :math:`M_c = B J_c^T`):

.. math::
    f_n - f_{n,1} = A^{-1}\left[\ddot c - B Q_t - (M_c - A) f_n - B g\right]

- :math:`\ddot c_i = j_{ci}\ddot q + n_i^T\dot J_i\dot q + \dot r_i^T H_i \dot r_i` is brace i's
  acceleration through its surface, zero for the paper's rigid surface and small but nonzero
  in MuJoCo (its implicit time step and its soft contact, :mod:`bracemj.validate.soft_contact`);
- :math:`-B Q_t - (M_c - A) f_n = -B(Q_t + J_t^T K f_n)` is the friction MuJoCo applies minus the
  friction Eq. 1 assumes: all of MuJoCo's friction when K = 0 (sticking); when a brace slides
  with K = mu, the lever arm of the pad's contact point below the site and the direction of
  MuJoCo's sliding friction. That acts at the contact point with magnitude mu f_n, against
  :math:`u = (a_t + b v_t)/|a_t + b v_t|` (its soft elliptic cone,
  :func:`bracemj.validate.mujoco_contact.soft_friction_direction`) rather than against the slip
  :math:`s = v_t/|v_t|` (Coulomb's law, the paper's). With
  :math:`A_c = M_c - \mu B J_{cp}^T s` (j_t at the contact point, along the slip)

  .. math::
      f_n - A_c^{-1}(a - B\tau) = A_c^{-1}\left[\ddot c - B g + \mu f_n B J_{cp}^T (u - s)\right].

  On a planar arm a_t and v_t lie on one tangent and u = s; on a 3-D arm whose slip turns
  they differ by about :math:`|a_t \times v_t| / (b |v_t|^2)`, first order in the contact's
  time constant (Coulomb's law is the stiff limit).

Regimes (the case's braces, arm, trajectory and targets under the paper's law, Eqs. 23-25;
only friction and set-points change):
frictionless (mu = K = 0, condim 1); sticking (mu = 0.5, K = 0), where the paper's p x p
normal-only form misses the tangential forces and the form with each brace's tangent rows
(2 x 2 per brace on a planar arm) predicts both; sliding (mu = K = 0.1, the set-points moving
along the surfaces at 0.03 m/s) against MuJoCo's elliptic cone. Where the case's contact makes the
residual of the rigid forms exceed the bound, the regime is re-run at a stiffer contact and the
bound checked there (:data:`STIFF_CONTACT` for sticking, :data:`STIFF_SLIDE_CONTACT` for sliding).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from bracemj.core.case import Case
from bracemj.validate.common import RUNS, Check, Plot, Section, figure_png, max_rms, new_figure
from bracemj.validate.trace import ContactParams, Slide, Trace, record

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Eq. 1's residual in a frictionless or sticking contact must stay below this fraction of
#: f_nd: the 0.1 % bound set for it. The residual is exactly A^-1 c'', the braces' acceleration through
#: their surfaces; at h = 1 ms it comes mostly from the implicit step's h D term (first order in
#: h, see :mod:`bracemj.validate.soft_contact`), the softness adds microNewtons.
SOFT_FRACTION_TOL = 1e-3

#: Exact identities (Newton's law in MuJoCo's solution rearranged) close to round-off:
#: forces of 30 N carry ~1e-14 N of double round-off times the conditioning of A (~10-100);
#: 1e-9 N leaves four orders of margin and is far below any physical effect. Newton's law
#: holds in MuJoCo's solution only as far as its constraint solver converged: stopped at its
#: tolerance (relative cost improvement 1e-8) it can leave a gradient g of order
#: sqrt(tolerance), 1.2e-4 N in the pusher's 10 s sticking run; the identities include that
#: solver part, -A^-1 B g, and report it (``solver_fraction``).
IDENTITY_TOL_N = 1e-9

#: Unit vectors computed twice in double precision (MuJoCo's cone, the formula of
#: :func:`bracemj.validate.mujoco_contact.soft_friction_direction`) agree to ~1e-16 times the few
#: operations between them; 1e-12 leaves four orders of margin.
DIRECTION_TOL = 1e-12

#: A contact force is on the friction cone when |f_t| >= (1 - this) mu f_n. MuJoCo's elliptic
#: cone puts the sliding force on the cone to round-off.
CONE_SLACK = 1e-6

#: Below this slip speed [m/s] a step on the cone is not counted as sliding.
SLIP_MIN_M_PER_S = 1e-4

#: Sticking requires the force strictly inside the cone, |f_t| / (mu f_n) <= this.
STICK_RATIO_TOL = 0.999

#: After a brace regains contact, or the controller switches its K on, the soft contact's
#: transient (critically damped, time constant solref[0]) decays as (1 + t/tc) e^(-t/tc):
#: after this many time constants a 2 N jump is down to 1 mN, below the 1e-3 f_nd bound; the
#: sliding residuals skip those steps.
RECONTACT_TIMECONSTS = 10.0

#: Surface friction of the sticking regime [-] (the paper's table).
STICK_MU = 0.5

#: Surface and controller friction of the sliding regime [-].
SLIDE_MU = 0.1

#: The paper's sliding term K B J_t^T takes j_t at the braced site; MuJoCo's friction acts at the
#: contact point, a pad radius away. With s the site's term and d the lever arm's correction
#: (contact point's term - s), the site's model beats ignoring friction for certain when
#: |d| < |s| / 2 (|f - f_K| ~ |d| against |f - f_0| ~ |s + d| >= |s| - |d|); above that, whether
#: the paper's term helps depends on the case, and its check is reported only.
LEVER_PREMISE_RATIO = 0.5

#: The sliding regime's set-points: 0.03 m/s along the surface from 0.5 s.
SLIDE = Slide(speed_m_per_s=0.03, start_s=0.5)

#: The stiffest contact of the soft-contact study (its quick run's time constant and impedance,
#: :mod:`bracemj.validate.soft_contact`): where the sticking residual at the case's own contact
#: exceeds the bound, the residual is A_2^-1 c'' (the identity row), the contacts' softness, which
#: vanishes in the rigid limit Eq. 1 is; the bound is then checked on this contact (its time
#: constant at least the 2 steps MuJoCo needs).
STIFF_CONTACT = ContactParams(timeconst_s=0.005, impedance=(0.99, 0.999))

#: The sliding regime's stiff contact: the soft-contact study's stiffest time constant at MuJoCo's
#: default impedance (the study's stiffness series). Where a contact-point form's sliding residual
#: at the case's contact exceeds the bound it is A_u^-1 c'', the softness (the identity rows), and
#: the bound is checked here (:func:`_stiff_sliding`). The rigid limit is approached through the
#: time constant alone: :data:`STIFF_CONTACT`'s impedance (0.99, 0.999) shrinks the regularization
#: R = (1 - d)/d A_ii with which the contact carries f_n tenfold (friction arm: R f_n 0.023 against
#: 0.25 m/s^2 at its own contact) and, with the time constant (k = 1/(d_max t_c)^2), the penetration
#: at which the pad carries f_n, about R f_n / k, eightyfold (median 1.1 against 88 micrometres),
#: while the paper's law, whose sliding term puts the friction at the site and not at the contact
#: point, drives the pad's normal acceleration by up to 0.27 m/s^2 there (the lever-arm part). The
#: sliding pad then leaves its surface every few steps and no step is :data:`RECONTACT_TIMECONSTS`
#: time constants past a re-contact: the regime's premise, steady sliding, is never met (measured:
#: no steady step at a set-point speed of 0.03 m/s in 12 s, contact on 88 % of the steps, nor at
#: 0.06 and 0.1 m/s in the quick run).
STIFF_SLIDE_CONTACT = ContactParams(timeconst_s=STIFF_CONTACT.timeconst_s)


#: The report section of this family: its anchor and JSON key, and its heading.
KEY, TITLE = "eq1", "Eq. 1 against MuJoCo's contact forces"


def with_friction(case: Case, *, mu: float, k: float) -> Case:
    """``case`` with every brace's surface friction ``mu`` and controller friction ``k``, under the
    paper's force law (``force_law = "normal"``: the law these checks' Eq. 1 is the model of)."""
    for i in range(len(case.braces)):
        case = case.replace_brace(i, friction=mu, controller_friction=k, force_law="normal")
    return case


def regime_cases(case: Case, *, quick: bool) -> dict[str, Case]:
    """The three regimes of ``case`` (run lengths from :data:`~bracemj.validate.common.RUNS`),
    under the paper's law (Eqs. 23-25), whose model Eq. 1 is, whatever the case's controller."""
    r = RUNS[quick]
    case = case.replace(controller="paper")
    return {
        "frictionless": with_friction(case, mu=0.0, k=0.0).replace(duration_s=r["duration_s"]),
        "sticking": with_friction(case, mu=STICK_MU, k=0.0).replace(duration_s=r["duration_s"]),
        "sliding": with_friction(case, mu=SLIDE_MU, k=SLIDE_MU).replace(duration_s=r["slide_duration_s"]),
    }


def record_regimes(case: Case, *, quick: bool) -> dict[str, Trace]:
    """Run and record the three regimes of a braced case (empty for a free arm)."""
    if not case.active_braces:
        return {}
    c = regime_cases(case, quick=quick)
    return {
        "frictionless": record(c["frictionless"], reconstruction=True, discrete_rigid=True),
        "sticking": record(c["sticking"], reconstruction=True, tangential_rows=True),
        "sliding": record(c["sliding"], slide=SLIDE),
    }


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per step, A^-1 b: (T, p, p), (T, p) -> (T, p)."""
    return np.linalg.solve(a, b[..., None])[..., 0]


def residual_split(tr: Trace) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """MuJoCo-minus-Eq.-1 residual and its three exact parts, each (T, p) [N] (module docstring).

    Returns:
        (residual, soft part A^-1 c'', friction-model part -A^-1 (B Q_t + (M_c - A) f_n),
        solver part -A^-1 B g: what MuJoCo's constraint solver leaves of Newton's law when it
        stops at its tolerance, :attr:`~bracemj.validate.trace.Trace.b_gap_m_per_s2`).
    """
    a = tr.big_a_per_kg
    fn = np.nan_to_num(tr.fn_N)
    resid = tr.fn_N - tr.f_eq1_N
    soft = _solve(a, tr.normal_acc_m_per_s2)
    fric = -_solve(a, tr.b_qt_m_per_s2 + np.einsum("kij,kj->ki", tr.mc_per_kg - a, fn))
    return resid, soft, fric, -_solve(a, tr.b_gap_m_per_s2)


def _solver_check(prefix: str, tr: Trace, part: np.ndarray) -> Check:
    """max |solver part| / f_nd over the braces, against :data:`SOFT_FRACTION_TOL`: MuJoCo's
    solver must not move the forces at the resolution of the physical checks."""
    value = float(np.max(np.abs(part) / tr.force_N)) if part.size else float("nan")
    return Check(f"{prefix}.solver_fraction", "max |A^-1 B g| / f_nd over the braces, g = M qacc - qfrc_smooth - "
                 "qfrc_constraint: what MuJoCo's constraint solver leaves of Newton's law at its tolerance (0 at "
                 "convergence; the identity rows include it)", value, "-",
                 tolerance=SOFT_FRACTION_TOL if part.size else None)


def _window(tr: Trace, settle_s: float) -> np.ndarray:
    """Steps after the transient with every brace in contact."""
    return tr.window(settle_s) & tr.in_contact.all(axis=1)


def _finish(fig: Figure, ax: Axes, title: str, caption: str) -> Plot:
    """Label the bottom (time) axis, add its legend and render the figure."""
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    return Plot(title, figure_png(fig), caption)


def _per_brace(prefix: str, label: str, tr: Trace, resid: np.ndarray, *, tol: float | None) -> list[Check]:
    """max / RMS residual of each brace, in N and as a fraction of its f_nd (``tol`` on the max fraction)."""
    checks = []
    for i, site in enumerate(tr.sites):
        mx, rms = max_rms(resid[:, i])
        f_nd = float(tr.force_N[i])
        what = f"{label}, brace {site} (f_nd {f_nd:g} N)"
        checks += [
            Check(f"{prefix}.{site}.max_N", f"{what}: max |f_n(MuJoCo) - f_n(model)| after the transient", mx, "N"),
            Check(f"{prefix}.{site}.rms_N", f"{what}: RMS residual after the transient", rms, "N"),
            Check(f"{prefix}.{site}.max_fraction", f"{what}: max residual / f_nd", mx / f_nd, "-", tolerance=tol),
            Check(f"{prefix}.{site}.rms_fraction", f"{what}: RMS residual / f_nd", rms / f_nd, "-"),
        ]
    return checks


def _contact_checks(prefix: str, tr: Trace, settle_s: float, *, required: bool) -> list[Check]:
    """Share of the steps after the transient with each brace in contact (a check if ``required``)."""
    w = tr.window(settle_s)
    return [Check(f"{prefix}.{site}.contact_fraction", f"share of the steps after {settle_s:g} s with brace "
                  f"{site} on its surface", float(np.mean(tr.in_contact[w, i])), "-",
                  tolerance=1.0 if required else None, at_least=True) for i, site in enumerate(tr.sites)]


def _identity(name: str, what: str, err: np.ndarray) -> Check:
    """max |err| against :data:`IDENTITY_TOL_N` (a reported nan when there are no steps to take it over)."""
    return Check(name, f"max |{what}| over the braces: the residual is exactly explained (Newton's law in "
                 "MuJoCo's solution); round-off only", float(np.max(np.abs(err))) if err.size else float("nan"),
                 "N", tolerance=IDENTITY_TOL_N if err.size else None)


#: The normal-force panels show at least f_nd within this fraction either way (the settled
#: forces' scale) and every force of the run down to 0 (a contact only pushes) and up to
#: :data:`FORCE_AXIS_MAX` f_nd; what lies beyond (a start-up spike, an Eq. 1 prediction below 0)
#: is clipped and the axis says so.
FORCE_AXIS_SPAN = 0.2
FORCE_AXIS_MAX = 2.0


def _force_axes(ax: Axes, tr: Trace, *curves: np.ndarray) -> None:
    """Fit the normal-force axis to the ``curves`` (each (T, p) [N]) and f_nd; say on it what is clipped."""
    values = np.concatenate([np.asarray(c, float).reshape(len(tr.t_s), -1) for c in curves], axis=1)
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    low = max(0.0, min(lo, (1.0 - FORCE_AXIS_SPAN) * tr.force_N.min()))
    high = min(FORCE_AXIS_MAX * tr.force_N.max(), max(hi, (1.0 + FORCE_AXIS_SPAN) * tr.force_N.max()))
    margin = 0.02 * (high - low)
    ax.set_ylim(low - margin, high + margin)
    outside = np.any((values < low) | (values > high), axis=1)
    if outside.any():
        ax.text(0.01, 0.04, f"axis clipped at {low:.3g} to {high:.3g} N: the curves reach {lo:.3g} to {hi:.3g} N, "
                f"last outside it at t = {tr.t_s[np.flatnonzero(outside)[-1]]:.3g} s", transform=ax.transAxes,
                fontsize=7, color="0.3")
    ax.set_ylabel("normal [N]")
    ax.legend(fontsize=8)


def frictionless(tr: Trace, *, settle_s: float) -> tuple[list[Check], Plot]:
    """Frictionless surfaces: Eq. 1 with K = 0 is the paper's model; only the softness remains."""
    w = _window(tr, settle_s)
    resid, soft, fric, solver = residual_split(tr)
    checks = _contact_checks("eq1.frictionless", tr, settle_s, required=True)
    checks += _per_brace("eq1.frictionless", "frictionless, Eq. 1", tr, resid[w], tol=SOFT_FRACTION_TOL)
    checks += [_solver_check("eq1.frictionless", tr, solver[w]),
               _identity("eq1.frictionless.identity_N", "residual - A^-1 c'' + A^-1 B g",
                         (resid - soft - fric - solver)[w])]
    fig, (ax1, ax2) = new_figure(rows=2)
    for i, site in enumerate(tr.sites):
        ax1.plot(tr.t_s, tr.fn_N[:, i], label=f"{site}: MuJoCo")
        ax1.plot(tr.t_s, tr.f_eq1_N[:, i], "--", label=f"{site}: Eq. 1")
        ax2.plot(tr.t_s[w], 1e3 * resid[w, i], label=f"{site}: MuJoCo - Eq. 1")
        ax2.plot(tr.t_s[w], 1e3 * soft[w, i], ":", label=f"{site}: (A^-1 c'')")
    _force_axes(ax1, tr, tr.fn_N, tr.f_eq1_N)
    ax2.set_ylabel("residual [mN]")
    return checks, _finish(fig, ax2, "Frictionless surfaces", "Top: normal forces of MuJoCo and of Eq. 1 (same "
                           "state, applied torque). Bottom: their difference after the transient and the braces' "
                           "acceleration through their surfaces, A^-1 c'', which explains it exactly.")


def _tangent_rows(tr: Trace) -> list[np.ndarray]:
    """Column indices of each brace's tangent rows in the normal + tangential arrays."""
    start = np.cumsum((len(tr.sites), *tr.tangent_counts))
    return [np.arange(s - k, s) for s, k in zip(start[1:], tr.tangent_counts, strict=True)]


def _premise_not_met(checks: list[Check], *, prefix: str, why: str) -> list[Check]:
    """The regime's checks as reported figures: their premise (a contact regime) does not hold
    in this case, so they decide nothing; the identities (Newton's law in MuJoCo's solution)
    stay checks."""
    return [dataclasses.replace(c, tolerance=None, description=f"{c.description} (reported only: {why})")
            if c.name.startswith(prefix) and c.tolerance is not None and not c.name.endswith("identity_N") else c
            for c in checks]


def sticking(tr: Trace, *, settle_s: float, stiff: Trace | None = None) -> tuple[list[Check], Plot]:
    """Sticking braces: the p x p Eq. 1 (K = 0) misses the tangential forces; the form with the
    tangent rows does not. ``stiff``: the same run at :data:`STIFF_CONTACT`, whose residuals carry
    the bound where those at the case's contact exceed it (:func:`_stiff_contact`)."""
    p = len(tr.sites)
    ratio = np.linalg.norm(tr.ft_N, axis=-1) / (tr.mu * tr.fn_N)
    w = _window(tr, settle_s)
    resid, soft, fric, solver = residual_split(tr)
    checks = _contact_checks("eq1.sticking", tr, settle_s, required=True)
    checks += [Check(f"eq1.sticking.{site}.cone_ratio_max", f"brace {site}: max |f_t| / (mu f_n) after the "
                     "transient: the contact sticks (strictly inside the friction cone)",
                     float(np.max(ratio[w, i])) if w.any() else float("nan"), "-", tolerance=STICK_RATIO_TOL)
               for i, site in enumerate(tr.sites)]
    checks += _per_brace("eq1.sticking.normal_only", "sticking, the paper's p x p Eq. 1 (K = 0)", tr, resid[w],
                         tol=None)
    checks += [_solver_check("eq1.sticking", tr, solver[w]),
               _identity("eq1.sticking.normal_only.identity_N", "residual - A^-1 c'' + A^-1 B Q_t + A^-1 B g",
                         (resid - soft - fric - solver)[w])]
    applies = bool(np.isfinite(tr.fnt_pred_N[w]).all()) and w.any()
    r2 = tr.fnt_mujoco_N - tr.fnt_pred_N
    recorded = tr.a_nt_rank[w] >= 0
    rows_nt = tr.fnt_mujoco_N.shape[1]
    singular = bool((tr.a_nt_rank[w][recorded] < rows_nt).any())
    if singular:
        checks.append(Check("eq1.sticking.tangential.rank_min", f"smallest rank of A_2 = B_2 J_2^T over the "
                            f"{int(recorded.sum())} steps after the transient, of its {rows_nt} normal and tangent "
                            "rows: below that the arm cannot move every row (a brace on a link whose joints do "
                            "not move it along its surface), the system is singular and the form with tangent "
                            "rows does not apply", float(np.min(tr.a_nt_rank[w][recorded])), "-"))
    if applies:
        rows = _tangent_rows(tr)
        explained = np.einsum("kij,kj->ki", tr.a_nt_inv_kg, tr.acc_nt_m_per_s2 - tr.gap_nt_m_per_s2)
        checks += _per_brace("eq1.sticking.tangential", "sticking, Eq. 1 with each brace's tangent rows (normal)",
                             tr, r2[w][:, :p], tol=SOFT_FRACTION_TOL)
        for i, site in enumerate(tr.sites):
            mxt, rmst = max_rms(r2[w][:, rows[i]])
            _, rms1 = max_rms(resid[w, i])
            _, rms2 = max_rms(r2[w, i])
            checks += [
                Check(f"eq1.sticking.tangential.{site}.tangential_max_N", f"brace {site}: max |f_t(MuJoCo) - "
                      "f_t(model)| along its tangent rows", mxt, "N"),
                Check(f"eq1.sticking.tangential.{site}.tangential_rms_N", f"brace {site}: RMS tangential residual",
                      rmst, "N"),
                Check(f"eq1.sticking.{site}.tangential_over_normal_only_rms", f"brace {site}: RMS normal residual "
                      "with the tangent rows / of the paper's normal-only form: the generalization must beat it",
                      rms2 / rms1, "-", tolerance=1.0),
            ]
        checks.append(_identity("eq1.sticking.tangential.identity_N", "residual - A_2^-1 (J_2 qacc + drift_2 - B_2 g)",
                                (r2 - explained)[w]))
        if stiff is not None:
            checks = _stiff_contact(checks, tr, stiff, r2[w][:, :p], settle_s=settle_s)
    if w.any() and np.max(ratio[w]) > STICK_RATIO_TOL:
        checks = _premise_not_met(checks, prefix="eq1.sticking.", why=f"at mu = {STICK_MU:g} a brace of this case "
                                  "reaches the friction cone (it slides), so the sticking regime is not reached")
    fig, (ax1, ax2, ax3) = new_figure(rows=3, height=2.6)
    for i, site in enumerate(tr.sites):
        ax1.plot(tr.t_s, tr.fn_N[:, i], label=f"{site}: MuJoCo")
        ax1.plot(tr.t_s, tr.f_eq1_N[:, i], "--", label=f"{site}: normal only")
        ax3.plot(tr.t_s[w], resid[w, i], label=f"{site}: normal only")
        if applies:
            j = _tangent_rows(tr)[i][0]
            ax1.plot(tr.t_s, tr.fnt_pred_N[:, i], ":", label=f"{site}: with tangent rows")
            ax2.plot(tr.t_s, tr.fnt_mujoco_N[:, j], label=f"{site}: MuJoCo")
            ax2.plot(tr.t_s, tr.fnt_pred_N[:, j], ":", label=f"{site}: with tangent rows")
            ax3.plot(tr.t_s[w], r2[w, i], label=f"{site}: with tangent rows")
    _force_axes(ax1, tr, tr.fn_N, tr.f_eq1_N, *((tr.fnt_pred_N[:, :p],) if applies else ()))
    ax2.set_ylabel("tangential [N]")
    if applies:
        ax2.legend(fontsize=8)
    ax3.set_ylabel("MuJoCo - model [N]")
    note = "" if applies else (" The arm cannot move every normal and tangent row of its braces (A_2 is singular): "
                               "the form with tangent rows does not apply." if singular else " The form with tangent "
                               "rows needs no more rows than the arm has joints: not applicable.")
    return checks, _finish(fig, ax3, "Sticking braces", f"Friction mu = {STICK_MU:g} holds the braces. The paper's "
                           "normal-only Eq. 1 (K = 0) leaves out the tangential forces, which couple into the normal "
                           "direction through B Q_t; adding each brace's tangent rows at its contact point (2 x 2 per "
                           f"brace on a planar arm) predicts both forces. Tangential: the first tangent row.{note}")


def tangential_fails(checks: list[Check]) -> bool:
    """Whether a sticking brace's normal residual with the tangent rows exceeds the bound."""
    return _bound_fails(checks, ("eq1.sticking.tangential.",))


def _bound_fails(checks: list[Check], prefixes: tuple[str, ...]) -> bool:
    """Whether a decided max_fraction row whose name starts with one of ``prefixes`` fails."""
    return any(c.passed is False for c in checks if c.name.startswith(prefixes) and c.name.endswith(".max_fraction"))


def _stiff_contact(checks: list[Check], tr: Trace, stiff: Trace, resid: np.ndarray, *, settle_s: float) -> list[Check]:
    """The tangential form's rows at :data:`STIFF_CONTACT` as the checks, those at the case's
    contact (``resid``, (T, p) [N]) reported, where the latter exceed the bound: their residual is
    exactly A_2^-1 c'' (the identity row), the contacts' softness (MuJoCo's soft friction lets the
    contact point creep, and A_2^-1 is large where a tangent row is nearly a multiple of the
    normal one); it must fall as the contact stiffens and be within the bound there."""
    p = len(tr.sites)
    ws = _window(stiff, settle_s)
    resid_stiff = (stiff.fnt_mujoco_N - stiff.fnt_pred_N)[ws][:, :p]
    c = STIFF_CONTACT
    label = (f"sticking at the stiff contact (solref {c.timeconst_s:g} s, solimp {c.impedance[0]:g}, "
             f"{c.impedance[1]:g}), Eq. 1 with each brace's tangent rows (normal)")
    out = _premise_not_met(checks, prefix="eq1.sticking.tangential.", why="the residual at the case's contact is its "
                           "softness, A_2^-1 c''; the bound is checked at the stiff contact (eq1.sticking."
                           "tangential_stiff)")
    out += _per_brace("eq1.sticking.tangential_stiff", label, stiff, resid_stiff, tol=SOFT_FRACTION_TOL)
    out.append(Check("eq1.sticking.tangential_stiff.over_default_rms", "RMS normal residual with the tangent rows "
                     "at the stiff contact / at the case's: the residual is the softness and falls as the contact "
                     "stiffens", max_rms(resid_stiff)[1] / max_rms(resid)[1], "-", tolerance=1.0))
    return out


def steady_sliding(tr: Trace, settle_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sliding run's step masks: the steps after ``settle_s``, (T,); each brace on MuJoCo's
    friction cone and slipping, (T, p); steady sliding, (T,): every brace slides in MuJoCo and in
    the controller (K on above its stick speed) and has for :data:`RECONTACT_TIMECONSTS` contact
    time constants (a lost contact or a switch of K starts a soft-contact transient)."""
    mu = np.nan_to_num(tr.mu)
    ft = np.linalg.norm(tr.ft_N, axis=-1)
    speed = np.linalg.norm(tr.slip_m_per_s, axis=-1)
    in_window = tr.window(settle_s)
    stick_speed = np.array([b.stick_speed_m_per_s for b in tr.case.active_braces])
    slides_each = tr.in_contact & (ft >= (1.0 - CONE_SLACK) * mu * tr.fn_N) & (speed > SLIP_MIN_M_PER_S)
    all_slide = (slides_each & (tr.site_speed_m_per_s > stick_speed)).all(axis=1)
    settled = _time_since(~all_slide, tr.t_s) >= RECONTACT_TIMECONSTS * _contact_timeconst(tr)
    return in_window, slides_each, in_window & all_slide & settled


def sliding(tr: Trace, *, settle_s: float, stiff: Trace | None = None) -> tuple[list[Check], Plot]:
    """Sliding braces: Eq. 1 with K = mu and j_t along each site's tangential velocity. ``stiff``:
    the same run at :data:`STIFF_SLIDE_CONTACT`, whose residuals carry the bound where those at the
    case's contact exceed it (:func:`_stiff_sliding`)."""
    speed = np.linalg.norm(tr.slip_m_per_s, axis=-1)
    in_window, slides_each, slides = steady_sliding(tr, settle_s)
    steady = bool(slides.any())  # else no step to check the sliding model on: figures only (nan)
    resid, soft, fric, solver = residual_split(tr)
    checks = _contact_checks("eq1.sliding", tr, settle_s, required=False)
    checks.append(Check("eq1.sliding.steady_fraction", f"share of the steps after {settle_s:g} s where every brace "
                        "slides (on MuJoCo's cone, and above its stick speed for the controller) and has for "
                        f"{RECONTACT_TIMECONSTS:g} contact time constants: the steps the residuals below are taken "
                        "over", float(np.mean(slides[in_window])), "-"))
    for i, site in enumerate(tr.sites):
        sel = slides_each[:, i] & in_window
        opposes = np.einsum("kj,kj->k", tr.ft_N[sel, i], tr.slip_m_per_s[sel, i]) < 0.0
        lift = tr.gap_m[in_window, i]
        checks += [
            Check(f"eq1.sliding.{site}.sliding_fraction", f"brace {site}: share of the steps after {settle_s:g} s on "
                  f"MuJoCo's friction cone and slipping faster than {SLIP_MIN_M_PER_S:g} m/s (the moving set-point "
                  "makes it slide; stick-slip and lost contacts lower it)", float(np.mean(sel[in_window])), "-"),
            Check(f"eq1.sliding.{site}.friction_opposes_slip", f"brace {site}: share of its sliding steps whose "
                  "friction opposes the contact point's slip", float(np.mean(opposes)) if sel.any() else float("nan"),
                  "-", tolerance=1.0 if sel.any() else None, at_least=True),
            Check(f"eq1.sliding.{site}.lift_max_m", f"brace {site}: largest lift of the site off its surface after "
                  f"{settle_s:g} s (a lost contact is a lift above 0)", float(np.max(lift)), "m"),
        ]
    site_checks, f_k0 = _site_term(tr, slides, resid, steady=steady)
    forms, cp_resid, cone_resid = _contact_point_forms(tr, slides, prefix="eq1.sliding", steady=steady)
    checks += site_checks + forms
    for i, site in enumerate(tr.sites):
        sel = slides_each[:, i] & in_window
        checks += [
            Check(f"eq1.sliding.{site}.friction_direction_law", f"brace {site}: max |f_t/|f_t| + u| over its sliding "
                  "steps, u = (a_t + b v_t)/|a_t + b v_t| the direction MuJoCo's soft elliptic cone acts against "
                  "(b = 2/(d_max t_c) from the contact's solref/solimp, a_t its J qacc): round-off only",
                  float(np.fmax.reduce(tr.fric_dir_err[sel, i])) if sel.any() else float("nan"), "-",
                  tolerance=DIRECTION_TOL if sel.any() else None),
            Check(f"eq1.sliding.{site}.friction_slip_angle_max_rad", f"brace {site}: max angle between MuJoCo's "
                  "friction and minus the contact point's slip over its sliding steps (0 where a_t and v_t lie "
                  "on one tangent, as on a planar arm; about |a_t x v_t|/(b |v_t|^2) when the slip turns)",
                  float(np.fmax.reduce(tr.fric_slip_angle_rad[sel, i])) if sel.any() else float("nan"), "rad"),
        ]
    checks += [
        _solver_check("eq1.sliding", tr, solver[slides]),
        _identity("eq1.sliding.identity_N", "residual - A^-1 c'' + A^-1 (B Q_t + (M_c - A) f_n) + A^-1 B g",
                  (resid - soft - fric - solver)[slides]),
    ]
    if stiff is not None:
        checks = _stiff_sliding(checks, stiff, cone_resid[slides], settle_s=settle_s)
    fig, (ax1, ax2, ax3) = new_figure(rows=3, height=2.6)
    t = np.where(slides, tr.t_s, np.nan)
    for i, site in enumerate(tr.sites):
        ax1.plot(tr.t_s, tr.fn_N[:, i], label=f"{site}: MuJoCo")
        ax1.plot(tr.t_s, tr.f_eq1_N[:, i], "--", label=f"{site}: Eq. 1, K = mu")
        ax2.plot(tr.t_s, speed[:, i], label=f"{site}: contact point")
        ax3.plot(t, resid[:, i], label=f"{site}: K = mu, j_t at the site (paper)")
        ax3.plot(t, (tr.fn_N - f_k0)[:, i], label=f"{site}: K = 0")
        ax3.plot(t, cp_resid[:, i], label=f"{site}: K = mu, j_t at the contact point")
    _force_axes(ax1, tr, tr.fn_N, tr.f_eq1_N)
    ax2.set_ylabel("slip speed [m/s]")
    ax2.legend(fontsize=8)
    ax3.set_ylabel("MuJoCo - Eq. 1 [N]")
    return checks, _finish(fig, ax3, "Sliding braces", f"mu = K = {SLIDE_MU:g}; the set-points move along the "
                           f"surfaces at {SLIDE.speed_m_per_s:g} m/s from {SLIDE.start_s:g} s. Residuals on the steps "
                           "after the transient where every brace slides.")


def _site_term(tr: Trace, slides: np.ndarray, resid: np.ndarray, *, steady: bool) -> tuple[list[Check], np.ndarray]:
    """The paper's sliding term K B J_t^T (j_t at the braced site, K = mu) against ignoring friction (K = 0).

    Args:
        tr: The sliding run.
        slides: Its steady sliding steps, (T,).
        resid: Eq. 1's residual with K = mu (the paper's form), (T, p) [N].
        steady: Whether there are steady sliding steps (else figures only).

    Returns:
        The rows, and Eq. 1's normal forces with K = 0, (T, p) [N].
    """
    mu = np.nan_to_num(tr.mu)
    f_k0 = _solve(tr.mc_per_kg, np.einsum("kij,kj->ki", tr.big_a_per_kg, tr.f_eq1_N))
    checks = _per_brace("eq1.sliding", f"sliding, Eq. 1 with K = mu = {SLIDE_MU:g}", tr, resid[slides], tol=None)
    _, rms_k = max_rms(resid[slides])
    _, rms_0 = max_rms((tr.fn_N - f_k0)[slides])
    site_term = (tr.mc_per_kg - tr.big_a_per_kg)[slides]             # K B J_t^T at the site, K = mu
    lever = (tr.b_jslip_per_kg * mu[:, None, :])[slides] - site_term  # + the pad's lever arm: at the contact point
    lever_ratio = (max_rms(np.linalg.norm(lever, axis=(1, 2)))[1]
                   / max_rms(np.linalg.norm(site_term, axis=(1, 2)))[1]) if steady else float("nan")
    checks += [
        Check("eq1.sliding.k0_rms_N", "sliding, Eq. 1 with K = 0 (friction ignored): RMS residual over the braces",
              rms_0, "N"),
        Check("eq1.sliding.lever_arm_ratio", "RMS |lever-arm part| / RMS |site term| of the sliding term mu B J_t^T: "
              "how far the pad's contact point is from the site the paper's term assumes (below "
              f"{LEVER_PREMISE_RATIO:g} the paper's term must help)", lever_ratio, "-"),
        Check("eq1.sliding.k_over_k0_rms", "RMS residual with K = mu / with K = 0: the paper's friction term must "
              "help", rms_k / rms_0, "-", tolerance=1.0 if steady else None),
    ]
    if steady and not lever_ratio < LEVER_PREMISE_RATIO:
        checks = _premise_not_met(checks, prefix="eq1.sliding.k_over_k0_rms", why=f"the lever-arm ratio "
                                  f"{lever_ratio:.2g} is above {LEVER_PREMISE_RATIO:g}, so the site's term need not "
                                  "beat ignoring friction")
    return checks, f_k0


def _contact_point_forms(tr: Trace, slides: np.ndarray, *, prefix: str, steady: bool,
                         where: str = "") -> tuple[list[Check], np.ndarray, np.ndarray]:
    r"""Eq. 1 with K = mu and j_t at the pad's contact point, along the slip s (Coulomb's direction,
    :math:`A_c = M_c - \mu B J_{cp}^T s`) and along the direction u MuJoCo's soft cone acts against
    (:math:`A_u = M_c - \mu B J_u^T`). Exactly (the identity rows)

    .. math::
        f_n - A_c^{-1}(a - B\tau) = A_c^{-1}\left[\ddot c - B g + \mu f_n B J_{cp}^T (u - s)\right],\qquad
        f_n - A_u^{-1}(a - B\tau) = A_u^{-1}(\ddot c - B g):

    the soft-cone form leaves the softness and the solver and carries the bound on every arm; the
    Coulomb form keeps it only where its direction part is within it (else its rows are reported).

    Args:
        tr: A sliding run.
        slides: Its steady sliding steps, (T,).
        prefix: Start of the rows' names (``eq1.sliding``, ``eq1.sliding_stiff``).
        steady: Whether the max_fraction rows carry the bound (else figures only).
        where: Appended to the rows' descriptions (which contact the run had).

    Returns:
        The rows, and the residuals f_n(MuJoCo) - f_n(form) of the Coulomb form and of the
        soft-cone form, each (T, p) [N].
    """
    mu = np.nan_to_num(tr.mu)
    a_times_f = np.einsum("kij,kj->ki", tr.big_a_per_kg, tr.f_eq1_N)          # = a - B tau
    a_contact = tr.mc_per_kg - tr.b_jslip_per_kg * mu[:, None, :]
    a_cone = tr.mc_per_kg - tr.b_jfric_per_kg * mu[:, None, :]
    cp_resid = tr.fn_N - _solve(a_contact, a_times_f)
    cone_resid = tr.fn_N - _solve(a_cone, a_times_f)
    soft = tr.normal_acc_m_per_s2 - tr.b_gap_m_per_s2                          # c'' - B g
    # MuJoCo's friction is mu f_n at the contact point, against its soft cone's direction u
    # rather than the slip (mujoco_contact.soft_friction_direction): the residual's direction part.
    direction = _solve(a_contact, np.einsum("kij,kj->ki", tr.b_jfric_per_kg - tr.b_jslip_per_kg, mu * tr.fn_N))
    coulomb = cp_resid - _solve(a_contact, soft)
    tol = SOFT_FRACTION_TOL if steady else None
    some = bool(slides.any())
    checks = _per_brace(f"{prefix}.contact_point_jt", "sliding, Eq. 1 with K = mu and j_t at the pad's contact point "
                        f"(the lever arm included){where}", tr, cp_resid[slides], tol=tol)
    checks += _per_brace(f"{prefix}.soft_cone_jt", "sliding, Eq. 1 with K = mu and j_t at the pad's contact point "
                         f"along the direction u MuJoCo's soft cone acts against{where}", tr, cone_resid[slides],
                         tol=tol)
    checks += [
        _identity(f"{prefix}.soft_cone_jt.identity_N", "residual - A_u^-1 (c'' - B g) with j_t along u at the contact "
                  "point", (cone_resid - _solve(a_cone, soft))[slides]),
        Check(f"{prefix}.contact_point_jt.direction_N", "max |A_c^-1 mu f_n B J_cp^T (u - s)| over the braces: the "
              "part of the contact-point residual from MuJoCo's friction direction u differing from the slip s "
              "(Coulomb's)", float(np.max(np.abs(direction[slides]))) if some else float("nan"), "N"),
        Check(f"{prefix}.contact_point_jt.coulomb_identity_N", "max |residual - A_c^-1 (c'' - B g)| over the "
              "braces: what remains if MuJoCo's friction were Coulomb's (against the slip); the direction part",
              float(np.max(np.abs(coulomb[slides]))) if some else float("nan"), "N"),
        _identity(f"{prefix}.contact_point_jt.identity_N", "residual - A_c^-1 (c'' - B g + mu f_n B J_cp^T (u - s)) "
                  "with j_t at the contact point: MuJoCo's sliding friction is mu f_n at the contact point, against "
                  "its soft cone's direction u", (coulomb - direction)[slides]),
    ]
    share = float(np.max(np.abs(direction[slides]) / tr.force_N)) if some else 0.0
    if share > SOFT_FRACTION_TOL:
        checks = _premise_not_met(checks, prefix=f"{prefix}.contact_point_jt.", why=f"MuJoCo's friction acts against "
                                  f"u, not the slip: the direction part is {share:.2g} f_nd, above the bound, so the "
                                  "bound is checked on the soft_cone_jt rows")
    return checks, cp_resid, cone_resid


def sliding_fails(checks: list[Check]) -> bool:
    """Whether a sliding brace's residual in a contact-point form exceeds the bound."""
    return _bound_fails(checks, ("eq1.sliding.contact_point_jt.", "eq1.sliding.soft_cone_jt."))


def _stiff_sliding(checks: list[Check], stiff: Trace, resid: np.ndarray, *, settle_s: float) -> list[Check]:
    r"""The contact-point forms' rows at :data:`STIFF_SLIDE_CONTACT` as the checks, those at the
    case's contact reported, where the latter exceed the bound.

    Their residual is exactly :math:`A_u^{-1}(\ddot c - B g)` (the identity rows; the Coulomb form
    adds its direction part, 0 on a planar arm): the solver's part is round-off (MuJoCo's solver
    runs to convergence), so what exceeds the bound is :math:`\ddot c`, the pad's acceleration
    through its soft surface, which vanishes in the rigid limit Eq. 1 is. The residual must
    therefore fall as the contact stiffens (``over_default_rms`` < 1) and be within the bound at
    the stiff contact. A stiff run without a steady sliding step cannot show that: its rows are
    then nan and fail.

    Args:
        checks: The sliding rows at the case's contact.
        stiff: The same sliding run at :data:`STIFF_SLIDE_CONTACT`.
        resid: The soft-cone form's residual at the case's contact over its steady sliding steps, (S, p) [N].
        settle_s: Start of the window [s].
    """
    in_window, _, slides = steady_sliding(stiff, settle_s)
    c = STIFF_SLIDE_CONTACT
    where = f" at the stiff contact (solref {c.timeconst_s:g} s, solimp {c.impedance[0]:g}, {c.impedance[1]:g})"
    prefix = "eq1.sliding_stiff"
    out = checks
    for form in ("contact_point_jt", "soft_cone_jt"):
        out = _premise_not_met(out, prefix=f"eq1.sliding.{form}.", why="the residual at the case's contact is its "
                               f"softness, A^-1 c''; the bound is checked at the stiff contact ({prefix}.{form})")
    out += _contact_checks(prefix, stiff, settle_s, required=False)
    out.append(Check(f"{prefix}.steady_fraction", f"share of the steps after {settle_s:g} s of the run{where} where "
                     "every brace slides steadily (as eq1.sliding.steady_fraction)", float(np.mean(slides[in_window])),
                     "-"))
    forms, _, cone = _contact_point_forms(stiff, slides, prefix=prefix, steady=True, where=where)
    out += forms
    out.append(Check(f"{prefix}.over_default_rms", f"RMS soft-cone residual{where} / at the case's contact: the "
                     "residual is the softness and falls as the contact stiffens", max_rms(cone[slides])[1]
                     / max_rms(resid)[1], "-", tolerance=1.0))
    return out


def _time_since(event: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Time since ``event`` (T,) was last true, (T,) [s] (inf before it ever was)."""
    return t_s - np.maximum.accumulate(np.where(event, t_s, -np.inf))


def _contact_timeconst(tr: Trace) -> float:
    """The longest solref time constant of the braces' pads and surfaces [s]."""
    m = tr.arm.model
    return float(max(m.geom_solref[g, 0] for b in tr.arm.braces for g in (b.pad_geom, b.surface_geom)))


def run(traces: dict[str, Trace], *, quick: bool) -> Section:
    """The Eq. 1 family from :func:`record_regimes`'s traces: checks and plots."""
    if not traces:
        return Section(KEY, TITLE, (), skipped="the case has no braces "
                       "under force control (a free arm): there is no Eq. 1 to check")
    r = RUNS[quick]
    checks, plots = [], []
    for fn, name, settle in ((frictionless, "frictionless", r["settle_s"]), (sticking, "sticking", r["settle_s"]),
                             (sliding, "sliding", r["slide_settle_s"])):
        c, p = fn(traces[name], settle_s=settle)
        if fn is sticking and tangential_fails(c):   # the stiff contact decides (_stiff_contact)
            stiff = record(traces[name].case, contact=STIFF_CONTACT, tangential_rows=True)
            c, p = sticking(traces[name], settle_s=settle, stiff=stiff)
        if fn is sliding and sliding_fails(c):       # the stiff time constant decides (_stiff_sliding)
            stiff = record(traces[name].case, contact=STIFF_SLIDE_CONTACT, slide=SLIDE)
            c, p = sliding(traces[name], settle_s=settle, stiff=stiff)
        checks += c
        plots.append(p)
    explanation = (
        "The regimes run the case's arm, braces, targets and trajectory under the paper's law (Eqs. 23-25), "
        "whose model Eq. 1 is. Each step, Eq. 1 is solved for every brace's normal force from the torque MuJoCo "
        "actually applied (qfrc_actuator plus the constraint rows that are not contacts: joint friction, limits, "
        "equalities) and compared with MuJoCo's normal force of the same state: the "
        "controller, qfrc_actuator, efc_force and mj_contactForce are read between mj_step1 and the end of "
        "mj_step2, before the integration's new state is evaluated.",
        "The difference is exactly A^-1 (c'' - B Q_t - (M_c - A) f_n - B g): the braces' accelerations through "
        "their surfaces (zero on rigid surfaces; in MuJoCo mostly from the implicit step's h D term, first order in "
        "h, plus the contacts' softness, see the next section) plus the friction MuJoCo applies minus the friction "
        "Eq. 1 assumes, plus what MuJoCo's constraint solver leaves of Newton's law when it stops at its tolerance "
        "(g = M qacc - qfrc_smooth - qfrc_constraint, 0 at convergence; the solver_fraction rows). The identity "
        "rows check this decomposition to round-off.",
        "Sticking: Eq. 13 (f_t = K f_n) describes sliding only; a held brace carries whatever tangential force the "
        "arm needs, and the normal-only form with K = 0 misses its coupling -A^-1 B Q_t into the normal directions. "
        "Adding each brace's tangent rows at its contact point (the tangential task's directions) removes it, "
        "leaving only the soft-contact part.",
        "Sliding: with K = mu the paper's j_t is taken at the braced site (the controller's slip direction is the "
        "site's tangential velocity; below the stick speed of 1e-3 m/s K is off), while MuJoCo applies friction at "
        "the pad's contact point, a pad radius below the site; that lever arm is what remains. Taking j_t at the "
        "contact point leaves the soft-contact part and, on a 3-D arm, the direction of MuJoCo's friction: its "
        "soft elliptic cone acts against u = (a_t + b v_t)/|a_t + b v_t| (b = 2/(d_max t_c), a_t the contact "
        "point's J qacc), not against the slip v_t, and the two differ where the slip turns (on a planar arm they "
        "lie on one tangent and agree). The friction_direction_law rows check u against MuJoCo's force; the "
        "direction_N row is that part of the residual, and the contact-point identity closes with it. "
        "The sliding residuals are taken over steady "
        "sliding only: every brace on MuJoCo's cone and above the controller's stick speed, for the last "
        f"{RECONTACT_TIMECONSTS:g} contact time constants. While sliding, the soft contact's penetration (microns: "
        "the force law leaves the contact almost nothing to carry) can drift to zero and a pad leave its surface "
        "for single steps; the re-contact, like a switch of K, starts a soft-contact transient. The lift and the "
        "share of steady steps are reported. Where a contact-point form's residual exceeds the bound at the case's "
        "contact it is that contact's softness, A^-1 c'' (the identity rows), which vanishes in the rigid limit: "
        "the regime is re-run at the stiffest time constant of the soft-contact study "
        f"({STIFF_SLIDE_CONTACT.timeconst_s:g} s, MuJoCo's default impedance; a stiffer impedance leaves a sliding "
        "pad a micrometre of penetration and it chatters) and the bound is checked there (eq1.sliding_stiff rows; "
        "over_default_rms < 1: the residual falls as the contact stiffens).",
    )
    return Section(KEY, TITLE, explanation, tuple(checks), tuple(plots))
