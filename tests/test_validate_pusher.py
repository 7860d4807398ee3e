"""`bracemj validate` on a 3-D arm: MuJoCo's sliding friction direction, the Eq. 1
identity at the contact point, and Pinocchio built from MuJoCo's compiled tree.

Independent computations: a sphere sliding on a plane, whose friction direction follows from
Newton's law and MuJoCo's documented soft elliptic cone in closed form; MuJoCo's own dynamics
against Pinocchio on a small tree with the joint features the pusher does not have (two hinges
with different anchors in one body, a slide, rotated frames, a welded body); and Pinocchio's
MJCF parser on a copy of the pusher's file whose geoms collide, to confirm why it misreads the
original.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bracemj.core import compat
from bracemj.core.case import load_case
from bracemj.validate import dynamics, eq1
from bracemj.validate.common import RUNS
from bracemj.validate.mujoco_contact import soft_friction_direction
from bracemj.validate.pinocchio_arm import pinocchio_available
from bracemj.validate.trace import record

#: Sliding sphere: mass [kg], speed along x [m/s], push along y [N], friction [-].
SPHERE_KG, SPEED_M_PER_S, PUSH_N, MU = 1.0, 1.0, 0.5, 0.5

#: The sphere model: slide joints x, y, z (M = m I, no coupling), elliptic cone, default
#: solimp (d_max 0.95); the solver runs to round-off.
SPHERE_XML = """
<mujoco>
  <option cone="elliptic" tolerance="1e-15" iterations="100"/>
  <worldbody>
    <geom type="plane" size="1 1 0.1" friction="{mu} 0 0" condim="3" solref="{tc} 1"/>
    <body pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom type="sphere" size="0.1" mass="{m}" friction="{mu} 0 0" condim="3" solref="{tc} 1"/>
    </body>
  </worldbody>
