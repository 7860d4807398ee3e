"""The sweep: grid parsing, bad input, CSV schema, cache, resume after a kill, optima, Dask."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from bracemj.cli import main
from bracemj.errors import ScenarioError
from bracemj.model import mjcf_dir
from bracemj.scenario import Scenario
from bracemj.sweep import (
    CSV_COLUMNS,
    PAPER_BRACES_M,
    STATUSES,
    Grid,
    GridOptimum,
    csv_text,
    grid_optima,
    parse_values,
    read_csv,
    run_sweep,
    sweep,
    true_optima,
)

#: Just past the 3 s settling time: E*_sum has a window, runs stay short.
SHORT_S = 3.2

SMALL = Grid(loads_kg=(0.0, 0.4), centers_y_m=(0.9,), braces_y_m=(0.4, 0.6, 0.9), duration_s=SHORT_S,
             base=Scenario(duration_s=SHORT_S))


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
])
def test_parse_values_rejects(text, reason):
    with pytest.raises(ScenarioError, match=f"--braces.*{reason}"):
        parse_values(text, name="--braces")


@pytest.mark.parametrize("argv", [
    ["--loads", ""],
    ["--braces", "1.0:0.2:0.05"],
    ["--centers-y", "3.0"],          # unreachable centre
    ["--loads=-0.2,0.4"],
    ["--workers", "0"],
    ["--duration", "-1"],
])
def test_bad_sweep_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, argv):
    out = tmp_path / "out"
    try:
        code = main(["sweep", *argv, "--out", str(out), "--no-progress"])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bracemj: error:") and "\n" not in err
    assert not out.exists()


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("small")
    report = sweep(SMALL, out_dir=out, optimize=False, progress=False)
    return out, report


def test_csv_schema(small_sweep):
    out, _ = small_sweep
    rows = read_csv(out / "sweep.csv")
    header = (out / "sweep.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["load_kg", "center_y_m", "center_z_m", "brace_y_m", "energy_after_3s_J", "energy_J", "status"]
    assert tuple(header) == CSV_COLUMNS
    assert len(rows) == len(SMALL.scenarios())
    assert {r["status"] for r in rows} <= set(STATUSES)
    assert {(float(r["load_kg"]), float(r["brace_y_m"])) for r in rows} == {
        (m, y) for m in SMALL.loads_kg for y in SMALL.braces_y_m}
    for r in rows:
        assert float(r["energy_after_3s_J"]) < float(r["energy_J"]) or r["status"] == "diverged"
        per_motor = sum(float(r[f"energy_motor{j}_J"]) for j in range(1, 5))
        assert math.isclose(per_motor, float(r["energy_J"]), rel_tol=1e-12)
    for name in ("energy_M0.0.png", "energy_M0.4.png", "summary.md", "summary.json"):
        assert (out / name).stat().st_size > 0


def test_rerun_uses_cache_and_detects_corrupt_and_foreign_entries(small_sweep, tmp_path):
    out, report = small_sweep
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    cache = work / "cache"
    again = run_sweep(SMALL.scenarios(), cache_dir=cache, progress=False)
    assert again.computed == 0 and again.summaries == report.run.summaries
    k0, k1, k2 = report.run.keys[:3]
    (cache / f"{k0}.json").write_text((cache / f"{k0}.json").read_text()[:100])      # truncated
    shutil.copy(cache / f"{k2}.json", cache / f"{k1}.json")                            # foreign
    edited = json.loads((cache / f"{k2}.json").read_text())
    edited["summary"]["energy_after_3s_J"] = 1.0                                        # tampered
    (cache / f"{k2}.json").write_text(json.dumps(edited))
    fixed = run_sweep(SMALL.scenarios(), cache_dir=cache, progress=False)
    assert fixed.computed == 3 and fixed.rejected == 3
    assert fixed.summaries == report.run.summaries


def test_cache_invalidated_by_scenario_and_model_changes(small_sweep, tmp_path):
    out, _ = small_sweep
    cache = tmp_path / "cache"
    shutil.copytree(out / "cache", cache)
    scenarios = SMALL.scenarios()[:2]
    changed = [scenarios[0].replace(force_N=29.0), scenarios[1]]
    assert run_sweep(changed, cache_dir=cache, progress=False).computed == 1
    scene = tmp_path / "mjcf"
    shutil.copytree(mjcf_dir(), scene)
    arm = scene / "arm.xml"
    arm.write_text(arm.read_text().replace('damping="2.9"', 'damping="2.8"'))
    assert run_sweep(scenarios, cache_dir=cache, scene=scene / "scene.xml", progress=False).computed == 2


RESUME_ARGS = ["--loads", "0,0.4", "--centers-y", "0.9", "--braces", "0.3:0.6:0.1", "--duration", str(SHORT_S),
               "--batch-size", "1", "--no-optimize", "--no-progress"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_resume_after_kill_recomputes_only_missing(tmp_path, sig):
    """Kill a sweep subprocess once some runs are cached; the resumed sweep computes exactly the
    missing runs, leaves the finished entries untouched, and writes the CSV of an uninterrupted sweep."""
    total = 8
    out = tmp_path / "killed"
    cache = out / "cache"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "bracemj", "sweep", *RESUME_ARGS, "--out", str(out)],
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

    resumed = subprocess.run([sys.executable, "-m", "bracemj", "sweep", *RESUME_ARGS, "--out", str(out)],
                             capture_output=True, text=True, env=env, check=True)
    assert f"{total} runs: {total - len(done)} computed, {len(done)} from the cache" in resumed.stdout
    assert {p: p.stat().st_mtime_ns for p in done} == done

    fresh = tmp_path / "fresh"
    assert main(["sweep", *RESUME_ARGS, "--out", str(fresh)]) == 0
    assert (out / "sweep.csv").read_text() == (fresh / "sweep.csv").read_text()


def test_grid_optimum_excludes_lost_and_diverged_runs():
    def row(y, e, status):
        return {"load_kg": 0.0, "center_y_m": 0.9, "brace_y_m": y, "S_m": round(0.9 - y, 9),
                "energy_after_3s_J": e, "status": status}

    rows = [row(0.3, 900.0, "ok"), row(0.4, 800.0, "ok"), row(0.5, 100.0, "contact-lost"), row(0.6, None, "diverged")]
    (o,) = grid_optima(rows)
    assert o.brace_y_m == 0.4 and o.energy_after_3s_J == 800.0 and o.spread_J == 100.0
    assert set(o.excluded) == {(0.5, "contact-lost"), (0.6, "diverged")}
    assert "contact-lost" in csv_text([{**{c: None for c in CSV_COLUMNS}, "status": "contact-lost"}])


def test_true_optima_find_the_vertex_in_lockstep_batches():
    """Two curves with known minima: the bounded optimizer lands within its tolerance, and the
    evaluations arrive batched (both curves at once) until one optimizer finishes."""
    grid = Grid(loads_kg=(0.0, 0.2), centers_y_m=(0.9,), braces_y_m=PAPER_BRACES_M, duration_s=SHORT_S,
                base=Scenario(duration_s=SHORT_S))
    vertex = {0.0: 0.47, 0.2: 0.52}
    sizes = []

    def evaluate(batch):
        sizes.append(len(batch))
        return [{"energy_after_3s_J": 1000.0 + 1e4 * (s.brace_y_m - vertex[s.load_kg]) ** 2, "status": "ok"}
                for s in batch]

    nearest_grid_point = {0.0: 0.45, 0.2: 0.5}
    optima = [GridOptimum(m, 0.9, y, None, None, None, ()) for m, y in nearest_grid_point.items()]
    result = true_optima(optima, grid=grid, evaluate=evaluate, xatol_m=1e-4)
    for t in result:
        assert abs(t.brace_y_m - vertex[t.load_kg]) < 1e-3
        assert t.bounds_m[0] <= t.brace_y_m <= t.bounds_m[1]
    assert sizes[0] == 2 and sum(sizes) == sum(t.evaluations for t in result)


def test_dask_local_cluster_gives_the_same_results(small_sweep, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the 'dask' extra (dask[distributed]) is not installed")
    _, report = small_sweep
    scenarios = SMALL.scenarios()
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    with cluster, distributed.Client(cluster) as client:
        run = run_sweep(scenarios, cache_dir=tmp_path / "cache", executor=client.get_executor(), workers=2,
                        progress=False)
        cli_out = tmp_path / "cli"
        assert main(["sweep", "--loads", "0,0.4", "--centers-y", "0.9", "--braces", "0.4,0.6,0.9", "--duration",
                     str(SHORT_S), "--dask", cluster.scheduler_address, "--workers", "2", "--no-optimize",
                     "--no-progress", "--out", str(cli_out)]) == 0
    cli_rows = read_csv(cli_out / "sweep.csv")
    assert [float(r["energy_after_3s_J"]) for r in cli_rows] == pytest.approx(
        [s["energy_after_3s_J"] for s in report.run.summaries], rel=1e-12)
    assert run.computed == len(scenarios)
    for remote, local in zip(run.summaries, report.run.summaries, strict=True):
        assert remote["status"] == local["status"]
        assert math.isclose(remote["energy_after_3s_J"], local["energy_after_3s_J"], rel_tol=1e-12)
