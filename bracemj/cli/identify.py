"""``bracemj identify``: the controller's model of a case identified from its robot's sensors
(:mod:`bracemj.engine.identify`), written as a case file with the ``[model]`` table found."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tomllib
from typing import Any

from bracemj.atomic import atomic_write_text
from bracemj.cli.main import add_case_arguments, case_from_args, check_out_dir, raise_bad_input

#: Case options that do not apply here: the run's own duration and the robust switch (this is the
#: identification alone), the free arm (identification always runs it).
_NOT_HERE = ("duration", "robust", "free")
#: A key TOML takes without quotes.
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


class _HelpFormatter(argparse.HelpFormatter):
    """The help of ``--duration`` with its default, read from :mod:`bracemj.engine.identify` only
    when the help is shown: importing that module (SciPy's signal filters) while the parser is
    built would cost about 1 s of every ``bracemj`` command."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = super()._get_help_string(action) or ""
        if action.dest != "identify_s":
            return text
        from bracemj.engine.identify import DEFAULT_DURATION_S

        return f"{text} (default {DEFAULT_DURATION_S:g})"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj identify``."""
    from bracemj.cli.main import _CASE_OPTIONS

    p = subparsers.add_parser(
        "identify", allow_abbrev=False, formatter_class=_HelpFormatter,
        help="identify the controller's model from the robot's sensors on the free arm; write a case with it",
        description="Run an excitation motion on the case's free arm (braces off, surfaces not touched), reading "
                    "only its sensors ([sensors]: encoders, filtered velocities, measured currents), fit the motors' "
                    "R, K, L and the links' masses, centres of mass, inertias and the joints' friction and damping "
                    "by least squares, and write DIR/case.toml (the case with the [model] found) and "
                    "DIR/identification.json (parameters, standard errors, residuals). See docs/robustness.md.")
    add_case_arguments(p, only=[d for d in _CASE_OPTIONS if d not in _NOT_HERE])
    p.add_argument("--out", required=True, metavar="DIR", help="folder of case.toml and identification.json")
    p.add_argument("--duration", dest="identify_s", type=float, default=None, metavar="S",
                   help="simulated time of the excitation [s]")
    p.add_argument("--json", action="store_true", help="print identification.json to stdout instead of the summary")
    p.set_defaults(run=run_identify)


def run_identify(args: argparse.Namespace) -> int:
    """``bracemj identify``: check the input, identify, write the two files."""
    from bracemj.engine.identify import DEFAULT_DURATION_S, EDGE_S, RAMP_S, identify

    if args.identify_s is None:
        args.identify_s = DEFAULT_DURATION_S
    shortest = RAMP_S + 2 * EDGE_S
    if not (math.isfinite(args.identify_s) and args.identify_s > shortest):
        raise_bad_input(f"--duration must be > {shortest:g} s (the fade-in and the filter's edges), "
                        f"got {args.identify_s:g}")
    out = check_out_dir(args.out)
    case = case_from_args(args)
    found = identify(case, duration_s=args.identify_s)
    written = case.replace(model=found.corrections)
    text = toml_text(written.to_dict())
    from bracemj.core.case import Case

    if Case.from_dict(tomllib.loads(text), base_dir=written.base_dir) != written:  # the file reads back to the case
        raise AssertionError("the written case.toml does not read back to the identified case")
    report = json.dumps(found.report, indent=2) + "\n"
    out.mkdir(parents=True, exist_ok=True)   # (check_out_dir made sure it can be, and left nothing behind)
    atomic_write_text(out / "case.toml", f"# {case.name} with the [model] identified by 'bracemj identify' "
                                         f"({found.duration_s:g} s of excitation)\n" + text)
    atomic_write_text(out / "identification.json", report)   # last: its presence means both are complete
    if args.json:
        sys.stdout.write(report)
    else:
        print(_summary(found))
        print(f"  wrote {out / 'case.toml'} and {out / 'identification.json'}")
    return 0


def _summary(found) -> str:
    r, c = found.report, found.corrections
    lines = [f"identified in {found.duration_s:g} s of excitation ({found.wall_time_s:.1f} s wall): "
             f"rank {r['rank']} of {r['parameters_fitted']} parameters, torque residual "
             f"{r['torque_residual_rms_Nm']:.3g} N m rms",
             f"  motors: K x{c.motorconst_scale:.4f}, R x{c.resistance_scale:.4f}, L x{c.inductance_scale:.4f} "
             "(of the MJCF's)"]
    for name, b in c.body:
        shift = ", ".join(f"{1e3 * x:+.2f}" for x in b.com_shift_m)
        lines.append(f"  {name}: mass x{b.mass_scale:.4f}, inertia x{b.inertia_scale:.4f}, centre of mass "
                     f"[{shift}] mm")
    friction = dict(c.frictionloss_Nm) if isinstance(c.frictionloss_Nm, tuple) else {}
    damping = dict(c.damping_Nms_per_rad) if isinstance(c.damping_Nms_per_rad, tuple) else {}
    for joint in friction:
        lines.append(f"  {joint}: frictionloss {friction[joint]:+.4f} N m, damping {damping[joint]:+.4f} N m s/rad "
                     "(added to the MJCF's)")
    return "\n".join(lines)


def _key(k: str) -> str:
    """A TOML key: bare where it can be, else quoted."""
    return k if _BARE_KEY.fullmatch(k) else json.dumps(k)


def _value(v: Any) -> str:
    """One TOML value (a dict as an inline table)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None) + "}"
    return "[" + ", ".join(_value(x) for x in v) + "]"


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def toml_text(values: dict[str, Any], *, prefix: str = "") -> str:
    """``values`` (numbers, strings, booleans, lists, tables; None left out) as TOML text: a
    table's own values, then its sub-tables as ``[a.b]`` and lists of tables as ``[[a.b]]``."""
    plain = {k: v for k, v in values.items() if v is not None and not isinstance(v, dict) and not _is_table_array(v)}
    lines = [f"{_key(k)} = {_value(v)}" for k, v in plain.items()]
    for k, v in values.items():
        name = f"{prefix}{_key(k)}"
        if isinstance(v, dict):
            lines += ["", f"[{name}]", toml_text(v, prefix=f"{name}.").strip("\n")]
        elif _is_table_array(v):
            for table in v:
                lines += ["", f"[[{name}]]", *(f"{_key(key)} = {_value(x)}" for key, x in table.items()
                                                 if x is not None)]
    return "\n".join(lines) + "\n"
