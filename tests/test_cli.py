"""The `bracemj simulate` and `bracemj cases` commands: outputs, case options, and one clear
line with exit code 2 on bad input, before any work and with nothing written."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bracemj.core.case import load_case, shipped_cases
from bracemj.engine.simulate import simulate
from bracemj.errors import CaseError

#: Simulated time of runs that must be refused (short, so a miss is cheap) [s].
PROBE_DURATION_S = "0.1"


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--center", "3", "3"], "reachable distances"),
        (["--brace", "1.5"], "[[brace]] 'elbow' target_m at (1.5, 0) m is 1.5 m from the first joint"),
        # which input is out of reach, in the coordinates typed: |(0.9, 3) - (0.4, 0)| = 3.041 m > l3 + l4
        (["--center", "0.9", "3.0"], "the hand's start (trajectory.center_m) at (0.9, 3) m is 3.041 m from "
                                     "[[brace]] 'elbow' target_m at (0.4, 0) m; reachable distances are 0 to 1 m"),
        (["--hand0", "0.9", "3.0"], "the hand's start hand0_m at (0.9, 3) m is 3.041 m from"),
        (["--load", "-1"], "load_kg must be >= 0"),
        (["--load", "nan"], "load_kg must be finite"),
        (["--duration", "inf"], "duration_s must be finite"),
        (["--duration", "0"], "duration_s must be > 0"),
        (["--timestep", "0"], "timestep_s must be > 0"),
        (["--timestep", "-0.001"], "timestep_s must be > 0"),
        (["--hand0", "0.9"], "--hand0 takes Y Z or X Y Z"),
        (["--force", "10", "20"], "--force takes 1 value (one brace)"),
        (["--force", "-5"], "force_N must be >= 0"),
        (["--friction", "-0.1"], "friction must be >= 0"),
        (["--controller-friction", "1"], "controller_friction must be in [0, 1)"),
        (["--record-every", "0"], "--record-every must be >= 1"),
        (["--bogus"], "unrecognized arguments: --bogus (see 'bracemj simulate --help')"),
        (["--load", "heavy"], "invalid float value"),
        (["--reducer-side", "gearbox"], "invalid choice"),
        (["--case", "papr"], "no shipped case named 'papr' and no such file; did you mean 'paper'? shipped cases"),
        # abbreviations are off: a prefix of an option is not that option
        (["--dur", "1"], "unrecognized arguments: --dur"),
        (["--controlle", "paper"], "unrecognized arguments: --controlle"),
        (["--record", "2"], "unrecognized arguments: --record"),
        # a mistyped option names the closest one
        (["--duraton", "1"], "unrecognized arguments: --duraton 1; did you mean '--duration'?"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, cli_run, args, fragment):
    out_dir = tmp_path / "out"
    rc, _, err = cli_run(["simulate", "--duration", PROBE_DURATION_S, "--out", str(out_dir), *args])
    assert rc == 2, err
    assert fragment in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("bracemj")
    assert not out_dir.exists()


def test_empty_output_folder_is_refused(tmp_path, monkeypatch, cli_run):
    """``--out ''`` would write into the current folder: one line, exit 2, nothing written."""
    monkeypatch.chdir(tmp_path)
    rc, _, err = cli_run(["simulate", "--duration", PROBE_DURATION_S, "--out", ""])
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "--out" in err
    assert list(tmp_path.iterdir()) == []


def test_divergence_exit_1_names_time(tmp_path, cli_run):
    out_dir = tmp_path / "out"
    # f_nd = 1e7 N asks for ~1e7 V: MuJoCo flags the control as huge and the run diverges.
    rc, _, err = cli_run(["simulate", "--duration", "0.5", "--force", "1e7", "--out", str(out_dir)])
    assert rc == 1
    assert "diverged by t = 0.0" in err and "mjWARN_BADQACC" in err
    assert len(err.strip().splitlines()) == 1
    assert not out_dir.exists()


def test_unusable_output_path_is_one_line(tmp_path, cli_run):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc, _, err = cli_run(["simulate", "--duration", "0.05", "--out", str(blocker / "sub")])
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "file" in err


def test_simulate_writes_outputs_and_json(tmp_path):
    out_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "bracemj", "simulate", "--case", "paper", "--duration", "0.5", "--out", str(out_dir),
         "--json"],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary == json.loads((out_dir / "summary.json").read_text())
    assert summary["scenario"]["duration_s"] == 0.5 and summary["scenario"]["name"] == "paper"
    with np.load(out_dir / "timeseries.npz") as z:
        assert z["t_s"].shape == (500,)


def test_options_override_the_case(tmp_path, cli_run):
    """--force per brace, --friction on every surface, --brace lifted onto an inclined plane."""
    out = tmp_path / "six"
    rc, stdout, err = cli_run(["simulate", "--case", "six-link-two-braces", "--duration", "0.05", "--force", "12", "18",
                            "--friction", "0", "--json", "--out", str(out)])
    assert rc == 0, err
    braces = json.loads(stdout)["scenario"]["brace"]
    assert [b["force_N"] for b in braces] == [12.0, 18.0] and [b["friction"] for b in braces] == [0.0, 0.0]
    rc, stdout, err = cli_run(["simulate", "--case", "incline", "--duration", "0.05", "--brace", "0.45", "--json",
                            "--out", str(tmp_path / "incline")])
    assert rc == 0, err
    (b,) = json.loads(stdout)["scenario"]["brace"]
    n, p = np.asarray(b["normal"]), np.asarray(b["point_m"])
    assert b["target_m"][1] == 0.45 and abs(n @ (np.asarray(b["target_m"]) - p)) <= 1e-12
    assert math.isclose(b["target_m"][2], -n[1] / n[2] * 0.45, abs_tol=1e-12)


def test_human_summary(tmp_path, cli_run):
    rc, out, _ = cli_run(["simulate", "--duration", "3.5", "--free", "--out", str(tmp_path / "f")])
    assert rc == 0
    assert "free arm" in out and "energy E_sum(T)" in out and "hand error after 3 s" in out


def test_cases_lists_every_shipped_case(cli_run):
    rc, out, _ = cli_run(["cases"])
    assert rc == 0
    lines = out.strip().splitlines()
    assert [line.split()[0] for line in lines] == sorted(shipped_cases())
    for line in lines:
        case = load_case(line.split()[0])
        assert f"{len(case.joints)} joints" in line


@pytest.mark.parametrize("delay_s", [0.3, 1.5])  # during start-up (imports and parser ~0.5 s), during the run
def test_ctrl_c_exits_130_with_one_line_and_writes_nothing(delay_s, tmp_path):
    import os
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bracemj", "simulate", "--duration", "120", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(delay_s)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert (proc.returncode, err) == (130, "bracemj: interrupted\n")
    assert list(tmp_path.iterdir()) == []


def test_python_requirement_is_what_the_dependencies_need():
    """requires-python, ruff's target and the README's set-up line name the Python that the
    pinned MuJoCo line installs on (its own metadata), and no fallback for an older one is left."""
    import importlib.metadata
    import re
    import tomllib
    from pathlib import Path

    from packaging.specifiers import SpecifierSet

    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())
    ours = SpecifierSet(project["project"]["requires-python"])
    (lowest,) = [s.version for s in ours if s.operator == ">="]
    mujoco_needs = SpecifierSet(importlib.metadata.metadata("mujoco")["Requires-Python"])
    assert mujoco_needs.contains(lowest), f"requires-python allows {lowest}; mujoco needs {mujoco_needs}"
    assert project["tool"]["ruff"]["target-version"] == "py" + lowest.replace(".", "")
    assert not [d for d in project["project"]["dependencies"] if d.startswith("tomli")]
    (readme_version,) = re.findall(r"Python ≥ (\d+\.\d+)", (root / "README.md").read_text())
    assert readme_version == lowest


def test_a_closed_stdout_ends_quietly_with_141(tmp_path):
    """The reader of stdout gone before the summary is printed (``bracemj simulate | head -1``):
    no message, the shell's code of a process ended by SIGPIPE (128 + 13), the outputs written."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bracemj", "simulate", "--duration", "0.05", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # before the process can write: every write of its stdout fails
    err = proc.stderr.read()
    assert (proc.wait(timeout=120), err) == (128 + 13, "")
    assert (out / "summary.json").is_file()


