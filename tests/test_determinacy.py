"""The static determinacy of a brace's normal force (bracemj.core.determinacy), against closed forms.

A 2-link arm in 3-D (a pan about z and a lift about the horizontal axis the pan turns, both
through the shoulder S): its point p moves on a sphere about S, so the one direction its joints
cannot move it along is the radial p / |p|, whose component along the table's normal z is
sin(theta), theta the arm's angle below the horizontal; the friction cone then leaves
f_nd / (1 +- mu tan(theta)). The paper's planar arm cannot move its elbow out of its plane,
normal to the table's normal: determined. MuJoCo arms: the unmovable direction of a point that
two hinges move is the cross product of their columns a_j x (p - anchor_j) (joint axes and
anchors from MuJoCo's kinematics, not its Jacobian).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from bracemj.core.case import load_case
from bracemj.core.determinacy import brace_determinacy, normal_force_determinacy
from bracemj.core.model import build_model
from bracemj.law.build import initial_data

#: An SVD of a 3 x n matrix of O(1) entries is backward stable: its singular vectors and the
#: products formed from them are off by a few eps (2.2e-16); 1e-14 leaves a factor of ~50.
SVD_TOL = 1e-14
#: The band's two divisions add a few eps relative.
BAND_RTOL = 1e-13
ARM_M = 0.425          # the UR5's upper arm [m]
FORCE_N = 130.0
NORMAL = np.array([0.0, 0.0, 1.0])


def two_link_jacobian(*, theta: float, psi: float, length_m: float = ARM_M) -> tuple[np.ndarray, np.ndarray]:
    """(J (3, 2) [m/rad], p (3,) [m]) of the point at ``length_m`` from S = 0, ``theta`` [rad] below
    the horizontal, the pan at ``psi`` [rad]: columns z x p and a x p, a = (-sin psi, cos psi, 0)."""
    p = length_m * np.array([math.cos(theta) * math.cos(psi), math.cos(theta) * math.sin(psi), -math.sin(theta)])
    lift_axis = np.array([-math.sin(psi), math.cos(psi), 0.0])
    return np.stack([np.cross(NORMAL, p), np.cross(lift_axis, p)], axis=1), p


@pytest.mark.parametrize("psi", [0.0, 0.7])
@pytest.mark.parametrize("theta", [0.9, 0.3, -0.5])
def test_two_link_arm_cannot_move_its_point_radially(theta, psi):
    jac, p = two_link_jacobian(theta=theta, psi=psi)
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.5, force_N=FORCE_N)
    assert d.unmovable.shape == (1, 3)
    assert abs(abs(d.unmovable[0] @ p) / np.linalg.norm(p) - 1.0) <= SVD_TOL
    assert abs(d.normal_component - abs(math.sin(theta))) <= SVD_TOL
    assert d.closest @ NORMAL == pytest.approx(abs(math.sin(theta)), abs=SVD_TOL)   # d* leans toward the normal
    lever = 0.5 * math.tan(abs(theta))
    assert not d.determined
    np.testing.assert_allclose(d.band_N, [FORCE_N / (1 + lever), FORCE_N / (1 - lever)], rtol=BAND_RTOL, atol=0)


#: The UR5's elbow before its re-pose (lift 0.9 rad, URDF kinematics): relative to the shoulder S,
#: 0.264 m out along x, 0.016 m along y, 0.333 m below [m]; its f_nd [N]; and the range of f_n
#: its 30 s run measured after 3 s (mu 0.5, contact law; docs/cases.md) [N].
OLD_UR5_ELBOW_M = (0.26418424, 0.01615, -(0.24375494 + 0.089159))
OLD_UR5_FORCE_N = 150.0
OLD_UR5_MEASURED_N = (92.6, 265.1)


def test_old_ur5_pose_band_holds_what_its_run_measured():
    """The band at the old pose (theta = 51.6 deg below the horizontal): [92.1, 404] N, which the
    measured 92.6-265.1 N lies in (the run's minimum near the band's low end: friction on the cone)."""
    x, y, z = OLD_UR5_ELBOW_M
    theta = math.atan2(-z, math.hypot(x, y))
    jac, _ = two_link_jacobian(theta=theta, psi=math.atan2(y, x), length_m=math.dist((0, 0, 0), OLD_UR5_ELBOW_M))
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.5, force_N=OLD_UR5_FORCE_N)
    low, high = d.band_N
    assert low <= OLD_UR5_MEASURED_N[0] and OLD_UR5_MEASURED_N[1] <= high


@pytest.mark.parametrize("psi", [0.0, 0.7])
def test_horizontal_arm_is_determined(psi):
    jac, _ = two_link_jacobian(theta=0.0, psi=psi)
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.5, force_N=FORCE_N)
    assert d.determined and d.band_N == (FORCE_N, FORCE_N)
    assert d.normal_component <= d.tolerance


def test_a_frictionless_surface_determines_the_normal_force():
    jac, _ = two_link_jacobian(theta=0.9, psi=0.0)
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.0, force_N=FORCE_N)
    assert d.determined and d.band_N == (FORCE_N, FORCE_N)
    assert d.normal_component == pytest.approx(math.sin(0.9), abs=SVD_TOL)


def test_band_is_unbounded_once_mu_tan_theta_reaches_one():
    theta = 1.2                                   # 0.5 tan(1.2) = 1.29
    jac, _ = two_link_jacobian(theta=theta, psi=0.0)
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.5, force_N=FORCE_N)
    assert d.band_N[0] == pytest.approx(FORCE_N / (1 + 0.5 * math.tan(theta)), rel=BAND_RTOL)
    assert d.band_N[1] == math.inf


def test_a_normal_the_joints_cannot_move_leaves_any_force_even_frictionless():
    """The point straight below S: the pan does not move it (rank 1), the lift only sideways, so
    the normal itself is unmovable: f_n >= 0 is all the torques say."""
    jac, _ = two_link_jacobian(theta=math.pi / 2, psi=0.0)
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.0, force_N=FORCE_N)
    assert d.unmovable.shape == (2, 3)
    assert d.normal_component == pytest.approx(1.0, abs=SVD_TOL)
    assert not d.determined and d.band_N == (0.0, math.inf)


def test_rank_rule_drops_a_column_that_repeats_another_to_round_off():
    """A third column equal to the pan's up to one ulp adds no direction: still one unmovable one."""
    jac, p = two_link_jacobian(theta=0.9, psi=0.0)
    jac = np.column_stack([jac, np.nextafter(jac[:, 0], np.inf)])
    d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.5, force_N=FORCE_N)
    assert d.unmovable.shape == (1, 3)
    assert abs(abs(d.unmovable[0] @ p) / np.linalg.norm(p) - 1.0) <= SVD_TOL


