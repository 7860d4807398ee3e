"""Every bad input of every command: exit code 2, one line on stderr, nothing on stdout, nothing
written and no simulation started; the table of them in ``docs/errors.md`` is generated here.

Rewrite the table after a change of a message with::

    BRACEMJ_REGEN_DOCS=1 python -m pytest tests/test_bad_input_table.py
"""

from __future__ import annotations

import json
import os
import shlex
from pathlib import Path

import numpy as np
import pytest

from bracemj.cli import main as cli
from bracemj.core.case import load_case
from bracemj.core.files import cases_dir, mjcf_dir

#: The generated table.
ERRORS_MD = Path(__file__).resolve().parents[1] / "docs" / "errors.md"

#: Environment variable that makes the test rewrite ``docs/errors.md`` instead of comparing.
REGEN_ENV = "BRACEMJ_REGEN_DOCS"

#: Every bad input, as the arguments after ``bracemj``. Paths are relative to a scratch folder
#: holding the files of :func:`_scratch` (``a_file``, the bad case files, the run folders).
BAD_INPUTS: tuple[str, ...] = (
    # the top level
    "",
    "bogus",
    "--vers",
    # simulate: numbers, names, files, options
    "simulate --load -1",
    "simulate --load nan",
    "simulate --load heavy",
    "simulate --duration 0",
    "simulate --duration inf",
    "simulate --timestep 0",
    "simulate --timestep -0.001",
    "simulate --center 3 3",
    "simulate --radius 5",
    "simulate --load-schedule x",
    "simulate --center 1",
    "simulate --hand0 0.9",
    "simulate --brace 1.5",
    "simulate --force 10 20",
    "simulate --force -5",
    "simulate --friction -0.1",
    "simulate --controller-friction 1",
    "simulate --reducer-side gearbox",
    "simulate --force-law sticky",
    "simulate --case drum --force-law contact",
    "simulate --case six-link-two-braces --force-law contact --controller-friction 0.3",
    "simulate --case bad_force_law.toml",
    "simulate --controller optimal --force-law contact",
    "simulate --case bad_bandwidth.toml",
    "simulate --case bad_damping_ratio.toml",
    "simulate --case bad_brace_bandwidth.toml",
    "simulate --case bad_hand_error_bound.toml",
    "simulate --case bad_gravity_compensation.toml",
    "simulate --case gravity_compensation_optimal.toml",
    "simulate --controller bogus",
    "simulate --kp-hand -1",
    "simulate --kd-hand nan",
    "simulate --kp-brace -1",
    "simulate --kd-brace inf",
    "simulate --posture-kp -1",
    "simulate --posture-kd -1",
    "simulate --record-every 0",
    "simulate --brace-optimizer bogus",
    "simulate --case papr",
    "simulate --case missing.toml",
    "simulate --case broken.toml",
    "simulate --case unknown_key.toml",
    "simulate --case no_mjcf.toml",
    "simulate --case misspelt_key.toml",
    "simulate --case broken_mjcf.toml",
    "simulate --case three_joints.toml",
    "simulate --duraton 1",
    "simulate --out a_file",
    "simulate --out a_file/sub",
    "simulate --out ''",
    "simulate --bogus",
    "simulate --dur 1",
    "simulate --controlle paper",
    "simulate --record 2",
    # validate
    "validate --duration 1",
    "validate --friction 0.1",
    "validate --load -1",
    "validate --case papr",
    "validate --out a_file",
    "validate --out a_file/sub",
    "validate --qui",
    # render and view
    "render",
    "render --out a_file/clip.mp4",
    "render --out clip.mp4 --fps 0",
    "render --out clip.mp4 --width 641",
    "render --out clip.mp4 --quality ultra",
    "render --out clip.mp4 --load -1",
    "render --out clip.mp4 --fp 10",
    "render --out ''",
    "render --out clip.mp4 --camera nope",
    "render --out clip.mp4 --frames a_file",
    "view --load -1",
    "view --case papr",
    "view --wall-time -1",
    # sweep
    "sweep --loads a,b",
    "sweep --braces 0.2:1.0:1e-9",
    "sweep --forces -1",
    "sweep --workers 0",
    "sweep --batch-size 0",
    "sweep --max-runs 0",
    "sweep --case papr",
    "sweep --load 1",
    "sweep --out a_file",
    "sweep --out ''",
    "sweep --work 2",
    "sweep --vary no_such_field=1",
    "sweep --vary brace.force_N=-5",
    "sweep --vary force_N=10 --loads 0,1",
    # study
    "study",
    "study bogus",
    "study initial-values --duration 0",
    "study initial-values --case papr",
    "study initial-values --out a_file",
    "study initial-values --dur 1",
    # cases
    "cases extra",
    "cases --bogus",
    # plot
    "plot",
    "plot missing_run",
    "plot a_file",
    "plot empty_run",
    "plot corrupt_run",
    "plot run --out a_file",
    "plot run --out ''",
    "plot run --ou figs",
    # floor
    "floor --samples 4",
    "floor --samples 1",
    "floor --duration 2",
    "floor --load -1",
    "floor --out a_file",
    "floor --sampl 5",
    # identify
    "identify",
    "identify --out found --case missing_case",
    "identify --out found --duration -1",
    "identify --out found --duration 2",
    "identify --out a_file",
    "identify --out found --dur 5",
)

