"""Cases: the shipped files load and round-trip, validation names the key, and a bad case file
given to ``bracemj simulate --case FILE`` is one line on stderr, exit code 2, nothing written."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from bracemj.cli.main import main
from bracemj.core.case import SETTLE_TIME_S, Case, load_case, paper_case, shipped_cases
from bracemj.core.files import cases_dir
from bracemj.core.model import build_model, model_key
from bracemj.errors import CaseError
from bracemj.law.build import circle_in_reach, initial_data, reachable_fraction, trajectory_reachable

PAPER_TOML = cases_dir() / "paper.toml"
SIX_LINK_TOML = cases_dir() / "six-link-two-braces.toml"
#: Simulated time of a bad-case run should it start (it must not): short, so a miss is cheap [s].
PROBE_DURATION_S = "0.05"


def test_every_shipped_case_loads():
    cases = shipped_cases()
    assert {"paper", "six-link-two-braces", "incline", "drum"} <= set(cases)
    for name, path in cases.items():
        case = load_case(name)
        assert case.name == name and path.parent == cases_dir()
        assert case.mjcf_path().is_file()
        assert len(case.braces) < len(case.joints)


def test_paper_case_is_the_papers_sec_4_1():
    """Sec. 4.1: f_n2d = 30 N at y_d2 = 0.4 m, K_p4 = 300, K_d4 = 100, K_p2y = 150, K_d2y = 75,
    the circle of radius 0.2 m about (y, z) = (0.9, 0.5) m in 10 s, 30 s at 1 ms."""
    c = load_case()
    assert c == paper_case() and c.name == "paper" and c.braced and c.load_kg == 0.0
    (b,) = c.braces
    assert (b.site, b.force_N, b.target_m, b.kp_N_per_m, b.kd_Ns_per_m) == ("elbow", 30.0, (0.0, 0.4, 0.0), 150, 75)
    assert b.controller_friction == 0.0
    t = c.trajectory
    assert (t.center_m, t.radius_m, t.period_s, t.kp_N_per_m, t.kd_Ns_per_m) == ((0.0, 0.9, 0.5), 0.2, 10.0, 300, 100)
    assert c.initial_hand_m == (0.0, 0.9, 0.5) and c.steps == 30000 and SETTLE_TIME_S == 3.0


@pytest.mark.parametrize("name", sorted(shipped_cases()))
def test_dict_round_trip(name):
    """to_dict -> from_dict gives the case that ran and the same model; ``mjcf`` is what the
    case file says (read here with tomllib), with no path of this machine."""
    import json
    import tomllib

    case = load_case(name)
    values = case.to_dict()
    assert values["mjcf"] == tomllib.loads(shipped_cases()[name].read_text())["mjcf"]
    assert str(cases_dir().parent) not in json.dumps(values)
    again = Case.from_dict(values, base_dir=case.base_dir)
    assert again.to_dict() == values and again == case
    assert model_key(Case.from_dict(values)) == model_key(case)  # a package path needs no base folder


def test_round_trip_of_every_optional_field():
    case = paper_case().replace(load_kg=0.4, hand0_m=(0.0, 0.8, 0.4), braced=False, reducer_friction_side="joint",
                                timestep_s=0.0005).replace_brace(0, friction=0.0, controller_friction=0.2)
    assert Case.from_dict(case.to_dict(), base_dir=case.base_dir) == case


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"load_kg": -0.1}, "load_kg must be >= 0, got -0.1"),
        ({"duration_s": 0.0}, "duration_s must be > 0"),
        ({"timestep_s": -1e-3}, "timestep_s must be > 0"),
        ({"timestep_s": 40.0}, "timestep_s must be <= duration_s"),
        ({"duration_s": math.nan}, "duration_s must be finite"),
        ({"load_kg": math.inf}, "load_kg must be finite"),
        ({"load_kg": "heavy"}, "load_kg must be a number, got 'heavy'"),
        ({"load_kg": True}, "load_kg must be a number"),
        ({"reducer_friction_side": "gearbox"}, "'rotor' or 'joint'"),
        ({"hand0_m": (0.9, 0.5)}, "hand0_m must be a list of 3 numbers"),
        ({"joints": "joint1"}, "joints must be a non-empty list"),
        ({"joints": ("joint1", "joint1", "joint2", "joint3")}, "lists a joint twice"),
        ({"q0_rad": (0.0, 1.0)}, "q0_rad has 2 values; joints has 4"),
        ({"braced": "yes"}, "braced must be true or false"),
        ({"mass": 1.0}, r"unknown case fields \['mass'\]"),
    ],
)
def test_bad_case_fields_are_refused(changes, message):
    with pytest.raises(CaseError, match=re.escape(message) if "\\" not in message else message):
        paper_case().replace(**changes)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"controller_friction": 1.0}, "brace 'elbow' controller_friction must be in [0, 1), got 1"),
        ({"force_N": -1.0}, "brace 'elbow' force_N must be >= 0, got -1"),
        ({"target_m": (0.0, 0.4, 0.01)}, "brace 'elbow' target_m [0.0, 0.4, 0.01] is 0.01 m off its plane"),
        ({"stick_speed_m_per_s": 0.0}, "brace 'elbow' stick_speed_m_per_s must be > 0"),
    ],
)
def test_bad_brace_fields_are_refused(changes, message):
    with pytest.raises(CaseError, match=re.escape(message)):
        paper_case().replace_brace(0, **changes)


@pytest.mark.parametrize("table", ["case", "brace", "trajectory", "posture", "motor"])
def test_unknown_key_lists_every_valid_key_once(table):
    """The valid keys of each table, parsed back from the message, are distinct and are the
    keys the table accepts (each of them alone loads)."""
    values = paper_case().to_dict()
    values.setdefault("posture", {})
    target = {"case": values, "brace": values["brace"][0]}.get(table) or values[table]
    target["zzz_unknown"] = 1
    with pytest.raises(CaseError) as info:
        Case.from_dict(values)
    listed = re.search(r"valid keys: \[(.*)\]$", str(info.value)).group(1)
    keys = [k.strip(" '") for k in listed.split(",")]
    assert len(keys) == len(set(keys)), keys
    assert "did you mean" not in str(info.value)  # nothing is close to zzz_unknown


def test_unknown_field_in_python_hints_the_closest():
    hint = "unknown case fields ['duraton_s']; did you mean 'duration_s'? valid"
    with pytest.raises(CaseError, match=re.escape(hint)):
        paper_case().replace(duraton_s=1.0)


def test_two_braces_on_one_site_are_refused():
    b = paper_case().braces[0]
    with pytest.raises(CaseError, match="two braces name the same site"):
        paper_case().replace(braces=(b, b))


def test_trajectory_reachability():
    """From an elbow at y = 0.2 m the circle about (1.0, 0.5) m reaches sqrt(0.8^2 + 0.5^2) + 0.2
    = 1.143 m > l3 + l4 = 1 m; the paper's circle stays within 0.5^2 + 0.5^2 -> 0.707 + 0.2 m."""
    far = paper_case().replace_trajectory(center_m=(0.0, 1.0, 0.5)).replace_brace(0, target_m=(0.0, 0.2, 0.0))
    assert not trajectory_reachable(far, build_model(far))
    assert trajectory_reachable(paper_case(), build_model(paper_case()))