def test_a_broken_mjcf_is_one_line(tmp_path, cli_run):
    """MuJoCo's parser message has several lines (the last one empty): one line, exit 2."""
    (tmp_path / "arm.xml").write_text('<mujoco><worldbody><body name="a"><joint name="j"/><geom size="0.1"/></body>'
                                      "</worldbody>\n<bogus/>\n</mujoco>\n")
    toml = (tmp_path / "case.toml")
    toml.write_text('name = "b"\nmjcf = "arm.xml"\nhand = "a"\njoints = ["j"]\nduration_s = 0.1\n'
                    "[trajectory]\ncenter_m = [0, 0, 0]\nradius_m = 0\n")
    rc, out, err = cli_run(["simulate", "--case", str(toml), "--out", str(tmp_path / "o")])
    assert (rc, out) == (2, "")
    assert err.endswith("\n") and err.count("\n") == 1 and "cannot parse" in err and "'bogus', line 2" in err


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_an_output_folder_the_system_refuses_says_why(tmp_path, cli_run):
    """/proc exists and looks writable to root, but procfs takes no new folders: the message says
    that (or, for another user, that it may not), not "No such file or directory"."""
    rc, _, err = cli_run(["simulate", "--duration", PROBE_DURATION_S, "--out", "/proc/bracemj_x/sub"])
    assert rc == 2 and err.count("\n") == 1 and "No such file" not in err
    why = ("/proc does not take new folders" if os.geteuid() == 0 else "no permission to make folders in /proc")
    assert f"--out /proc/bracemj_x/sub: cannot create the folder: {why}" in err


