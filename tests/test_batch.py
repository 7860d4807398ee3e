"""The batched engine against MuJoCo's own Jacobians and solver, and against the single run."""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest

from bracemj.core.case import (
    CONTROLLERS,
    PAPER_MOTOR,
    Brace,
    Case,
    JointDynamics,
    Motor,
    Posture,
    Trajectory,
    paper_case,
)
from bracemj.core.files import mjcf_dir
from bracemj.core.model import build_model, model_key
from bracemj.core.plant import Corrections
from bracemj.core.sensors import Sensors
from bracemj.core.surfaces import Plane
from bracemj.engine.batch import (
    RANK_LOST_CAUSE,
    BatchEngine,
    ModelCache,
    cache_key,
    dof_chains,
    run_batch,
    site_jacobians,
    tree_roots,
)
from bracemj.engine.simulate import simulate
from bracemj.engine.state import mass_ld_kernel_solver
from bracemj.errors import CaseError, ContactLostWarning, ControllabilityLost, ModelError, SimulationDiverged
from bracemj.law.build import trajectory_reachable

#: Double-precision unit roundoff.
EPS = np.finfo(float).eps
#: Bound on every site's distance from its tree's centre of mass in the arms below [m] (the
#: longest arm, six_link.xml, reaches 2.2 m); the scale of positions and Jacobians.
REACH_M = 2.5
#: Joint speeds of the random states are drawn from [-QDOT_MAX, QDOT_MAX] [rad/s or m/s].
QDOT_MAX = 2.0
DATA = Path(__file__).resolve().parent / "data"
TABLE = Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))

#: A 3-D arm with non-parallel hinge axes, two joints on one body, a slide joint, a body
#: without joints in the chain, a second tree and a site on the world body.
ARM_3D = """
<mujoco model="arm3d">
  <worldbody>
    <site name="world_site" pos="0.1 0.2 0.3"/>
    <body name="base" pos="0.1 -0.2 0.05" quat="0.9 0.1 0.3 0.2">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" mass="1.2"/>
      <body name="upper" pos="0 0 0.3" euler="0.3 0.2 0.1">
        <joint name="pitch" type="hinge" axis="0 1 0" pos="0 0 0.02"/>
        <joint name="roll" type="hinge" axis="1 0.5 0.2"/>
        <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.025" mass="0.9"/>
        <body name="bracket" pos="0.4 0 0" euler="0 0.4 0">
          <geom type="box" size="0.02 0.02 0.02" mass="0.1"/>
          <site name="bracket_site" pos="0.01 0.02 -0.03"/>
          <body name="fore" pos="0.05 0 0">
            <joint name="extend" type="slide" axis="1 0 0"/>
            <joint name="twist" type="hinge" axis="0.2 0.3 1"/>
            <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.5"/>
            <site name="tool" pos="0.3 0.05 0.01"/>
          </body>
        </body>
      </body>
    </body>
    <body name="second" pos="-0.5 0.3 0">
      <joint name="other" type="hinge" axis="0.3 -1 0.2"/>
      <geom type="capsule" fromto="0 0 0 0 0.3 0.2" size="0.02" mass="0.4"/>
      <site name="other_tip" pos="0 0.3 0.2"/>
    </body>
  </worldbody>
</mujoco>
"""


def _arm_model(name: str) -> mujoco.MjModel:
    if name == "paper":
        return build_model(paper_case().replace(load_kg=0.4)).model   # with the hand load's joint-less body
    if name == "six_link":
        return mujoco.MjModel.from_xml_path(str(mjcf_dir() / "six_link.xml"))
    if name == "user_arm":
        return mujoco.MjModel.from_xml_path(str(DATA / "user_arm.xml"))
    return mujoco.MjModel.from_xml_string(ARM_3D)