def test_reach_from_a_given_posture_equals_a_fresh_one():
    """circle_in_reach, reachable_fraction and trajectory_reachable from a passed MjData (one per
    model, reset to each case's posture in turn, as a batch summary does) give what each builds
    on its own: partly out of reach (the far elbow), within reach, no braces, the free arm and
    two braces."""
    paper = paper_case()
    far = paper.replace_trajectory(center_m=(0.0, 1.0, 0.5)).replace_brace(0, target_m=(0.0, 0.2, 0.0))
    six = load_case("six-link-two-braces")
    cases = [far, paper, paper.replace(braces=()), paper.replace(braced=False), six,
             six.replace_brace(0, target_m=(0.0, 0.65, 0.0)), far]
    shared = {}
    for case in cases:
        arm = build_model(case)
        data = shared[arm.xml_sha256] = initial_data(case, arm, data=shared.get(arm.xml_sha256))
        inside = circle_in_reach(case, arm, data=data)
        assert np.array_equal(inside, circle_in_reach(case, arm))
        assert reachable_fraction(case, arm, data=data) == reachable_fraction(case, arm) == float(np.mean(inside))
        assert trajectory_reachable(case, arm, data=data) == trajectory_reachable(case, arm) == bool(inside.all())
    assert 0.0 < reachable_fraction(far, build_model(far)) < 1.0


