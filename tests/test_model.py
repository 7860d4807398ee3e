"""The model a case builds through MjSpec carries the paper's physics, checked against closed
forms (not against the code that built it): the composite inertia of uniform rods plus the
reflected rotor inertia, the viscous friction, the motor's electrical response, the pads and
surfaces that put a braced site's centre on C = 0; and the model is refused when it does not
match the case, every shipped scene and case steps without MuJoCo warnings, and a user's own
MJCF gets exactly its dcmotors and no stray contacts."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bracemj.core.case import (
    SETTLE_TIME_S,
    Brace,
    Case,
    JointDynamics,
    Posture,
    Trajectory,
    load_case,
    paper_case,
    shipped_cases,
)
from bracemj.core.compat import captured_warnings
from bracemj.core.files import mjcf_dir
from bracemj.core.model import build_model, load_spec, model_key
from bracemj.core.surfaces import Plane
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import simulate
from bracemj.errors import CaseError, ModelError
from bracemj.law.build import initial_data

# The paper, Sec. 4: links, joints and motors (Table 1).
MASS_KG, LENGTH_M = 1.0, 0.5
D_JOINT_NMS = 2.9
K_NM_PER_A, R_OHM, L_H, I_ROTOR_KGM2, GEAR, D_REDUCER_NMS = 0.2, 0.6, 0.1, 1.64e-4, 3.0, 0.1
# Composite inertia: entries ~ 1 kg m^2 from ~20 products of metre-scale terms, and arm.xml's
# I = 0.020833333333333 (m l^2/12 to 14 digits, 3e-16 kg m^2 off): 1e-12 kg m^2.
INERTIA_ATOL = 1e-12
# MuJoCo integrates the winding current exactly over a step (the tests of bracemj.core.energy):
# the samples lie on the closed form to round-off.
CURRENT_RTOL = 1e-10

USER_ARM = Path(__file__).resolve().parent / "data" / "user_arm.xml"
USER_JOINTS = ("shoulder", "upper", "elbow_j", "fore", "wrist_j")
USER_DAMPING_NMS = 1.0  # the user's file: <joint damping="1">


def user_case(**changes) -> Case:
    """A case for the user's 5-link arm in the x-z plane: the knuckle braced on the floor-level
    table z = 0 at x = 0.6 m, the tool on a circle in the x-z plane (normal y)."""
    case = Case(
        name="user-arm", mjcf=str(USER_ARM), hand="tool", joints=USER_JOINTS, duration_s=1.0,
        trajectory=Trajectory(center_m=(1.1, 0.0, 0.35), radius_m=0.1, normal=(0.0, 1.0, 0.0)),
        braces=(Brace("knuckle", Plane(point_m=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)), 20.0, (0.6, 0.0, 0.0)),),
        q0_rad=(0.8, -1.6, 1.2, 0.5, 0.3), posture=Posture(kp_Nm_per_rad=20.0, kd_Nms_per_rad=5.0),
    )
    return case.replace(**changes) if changes else case


def _forward(arm, q, qdot=None) -> mujoco.MjData:
    d = mujoco.MjData(arm.model)
    d.qpos[:] = q
    if qdot is not None:
        d.qvel[:] = qdot
    mujoco.mj_forward(arm.model, d)
    return d


def _planar_mass_matrix(q, *, load_kg: float) -> np.ndarray:
    """M of the paper's arm at q: uniform rods in the y-z plane, relative angles about x,
    M_ij = sum_{k >= max(i,j)} [I_k + m_k (c_k - s_i).(c_k - s_j)] + M_load (h - s_i).(h - s_j)
    + delta_ij k^2 I_m, with s_i the joints, c_k the rods' centres and h the hand."""
    theta = np.cumsum(q)
    along = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    joints = np.vstack([[0.0, 0.0], np.cumsum(LENGTH_M * along, axis=0)])     # s_1..s_4 and the hand
    centres = joints[:-1] + 0.5 * LENGTH_M * along
    n = len(q)
    m = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            for k in range(max(i, j), n):
                m[i, j] += MASS_KG * LENGTH_M**2 / 12 + MASS_KG * (centres[k] - joints[i]) @ (centres[k] - joints[j])
            m[i, j] += load_kg * (joints[-1] - joints[i]) @ (joints[-1] - joints[j])
    return m + np.eye(n) * GEAR**2 * I_ROTOR_KGM2