def _subparsers(parser):
    """Every (sub)command parser under ``parser``, by its prog."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield sub
                yield from _subparsers(sub)


def test_every_default_output_is_under_one_ignored_root():
    """The default --out of every command is bracemj_out or a folder in it, and git ignores it."""
    from bracemj.cli.main import OUT_ROOT, build_parser

    defaults = {sub.prog: action.default for sub in _subparsers(build_parser()) for action in sub._actions
                if "--out" in action.option_strings and isinstance(action.default, str)}
    assert {"bracemj simulate", "bracemj validate", "bracemj sweep", "bracemj study initial-values"} <= set(defaults)
    for prog, default in defaults.items():
        assert Path(default).parts[0] == OUT_ROOT, (prog, default)
    assert f"{OUT_ROOT}/" in (Path(__file__).resolve().parents[1] / ".gitignore").read_text().splitlines()


#: A planar arm of N hinges about x, links of 0.5 m along y; site "elbow" at the tip of link 2,
#: "hand" at the tip of the last link.
def _planar_arm_xml(n_joints: int) -> str:
    body = '<site name="hand" pos="0 0.5 0"/>'
    for k in reversed(range(n_joints)):
        elbow = '<site name="elbow" pos="0 0.5 0"/>' if k == 1 else ""
        body = (f'<body name="link{k + 1}" pos="0 {0.5 if k else 0} 0"><joint name="joint{k + 1}" axis="1 0 0"/>'
                f'<inertial pos="0 0.25 0" mass="1" diaginertia="0.02 1e-6 0.02"/>{elbow}{body}</body>')
    return f"<mujoco><worldbody>{body}</worldbody></mujoco>\n"


def _planar_case(folder, n_joints: int, *, hand_m: tuple[float, float]) -> str:
    (folder / "arm.xml").write_text(_planar_arm_xml(n_joints))
    joints = ", ".join(f'"joint{k + 1}"' for k in range(n_joints))
    (folder / "case.toml").write_text(
        f'name = "arm{n_joints}"\nmjcf = "arm.xml"\nhand = "hand"\njoints = [{joints}]\nduration_s = 0.1\n'
        f"[trajectory]\ncenter_m = [0.0, {hand_m[0]}, {hand_m[1]}]\nradius_m = 0.05\n"
        '[[brace]]\nsite = "elbow"\nsurface = "plane"\npoint_m = [0, 0.6, 0]\nnormal = [0, 0, 1]\nforce_N = 10\n'
        "target_m = [0, 0.6, 0]\n")
    return str(folder / "case.toml")


def test_an_arm_with_too_few_joints_is_refused_with_its_numbers(tmp_path, cli_run):
    """3 hinges in a plane, one brace: n - p = 2 dofs for the hand's 2 rows and the brace's 1
    tangential row (3): refused with those numbers, exit 2, nothing written. The same arm with
    4 hinges (3 >= 3) and the free 3-hinge arm (p = 0: 3 >= 3) are taken."""
    case = _planar_case(tmp_path, 3, hand_m=(0.9, 0.4))  # link 3 from the elbow target
    out = tmp_path / "out"
    rc, stdout, err = cli_run(["simulate", "--case", case, "--out", str(out)])
    assert (rc, stdout) == (2, "") and err.count("\n") == 1 and not out.exists()
    assert "3 - 1 = 2 < 2 (hand) + 1 (brace 'elbow') = 3; add 1 joint(s) or remove a brace" in err
    rc, _, err = cli_run(["simulate", "--case", case, "--free", "--out", str(out)])
    assert rc == 0, err
    with pytest.raises(CaseError, match=re.escape("3 - 1 = 2 < 2 (hand) + 1 (brace 'elbow') = 3")):
        simulate(load_case(case))   # the Python API refuses it too, before any step
    four = tmp_path / "four"
    four.mkdir()
    rc, _, err = cli_run(["simulate", "--case", _planar_case(four, 4, hand_m=(1.2, 0.3)), "--out", str(out)])
    assert rc == 0, err


def test_every_shipped_case_meets_the_rank_rule():
    from bracemj.core.model import build_model, check_task_rows

    for name in shipped_cases():
        case = load_case(name)
        check_task_rows(case, build_model(case))


def test_a_partly_unreachable_circle_says_which_part(cli_run, tmp_path):
    """--radius 0.6 on the paper's arm: the hand, l3 + l4 = 1 m from the elbow target (0.4, 0) m,
    reaches the circle point (0.9 + 0.6 cos wt, 0.5 + 0.6 sin wt) only where
    |(0.5 + 0.6 cos, 0.5 + 0.6 sin)|^2 = 0.86 + 0.6 (cos + sin) <= 1, i.e. out of reach while
    sqrt(2) sin(wt + 45 deg) > 0.14 / 0.6. Status unreachable (not contact-lost), the share and the
    times within the period to the 360 samples' resolution."""
    rc, out, err = cli_run(["simulate", "--radius", "0.6", "--duration", PROBE_DURATION_S, "--out", str(tmp_path)])
    assert rc == 0, err
    header, note = out.splitlines()[:2]
    assert header.endswith(": unreachable")
    period, resolution = 10.0, 10.0 / 360
    half = math.degrees(math.acos(0.14 / 0.6 / math.sqrt(2)))  # half-width of the arc about wt = 45 deg
    share = 2 * half / 360
    t_start, t_end = ((45 - half) % 360) / 360 * period, (45 + half) / 360 * period
    found = re.fullmatch(r"  unreachable: ([\d.]+) % of the hand's circle is beyond the reach of the links after "
                         r"brace 'elbow': in each 10 s period t = ([\d.]+)-([\d.]+) s \(across the period's end\), "
                         r"around \(0, ([\d.]+), ([\d.]+)\) m; the hand cannot follow it there", note)
    assert found, note
    assert abs(float(found[1]) / 100 - share) <= 2 / 360
    assert abs(float(found[2]) - t_start) <= 2 * resolution and abs(float(found[3]) - t_end) <= 2 * resolution
    middle = (0.9 + 0.6 * math.cos(math.radians(45)), 0.5 + 0.6 * math.sin(math.radians(45)))
    assert np.allclose([float(found[4]), float(found[5])], middle, atol=0.6 * 2 * math.pi / 360 + 1e-3)


