"""The shipped cases beside ``paper``: ``six-link-two-braces``, ``incline``
and ``drum``.

Every shipped case file loads, builds and steps without a MuJoCo warning; each new case's
geometry is what its file's comments say (checked with NumPy and MuJoCo's kinematics, not
with the case's own code); and on frictionless surfaces each meets the acceptance force figures.
The force runs last 3 s of settling plus one period of the hand's circle (13 s, not the
cases' 30 s): the "after 3 s" mean is then over one whole circle, as over the full run,
where a part of a circle would weigh the back-EMF's phase-dependent share unevenly.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core.case import SETTLE_TIME_S, load_case, shipped_cases
from bracemj.core.model import build_model
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import simulate
from bracemj.law.build import initial_data, trajectory_reachable

#: The shipped cases the issue names.
SHIPPED = {"paper", "paper-real", "six-link-two-braces", "incline", "drum", "pusher", "ur5", "panda"}
#: The new ones.
NEW = ("six-link-two-braces", "incline", "drum")
#: Steps of the smoke run of every case.
SMOKE_STEPS = 100
#: Eq. 1 against MuJoCo on a frictionless surface, as a fraction of f_nd (the acceptance bound):
#: Eq. 1 is exact for a rigid surface; what is left is the surface's softness and the implicit
#: step's h D term (docs/validation.md: 1.4e-4 f_nd for the paper's arm at h = 1 ms).
EQ1_FRACTION_TOL = 1e-3
#: |mean f_n - f_nd| after 3 s (the acceptance bound) [N]: the motors' lag L/R and back-EMF make
#: the applied torque differ from the commanded one while the arm moves.
MEAN_FORCE_TOL_N = 1.0
#: Position agreement of the initial posture with the targets [m] (the IK's Gauss-Newton
#: finish converges to round-off; 1e-9 m leaves margin).
POSTURE_TOL_M = 1e-9
#: The incline's tilt about x [rad].
INCLINE_RAD = math.radians(15.0)
#: The drum's radius [m] and the paper's braced point (0, y_d2, 0) [m].
DRUM_RADIUS_M = 0.25
PAPER_ELBOW_M = (0.0, 0.4, 0.0)
#: The six-link case's forces are argmin_f ||g(q0) - J_c^T f|| rounded to whole newtons.
ROUNDING_N = 0.5


def frictionless(case):
    for i in range(len(case.braces)):
        case = case.replace_brace(i, friction=0.0)
    return case


def test_cases_command_lists_all_four(capsys):
    assert main(["cases"]) == 0
    listed = {line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert listed == SHIPPED


@pytest.mark.parametrize("name", sorted(shipped_cases()))
@pytest.mark.parametrize("braced", [True, False])
def test_every_shipped_case_builds_and_steps_without_warnings(name, braced):
    case = load_case(name).replace(braced=braced)
    loop = ClosedLoop(build_model(case), case)
    for _ in range(SMOKE_STEPS):
        loop.step()
    assert not loop.data.warning.number.any()
    assert np.isfinite(loop.data.qpos).all()


def _site(model, name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)


def _joint_anchor(model, data, name):
    return data.xanchor[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]


def _above(start, middle, end):
    """Whether ``middle`` lies above the line from ``start`` to ``end`` in the y-z plane (elbow-up)."""
    d, m = np.asarray(end) - start, np.asarray(middle) - start
    return d[1] * m[2] - d[2] * m[1] > 0.0


@pytest.mark.parametrize("name", NEW)
def test_initial_posture_puts_braces_on_targets_and_hand_at_centre(name):
    case = load_case(name)
    arm = build_model(case)
    data = initial_data(case, arm)
    m = arm.model
    for b in case.braces:
        np.testing.assert_allclose(data.site_xpos[_site(m, b.site)], b.target_m, rtol=0, atol=POSTURE_TOL_M)
    np.testing.assert_allclose(data.site_xpos[arm.hand_site], case.trajectory.center_m, rtol=0, atol=POSTURE_TOL_M)
    assert trajectory_reachable(case, arm)


def test_six_link_sub_chains_are_elbow_up_and_the_circle_is_in_reach():
    case = load_case("six-link-two-braces")
    arm = build_model(case)
    m, data = arm.model, initial_data(case, arm)
    anchors = [_joint_anchor(m, data, f"j{k}") for k in range(1, 7)]
    hand = data.site_xpos[arm.hand_site]
    ends = [anchors[0], anchors[2], anchors[4], hand]              # base, elbow, wrist, hand
    for k in range(3):
        assert _above(ends[k], anchors[2 * k + 1], ends[k + 1]), f"sub-chain {k + 1} is not elbow-up"
    assert min(anchors[1][2], anchors[3][2], anchors[5][2]) > 0.0  # middle joints above the table
    # Links 5-6 reach from the wrist target: |j6 - j5| + |hand - j6|, from the compiled model.
    reach = np.linalg.norm(anchors[5] - anchors[4]) + np.linalg.norm(hand - anchors[5])
    c, rho = np.asarray(case.trajectory.center_m), case.trajectory.radius_m
    wt = np.linspace(0.0, 2.0 * math.pi, 721)
    circle = c + rho * np.stack([np.zeros_like(wt), np.cos(wt), np.sin(wt)], axis=1)   # normal x: the y-z plane
    distance = np.linalg.norm(circle - np.asarray(case.braces[1].target_m), axis=1)
    assert distance.max() < reach and distance.min() > 0.0
    assert circle[:, 2].min() > 0.0                                 # the hand stays above the table


def test_six_link_forces_carry_the_weight_with_least_joint_torque():
    """The file's rule for f_nd: the brace forces minimizing ||g(q0) - J_c^T f|| at rest."""
    case = load_case("six-link-two-braces")
    arm = build_model(case)
    m, data = arm.model, initial_data(case, arm)
    gravity = data.qfrc_bias.copy()                                # qvel = 0: gravity alone
    rows = []
    for b in case.braces:
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, data, jac, None, _site(m, b.site))
        rows.append(np.asarray(b.surface.normal) @ jac)
    best, *_ = np.linalg.lstsq(np.asarray(rows).T, gravity, rcond=None)
    np.testing.assert_allclose(best, [b.force_N for b in case.braces], rtol=0, atol=ROUNDING_N)