@pytest.mark.parametrize("load_kg", [0.0, 0.6])
def test_mass_matrix_is_rods_plus_reflected_rotor_inertia(load_kg):
    arm = build_model(paper_case().replace(load_kg=load_kg))
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 4)
        full = np.zeros((4, 4))
        mujoco.mj_fullM(arm.model, _forward(arm, q), full)
        np.testing.assert_allclose(full, _planar_mass_matrix(q, load_kg=load_kg), rtol=0, atol=INERTIA_ATOL)


@pytest.mark.parametrize(("side", "damping"), [("rotor", D_JOINT_NMS + GEAR**2 * D_REDUCER_NMS),
                                               ("joint", D_JOINT_NMS + D_REDUCER_NMS)])
def test_viscous_friction_is_joint_plus_reducer(side, damping):
    """D + k^2 d_m with d_m on the rotor (the paper's Eq. 20), D + d_m with d_m on the joint."""
    arm = build_model(paper_case().replace(reducer_friction_side=side))
    qdot = np.random.default_rng(1).uniform(-2.0, 2.0, 4)
    d = _forward(arm, [0.3, -0.6, 0.9, -1.2], qdot)
    np.testing.assert_allclose(d.qfrc_passive, -damping * qdot, rtol=1e-13)


def test_motor_is_the_papers_dc_motor():
    """Table 1's motor, from its response (Eqs. 20-22): the joints held still under constant
    voltages V give I(t) = V/R (1 - exp(-t R/L)) and joint torque k K I; held turning at w with
    no voltage, the back-EMF K k w drives I(t) = -(K k w / R)(1 - exp(-t R/L)); the reflected
    rotor inertia and friction are in the tests above."""
    arm = build_model(paper_case().replace(braced=False))
    m = arm.model
    m.opt.gravity[:] = 0.0
    h = m.opt.timestep
    held = np.array([1.0, -2.0, 3.0, 0.5]), np.zeros(4)          # [V], [rad/s]
    turning = np.zeros(4), np.array([1.0, -0.5, 2.0, 0.0])
    for volts, speed in (held, turning):
        d = mujoco.MjData(m)
        for k in range(1, 201):
            d.ctrl[:] = volts
            d.qpos[:] = 0.0
            d.qvel[:] = speed
            mujoco.mj_step(m, d)
            expected = (volts - K_NM_PER_A * GEAR * speed) / R_OHM * (1.0 - math.exp(-k * h * R_OHM / L_H))
            np.testing.assert_allclose(d.act, expected, rtol=CURRENT_RTOL, atol=1e-13)
        # The torque applied over the next step is k K times the current at that step's end
        # (the dcmotor's actearly): the winding current integrated one more step.
        d.qpos[:], d.qvel[:] = 0.0, speed
        mujoco.mj_forward(m, d)
        current_next = (volts - K_NM_PER_A * GEAR * speed) / R_OHM * (1.0 - math.exp(-(k + 1) * h * R_OHM / L_H))
        np.testing.assert_allclose(d.qfrc_actuator, GEAR * K_NM_PER_A * current_next, rtol=CURRENT_RTOL, atol=1e-13)
    np.testing.assert_allclose(arm.voltage_gain_V_per_Nm, R_OHM / (GEAR * K_NM_PER_A), rtol=1e-15)