#: Functions that start the work of a command, or run in every step of every simulation (the
#: controller); bad input must be refused before any of them runs. Building the model and the
#: initial posture (IK) to check the case comes before them and is allowed.
WORK: tuple[tuple[str, str], ...] = (
    ("bracemj.law.controller", "PaperController.__call__"),
    ("bracemj.validate.suite", "run_all"),
    ("bracemj.studies.sweep.report", "sweep"),
    ("bracemj.studies.initial_values", "initial_values"),
    ("bracemj.studies.floor", "energy_floor"),
    ("bracemj.view.plot", "plot_run"),
    ("bracemj.view.viewer", "_open_display"),
    ("bracemj.engine.identify", "record_excitation"),
)


class WorkStarted(BaseException):
    """Raised by the stand-ins of :data:`WORK` (a BaseException, so no handler of the CLI hides it)."""


def _scratch(folder: Path) -> None:
    """The files the bad inputs name: a plain file, bad case files, and run folders for ``plot``."""
    (folder / "a_file").write_text("not a folder\n")
    (folder / "broken.toml").write_text("name = = 1\n")
    (folder / "unknown_key.toml").write_text('name = "u"\nbogus_key = 1\n')
    (folder / "no_mjcf.toml").write_text('name = "m"\nmjcf = "nowhere.xml"\n')
    paper = (cases_dir() / "paper.toml").read_text()
    (folder / "misspelt_key.toml").write_text(paper.replace("duration_s = 30.0", "duraton_s = 30.0"))
    (folder / "bad_force_law.toml").write_text(paper.replace("[[brace]]\n", '[[brace]]\nforce_law = "sticky"\n'))
    hand_kp = "kp_N_per_m = 300.0"
    (folder / "bad_bandwidth.toml").write_text(paper.replace(hand_kp, "bandwidth_Hz = 0\n" + hand_kp))
    (folder / "bad_damping_ratio.toml").write_text(paper.replace(hand_kp, "bandwidth_Hz = 2\ndamping_ratio = -1\n"
                                                                 + hand_kp))
    (folder / "bad_gravity_compensation.toml").write_text(paper.replace(hand_kp, "gravity_compensation = 1\n"
                                                                        + hand_kp))
    compensated = paper.replace(hand_kp, "gravity_compensation = true\n" + hand_kp)
    (folder / "gravity_compensation_optimal.toml").write_text(
        compensated.replace("[trajectory]", 'controller = "optimal"\n[trajectory]'))
    (folder / "bad_brace_bandwidth.toml").write_text(paper.replace("[[brace]]\n", "[[brace]]\nbandwidth_Hz = -3\n"))
    (folder / "bad_hand_error_bound.toml").write_text(paper.replace("timestep_s = 0.001", "timestep_s = 0.001\n"
                                                                    "hand_error_bound_m = 0"))
    (folder / "broken.xml").write_text("<mujoco><worldbody>\n<bogus/>\n</worldbody></mujoco>\n")
    (folder / "broken_mjcf.toml").write_text(paper.replace('mjcf = "bracemj:scene.xml"', 'mjcf = "broken.xml"'))
    # The paper's arm less its last joint: n - p = 3 - 1 < 2 hand rows + 1 tangential row.
    arm = (mjcf_dir() / "arm.xml").read_text()
    start = arm.index('<body name="link4"')
    end = arm.index("</body>", start) + len("</body>")
    arm = arm[:start] + '<site name="hand" pos="0 0.5 0"/>' + arm[end:]
    motor4 = '<dcmotor name="motor4" class="motor" joint="joint4"/>'
    (folder / "three_joint_arm.xml").write_text(arm.replace(motor4, ""))
    three = paper.replace('mjcf = "bracemj:scene.xml"', 'mjcf = "three_joint_arm.xml"')
    (folder / "three_joints.toml").write_text(three.replace('"joint3", "joint4"]', '"joint3"]').replace("q0_rad", "#"))
    (folder / "empty_run").mkdir()
    corrupt = folder / "corrupt_run"
    corrupt.mkdir()
    (corrupt / "timeseries.npz").write_bytes(b"not a zip file")
    (corrupt / "summary.json").write_text("{}")
    run = folder / "run"  # a readable run (two samples of zeros): only its --out is wrong
    run.mkdir()
    from bracemj.view.plot import REQUIRED_SERIES

    np.savez(run / "timeseries.npz", **{name: np.zeros((2, 1)) for name in REQUIRED_SERIES})
    scenario = load_case("paper").to_dict()
    (run / "summary.json").write_text(json.dumps({"scenario": scenario, "braces": []}))


