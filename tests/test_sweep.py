"""The sweep: grids over cases, bad input, CSV schema, cache, resume after a kill, optima, Dask."""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from bracemj.cli import sweep as cli_sweep
from bracemj.cli.main import build_parser, main
from bracemj.core.case import load_case, paper_case
from bracemj.core.files import mjcf_dir
from bracemj.engine.simulate import simulate
from bracemj.errors import BracemjError, CaseError, ContactLostWarning
from bracemj.studies.sweep import (
    STATUSES,
    Grid,
    GridOptimum,
    SweepCancelled,
    csv_columns,
    grid_optima,
    parse_values,
    read_csv,
    run_sweep,
    sweep,
    sweep_status,
    true_optima,
)
from bracemj.studies.sweep.optimum import optimized_curves
from bracemj.studies.sweep.paper import PAPER_BRACES_M, PAPER_CENTERS_Y_M, PAPER_LOADS_KG
from bracemj.studies.sweep.table import csv_text
from bracemj.studies.sweep.vary_report import vary_sweep

#: Just past the 3 s settling time: E*_sum has a window, runs stay short.
SHORT_S = 3.2
#: The batched engine and the single run agree to this relative difference on a run's
#: figures (``tests/test_batch.py``: equal formulas evaluated in a different order).
ENGINES_RTOL = 1e-9

#: Round-off of a point computed two ways from terms of order 1 m [m] (a few ulps of 1).
ROUND_OFF_M = 1e-14

SHORT = paper_case().replace(duration_s=SHORT_S)
SMALL = Grid(base=SHORT, loads_kg=(0.0, 0.4), centers_y_m=(0.9,), braces_y_m=(0.4, 0.6, 0.9))