</mujoco>
"""

#: Penetration of the sphere into the plane [m] (inside solimp's 1 mm width).
PENETRATION_M = 2e-4


def _sliding_sphere(timeconst_s: float) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_string(SPHERE_XML.format(mu=MU, tc=timeconst_s, m=SPHERE_KG))
    d = mujoco.MjData(m)
    d.qpos[2] = -PENETRATION_M
    d.qvel[0] = SPEED_M_PER_S
    d.qfrc_applied[1] = PUSH_N
    mujoco.mj_forward(m, d)
    assert d.ncon == 1 and d.contact[0].dim == 3
    return m, d


def _friction(m: mujoco.MjModel, d: mujoco.MjData) -> tuple[np.ndarray, float]:
    """World tangential friction force on the sphere [N] and the normal force [N]."""
    f = np.zeros(6)
    mujoco.mj_contactForce(m, d, 0, f)
    frame = np.array(d.contact[0].frame).reshape(3, 3)
    sign = 1.0 if d.contact[0].geom2 == 1 else -1.0  # the frame's force acts on geom2
    return sign * (frame[1:].T @ f[1:3]), float(f[0])


@pytest.mark.parametrize("timeconst_s", [0.02, 0.005])
def test_sliding_friction_direction_from_newton_and_the_soft_cone(timeconst_s):
    # Closed form: on the cone f_t = -mu f_n u with u ~ a_t + b v_t, b = 2/(d_max t_c), and
    # Newton's law for the sliding sphere a_t = (push + f_t)/m. With theta the angle of u from
    # the slip x: tan(theta) = (P/m - mu f_n sin(theta)/m) / (b v - mu f_n cos(theta)/m).
    m, d = _sliding_sphere(timeconst_s)
    ft, fn = _friction(m, d)
    assert np.linalg.norm(ft) == pytest.approx(MU * fn, rel=1e-12)  # on the cone
    b = 2.0 / (0.95 * timeconst_s)
    theta = 0.0
    for _ in range(60):  # a contraction: |d/dtheta| ~ mu g / (b v) < 0.5
        theta = math.atan2(PUSH_N / SPHERE_KG - MU * fn * math.sin(theta) / SPHERE_KG,
                           b * SPEED_M_PER_S - MU * fn * math.cos(theta) / SPHERE_KG)
    measured = math.atan2(-ft[1], -ft[0])
    assert measured == pytest.approx(theta, rel=1e-9)
    assert theta > 1e3 * eq1.DIRECTION_TOL  # far from Coulomb's direction (-x): a real effect
    # The recorder's formula, fed MuJoCo's raw velocity and J qacc at the contact point.
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, None, d.contact[0].pos, 1)
    u = soft_friction_direction(m, d.contact[0], np.array([0.0, 0.0, 1.0]), jacp @ d.qvel, jacp @ d.qacc)
    assert np.linalg.norm(ft / np.linalg.norm(ft) + u) <= eq1.DIRECTION_TOL


def test_stiffer_contact_tends_to_coulomb():
    # theta ~ (P/m) / (b v): first order in t_c, so quartering t_c (b v >> mu g) cuts it ~4x.
    angles = []
    for tc in (0.02, 0.005):
        m, d = _sliding_sphere(tc)
        ft, _ = _friction(m, d)
        angles.append(math.atan2(-ft[1], -ft[0]))
    assert angles[1] < angles[0] / 3.0


@pytest.fixture(scope="module")
def pusher_sliding():
    pytest.importorskip("gymnasium")
    case = eq1.regime_cases(load_case("pusher"), quick=True)["sliding"]
    return record(case, slide=eq1.SLIDE)


def test_pusher_contact_point_identity_with_the_soft_cone_direction(pusher_sliding):
    checks = {c.name: c for c in eq1.sliding(pusher_sliding, settle_s=RUNS[True]["slide_settle_s"])[0]}
    site = "r_elbow_flex_link"
    assert checks["eq1.sliding.steady_fraction"].value > 0.0
    assert checks[f"eq1.sliding.{site}.friction_direction_law"].passed
    assert checks["eq1.sliding.contact_point_jt.identity_N"].passed
    assert checks["eq1.sliding.identity_N"].passed
    # Coulomb's direction (the slip) does not close the books on a 3-D arm whose slip turns: the
    # direction part is a physical effect, far above round-off, and is all that is missing.
    direction = checks["eq1.sliding.contact_point_jt.direction_N"].value
    assert direction > 1e3 * eq1.IDENTITY_TOL_N
    assert checks["eq1.sliding.contact_point_jt.coulomb_identity_N"].value == pytest.approx(
        direction, abs=eq1.IDENTITY_TOL_N)
    assert checks[f"eq1.sliding.{site}.friction_slip_angle_max_rad"].value > 1e3 * eq1.DIRECTION_TOL
    assert checks[f"eq1.sliding.contact_point_jt.{site}.max_fraction"].passed
    # The elbow site lies on the axes of upper-arm roll and elbow flex, so the site's own friction
    # term is nearly nil beside the 0.06 m pad's lever arm: the paper's term need not help, and
    # its comparison with K = 0 is a reported figure, not a check.
    assert checks["eq1.sliding.lever_arm_ratio"].value > 1.0 / eq1.LEVER_PREMISE_RATIO
    assert checks["eq1.sliding.k_over_k0_rms"].tolerance is None


#: A tree with what the pusher lacks: a body with two hinges at different anchors, a slide, a
#: rotated body frame, a rotated inertia frame, a rotated site, a welded child, armature.
TREE_XML = """
<mujoco>
  <worldbody>
    <body name="a" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 -0.2">
      <joint name="h1" type="hinge" axis="0 0 1" pos="0.05 0 0" armature="0.01"/>
      <joint name="h2" type="hinge" axis="1 1 0" pos="0 -0.1 0.02"/>
      <inertial pos="0.1 0.02 -0.03" quat="0.7 0.2 -0.5 0.1" mass="1.3" diaginertia="0.02 0.03 0.04"/>
      <body name="b" pos="0.3 0 0" quat="0.5 0.5 0.5 0.5">
        <joint name="s" type="slide" axis="0.3 -0.2 1"/>
        <geom type="capsule" fromto="0 0 0 0.2 0.1 0" size="0.03" density="900"/>
        <body name="c" pos="0 0.2 0.1" quat="0.8 0 0.6 0">
          <geom type="box" size="0.05 0.02 0.01" pos="0.02 0 0" density="2000"/>
          <site name="tip" pos="0.1 0.05 -0.02" quat="0.6 0.8 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_compiled_tree_reproduces_mujoco_dynamics():
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    import pinocchio as pin

    from bracemj.validate.pinocchio_tree import model_from_compiled

    m = mujoco.MjModel.from_xml_string(TREE_XML)
    d = mujoco.MjData(m)
    model, frames = model_from_compiled(pin, m, ("tip",))
    data = model.createData()
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, v = rng.uniform(-np.pi, np.pi, m.nq), rng.normal(0.0, 1.0, m.nv)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        mass = compat.full_mass_matrix(m, d, np.zeros((m.nv, m.nv)))
        pm = pin.crba(model, data, q)
        pm = np.triu(pm) + np.triu(pm, 1).T
        assert np.max(np.abs(pm - mass)) <= dynamics.PIN_TOL
        assert np.max(np.abs(pin.nonLinearEffects(model, data, q, v) - d.qfrc_bias)) <= dynamics.PIN_TOL
        pin.computeJointJacobians(model, data, q)
        pin.forwardKinematics(model, data, q, v, np.zeros(m.nv))
        pin.updateFramePlacements(model, data)
        assert np.max(np.abs(data.oMf[frames["tip"]].translation - d.site_xpos[site])) <= dynamics.PIN_TOL
        assert np.max(np.abs(data.oMf[frames["tip"]].rotation - d.site_xmat[site].reshape(3, 3))) <= dynamics.PIN_TOL
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, site)
        jac = pin.getFrameJacobian(model, data, frames["tip"], pin.LOCAL_WORLD_ALIGNED)
        assert np.max(np.abs(jac[:3] - jacp)) <= dynamics.PIN_TOL
        assert np.max(np.abs(jac[3:] - jacr)) <= dynamics.PIN_TOL