@pytest.mark.parametrize(("value", "unit", "text"), [
    (2.8e-5, "m", "2.8e-05 m"),               # was "0.0000 m"
    (-0.0, "kg", "0 kg"),                      # never -0
    (-3.2e-6, "kg", "-3.2e-06 kg"),            # was "-0.0000 kg": the sign and size are shown
    (1931.1434828750066, "J", "1931 J"),
    (0.6194440092571217, "", "0.6194"),        # was 16 digits in the pusher header
    (30, "N", "30 N"),
    (None, "J", "n/a"),
])
def test_fmt_shows_significant_figures(value, unit, text):
    from bracemj.cli.text import fmt

    assert fmt(value, unit) == text


def test_fmt_keeps_four_significant_figures_at_every_scale():
    """|fmt(x) - x| <= 5e-4 |x| (half a unit in the 4th significant figure) from 1e-12 to 1e12."""
    from bracemj.cli.text import SIGNIFICANT_FIGURES, fmt

    rng = np.random.default_rng(18)
    for x in rng.choice([-1, 1], 500) * 10.0 ** rng.uniform(-12, 12, 500):
        assert abs(float(fmt(x)) - x) <= 0.5 * 10.0 ** (1 - SIGNIFICANT_FIGURES) * abs(x), x


def test_the_summary_never_rounds_a_figure_away(tmp_path, cli_run):
    """A 3.5 s run: no figure is printed as a run of zero decimals or as -0."""
    rc, out, err = cli_run(["simulate", "--duration", "3.5", "--case", "pusher", "--out", str(tmp_path)])
    assert rc == 0, err
    assert not re.search(r"-0(\.0+)?\b(?!\.\d*[1-9])", out) and not re.search(r"\b0\.0000\b", out), out
    assert re.search(r"centre \(0\.6194, -0\.6, -0\.04518\) m", out), out.splitlines()[0]