def _random_states(model: mujoco.MjModel, count: int, seed: int) -> list[mujoco.MjData]:
    """MjData at random postures and velocities, forwarded (positions, velocities, M)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        d = mujoco.MjData(model)
        d.qpos[:] = rng.uniform(-np.pi, np.pi, model.nq)
        d.qvel[:] = rng.uniform(-QDOT_MAX, QDOT_MAX, model.nv)
        mujoco.mj_forward(model, d)
        out.append(d)
    return out


def _stacked(datas: list[mujoco.MjData], name: str) -> np.ndarray:
    return np.stack([getattr(d, name) for d in datas])


@pytest.mark.parametrize("arm", ["paper", "six_link", "user_arm", "arm_3d"])
def test_site_jacobians_equal_mujoco(arm):
    """J and J̇ q̇ of every site from the com-based quantities equal mj_jacSite and
    mj_jacDot q̇, on planar arms about x and y and a 3-D tree with slides and joint-less bodies.

    J_i = v_i + w_i x o is a product difference and a sum of terms <= REACH_M (a few roundings
    of REACH_M); J̇ q̇ sums nv terms of size <= (sum |q̇|)^2 REACH_M, each with a few roundings.
    """
    m = _arm_model(arm)
    datas = _random_states(m, 12, seed=1)
    sites = list(range(m.nsite))
    jac, jdot_qvel = site_jacobians(
        dof_chains(m, sites), cdof=_stacked(datas, "cdof"), cdof_dot=_stacked(datas, "cdof_dot"),
        tree_com=_stacked(datas, "subtree_com")[:, tree_roots(m, sites)], site_pos=_stacked(datas, "site_xpos"),
        qvel=_stacked(datas, "qvel"))
    speed = m.nv * QDOT_MAX
    tol_jac = 8 * EPS * REACH_M
    tol_jdot = 16 * m.nv * EPS * speed**2 * REACH_M
    for k, d in enumerate(datas):
        for s in sites:
            ref = np.zeros((3, m.nv))
            ref_dot = np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, ref, None, s)
            mujoco.mj_jacDot(m, d, ref_dot, None, d.site_xpos[s], m.site_bodyid[s])
            np.testing.assert_allclose(jac[k, s], ref, rtol=0, atol=tol_jac)
            np.testing.assert_allclose(jdot_qvel[k, s], ref_dot @ d.qvel, rtol=0, atol=tol_jdot)
    assert tol_jdot < 1e-11


@pytest.mark.parametrize("joint", ["free", "ball"])
def test_dof_chains_refuse_quaternion_joints(joint):
    """A ball or free joint's J̇ is not in cdof_dot: the engine says so instead of running."""
    m = mujoco.MjModel.from_xml_string(
        f'<mujoco><worldbody><body><joint type="{joint}"/><geom size="0.1" mass="1"/><site name="s"/></body>'
        "</worldbody></mujoco>")
    with pytest.raises(ModelError, match=f"{joint} joints"):
        dof_chains(m, [0])


@pytest.mark.parametrize("arm", ["paper", "six_link"])
def test_batched_mass_solve_equals_mj_solveM(arm):
    """k rows per run through the batched LD solve equal mj_solveM, and M x = rhs holds, to
    roundoff times cond(M)."""
    m = _arm_model(arm)
    datas = _random_states(m, 8, seed=3)
    rhs = np.random.default_rng(4).normal(size=(len(datas), 3, m.nv))
    x = mass_ld_kernel_solver(m)(_stacked(datas, "qLD"), _stacked(datas, "qLDiagInv"), rhs)
    for k, d in enumerate(datas):
        ref = np.zeros((3, m.nv))
        mujoco.mj_solveM(m, d, ref, rhs[k].copy())
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        tol = 10 * m.nv * np.linalg.cond(full) * EPS
        np.testing.assert_allclose(x[k], ref, rtol=0, atol=tol * np.abs(ref).max())
        np.testing.assert_allclose(x[k] @ full, rhs[k], rtol=0, atol=tol * np.abs(rhs[k]).max())


@pytest.fixture(scope="module")
def extended_scene(tmp_path_factory) -> Path:
    """The paper's scene with more sites (``elbow_twin`` on the elbow, ``base`` on joint 1's
    axis) and a static body ``crate`` that a case may remove."""
    spec = mujoco.MjSpec.from_file(str(mjcf_dir() / "scene.xml"))
    spec.body("link2").add_site(name="elbow_twin", pos=[0.0, 0.5, 0.0])
    spec.body("link1").add_site(name="base", pos=[0.0, 0.0, 0.0])
    crate = spec.worldbody.add_body(name="crate", pos=[3.0, 0.0, 0.0])
    crate.add_geom(size=[0.1, 0.0, 0.0], contype=0, conaffinity=0)
    path = tmp_path_factory.mktemp("scene") / "extended.xml"
    path.write_text(spec.to_xml())
    return path


