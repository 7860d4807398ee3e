"""validate's sliding regime on the friction arm (``tests/data/friction_arm.toml``: 1-2 N m of dry
friction per joint, f_nd 20 N): the contact-point residual at MuJoCo's default contact is the
contact's softness, above the 1e-3 f_nd bound, and the bound is checked at the soft-contact study's
stiffest time constant, where the figure is recomputed from MuJoCo's primitives by dense NumPy."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from bracemj.core import compat
from bracemj.core.case import load_case
from bracemj.validate import eq1, mujoco_contact
from bracemj.validate.common import RUNS
from bracemj.validate.trace import Trace, record

FRICTION_ARM = Path(__file__).parent / "data" / "friction_arm.toml"
SETTLE_S = RUNS[True]["slide_settle_s"]
SITE = "knuckle"


@pytest.fixture(scope="module")
def sliding_runs() -> tuple[Trace, Trace]:
    case = eq1.regime_cases(load_case(str(FRICTION_ARM)), quick=True)["sliding"]
    return record(case, slide=eq1.SLIDE), record(case, slide=eq1.SLIDE, contact=eq1.STIFF_SLIDE_CONTACT)


def test_sliding_bound_is_checked_at_the_stiff_time_constant(sliding_runs):
    """At the case's contact the contact-point forms exceed the bound by their softness alone (the
    identities close): they are reported, and the same run at the stiff time constant carries the
    bound, within it and with a smaller RMS residual."""
    default, stiff = sliding_runs
    alone, _ = eq1.sliding(default, settle_s=SETTLE_S)
    assert eq1.sliding_fails(alone)
    checks = {c.name: c for c in eq1.sliding(default, settle_s=SETTLE_S, stiff=stiff)[0]}
    for form in ("contact_point_jt", "soft_cone_jt"):
        at_case = checks[f"eq1.sliding.{form}.{SITE}.max_fraction"]
        assert at_case.tolerance is None and at_case.value > eq1.SOFT_FRACTION_TOL
        assert checks[f"eq1.sliding_stiff.{form}.{SITE}.max_fraction"].tolerance == eq1.SOFT_FRACTION_TOL
        assert checks[f"eq1.sliding_stiff.{form}.{SITE}.max_fraction"].passed
        assert checks[f"eq1.sliding.{form}.identity_N"].passed
        assert checks[f"eq1.sliding_stiff.{form}.identity_N"].passed
    assert checks["eq1.sliding_stiff.steady_fraction"].value > 0.0
    assert checks["eq1.sliding_stiff.over_default_rms"].passed
    assert [n for n, c in checks.items() if c.passed is False] == []


def _dense_soft_cone_residual(stiff: Trace, k: int) -> float:
    r"""f_n(MuJoCo) - f_n(Eq. 1 along MuJoCo's friction direction) at step k, from the recorded
    state rebuilt by ``mj_forward`` and dense NumPy: with the dense M, the site's normal row
    j_c = n^T J_site, the contact point's Jacobian J_cp and u = -f_t/|f_t| the direction of MuJoCo's
    friction force on the pad,

    .. math::
        (j_c M^{-1} j_c^T - \mu\, j_c M^{-1} J_{cp}^T u)\, f_n
            = j_c M^{-1}(h - \text{passive} - \tau - Q_j) - n^T \dot J_{site}\dot q.
    """
    m = stiff.arm.model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = stiff.qpos_before[k], stiff.qvel_before[k]
    d.act[:], d.ctrl[:] = stiff.act_before[k], stiff.ctrl_V[k]
    mujoco.mj_forward(m, d)
    ids = stiff.arm.braces[0]
    c = mujoco_contact.active_contact(d, ids)
    frame = np.array(d.contact[c].frame).reshape(3, 3)
    local = compat.contact_force(m, d, c)[:3]
    on_pad = 1.0 if d.contact[c].geom2 == ids.pad_geom else -1.0
    f_t = on_pad * (frame[1:].T @ local[1:])
    u = -f_t / np.linalg.norm(f_t)
    normal = np.asarray(stiff.case.active_braces[0].surface.normal_at(d.site_xpos[ids.site]))
    mass = compat.full_mass_matrix(m, d, np.zeros((m.nv, m.nv)))
    j_site = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, j_site, None, ids.site)
    j_dot = np.zeros((3, m.nv))
    mujoco.mj_jacDot(m, d, j_dot, None, d.site_xpos[ids.site], ids.body)
    j_cp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, j_cp, None, d.contact[c].pos, ids.body)
    b = np.linalg.solve(mass, normal @ j_site)
    mu = float(d.contact[c].mu)
    applied = d.qfrc_actuator + compat.joint_side_force(m, d)
    rhs = b @ (d.qfrc_bias - d.qfrc_passive - applied) - normal @ j_dot @ d.qvel
    return float(local[0] - rhs / (b @ (normal @ j_site) - mu * b @ (u @ j_cp)))


def test_stiff_sliding_figure_from_a_dense_recomputation(sliding_runs):
    """The reported max residual of the soft-cone form at the stiff contact is the largest of the
    dense recomputation over the same steps: two implementations of Eq. 1 in double precision, on
    forces of 20 N with A ~ 0.4 1/kg (cond ~ 10), agree to the identities' 1e-9 N."""
    default, stiff = sliding_runs
    checks = {c.name: c for c in eq1.sliding(default, settle_s=SETTLE_S, stiff=stiff)[0]}
    _, _, steps = eq1.steady_sliding(stiff, SETTLE_S)
    dense = np.array([_dense_soft_cone_residual(stiff, k) for k in np.flatnonzero(steps)])
    assert np.max(np.abs(dense)) == pytest.approx(checks[f"eq1.sliding_stiff.soft_cone_jt.{SITE}.max_N"].value,
                                                  abs=eq1.IDENTITY_TOL_N)
    assert np.max(np.abs(dense)) <= eq1.SOFT_FRACTION_TOL * stiff.force_N[0]


def test_friction_arm_validate_quick_passes():
    """Every check of ``validate --quick`` passes on the friction arm, the sliding bound decided at
    the stiff time constant (the suite re-runs the sliding regime there by itself)."""
    from bracemj.validate import suite

    sections, _ = suite.run_all(load_case(str(FRICTION_ARM)), quick=True)
    checks = {c.name: c for s in sections for c in s.checks}
    assert [n for n, c in checks.items() if c.passed is False] == []
    assert checks[f"eq1.sliding_stiff.soft_cone_jt.{SITE}.max_fraction"].passed
