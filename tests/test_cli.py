"""The `bracemj simulate` command: outputs, and one clear line with exit code 2 on bad input."""

import json
import subprocess
import sys

import pytest

from bracemj.cli import main


def _run(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--center", "3", "3"], "reachable distances"),
        (["--brace", "1.5"], "elbow at (1.5, 0) m"),
        (["--load", "-1"], "load_kg must be >= 0"),
        (["--load", "nan"], "load_kg must be finite"),
        (["--duration", "inf"], "duration_s must be finite"),
        (["--duration", "0"], "duration_s must be > 0"),
        (["--timestep", "0"], "timestep_s must be > 0"),
        (["--timestep", "-0.001"], "timestep_s must be > 0"),
        (["--hand0", "0.9"], "expected 2 arguments"),
        (["--bogus"], "unrecognized arguments: --bogus"),
        (["--load", "heavy"], "invalid float value"),
        (["--reducer-side", "gearbox"], "invalid choice"),
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, args, fragment):
    out_dir = tmp_path / "out"
    rc, _, err = _run(["simulate", "--duration", "0.1", "--out", str(out_dir), *args], capsys)
    assert rc == 2
    assert fragment in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("bracemj")
    assert not out_dir.exists()


def test_divergence_exit_1_names_time(tmp_path, capsys):
    out_dir = tmp_path / "out"
    # f_nd = 1e7 N asks for ~1e7 V: MuJoCo flags the control as huge and the run diverges.
    rc, _, err = _run(["simulate", "--duration", "0.5", "--force", "1e7", "--out", str(out_dir)], capsys)
    assert rc == 1
    assert "diverged by t = 0.0" in err and "mjWARN_BADQACC" in err and "Time = " in err
    assert len(err.strip().splitlines()) == 1
    assert not out_dir.exists()


def test_unusable_output_path_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc, _, err = _run(["simulate", "--duration", "0.05", "--out", str(blocker / "sub")], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "file" in err


def test_simulate_writes_outputs_and_json(tmp_path):
    out_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "bracemj", "simulate", "--duration", "0.5", "--out", str(out_dir), "--json"],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary == json.loads((out_dir / "summary.json").read_text())
    assert (out_dir / "timeseries.npz").is_file()
    assert summary["scenario"]["duration_s"] == 0.5


def test_human_summary(tmp_path, capsys):
    rc, out, _ = _run(["simulate", "--duration", "3.5", "--free", "--out", str(tmp_path / "f")], capsys)
    assert rc == 0
    assert "free arm" in out and "energy E_sum(T)" in out and "hand error after 3 s" in out