def test_hand_load_is_a_point_mass_at_the_hand():
    case = paper_case().replace(load_kg=0.6)
    arm = build_model(case)
    m = arm.model
    load = m.body("hand_load")
    assert load.mass[0] == 0.6 and np.all(load.inertia == 0.0)
    d = initial_data(case, arm)
    np.testing.assert_allclose(d.xipos[load.id], d.site_xpos[arm.hand_site], atol=1e-12)
    assert m.body_subtreemass[m.body("link1").id] == pytest.approx(4 * MASS_KG + 0.6, rel=1e-14)


@pytest.mark.parametrize("name", sorted(n for n in shipped_cases() if load_case(n).plant.is_identity))
def test_only_pads_and_their_surfaces_collide(name):
    """Pad i (a sphere of the pad radius at its site) collides with surface i only; the arm's
    own geoms with nothing (scenery in the world body, like the pusher's table, keeps its bits:
    world geoms never collide with one another)."""
    case = load_case(name)
    arm = build_model(case)
    m = arm.model
    ct, ca, body = m.geom_contype, m.geom_conaffinity, m.geom_bodyid
    pairs = {(i, j) for i in range(m.ngeom) for j in range(i + 1, m.ngeom)
             if body[i] != body[j] and ((ct[i] & ca[j]) or (ct[j] & ca[i]))}
    assert pairs == {tuple(sorted((b.pad_geom, b.surface_geom))) for b in arm.braces}
    for i, b in enumerate(arm.braces):
        assert m.geom_size[b.pad_geom, 0] == case.pad_radius_m and m.geom_bodyid[b.pad_geom] == b.body
        np.testing.assert_allclose(m.geom_pos[b.pad_geom], m.site_pos[b.site], rtol=0, atol=0)
        for j, other in enumerate(arm.braces):
            touches = bool(m.geom_contype[b.pad_geom] & m.geom_conaffinity[other.surface_geom])
            assert touches == (i == j)
        assert m.geom_friction[b.surface_geom, 0] == case.braces[i].friction
        assert m.geom_friction[b.pad_geom, 0] == 0.0  # so the surface's mu governs


def test_friction_zero_is_frictionless_contact():
    arm = build_model(paper_case().replace_brace(0, friction=0.0))
    b = arm.braces[0]
    assert arm.model.geom_condim[b.surface_geom] == 1 and arm.model.geom_condim[b.pad_geom] == 1


@pytest.mark.parametrize("name", sorted(n for n in shipped_cases() if load_case(n).plant.is_identity))
def test_braced_site_rests_on_its_surface(name):
    """After the settling time (3 s) braced, MuJoCo's contact distance between pad and surface
    equals C at the site (the surface geom is offset by the pad radius), and the site sits below
    C = 0 by the soft contact's static penetration r = R f / (k d) (MuJoCo's regularizer R,
    stiffness k and impedance d of the contact row): near rest the residual normal acceleration a
    and speed v add (|a| + b |v|)/(k d) ~ (1e-2 + 1e2 * 1e-5)/2.5e3 < 1e-5 m. (At 1 s the UR5 at
    mu 0.5 is not near rest: its elbow's start-up transient runs from 0.5 to 2 s.)"""
    case = load_case(name).replace(duration_s=SETTLE_TIME_S)
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    for _ in range(case.steps):
        loop.step()
    m, d = arm.model, loop.data
    mujoco.mj_forward(m, d)
    for brace, ids in zip(case.braces, arm.braces, strict=True):
        c = float(brace.surface.value(d.site_xpos[ids.site]))
        (con,) = [d.contact[i] for i in range(d.ncon) if {d.contact[i].geom1, d.contact[i].geom2}
                  == {ids.pad_geom, ids.surface_geom}]
        assert c == pytest.approx(con.dist, abs=1e-12)
        row = con.efc_address
        k, _, imp = d.efc_KBIP[row, :3]
        assert c == pytest.approx(-d.efc_R[row] * d.efc_force[row] / (k * imp), abs=1e-5)
        assert -1e-3 < c < 0.0  # pressed in, by far less than the 5 mm pad