def test_posture_tolerance_bounds_the_normal_component_of_a_near_horizontal_arm():
    """An arm delta below the horizontal at its tip (the posture's tolerance) is reported determined;
    one 100 delta below is not, with the closed form's band."""
    delta = 1e-9
    for drop, determined in ((delta, True), (100 * delta, False)):
        theta = math.asin(drop / ARM_M)
        jac, _ = two_link_jacobian(theta=theta, psi=0.0)
        d = normal_force_determinacy(site="p", jacobian=jac, normal=NORMAL, friction=0.5, force_N=FORCE_N,
                                     posture_tolerance_m=delta)
        assert d.determined is determined
        lever = 0.5 * math.tan(theta)
        expected = (FORCE_N, FORCE_N) if determined else (FORCE_N / (1 + lever), FORCE_N / (1 - lever))
        np.testing.assert_allclose(d.band_N, expected, rtol=BAND_RTOL, atol=0)


def _two_hinge_direction(model: mujoco.MjModel, data: mujoco.MjData, site: int) -> np.ndarray:
    """The unit direction neither of the two hinges that move ``site`` can move it along:
    (a_1 x (p - x_1)) x (a_2 x (p - x_2)), from MuJoCo's joint axes and anchors."""
    p = data.site_xpos[site]
    chain, body = set(), int(model.site_bodyid[site])
    while body > 0:
        chain.add(body)
        body = int(model.body_parentid[body])
    cols = [np.cross(data.xaxis[j], p - data.xanchor[j]) for j in range(model.njnt) if model.jnt_bodyid[j] in chain]
    moving = [c for c in cols if np.linalg.norm(c) > SVD_TOL]
    assert len(moving) == 2
    d = np.cross(*moving)
    return d / np.linalg.norm(d)


