"""Online bracing: load schedules, the load estimator, the re-bracing motion, the
look-ahead's fidelity, the extremum seeker and the CLI.

Every reference is independent of the code under test: a model compiled at the load, the
true (hidden) load, closed forms of the move profile, a controller built from a case with the
target, the plant itself stepping the look-ahead's move, a known minimum. Runs are short
(trajectory periods of 0.5-1 s).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re

import mujoco
import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core import compat
from bracemj.core.case import paper_case
from bracemj.core.model import build_model
from bracemj.engine.loop import ClosedLoop
from bracemj.engine.simulate import simulate
from bracemj.errors import CaseError
from bracemj.law.build import initial_data, make_controller
from bracemj.online.internal_model import InternalModel
from bracemj.online.load_estimate import LoadEstimator
from bracemj.online.load_schedule import LoadSchedule, parse_load_schedule, set_hand_load
from bracemj.online.moves import BraceSetting, Move, MovePlan, Rebrace, retarget
from bracemj.online.optimizers import ExtremumSeeker, ExtremumSettings, Measurements, Planned, parabola_vertex
from bracemj.online.run import OnlineSettings, run_online

#: The summary.json entry's keys (exactly these).
BRACE_OPTIMIZER_KEYS = {"method", "final_brace_target_m", "energy_per_period_J", "load_estimate_kg",
                        "optimizer_wall_s", "realtime_ratio"}
#: Floating-point agreement of two computations of the same arithmetic in another order [-].
ROUNDOFF_RTOL = 1e-9
#: The estimator inverts MuJoCo's step exactly (discrete inverse dynamics); what is left is
#: roundoff amplified by 1/h in the finite-difference acceleration (~1e-16 / 1e-3 relative) [-].
ESTIMATE_RTOL = 1e-6


def _case(y: float = 0.4, *, duration_s: float = 1.0, period_s: float = 1.0, load_kg: float = 0.0):
    return (paper_case().replace(duration_s=duration_s, load_kg=load_kg).replace_brace(0, target_m=(0.0, y, 0.0))
            .replace_trajectory(period_s=period_s))


# --- load schedules ---------------------------------------------------------------------------

def test_schedule_parses_and_looks_up():
    s = parse_load_schedule("0:0, 40:1.2")
    assert s.times_s == (0.0, 40.0) and s.loads_kg == (0.0, 1.2)
    assert s.load_at(39.999, initial_kg=0.5) == 0.0 and s.load_at(40.0, initial_kg=0.5) == 1.2
    assert LoadSchedule(times_s=(1.0,), loads_kg=(0.3,)).load_at(0.5, initial_kg=0.7) == 0.7
    assert s.model_case(_case()).load_kg == 1.2


@pytest.mark.parametrize(("text", "fragment"), [
    ("40:1.2,10:0", "increase strictly"), ("0:0,0:1", "increase strictly"), ("0:-1", "must be finite and >= 0"),
    ("-1:0", "time -1 s"), ("0:0,40", "not TIME_S:LOAD_KG"), ("a:b", "two numbers"), ("0:nan", "finite")])
def test_bad_schedules_are_refused(text, fragment):
    with pytest.raises(CaseError, match=fragment):
        parse_load_schedule(text)


def test_set_hand_load_equals_a_model_compiled_at_that_load():
    """qM, the bias forces and the contact weights at a state, against an independent compile."""
    heavy, light = build_model(_case(load_kg=1.2)), build_model(_case(load_kg=0.5))
    m = copy.copy(heavy.model)
    set_hand_load(m, 0.5)
    rng = np.random.default_rng(0)
    q, v = rng.uniform(-1, 1, m.nq), rng.uniform(-1, 1, m.nv)
    out = []
    for model in (m, light.model):
        d = mujoco.MjData(model)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(model, d)
        mass = compat.full_mass_matrix(model, d, np.zeros((model.nv, model.nv)))
        out.append((mass.copy(), d.qfrc_bias.copy(), model.body_invweight0.copy(), model.body_subtreemass.copy()))
    for a, b in zip(*out, strict=True):
        np.testing.assert_allclose(a, b, rtol=ROUNDOFF_RTOL, atol=1e-12)
    assert heavy.model.body_mass[-1] == 1.2   # the shared model is untouched


# --- the load estimator -----------------------------------------------------------------------

def _estimates(*, true_kg: float, seconds: float = 0.6):
    case = _case(load_kg=1.2, duration_s=seconds)
    built = build_model(case)
    arm = dataclasses.replace(built, model=copy.copy(built.model))
    set_hand_load(arm.model, true_kg)
    loop = ClosedLoop(arm, case)
    site = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_SITE, case.braces[0].site)
    body = int(arm.model.site_bodyid[site])
    est = LoadEstimator(arm, brace_bodies=[body])
    for k in range(case.steps):
        loop.step()
        st = loop.last_state
        est.add(qpos=st.qpos[0], qvel=st.qvel[0], qvel_next=loop.data.qvel, current_next_A=loop.data.act,
                timestep_s=case.timestep_s)
        if (k + 1) % 200 == 0:
            est.close_window((k + 1) * case.timestep_s)
    return est, arm


@pytest.mark.parametrize("true_kg", [0.0, 0.7])
def test_estimator_finds_the_hidden_load(true_kg):
    """From the start transient on (currents building up, contact made), every window."""
    est, _ = _estimates(true_kg=true_kg)
    values = np.array([e for _, e in est.estimates])
    np.testing.assert_allclose(values, true_kg, rtol=ESTIMATE_RTOL, atol=ESTIMATE_RTOL)


def test_estimator_says_unobservable_when_the_load_sits_on_a_braced_body():
    """A wrench on the hand's own body hides the load: the estimate is None, not a number."""
    _, arm = _estimates(true_kg=0.3, seconds=0.01)
    est = LoadEstimator(arm, brace_bodies=[int(arm.model.site_bodyid[arm.hand_site])])
    d = initial_data(_case(), arm)
    est.add(qpos=d.qpos, qvel=d.qvel, qvel_next=d.qvel, current_next_A=np.ones(arm.model.nu), timestep_s=0.001)
    assert est.close_window(0.001) is None