#: Size of the test's pseudo-terminal (rows, columns); tqdm hides a bar on a 0-row terminal.
TERMINAL_SIZE = (24, 100)


def _stderr_on_a_terminal(argv: list[str]) -> tuple[int, str]:
    """Run ``python -m bracemj ARGV`` with stderr on a pseudo-terminal: (exit code, what it drew)."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", *TERMINAL_SIZE, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "bracemj", *argv], stdout=subprocess.DEVNULL, stderr=follower)
    os.close(follower)
    drawn = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the process closed the terminal
            break
        if not chunk:
            break
        drawn += chunk
    os.close(leader)
    return proc.wait(timeout=120), drawn.decode(errors="replace")


@pytest.mark.slow
def test_simulate_shows_progress_on_a_terminal_only(tmp_path):
    """A terminal gets tqdm's bar (its description and a percentage); --no-progress and a
    stderr that is not a terminal get nothing."""
    args = ["simulate", "--duration", "2", "--out", str(tmp_path / "run")]
    rc, drawn = _stderr_on_a_terminal(args)
    assert rc == 0 and "simulate (simulated s):" in drawn and re.search(r"\d+%\|", drawn), drawn
    assert _stderr_on_a_terminal([*args, "--no-progress"]) == (0, "")
    proc = subprocess.run([sys.executable, "-m", "bracemj", *args], capture_output=True, text=True, check=False)
    assert (proc.returncode, proc.stderr) == (0, "")


def test_a_broken_pipe_elsewhere_is_an_error(monkeypatch, cli_run):
    """Only a closed stdout ends quietly: a broken connection of the work (stdout still open)
    is reported in one line."""
    from bracemj.cli import main as cli

    def broken(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli, "run_cases", broken)
    rc, _, err = cli_run(["cases"])
    assert (rc, err) == (2, "bracemj: error: Broken pipe\n")


def test_warnings_reach_stderr_as_one_line_each_and_every_compile_in_one(capsys):
    import warnings

    from bracemj.cli.text import warnings_to_stderr
    from bracemj.core.jit import CompileNotice
    from bracemj.errors import ContactLostWarning

    with warnings_to_stderr():
        warnings.warn(CompileNotice("the control law", 12.34), stacklevel=1)
        warnings.warn("contact lost at t = 1 s", ContactLostWarning, stacklevel=1)
        warnings.warn(CompileNotice("the summary's block fold", 1.0), stacklevel=1)
        warnings.warn("something else", UserWarning, stacklevel=1)
    assert capsys.readouterr().err.splitlines() == [
        "bracemj: warning: compiled the control law in 12.3 s and the summary's block fold in 1.0 s "
        "(once: numba caches them on disk)",
        "bracemj: warning: something else"]
