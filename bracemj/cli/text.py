"""The text the commands print: one formatting of every figure (:func:`fmt`) and the summary
of a run."""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from bracemj.core.case import Case
    from bracemj.core.determinacy import Determinacy
    from bracemj.core.model import Arm
    from bracemj.engine.summary import RunSummary

#: Significant figures of every printed figure: enough that a value is never rounded away
#: (2.8e-05 m is not 0.0000 m) and that the paper's four-digit figures (E_sum 1931 J) show.
SIGNIFICANT_FIGURES = 4


def fmt(value: float | None, unit: str = "", *, figures: int = SIGNIFICANT_FIGURES) -> str:
    """``value`` to ``figures`` significant figures, with its unit; never ``-0``.

    Examples: ``fmt(2.8e-5, "m")`` is ``"2.8e-05 m"``, ``fmt(-0.0, "kg")`` is ``"0 kg"``,
    ``fmt(1931.1434, "J")`` is ``"1931 J"``, ``fmt(None, "J")`` is ``"n/a"``.

    Args:
        value: The figure (an int is printed whole; None: not measured).
        unit: Its unit, e.g. ``"m"`` (empty: none).
        figures: Significant figures.
    """
    if value is None:
        return "n/a"
    if isinstance(value, int) and not isinstance(value, bool):
        text = str(value)
    elif not math.isfinite(value):
        text = str(float(value))
    else:
        text = f"{float(value) + 0.0:.{figures}g}"  # + 0.0 turns -0.0 into 0.0
    return f"{text} {unit}" if unit else text


def fmt_many(values: Iterable[float], unit: str = "", *, figures: int = SIGNIFICANT_FIGURES) -> str:
    """Several figures with one unit: ``"93.7, 59.8, 100.6 J"``."""
    text = ", ".join(fmt(v, figures=figures) for v in values)
    return f"{text} {unit}" if unit else text


def fmt_point(values: Iterable[float], unit: str = "m", *, figures: int = SIGNIFICANT_FIGURES) -> str:
    """A point or vector: ``"(0, 0.9, 0.5) m"``."""
    return f"({fmt_many(values, figures=figures)}) {unit}"


def unreachable_part(case: Case, arm: Arm) -> str:
    """Which part of the hand's circle is out of reach, in the case's own terms: the share of
    each period, the times within the period [s] and the middle point of each arc [m]."""
    from bracemj.law.build import circle_in_reach

    inside = circle_in_reach(case, arm)
    if inside.all():
        return "the whole circle is within reach"
    n, period = inside.size, case.trajectory.period_s
    shift = int(np.argmax(inside)) if inside.any() else 0  # start the scan inside, so arcs do not wrap
    outside = ~np.roll(inside, -shift)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], outside.astype(int), [0]])))
    arcs = []
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        t0, t1 = (shift + start) * period / n, (shift + stop) * period / n
        middle = case.trajectory.points(np.array([(t0 + t1) / 2]))[0]
        t0, t1 = t0 % period, t1 % period or period
        across = " (across the period's end)" if t1 < t0 else ""
        arcs.append(f"t = {fmt(t0)}-{fmt(t1, 's')}{across}, around {fmt_point(middle)}")
    beyond = f"brace {case.braces[-1].site!r}" if case.braces else "the first joint"
    return (f"{fmt(100 * (1 - inside.mean()), '%')} of the hand's circle is beyond the reach of the links after "
            f"{beyond}: in each {fmt(period, 's')} period " + "; ".join(arcs) + "; the hand cannot follow it there")


def indeterminacy_line(d: Determinacy) -> str:
    """The one-line warning of a brace whose normal force the joint torques do not fix at q0:
    the unmovable direction d* [-], its normal component s [-], mu [-] and the band of f_n [N]."""
    high = "unbounded" if not math.isfinite(d.band_N[1]) else fmt(d.band_N[1])
    return (f"brace {d.site!r}: its normal force is statically indeterminate at q0: the joints cannot move it "
            f"along ({fmt_many(d.closest, figures=3)}), {fmt(d.normal_component, figures=3)} of it along "
            f"the normal, so the friction along it (mu {fmt(d.friction)}) acts on the joints like normal force: "
            f"f_n may be anywhere in [{fmt(d.band_N[0])}, {high}] N for f_nd {fmt(d.force_N, 'N')} "
            f"(docs/cases.md, statically indeterminate braces)")