# --- the re-bracing motion --------------------------------------------------------------------

def test_move_profile_closed_forms():
    case = _case(0.3)
    b = case.braces[0]
    plan = MovePlan()
    mv = Move(index=0, brace=b, start_m=(0.0, 0.3, 0.0), end_m=(0.0, 0.5, 0.0), t0_s=1.0, plan=plan)
    slide = math.pi * 0.2 / (2 * plan.speed_m_per_s)          # (1 - cos) profile: peak = pi L / (2 D)
    assert mv.end_s == pytest.approx(1.0 + 2 * plan.ramp_s + slide + plan.seat_s, rel=1e-12)
    s0, s1 = mv.at(0.5), mv.at(mv.end_s + 1e-9)
    assert s0.phase == s1.phase == "done" and s0.target_m[1] == 0.3 and s1.target_m[1] == 0.5
    assert (s1.force_N, s1.kp_N_per_m, s1.friction_K) == (b.force_N, b.kp_N_per_m, b.controller_friction)
    mid = mv.at(1.0 + plan.ramp_s + 0.5 * slide)
    assert mid.phase == "slide" and mid.target_m[1] == pytest.approx(0.4, abs=1e-12)
    assert (mid.kp_N_per_m, mid.kd_Ns_per_m, mid.friction_K) == (plan.kp_N_per_m, plan.kd_Ns_per_m, b.friction)
    dt = 1e-6                                                # the peak speed, by finite differences
    t_mid = 1.0 + plan.ramp_s + 0.5 * slide
    speed = (mv.at(t_mid + dt).target_m[1] - mv.at(t_mid - dt).target_m[1]) / (2 * dt)
    assert speed == pytest.approx(plan.speed_m_per_s, rel=1e-6)
    assert mv.at(1.0 + 0.5 * plan.ramp_s).kp_N_per_m == pytest.approx(0.5 * (b.kp_N_per_m + plan.kp_N_per_m))


def test_retarget_equals_a_controller_built_for_the_new_target():
    """The same command as make_controller of the case with that target, force and gains."""
    case = _case(0.4)
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    for _ in range(50):
        loop.step()
    state = loop.state()
    new = case.replace_brace(0, target_m=(0.0, 0.47, 0.0), force_N=12.0, kp_N_per_m=900.0, kd_Ns_per_m=300.0,
                             controller_friction=0.4)
    ref = make_controller([new], [arm])(state, loop._solve)
    got = retarget(loop.controller, targets_m=np.array([[[0.0, 0.47, 0.0]]]), force_N=np.array([[12.0]]),
                   friction_K=np.array([[0.4]]), kp_N_per_m=np.array([[900.0]]),
                   kd_Ns_per_m=np.array([[300.0]]))(state, loop._solve)
    np.testing.assert_allclose(got.torque_Nm, ref.torque_Nm, rtol=ROUNDOFF_RTOL, atol=1e-12)


