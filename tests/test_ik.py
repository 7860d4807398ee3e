"""Numerical IK (mink + Gauss-Newton) against the closed form and forward kinematics."""

import math

import mujoco
import numpy as np
import pytest

from bracemj.core.ik import SiteTarget, solve_posture
from bracemj.core.kinematics import initial_posture
from bracemj.errors import CaseError, ModelError

LINK_M = 0.5
# Planar 4-link arm in the y-z plane: hinges about +x, q = 0 lays every link along +y.
PLANAR_XML = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="link1">
      <joint name="j1" type="hinge" axis="1 0 0"/>
      <geom type="capsule" size="0.02" fromto="0 0 0 0 0.5 0" mass="1"/>
      <body name="link2" pos="0 0.5 0">
        <joint name="j2" type="hinge" axis="1 0 0"/>
        <geom type="capsule" size="0.02" fromto="0 0 0 0 0.5 0" mass="1"/>
        <site name="elbow" pos="0 0.5 0"/>
        <body name="link3" pos="0 0.5 0">
          <joint name="j3" type="hinge" axis="1 0 0"/>
          <geom type="capsule" size="0.02" fromto="0 0 0 0 0.5 0" mass="1"/>
          <body name="link4" pos="0 0.5 0">
            <joint name="j4" type="hinge" axis="1 0 0"/>
            <geom type="capsule" size="0.02" fromto="0 0 0 0 0.5 0" mass="1"/>
            <site name="hand" pos="0 0.5 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
# 3-D arm: yaw about z, then two pitches about y (limited), links 0.4 m along +x, a rotated tip site.
SPATIAL_XML = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0.1 -0.2 0.3">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom type="sphere" size="0.05" mass="1"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <geom type="capsule" size="0.02" fromto="0 0 0 0.4 0 0" mass="1"/>
        <body name="fore" pos="0.4 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-2.5 0"/>
          <geom type="capsule" size="0.02" fromto="0 0 0 0.4 0 0" mass="1"/>
          <site name="tip" pos="0.4 0 0" euler="0.3 0.7 -0.4"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
ANGLE_TOL_RAD = 1e-8
POSITION_TOL_M = 1e-9


def _fk(model, q, site):
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    return data.site(site).xpos.copy()


@pytest.fixture(scope="module")
def planar():
    return mujoco.MjModel.from_xml_string(PLANAR_XML)


@pytest.fixture(scope="module")
def spatial():
    return mujoco.MjModel.from_xml_string(SPATIAL_XML)


@pytest.mark.parametrize(
    ("elbow", "hand"), [((0.6, 0.2), (1.2, 0.5)), ((0.8, 0.0), (1.5, 0.3)), ((0.3, 0.1), (0.9, 0.6))]
)
def test_planar_matches_closed_form(planar, elbow, hand):
    exact = np.array(initial_posture(elbow=elbow, hand=hand, lengths=(LINK_M,) * 4))
    q0 = exact + np.array([0.1, -0.1, 0.08, 0.1])  # near the closed form's elbow-up branch
    targets = [SiteTarget("elbow", (0.0, *elbow)), SiteTarget("hand", (0.0, *hand))]
    q = solve_posture(planar, targets=targets, q0=q0)
    np.testing.assert_allclose(q, exact, rtol=0, atol=ANGLE_TOL_RAD)
    for name, yz in (("elbow", elbow), ("hand", hand)):
        np.testing.assert_allclose(_fk(planar, q, name), (0.0, *yz), rtol=0, atol=POSITION_TOL_M)


def test_axes_selection_ignores_x(planar):
    elbow, hand = (0.6, 0.2), (1.2, 0.5)
    yz = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    exact = np.array(initial_posture(elbow=elbow, hand=hand, lengths=(LINK_M,) * 4))
    targets = [SiteTarget("elbow", (0.3, *elbow), axes=yz), SiteTarget("hand", (-0.7, *hand), axes=yz)]
    q = solve_posture(planar, targets=targets, q0=exact + 0.1)
    np.testing.assert_allclose(q, exact, rtol=0, atol=ANGLE_TOL_RAD)
    np.testing.assert_allclose(_fk(planar, q, "hand")[1:], hand, rtol=0, atol=POSITION_TOL_M)


def test_single_axis_and_joint_subset(planar):
    # Only j3 and j4 move, and only the hand's height is asked: the rest of qpos stays q0.
    q0 = np.array([0.4, -0.8, 0.3, -0.5])
    q = solve_posture(planar, targets=[SiteTarget("hand", (0.0, 0.0, 0.9), axes=((0.0, 0.0, 2.0),))],
                      q0=q0, joints=["j3", "j4"])
    assert q[:2].tolist() == q0[:2].tolist()
    assert abs(_fk(planar, q, "hand")[2] - 0.9) <= POSITION_TOL_M


def test_joint_subset_full_axes(planar):
    # mink path with the elbow joints frozen (DofFreezingTask): only j3, j4 move.
    q0 = np.array([0.4, -0.8, 0.3, -0.5])
    q = solve_posture(planar, targets=[SiteTarget("hand", (0.0, 0.9, 0.6))], q0=q0, joints=["j3", "j4"])
    assert q[:2].tolist() == q0[:2].tolist()
    np.testing.assert_allclose(_fk(planar, q, "hand"), (0.0, 0.9, 0.6), rtol=0, atol=POSITION_TOL_M)


