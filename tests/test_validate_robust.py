"""`bracemj validate` on arms that are not the paper's: a singular system is a reported result, joint
friction is in every identity, Pinocchio's parser failures are skipped with the reason, a quick run
that cannot decide a check says so, and the terminal says what was skipped.

Tolerances are the modules' (argued from physics there); the arms are variations of
tests/data/user_arm.xml written into the test's folder (joint friction, a site on the first link,
one link fewer) and the two Pinocchio test files in tests/data/pin/.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core import compat
from bracemj.core.case import Case, Trajectory, load_case
from bracemj.core.model import build_model
from bracemj.engine.loop import ClosedLoop
from bracemj.law.controller import eq1_normal_force
from bracemj.validate import common, dynamics, eq1, mujoco_contact, soft_contact, suite
from bracemj.validate.common import RUNS, Check, Section
from bracemj.validate.pinocchio_arm import INSTALL_HINT, pinocchio_available
from bracemj.validate.trace import record

DATA = Path(__file__).parent / "data"

#: Dry friction of each joint of the user arm [N m] (1-2 N m, as on comparable industrial arms).
FRICTIONLOSS_NM = {"shoulder": 2.0, "upper": 1.5, "elbow_j": 1.5, "fore": 1.0, "wrist_j": 1.0}


def _user_arm(tmp_path: Path, *, xml_edit=lambda s: s, toml_edit=lambda s: s) -> Path:
    """A copy of the user arm's MJCF and case file in ``tmp_path``, each edited; the case file's path."""
    (tmp_path / "user_arm.xml").write_text(xml_edit((DATA / "user_arm.xml").read_text()))
    (tmp_path / "user_arm.toml").write_text(toml_edit((DATA / "user_arm.toml").read_text()))
    return tmp_path / "user_arm.toml"


def _with_frictionloss(xml: str) -> str:
    for joint, loss in FRICTIONLOSS_NM.items():
        xml = xml.replace(f'<joint name="{joint}"/>', f'<joint name="{joint}" frictionloss="{loss}"/>')
    assert xml.count("frictionloss=") == len(FRICTIONLOSS_NM)
    return xml


@pytest.fixture(scope="module")
def friction_case(tmp_path_factory) -> Path:
    return _user_arm(tmp_path_factory.mktemp("friction"), xml_edit=_with_frictionloss)


# -- 1. a singular system is a reported result ------------------------------------------------------

def _first_link_brace(tmp_path: Path) -> Path:
    """The user arm braced at the tip of its first link, which only the shoulder moves: the normal row
    (vertical) moves, the tangent row (along x) cannot, so the normal + tangent form is singular
    while n - p = 4 >= hand 2 + tangential 1."""
    def xml(s: str) -> str:
        return s.replace('<geom fromto="0 0 0 0.35 0 0"/>', '<geom fromto="0 0 0 0.35 0 0"/>\n'
                         '      <site name="tip1" pos="0.35 0 0"/>', 1)

    def toml(s: str) -> str:
        s = s.replace('site = "knuckle"', 'site = "tip1"')
        return re.sub(r"(point_m|target_m) = \[0.55, 0.0, 0.0\]", r"\1 = [0.35, 0.0, 0.0]", s)

    return _user_arm(tmp_path, xml_edit=xml, toml_edit=toml)


def test_singular_tangential_form_is_a_reported_rank_not_a_crash(tmp_path):
    case = eq1.regime_cases(load_case(_first_link_brace(tmp_path)), quick=True)["sticking"].replace(duration_s=1.2)
    tr = record(case, tangential_rows=True)
    rows = tr.fnt_mujoco_N.shape[1]
    recorded = tr.a_nt_rank >= 0
    assert recorded.any() and (tr.a_nt_rank[recorded] == rows - 1).all()  # the tangent row cannot move
    assert np.isnan(tr.fnt_pred_N[recorded]).all()
    checks = {c.name: c for c in eq1.sticking(tr, settle_s=1.0)[0]}
    assert checks["eq1.sticking.tangential.rank_min"].value == rows - 1
    assert checks["eq1.sticking.tangential.rank_min"].tolerance is None  # a reported figure
    assert checks["eq1.sticking.normal_only.identity_N"].passed  # the paper's form still checks


def test_a_family_that_stops_is_its_failed_check_and_the_others_run(monkeypatch):
    done = Section("x", "x", (), (Check("x.ok", "", 0.0, "-", tolerance=1.0),))

    def singular(*_args, **_kw):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(eq1, "record_regimes", lambda case, *, quick: {})
    monkeypatch.setattr(eq1, "run", singular)
    for module in (soft_contact, suite.energy_balance, dynamics):
        monkeypatch.setattr(module, "run", lambda *_a, **_k: done)
    sections, _ = suite.run_all(load_case("paper"), quick=True)
    assert [s.key for s in sections] == ["eq1", "x", "x", "x"]
    (stop,) = sections[0].checks
    assert stop.name == "eq1.completed" and stop.passed is False and "Singular matrix" in stop.description


# -- 4. every generalized force MuJoCo applies --------------------------------------------------------

def test_joint_friction_is_in_eq1_and_without_it_eq1_misses(friction_case):
    """Frictionless table, dry joint friction 1-2 N m: Eq. 1 from qfrc_actuator alone misses MuJoCo's
    force by more than 1e-3 f_nd; with the friction rows' J^T f it is back within 1e-3 f_nd."""
    case = eq1.regime_cases(load_case(friction_case), quick=True)["frictionless"]
    loop = ClosedLoop(build_model(case), case)
    m, d = loop.arm.model, loop.data
    settle = RUNS[True]["settle_s"]
    loss = np.array([FRICTIONLOSS_NM[m.joint(int(m.dof_jntid[i])).name] for i in range(m.nv)])
    with_q, without_q, saturated = [], [], 0
    for _ in range(case.steps):
        loop.step()
        q_j = mujoco_contact.joint_side_force(m, d)
        # Independent of the row bookkeeping: a dof's dry friction lies within +-frictionloss.
        assert (np.abs(q_j) <= loss * (1 + 1e-12)).all()
        saturated += int(np.any(np.abs(q_j) == loss))
        c = mujoco_contact.active_contact(d, loop.arm.braces[0])
        if d.time - case.timestep_s < settle or c is None:
            continue
        fn = compat.contact_force(m, d, c)[0]
        with_q.append(fn - eq1_normal_force(loop.command, applied_torque_Nm=(d.qfrc_actuator + q_j)[None])[0, 0])
        without_q.append(fn - eq1_normal_force(loop.command, applied_torque_Nm=d.qfrc_actuator[None])[0, 0])
        assert loop.eq1_normal_force()[0] == pytest.approx(fn - with_q[-1], rel=1e-12)   # the engine's Eq. 1 has it
    f_nd = case.braces[0].force_N
    assert saturated > 0  # some joint slips: its friction is at the bound
    assert np.max(np.abs(with_q)) <= eq1.SOFT_FRACTION_TOL * f_nd
    assert np.max(np.abs(without_q)) > eq1.SOFT_FRACTION_TOL * f_nd