def _perturbations(base: Case) -> dict[str, Case]:
    """One changed value per field of a case and of its parts (a path name -> the case)."""
    lifted = Plane((0.0, 0.0, 0.01), (0.0, 0.0, 1.0))
    mjcf = Path(base.mjcf)
    out = {
        "name": base.replace(name="other"),
        "mjcf": base.replace(mjcf=mjcf.name, base_dir=mjcf.parent),   # the same file, spelled relative
        "remove_bodies": base.replace(remove_bodies=("crate",)),
        "hand": base.replace(hand="elbow"),
        "duration_s": base.replace(duration_s=2.0),
        "braced": base.replace(braced=False),
        "load_kg": base.replace(load_kg=0.4),
        "timestep_s": base.replace(timestep_s=0.002),
        "hand0_m": base.replace(hand0_m=(0.0, 0.9, 0.6)),
        "q0_rad": base.replace(q0_rad=(1.1, -2.3, 2.7, -1.6)),
        "motors": base.replace(motors=(PAPER_MOTOR,) * 4),                # the same motor, once per joint
        "reducer_friction_side": base.replace(reducer_friction_side="joint"),
        "gravity_m_per_s2": base.replace(gravity_m_per_s2=(0.0, 0.0, -9.8)),
        "pad_radius_m": base.replace(pad_radius_m=0.006),
        "base_dir": base.replace(base_dir=Path("/tmp")),                  # unused by an absolute mjcf
        "trajectory.center_m": base.replace_trajectory(center_m=(0.0, 0.8, 0.5)),
        "trajectory.center_m along the table's normal": base.replace_trajectory(center_m=(0.0, 0.9, 0.7)),
        "trajectory.radius_m": base.replace_trajectory(radius_m=0.15),
        "trajectory.period_s": base.replace_trajectory(period_s=8.0),
        "trajectory.normal": base.replace_trajectory(normal=(0.99, 0.1, 0.0)),
        "trajectory.kp_N_per_m": base.replace_trajectory(kp_N_per_m=200.0),
        "trajectory.kd_Ns_per_m": base.replace_trajectory(kd_Ns_per_m=90.0),
        "trajectory.gravity_compensation": base.replace_trajectory(gravity_compensation=True),
        "trajectory.bandwidth_Hz": base.replace_trajectory(bandwidth_Hz=1.0),
        "trajectory.damping_ratio": base.replace_trajectory(damping_ratio=0.8),
        "hand_error_bound_m": base.replace(hand_error_bound_m=0.05),
        "brace.force_law": base.replace_brace(0, force_law="contact"),
        "brace.bandwidth_Hz": base.replace_brace(0, bandwidth_Hz=1.0),
        "brace.damping_ratio": base.replace_brace(0, damping_ratio=0.8),
        "brace.site": base.replace_brace(0, site="elbow_twin"),
        "brace.body": base.replace_brace(0, site="link2@(0, 0, 0)", body="link2", offset_m=(0.0, 0.0, 0.0)),
        "brace.offset_m": base.replace_brace(0, site="link2@(0, 0.01, 0)", body="link2", offset_m=(0.0, 0.01, 0.0)),
        "unlisted_joints": base.replace(unlisted_joints="error"),   # every joint of the arm is listed
        "plant": base.replace(plant=Corrections(motorconst_scale=0.97)),
        "model": base.replace(model=Corrections(mass_scale=1.05)),
        "sensors": base.replace(sensors=Sensors(control_period_s=0.002)),   # not in the model
        "robust": base.replace(robust=True),                                # not in the model
        "joint_dynamics": base.replace(joint_dynamics=(JointDynamics("joint2", frictionloss_Nm=0.5),)),
        "brace.surface": base.replace_brace(0, surface=lifted, target_m=(0.0, 0.4, 0.01)),
        "brace.force_N": base.replace_brace(0, force_N=20.0),
        "brace.target_m": base.replace_brace(0, target_m=(0.0, 0.5, 0.0)),
        "brace.kp_N_per_m": base.replace_brace(0, kp_N_per_m=100.0),
        "brace.kd_Ns_per_m": base.replace_brace(0, kd_Ns_per_m=50.0),
        "brace.friction": base.replace_brace(0, friction=0.3),
        "brace.controller_friction": base.replace_brace(0, controller_friction=0.2),
        "brace.stick_speed_m_per_s": base.replace_brace(0, stick_speed_m_per_s=2e-3),
        "posture.kp_Nm_per_rad": base.replace(posture=Posture(kp_Nm_per_rad=1.0)),
        "posture.kd_Nms_per_rad": base.replace(posture=Posture(kd_Nms_per_rad=1.0)),
    }
    for law in sorted(set(CONTROLLERS) - {base.controller}):
        out["controller"] = base.replace(controller=law)
    for f in dataclasses.fields(Motor):
        out[f"motor.{f.name}"] = base.replace(motors=(dataclasses.replace(PAPER_MOTOR, **{
            f.name: getattr(PAPER_MOTOR, f.name) * 1.1}),))
    return out


