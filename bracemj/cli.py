"""The ``bracemj`` command line.

Every subcommand lives in a module that provides ``add_parser(subparsers)`` and sets
``run(args) -> int`` as the parser's default. Library code raises; this module alone prints
one line and exits: 2 for bad input (:class:`~bracemj.errors.ScenarioError`,
:class:`~bracemj.errors.ModelError`, unknown options), 1 for a simulation that diverged.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence

from bracemj.errors import BracemjError, SimulationDiverged
from bracemj.scenario import Scenario

#: Subcommand modules, each with ``add_parser(subparsers)``.
COMMAND_MODULES: tuple[str, ...] = ("bracemj.cli", "bracemj.cli_sweep", "bracemj.cli_render", "bracemj.validate.cli")

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 1


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_BAD_INPUT)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario options shared by ``simulate``, ``render`` and ``view``."""
    d = Scenario()
    g = parser.add_argument_group("scenario (defaults: the paper's Sec. 4.1 braced case)")
    g.add_argument("--free", action="store_true", help="no table: the unbraced arm, v = K_v l")
    g.add_argument("--load", type=float, default=d.load_kg, metavar="KG", help="hand load M [kg] (>= 0)")
    g.add_argument("--center", type=float, nargs=2, default=d.center_m, metavar=("Y", "Z"),
                   help="trajectory centre [m] (default 0.9 0.5)")
    g.add_argument("--radius", type=float, default=d.radius_m, metavar="M", help="trajectory radius [m]")
    g.add_argument("--period", type=float, default=d.period_s, metavar="S", help="trajectory period [s]")
    g.add_argument("--brace", type=float, default=d.brace_y_m, metavar="Y",
                   help="bracing position y_d2 = y_2(0) [m] (default 0.4)")
    g.add_argument("--hand0", type=float, nargs=2, default=None, metavar=("Y", "Z"),
                   help="initial hand position [m] (default: the centre)")
    g.add_argument("--force", type=float, default=d.force_N, metavar="N", help="desired normal force f_nd [N]")
    g.add_argument("--duration", type=float, default=d.duration_s, metavar="S", help="simulated time [s]")
    g.add_argument("--timestep", type=float, default=d.timestep_s, metavar="S", help="physics step [s]")
    g.add_argument("--friction", type=float, default=d.table_friction, metavar="MU",
                   help="table friction coefficient mu (0 = frictionless)")
    g.add_argument("--controller-friction", type=float, default=d.controller_friction, metavar="K",
                   help="the controller's sliding-friction K of Eq. 13, 0 <= K < 1")
    g.add_argument("--reducer-side", choices=("rotor", "joint"), default=d.reducer_friction_side,
                   help="where the reducer friction d_m acts (see README)")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Build (and so validate) the scenario the shared options describe."""
    return Scenario(
        braced=not args.free,
        load_kg=args.load,
        center_m=tuple(args.center),
        radius_m=args.radius,
        period_s=args.period,
        brace_y_m=args.brace,
        hand0_m=None if args.hand0 is None else tuple(args.hand0),
        force_N=args.force,
        duration_s=args.duration,
        timestep_s=args.timestep,
        table_friction=args.friction,
        controller_friction=args.controller_friction,
        reducer_friction_side=args.reducer_side,
    )


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj simulate``."""
    p = subparsers.add_parser("simulate", help="run one scenario and write summary.json, timeseries.npz",
                              description="Run one scenario (default: the paper's braced case, 30 s).")
    add_scenario_arguments(p)
    p.add_argument("--out", default="bracemj_out", metavar="DIR", help="output folder (default: bracemj_out)")
    p.add_argument("--record-every", type=int, default=1, metavar="K",
                   help="keep every K-th step in timeseries.npz (the summary uses every step)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of the text summary")
    p.set_defaults(run=run_simulate)


def _human(summary: dict) -> str:
    s = summary
    sc = s["scenario"]
    kind = "braced" if sc["braced"] else "free"
    lines = [
        f"{kind} arm, load {sc['load_kg']:g} kg, centre {tuple(sc['center_m'])} m, brace {sc['brace_y_m']:g} m, "
        f"{sc['duration_s']:g} s at h = {sc['timestep_s']:g} s: {s['status']}",
        f"  energy E_sum(T)          {s['energy_J']:10.1f} J   per motor "
        + ", ".join(f"{e:.1f}" for e in s["energy_per_motor_J"]),
    ]
    if s["energy_after_3s_J"] is not None:
        lines += [
            f"  energy E*_sum (from 3 s) {s['energy_after_3s_J']:10.1f} J",
            f"  hand error after 3 s     max {s['hand_error_max_after_3s_m']:.4f} m, "
            f"rms {s['hand_error_rms_after_3s_m']:.4f} m",
        ]
        if sc["braced"]:
            lines += [
                f"  normal force after 3 s   mean {s['normal_force_mean_after_3s_N']:.2f} N (f_nd {sc['force_N']:g} N)",
                f"  Eq. 1 residual after 3 s max {s['eq1_residual_max_N']:.4f} N, rms {s['eq1_residual_rms_N']:.4f} N",
            ]
    if sc["braced"]:
        lines.append(f"  contact lost             {s['contact_lost_s']:.3f} s")
    if not s["trajectory_reachable"]:
        lines.append("  note: part of the target circle is out of reach of links 3-4 from this brace")
    lines.append(f"  {s['steps']} steps in {s['wall_time_s']:.2f} s wall time")
    return "\n".join(lines)


def run_simulate(args: argparse.Namespace) -> int:
    """``bracemj simulate``: run, write the outputs, print a summary."""
    import warnings

    from bracemj.errors import ContactLostWarning
    from bracemj.simulate import simulate

    scenario = scenario_from_args(args)
    if args.record_every < 1:
        raise_bad_input(f"--record-every must be >= 1, got {args.record_every}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)  # reported in the summary below
        result = simulate(scenario, record_every=args.record_every)
    out = result.save(args.out)
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        print(_human(result.summary))
        print(f"  wrote {out / 'summary.json'} and {out / 'timeseries.npz'}")
    return 0


def raise_bad_input(message: str) -> None:
    """Raise the error that the CLI reports as bad input (exit code 2)."""
    from bracemj.errors import ScenarioError

    raise ScenarioError(message)


def build_parser() -> argparse.ArgumentParser:
    """The full ``bracemj`` parser with every registered subcommand."""
    from bracemj import __version__

    parser = _Parser(prog="bracemj", description="MuJoCo simulation of the bracing manipulator (Kondo et al.).")
    parser.add_argument("--version", action="version", version=f"bracemj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``bracemj`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except SimulationDiverged as exc:
        sys.stderr.write(f"bracemj: error: {exc}\n")
        return EXIT_DIVERGED
    except BracemjError as exc:
        sys.stderr.write(f"bracemj: error: {exc}\n")
        return EXIT_BAD_INPUT
    except OSError as exc:  # an output or input path the user gave cannot be used
        sys.stderr.write(f"bracemj: error: {exc.strerror or exc}: {exc.filename or ''}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write("bracemj: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