@pytest.fixture(scope="module")
def pusher_dynamics():
    pytest.importorskip("gymnasium")
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    return dynamics.run(load_case("pusher"), quick=True, traces={})


@pytest.mark.parametrize("prefix", ["dynamics.pin_tree.", "dynamics.pin."])
def test_pusher_dynamics_against_pinocchio(pusher_dynamics, prefix):
    # Both routes: MuJoCo's compiled tree (algorithms) and the file through Pinocchio's parser,
    # which reads the pusher only from a copy whose geoms collide (inertias as well).
    rows = [c for c in pusher_dynamics.checks if c.name.startswith(prefix) and "kkt" not in c.name]
    assert len(rows) == 2 * len(dynamics.QUANTITIES)  # loads 0 and 0.5 kg
    assert all(c.passed for c in rows), [(c.name, c.value) for c in rows]
    assert any("copy with every geom's contype" in p for p in pusher_dynamics.explanation)


def test_pinocchio_parser_misses_the_pushers_non_colliding_geoms(tmp_path):
    # The diagnosis the report gives: made collidable, the same file parses to MuJoCo's mass.
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    pytest.importorskip("gymnasium")
    import pinocchio as pin

    source = load_case("pusher").mjcf_path()
    text = source.read_text()
    default = 'contype="0" conaffinity="0"/>'
    assert text.count(default) >= 1
    copy = Path(tmp_path) / source.name
    copy.write_text(text.replace(default, 'contype="1" conaffinity="1"/>', 1))
    m = mujoco.MjModel.from_xml_path(str(source))
    loose = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in load_case("pusher").remove_bodies}
    arm_mass = sum(m.body_mass[b] for b in range(1, m.nbody) if b not in loose)
    original = sum(i.mass for i in pin.buildModelFromMJCF(str(source)).inertias)
    collidable = sum(i.mass for i in pin.buildModelFromMJCF(str(copy)).inertias)
    assert original < 0.02 * arm_mass
    assert collidable == pytest.approx(arm_mass, abs=1e-9)


def test_unparsable_file_keeps_the_compiled_tree_rows(monkeypatch):
    # Where Pinocchio's parser cannot read a file, its rows are absent with the reason and the
    # compiled-tree rows (and the KKT check on them) still decide.
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    from bracemj.core.case import paper_case
    from bracemj.validate import pinocchio_arm

    def refuse(self, case, folder, *, collidable):
        raise pinocchio_arm.PinocchioUnusable("Pinocchio cannot parse it (test)")

    monkeypatch.setattr(pinocchio_arm.PinocchioArm, "_read", refuse)
    traces = {"frictionless": record(eq1.regime_cases(paper_case(), quick=True)["frictionless"])}
    section = dynamics.run(paper_case(), quick=True, traces=traces)
    names = [c.name for c in section.checks]
    assert not [n for n in names if n.startswith("dynamics.pin.")]
    assert "dynamics.pin_tree.kkt_vs_eq1_N" in names
    assert all(c.passed for c in section.checks if c.name.startswith("dynamics.pin_tree."))
    assert any(p.startswith("No dynamics.pin.* rows: Pinocchio cannot parse it (test)") for p in section.explanation)
    assert section.skipped is None