def test_parse_values_lists_and_inclusive_ranges():
    assert parse_values("0,0.2,1.2", name="x") == (0.0, 0.2, 1.2)
    braces = parse_values("0.2:1.0:0.05", name="x")
    assert braces == PAPER_BRACES_M and len(braces) == 17 and braces[-1] == 1.0
    assert parse_values("0:1.2:0.2", name="x") == (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    assert parse_values("0.5:0.5:0.1", name="x") == (0.5,)


@pytest.mark.parametrize(("text", "reason"), [
    ("", "is empty"),
    ("1.0:0.2:0.05", "is reversed"),
    ("0.2:1.0:0", "must be > 0"),
    ("0.2:1.0:-0.1", "must be > 0"),
    ("a,b", "cannot read"),
    ("0.2:1.0", "cannot read"),
    ("0.2,0.2", "repeats a value"),
    ("nan", "cannot read"),
    ("0.2:1.0:1e-9", "more than the limit"),   # 800 million values: refused before they are made
])
def test_parse_values_rejects(text, reason):
    with pytest.raises(CaseError, match=f"--braces.*{reason}"):
        parse_values(text, name="--braces")


def test_paper_grid_is_fig_9_in_csv_order():
    """357 runs, load-major, then centre, then bracing position; each run's elbow target on the
    table at y_d2, the hand starting at its centre."""
    cases = Grid().cases()
    assert len(cases) == len(PAPER_LOADS_KG) * len(PAPER_CENTERS_Y_M) * len(PAPER_BRACES_M) == 357
    expected = [(m, yc, yb) for m in PAPER_LOADS_KG for yc in PAPER_CENTERS_Y_M for yb in PAPER_BRACES_M]
    got = [(c.load_kg, c.trajectory.center_m[1], c.braces[0].target_m[1]) for c in cases]
    assert got == expected
    assert all(c.braces[0].target_m[2] == 0.0 and c.trajectory.center_m[2] == 0.5 for c in cases)
    assert all(c.hand0_m is None and c.braces[0].force_N == 30.0 for c in cases)


def test_brace_positions_are_lifted_onto_the_surface():
    """On the incline (a plane through p with normal n) the target at (0, y) sits at the height
    the plane equation n . (r - p) = 0 gives, z = p_z - n_y (y - p_y) / n_z, about y tan 15 deg."""
    incline = load_case("incline")
    (case,) = Grid.for_case(incline).cases()  # another case: its own point, one run
    assert case.braces[0].target_m == pytest.approx(incline.braces[0].target_m, abs=ROUND_OFF_M)
    p, n = incline.braces[0].surface.point_m, incline.braces[0].surface.normal
    grid = Grid(base=incline, loads_kg=(0.0,), centers_y_m=(0.9,), braces_y_m=(0.3, 0.6))
    for c, y in zip(grid.cases(), (0.3, 0.6), strict=True):
        assert c.braces[0].target_m == pytest.approx((0.0, y, p[2] - n[1] * (y - p[1]) / n[2]), abs=ROUND_OFF_M)
        # The case file gives p to 14 digits: the plane passes within ~1e-14 m of the origin.
        assert c.braces[0].target_m[2] == pytest.approx(y * math.tan(math.radians(15.0)), abs=1e-12)


def test_forces_set_every_brace():
    two = load_case("six-link-two-braces")
    grid = Grid(base=two, loads_kg=(0.0,), centers_y_m=(1.5,), center_z_m=0.3, braces_y_m=(0.6,), forces_N=(10, 20))
    assert [[b.force_N for b in c.braces] for c in grid.cases()] == [[10.0, 10.0], [20.0, 20.0]]


def test_a_grid_point_is_the_base_case_with_its_fields_replaced():
    """``case_at`` is the base case with the load, the centre, the first brace's target (lifted
    onto its surface) and every brace's force replaced, as the case's replace methods give it."""
    base = load_case("six-link-two-braces").replace(hand0_m=(0.0, 1.5, 0.35))
    grid = Grid(base=base, loads_kg=(0.5,), centers_y_m=(1.5,), braces_y_m=(0.6,), center_z_m=0.35)
    expected = (base.replace(load_kg=0.5, hand0_m=None).replace_trajectory(center_m=(0.0, 1.5, 0.35))
                .replace_brace(0, target_m=(0.0, 0.6, 0.0)))
    assert grid.case_at(force_N=None, load_kg=0.5, center_y_m=1.5, brace_y_m=0.6) == expected
    forced = expected.replace_brace(0, force_N=12.0).replace_brace(1, force_N=12.0)
    assert grid.case_at(force_N=12.0, load_kg=0.5, center_y_m=1.5, brace_y_m=0.6) == forced


def test_sweep_cancelled_is_a_package_error():
    assert issubclass(SweepCancelled, BracemjError)


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--loads", ""], "--loads is empty"),
    (["--braces", "1.0:0.2:0.05"], "is reversed"),
    (["--braces", "0.2:1.0:1e-9"], "more than the limit"),
    (["--max-runs", "100"], "357 runs, more than the limit of 100"),
    (["--centers-y", "3.0"], "reachable distances"),          # unreachable centre
    (["--braces", "1.5"], "reachable distances"),             # unreachable elbow
    (["--loads=-0.2,0.4"], "hand loads must be >= 0 kg"),
    (["--forces", "-5"], "force_N must be >= 0"),
    (["--friction", "-1"], "friction must be >= 0"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--duration", "-1"], "duration_s must be > 0"),
    (["--case", "no-such-case"], "no shipped case named"),
    (["--out", ""], "--out must name a folder"),
    (["--load", "0.2"], "unrecognized arguments: --load"),    # no prefix matching of --loads
    (["--case", "paper", "--free"], "unrecognized arguments: --free"),
    (["--vary", "no_such_field=1"], "unknown case field 'no_such_field'; valid: duration_s, "),
    (["--vary", "brace.force_N=-5,10"], "brace 'elbow' force_N must be >= 0, got -5"),
    (["--vary", "braced=0,1"], "braced is a bool field, not a number"),
    (["--vary", "controller=1"], "controller is a str field, not a number"),
    (["--vary", "kp_N_per_m=1"], "ambiguous; give one of trajectory.kp_N_per_m, brace.kp_N_per_m"),
    (["--vary", "force_N"], "give FIELD=LIST"),
    (["--vary", "force_N=30:10:5"], "is reversed"),
    (["--vary", "force_N=10,20", "--vary", "brace[0].force_N=5"], "set the same field"),
    (["--vary", "force_N=1:100:1", "--vary", "load_kg=0:1:0.1", "--max-runs", "1000"],
     "the --vary grid has 1100 runs, more than the limit of 1000"),
    (["--duration", "1", "--vary", "timestep_s=2"], "timestep_s must be <= duration_s (1 s)"),
    (["--vary", "force_N=10", "--loads", "0"], "--vary replaces the grid options; drop --loads"),
    (["--vary", "load_kg=0,0.2", "--with", "brace.force_N=10"],
     "--with brace.force_N has 1 values and --vary load_kg 2"),
    (["--with", "force_N=10"], "--with force_N=10: give it after the --vary it moves with"),
    (["--vary", "load_kg=0,0.2", "--with", "load_kg=0.1,0.3"], "set the same field"),
    (["--vary", "frce_N=10"], "unknown case field 'frce_N'; did you mean 'force_N'?"),
    (["--vary", "brace.elbw.force_N=10"], "did you mean 'brace.elbow.force_N'?"),
])
def test_bad_sweep_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, monkeypatch, argv, fragment):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    try:
        code = main(["sweep", "--out", str(out), *argv, "--no-progress"])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("bracemj") and fragment in err[-1], err
    assert len([line for line in err if "error" in line]) == 1
    assert not out.exists() and not list(tmp_path.iterdir())


