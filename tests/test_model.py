"""The MJCF carries the paper's parameters, and every scene steps without MuJoCo warnings."""

import mujoco
import numpy as np
import pytest

from bracemj import ModelError, Scenario
from bracemj.mjcompat import captured_warnings, dcmotor_constants, full_mass_matrix
from bracemj.model import MOTORS, build_model, initial_data, load_spec, mjcf_dir

# Paper, Sec. 4
MASS_KG, LENGTH_M = 1.0, 0.5
D_JOINT = 2.9
K_MOTOR, R_OHM, L_H, I_ROTOR, GEAR, D_REDUCER = 0.2, 0.6, 0.1, 1.64e-4, 3.0, 0.1


def test_paper_parameters():
    arm = build_model(Scenario())
    m = arm.model
    for j in range(1, 5):
        body = m.body(f"link{j}")
        assert body.mass[0] == MASS_KG
        # uniform slender rod about its centre, axis x: m l^2 / 12
        assert body.inertia[0] == pytest.approx(MASS_KG * LENGTH_M**2 / 12, rel=1e-9)
        assert body.ipos[1] == pytest.approx(LENGTH_M / 2)
        assert m.joint(f"joint{j}").damping[0] == D_JOINT
    for name in MOTORS:
        c = dcmotor_constants(m, m.actuator(name).id)
        assert c == pytest.approx(
            {"resistance_ohm": R_OHM, "motorconst_Nm_per_A": K_MOTOR, "inductance_H": L_H,
             "gear": GEAR, "armature_kgm2": I_ROTOR, "damping_Nms": D_REDUCER},
            rel=1e-12,
        )
    np.testing.assert_allclose(arm.voltage_gain_V_per_Nm, R_OHM / (GEAR * K_MOTOR))


def _mass_matrix(spec: mujoco.MjSpec, q) -> np.ndarray:
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    return full_mass_matrix(m, d, np.zeros((m.nv, m.nv)))


def test_reflected_rotor_inertia_in_mass_matrix():
    q = Scenario().initial_q()
    with_rotor = _mass_matrix(load_spec(), q)
    spec = load_spec()
    for name in MOTORS:
        spec.actuator(name).armature = 0.0
    without = _mass_matrix(spec, q)
    # M = M_links + k^2 I_m on the diagonal, exactly (up to round-off of ~1 kg m^2 entries).
    np.testing.assert_allclose(with_rotor - without, np.eye(4) * GEAR**2 * I_ROTOR, atol=1e-14)


def test_reducer_friction_side():
    q = Scenario().initial_q()
    for side, expected in (("rotor", D_JOINT + GEAR**2 * D_REDUCER), ("joint", D_JOINT + D_REDUCER)):
        s = Scenario(reducer_friction_side=side)
        arm = build_model(s)
        d = initial_data(arm, s)
        d.qvel[:] = 1.0
        d.qpos[:] = q
        mujoco.mj_forward(arm.model, d)
        np.testing.assert_allclose(d.qfrc_passive, -expected, rtol=1e-12)


def test_hand_load_is_a_point_mass_at_the_hand():
    arm = build_model(Scenario(load_kg=0.6))
    m = arm.model
    load = m.body("hand_load")
    assert load.mass[0] == 0.6 and np.all(load.inertia == 0.0)
    np.testing.assert_allclose(load.pos, m.site_pos[arm.hand_site])
    np.testing.assert_allclose(load.ipos, 0.0)  # the mass sits at the hand, not offset from it
    d = initial_data(arm, Scenario(load_kg=0.6))
    np.testing.assert_allclose(d.xipos[load.id], d.site_xpos[arm.hand_site], atol=1e-12)
    assert m.body_subtreemass[m.body("link1").id] == pytest.approx(4.6)


def test_table_and_friction():
    free = build_model(Scenario(braced=False))
    assert free.table_geom == -1
    smooth = build_model(Scenario(table_friction=0.0))
    assert smooth.model.geom_condim[smooth.table_geom] == 1
    rough = build_model(Scenario(table_friction=0.7))
    assert rough.model.geom_friction[rough.table_geom, 0] == 0.7
    assert rough.model.geom_friction[rough.pad_geom, 0] == 0.0  # so the table's mu governs


def test_only_the_elbow_pad_collides():
    m = build_model(Scenario()).model
    colliding = [m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    assert sorted(colliding) == ["elbow_pad", "table"]


@pytest.mark.parametrize("scene", ["scene.xml", "arm.xml"])
def test_every_scene_steps_without_warnings(scene):
    m = mujoco.MjModel.from_xml_path(str(mjcf_dir() / scene))
    d = mujoco.MjData(m)
    if m.nkey:
        mujoco.mj_resetDataKeyframe(m, d, 0)
    rng = np.random.default_rng(0)
    with captured_warnings() as messages:
        for _ in range(2000):
            d.ctrl[:] = rng.uniform(-5.0, 5.0, m.nu)  # volts
            mujoco.mj_step(m, d)
    assert messages == [] and not d.warning.number.any()
    assert np.isfinite(d.qpos).all()


def test_missing_file_and_unknown_names():
    with pytest.raises(ModelError, match="not found"):
        load_spec("/nonexistent/scene.xml")
    spec = load_spec()
    spec.delete(spec.site("hand"))
    with pytest.raises(ModelError, match=r"no site named 'hand'.*valid names: \['elbow'\]"):
        from bracemj.model import apply_scenario

        apply_scenario(spec, Scenario())


def test_mjcf_dir_has_both_files():
    assert (mjcf_dir() / "arm.xml").is_file() and (mjcf_dir() / "scene.xml").is_file()