def test_cache_key_changes_exactly_when_the_model_does(extended_scene):
    """For one change of every field of a case and of its parts, cache_key changes exactly when
    model_key (the hash of the compiled model's XML) does, so the cache builds each model once
    and never hands a case another case's model."""
    base = paper_case().replace(mjcf=str(extended_scene), load_kg=0.2, duration_s=1.0)
    cases = _perturbations(base)
    covered = {name.split(" ")[0].split(".")[-1] for name in cases}
    containers = {"trajectory", "braces", "posture", "motors"}   # covered by their parts' fields
    assert "joint_dynamics" in covered
    fixed = {"joints"} | ({"controller"} if len(CONTROLLERS) == 1 else set())   # the arm; the only control law
    every = {f.name for cls in (Case, Trajectory, Brace, Motor, Posture) for f in dataclasses.fields(cls)}
    containers |= {"joint_dynamics"}   # one perturbation of the whole tuple
    assert every - containers - fixed <= covered, "a field without a perturbation"
    ref_cache, ref_model = cache_key(base), model_key(base)
    changed = []
    for name, case in cases.items():
        same_model = model_key(case) == ref_model
        assert (cache_key(case) == ref_cache) == same_model, name
        if not same_model:
            changed.append(name)
    # The model changes with these inputs (so the comparison above was not vacuous).
    assert {"remove_bodies", "hand", "braced", "load_kg", "timestep_s", "brace.site", "brace.surface",
            "brace.friction", "motor.gear", "brace.offset_m", "joint_dynamics", "plant", "model"} <= set(changed)


def test_model_cache_builds_once_and_matches_each_case():
    """Cases with one key share one compiled arm, which is the model each of them builds."""
    models = ModelCache()
    base = paper_case().replace(load_kg=0.2)
    other = base.replace_brace(0, target_m=(0.0, 0.6, 0.0), force_N=20.0).replace_trajectory(radius_m=0.1)
    assert models.arm(base) is models.arm(other)
    assert len(models) == 1
    assert models.arm(other).xml_sha256 == model_key(other)


SHORT_S = 3.5   # just past the 3 s settling time, so every "after 3 s" figure has a window


def six_link_case(duration_s: float) -> Case:
    """The six-link arm with its elbow (30 N) and wrist (15 N) braced on the table z = 0."""
    return Case(name="six-link-two-braces", mjcf="bracemj:six_link_scene.xml", hand="hand",
                joints=tuple(f"j{i}" for i in range(1, 7)), duration_s=duration_s,
                trajectory=Trajectory(center_m=(0.0, 1.55, 0.3), radius_m=0.1),
                braces=(Brace("elbow", TABLE, 30.0, (0.0, 0.6, 0.0)), Brace("wrist", TABLE, 15.0, (0.0, 1.3, 0.0))),
                q0_rad=(1.2, -2.4, 2.4, -2.4, 1.8, -1.0))