@pytest.mark.slow
def test_validate_quick_passes_with_joint_friction(friction_case, tmp_path):
    out = tmp_path / "v"
    assert main(["validate", "--case", str(friction_case), "--quick", "--out", str(out)]) == 0
    checks = {c["name"]: c for c in json.loads((out / "validation.json").read_text())["checks"]}
    assert all(c["passed"] is not False for c in checks.values())
    # The identities and reconstructions hold to the tolerance they have without friction.
    for name in ("eq1.frictionless.identity_N", "eq1.sticking.normal_only.identity_N",
                 "soft.reconstruction.frictionless.knuckle_N", "soft.reconstruction.sticking.knuckle_N"):
        assert checks[name]["passed"] is True, name


# -- 5. Pinocchio on any MJCF MuJoCo compiles ----------------------------------------------------------

def _pin_case(scene: str, prefix: str = "") -> Case:
    return Case(name=scene, mjcf=str(DATA / "pin" / scene), hand=f"{prefix}tool",
                joints=tuple(f"{prefix}j{i}" for i in (1, 2, 3)), duration_s=1.0,
                trajectory=Trajectory(center_m=(0.75, 0.0, 0.25), radius_m=0.05, normal=(0.0, 1.0, 0.0)))


@pytest.mark.parametrize(("scene", "prefix", "why"), [
    ("include_scene.xml", "", "IndexError"),   # two top-level <default> once the include is inlined
    ("attach_scene.xml", "arm_", "<attach>"),  # Pinocchio's parser drops the attached model
])
def test_pinocchio_parser_failures_are_skipped_and_the_compiled_tree_checks(scene, prefix, why):
    reason = pinocchio_available()
    if reason is not None:
        pytest.skip(reason)
    section = dynamics.run(_pin_case(scene, prefix), quick=True, traces={})
    skipped = {pattern: (count, text) for pattern, count, text in section.skipped_checks}
    assert set(skipped) == {"dynamics.pin.*"}
    count, text = skipped["dynamics.pin.*"]
    assert why in text and "dynamics.pin_tree.* (Pinocchio built from MuJoCo's compiled model) ran instead" in text
    tree = [c for c in section.checks if c.name.startswith("dynamics.pin_tree.")]
    assert len(tree) == count and all(c.passed for c in tree)
    assert not [c for c in section.checks if c.name.startswith("dynamics.pin.")]