def test_a_model_of_another_case_is_refused():
    case = paper_case().replace(duration_s=0.01)
    for other in (case.replace(load_kg=0.5), case.replace(timestep_s=0.0005), case.replace(braced=False),
                  case.replace_brace(0, friction=0.2), case.replace(pad_radius_m=0.01),
                  case.replace(reducer_friction_side="joint")):
        with pytest.raises(ModelError, match="was not built for case"):
            simulate(case, arm=build_model(other))


def test_gains_targets_and_duration_share_one_model():
    case = paper_case()
    same = (case.replace(duration_s=2.0), case.replace_trajectory(kp_N_per_m=100.0, center_m=(0.0, 0.8, 0.5)),
            case.replace_brace(0, force_N=10.0, target_m=(0.0, 0.5, 0.0), kp_N_per_m=10.0))
    assert {model_key(c) for c in same} == {model_key(case)}
    simulate(case.replace(duration_s=0.01), arm=build_model(same[0]))


@pytest.mark.parametrize("scene", sorted(p.name for p in mjcf_dir().glob("*.xml")))
def test_every_scene_steps_without_warnings(scene):
    m = mujoco.MjModel.from_xml_path(str(mjcf_dir() / scene))
    d = mujoco.MjData(m)
    if m.nkey:
        mujoco.mj_resetDataKeyframe(m, d, 0)
    rng = np.random.default_rng(0)
    with captured_warnings() as messages:
        for _ in range(2000):
            d.ctrl[:] = rng.uniform(-5.0, 5.0, m.nu)  # [V]
            mujoco.mj_step(m, d)
    assert messages == [] and not d.warning.number.any()
    assert np.isfinite(d.qpos).all()


@pytest.mark.parametrize("case", [*sorted(shipped_cases()), "user-arm"])
def test_every_case_steps_without_warnings(case):
    """One simulated second of each case's closed loop, braced and free."""
    base = user_case() if case == "user-arm" else load_case(case).replace(duration_s=1.0)
    for c in (base, base.replace(braced=False)):
        loop = ClosedLoop(build_model(c), c)
        with captured_warnings() as messages:
            for _ in range(c.steps):
                loop.step()
        loop.check(messages)
        assert messages == [] and np.isfinite(loop.data.qpos).all()


def test_user_mjcf_gets_exactly_its_dcmotors():
    """The file's five position servos are replaced by five dcmotors of Table 1, without the
    servos' ctrlrange (from the file's <default>) or any force limit; the file's own option
    (2 ms, Euler) gives way to the case's; its joint damping stays the user's."""
    case = user_case()
    arm = build_model(case)
    m = arm.model
    assert m.nu == 5
    assert [m.actuator(i).name for i in range(m.nu)] == [f"motor_{j}" for j in USER_JOINTS]
    assert (m.actuator_dyntype == mujoco.mjtDyn.mjDYN_DCMOTOR).all()
    assert [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)] == list(USER_JOINTS)
    assert not m.actuator_ctrllimited.any() and not m.actuator_forcelimited.any()
    assert m.opt.timestep == case.timestep_s and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    d = _forward(arm, np.zeros(5), np.ones(5))
    np.testing.assert_allclose(d.qfrc_passive, -(USER_DAMPING_NMS + GEAR**2 * D_REDUCER_NMS), rtol=1e-13)


def test_every_build_of_a_case_is_the_same_model():
    """Building a case is deterministic: 20 builds of the user's arm, with other specs made and
    freed in between (a stale Python id once decided which geoms were the arm's), hash alike."""
    case = user_case()
    keys = set()
    for _ in range(20):
        keys.add(model_key(case))
        load_spec(mjcf_dir() / "arm.xml")
    assert len(keys) == 1