def test_unreachable_dask_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed", reason="the 'dask' extra (dask[distributed]) is not installed")
    monkeypatch.setattr(cli_sweep, "DASK_CONNECT_TIMEOUT_S", 0.5)
    code = main(["sweep", "--loads", "0", "--centers-y", "0.9", "--braces", "0.4", "--duration", "0.01",
                 "--dask", "tcp://127.0.0.1:1", "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 2
    assert "--dask: no Dask scheduler answered at 'tcp://127.0.0.1:1' within 0.5 s" in capsys.readouterr().err


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("small")
    report = sweep(SMALL, out_dir=out, optimize=False, progress=False)
    return out, report


def test_csv_schema_and_rows(small_sweep):
    out, report = small_sweep
    rows = read_csv(out / "sweep.csv")
    header = (out / "sweep.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["load_kg", "center_y_m", "center_z_m", "brace_y_m", "energy_after_3s_J", "energy_J", "status"]
    assert tuple(header) == csv_columns(4) and "energy_motor4_J" in header and "energy_motor5_J" not in header
    assert len(rows) == SMALL.size == 6
    assert {r["status"] for r in rows} <= set(STATUSES)
    assert [(float(r["load_kg"]), float(r["brace_y_m"])) for r in rows] == [
        (m, y) for m in SMALL.loads_kg for y in SMALL.braces_y_m]
    names = {p.name for p in report.files}
    assert names == {"sweep.csv", "energy_M0.0.png", "energy_M0.4.png", "summary.md", "summary.json"}


def test_a_sweep_row_is_the_single_run_of_that_grid_point(small_sweep):
    """The run at (M = 0.4 kg, y_c = 0.9 m, y_d2 = 0.6 m), built by hand from the paper's case and
    run by the single-run engine, gives the row's energies and status."""
    out, _ = small_sweep
    row = next(r for r in read_csv(out / "sweep.csv") if r["load_kg"] == "0.4" and r["brace_y_m"] == "0.6")
    case = paper_case().replace(duration_s=SHORT_S, load_kg=0.4).replace_brace(0, target_m=(0.0, 0.6, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)  # the row records it as run_status
        summary = simulate(case).summary
    for key in ("energy_after_3s_J", "energy_J", "hand_error_max_after_3s_m"):
        assert float(row[key]) == pytest.approx(getattr(summary, key), rel=ENGINES_RTOL, abs=0), key
    assert row["run_status"] == summary.status


def test_summary_optima_are_the_csv_minima(small_sweep):
    """summary.json's grid optimum of each curve is the least E* among the curve's ok rows of
    sweep.csv (read back as text), and its spread the difference of their extremes."""
    out, _ = small_sweep
    table = json.loads((out / "summary.json").read_text())
    rows = read_csv(out / "sweep.csv")
    for c in table["comparison"]:
        ok = [r for r in rows if float(r["load_kg"]) == c["load_kg"] and r["status"] == "ok"]
        energies = [float(r["energy_after_3s_J"]) for r in ok]
        best = ok[int(np.argmin(energies))]
        assert c["grid_S_m"] == pytest.approx(0.9 - float(best["brace_y_m"]), abs=1e-12)
        assert c["grid_min_energy_after_3s_J"] == min(energies)
        assert c["spread_J"] == max(energies) - min(energies)
        assert c["paper_S_m"] is None  # 3.2 s runs are not the paper's 30 s case
    assert table["compared_with_paper"] is False


def test_rerun_uses_cache_and_detects_corrupt_and_foreign_entries(small_sweep, tmp_path):
    out, report = small_sweep
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    cache = work / "cache"
    again = run_sweep(SMALL.cases(), cache_dir=cache, progress=False)
    assert again.computed == 0 and again.summaries == report.run.summaries
    k0, k1, k2 = report.run.keys[:3]
    (cache / f"{k0}.json").write_text((cache / f"{k0}.json").read_text()[:100])      # truncated
    shutil.copy(cache / f"{k2}.json", cache / f"{k1}.json")                            # foreign
    edited = json.loads((cache / f"{k2}.json").read_text())
    edited["summary"]["energy_after_3s_J"] = 1.0                                        # tampered
    (cache / f"{k2}.json").write_text(json.dumps(edited))
    fixed = run_sweep(SMALL.cases(), cache_dir=cache, progress=False)
    assert fixed.computed == 3 and fixed.rejected == 3
    assert fixed.summaries == report.run.summaries


def test_cache_invalidated_by_case_and_model_changes(small_sweep, tmp_path):
    out, _ = small_sweep
    cache = tmp_path / "cache"
    shutil.copytree(out / "cache", cache)
    cases = SMALL.cases()[:2]
    changed = [cases[0].replace_brace(0, force_N=29.0), cases[1]]
    assert run_sweep(changed, cache_dir=cache, progress=False).computed == 1
    # The same MJCF path, the arm's joint damping edited in place: only the model hash changes.
    scene = tmp_path / "mjcf"
    shutil.copytree(mjcf_dir(), scene)
    own = [cases[0].replace(mjcf=str(scene / "scene.xml"), duration_s=1.0)]
    assert run_sweep(own, cache_dir=cache, progress=False).computed == 1
    assert run_sweep(own, cache_dir=cache, progress=False).computed == 0
    arm = scene / "arm.xml"
    arm.write_text(arm.read_text().replace('damping="2.9"', 'damping="2.8"'))
    assert run_sweep(own, cache_dir=cache, progress=False).computed == 1


#: Four runs of 1 s, one per unit of work, so that a kill lands between stored units.
RESUME_ARGS = ["--loads", "0", "--centers-y", "0.9", "--braces", "0.3:0.6:0.1", "--duration", "1",
               "--batch-size", "1", "--no-optimize", "--no-progress"]


#: The same four runs' worth as a ``--vary`` sweep of every brace's force.
VARY_RESUME_ARGS = ["--vary", "force_N=25:40:5", "--duration", "1", "--batch-size", "1", "--no-progress"]


@pytest.mark.parametrize(("sig", "args"), [(signal.SIGTERM, RESUME_ARGS), (signal.SIGINT, RESUME_ARGS),
                                           (signal.SIGTERM, VARY_RESUME_ARGS)], ids=["grid-term", "grid-int", "vary"])
@pytest.mark.slow
def test_resume_after_kill_recomputes_only_missing(tmp_path, sig, args):
    """Kill a sweep subprocess once some runs are cached; the resumed sweep computes exactly the
    missing runs, leaves the finished entries untouched, and writes the CSV of an uninterrupted sweep."""
    total = 4
    out = tmp_path / "killed"
    cache = out / "cache"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "bracemj", "sweep", *args, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + 120
    while (not cache.is_dir() or len(list(cache.glob("*.json"))) < 2) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert not (out / "sweep.csv").exists()
    done = {p: p.stat().st_mtime_ns for p in cache.glob("*.json")}
    assert 2 <= len(done) < total
    assert not list(cache.glob(".*.tmp"))

    resumed = subprocess.run([sys.executable, "-m", "bracemj", "sweep", *args, "--out", str(out)],
                             capture_output=True, text=True, env=env, check=True)
    assert f"{total} runs: {total - len(done)} computed, {len(done)} from the cache" in resumed.stdout
    assert {p: p.stat().st_mtime_ns for p in done} == done

    fresh = tmp_path / "fresh"
    assert main(["sweep", *args, "--out", str(fresh)]) == 0
    assert (out / "sweep.csv").read_text() == (fresh / "sweep.csv").read_text()


def test_grid_optimum_excludes_lost_and_diverged_runs():
    def row(y, e, status):
        return {"force_N": 30.0, "load_kg": 0.0, "center_y_m": 0.9, "brace_y_m": y, "S_m": round(0.9 - y, 9),
                "energy_after_3s_J": e, "status": status}

    rows = [row(0.3, 900.0, "ok"), row(0.4, 800.0, "ok"), row(0.5, 100.0, "contact-lost"), row(0.6, None, "diverged")]
    (o,) = grid_optima(rows)
    assert o.brace_y_m == 0.4 and o.energy_after_3s_J == 800.0 and o.spread_J == 100.0 and not o.at_edge
    assert set(o.excluded) == {(0.5, "contact-lost"), (0.6, "diverged")}
    (edge,) = grid_optima([row(0.3, 700.0, "ok"), *rows[1:]])
    assert edge.brace_y_m == 0.3 and edge.at_edge
    assert "contact-lost" in csv_text([{**{c: None for c in csv_columns(4)}, "status": "contact-lost"}], motors=4)


def test_true_optima_find_the_vertex_in_lockstep_batches():
    """Two curves with known minima: the bounded optimizer lands within its tolerance, and the
    evaluations arrive batched (both curves at once) until one optimizer finishes."""
    grid = Grid(base=SHORT, loads_kg=(0.0, 0.2), centers_y_m=(0.9,), braces_y_m=PAPER_BRACES_M)
    vertex = {0.0: 0.47, 0.2: 0.52}
    sizes = []

    def evaluate(batch):
        sizes.append(len(batch))
        return [{"energy_after_3s_J": 1000.0 + 1e4 * (c.braces[0].target_m[1] - vertex[c.load_kg]) ** 2,
                 "status": "ok"} for c in batch]

    nearest_grid_point = {0.0: 0.45, 0.2: 0.5}
    optima = [GridOptimum(30.0, m, 0.9, y, None, 1000.0 + 1e4 * (y - vertex[m]) ** 2, None, ())
              for m, y in nearest_grid_point.items()]
    no_ok_run = GridOptimum(30.0, 0.4, 0.9, None, None, None, None, ((0.45, "diverged"),))
    finished = []  # the progress bar's steps: one per searched curve, after its last evaluation
    result = true_optima([*optima, no_ok_run], grid=grid, evaluate=evaluate, xatol_m=1e-4,
                         curve_done=lambda: finished.append(len(sizes)))
    assert len(finished) == len(optimized_curves([*optima, no_ok_run])) == len(result) == 2
    assert finished[-1] == len(sizes)
    for t in result:
        assert abs(t.brace_y_m - vertex[t.load_kg]) < 1e-3
        assert t.bounds_m[0] <= t.brace_y_m <= t.bounds_m[1]
        assert not t.at_grid_point
    assert sizes[0] == 2 and sum(sizes) == sum(t.evaluations for t in result)


def test_true_optimum_is_never_above_the_grid():
    """A curve whose least point is the grid point itself (a kink there, as a contact regime
    changing at it): the optimizer only evaluates points above it, and the reported optimum is
    the lowest evaluated point, the grid's, not the optimizer's last (the M = 0.6 kg curve that
    gave 1.087 kJ at 0.402 m against the grid's 1.079 kJ at 0.40 m)."""
    grid = Grid(base=SHORT, loads_kg=(0.0,), centers_y_m=(0.9,), braces_y_m=PAPER_BRACES_M)
    kink_y, kink_J, slope_J_per_m = 0.45, 1000.0, 4e3
    evaluated = []

    def evaluate(batch):
        out = [{"energy_after_3s_J": kink_J + slope_J_per_m * abs(c.braces[0].target_m[1] - kink_y) + 1.0,
                "status": "ok"} for c in batch]
        evaluated.extend(s["energy_after_3s_J"] for s in out)
        return out

    (t,) = true_optima([GridOptimum(30.0, 0.0, 0.9, kink_y, None, kink_J, None, ())], grid=grid, evaluate=evaluate)
    assert min(evaluated) > kink_J
    assert t.at_grid_point and t.brace_y_m == kink_y and t.energy_after_3s_J == kink_J and t.status == "ok"
    assert t.S_m == pytest.approx(0.9 - kink_y, abs=1e-15)


def test_an_evaluation_error_reaches_the_caller():
    grid = Grid(base=SHORT, loads_kg=(0.0,), centers_y_m=(0.9,), braces_y_m=PAPER_BRACES_M)

    def evaluate(batch):
        raise CaseError("boom")

    with pytest.raises(CaseError, match="boom"):
        true_optima([GridOptimum(30.0, 0.0, 0.9, 0.45, None, None, None, ())], grid=grid, evaluate=evaluate)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_results(small_sweep, tmp_path):
    """The same grid on a two-process Dask cluster (one MuJoCo thread per unit) gives the local
    sweep's figures: each simulation steps the same arithmetic whatever runs beside it."""
    distributed = pytest.importorskip("distributed", reason="the 'dask' extra (dask[distributed]) is not installed")
    _, report = small_sweep
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    cli_out = tmp_path / "cli"
    with cluster:
        assert main(["sweep", "--loads", "0,0.4", "--centers-y", "0.9", "--braces", "0.4,0.6,0.9", "--duration",
                     str(SHORT_S), "--dask", cluster.scheduler_address, "--workers", "2", "--no-optimize",
                     "--no-progress", "--out", str(cli_out)]) == 0
    cli_rows = read_csv(cli_out / "sweep.csv")
    assert [r["status"] for r in cli_rows] == [sweep_status(s) for s in report.run.summaries]
    assert [float(r["energy_after_3s_J"]) for r in cli_rows] == pytest.approx(
        [s["energy_after_3s_J"] for s in report.run.summaries], rel=1e-12)


def test_library_and_cli_default_to_one_output_root():
    """``sweep`` and ``vary_sweep`` write where ``bracemj sweep`` does by default."""
    cli_default = build_parser().parse_args(["sweep"]).out
    assert cli_default == "bracemj_out/sweep"
    for function in (sweep, vary_sweep):
        assert inspect.signature(function).parameters["out_dir"].default == cli_default


def test_an_unreachable_circle_is_its_own_status():
    """--radius 0.6 on the paper's arm: the circle point (0.9 + 0.6 cos wt, 0.5 + 0.6 sin wt) at
    wt = 45 deg is |(0.5 + 0.42, 0.5 + 0.42)| = 1.30 m from the elbow target (0.4, 0), beyond
    l3 + l4 = 1 m; the run's status is "unreachable" (not contact-lost or ok), a sweep status
    with its own figure marker."""
    summary = simulate(SHORT.replace(duration_s=0.01).replace_trajectory(radius_m=0.6)).summary
    assert not summary.trajectory_reachable
    assert summary.status == sweep_status(summary.to_dict()) == "unreachable"
    assert "unreachable" in STATUSES
    from bracemj.studies.sweep.figures import _STATUS_MARKERS
    assert set(_STATUS_MARKERS) == set(STATUSES)


USER_ARM = os.path.join(os.path.dirname(__file__), "data", "user_arm.toml")


def test_coordinates_follow_the_arms_plane():
    """The paper's arm moves in the y-z plane: labels (y, z), the brace by its y, the CSV's S.
    The user's arm moves in the x-z plane: (x, y, z) everywhere, the case file's numbers, no S."""
    from bracemj.core.model import build_model
    from bracemj.studies.sweep.grid import describe, in_paper_plane
    from bracemj.studies.sweep.table import csv_row

    paper, user = SHORT, load_case(USER_ARM)
    assert in_paper_plane(build_model(paper)) and not in_paper_plane(build_model(user))
    assert describe(paper, paper_plane=True) == "load 0 kg, centre (0.9, 0.5) m, elbow at y 0.4 m, f_nd 30 N"
    assert describe(user, paper_plane=False) == "load 0 kg, centre (1, 0, 0.4) m, knuckle at (0.55, 0, 0) m, f_nd 20 N"
    columns = csv_columns(5, paper_plane=False)
    assert "S_m" not in columns and columns[:7] == (
        "load_kg", "center_x_m", "center_y_m", "center_z_m", "brace_x_m", "brace_y_m", "brace_z_m")
    summary = {k: None for k in csv_columns(5)} | {"energy_per_motor_J": None, "energy_per_motor_after_3s_J": None,
                                                   "status": "ok", "contact_lost_s": 0.0}
    row = csv_row(user, summary, key="k", paper_plane=False)
    assert tuple(row) == columns
    assert [row[f"center_{a}_m"] for a in "xyz"] == [1.0, 0.0, 0.4]
    assert [row[f"brace_{a}_m"] for a in "xyz"] == [0.55, 0.0, 0.0]


def test_a_sweep_off_the_paper_plane_writes_its_own_coordinates(tmp_path):
    """``bracemj sweep`` on the x-z arm: the CSV's centre and brace are the case file's points in
    (x, y, z), it has no S column, and the summary's table gives the brace y instead of S."""
    out = tmp_path / "user"
    assert main(["sweep", "--case", USER_ARM, "--duration", "0.2", "--no-optimize", "--no-progress",
                 "--out", str(out)]) == 0
    (row,) = read_csv(out / "sweep.csv")
    assert "S_m" not in row
    assert [float(row[f"center_{a}_m"]) for a in "xyz"] == [1.0, 0.0, 0.4]
    assert [float(row[f"brace_{a}_m"]) for a in "xyz"] == [0.55, 0.0, 0.0]
    summary = (out / "summary.md").read_text()
    assert "brace y grid [m]" in summary and "S grid" not in summary and "S = y_c" not in summary


def test_a_horseshoe_figure_is_drawn_once_with_the_pixels_of_matplotlibs_double_draw(tmp_path, monkeypatch):
    """``_save`` drops the placeholder layout engine ``tight_layout`` leaves, so ``savefig`` draws the
    figure once instead of a layout pass and a draw; the PNG must be byte for byte the one written
    with the placeholder kept (matplotlib's own two-draw path)."""
    from matplotlib.figure import Figure

    from bracemj.studies.sweep.figures import plot_load

    rows = _horseshoe_rows()
    draws = []
    draw = Figure.draw
    monkeypatch.setattr(Figure, "draw", lambda self, renderer: (draws.append(1), draw(self, renderer))[1])
    once = plot_load(rows, force_N=30.0, load_kg=0.0, path=tmp_path / "once.png")
    assert len(draws) == 1
    engine = Figure.set_layout_engine
    # tight_layout's own calls go through, _save's (None) not: the placeholder engine stays
    monkeypatch.setattr(Figure, "set_layout_engine",
                        lambda self, layout=None, **k: None if layout is None else engine(self, layout, **k))
    twice = plot_load(rows, force_N=30.0, load_kg=0.0, path=tmp_path / "twice.png")
    assert len(draws) == 3
    assert once.read_bytes() == twice.read_bytes()


def _horseshoe_rows() -> list[dict]:
    """One load's rows of a small grid: three centres, ok runs and one that lost contact each."""
    return [{"load_kg": 0.0, "force_N": 30.0, "center_y_m": yc, "center_z_m": 0.5, "brace_y_m": yb,
             "energy_after_3s_J": 1000.0 + 800.0 * (yb - 0.5) ** 2 + 100.0 * yc, "status": status,
             "run_status": status}
            for yc in PAPER_CENTERS_Y_M
            for yb, status in ((0.3, "ok"), (0.4, "ok"), (0.5, "ok"), (0.6, "contact-lost"))]


def test_a_horseshoe_figure_measures_each_text_once_with_the_pixels_of_the_base_canvas(tmp_path, monkeypatch):
    """On its own Agg canvas a figure's layout and draw measure each text once (one renderer),
    and the PNG is byte for byte, and so pixel for pixel, the one of a figure on matplotlib's
    base canvas (a renderer for the layout, another for savefig)."""
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.figure import Figure

    from bracemj.studies.sweep import figures

    measured = []
    measure = RendererAgg.get_text_width_height_descent
    monkeypatch.setattr(RendererAgg, "get_text_width_height_descent",
                        lambda self, s, prop, ismath: (measured.append((s, prop.get_size_in_points())),
                                                       measure(self, s, prop, ismath))[1])
    agg = figures.plot_load(_horseshoe_rows(), force_N=30.0, load_kg=0.0, path=tmp_path / "agg.png",
                            paper_energy_J=1500.0)
    assert measured and len(measured) == len(set(measured))
    measured.clear()

    def base_canvas():
        fig = Figure(figsize=figures.FIGSIZE_IN, dpi=figures.DPI)
        return fig, fig.subplots()

    monkeypatch.setattr(figures, "_axes", base_canvas)
    base = figures.plot_load(_horseshoe_rows(), force_N=30.0, load_kg=0.0, path=tmp_path / "base.png",
                             paper_energy_J=1500.0)
    assert len(measured) > len(set(measured))   # the base canvas measured texts twice
    assert agg.read_bytes() == base.read_bytes()


def test_a_grid_builds_its_cases_once_and_hands_out_copies():
    """``Grid.cases`` is computed once per grid (the CLI checks it before the sweep runs it): equal
    lists each call, never the same list object, and a grid that cannot be built raises every time."""
    grid = Grid(base=paper_case(), loads_kg=(0.0, 0.4), centers_y_m=(0.9,), braces_y_m=(0.5, 0.6))
    first, second = grid.cases(), grid.cases()
    assert first == second and first is not second and len(first) == 4
    first.clear()
    assert len(grid.cases()) == 4
    bad = dataclasses.replace(grid, loads_kg=(-1.0,))
    for _ in range(2):
        with pytest.raises(CaseError, match="hand loads must be >= 0 kg"):
            bad.cases()
