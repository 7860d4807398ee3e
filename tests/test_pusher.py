"""The shipped case ``pusher``: Gymnasium's 7-dof pusher arm, read from the installed
gymnasium package, its elbow braced on the file's table.

The geometry, the gears and f_nd are recomputed here from the raw MJCF with MuJoCo's compiler
and NumPy (gravity torques as sums of m g x lever over the bodies, J_c from the joint axes),
not with the case's or the experiments' code. The frictionless figures come from 4 s runs
(the "after 3 s" window is then the last second); the batch engine is checked against single
runs at three points of the sweep's grid (experiments/pusher_brace_sweep.py).
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from bracemj.cli.main import main  # noqa: E402
from bracemj.core.case import SETTLE_TIME_S, load_case  # noqa: E402
from bracemj.core.ik import SiteTarget, solve_posture  # noqa: E402
from bracemj.core.model import build_model  # noqa: E402
from bracemj.engine.batch import run_batch  # noqa: E402
from bracemj.engine.loop import ClosedLoop  # noqa: E402
from bracemj.engine.simulate import simulate  # noqa: E402
from bracemj.law.build import initial_qpos  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: Where gymnasium keeps the file.
ASSET = Path("envs/mujoco/assets/pusher_v5.xml")
#: Bodies the case removes (the puck and the goal marker).
LOOSE = ("object", "goal")
#: Run length of the figure tests [s]: the "after 3 s" window is then 1 s long.
SHORT_S = 4.0
#: The acceptance bounds: Eq. 1 against MuJoCo as a share of f_nd, the mean force [N], the hand [m].
EQ1_FRACTION_TOL = 1e-3
MEAN_FORCE_TOL_N = 1.0
HAND_ERROR_GOAL_M = 0.02
#: The IK's Gauss-Newton finish converges to round-off; 1e-9 m leaves margin [m].
POSTURE_TOL_M = 1e-9
#: Round-off of a few sums and square roots of O(1) numbers [m].
GEOMETRY_TOL_M = 1e-12
#: The batch engine against single runs (the acceptance bound) [-].
BATCH_RTOL = 1e-9
#: The gear rule of the case file: the continuous current [A] and the paper's gear [-].
CONTINUOUS_CURRENT_A = 2.0
PAPER_GEAR = 3.0
#: Points of the circle for the static torques [-].
CIRCLE_SAMPLES = 36
#: The case file rounds f* to whole newtons [N].
ROUNDING_N = 0.5
#: Grid points (elevation, azimuth) [deg] of the batch check: low and to one side, the middle,
#: high and to the other side.
GRID_POINTS = ((10.0, -60.0), (40.0, 0.0), (70.0, 40.0))
#: Summary figures compared between the engines.
BATCH_KEYS = ("energy_J", "energy_after_3s_J", "hand_error_max_after_3s_m", "hand_error_rms_after_3s_m",
              "normal_force_mean_after_3s_N", "normal_force_min_after_3s_N")


@pytest.fixture(scope="module")
def case():
    return load_case("pusher")


@pytest.fixture(scope="module")
def raw():
    """The file as gymnasium ships it, compiled by MuJoCo, without the loose bodies."""
    spec = mujoco.MjSpec.from_file(str(Path(gymnasium.__file__).parent / ASSET))
    for name in LOOSE:
        spec.delete(spec.body(name))
    return spec.compile()


def _id(model, kind, name):
    return mujoco.mj_name2id(model, kind, name)


def _body(model, name):
    return _id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def test_the_mjcf_is_read_from_the_installed_gymnasium_package(case):
    assert case.mjcf == f"gymnasium:{ASSET.as_posix()}"
    assert case.mjcf_path() == Path(gymnasium.__file__).parent / ASSET
    assert case.mjcf_path().is_file()
    copies = [p for top in ROOT.iterdir() if top.is_dir() and not top.name.startswith(".")
              for p in top.rglob("pusher_v5.xml")]
    assert copies == []


def test_masses_and_inertias_are_the_files(case, raw):
    arm = build_model(case)
    for b in range(1, raw.nbody):
        name = raw.body(b).name
        mine = _body(arm.model, name)
        assert arm.model.body_mass[mine] == raw.body_mass[b], name
        np.testing.assert_array_equal(arm.model.body_inertia[mine], raw.body_inertia[b], err_msg=name)
    assert _body(arm.model, "object") == -1 and _body(arm.model, "goal") == -1
    assert arm.model.nv == len(case.joints) == 7


def test_geometry_follows_from_the_file(case, raw):
    """Table, elbow target, circle and start from the file's numbers (see the case file)."""
    table = raw.geom_pos[_id(raw, mujoco.mjtObj.mjOBJ_GEOM, "table")][2]
    capsule = raw.geom_size[_id(raw, mujoco.mjtObj.mjOBJ_GEOM, "ef")][0]
    pan = raw.body_pos[_body(raw, "r_shoulder_pan_link")]
    lift = raw.body_pos[_body(raw, "r_shoulder_lift_link")][0]
    upper = raw.body_pos[_body(raw, "r_elbow_flex_link")][0]
    forearm = raw.body_pos[_body(raw, "r_wrist_flex_link")][0]
    (brace,) = case.braces
    assert case.pad_radius_m == capsule
    plane_z = table + capsule
    np.testing.assert_allclose(brace.surface.normal, [0.0, 0.0, 1.0], rtol=0, atol=0)
    assert brace.surface.point_m[2] == pytest.approx(plane_z, abs=GEOMETRY_TOL_M)
    # Pan 0: the elbow straight out along x from the pan axis, 0.4 m from the lift joint.
    elbow = np.array([pan[0] + lift + math.sqrt(upper**2 - (plane_z - pan[2]) ** 2), pan[1], plane_z])
    np.testing.assert_allclose(brace.target_m, elbow, rtol=0, atol=GEOMETRY_TOL_M)
    t = case.trajectory
    n = np.asarray(t.normal)
    assert n[1] == 0.0 and n[2] > 0.0                                  # tilted up, away from the shoulder
    np.testing.assert_allclose(t.center_m, elbow + math.sqrt(forearm**2 - t.radius_m**2) * n,
                               rtol=0, atol=GEOMETRY_TOL_M)
    np.testing.assert_allclose(case.hand0_m, np.asarray(t.center_m) + np.array([0.0, t.radius_m, 0.0]),
                               rtol=0, atol=GEOMETRY_TOL_M)
    circle = t.points(np.linspace(0.0, t.period_s, CIRCLE_SAMPLES + 1))
    np.testing.assert_allclose(np.linalg.norm(circle - elbow, axis=1), forearm, rtol=0, atol=GEOMETRY_TOL_M)
    assert circle[:, 2].min() > table
    arm = build_model(case)
    data = mujoco.MjData(arm.model)
    data.qpos[:] = initial_qpos(case, arm)
    mujoco.mj_kinematics(arm.model, data)
    site = _id(arm.model, mujoco.mjtObj.mjOBJ_SITE, brace.site)
    np.testing.assert_allclose(data.site_xpos[site], elbow, rtol=0, atol=POSTURE_TOL_M)
    np.testing.assert_allclose(data.site_xpos[arm.hand_site], case.hand0_m, rtol=0, atol=POSTURE_TOL_M)


