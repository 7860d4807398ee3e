"""Closed-form IK of the 2-link sub-chains and the initial posture of every case."""

import math
import shutil

import mujoco
import numpy as np
import pytest

from bracemj.core.case import load_case, paper_case, shipped_cases
from bracemj.core.files import mjcf_dir
from bracemj.core.kinematics import initial_posture, two_link_fk, two_link_ik
from bracemj.core.model import build_model
from bracemj.errors import CaseError
from bracemj.law.build import closed_form_posture, initial_data

# IK followed by FK is exact up to a few ulps of the link lengths (1 m scale): 1e-12 m.
ROUND_TRIP_M = 1e-12
PAPER_LENGTHS_M = (0.5, 0.5, 0.5, 0.5)  # Sec. 4: l_i = 0.5 m
# The numerical IK (bracemj.core.ik.solve_posture) stops within 1e-9 m of every target; the closed form
# of the paper's arm is exact to round-off.
IK_M = 1e-9


@pytest.mark.parametrize("seed", range(5))
def test_ik_round_trip(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        r = rng.uniform(0.01, 0.999)
        phi = rng.uniform(-math.pi, math.pi)
        y, z = r * math.cos(phi), r * math.sin(phi)
        t1, t2 = two_link_ik(y, z, l1=0.5, l2=0.5, what="point")
        assert t2 <= 0.0  # middle joint on the upper side of the base-tip line
        yy, zz = two_link_fk(t1, t2, l1=0.5, l2=0.5)
        assert abs(yy - y) < ROUND_TRIP_M and abs(zz - z) < ROUND_TRIP_M


def test_full_extension_is_reachable():
    t1, t2 = two_link_ik(1.0, 0.0, l1=0.5, l2=0.5, what="elbow")
    assert t1 == pytest.approx(0.0, abs=1e-7) and t2 == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("point", [(1.2, 0.0), (0.8, 0.8), (3.0, 3.0)])
def test_out_of_reach_is_an_error(point):
    with pytest.raises(CaseError, match="reachable distances are 0 to 1 m"):
        two_link_ik(*point, l1=0.5, l2=0.5, what="elbow")


def test_initial_posture_places_elbow_and_hand():
    case = paper_case().replace_brace(0, target_m=(0.0, 0.55, 0.0)).replace(hand0_m=(0.0, 0.8, 0.6))
    arm = build_model(case)
    d = initial_data(case, arm)
    (brace,) = arm.braces
    np.testing.assert_allclose(d.site_xpos[brace.site], [0.0, 0.55, 0.0], atol=ROUND_TRIP_M)
    np.testing.assert_allclose(d.site_xpos[arm.hand_site], [0.0, 0.8, 0.6], atol=ROUND_TRIP_M)
    # elbow-up: joint 2 (end of link 1) above the table
    assert d.xpos[arm.model.body("link2").id][2] > 0.0
    assert np.all(d.qvel == 0.0) and np.all(d.act == 0.0) and d.time == 0.0


@pytest.mark.parametrize("name", sorted(shipped_cases()))
def test_every_case_starts_with_its_braces_and_hand_on_target(name):
    case = load_case(name)
    arm = build_model(case)
    d = initial_data(case, arm)
    for brace, ids in zip(case.braces, arm.braces, strict=True):
        np.testing.assert_allclose(d.site_xpos[ids.site], brace.target_m, atol=IK_M)
        assert abs(float(brace.surface.value(d.site_xpos[ids.site]))) <= IK_M
    np.testing.assert_allclose(d.site_xpos[arm.hand_site], case.initial_hand_m, atol=IK_M)


def test_keyframe_is_the_paper_start():
    model = mujoco.MjModel.from_xml_path(str(mjcf_dir() / "scene.xml"))
    q = initial_posture(elbow=(0.4, 0.0), hand=(0.9, 0.5), lengths=PAPER_LENGTHS_M)
    # the keyframe is written with 10 decimals
    np.testing.assert_allclose(model.key("braced").qpos, q, atol=1e-10)


@pytest.mark.parametrize(("what", "edit"), [
    ("the paper's arm", None),
    ("joint 4's axis off x by 1e-9", ('<joint name="joint4"/>', '<joint name="joint4" axis="1 0 1e-9"/>')),
    ("link 3 turned by 1e-9 rad", ('<body name="link3" pos="0 0.5 0">',
                                   '<body name="link3" pos="0 0.5 0" euler="1e-9 0 0">')),
])
def test_closed_form_posture_only_for_the_exact_planar_arm(tmp_path, what, edit):
    """The closed form is the paper's arm's exact posture (braced elbow and hand on target); an
    axis or a link rotation off by even 1e-9 makes it another arm (None: the IK's)."""
    scene = tmp_path / "mjcf"
    shutil.copytree(mjcf_dir(), scene)
    if edit is not None:
        arm_xml = scene / "arm.xml"
        assert edit[0] in arm_xml.read_text(), what
        arm_xml.write_text(arm_xml.read_text().replace(edit[0], edit[1]))
    case = paper_case().replace(mjcf=str(scene / "scene.xml"))
    arm = build_model(case)
    q = closed_form_posture(case, arm)
    if edit is not None:
        assert q is None, what
        return
    d = mujoco.MjData(arm.model)
    d.qpos[:] = q
    mujoco.mj_kinematics(arm.model, d)
    (brace,) = arm.braces
    np.testing.assert_allclose(d.site_xpos[brace.site], case.braces[0].target_m, atol=ROUND_TRIP_M)
    np.testing.assert_allclose(d.site_xpos[arm.hand_site], case.initial_hand_m, atol=ROUND_TRIP_M)
