"""``bracemj sweep`` and ``bracemj study initial-values``: the paper's Secs. 4.2-4.3 studies."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from collections.abc import Iterator

from bracemj.errors import ScenarioError

_PAPER_LOADS = "0:1.2:0.2"
_PAPER_CENTERS = "0.8,0.9,1.0"
_PAPER_BRACES = "0.2:1.0:0.05"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj sweep`` and ``bracemj study``."""
    from bracemj.sweep import PAPER_CENTER_Z_M, Grid

    p = subparsers.add_parser(
        "sweep", help="the bracing-position sweep of Figs. 9-16 (357 runs by default)",
        description="Run E*_sum against bracing position for every load and centre (default: the paper's grid), "
                    "write sweep.csv, one figure per load and the table against the paper. Finished runs are "
                    "cached in OUT/cache, so an interrupted sweep resumes where it stopped.",
    )
    p.add_argument("--loads", default=_PAPER_LOADS, metavar="LIST",
                   help=f"hand loads M [kg]: a,b,c or inclusive start:stop:step (default {_PAPER_LOADS})")
    p.add_argument("--centers-y", default=_PAPER_CENTERS, metavar="LIST",
                   help=f"trajectory centres y_c [m] (default {_PAPER_CENTERS}: A, B, C)")
    p.add_argument("--center-z", type=float, default=PAPER_CENTER_Z_M, metavar="Z",
                   help=f"the centres' z_c [m] (default {PAPER_CENTER_Z_M:g})")
    p.add_argument("--braces", default=_PAPER_BRACES, metavar="LIST",
                   help=f"bracing positions y_d2 = y_2(0) [m] (default {_PAPER_BRACES})")
    duration = Grid().duration_s
    p.add_argument("--duration", type=float, default=duration, metavar="S",
                   help=f"seconds per run (default {duration:g})")
    p.add_argument("--out", default="bracemj_sweep", metavar="DIR", help="output folder (default: bracemj_sweep)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="units of work at once: 1 = one process, MuJoCo's threads on every CPU (default); "
                        "N > 1 = a local process pool (or N units on --dask)")
    p.add_argument("--batch-size", type=int, default=None, metavar="N",
                   help="runs per unit of work (default: all missing runs over --workers units)")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the units on a Dask distributed scheduler (e.g. tcp://host:8786); "
                        "needs the 'dask' extra")
    p.add_argument("--no-optimize", action="store_true",
                   help="skip the bounded optimizer between grid points")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run_sweep_command)

    study = subparsers.add_parser("study", help="the paper's other studies",
                                  description="Studies of the paper beyond the sweep.")
    sub = study.add_subparsers(dest="study", metavar="STUDY", parser_class=type(study))
    sub.required = True
    iv = sub.add_parser("initial-values", help="Figs. 5-8: nine initial hand positions, e(t) and e_ij(t)",
                        description="Nine runs from a 3 x 3 grid (0.1 m) of initial hand positions around the "
                                    "centre; figures of e(t) and e_ij(t) and the table against the paper.")
    iv.add_argument("--out", default="bracemj_initial_values", metavar="DIR",
                    help="output folder (default: bracemj_initial_values)")
    iv.set_defaults(run=run_initial_values_command)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C while the sweep runs (the cache keeps every finished unit)."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _grid(args: argparse.Namespace):
    from bracemj.sweep import Grid, parse_values

    if args.workers < 1:
        raise ScenarioError(f"--workers must be >= 1, got {args.workers}")
    if args.batch_size is not None and args.batch_size < 1:
        raise ScenarioError(f"--batch-size must be >= 1, got {args.batch_size}")
    base = Grid().base
    try:
        base = base.replace(duration_s=args.duration)
    except ScenarioError as exc:
        raise ScenarioError(f"--duration: {exc}") from None
    grid = Grid(
        loads_kg=parse_values(args.loads, name="--loads"),
        centers_y_m=parse_values(args.centers_y, name="--centers-y"),
        center_z_m=args.center_z,
        braces_y_m=parse_values(args.braces, name="--braces"),
        duration_s=args.duration,
        base=base,
    )
    grid.scenarios()  # every run validated before anything is written
    return grid


def run_sweep_command(args: argparse.Namespace) -> int:
    """``bracemj sweep``."""
    from bracemj.sweep import sweep

    grid = _grid(args)
    executor = None
    client = None
    if args.dask is not None:
        try:
            from distributed import Client
        except ImportError:
            raise ScenarioError("--dask needs Dask distributed: pip install 'bracemj[dask]'") from None
        client = Client(args.dask)
        executor = client.get_executor()
    try:
        with _sigterm_as_interrupt():
            report = sweep(grid, out_dir=args.out, executor=executor, workers=args.workers,
                           batch_size=args.batch_size, optimize=not args.no_optimize, progress=not args.no_progress)
    finally:
        if client is not None:
            client.close()
    from bracemj.sweep import comparison_markdown

    n = len(report.rows)
    print(f"{n} runs: {report.run.computed} computed, {n - report.run.computed} from the cache"
          + (f", {report.run.rejected} cache entries rejected and recomputed" if report.run.rejected else ""))
    print(comparison_markdown(report.comparison), end="")
    for path in report.files:
        print(f"  wrote {path}")
    sys.stdout.flush()
    return 0


def run_initial_values_command(args: argparse.Namespace) -> int:
    """``bracemj study initial-values``."""
    from bracemj.study import initial_values, write_initial_values

    study = initial_values()
    files = write_initial_values(study, out_dir=args.out)
    print(files[-2].read_text(), end="")
    for path in files:
        print(f"  wrote {path}")
    return 0