def test_skipped_pinocchio_checks_are_counted_as_the_rows_they_stand_for(monkeypatch):
    case = load_case("paper")
    if pinocchio_available() is not None:
        pytest.skip("needs Pinocchio for the rows to count")
    ran = dynamics.run(case, quick=True, traces={})
    monkeypatch.setattr(dynamics, "pinocchio_available", lambda: f"Pinocchio is not installed (test); {INSTALL_HINT}")
    skipped = dynamics.run(case, quick=True, traces={})
    counts = {pattern: count for pattern, count, _ in skipped.skipped_checks}
    for source, prefix in dynamics.PIN_PREFIX.items():
        assert counts[f"{prefix}.*"] == sum(1 for c in ran.checks if c.name.startswith(prefix + ".")), source


# -- 2./3. undecided and skipped checks on the terminal ---------------------------------------------

def _point(disc: np.ndarray, h: float = 0.001, start: float = 1.0) -> soft_contact.StudyPoint:
    t = start + h * np.arange(disc.size)
    return soft_contact.StudyPoint(t, np.zeros((disc.size, 1)), disc[:, None], h)


def test_a_reduction_the_quick_window_cannot_decide_is_undecided():
    block = 0.2
    steps = round(block / 0.001)
    default = _point(np.ones(5 * steps))
    every = _point(np.full(5 * steps, 0.5))
    one_off = _point(np.concatenate([np.full(4 * steps, 0.5), np.full(steps, 3.0)]))
    kw = {"settle_s": 1.0, "block_s": block}
    assert soft_contact.reduction("r", "", default, every, quick=True, **kw).passed is True
    # RMS of (0.5, 0.5, 0.5, 0.5, 3) is 1.38 > 1: the whole window would fail, one block disagrees.
    mixed = soft_contact.reduction("r", "", default, one_off, quick=True, **kw)
    assert mixed.passed is None and "rerun without --quick" in mixed.undecided
    assert soft_contact.reduction("r", "", default, one_off, quick=False, **kw).passed is False
    short = soft_contact.reduction("r", "", _point(np.ones(3 * steps)), _point(np.full(3 * steps, 0.5)),
                                   quick=True, **kw)
    assert short.passed is None  # three blocks: a chance agreement is 1/4 likely


