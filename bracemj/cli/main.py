"""The ``bracemj`` command line.

Every subcommand lives in a module that provides ``add_parser(subparsers)`` and sets
``run(args) -> int`` as the parser's default. Library code raises; this module alone prints
one line and exits: 2 for bad input (:class:`~bracemj.errors.CaseError`,
:class:`~bracemj.errors.ModelError`, unknown options), 1 for a simulation that diverged.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import importlib
import json
import os
import sys
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from bracemj.cli.text import fmt, format_summary, indeterminacy_line, run_progress, unreachable_part, warnings_to_stderr
from bracemj.core.case import CONTROLLERS, FORCE_LAWS, did_you_mean
from bracemj.errors import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, BracemjError, SimulationDiverged, one_line

if TYPE_CHECKING:
    from bracemj.core.case import Case
    from bracemj.core.model import Arm

#: Subcommand modules, each with ``add_parser(subparsers)``.
COMMAND_MODULES: tuple[str, ...] = ("bracemj.cli.main", "bracemj.cli.sweep", "bracemj.cli.render",
                                    "bracemj.cli.validate", "bracemj.cli.floor", "bracemj.cli.plot",
                                    "bracemj.cli.identify")

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 1

#: The folder every command writes under by default: ``simulate`` into it (its summary.json
#: and timeseries.npz), the others into ``OUT_ROOT/<command>`` (``.gitignore`` ignores it).
OUT_ROOT = "bracemj_out"


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit code 2, with option
    abbreviations off (``--dur`` is an error, not ``--duration``)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_BAD_INPUT)


#: The case options: dest -> (flag, argparse keywords, help group). ``add_case_arguments``
#: adds all of them or a selection; ``case_from_args`` applies whichever a parser has.
_CASE_OPTIONS: dict[str, tuple[str, dict, str]] = {
    "case": ("--case", dict(default="paper", metavar="NAME_OR_FILE",
                            help="a shipped case name or a case file (.toml) (default: paper)"), "case"),
    "free": ("--free", dict(action="store_true", help="no surfaces: the unbraced arm, v = K_v l"), "case"),
    "load": ("--load", dict(type=float, metavar="KG", help="hand load M [kg] (>= 0)"), "case"),
    "center": ("--center", dict(type=float, nargs="+", metavar="M",
                                help="trajectory centre: Y Z (keeps the case's x) or X Y Z [m]"), "case"),
    "radius": ("--radius", dict(type=float, metavar="M", help="trajectory radius [m]"), "case"),
    "period": ("--period", dict(type=float, metavar="S", help="trajectory period [s]"), "case"),
    "brace": ("--brace", dict(type=float, metavar="Y",
                              help="first brace's target y [m], placed on its surface (paper: y_d2 = y_2(0))"), "case"),
    "hand0": ("--hand0", dict(type=float, nargs="+", metavar="M",
                              help="initial hand position: Y Z or X Y Z [m] (default: the centre)"), "case"),
    "force": ("--force", dict(type=float, nargs="+", metavar="N",
                              help="desired normal force f_nd [N]: one for every brace, or one per brace"), "case"),
    "duration": ("--duration", dict(type=float, metavar="S", help="simulated time [s]"), "case"),
    "timestep": ("--timestep", dict(type=float, metavar="S", help="physics step [s]"), "case"),
    "friction": ("--friction", dict(type=float, metavar="MU",
                                    help="every surface's friction coefficient mu (0 = frictionless)"), "case"),
    "controller_friction": ("--controller-friction", dict(
        type=float, metavar="K", help="the controller's sliding-friction K of Eq. 13 for every brace, 0 <= K < 1"),
        "case"),
    "force_law": ("--force-law", dict(choices=sorted(FORCE_LAWS),
                                      help="every brace's force law: normal (Eq. 1 on the normal rows, the paper's) or "
                                           "contact (the tangential force set too, the torque through a current loop; "
                                           "planes only)"), "case"),
    "reducer_side": ("--reducer-side", dict(choices=("rotor", "joint"),
                                            help="where the reducer friction d_m acts (see docs/parameters.md)"),
                     "case"),
    "controller": ("--controller", dict(choices=sorted(CONTROLLERS),
                                        help="the control law (default: the case's, paper = Eqs. 23-25)"), "case"),
    "kp_hand": ("--kp-hand", dict(type=float, metavar="N_PER_M",
                                  help="hand task K_p of Eq. 24 [N/m] (trajectory.kp_N_per_m, >= 0)"), "gains"),
    "kd_hand": ("--kd-hand", dict(type=float, metavar="NS_PER_M",
                                  help="hand task K_d of Eq. 24 [N s/m] (trajectory.kd_Ns_per_m, >= 0)"), "gains"),
    "kp_brace": ("--kp-brace", dict(type=float, metavar="N_PER_M",
                                    help="every brace's tangential K_p [N/m] (brace kp_N_per_m, >= 0)"), "gains"),
    "kd_brace": ("--kd-brace", dict(type=float, metavar="NS_PER_M",
                                    help="every brace's tangential K_d [N s/m] (brace kd_Ns_per_m, >= 0)"), "gains"),
    "posture_kp": ("--posture-kp", dict(type=float, metavar="NM_PER_RAD",
                                        help="null-space posture stiffness [N m/rad] (posture.kp_Nm_per_rad, >= 0; "
                                             "0 = off)"), "gains"),
    "posture_kd": ("--posture-kd", dict(type=float, metavar="NMS_PER_RAD",
                                        help="null-space posture damping [N m s/rad] (posture.kd_Nms_per_rad, >= 0)"),
                   "gains"),
    "plant": ("--plant", dict(action="append", metavar="KEY=VALUE",
                              help="a [plant] key (how the stepped robot differs from the MJCF; docs/robot.md), "
                                   "VALUE a TOML value, e.g. motorconst_scale=0.97 or body.link4.mass_scale=0.95; "
                                   "repeatable"), "robot"),
    "model": ("--model", dict(action="append", metavar="KEY=VALUE",
                              help="a [model] key (how the controller's model differs from the MJCF), likewise"),
              "robot"),
    "sensors": ("--sensors", dict(action="append", metavar="KEY=VALUE",
                                  help="a [sensors] key (what the controller sees and when), e.g. "
                                       "control_period_s=0.001; repeatable"), "robot"),
    "robust": ("--robust", dict(action="store_true", default=None,
                                help="identify the model from the sensors on the free arm first, then observe "
                                     "the brace force from the measured currents and correct f_nd "
                                     "(case key robust = true; docs/robustness.md)"), "robot"),
}
_GROUP_TITLES = {"case": "case (default: the paper's Sec. 4.1 braced case; see 'bracemj cases')",
                 "gains": "gains (default: the case's)",
                 "robot": "the robot is not its model (default: the case's [plant], [model], [sensors])"}


def add_case_arguments(parser: argparse.ArgumentParser, *, only: Collection[str] | None = None) -> None:
    """The case options shared by the commands: the case and the overrides of its fields
    (each default: the case's own value).

    Args:
        parser: Where to add them.
        only: The option dests to add (default: all); a command that varies some fields itself
            (the sweep's grid) adds the others only.
    """
    unknown = sorted(set(only or ()) - set(_CASE_OPTIONS))
    if unknown:
        raise ValueError(f"unknown case options {unknown}; valid: {sorted(_CASE_OPTIONS)}")
    groups: dict[str, argparse._ArgumentGroup] = {}
    for dest, (flag, kwargs, group) in _CASE_OPTIONS.items():
        if only is None or dest in only:
            if group not in groups:
                groups[group] = parser.add_argument_group(_GROUP_TITLES[group])
            groups[group].add_argument(flag, dest=dest, **kwargs)


def _point(values: list[float], *, base: tuple[float, float, float], option: str) -> tuple[float, float, float]:
    if len(values) == 2:
        return (base[0], values[0], values[1])
    if len(values) == 3:
        return tuple(values)  # type: ignore[return-value]
    raise_bad_input(f"{option} takes Y Z or X Y Z [m], got {len(values)} numbers")
    raise AssertionError  # unreachable: raise_bad_input raises


def _given(args: argparse.Namespace, pairs: tuple[tuple[str, str], ...]) -> dict:
    """{field: value} of the options (option dest, case field) that were given (not None)."""
    return {field: getattr(args, option) for option, field in pairs if getattr(args, option, None) is not None}


def _table_overrides(items: list[str], *, base: dict, option: str) -> dict:
    """``base`` (a table's ``to_dict()``) with each ``KEY=VALUE`` of ``items`` set (KEY dotted
    into sub-tables, VALUE parsed as a TOML value, so 2000 stays a whole number)."""
    import copy
    import tomllib

    out = copy.deepcopy(base)
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise_bad_input(f"{option} takes KEY=VALUE, got {item!r}")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            raise_bad_input(f"{option} {key}: VALUE must be a TOML value (a number, a list [x, y, z], true/false, "
                            f"a quoted string), got {text!r}")
        *path, last = key.split(".")
        node = out
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise_bad_input(f"{option} {key}: {part!r} is not a table")
        node[last] = value
    return out


def _robot_overrides(case, args: argparse.Namespace):
    """``case`` with the ``--plant``, ``--model`` and ``--sensors`` overrides applied."""
    from bracemj.core.plant import Corrections
    from bracemj.core.sensors import Sensors

    changes = {}
    for name in ("plant", "model"):
        if getattr(args, name):
            table = _table_overrides(getattr(args, name), base=getattr(case, name).to_dict(), option=f"--{name}")
            changes[name] = Corrections.from_dict(table, where=f"--{name}")
    if args.sensors:
        changes["sensors"] = Sensors.from_dict(_table_overrides(args.sensors, base=case.sensors.to_dict(),
                                                                option="--sensors"), where="--sensors")
    if args.robust:
        changes["robust"] = True
    return case.replace(**changes) if changes else case


def case_from_args(args: argparse.Namespace) -> Case:
    """Load the case, apply the override options and check the result (its model builds and
    has joints enough for its tasks, :func:`~bracemj.core.model.check_task_rows`) before any work,
    and warn of every brace whose normal force is statically indeterminate at q0.

    Options the command's parser does not have (see ``add_case_arguments(only=...)``) leave
    the case's values."""
    return case_and_arm_from_args(args)[0]


def case_and_arm_from_args(args: argparse.Namespace) -> tuple[Case, Arm]:
    """:func:`case_from_args` and the :class:`~bracemj.core.model.Arm` its checks built, for a
    command that runs it (the model is built once)."""
    from bracemj.core.case import load_case
    from bracemj.core.model import build_model, check_task_rows
    from bracemj.core.surfaces import lift

    args = argparse.Namespace(**{**{dest: None for dest in _CASE_OPTIONS}, "free": False, **vars(args)})
    case = load_case(args.case)
    top = _given(args, (("load", "load_kg"), ("duration", "duration_s"), ("timestep", "timestep_s"),
                        ("reducer_side", "reducer_friction_side"), ("controller", "controller")))
    if args.free:
        top["braced"] = False
    if args.hand0 is not None:
        top["hand0_m"] = _point(args.hand0, base=case.initial_hand_m, option="--hand0")
    case = case.replace(**top) if top else case
    posture = _given(args, (("posture_kp", "kp_Nm_per_rad"), ("posture_kd", "kd_Nms_per_rad")))
    case = case.replace(posture=dataclasses.replace(case.posture, **posture)) if posture else case
    traj = _given(args, (("kp_hand", "kp_N_per_m"), ("kd_hand", "kd_Ns_per_m")))
    if args.center is not None:
        traj["center_m"] = _point(args.center, base=case.trajectory.center_m, option="--center")
    if args.radius is not None:
        traj["radius_m"] = args.radius
    if args.period is not None:
        traj["period_s"] = args.period
    case = case.replace_trajectory(**traj) if traj else case
    if (args.brace is not None or args.force is not None) and not case.braces:
        raise_bad_input(f"--brace and --force need a case with braces; case {case.name!r} has none")
    if args.brace is not None:
        b0 = case.braces[0]
        target = lift(b0.surface, (b0.target_m[0], args.brace, b0.target_m[2]))
        case = case.replace_brace(0, target_m=tuple(target.tolist()))
    if args.force is not None:
        forces = args.force * len(case.braces) if len(args.force) == 1 else args.force
        if len(forces) != len(case.braces):
            raise_bad_input(f"--force takes 1 or {len(case.braces)} values (one per brace), got {len(args.force)}"
                            if len(case.braces) > 1 else f"--force takes 1 value (one brace), got {len(args.force)}")
        for i, f in enumerate(forces):
            case = case.replace_brace(i, force_N=f)
    if (args.kp_brace is not None or args.kd_brace is not None) and not case.braces:
        raise_bad_input(f"--kp-brace and --kd-brace need a case with braces; case {case.name!r} has none")
    every_brace = _given(args, (("friction", "friction"), ("controller_friction", "controller_friction"),
                                ("force_law", "force_law"),
                                ("kp_brace", "kp_N_per_m"), ("kd_brace", "kd_Ns_per_m")))
    for i in range(len(case.braces) if every_brace else 0):
        case = case.replace_brace(i, **every_brace)
    case = _robot_overrides(case, args)
    arm = build_model(case)
    check_task_rows(case, arm)  # the model's own checks and the rank rule, before any work
    _warn_indeterminate(case, arm)
    return case, arm


def _warn_indeterminate(case, arm) -> None:
    """One warning line on stderr per brace whose normal force is statically indeterminate at q0."""
    from bracemj.core.determinacy import brace_determinacy
    from bracemj.law.build import initial_data

    if case.braced:
        for d in brace_determinacy(case, arm.model, initial_data(case, arm)):
            if not d.determined:
                sys.stderr.write(f"bracemj: warning: {indeterminacy_line(d)}\n")


def add_cases_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj cases``."""
    p = subparsers.add_parser("cases", help="list the shipped case files",
                              description="List the shipped cases (use one with --case NAME, or give any case file).")
    p.set_defaults(run=run_cases)


def run_cases(args: argparse.Namespace) -> int:
    """``bracemj cases``: one line per shipped case."""
    from bracemj.core.case import load_case, shipped_cases

    for name, path in shipped_cases().items():
        case = load_case(name)
        braces = ", ".join(f"{b.site} on a {b.surface.kind} at {fmt(b.force_N, 'N')}" for b in case.braces) or "free"
        print(f"{name:22s} {len(case.joints)} joints, {braces}  ({path})")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj simulate``."""
    p = subparsers.add_parser("simulate", help="run one case and write summary.json, timeseries.npz",
                              description="Run one case (default: the paper's braced case, 30 s).")
    add_case_arguments(p)
    p.add_argument("--out", default=OUT_ROOT, metavar="DIR", help=f"output folder (default: {OUT_ROOT})")
    p.add_argument("--record-every", type=int, default=1, metavar="K",
                   help="keep every K-th step in timeseries.npz (the summary uses every step)")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout instead of the text summary")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (it is drawn on stderr only when stderr is a terminal)")
    p.add_argument("--brace-optimizer", choices=("lookahead", "extremum"), default=None,
                   help="move the first brace while the arm runs: lookahead (internal model) or extremum "
                        "(measured energy per period) (see docs/online.md)")
    p.add_argument("--load-schedule", default=None, metavar="T:KG,...",
                   help='change the hand load at these times without telling the controller, e.g. "0:0,40:1.2"')
    p.set_defaults(run=run_simulate)
    add_cases_parser(subparsers)


def run_simulate(args: argparse.Namespace) -> int:
    """``bracemj simulate``: run, write the outputs, print a summary."""
    from bracemj.engine.simulate import simulate

    out_dir = check_out_dir(args.out)
    case, arm = case_and_arm_from_args(args)
    if args.brace_optimizer is not None or args.load_schedule is not None:
        from bracemj.cli.online import run_simulate_online

        return run_simulate_online(args, case=case, out_dir=out_dir)
    if args.record_every < 1:
        raise_bad_input(f"--record-every must be >= 1, got {args.record_every}")
    with warnings_to_stderr():
        with run_progress(duration_s=case.duration_s, show=sys.stderr.isatty() and not args.no_progress) as progress:
            result = simulate(case, record_every=args.record_every, arm=arm, progress=progress)
    out = result.save(out_dir)
    if args.json:
        print(json.dumps(result.summary.to_dict(), indent=2))
    else:
        unreachable = None if result.summary.trajectory_reachable else unreachable_part(case, arm)
        print(format_summary(result.summary, unreachable=unreachable))
        print(f"  wrote {out / 'summary.json'} and {out / 'timeseries.npz'}")
    return 0


def check_out_dir(value: str, *, option: str = "--out") -> Path:
    """The output folder ``value``, checked before any work: not empty, not a file, and
    creatable here (the folders it lacks are made and removed again, so a failed run leaves
    nothing behind; results create them when they are saved).

    Raises:
        CaseError: One line naming the option and the problem (exit code 2).
    """
    if not value.strip():
        raise_bad_input(f"{option} must name a folder, got an empty string")
    path = Path(value).expanduser()
    if path.exists() and not path.is_dir():
        raise_bad_input(f"{option} {value}: exists and is not a folder")
    missing = []
    probe = path
    while not probe.exists():
        missing.append(probe)
        probe = probe.parent
    if not probe.is_dir():
        raise_bad_input(f"{option} {value}: {probe} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        writable = os.access(path, os.W_OK | os.X_OK)
    except OSError as exc:
        raise_bad_input(f"{option} {value}: cannot create the folder: {_refusal(exc, missing[-1].name, probe)}")
    finally:
        for folder in missing:
            if folder.is_dir():
                folder.rmdir()
    if not writable:
        raise_bad_input(f"{option} {value}: the folder is not writable")
    return path


def _refusal(exc: OSError, name: str, parent: Path) -> str:
    """Why the folder ``name`` could not be made in the existing folder ``parent``, in words."""
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"no permission to make folders in {parent}"
    if exc.errno == errno.EROFS:
        return f"{parent} is on a read-only file system"
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device of {parent}"
    if exc.errno == errno.ENOENT and parent.is_dir():
        return f"{parent} does not take new folders (its file system refused {name!r})"
    return f"{parent}: {exc.strerror or exc}"


def raise_bad_input(message: str) -> None:
    """Raise the error that the CLI reports as bad input (exit code 2)."""
    from bracemj.errors import CaseError

    raise CaseError(message)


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


def _chosen(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The (sub)command parser that ``args`` came through, so errors point at its help."""
    while True:
        actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not actions or getattr(args, actions[0].dest, None) is None:
            return parser
        parser = actions[0].choices[getattr(args, actions[0].dest)]


def stdout_closed() -> bool:
    """Whether stdout is a pipe whose reader has left (poll reports an error on its write end);
    False for a stdout without a file descriptor (a test's capture)."""
    import io
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError, io.UnsupportedOperation):
        return False


def main(argv: Sequence[str] | None = None, *, parser: argparse.ArgumentParser | None = None) -> int:
    """Entry point of the ``bracemj`` console script.

    Args:
        argv: The arguments (default: ``sys.argv[1:]``).
        parser: :func:`build_parser`'s parser, if already built (``bracemj.__main__`` builds it
            while Ctrl-C exits at once).
    """
    try:
        return _main(argv, build_parser() if parser is None else parser)
    except KeyboardInterrupt:  # also while the subcommands' modules are imported
        sys.stderr.write("bracemj: interrupted\n")
        return EXIT_INTERRUPTED


def _main(argv: Sequence[str] | None, parser: argparse.ArgumentParser) -> int:
    args, extra = parser.parse_known_args(argv)
    if extra:
        chosen = _chosen(parser, args)
        options = [o for a in chosen._actions for o in a.option_strings]
        flags = [e.split("=", 1)[0] for e in extra if e.startswith("--")]
        hint = did_you_mean(flags, options, prefix="--")
        chosen.error(f"unrecognized arguments: {' '.join(extra)}{'; ' + hint if hint else ''}")
    try:
        return int(args.run(args))
    except SimulationDiverged as exc:
        sys.stderr.write(f"bracemj: error: {one_line(exc)}\n")
        return EXIT_DIVERGED
    except BracemjError as exc:
        sys.stderr.write(f"bracemj: error: {one_line(exc)}\n")
        return EXIT_BAD_INPUT
    except BrokenPipeError as exc:
        if stdout_closed():  # the reader of stdout left (``| head``): nothing more to say, nobody to say it to
            return EXIT_BROKEN_PIPE
        sys.stderr.write(f"bracemj: error: {exc.strerror or exc}\n")  # another pipe, e.g. a Dask connection
        return EXIT_BAD_INPUT
    except OSError as exc:  # an output or input path the user gave cannot be used
        sys.stderr.write(f"bracemj: error: {exc.strerror or exc}: {exc.filename or ''}\n")
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