def test_incline_is_the_table_tilted_15_degrees_about_x():
    case = load_case("incline")
    (brace,) = case.braces
    rot_x = np.array([[1, 0, 0], [0, math.cos(INCLINE_RAD), -math.sin(INCLINE_RAD)],
                      [0, math.sin(INCLINE_RAD), math.cos(INCLINE_RAD)]])
    np.testing.assert_allclose(brace.surface.normal, rot_x @ [0.0, 0.0, 1.0], rtol=0, atol=1e-15)
    assert brace.surface.normal[1] < 0.0                            # it rises away from the base (+y)
    np.testing.assert_allclose(np.asarray(brace.surface.point_m) @ brace.surface.normal, 0.0, atol=1e-15)
    np.testing.assert_allclose(brace.target_m, [0.0, 0.4, 0.4 * math.tan(INCLINE_RAD)], rtol=0, atol=1e-15)
    assert load_case("paper").trajectory == case.trajectory


def test_drum_top_is_the_papers_braced_point():
    case = load_case("drum")
    (brace,) = case.braces
    s = brace.surface
    assert s.kind == "cylinder" and s.radius_m == DRUM_RADIUS_M
    np.testing.assert_allclose(s.axis, [1.0, 0.0, 0.0], rtol=0, atol=0)
    np.testing.assert_allclose(np.asarray(brace.target_m) - s.point_m, [0.0, 0.0, DRUM_RADIUS_M], rtol=0, atol=1e-15)
    assert brace.target_m == PAPER_ELBOW_M
    assert load_case("paper").trajectory == case.trajectory


@pytest.fixture(scope="module", params=NEW)
def frictionless_run(request):
    case = load_case(request.param)
    case = frictionless(case).replace(duration_s=SETTLE_TIME_S + case.trajectory.period_s)
    return case, simulate(case).summary


def test_frictionless_eq1_matches_mujoco_per_brace(frictionless_run):
    _, s = frictionless_run
    for b in s.braces:
        assert b.eq1_residual_max_N <= EQ1_FRACTION_TOL * b.force_N, b.site


def test_frictionless_mean_force_is_regulated_per_brace(frictionless_run):
    case, s = frictionless_run
    assert [b.force_N for b in s.braces] == [b.force_N for b in case.braces]
    for b in s.braces:
        assert abs(b.normal_force_mean_after_3s_N - b.force_N) <= MEAN_FORCE_TOL_N, b.site


def test_frictionless_contact_is_kept_and_every_force_controllable(frictionless_run):
    case, s = frictionless_run
    for b in s.braces:
        assert b.contact_lost_after_3s_s == 0.0, b.site
        assert b.normal_force_min_after_3s_N > 0.0, b.site
    assert s.rank_B_min == len(case.braces)
