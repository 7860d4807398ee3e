"""What every check family returns: checks with tolerances, measured figures, plots, tables.

A :class:`Check` passes or fails against a tolerance argued from physics, or is undecided when the
run it was measured on is too short to decide it (``undecided``: why, and what run decides it); a
check with ``tolerance=None`` is a measured figure reported with its explanation and decides nothing.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from bracemj.core.case import SETTLE_TIME_S
from bracemj.engine.summary import finite_or_none

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Run lengths of the report: the full report and the short ``--quick`` runs of the tests.
#: ``settle_s`` is where "after the transient" starts (the paper's 3 s; 1 s for quick runs,
#: by then the winding currents (L/R = 0.17 s) and the contact force have settled). In the
#: sliding run the paper's elbow sticks until the moving set-point's PD force overcomes
#: friction, at about 3.1 s; the window starts at 3.5 s, past the stick-slip transition (the
#: residuals are further restricted to steady sliding, :mod:`bracemj.validate.eq1`).
RUNS: dict[bool, dict[str, float]] = {
    False: {"duration_s": 10.0, "settle_s": SETTLE_TIME_S, "slide_duration_s": 6.0, "slide_settle_s": 3.5},
    True: {"duration_s": 2.0, "settle_s": 1.0, "slide_duration_s": 4.5, "slide_settle_s": 3.5},
}


@dataclasses.dataclass(frozen=True)
class Check:
    """One measured figure and, for a check, its tolerance.

    Attributes:
        name: Stable identifier (``family.what``), the key in ``validation.json``.
        description: What is measured and why the tolerance is what it is.
        value: The measured figure.
        unit: Its unit (``"N"``, ``"-"`` for a ratio, ...).
        tolerance: Upper bound the value must not exceed (lower bound when ``at_least``);
            None for a reported figure that decides nothing.
        at_least: The value must be >= tolerance instead of <=.
        undecided: Why the run cannot decide this check and what run can (the check then
            neither passes nor fails), or None.
    """

    name: str
    description: str
    value: float
    unit: str
    tolerance: float | None = None
    at_least: bool = False
    undecided: str | None = None

    @property
    def is_check(self) -> bool:
        """Whether it has a tolerance (a check, decided or not) rather than being a reported figure."""
        return self.tolerance is not None

    @property
    def passed(self) -> bool | None:
        """True/False for a decided check, None for an undecided check or a reported figure."""
        if self.tolerance is None or self.undecided is not None:
            return None
        if not math.isfinite(self.value):
            return False
        return self.value >= self.tolerance if self.at_least else self.value <= self.tolerance

    def to_dict(self) -> dict[str, Any]:
        """The JSON record: name, value, tolerance, unit, passed, why undecided (and the description)."""
        return {
            "name": self.name,
            "value": finite_or_none(self.value),
            "tolerance": self.tolerance,
            "comparison": ">=" if self.at_least else "<=",
            "unit": self.unit,
            "passed": self.passed,
            "undecided": self.undecided,
            "description": self.description,
        }


@dataclasses.dataclass(frozen=True)
class Plot:
    """A PNG figure for the report.

    Attributes:
        title: Heading of the figure.
        png: The PNG bytes.
        caption: What it shows.
    """

    title: str
    png: bytes
    caption: str

    @property
    def data_uri(self) -> str:
        """``data:image/png;base64,...`` for an ``<img>`` in a self-contained page."""
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")


@dataclasses.dataclass(frozen=True)
class Table:
    """A small table for the report (e.g. a convergence study).

    Attributes:
        title: Heading.
        columns: Column headers (with units).
        rows: Rows of cells (numbers are formatted with 4 significant digits).
    """

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]


@dataclasses.dataclass(frozen=True)
class Section:
    """The result of one check family.

    Attributes:
        key: Anchor and JSON key (``eq1``, ``soft_contact``, ...).
        title: Heading.
        explanation: Paragraphs (plain text) explaining what is checked and what limits it.
        checks: Checks and reported figures.
        plots: Figures.
        tables: Tables.
        skipped: Why the family did not run (e.g. Pinocchio missing), or None.
        skipped_checks: Checks of the family that were not run: (name pattern, how many, why)
            each (e.g. ``("dynamics.pin.*", 12, "Pinocchio is not installed ...")``).
    """

    key: str
    title: str
    explanation: tuple[str, ...]
    checks: tuple[Check, ...] = ()
    plots: tuple[Plot, ...] = ()
    tables: tuple[Table, ...] = ()
    skipped: str | None = None
    skipped_checks: tuple[tuple[str, int, str], ...] = ()


def max_rms(x: np.ndarray) -> tuple[float, float]:
    """Max of |x| and root mean square of x (nan for an empty selection)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return float("nan"), float("nan")
    return float(np.max(np.abs(x))), float(np.sqrt(np.mean(x * x)))


def figure_png(fig: Figure) -> bytes:
    """Render a matplotlib figure to PNG bytes and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def new_figure(*, rows: int = 1, height: float = 3.2, sharex: bool = True) -> tuple[Figure, np.ndarray]:
    """A matplotlib figure (Agg backend, no display needed) and its ``rows`` stacked axes (an array),
    sharing one x axis unless ``sharex`` is False (each its own quantity)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(rows, 1, figsize=(8.0, height * rows), squeeze=False, sharex=sharex)
    return fig, axes[:, 0]