@pytest.mark.parametrize("friction_K", [0.4, 0.0])
def test_rebrace_in_place_equals_a_controller_built_for_the_setting(friction_K):
    """A move's controller, built once and set in place (the tangential task's set_target, f_nd,
    K), gives the command of make_controller of the case with that target, force, gains and K:
    on the compiled step (the loop) and in Python. K = 0 in a controller built to slide: the
    sliding term is an exact zero, so the commands are equal to the bit."""
    case = _case(0.4)
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    for _ in range(50):
        loop.step()
    b = case.braces[0]
    mv = Move(index=0, brace=b, start_m=tuple(b.target_m), end_m=(0.0, 0.5, 0.0), t0_s=0.0, plan=MovePlan())
    rebrace = Rebrace(loop.controller, move=mv)
    rebrace.apply(BraceSetting(np.array([0.0, 0.47, 0.0]), 12.0, 900.0, 300.0, friction_K, "slide"))
    new = case.replace_brace(0, target_m=(0.0, 0.47, 0.0), force_N=12.0, kp_N_per_m=900.0, kd_Ns_per_m=300.0,
                             controller_friction=friction_K)
    state = loop.state()
    ref = make_controller([new], [arm])(state, loop._solve)
    got = rebrace.controller(state, loop._solve)
    tol = dict(rtol=0, atol=0) if friction_K == 0.0 else dict(rtol=ROUNDOFF_RTOL, atol=1e-12)
    np.testing.assert_allclose(got.torque_Nm, ref.torque_Nm, **tol)
    other = ClosedLoop(arm, new, data=copy.copy(loop.data), controller=make_controller([new], [arm]))
    loop.controller = rebrace.controller
    for lp in (loop, other):
        mujoco.mj_step1(arm.model, lp.data)
    np.testing.assert_allclose(loop.control().torque_Nm, other.control().torque_Nm, **tol)


# --- the runner and the look-ahead ------------------------------------------------------------

@pytest.mark.filterwarnings("ignore::bracemj.errors.ContactLostWarning")
def test_fixed_runner_equals_simulate():
    """No optimizer, no schedule: the runner's plant is simulate()'s (another code path)."""
    case = _case(0.45, duration_s=3.5, period_s=0.5)
    ref = simulate(case).summary
    res = run_online(case)
    got = res.summary
    assert got.energy_J == pytest.approx(ref.energy_J, rel=ROUNDOFF_RTOL)
    assert got.hand_error_max_after_3s_m == ref.hand_error_max_after_3s_m
    assert got.contact_lost_s == ref.contact_lost_s
    assert got.eq1_residual_max_N == pytest.approx(ref.eq1_residual_max_N, rel=ROUNDOFF_RTOL)
    assert sum(res.brace_optimizer["energy_per_period_J"]) == pytest.approx(ref.energy_J, rel=ROUNDOFF_RTOL)
    assert set(res.brace_optimizer) == BRACE_OPTIMIZER_KEYS


def test_schedule_changes_the_plant_and_the_estimate_follows():
    """0.8 kg from 0.3 s: the energy differs from the unloaded run from then on only, and every
    estimate window after the switch returns the hidden 0.8 kg."""
    case = _case(0.45, duration_s=0.6, period_s=0.5)
    sched = LoadSchedule(times_s=(0.3,), loads_kg=(0.8,))
    res = run_online(case, schedule=sched, settings=OnlineSettings(estimate_window_s=0.1))
    est = res.report["load_estimates"]
    before = [e["load_kg"] for e in est if e["t_s"] <= 0.3 + 1e-9]
    after = [e["load_kg"] for e in est if e["t_s"] > 0.3 + 1e-9]
    np.testing.assert_allclose(before, 0.0, atol=ESTIMATE_RTOL)
    np.testing.assert_allclose(after, 0.8, rtol=ESTIMATE_RTOL)
    free = run_online(case).series["energy_J"].sum(axis=1)
    loaded = res.series["energy_J"].sum(axis=1)
    t = res.series["t_s"]
    np.testing.assert_allclose(loaded[t < 0.3 - 1e-9], free[t < 0.3 - 1e-9], rtol=ROUNDOFF_RTOL)
    assert abs(loaded[-1] - free[-1]) > 1.0


