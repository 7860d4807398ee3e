"""The batched engine against MuJoCo's own Jacobians and solver, and against the single run."""

from __future__ import annotations

import dataclasses
import hashlib
import warnings

import mujoco
import numpy as np
import pytest

from bracemj import mjcompat
from bracemj.batch import MODEL_FIELDS, ancestor_dofs, planar_jacobians, run_batch
from bracemj.errors import ContactLostWarning, SimulationDiverged
from bracemj.model import build_model
from bracemj.scenario import Scenario
from bracemj.simulate import simulate

#: Double-precision unit roundoff.
EPS = np.finfo(float).eps
#: Longest lever arm of the arm (base to hand) [m]; the scale of positions and Jacobians.
REACH_M = 2.0


def _random_states(model: mujoco.MjModel, count: int, seed: int):
    """MjData at random postures and velocities, forwarded (positions, velocities, M)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        d = mujoco.MjData(model)
        d.qpos[:] = rng.uniform(-np.pi, np.pi, model.nq)
        d.qvel[:] = rng.uniform(-2.0, 2.0, model.nv)
        mujoco.mj_forward(model, d)
        out.append(d)
    return out


def _planar(model, datas, site):
    moves = ancestor_dofs(model, int(model.site_bodyid[site]))
    return planar_jacobians(
        anchors_m=np.stack([d.xanchor for d in datas]),
        point_m=np.stack([d.site_xpos[site] for d in datas]),
        qvel_rad_per_s=np.stack([d.qvel for d in datas]),
        moves=moves,
    )


@pytest.fixture(scope="module")
def arm():
    return build_model(Scenario(load_kg=0.4))


@pytest.mark.parametrize("site_name", ["elbow", "hand"])
def test_planar_jacobians_equal_mujoco(arm, site_name):
    """J and Jdot from anchors equal mj_jacSite / mj_jacDot to rounding (sums of <= 2 nv terms
    of size <= REACH_M, times |qdot| <= 2 rad/s for Jdot)."""
    m = arm.model
    site = arm.elbow_site if site_name == "elbow" else arm.hand_site
    datas = _random_states(m, 20, seed=1)
    jac, jacdot = _planar(m, datas, site)
    tol = 4 * m.nv * REACH_M * 2.0 * EPS * 10
    for k, d in enumerate(datas):
        ref = np.zeros((3, m.nv))
        ref_dot = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, ref, None, site)
        mujoco.mj_jacDot(m, d, ref_dot, None, d.site_xpos[site], m.site_bodyid[site])
        np.testing.assert_allclose(jac[k], ref, rtol=0, atol=tol)
        np.testing.assert_allclose(jacdot[k], ref_dot, rtol=0, atol=tol)


def test_planar_jacobians_match_finite_differences(arm):
    """Central differences along qdot: J qdot = dp/dt and Jdot = dJ/dt, to O(h^2) truncation
    (|qdot|^3 REACH_M h^2) plus roundoff (eps REACH_M / h)."""
    m = arm.model
    d = _random_states(m, 1, seed=2)[0]
    h = 1e-5
    qdot = d.qvel.copy()

    def at(q):
        e = mujoco.MjData(m)
        e.qpos[:] = q
        e.qvel[:] = qdot
        mujoco.mj_forward(m, e)
        return e

    plus, minus = at(d.qpos + h * qdot), at(d.qpos - h * qdot)
    speed = np.abs(qdot).sum()
    tol = 10 * (speed**3 * REACH_M * h**2 + EPS * REACH_M / h)
    for site in (arm.elbow_site, arm.hand_site):
        jac, jacdot = _planar(m, [d], site)
        jp, _ = _planar(m, [plus], site)
        jm, _ = _planar(m, [minus], site)
        velocity = (plus.site_xpos[site] - minus.site_xpos[site]) / (2 * h)
        np.testing.assert_allclose(jac[0] @ qdot, velocity, rtol=0, atol=tol)
        np.testing.assert_allclose(jacdot[0], (jp[0] - jm[0]) / (2 * h), rtol=0, atol=tol)


def test_mass_ld_solver_equals_mj_solveM(arm):
    """The batched LD solve reproduces mj_solveM, and M x = rhs holds to roundoff times cond(M)."""
    m = arm.model
    datas = _random_states(m, 10, seed=3)
    rng = np.random.default_rng(4)
    rhs = rng.normal(size=(len(datas), m.nv))
    solve = mjcompat.mass_ld_solver(m)
    x = solve(np.stack([d.qLD for d in datas]), np.stack([d.qLDiagInv for d in datas]), rhs)
    for k, d in enumerate(datas):
        ref = np.zeros((1, m.nv))
        mujoco.mj_solveM(m, d, ref, rhs[k:k + 1].copy())
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        cond = np.linalg.cond(full)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(x[k], ref[0], rtol=0, atol=10 * m.nv * cond * EPS * scale)
        np.testing.assert_allclose(full @ x[k], rhs[k], rtol=0, atol=10 * m.nv * cond * EPS * np.abs(rhs[k]).max())


def _changed(value):
    """A different valid value of a scenario field."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, str):
        return "joint" if value == "rotor" else "rotor"
    if isinstance(value, tuple):
        return tuple(v + 0.01 for v in value)
    if value is None:
        return (0.95, 0.45)
    return value * 0.9 + 0.001