def _equality_cases() -> list[Case]:
    paper = paper_case().replace(duration_s=SHORT_S)
    six = six_link_case(SHORT_S)
    return [
        paper,
        paper.replace(braced=False),                                                # another engine
        paper.replace(load_kg=0.6).replace_brace(0, target_m=(0.0, 0.6, 0.0)),     # another model and layout
        six,
        six.replace(load_kg=0.3).replace_brace(0, target_m=(0.0, 0.65, 0.0)),
    ]


@pytest.fixture(scope="module")
def batch_and_single():
    cases = _equality_cases()
    batch = run_batch(cases, nthread=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)
        single = [simulate(c).summary for c in cases]
    return batch, single


#: Summary keys only the single run fills (the batch leaves them None).
SINGLE_ONLY = {"eq1_residual_max_N", "eq1_residual_rms_N", "wall_time_s"}


def _assert_same(batch, single, where: str) -> None:
    if isinstance(single, dict):
        for key, value in single.items():
            if key not in SINGLE_ONLY and key != "versions":
                _assert_same(batch[key], value, f"{where}.{key}")
    elif isinstance(single, list):
        assert len(batch) == len(single), where
        for i, (b, s) in enumerate(zip(batch, single, strict=True)):
            _assert_same(b, s, f"{where}[{i}]")
    elif isinstance(single, float) and not isinstance(batch, bool):
        assert math.isclose(batch, single, rel_tol=1e-9, abs_tol=0.0), (where, batch, single)
    else:
        assert batch == single, (where, batch, single)


def test_batch_equals_single_runs(batch_and_single):
    """Every figure of the batch summary equals the single run's to 1e-9 relative: the paper's
    case, a loaded one with another brace target in the same batch, the free arm, and the
    six-link arm with two braces (with and without a load)."""
    batch, single = batch_and_single
    assert [b.status for b in batch] == [s.status for s in single]
    assert all(s.energy_after_3s_J is not None for s in single)
    assert sum(len(s.braces) for s in single) == 1 + 1 + 2 + 2
    for i, (b, s) in enumerate(zip(batch, single, strict=True)):
        _assert_same(b.to_dict(), s.to_dict(), f"case {i}")


def test_law_in_python_equals_single_runs(batch_and_single):
    """Runs of one layout that are not contiguous in the batch make the engine evaluate the law
    in Python (``PaperController.__call__``) instead of the compiled batch step
    (:func:`bracemj.engine.kernels_step.control_step`, which the batch above took): that too equals the
    single runs (mj_jacSite, mj_solveM) to 1e-9."""
    _, single = batch_and_single
    cases = _equality_cases()
    assert BatchEngine(cases[:1], models=ModelCache())._fused is not None
    for loaded, plain in ((2, 0), (4, 3)):   # the loaded run's layout at both ends
        order = [loaded, plain, loaded]
        assert BatchEngine([cases[k] for k in order], models=ModelCache())._fused is None
        for k, b in zip(order, run_batch([cases[k] for k in order], nthread=1), strict=True):
            _assert_same(b.to_dict(), single[k].to_dict(), f"case {k}")


def test_diverged_run_is_marked_and_others_unaffected():
    """A run that blows up gets status 'diverged' at the time simulate raises, and its batch
    neighbour's result is the one it has alone."""
    bad = paper_case().replace(duration_s=0.3).replace_trajectory(kp_N_per_m=3e7, kd_Ns_per_m=0.0)
    good = paper_case().replace(duration_s=0.3)
    with pytest.raises(SimulationDiverged) as raised:
        simulate(bad)
    both = run_batch([bad, good], nthread=1)
    alone = run_batch([good], nthread=1)
    assert both[0].status == "diverged"
    assert both[0].energy_J is None
    assert both[0].diverged_s == pytest.approx(raised.value.time_s, abs=1e-12)
    assert raised.value.cause in both[0].diverged_cause
    assert both[1].to_dict() == alone[0].to_dict()