def test_user_mjcf_floor_never_collides():
    """The user's floor (z = -0.3 m, contype 1) is scenery: the free arm falls through it, and
    the braced arm touches only its table."""
    free = user_case(braced=False, duration_s=1.5)
    arm = build_model(free)
    m = arm.model
    d = initial_data(free, arm)
    floor = m.geom("floor").id
    lowest = np.inf
    for _ in range(free.steps):  # no voltage: the arm falls under gravity
        mujoco.mj_step(m, d)
        assert d.ncon == 0
        lowest = min(lowest, d.site_xpos[arm.hand_site, 2])
    assert lowest < m.geom_pos[floor, 2]
    braced = user_case()
    loop = ClosedLoop(build_model(braced), braced)
    pad, table = loop.arm.braces[0].pad_geom, loop.arm.braces[0].surface_geom
    for _ in range(braced.steps):
        loop.step()
        assert all({c.geom1, c.geom2} == {pad, table} for c in loop.data.contact[: loop.data.ncon])


def test_missing_file_and_unknown_names():
    with pytest.raises(ModelError, match="MJCF file not found"):
        load_spec(Path("/nonexistent/scene.xml"))
    with pytest.raises(ModelError, match=r"no site or body named 'palm'"):
        build_model(paper_case().replace(hand="palm"))
    with pytest.raises(ModelError, match=r"joints: no joint named 'joint9'.*valid names: \['joint1'"):
        build_model(paper_case().replace(joints=("joint1", "joint2", "joint3", "joint9")))
    with pytest.raises(ModelError, match=r"dof order .*\['joint1', 'joint2', 'joint3', 'joint4'\]; got \['joint2', "):
        build_model(paper_case().replace(joints=("joint2", "joint1", "joint3", "joint4")))
    with pytest.raises(ModelError, match="the model has 4 dofs but the case actuates 3"):
        build_model(dataclasses.replace(paper_case(), joints=("joint1", "joint2", "joint3"), q0_rad=None,
                                        unlisted_joints="error"))


def test_mjcf_dir_has_the_shipped_files():
    assert {"arm.xml", "scene.xml", "six_link.xml", "six_link_scene.xml"} <= {p.name for p in mjcf_dir().iterdir()}


#: A chain with a listed hinge and, below it, bodies with an unlisted hinge (with ref), slide
#: (with ref), ball (in a rotated <frame>) and a loose free body, posed by a keyframe away from qpos0.
LOCK_MJCF = """
<mujoco>
  <worldbody>
    <body name="a"><joint name="ja" axis="1 0 0"/><geom size="0.05" mass="1"/>
      <body name="b" pos="0 0.4 0" quat="0.9 0.1 0.3 0.2">
        <joint name="hb" axis="0 1 1" pos="0.1 0 0.05" ref="0.2"/>
        <joint name="sb" type="slide" axis="1 0 1" ref="0.05"/><geom size="0.05" mass="1"/>
        <site name="tip" pos="0.2 0.1 0"/>
        <frame pos="0.05 0.02 0" euler="10 20 30">
          <body name="c" pos="0.3 0 0" quat="0.8 0 0.6 0"><joint name="bc" type="ball" pos="0 0.05 0"/>
            <geom size="0.05" mass="1"/><site name="tip_c" pos="0.1 0 0.1"/></body>
        </frame>
      </body>
    </body>
    <body name="loose" pos="1 0 0"><freejoint name="fl"/><geom size="0.05" mass="1"/></body>
  </worldbody>
  <keyframe><key name="k" qpos="0.3  0.9 0.12  0.8 0.2 -0.4 0.4  1.2 0.3 0.4 0.7 0.1 0.7 0.1"/></keyframe>
</mujoco>
"""