def test_paper_arm_is_determined_and_its_unmovable_direction_is_its_planes_normal():
    case = load_case("paper")
    arm = build_model(case)
    (d,) = brace_determinacy(case, arm.model, initial_data(case, arm))
    assert d.determined and d.band_N == (case.braces[0].force_N, case.braces[0].force_N)
    assert d.unmovable.shape == (1, 3)
    assert abs(abs(d.unmovable[0, 0]) - 1.0) <= SVD_TOL       # x, normal to the arm's y-z plane
    assert d.normal_component <= d.tolerance


def _pusher_with_friction() -> tuple:
    """The PR2 pusher on its table with mu 0.5, its arm at q0, and the closed form's (s, band [N])."""
    case = load_case("pusher").replace_brace(0, friction=0.5)
    arm = build_model(case)
    data = initial_data(case, arm)
    site = arm.braces[0].site
    expected = _two_hinge_direction(arm.model, data, site)
    s = abs(expected @ case.braces[0].surface.normal_at(data.site_xpos[site]))
    lever = 0.5 * s / math.sqrt(1 - s * s)
    f = case.braces[0].force_N
    return case, arm, data, expected, s, (f / (1 + lever), f / (1 - lever))


def test_pusher_elbow_with_friction_against_its_two_hinges():
    """The PR2 pusher's elbow, moved by the shoulder pan and lift only (the upper-arm roll's axis
    passes through it)."""
    case, arm, data, expected, s, band = _pusher_with_friction()
    (d,) = brace_determinacy(case, arm.model, data)
    assert abs(abs(d.closest @ expected) - 1.0) <= SVD_TOL
    assert d.normal_component == pytest.approx(s, abs=SVD_TOL)
    assert not d.determined
    np.testing.assert_allclose(d.band_N, band, rtol=BAND_RTOL, atol=0)


def test_cli_warns_once_for_an_indeterminate_brace_and_the_summary_says_so(cli_run, tmp_path):
    import json

    from bracemj.cli.text import fmt

    *_, band = _pusher_with_friction()
    rc, out, err = cli_run(["simulate", "--case", "pusher", "--friction", "0.5", "--duration", "0.002",
                            "--out", str(tmp_path / "p"), "--json"])
    assert rc == 0
    lines = [line for line in err.splitlines() if "statically indeterminate" in line]
    assert len(lines) == 1 and lines[0].startswith("bracemj: warning: brace 'r_elbow_flex_link'")
    assert f"f_n may be anywhere in [{fmt(band[0])}, {fmt(band[1])}] N for f_nd 27 N" in lines[0]
    brace = json.loads(out)["braces"][0]
    assert brace["normal_force_determined"] is False
    np.testing.assert_allclose(brace["normal_force_band_N"], band, rtol=BAND_RTOL, atol=0)


def test_cli_does_not_warn_for_the_paper_case(cli_run, tmp_path):
    import json

    rc, out, err = cli_run(["simulate", "--duration", "0.002", "--out", str(tmp_path / "q"), "--json"])
    assert rc == 0 and "indeterminate" not in err
    brace = json.loads(out)["braces"][0]
    assert brace["normal_force_determined"] is True and brace["normal_force_band_N"] == [30.0, 30.0]
