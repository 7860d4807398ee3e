"""The hand-written arm models, checked with MuJoCo alone (no bracemj code).

Models: ``mjcf/six_link.xml`` (+ ``mjcf/six_link_scene.xml``), a 6-link arm in the y-z plane
with dcmotors, and ``tests/data/user_arm.xml``, a user's 5-link arm in the x-z plane with
position servos. Each is checked against the numbers stated in its header: joints, link
lengths, masses and inertias, and the composite inertia at q = 0 in closed form,
M_ij = sum_{k >= max(i, j)} [I_k + m_k (c_k - s_i)(c_k - s_j)] + delta_ij k^2 I_m,
with s_i the position of joint i and c_k the centre of link k along the straight arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MJCF = ROOT / "mjcf"
DATA = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True)
class Arm:
    """What a model file states about its arm."""

    path: Path
    joints: tuple[str, ...]
    lengths: tuple[float, ...]  # [m]
    masses: tuple[float, ...]  # [kg]
    axis: tuple[float, float, float]  # hinge axis (world, all joints)
    along: tuple[float, float, float]  # direction of the links at q = 0
    sites: dict[str, int]  # site name -> number of links from the base to it
    reflected_armature: float  # k^2 I_m per joint from the actuators [kg m^2]


SIX = Arm(
    path=MJCF / "six_link.xml",
    joints=("j1", "j2", "j3", "j4", "j5", "j6"),
    lengths=(0.4, 0.4, 0.4, 0.4, 0.3, 0.3),
    masses=(0.8,) * 6,
    axis=(1.0, 0.0, 0.0),
    along=(0.0, 1.0, 0.0),
    sites={"elbow": 2, "wrist": 4, "hand": 6},
    reflected_armature=3.0**2 * 1.64e-4,  # dcmotor gear 3, rotor 1.64e-4 kg m^2 (arm.xml's motor class)
)
SIX_SCENE = Arm(**{**SIX.__dict__, "path": MJCF / "six_link_scene.xml"})
USER = Arm(
    path=DATA / "user_arm.xml",
    joints=("shoulder", "upper", "elbow_j", "fore", "wrist_j"),
    lengths=(0.35, 0.45, 0.3, 0.4, 0.25),
    masses=(1.2, 0.9, 0.7, 0.6, 0.4),
    axis=(0.0, 1.0, 0.0),
    along=(1.0, 0.0, 0.0),
    sites={"knuckle": 2, "tool": 5},
    reflected_armature=0.0,  # position servos, no armature
)
ARMS = [SIX, SIX_SCENE, USER]
IDS = ["six_link", "six_link_scene", "user_arm"]


def _load(arm: Arm) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(arm.path))


def _full_mass(model: mujoco.MjModel, qpos: np.ndarray | None = None) -> np.ndarray:
    data = mujoco.MjData(model)
    if qpos is not None:
        data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return full


def _rod_inertia(m: float, length: float) -> float:
    return m * length**2 / 12.0


def _closed_form_mass(arm: Arm) -> np.ndarray:
    """Composite inertia of the straight chain of uniform rods about the parallel joint axes."""
    lengths = np.asarray(arm.lengths)
    masses = np.asarray(arm.masses)
    joints_at = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    centres = joints_at + lengths / 2
    n = len(lengths)
    full = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            k = np.arange(max(i, j), n)
            full[i, j] = np.sum(
                _rod_inertia(masses[k], lengths[k])
                + masses[k] * (centres[k] - joints_at[i]) * (centres[k] - joints_at[j])
            )
    return full + arm.reflected_armature * np.eye(n)


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_joints(arm: Arm) -> None:
    model = _load(arm)
    assert model.nq == model.nv == len(arm.joints)
    assert tuple(model.joint(i).name for i in range(model.njnt)) == arm.joints
    assert np.all(model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    # Each joint moves its own link's body, in a chain, about the stated axis.
    assert [model.jnt_bodyid[i] for i in range(model.njnt)] == list(range(1, model.njnt + 1))
    assert list(model.body_parentid[1:]) == list(range(model.njnt))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.xaxis, np.tile(arm.axis, (model.njnt, 1)), atol=1e-12)
    np.testing.assert_allclose(data.xanchor[0], 0.0, atol=1e-12)  # base at the origin


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_link_lengths(arm: Arm) -> None:
    model = _load(arm)
    along = np.asarray(arm.along)
    # Child body offsets: link k+1 starts at the tip of link k.
    for k, length in enumerate(arm.lengths[:-1]):
        np.testing.assert_allclose(model.body_pos[k + 2], length * along, atol=1e-12)
    # Sites sit at the tip of their link (the body frame of the next joint, if any).
    for name, n_links in arm.sites.items():
        site = model.site(name)
        assert site.bodyid[0] == n_links
        np.testing.assert_allclose(site.pos, arm.lengths[n_links - 1] * along, atol=1e-12)
    # At q = 0 the sites lie on the straight arm at the summed lengths.
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for name, n_links in arm.sites.items():
        np.testing.assert_allclose(data.site(name).xpos, sum(arm.lengths[:n_links]) * along, atol=1e-12)


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_inertials_are_uniform_rods(arm: Arm) -> None:
    model = _load(arm)
    along = np.asarray(arm.along)
    axis_index = int(np.argmax(along))
    for k, (m, length) in enumerate(zip(arm.masses, arm.lengths, strict=True)):
        body = k + 1
        assert model.body_mass[body] == pytest.approx(m, rel=1e-12)
        np.testing.assert_allclose(model.body_ipos[body], length / 2 * along, atol=1e-12)
        np.testing.assert_allclose(model.body_iquat[body], [1, 0, 0, 0], atol=1e-12)
        expected = np.full(3, _rod_inertia(m, length))
        expected[axis_index] = 1e-6
        np.testing.assert_allclose(model.body_inertia[body], expected, rtol=1e-10)


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_total_mass(arm: Arm) -> None:
    assert mujoco.mj_getTotalmass(_load(arm)) == pytest.approx(sum(arm.masses), rel=1e-12)


def test_stated_totals() -> None:
    """The totals quoted in the headers."""
    assert sum(SIX.masses) == pytest.approx(4.8)
    assert sum(USER.masses) == pytest.approx(3.8)
    assert sum(SIX.lengths) == pytest.approx(2.2)
    assert sum(USER.lengths) == pytest.approx(1.75)
    # M[0, 0] at q = 0: 8.5546667 kg m^2 of links + 1.476e-3 of reflected rotor inertia; 3.0790833.
    assert _closed_form_mass(SIX)[0, 0] == pytest.approx(8.5561426667, rel=1e-9)
    assert _closed_form_mass(USER)[0, 0] == pytest.approx(3.0790833333, rel=1e-9)


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_composite_inertia_at_zero(arm: Arm) -> None:
    full = _full_mass(_load(arm))
    expected = _closed_form_mass(arm)
    assert full[0, 0] == pytest.approx(expected[0, 0], rel=1e-12)
    np.testing.assert_allclose(full, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_actuator_reflected_armature(arm: Arm) -> None:
    """What the actuators add to M, measured: the model with them minus the model without.

    MuJoCo 4's actuator armature (dcmotor here) is stored in actuator_armature and added as
    gear^2 * armature to the diagonal of M when M is built; dof_armature is left unchanged.
    Likewise actuator damping is reflected as gear^2 * damping in the passive force.
    """
    spec = mujoco.MjSpec.from_file(str(arm.path))
    with_act = spec.compile()
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    without = spec.compile()
    assert with_act.nu == len(arm.joints) and without.nu == 0

    gear = with_act.actuator_gear[:, 0]
    np.testing.assert_array_equal(with_act.actuator_trnid[:, 0], np.arange(with_act.njnt))
    reflected = gear**2 * with_act.actuator_armature
    np.testing.assert_allclose(reflected, arm.reflected_armature, rtol=1e-12)

    rng = np.random.default_rng(0)
    for qpos in (None, rng.uniform(-1.5, 1.5, with_act.nq)):
        diff = _full_mass(with_act, qpos) - _full_mass(without, qpos)
        np.testing.assert_allclose(diff, np.diag(reflected), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(with_act.dof_armature, without.dof_armature)
    np.testing.assert_array_equal(with_act.dof_armature, 0.0)

    # Reflected damping, seen in the passive force at unit joint speed.
    def passive(model: mujoco.MjModel) -> np.ndarray:
        data = mujoco.MjData(model)
        data.qvel[:] = 1.0
        mujoco.mj_forward(model, data)
        return data.qfrc_passive.copy()

    np.testing.assert_allclose(passive(with_act) - passive(without), -(gear**2) * with_act.actuator_damping, atol=1e-12)
    np.testing.assert_array_equal(with_act.dof_damping, without.dof_damping)


def test_six_link_motors_match_arm() -> None:
    """One dcmotor per joint with the constants of arm.xml's motor class."""
    six = _load(SIX)
    ref = mujoco.MjModel.from_xml_path(str(MJCF / "arm.xml"))
    assert six.nu == 6 and six.na == 6  # inductance gives each motor a current state
    assert tuple(six.actuator(i).name for i in range(six.nu)) == tuple(f"motor{i}" for i in range(1, 7))
    for field in (
        "actuator_gear",
        "actuator_armature",
        "actuator_damping",
        "actuator_dyntype",
        "actuator_gaintype",
        "actuator_biastype",
        "actuator_dynprm",
        "actuator_gainprm",
        "actuator_biasprm",
    ):
        values, reference = getattr(six, field), getattr(ref, field)
        np.testing.assert_array_equal(values, np.repeat(reference[:1], 6, axis=0), err_msg=field)
    np.testing.assert_array_equal(six.dof_damping, 2.9)


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_arm_has_no_collision_geoms(arm: Arm) -> None:
    model = _load(arm)
    on_arm = model.geom_bodyid > 0
    assert on_arm.any()
    assert np.all(model.geom_contype[on_arm] == 0) and np.all(model.geom_conaffinity[on_arm] == 0)
    assert np.all(model.geom_type[on_arm] == mujoco.mjtGeom.mjGEOM_CAPSULE)