def format_summary(summary: RunSummary, *, unreachable: str | None = None) -> str:
    """The text summary of a run that ``bracemj simulate`` prints: status, energies [J], hand
    error [m], each brace's contact and normal force [N], rank(B), steps and wall time [s].

    A run whose circle is partly out of reach (the summary's status ``unreachable`` unless it
    diverged) gets a line saying which part (``unreachable``, from :func:`unreachable_part`).
    """
    s = summary
    sc = s.scenario
    kind = "braced" if sc["braced"] and sc["brace"] else "free"
    lines = [
        f"case {sc['name']}: {kind} arm, load {fmt(sc['load_kg'], 'kg')}, centre "
        f"{fmt_point(sc['trajectory']['center_m'])}, {fmt(sc['duration_s'], 's')} at h = "
        f"{fmt(sc['timestep_s'], 's')}: {s.status}",
    ]
    if not s.trajectory_reachable:
        lines.append("  unreachable: " + (unreachable or "part of the hand's circle is beyond the reach of the "
                                              "links after the last brace; the hand cannot follow it there"))
    lines.append(f"  energy E_sum(T)          {fmt(s.energy_J, 'J')}, per motor {fmt_many(s.energy_per_motor_J, 'J')}")
    if s.energy_after_3s_J is not None:
        lines += [
            f"  energy E*_sum (from 3 s) {fmt(s.energy_after_3s_J, 'J')}",
            f"  hand error after 3 s     max {fmt(s.hand_error_max_after_3s_m, 'm')}, "
            f"rms {fmt(s.hand_error_rms_after_3s_m, 'm')}",
        ]
    for b in s.braces:
        line = f"  brace {b.site:10s}         contact lost {fmt(b.contact_lost_s, 's')}"
        line += "" if b.separation_max_m is None else f" (after 3 s, separation max {fmt(b.separation_max_m, 'm')})"
        if b.normal_force_mean_after_3s_N is not None:
            line += (f", f_n after 3 s mean {fmt(b.normal_force_mean_after_3s_N, 'N')} (f_nd {fmt(b.force_N, 'N')}), "
                     f"Eq. 1 residual max {fmt(b.eq1_residual_max_N, 'N')}")
        lines.append(line)
    if s.rank_B_min is not None:
        lines.append(f"  rank(B) min              {s.rank_B_min} (p = {len(s.braces)})")
    lines.append(f"  {s.steps} steps in {fmt(s.wall_time_s, 's')} wall time")
    return "\n".join(lines)


@contextlib.contextmanager
def run_progress(*, duration_s: float, show: bool) -> Iterator[Callable[[float], None] | None]:
    """A progress bar of one run on stderr (tqdm: simulated seconds done, rate, time left),
    removed when the run ends; yields the ``progress`` callback of
    :func:`bracemj.engine.simulate.simulate` (the share of the run done in each block), or None
    when not ``show``.

    Args:
        duration_s: The run's simulated time T [s] (the bar's total).
        show: Whether to draw it (the CLI: stderr is a terminal and no ``--no-progress``).
    """
    if not show:
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=duration_s, unit="s", desc="simulate (simulated s)", file=sys.stderr, leave=False,
              dynamic_ncols=True, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} s "
                                             "[{elapsed}<{remaining}]") as bar:
        yield lambda share: bar.update(share * duration_s)


@contextlib.contextmanager
def warnings_to_stderr() -> Iterator[None]:
    """Every warning raised inside, as ``bracemj: warning: ...`` lines on stderr when the block
    ends: the compiles (:class:`~bracemj.core.jit.CompileNotice`) in one line first; a lost
    contact (:class:`~bracemj.errors.ContactLostWarning`) not at all (the run's summary says it)."""
    import warnings

    from bracemj.core.jit import CompileNotice
    from bracemj.errors import ContactLostWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    compiled = [w.message for w in caught if issubclass(w.category, CompileNotice)]
    if compiled:
        sys.stderr.write(f"bracemj: warning: {CompileNotice.combined(compiled)}\n")
    for w in caught:
        if not issubclass(w.category, ContactLostWarning | CompileNotice):
            sys.stderr.write(f"bracemj: warning: {w.message}\n")
