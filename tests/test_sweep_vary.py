"""``bracemj sweep --vary``: field paths from the case's dataclasses, runs equal to single runs
of the hand-built cases, bad values, outputs for one, two and three axes. Bad ``--vary`` input
at the command line (one line, exit 2, nothing written) is in ``tests/test_sweep.py``; resuming
an interrupted ``--vary`` sweep too."""

from __future__ import annotations

import json
import warnings

import pytest

from bracemj.cli.main import main
from bracemj.core.case import Case, load_case, paper_case
from bracemj.engine.simulate import simulate
from bracemj.errors import CaseError, ContactLostWarning
from bracemj.studies.sweep import read_csv
from bracemj.studies.sweep.vary import Fields, VaryGrid, parse_axis
from bracemj.studies.sweep.vary_report import least_energy

#: Runs of 1 s: past the contact transient, cheap (energies are E_sum over the whole run).
RUN_S = 1.0
#: The batched engine and the single run agree to this relative difference on a run's
#: figures (``tests/test_batch.py``: equal formulas evaluated in a different order).
ENGINES_RTOL = 1e-9


def _assert_row_is_single_run(row: dict[str, str], case: Case) -> None:
    """The row's energies (total and per motor), elbow drift and status are the single run's."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)  # the row records it as its status
        summary = simulate(case).summary
    expected = {"energy_J": summary.energy_J, "elbow_drift_max_m": summary.elbow_drift_max_m,
                **{f"energy_motor{j + 1}_J": e for j, e in enumerate(summary.energy_per_motor_J)}}
    for key, value in expected.items():
        assert float(row[key]) == pytest.approx(value, rel=ENGINES_RTOL, abs=0), key
    assert row["run_status"] == summary.status


def _sweep(tmp_path, name, *argv):
    out = tmp_path / name
    assert main(["sweep", *argv, "--duration", str(RUN_S), "--no-progress", "--out", str(out)]) == 0
    return out


def test_vary_brace_force_equals_single_runs(tmp_path):
    """The documented example, ``--vary force_N=...`` (the bare name of ``brace.force_N``), through
    the batched engine: each row is ``simulate`` of the paper's case with brace 0's force set."""
    out = _sweep(tmp_path, "force", "--vary", "force_N=20:40:10")
    rows = read_csv(out / "sweep.csv")
    assert (out / "sweep.csv").read_text().split(",", 1)[0] == "brace.force_N"
    assert [float(r["brace.force_N"]) for r in rows] == [20.0, 30.0, 40.0]
    base = paper_case().replace(duration_s=RUN_S)
    for row in rows:
        assert float(row["force_N"]) == float(row["brace.force_N"])
        _assert_row_is_single_run(row, base.replace_brace(0, force_N=float(row["brace.force_N"])))
    assert {p.name for p in out.iterdir()} == {"sweep.csv", "energy.png", "summary.md", "summary.json", "cache"}


def test_model_changing_fields_load_and_time_step(tmp_path):
    """``load_kg`` (adds a body: another model layout) and ``timestep_s`` (another engine) on two
    axes: four runs, each equal to its single run; the CSV leads with both paths, once each."""
    out = _sweep(tmp_path, "map", "--vary", "load_kg=0,0.4", "--vary", "timestep_s=0.001,0.002")
    header = (out / "sweep.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["load_kg", "timestep_s"] and header.count("load_kg") == 1
    rows = read_csv(out / "sweep.csv")
    assert [(float(r["load_kg"]), float(r["timestep_s"])) for r in rows] == [
        (0.0, 0.001), (0.0, 0.002), (0.4, 0.001), (0.4, 0.002)]
    base = paper_case().replace(duration_s=RUN_S)
    for row in rows:
        _assert_row_is_single_run(row, base.replace(load_kg=float(row["load_kg"]),
                                                    timestep_s=float(row["timestep_s"])))
    assert (out / "energy_map.png").is_file()
    table = json.loads((out / "summary.json").read_text())
    ok = [r for r in rows if r["status"] == "ok"]
    best = min(ok, key=lambda r: float(r["energy_J"]))
    assert table["energy"] == "energy_J"  # 1 s runs have no E* window
    assert table["least_energy"]["energy_J"] == float(best["energy_J"])


def test_three_axes_write_no_figure(tmp_path):
    out = _sweep(tmp_path, "three", "--vary", "force_N=30", "--vary", "load_kg=0",
                 "--vary", "brace.elbow.kp_N_per_m=150")
    assert not list(out.glob("*.png"))
    assert "No figure for 3 axes" in (out / "summary.md").read_text()


def test_paths_reach_the_fields_they_name():
    two = load_case("six-link-two-braces")
    fields = Fields.of(two)

    def set_(path, value):
        return fields.resolve(path).apply(two, value)

    assert [b.force_N for b in set_("brace.force_N", 7.0).braces] == [7.0, 7.0]
    assert [b.force_N for b in set_("brace.wrist.force_N", 7.0).braces] == [two.braces[0].force_N, 7.0]
    assert [b.force_N for b in set_("brace[0].force_N", 7.0).braces] == [7.0, two.braces[1].force_N]
    assert set_("center_m[1]", 1.25).trajectory.center_m == (two.trajectory.center_m[0], 1.25,
                                                             two.trajectory.center_m[2])
    assert all(m.gear == 5.0 for m in set_("motor.gear", 5.0).motors)
    assert set_("gravity_m_per_s2[2]", -1.62).gravity_m_per_s2 == (0.0, 0.0, -1.62)
    assert set_("posture.kp_Nm_per_rad", 2.0).posture.kp_Nm_per_rad == 2.0


def test_a_bad_value_is_the_case_files_error():
    """A negative force: the message a case file with that force gives."""
    d = paper_case().to_dict()
    d["brace"][0]["force_N"] = -5.0
    with pytest.raises(CaseError) as from_file:
        Case.from_dict(d)
    with pytest.raises(CaseError, match="force_N=-5") as from_vary:
        parse_axis("brace.force_N=-5", base=paper_case())
    assert str(from_file.value) in str(from_vary.value)


def test_unknown_field_lists_every_form():
    """The one line names the plain paths, the vector components and the one-brace forms."""
    with pytest.raises(CaseError) as exc:
        parse_axis("x=1", base=load_case("six-link-two-braces"))
    for name in ("load_kg", "timestep_s", "pad_radius_m", "trajectory.center_m[0-2]", "brace.force_N",
                 "brace[1].FIELD", "brace.wrist.FIELD", "motor.gear", "posture.kp_Nm_per_rad"):
        assert name in str(exc.value), name


def test_least_energy_flags_the_edge_of_an_axis():
    grid = VaryGrid(base=paper_case(), axes=(parse_axis("force_N=10,20,30", base=paper_case()),))

    def row(f, e, status="ok"):
        return {"brace.force_N": f, "energy_J": e, "status": status}

    inside = least_energy(grid, [row(10, 3.0), row(20, 1.0), row(30, 2.0)], energy="energy_J")
    assert inside == {"point": {"brace.force_N": 20}, "energy_J": 1.0, "at_edge": []}
    edge = least_energy(grid, [row(10, 3.0), row(20, 0.5, "contact-lost"), row(30, 2.0)], energy="energy_J")
    assert edge["point"] == {"brace.force_N": 30} and edge["at_edge"] == ["brace.force_N"]
    assert least_energy(grid, [row(10, 1.0, "diverged")], energy="energy_J") is None


def test_coupled_axes_move_together(tmp_path):
    """``--vary trajectory.center_m[1]=0.85,0.95 --with brace[0].target_m[1]=0.35,0.45``: two
    runs (not four), the brace 0.5 m behind the centre in both (S = 0.5 m), each the single run
    of the hand-built case; both paths lead the CSV."""
    out = _sweep(tmp_path, "coupled", "--vary", "trajectory.center_m[1]=0.85,0.95",
                 "--with", "brace[0].target_m[1]=0.35,0.45")
    header = (out / "sweep.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["trajectory.center_m[1]", "brace[0].target_m[1]"]
    rows = read_csv(out / "sweep.csv")
    pairs = [(float(r["trajectory.center_m[1]"]), float(r["brace[0].target_m[1]"])) for r in rows]
    assert pairs == [(0.85, 0.35), (0.95, 0.45)]
    base = paper_case().replace(duration_s=RUN_S)
    for row, (yc, yb) in zip(rows, pairs, strict=True):
        assert float(row["S_m"]) == pytest.approx(0.5, abs=1e-12)
        _assert_row_is_single_run(row, base.replace_trajectory(center_m=(0.0, yc, 0.5))
                                  .replace_brace(0, target_m=(0.0, yb, 0.0)))
    grid = json.loads((out / "summary.json").read_text())["grid"]
    assert grid["coupled"] == {"brace[0].target_m[1]": {"with": "trajectory.center_m[1]", "values": [0.35, 0.45]}}
    assert (out / "energy.png").is_file()  # one axis: energy against the --vary field


def test_couple_refuses_unequal_lengths():
    base = paper_case()
    with pytest.raises(CaseError, match="has 3 values and --vary load_kg 2"):
        parse_axis("load_kg=0,0.2", base=base).couple(parse_axis("force_N=10,20,30", base=base))