def _refuse_work(monkeypatch) -> None:
    import importlib

    for module, name in WORK:
        def stand_in(*args, _where=f"{module}.{name}", **kwargs):
            raise WorkStarted(_where)

        owner = importlib.import_module(module)
        *path, attr = name.split(".")
        for part in path:
            owner = getattr(owner, part)
        monkeypatch.setattr(owner, attr, stand_in)


def _outcomes(folder: Path, capsys) -> list[tuple[str, int, str, str]]:
    """(command, exit code, stdout, stderr) of every bad input, run in ``folder``."""
    rows = []
    for line in BAD_INPUTS:
        try:
            rc = cli.main(shlex.split(line))
        except SystemExit as exc:  # argparse's own errors
            rc = exc.code
        except WorkStarted as exc:
            pytest.fail(f"'bracemj {line}' started {exc} before refusing the input")
        out, err = capsys.readouterr()
        rows.append((f"bracemj {line}".strip(), rc, out, err.replace(f"{folder}{os.sep}", "")))
    return rows


def _cell(text: str) -> str:
    return "`" + text.replace("|", "\\|").replace("`", "'") + "`"


def _markdown(rows: list[tuple[str, int, str, str]]) -> str:
    lines = [
        "# Bad input: every command's message",
        "",
        "Every bad input ends before any work with one line on stderr and exit code 2; nothing is",
        "written. Generated by `tests/test_bad_input_table.py` (do not edit by hand; after changing a",
        f"message run `{REGEN_ENV}=1 python -m pytest tests/test_bad_input_table.py`). Paths are relative",
        "to the folder the command runs in; `a_file` is a plain file, `*.toml` bad case files.",
        "",
        "| command | exit | message |",
        "|---|---|---|",
    ]
    lines += [f"| {_cell(cmd)} | {rc} | {_cell(err.strip())} |" for cmd, rc, _, err in rows]
    return "\n".join(lines) + "\n"


def test_every_bad_input_is_one_line_exit_2_and_the_table_is_current(tmp_path, monkeypatch, capsys):
    _scratch(tmp_path)
    monkeypatch.chdir(tmp_path)
    _refuse_work(monkeypatch)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    rows = _outcomes(tmp_path, capsys)
    for cmd, rc, out, err in rows:
        assert rc == cli.EXIT_BAD_INPUT, f"{cmd}: exit {rc}, stderr {err!r}"
        assert err.count("\n") == 1 and err.startswith("bracemj"), f"{cmd}: stderr {err!r}"
        assert out == "", f"{cmd}: stdout {out!r}"
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before, "bad input wrote something"
    text = _markdown(rows)
    if os.environ.get(REGEN_ENV) == "1":
        ERRORS_MD.write_text(text, encoding="utf-8")
    current = ERRORS_MD.read_text(encoding="utf-8") if ERRORS_MD.exists() else ""
    assert current == text, (f"{ERRORS_MD} is out of date: run "
                             f"'{REGEN_ENV}=1 python -m pytest tests/test_bad_input_table.py' to rewrite it")


#: (option, value, the table and key of ``Case.to_dict()`` it sets) of the gain options.
GAIN_OPTIONS = (
    ("--kp-hand", 410.0, "trajectory", "kp_N_per_m"),
    ("--kd-hand", 55.0, "trajectory", "kd_Ns_per_m"),
    ("--kp-brace", 220.0, "brace", "kp_N_per_m"),
    ("--kd-brace", 33.0, "brace", "kd_Ns_per_m"),
    ("--posture-kp", 4.0, "posture", "kp_Nm_per_rad"),
    ("--posture-kd", 0.5, "posture", "kd_Nms_per_rad"),
)


@pytest.mark.parametrize(("option", "value", "table", "key"), GAIN_OPTIONS, ids=[g[0] for g in GAIN_OPTIONS])
def test_gain_options_reach_the_case(option, value, table, key):
    """Each gain option sets its field (on every brace of a two-brace case) and nothing else."""
    name = "six-link-two-braces"
    case = cli.case_from_args(cli.build_parser().parse_args(["simulate", "--case", name, option, str(value)]))
    expected = load_case(name).to_dict()
    for entry in expected[table] if table == "brace" else [expected[table]]:
        assert entry[key] != value  # the case's own value differs, so the test can fail
        entry[key] = value
    assert case.to_dict() == expected