def test_lookahead_predicts_what_the_plant_then_does():
    """The internal model at the plant's step and load: a candidate's measured period equals
    the plant's own energy over that window when the plant makes the same move."""
    case = _case(0.3, duration_s=1.0, period_s=2.0)
    t_move, y_new = 0.5, 0.42
    arm = build_model(case)
    loop = ClosedLoop(arm, case)
    for _ in range(round(t_move / case.timestep_s)):
        loop.step()
    model = InternalModel(arm, case, timestep_s=case.timestep_s)
    b = case.braces[0]
    site = b.surface.project(loop.data.site_xpos[mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_SITE, b.site)])
    plan = MovePlan()
    mv = Move(index=0, brace=b, start_m=tuple(site), end_m=(0.0, y_new, 0.0), t0_s=t_move, plan=plan)
    ev = model.evaluate(loop.data, time_s=t_move, load_kg=0.0, moves=[mv], brace_targets_m=np.array([b.target_m]),
                        settle_s=0.5)
    assert ev.failed == ("",)
    res = run_online(case.replace(duration_s=ev.window_s[1] + 0.01),
                     optimizer=Planned([(t_move, np.array([0.0, y_new, 0.0]))]),
                     settings=OnlineSettings(reseat_drift_m=None))
    t, e = res.series["t_s"], res.series["energy_J"].sum(axis=1)     # e[k]: energy through step k
    k0, k1 = (round(w / case.timestep_s) - 1 for w in ev.window_s)
    assert res.report["moves"][0]["t_start_s"] == pytest.approx(t_move)
    assert t[k1] == pytest.approx(ev.window_s[1] - case.timestep_s)
    assert ev.energy_J[0] == pytest.approx(e[k1] - e[k0], rel=1e-6)


def test_lookahead_run_moves_toward_lower_energy():
    """A short coarse search on a 2 s circle: it moves, the summary has the documented keys, and
    the period after the move costs less than the same period of the run that stays."""
    case = _case(0.3, duration_s=6.0, period_s=2.0)
    settings = OnlineSettings(lookahead=dataclasses.replace(OnlineSettings().lookahead, span_m=0.2,
                                                            coarse_step_m=0.1))
    res = run_online(case, optimizer="lookahead", settings=settings, record_every=50)
    stay = run_online(case, optimizer=Planned([]), settings=settings, record_every=50)
    bo = res.brace_optimizer
    assert set(bo) == BRACE_OPTIMIZER_KEYS and bo["method"] == "lookahead"
    assert res.report["moves"] and res.report["decisions"][0]["evaluation"]["energy_J"]
    assert bo["final_brace_target_m"][0][1] != pytest.approx(0.3)
    assert bo["energy_per_period_J"][-1] < stay.brace_optimizer["energy_per_period_J"][-1]
    assert bo["realtime_ratio"] == pytest.approx(bo["optimizer_wall_s"] / case.duration_s)


# --- the extremum seeker ----------------------------------------------------------------------

def test_extremum_seeker_finds_a_known_minimum():
    """Fed the period energies of E(y) = 100 + 1e4 (y - 0.55)^2 with moves that take no time,
    it ends within its last step of the minimum."""
    case = _case(0.3)
    arm = build_model(case)
    settings = ExtremumSettings(settle_s=0.0)
    es = ExtremumSeeker(case=case, arm=arm, brace=0, direction=np.array([0.0, 1.0, 0.0]), period_s=1.0,
                        settings=settings)
    y, energy, t = 0.3, 0.0, 0.0
    for _ in range(4000):
        m = Measurements(time_s=t, data=None, brace_pos_m=np.array([0.0, y, 0.0]),
                         targets_m=np.array([[0.0, y, 0.0]]), energy_J=energy, estimates=[], moved_s=None)
        target = es.propose(m)
        if target is not None:
            y = float(target[1])
        energy += (100.0 + 1e4 * (y - 0.55) ** 2) * 0.01
        t += 0.01
    assert es.decisions[-1]["converged"]
    assert abs(y - 0.55) <= settings.min_step_m


def test_parabola_vertex_closed_form():
    x = np.array([0.2, 0.3, 0.4])
    assert parabola_vertex(x, 3.0 * (x - 0.33) ** 2 + 1.0) == pytest.approx(0.33, rel=1e-12)