def _fingerprint(model: mujoco.MjModel) -> str:
    """SHA-256 of the compiled model's binary image: every compiled array, whatever the XML
    writer chooses to emit."""
    buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return hashlib.sha256(buf.tobytes()).hexdigest()


def test_model_fields_are_exactly_what_changes_the_model():
    """Each field outside MODEL_FIELDS leaves the compiled model unchanged; each one inside
    changes it. (So compiling once per MODEL_FIELDS key is safe.)"""
    base = Scenario(load_kg=0.2)
    ref = _fingerprint(build_model(base).model)
    for f in dataclasses.fields(Scenario):
        changed = base.replace(**{f.name: _changed(getattr(base, f.name))})
        same = _fingerprint(build_model(changed).model) == ref
        assert same == (f.name not in MODEL_FIELDS), f.name


SHORT_S = 3.5  # just past the 3 s settling time, so E*_sum has a window

SCENARIOS = [
    Scenario(duration_s=SHORT_S),
    Scenario(duration_s=SHORT_S, load_kg=0.4, brace_y_m=0.6, center_m=(1.0, 0.5)),
    Scenario(duration_s=SHORT_S, load_kg=1.2, brace_y_m=0.25, center_m=(0.8, 0.5)),
    Scenario(duration_s=SHORT_S, brace_y_m=0.9),  # loses contact
    Scenario(duration_s=SHORT_S, braced=False, load_kg=0.2),
]


@pytest.fixture(scope="module")
def batch_and_single():
    batch = run_batch(SCENARIOS, nthread=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)
        single = [simulate(s).summary for s in SCENARIOS]
    return batch, single


def test_batch_equals_single_run_energy(batch_and_single):
    """The acceptance figure: max relative difference of E*_sum <= 1e-9."""
    batch, single = batch_and_single
    rel = [abs(b["energy_after_3s_J"] - s["energy_after_3s_J"]) / abs(s["energy_after_3s_J"])
           for b, s in zip(batch, single, strict=True)]
    assert max(rel) <= 1e-9


def test_batch_equals_single_run_summary(batch_and_single):
    """Every figure the batch shares with the single run agrees to 1e-9 relative."""
    batch, single = batch_and_single
    assert {b["status"] for b in batch} >= {"ok", "contact-lost"}
    for b, s in zip(batch, single, strict=True):
        assert b["status"] == s["status"]
        assert b["model_sha256"] == s["model_sha256"]
        for key, value in s.items():
            if key not in b or key in ("scenario", "versions", "model_sha256", "status"):
                continue
            if value is None or isinstance(value, bool) or isinstance(value, str):
                assert b[key] == value, key
            else:
                np.testing.assert_allclose(b[key], value, rtol=1e-9, atol=0, err_msg=key)


def test_diverged_run_is_marked_and_others_unaffected():
    """A run that blows up gets status 'diverged' (as simulate raises), and its batch
    neighbour's result is the one it has alone."""
    bad = Scenario(duration_s=0.3, kp_hand_N_per_m=3e7, kd_hand_Ns_per_m=0.0)
    good = Scenario(duration_s=0.3)
    with pytest.raises(SimulationDiverged):
        simulate(bad)
    both = run_batch([bad, good], nthread=1)
    alone = run_batch([good], nthread=1)
    assert both[0]["status"] == "diverged"
    assert both[0]["energy_J"] is None and both[0]["diverged_s"] > 0.0
    assert "BADQACC" in both[0]["diverged_cause"]
    assert both[1]["energy_J"] == alone[0]["energy_J"]