@pytest.mark.parametrize("q_true", [(0.4, 0.6, -1.2), (-2.0, -0.3, -0.5), (1.0, 1.2, -2.2)])
def test_spatial_arm_reaches_point(spatial, q_true):
    goal = _fk(spatial, np.array(q_true), "tip")  # reachable by construction
    q0 = np.array(q_true) + np.array([0.3, -0.2, 0.2])
    q0[2] = min(q0[2], -0.05)
    q = solve_posture(spatial, targets=[SiteTarget("tip", tuple(goal))], q0=q0)
    np.testing.assert_allclose(_fk(spatial, q, "tip"), goal, rtol=0, atol=POSITION_TOL_M)
    lo, hi = spatial.jnt_range[1:, 0], spatial.jnt_range[1:, 1]
    assert np.all(q[1:] >= lo) and np.all(q[1:] <= hi)


def test_joint_range_blocks_target(spatial):
    # Straight up needs shoulder = -pi/2, outside its +-1.5 rad range.
    straight_up = (0.1, -0.2, 0.4 + 0.8)
    with pytest.raises(CaseError, match="'tip'"):
        solve_posture(spatial, targets=[SiteTarget("tip", straight_up)], q0=np.array([0.0, -1.0, -0.1]))


@pytest.mark.parametrize("axes", [None, ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))])
def test_unreachable_names_site(planar, axes):
    with pytest.raises(CaseError, match=r"site 'hand' stays 1 m from its target") as info:
        solve_posture(planar, targets=[SiteTarget("hand", (0.0, 3.0, 0.0), axes=axes)], q0=np.full(4, 0.1))
    assert "\n" not in str(info.value)
    assert "nearest it reached is (0, 2, 0) m" in str(info.value)


def test_unknown_site_lists_valid_names(planar):
    with pytest.raises(ModelError, match=r"no site named 'nose'.*\['elbow', 'hand'\]"):
        solve_posture(planar, targets=[SiteTarget("nose", (0.0, 1.0, 0.0))], q0=np.zeros(4))


def test_unknown_joint_lists_valid_names(planar):
    with pytest.raises(ModelError, match=r"no hinge or slide joint named 'j9'.*\['j1', 'j2', 'j3', 'j4'\]"):
        solve_posture(planar, targets=[SiteTarget("hand", (0.0, 1.0, 0.0))], q0=np.zeros(4), joints=["j1", "j9"])


def test_deterministic_and_q0_untouched(planar):
    q0 = np.array([0.5, -1.0, 0.4, -0.6])
    targets = [SiteTarget("elbow", (0.0, 0.7, 0.1)), SiteTarget("hand", (0.0, 1.3, 0.4))]
    a = solve_posture(planar, targets=targets, q0=q0)
    b = solve_posture(planar, targets=targets, q0=q0)
    assert a.tolist() == b.tolist()
    assert q0.tolist() == [0.5, -1.0, 0.4, -0.6]
    assert math.isclose(float(np.linalg.norm(_fk(planar, a, "hand") - (0.0, 1.3, 0.4))), 0.0, abs_tol=POSITION_TOL_M)


def test_unreachable_message_names_only_the_joints_that_move_the_site(planar):
    # The elbow site sits on link 2: j3 and j4 (below it in the chain) cannot move it.
    with pytest.raises(CaseError, match=r"elbow.*out of reach of joints \['j1', 'j2'\] within") as info:
        solve_posture(planar, targets=[SiteTarget("elbow", (0.0, 3.0, 0.0))], q0=np.full(4, 0.1))
    assert "'j3'" not in str(info.value)


def test_reused_work_data_gives_a_fresh_solve(planar, spatial):
    """A thread reuses its MjData and mink Configuration per model: a solve after others of the
    same and another model (one of them failing midway) equals, bit for bit, the same solve in a
    new thread (where both are new)."""
    import threading

    q0 = np.array([0.5, -1.0, 0.4, -0.6])
    targets = [SiteTarget("elbow", (0.0, 0.7, 0.1)), SiteTarget("hand", (0.0, 1.3, 0.4))]
    fresh: list[np.ndarray] = []
    worker = threading.Thread(target=lambda: fresh.append(solve_posture(planar, targets=targets, q0=q0)))
    worker.start()
    worker.join()
    solve_posture(planar, targets=[SiteTarget("hand", (0.0, 1.1, 0.9))], q0=np.full(4, 0.3))
    with pytest.raises(CaseError):
        solve_posture(planar, targets=[SiteTarget("hand", (0.0, 3.0, 0.0))], q0=np.full(4, 0.1))
    solve_posture(spatial, targets=[SiteTarget("tip", (0.5, -0.1, 0.6))], q0=np.array([0.2, -0.3, -0.5]))
    assert solve_posture(planar, targets=targets, q0=q0).tobytes() == fresh[0].tobytes()