def test_unlisted_joints_are_locked_where_the_keyframe_puts_them(tmp_path):
    """Every body's world pose with the unlisted hinge, slide, ball and free joint locked
    equals MuJoCo's kinematics of the unedited file at its keyframe (the listed joint at its
    keyframe value too); the locked model's keyframe keeps only the listed coordinate."""
    path = tmp_path / "lock.xml"
    path.write_text(LOCK_MJCF)
    case = Case(name="lock", mjcf=str(path), hand="tip_c", joints=("ja",), duration_s=1.0, trajectory=Trajectory())
    arm = build_model(case)
    m = arm.model
    assert (m.nq, m.nv, m.njnt) == (1, 1, 1)
    np.testing.assert_array_equal(m.key_qpos, [[0.3]])
    full = mujoco.MjModel.from_xml_path(str(path))
    df, d = mujoco.MjData(full), mujoco.MjData(m)
    df.qpos[:] = full.key_qpos[0]
    d.qpos[:] = m.key_qpos[0]
    mujoco.mj_kinematics(full, df)
    mujoco.mj_kinematics(m, d)
    for body in ("a", "b", "c", "loose"):
        np.testing.assert_allclose(d.xpos[m.body(body).id], df.xpos[full.body(body).id], rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.xquat[m.body(body).id], df.xquat[full.body(body).id], rtol=0, atol=1e-12)
    for site in ("tip", "tip_c"):
        np.testing.assert_allclose(d.site_xpos[m.site(site).id], df.site_xpos[full.site(site).id], rtol=0, atol=1e-12)


def test_a_locked_joint_after_a_listed_one_in_its_body_is_refused(tmp_path):
    path = tmp_path / "lock.xml"
    path.write_text(LOCK_MJCF)
    case = Case(name="lock", mjcf=str(path), hand="tip", joints=("ja", "hb"), duration_s=1.0, trajectory=Trajectory())
    with pytest.raises(ModelError, match="locked joint 'sb' of body 'b' follows a listed joint"):
        build_model(case)


def test_brace_at_a_point_of_a_link_is_that_point():
    """A brace given as body + offset_m: its site is the body's origin plus the body's rotation
    times the offset (NumPy), at every posture."""
    offset = (0.1, 0.02, -0.03)
    case = user_case(braces=(dataclasses.replace(user_case().braces[0], site="pt", body="fore_link", offset_m=offset),))
    arm = build_model(case)
    body = arm.model.body("fore_link").id
    rng = np.random.default_rng(16)
    for _ in range(5):
        d = _forward(arm, rng.uniform(-1, 1, arm.model.nq))
        expected = d.xpos[body] + d.xmat[body].reshape(3, 3) @ np.asarray(offset)
        np.testing.assert_allclose(d.site_xpos[arm.braces[0].site], expected, rtol=0, atol=1e-15)


def test_brace_body_errors_are_one_line():
    brace = user_case().braces[0]
    with pytest.raises(ModelError, match=r"body: no body named 'nope' in the MJCF; bodies: \["):
        build_model(user_case(braces=(dataclasses.replace(brace, site="pt", body="nope", offset_m=(0, 0, 0)),)))
    with pytest.raises(ModelError, match="already has a site named 'knuckle'"):
        build_model(user_case(braces=(dataclasses.replace(brace, body="fore_link", offset_m=(0, 0, 0)),)))


@pytest.mark.parametrize(("changes", "message"), [
    ({"site": "knuckle", "body": "fore_link"}, "needs exactly one of 'site'.*got both"),
    ({}, "needs exactly one of 'site'.*got neither"),
    ({"body": "fore_link"}, "body 'fore_link' needs offset_m"),
    ({"site": "knuckle", "offset_m": [0, 0, 0]}, "offset_m needs body"),
])
def test_brace_point_keys_are_checked_in_one_line(changes, message):
    table = {"surface": "plane", "point_m": [0, 0, 0], "normal": [0, 0, 1], "force_N": 20.0, "target_m": [0.6, 0, 0],
             **changes}
    with pytest.raises(CaseError, match=message) as info:
        Brace.from_dict(table, where="[[brace]] #1")
    assert "\n" not in str(info.value)