def test_four_link_arm_at_2_ms_is_not_failed_by_the_quick_run(tmp_path):
    """The user arm without its last link, at its file's 2 ms step: the quick window's blocks disagree
    on the stiffness and impedance reductions (a quick FAIL, a full pass), which are then
    undecided, not failed."""
    def xml(s: str) -> str:
        s = re.sub(r'\s*<body name="hand_link".*?</body>', "", s, flags=re.S)
        s = s.replace('<geom fromto="0 0 0 0.4 0 0"/>', '<geom fromto="0 0 0 0.4 0 0"/>\n'
                      '            <site name="tool" pos="0.4 0 0"/>')
        return re.sub(r'.*wrist_servo.*\n', "", s)

    def toml(s: str) -> str:
        s = s.replace('"fore", "wrist_j"]', '"fore"]').replace("[1.0, 0.0, 0.4]", "[0.95, 0.0, 0.35]")
        return s.replace("duration_s = 4.0", "duration_s = 4.0\ntimestep_s = 0.002")

    case = load_case(_user_arm(tmp_path, xml_edit=xml, toml_edit=toml))
    assert len(case.joints) == 4
    base = record(eq1.regime_cases(case, quick=True)["frictionless"], reconstruction=True, discrete_rigid=True)
    checks = {c.name: c for c in soft_contact.convergence(base, quick=True)[0]}
    for name in ("soft.stiffness.reduction", "soft.impedance.reduction"):
        assert checks[name].passed is not False, (name, checks[name].value)


def test_terminal_names_undecided_and_skipped_checks(tmp_path, monkeypatch, capsys):
    why = f"Pinocchio is not installed (test); {INSTALL_HINT}"
    section = Section("dynamics", "d", (), (
        Check("d.ok", "", 0.0, "-", tolerance=1.0),
        Check("d.open", "", 2.0, "-", tolerance=1.0, undecided="too short; rerun without --quick"),
    ), skipped_checks=(("dynamics.pin.*", 9, why), ("dynamics.pin_tree.*", 8, why)))
    monkeypatch.setattr(suite, "run_all", lambda case, *, quick, progress=None: ([section], 0.0))
    assert main(["validate", "--quick", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "UNDECIDED d.open: too short; rerun without --quick" in out
    assert f"SKIPPED 9 check(s) dynamics.pin.*: {why}" in out
    assert "python -m pip install -e '.[validation]'" in out
    assert "case paper: 1/1 checks pass, 1 undecided (rerun without --quick), 17 skipped" in out
    doc = json.loads((tmp_path / "o" / "validation.json").read_text())
    assert doc["passed"] and doc["undecided"] == {"d.open": "too short; rerun without --quick"}
    page = (tmp_path / "o" / "report.html").read_text()
    assert "undecided" in page and "9 check(s) <code>dynamics.pin.*</code> skipped" in page


def test_undecided_check_neither_passes_nor_fails():
    c = common.Check("a", "", 5.0, "-", tolerance=1.0, undecided="rerun without --quick")
    assert c.passed is None and c.is_check and c.to_dict()["undecided"] == "rerun without --quick"


# -- 6. the normal-force panels show the start-up or say what they clip -----------------------------

def _force_panel(curve: np.ndarray):
    import types

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = types.SimpleNamespace(t_s=np.linspace(0.0, 1.0, curve.size), force_N=np.array([30.0]))
    fig, ax = plt.subplots()
    ax.plot(tr.t_s, curve, label="f")
    eq1._force_axes(ax, tr, curve[:, None])
    texts = [t.get_text() for t in ax.texts]
    plt.close(fig)
    return ax.get_ylim(), texts


def test_force_axis_shows_the_start_up_and_says_what_it_clips():
    startup = np.concatenate([np.linspace(0.0, 45.0, 50), np.full(950, 30.0)])  # from 0 to 1.5 f_nd
    (low, high), texts = _force_panel(startup)
    assert low <= 0.0 and high >= 45.0 and texts == []
    spike = startup.copy()
    spike[10] = 500.0  # far beyond 2 f_nd: clipped, and the axis says so
    (low, high), texts = _force_panel(spike)
    assert high < 500.0 and len(texts) == 1 and "500" in texts[0] and "clipped" in texts[0]