def test_six_link_is_robot_only() -> None:
    for arm in (SIX, SIX_SCENE):
        model = _load(arm)
        assert np.all(model.geom_bodyid > 0), "no table or other world geom: the simulator adds it"
    assert _load(SIX).nlight == 0


def test_six_link_scene() -> None:
    model = _load(SIX_SCENE)
    assert model.opt.timestep == 0.001
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    np.testing.assert_array_equal(model.opt.gravity, [0, 0, -9.81])
    assert model.nlight >= 1 and model.nkey == 0
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "table") >= 0
    camera = model.camera("side")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    # Camera frames look along their -z axis: the side camera looks along world -x.
    np.testing.assert_allclose(-data.cam(camera.id).xmat.reshape(3, 3)[:, 2], [-1, 0, 0], atol=1e-12)


def test_user_arm_own_options_and_floor() -> None:
    model = _load(USER)
    assert model.opt.timestep == 0.002
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert all(model.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE)  # <position> servos
    floor = model.geom("floor")
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE and floor.bodyid[0] == 0
    np.testing.assert_allclose(floor.pos, [0, 0, -0.3])


@pytest.mark.parametrize("arm", ARMS, ids=IDS)
def test_steps_without_warnings(arm: Arm) -> None:
    model = _load(arm)
    data = mujoco.MjData(model)
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert data.ncon == 0  # nothing on the arm collides (the user arm swings through its floor)