def test_rank_loss_marks_the_run_diverged(extended_scene):
    """Two braces at one point on planes 1e-8 rad apart: their rows of B are dependent to
    1e-8, below RANK_RTOL, so rank(B) = 1 < p = 2 from t = 0; the batch marks the run diverged
    with that cause. (simulate refuses the case before any step: with 4 joints and two braces the
    task rows cannot be met, n - p = 2 < 4; the run-time rank loss of a single run is the next test's.)"""
    tilt = 1e-8   # [rad], far below controller.RANK_RTOL = 1e-6
    tilted = Plane((0.0, 0.0, 0.0), (0.0, math.sin(tilt), math.cos(tilt)))
    base = paper_case()
    twin = base.replace(mjcf=str(extended_scene), duration_s=0.05, braces=(
        base.braces[0], dataclasses.replace(base.braces[0], site="elbow_twin", surface=tilted)))
    with pytest.raises(CaseError, match=re.escape("4 - 2 = 2 < 2 (hand) + 1 (brace 'elbow') + 1 (brace")):
        simulate(twin)
    (out,) = run_batch([twin], nthread=1)
    assert (out.status, out.diverged_cause, out.diverged_s, out.rank_B_min) == ("diverged", RANK_LOST_CAUSE, 0.0, 1)
    assert out.energy_J is None


def test_brace_that_cannot_move_marks_the_run_diverged(extended_scene):
    """A brace on joint 1's axis never moves: its Jacobian, so B, is exactly zero (rank 0 < p
    = 1); the batch marks that run diverged by rank loss and runs its neighbour in the same
    call as it runs alone."""
    base = paper_case().replace(duration_s=0.05)
    still = base.replace(mjcf=str(extended_scene), braces=(
        dataclasses.replace(base.braces[0], site="base", target_m=(0.0, 0.0, 0.0)),))
    arm = build_model(still)
    data = mujoco.MjData(arm.model)
    mujoco.mj_forward(arm.model, data)
    jac = np.ones((3, arm.model.nv))
    mujoco.mj_jacSite(arm.model, data, jac, None, arm.braces[0].site)
    assert not jac.any()   # the premise: J = 0 exactly
    with pytest.raises(ControllabilityLost), np.errstate(divide="ignore", invalid="ignore"):
        simulate(still)   # (its force law divides by B B^T = 0 before the rank check)
    out = run_batch([still, base], nthread=1)
    assert (out[0].status, out[0].diverged_cause, out[0].diverged_s) == ("diverged", RANK_LOST_CAUSE, 0.0)
    assert out[1].to_dict() == run_batch([base], nthread=1)[0].to_dict()


def test_batch_summary_reach_equals_the_case_check():
    """Each run's trajectory_reachable (from the summary's own posture) is what
    bracemj.law.build.trajectory_reachable says of its case alone, and a circle partly out of
    reach makes the run "unreachable": a far elbow between reachable runs of the same model,
    the free arm and two braces."""
    paper = paper_case().replace(duration_s=SHORT_S)
    far = paper.replace_trajectory(center_m=(0.0, 1.0, 0.5)).replace_brace(0, target_m=(0.0, 0.2, 0.0))
    six = six_link_case(SHORT_S)
    cases = [paper, far, paper.replace_brace(0, target_m=(0.0, 0.6, 0.0)), paper.replace(braced=False), six]
    out = run_batch(cases, nthread=1)
    assert [s.trajectory_reachable for s in out] == [trajectory_reachable(c, build_model(c)) for c in cases]
    assert [s.trajectory_reachable for s in out] == [True, False, True, True, True]
    assert out[1].status == "unreachable"


def test_progress_counts_every_run_and_can_cancel():
    """progress receives run-equivalents that add up to the number of runs; raising in it stops the batch."""
    cases = [paper_case().replace(duration_s=0.25), paper_case().replace(duration_s=0.25, braced=False),
             paper_case().replace(duration_s=0.25, load_kg=0.2)]
    done = []
    run_batch(cases, nthread=1, progress=done.append)
    assert math.isclose(sum(done), len(cases), rel_tol=1e-12)

    class Stop(Exception):
        pass

    def cancel(_):
        raise Stop

    with pytest.raises(Stop):
        run_batch(cases, nthread=1, progress=cancel)
