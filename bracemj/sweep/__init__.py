"""The bracing-position sweep of Sec. 4.3 (Figs. 9-16), for any braced case.

Modules, in the order the data flows:

- :mod:`~bracemj.sweep.paper`: the paper's grid (Fig. 9) and its reported optima (R5, R6);
- :mod:`~bracemj.sweep.grid`: grid axes, their parsing, and the cases a grid makes;
- :mod:`~bracemj.sweep.runner`: cached units of work on any ``concurrent.futures.Executor``;
- :mod:`~bracemj.sweep.table`: ``sweep.csv`` and the best grid point of each curve;
- :mod:`~bracemj.sweep.optimum`: the bounded optimizer between grid points;
- :mod:`~bracemj.sweep.compare`: the optima against the paper;
- :mod:`~bracemj.sweep.figures`: the horseshoe figures;
- :mod:`~bracemj.sweep.report`: :func:`sweep`, all of the above into one folder.
"""

from bracemj.sweep.compare import comparison_markdown, comparison_rows
from bracemj.sweep.grid import MAX_RUNS, STATUSES, Grid, parse_values, sweep_status
from bracemj.sweep.optimum import TrueOptimum, true_optima
from bracemj.sweep.report import SweepReport, sweep
from bracemj.sweep.runner import SweepCancelled, SweepRun, run_sweep
from bracemj.sweep.table import GridOptimum, csv_columns, grid_optima, read_csv

__all__ = [
    "MAX_RUNS",
    "STATUSES",
    "Grid",
    "GridOptimum",
    "SweepCancelled",
    "SweepReport",
    "SweepRun",
    "TrueOptimum",
    "comparison_markdown",
    "comparison_rows",
    "csv_columns",
    "grid_optima",
    "parse_values",
    "read_csv",
    "run_sweep",
    "sweep",
    "sweep_status",
    "true_optima",
]