def _moves(model, joint, body):
    """Whether ``joint`` moves ``body`` (its body is ``body`` or an ancestor of it)."""
    target = int(model.jnt_bodyid[joint])
    while body > 0:
        if body == target:
            return True
        body = int(model.body_parentid[body])
    return False


def _gravity_and_jc(model, data, elbow_site):
    """Holding torques sum_b m_b (a_j x (c_b - p_j)) . (-g) over the bodies b that joint j moves,
    and J_c = e_z . (a_j x (r_elbow - p_j)) for the joints that move the elbow, from the
    kinematics alone."""
    g = model.opt.gravity
    elbow_body = int(model.site_bodyid[elbow_site])
    tau, jc = np.zeros(model.njnt), np.zeros(model.njnt)
    for j in range(model.njnt):
        axis, anchor = data.xaxis[j], data.xanchor[j]
        for b in range(1, model.nbody):
            if _moves(model, j, b):
                tau[j] -= model.body_mass[b] * np.cross(axis, data.xipos[b] - anchor) @ g
        if _moves(model, j, elbow_body):
            jc[j] = np.cross(axis, data.site_xpos[elbow_site] - anchor)[2]
    return tau, jc


def test_gears_hold_the_free_arm_at_the_continuous_current_and_f_nd_carries_the_lift(case):
    arm = build_model(case)
    m = arm.model
    data = mujoco.MjData(m)
    (brace,) = case.braces
    site = _id(m, mujoco.mjtObj.mjOBJ_SITE, brace.site)
    q = initial_qpos(case, arm)
    torques = []
    for k in range(CIRCLE_SAMPLES):
        hand = case.trajectory.points(np.array([k * case.trajectory.period_s / CIRCLE_SAMPLES]))[0]
        q = solve_posture(m, targets=[SiteTarget(brace.site, brace.target_m), SiteTarget(case.hand, tuple(hand))],
                          q0=q, joints=case.joints)
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        np.testing.assert_allclose(data.site_xpos[arm.hand_site], hand, rtol=0, atol=POSTURE_TOL_M)
        torques.append(_gravity_and_jc(m, data, site)[0])
    top = np.abs(torques).max(axis=0)
    K = case.motor(0).motorconst_Nm_per_A
    expected = np.maximum(PAPER_GEAR, np.ceil(top / (K * CONTINUOUS_CURRENT_A)))
    np.testing.assert_array_equal([case.motor(i).gear for i in range(7)], expected)
    assert (top / (expected * K) <= CONTINUOUS_CURRENT_A).all()
    # f* = argmin ||g(q0) - J_c^T f||: J_c has its one entry at the shoulder lift.
    data.qpos[:] = initial_qpos(case, arm)
    mujoco.mj_kinematics(m, data)
    g0, jc = _gravity_and_jc(m, data, site)
    assert np.count_nonzero(np.abs(jc) > 1e-12) == 1 and abs(jc[1]) > 0.0
    assert (jc @ g0) / (jc @ jc) == pytest.approx(brace.force_N, abs=ROUNDING_N)