# --- the command line -------------------------------------------------------------------------

def _run(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    return (rc, *capsys.readouterr())


@pytest.mark.parametrize(("args", "fragment"), [
    (["--load-schedule", "40:1.2,10:0"], "increase strictly"),
    (["--load-schedule", "0:-1"], ">= 0"),
    (["--brace-optimizer", "newton"], "invalid choice"),
    (["--brace-optimizer", "lookahead", "--free"], "needs a braced case"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, fragment, capsys, tmp_path):
    out = tmp_path / "out"
    rc, _, err = _run(["simulate", "--duration", "0.1", "--out", str(out), *args], capsys)
    assert rc == 2 and fragment in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_extremum_writes_the_summary_entry(capsys, tmp_path):
    out = tmp_path / "run"
    rc, stdout, err = _run(["simulate", "--brace-optimizer", "extremum", "--duration", "1.0", "--period", "0.5",
                            "--load-schedule", "0:0,0.5:0.4", "--out", str(out), "--record-every", "100"], capsys)
    assert rc == 0, err
    summary = json.loads((out / "summary.json").read_text())
    bo = summary["brace_optimizer"]
    assert set(bo) == BRACE_OPTIMIZER_KEYS and bo["method"] == "extremum"
    assert len(bo["energy_per_period_J"]) == 2
    assert sum(bo["energy_per_period_J"]) == pytest.approx(summary["energy_J"], rel=ROUNDOFF_RTOL)
    assert bo["load_estimate_kg"][-1] == pytest.approx(0.4, rel=ESTIMATE_RTOL)
    assert json.loads((out / "online.json").read_text())["method"] == "extremum"
    assert "brace optimizer extremum" in stdout
    # Significant figures, not fixed decimals: each printed figure is the summary's to half a
    # unit of its 4th significant figure.
    target = re.search(r"final target \(([^)]*)\) m", stdout)[1].split(", ")
    for printed, value in zip(target, bo["final_brace_target_m"][0], strict=True):
        _assert_four_figures(printed, value)
    first, last = re.search(r"energy per period\s+first (\S+) J, last (\S+) J", stdout).groups()
    _assert_four_figures(first, bo["energy_per_period_J"][0])
    _assert_four_figures(last, bo["energy_per_period_J"][-1])
    _assert_four_figures(re.search(r"load estimate\s+last (\S+) kg", stdout)[1], bo["load_estimate_kg"][-1])
    assert "failed look-ahead candidates" not in stdout  # the extremum seeker has none


def _assert_four_figures(printed: str, value: float) -> None:
    half_unit = 0.5 * 10.0 ** (math.floor(math.log10(abs(value))) - 3) if value else 0.0
    assert abs(float(printed) - value) <= half_unit * (1 + 1e-12), (printed, value)
    assert printed != "-0" and not re.fullmatch(r"-?\d+\.\d*0", printed), printed  # no padded decimals


def test_failed_candidates_are_counted_by_reason():
    """The reasons the internal model gives (``Evaluation.failed``), counted without their
    amounts; the command line prints the total and the count of each."""
    from bracemj.cli.online import failed_candidates
    from bracemj.online.optimizers import failure_counts

    reasons = ("", "contact lost 0.120 s in the measured period", "rank(B) < p",
               "contact lost 0.045 s in the measured period", "MuJoCo warning", "")
    counts = failure_counts(reasons)
    assert counts == {"contact lost in the measured period": 2, "rank(B) < p": 1, "MuJoCo warning": 1}
    text = failed_candidates({"failed_candidates": 4, "failed_candidate_reasons": counts})
    assert text == ("4 failed look-ahead candidates (2 contact lost in the measured period, 1 rank(B) < p, "
                    "1 MuJoCo warning)")
    assert failed_candidates({"failed_candidates": 0, "failed_candidate_reasons": {}}) == \
        "0 failed look-ahead candidates"


def test_unknown_optimizer_is_refused_before_the_identification_phase(monkeypatch):
    """A robust case's identification costs 17 s of simulated excitation: bad input must not wait for it."""
    def no_identification(case):
        raise AssertionError("identification ran before the optimizer name was checked")
    monkeypatch.setattr("bracemj.online.run.identified", no_identification)
    with pytest.raises(CaseError, match="--brace-optimizer must be one of"):
        run_online(_case().replace(robust=True), optimizer="nope")