def test_unlisted_joints_and_joint_dynamics_values_are_checked():
    with pytest.raises(CaseError, match=r"unlisted_joints must be one of \['error', 'lock'\], got 'keep'"):
        user_case(unlisted_joints="keep")
    with pytest.raises(CaseError, match="joint_dynamics must name each joint of joints at most once"):
        user_case(joint_dynamics=(JointDynamics("elbow_j"), JointDynamics("elbow_j")))
    with pytest.raises(CaseError, match=r"joint_dynamics 'fore' frictionloss_Nm must be >= 0, got -1"):
        JointDynamics("fore", frictionloss_Nm=-1.0)


def test_joint_dynamics_set_the_compiled_joint():
    case = user_case(joint_dynamics=(JointDynamics("fore", frictionloss_Nm=1.5, damping_Nms_per_rad=0.25,
                                                   armature_kgm2=0.3),))
    m = build_model(case).model
    dof = m.jnt_dofadr[m.joint("fore").id]
    assert m.dof_frictionloss[dof] == 1.5 and m.dof_damping[dof] == 0.25
    assert m.dof_armature[dof] == 0.3   # the joint's own; the dcmotor keeps its rotor inertia (actuator_armature)
    round_trip = Case.from_dict(case.to_dict())
    assert round_trip.joint_dynamics == case.joint_dynamics


URDF = """<robot name="r">
  <link name="base"/>
  <link name="arm">
    <inertial><mass value="1"/><origin xyz="0.2 0 0"/>
      <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://mypkg/meshes/arm.dae"/></geometry></visual>
    <visual><geometry><mesh filename="package://mypkg/meshes/arm.stl"/></geometry></visual>
    <collision><geometry><box size="0.4 0.05 0.05"/></geometry></collision>
  </link>
  <link name="tool"/>
  <joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <joint name="tool_fixed" type="fixed"><parent link="arm"/><child link="tool"/><origin xyz="0.4 0 0"/></joint>
</robot>
"""


def _tetrahedron_stl(path: Path) -> None:
    """A binary STL of one tetrahedron (MuJoCo reads binary STL)."""
    import struct

    v = [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.1)]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    data = b"\0" * 80 + struct.pack("<I", len(faces))
    for f in faces:
        data += struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *v[i]) for i in f) + b"\0\0"
    path.write_bytes(data)


def test_urdf_meshes_by_package_path_and_fixed_links_kept(tmp_path):
    """A ROS package's URDF: the package:// STL visual found above the file and kept with the
    collision box (the arm's collisions are off, yet both are drawn), the COLLADA visual dropped
    (never read: no such file), the link behind a fixed joint a body of its own (the hand),
    0.4 m out along the arm."""
    package = tmp_path / "mypkg"
    (package / "meshes").mkdir(parents=True)
    (package / "urdf").mkdir()
    _tetrahedron_stl(package / "meshes" / "arm.stl")
    path = package / "urdf" / "r.urdf"
    path.write_text(URDF)
    case = Case(name="urdf", mjcf=str(path), hand="tool", joints=("j",), duration_s=1.0, trajectory=Trajectory())
    arm = build_model(case)
    assert (arm.model.nmesh, arm.model.ngeom, arm.model.nv) == (1, 2, 1)
    d = _forward(arm, [0.5])
    np.testing.assert_allclose(d.site_xpos[arm.hand_site], [0.4 * math.cos(0.5), 0.4 * math.sin(0.5), 0.0],
                               rtol=0, atol=1e-15)
    path.write_text(URDF.replace("package://mypkg", "package://otherpkg"))
    with pytest.raises(ModelError, match=r"mesh 'package://otherpkg/meshes/arm.stl': no folder named 'otherpkg'"):
        build_model(case)