def test_frictionless_run_meets_the_issue_figures(case):
    res = simulate(case.replace(duration_s=SHORT_S).replace_brace(0, friction=0.0))
    s, (b,) = res.summary, res.summary.braces
    f_nd = case.braces[0].force_N
    assert s.status == "ok"
    assert b.eq1_residual_max_N <= EQ1_FRACTION_TOL * f_nd
    assert abs(b.normal_force_mean_after_3s_N - f_nd) <= MEAN_FORCE_TOL_N
    assert b.contact_lost_after_3s_s == 0.0
    assert s.rank_B_min == 1 and (res.series["rank_B"] == 1).all()
    assert s.hand_error_max_after_3s_m <= HAND_ERROR_GOAL_M
    late = res.series["t_s"] >= SETTLE_TIME_S
    assert late.any()


@pytest.mark.parametrize("braced", [True, False])
def test_no_joint_limit_row_is_ever_active(case, braced):
    """Limit constraints would add joint forces that Eq. 1 does not model."""
    run = case.replace(duration_s=SHORT_S, braced=braced)
    loop = ClosedLoop(build_model(run), run)
    limit = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT)
    for _ in range(run.steps):
        loop.step()
        assert not np.any(loop.data.efc_type[: loop.data.nefc] == limit), f"t = {loop.data.time:.3f} s"


def _sweep_module():
    path = ROOT / "experiments" / "pusher_brace_sweep.py"
    spec = importlib.util.spec_from_file_location("pusher_brace_sweep", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_batch_equals_single_runs_at_three_grid_points(case):
    sweep = _sweep_module()
    forward = sweep.ahead(case)
    cases = [sweep.placement(case, elevation_deg=a, azimuth_deg=p, forward=forward).replace(duration_s=SHORT_S)
             for a, p in GRID_POINTS]
    batch = [s.to_dict() for s in run_batch(cases)]
    for c, b in zip(cases, batch, strict=True):
        single = simulate(c).summary.to_dict()
        assert b["status"] == single["status"] == "ok"
        for key in BATCH_KEYS:
            assert b[key] == pytest.approx(single[key], rel=BATCH_RTOL, abs=0), key
        np.testing.assert_allclose(b["energy_per_motor_J"], single["energy_per_motor_J"], rtol=BATCH_RTOL, atol=0)


def _case_file(tmp_path, case_text, old, new):
    assert old in case_text
    path = tmp_path / "pusher_variant.toml"
    path.write_text(case_text.replace(old, new))
    return path


@pytest.mark.parametrize(("old", "new", "words"), [
    ("target_m = [0.39962476533157276, -0.6, -0.265]", "target_m = [0.35, -0.6, -0.265]",
     ("r_elbow_flex_link", "out of reach", "nearest it reached")),
    ('mjcf = "gymnasium:', 'mjcf = "no_such_package_xyz:', ("no_such_package_xyz", "not installed")),
    ('remove_bodies = ["object", "goal"]', 'remove_bodies = ["object", "puck"]', ("remove_bodies", "puck")),
])
def test_bad_pusher_cases_are_one_line_and_exit_2(tmp_path, capsys, old, new, words):
    text = (ROOT / "bracemj" / "cases" / "pusher.toml").read_text()
    path = _case_file(tmp_path, text, old, new)
    out = tmp_path / "out"
    assert main(["simulate", "--case", str(path), "--duration", "0.01", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bracemj: error:")
    for w in words:
        assert w in err
    assert not out.exists()
