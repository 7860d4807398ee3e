"""``bracemj validate [--quick] [--out DIR]``: every check, one page, one JSON; exit 1 on a failure."""

from __future__ import annotations

import argparse
from pathlib import Path

from bracemj.errors import ScenarioError

DEFAULT_OUT = "bracemj_out/validate"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj validate``."""
    p = subparsers.add_parser(
        "validate", help="physics validation: Eq. 1 vs MuJoCo, soft contact, energy, independent dynamics",
        description="Run every validation check and write DIR/report.html and DIR/validation.json. "
                    "Exit code 1 when a check fails.")
    p.add_argument("--quick", action="store_true", help="short runs (what the tests use)")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default: {DEFAULT_OUT})")
    p.set_defaults(run=run_validate)


def _check_out(path: Path) -> None:
    """Refuse an output folder that cannot be one, before anything runs or is written."""
    for parent in (path, *path.parents):
        if parent.exists():
            if not parent.is_dir():
                raise ScenarioError(f"--out {path}: {parent} exists and is not a folder")
            break


def run_validate(args: argparse.Namespace) -> int:
    """Run the suite, write the report, print one line per failed check and a verdict."""
    out = Path(args.out)
    _check_out(out)
    from bracemj.validate import report, suite

    sections, wall = suite.run_all(quick=args.quick)
    command = "bracemj validate" + (" --quick" if args.quick else "") + f" --out {args.out}"
    doc = report.write(out, sections, quick=args.quick, wall_s=wall, command=command)
    for name in doc["failed"]:
        print(f"FAIL {name}")
    n = sum(1 for c in doc["checks"] if c["passed"] is not None)
    print(f"{n - len(doc['failed'])}/{n} checks pass in {wall:.1f} s; wrote {out / 'report.html'} and "
          f"{out / 'validation.json'}")
    return 0 if doc["passed"] else 1