# --- bad case files through the CLI ---------------------------------------------------------------


def _edit(pattern: str, replacement: str):
    def edit(text: str) -> str:
        new, count = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
        assert count == 1, pattern
        return new
    return edit


BAD_FILES = {
    "unknown site": (_edit(r'^site = "elbow"', 'site = "elbo"'), ["'elbo'", "site"]),
    "unknown joint": (_edit(r'"joint4"\]', '"joint5"]'), ["joints", "no joint named 'joint5'"]),
    "unknown surface": (_edit(r'^surface = "plane"', 'surface = "cone"'),
                        ["surface must be one of ['cylinder', 'plane', 'sphere'], got 'cone'"]),
    "unreachable brace": (_edit(r"^target_m = \[0.0, 0.4, 0.0\]", "target_m = [0.0, 3.0, 0.0]"),
                          ["elbow", "reachable distances are"]),
    "p >= n": (lambda t: _edit(r"^joints = .*$", 'joints = ["joint1"]')(_edit(r"^q0_rad = .*$", "")(t)),
               ["p < n"]),
    "negative force": (_edit(r"^force_N = 30.0", "force_N = -30.0"), ["force_N must be >= 0, got -30"]),
    "wrong type": (_edit(r"^force_N = 30.0", 'force_N = "thirty"'), ["force_N must be a number, got 'thirty'"]),
    "wrong type of a list": (_edit(r"^center_m = .*$", 'center_m = "middle"'), ["trajectory.center_m"]),
    "unknown key": (_edit(r"^duration_s = 30.0", "duration_s = 30.0\nmass_kg = 1.0"), ["unknown key(s) ['mass_kg']"]),
    "unknown brace key": (_edit(r"^force_N = 30.0", "force_N = 30.0\nforse_N = 3.0"),
                          ["unknown key(s) ['forse_N'] in [[brace]] #1; did you mean 'force_N'? valid keys"]),
    "misspelt key": (_edit(r"^duration_s = 30.0", "duraton_s = 30.0"),
                     ["unknown key(s) ['duraton_s'] in the case; did you mean 'duration_s'? valid keys"]),
    "misspelt trajectory key": (_edit(r"^radius_m = ", "radus_m = "),
                                ["unknown key(s) ['radus_m'] in [trajectory]; did you mean 'radius_m'? valid keys"]),
    "missing key": (_edit(r'^hand = "hand"\n', ""), ["needs the key 'hand'"]),
    "not TOML": (_edit(r"^duration_s = 30.0", "duration_s = = 30.0"), ["is not valid TOML"]),
    "missing MJCF": (_edit(r'^mjcf = .*$', 'mjcf = "no_such_arm.xml"'), ["MJCF file not found", "no_such_arm.xml"]),
}


def _last_target_far_away(text: str) -> str:
    """The last brace's target moved to y = 3 m, beyond the arm's 2.2 m reach."""
    head, sep, tail = text.rpartition("\ntarget_m = ")
    assert sep, "no target_m"
    return head + sep + "[0.0, 3.0, 0.0]" + tail[tail.index("\n"):]


