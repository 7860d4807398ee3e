"""Every shipped case's summary, written to a folder or compared with one written before.

For each ``bracemj/cases/*.toml`` (and the contact law on ``paper`` and ``ur5``) runs
``bracemj simulate --json --case NAME [--force-law contact]`` in a subprocess and keeps its
summary. With ``--against DIR`` every field must equal the one in DIR exactly (float for float;
the fields that time the run or name the installed versions are left out): a change to the
compiled law that keeps the arithmetic must leave the figures bit-identical.

    python benchmarks/compare_summaries.py --write DIR
    python benchmarks/compare_summaries.py --write DIR2 --against DIR
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys

import bracemj

#: The summary's fields that depend on the machine, not on the simulation.
_NOT_FIGURES = ("wall_time_s", "versions")
#: Shipped cases also run with every brace's force law "contact".
_CONTACT_CASES = ("paper", "ur5")


def runs() -> list[tuple[str, list[str]]]:
    """(label, arguments of ``bracemj simulate``) of every shipped case and the contact-law runs."""
    cases = sorted(p.stem for p in (pathlib.Path(bracemj.__file__).parent / "cases").glob("*.toml"))
    out = [(c, ["--case", c]) for c in cases]
    out += [(f"{c}-contact", ["--case", c, "--force-law", "contact"]) for c in _CONTACT_CASES]
    return out


def differences(new: object, old: object, path: str = "") -> list[str]:
    """Where ``new`` differs from ``old`` (nested dicts and lists, exact equality of leaves)."""
    if isinstance(new, dict) and isinstance(old, dict):
        keys = sorted(set(new) | set(old))
        return [d for k in keys if k not in _NOT_FIGURES for d in differences(new.get(k), old.get(k), f"{path}.{k}")]
    if isinstance(new, list) and isinstance(old, list) and len(new) == len(old):
        return [d for i, (a, b) in enumerate(zip(new, old, strict=True)) for d in differences(a, b, f"{path}[{i}]")]
    return [] if new == old else [f"{path}: {new!r} != {old!r}"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--write", required=True, type=pathlib.Path, metavar="DIR", help="where to write the summaries")
    parser.add_argument("--against", type=pathlib.Path, default=None, metavar="DIR",
                        help="a folder of summaries written before, to compare with")
    args = parser.parse_args()
    if args.against is not None and not args.against.is_dir():
        parser.error(f"--against {args.against}: not a folder")
    args.write.mkdir(parents=True, exist_ok=True)
    failed = 0
    for label, extra in runs():
        proc = subprocess.run([sys.executable, "-m", "bracemj", "simulate", "--json", *extra], capture_output=True,
                              text=True, check=False)
        if proc.returncode:
            print(f"{label}: exit {proc.returncode}: {proc.stderr.strip()}")
            failed += 1
            continue
        summary = json.loads(proc.stdout)
        (args.write / f"{label}.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
        if args.against is None:
            print(f"{label}: energy_J {summary['energy_J']!r}")
            continue
        old_path = args.against / f"{label}.json"
        if not old_path.exists():
            print(f"{label}: no {old_path}")
            failed += 1
            continue
        diff = differences(summary, json.loads(old_path.read_text()))
        failed += bool(diff)
        print(f"{label}: " + ("identical" if not diff else f"{len(diff)} differences: " + "; ".join(diff[:5])))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