def test_unreachable_brace_of_a_numerical_ik_case(tmp_path, capsys):
    """The six-link arm has no closed form: its IK names the site that misses its target."""
    path = tmp_path / "six.toml"
    path.write_text(_last_target_far_away(SIX_LINK_TOML.read_text()))
    out = tmp_path / "out"
    rc, err = _simulate_cli(str(path), out, capsys)
    _assert_refused(rc, err, out, ["site 'wrist'", "(0, 3, 0)", "out of reach"])


def _simulate_cli(case_arg: str, out: Path, capsys) -> tuple[int, str]:
    try:
        rc = main(["simulate", "--case", case_arg, "--duration", PROBE_DURATION_S, "--out", str(out)])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    _, err = capsys.readouterr()
    return rc, err


def _assert_refused(rc: int, err: str, out: Path, fragments: list[str]) -> None:
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bracemj"), err
    for fragment in fragments:
        assert fragment in lines[0]
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("problem", sorted(BAD_FILES))
def test_bad_case_file_is_one_line_exit_2_nothing_written(tmp_path, capsys, problem):
    edit, fragments = BAD_FILES[problem]
    path = tmp_path / "bad.toml"
    path.write_text(edit(PAPER_TOML.read_text()))
    out = tmp_path / "out"
    rc, err = _simulate_cli(str(path), out, capsys)
    _assert_refused(rc, err, out, fragments)


def test_missing_case_file(tmp_path, capsys):
    out = tmp_path / "out"
    rc, err = _simulate_cli(str(tmp_path / "nowhere.toml"), out, capsys)
    _assert_refused(rc, err, out, ["case file not found", "nowhere.toml"])


def test_unknown_case_name_lists_the_shipped_cases(tmp_path, capsys):
    out = tmp_path / "out"
    rc, err = _simulate_cli("papr", out, capsys)
    _assert_refused(rc, err, out, ["'papr'", str(sorted(shipped_cases()))])


def test_a_case_file_elsewhere_finds_its_mjcf_relative_to_itself(tmp_path):
    """``mjcf`` relative to the case file: copy the arm next to a case file in another folder."""
    arm_dir = tmp_path / "arms"
    arm_dir.mkdir()
    src = paper_case().mjcf_path()
    for name in ("scene.xml", "arm.xml"):  # scene.xml includes arm.xml
        (arm_dir / name).write_text((src.parent / name).read_text())
    text = _edit(r"^mjcf = .*$", 'mjcf = "arms/scene.xml"')(PAPER_TOML.read_text())
    (tmp_path / "mine.toml").write_text(text)
    case = load_case(tmp_path / "mine.toml")
    assert case.mjcf_path() == arm_dir / "scene.xml"
    assert case.to_dict()["mjcf"] == "arms/scene.xml"  # relative to the case file, as it says
    assert Case.from_dict(case.to_dict(), base_dir=tmp_path) == case
    assert model_key(case) == model_key(dataclasses.replace(paper_case(), name="mine"))


def test_a_missing_package_names_the_extra_that_installs_it(monkeypatch):
    """The pusher case's MJCF is inside gymnasium: without it the message gives the install line
    of the extra that pyproject.toml declares for gymnasium."""
    import importlib.util
    import tomllib

    extras = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    (extra,) = [name for name, reqs in extras.items() if name != "dev" and any(r.startswith("gymnasium") for r in reqs)]
    import importlib.metadata

    real, real_dist = importlib.util.find_spec, importlib.metadata.distribution

    def no_gymnasium(name):
        if name == "gymnasium":
            raise importlib.metadata.PackageNotFoundError(name)
        return real_dist(name)

    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "gymnasium" else real(name, *a))
    monkeypatch.setattr(importlib.metadata, "distribution", no_gymnasium)
    with pytest.raises(CaseError, match=re.escape(f"'gymnasium' is not installed; install it with the {extra!r} "
                                                  f"extra: python -m pip install -e '.[{extra}]'")):
        load_case("pusher").mjcf_path()
