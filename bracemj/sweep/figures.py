"""The horseshoe figures (Figs. 10-16): E*_sum against the brace position, one curve per centre."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bracemj.atomic import atomic_path
from bracemj.sweep.compare import center_name
from bracemj.sweep.optimum import TrueOptimum

_STATUS_MARKERS = {"ok": ("o", "full"), "contact-lost": ("x", "none"), "diverged": ("v", "none")}
#: Figure size [in] and resolution [dpi].
FIGSIZE_IN = (6.4, 4.2)
DPI = 120


def plot_load(rows: Sequence[dict[str, Any]], *, force_N: float, load_kg: float, path: str | os.PathLike[str],
              optima: Sequence[TrueOptimum] = (), paper_energy_J: float | None = None) -> Path:
    """One figure: E*_sum against the brace position for each centre of one force and load.

    Runs that lost contact after 3 s are drawn as crosses at their energy, runs that lifted off
    only before 3 s as squares, diverged runs (and runs of 3 s or less, which have no E*) on
    the axis floor; hollow circles
    mark runs whose target circle leaves the reach of the links beyond the brace; stars are
    the optimizer's optima; a dotted line the paper's minimum, if given. Written atomically (PNG).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=FIGSIZE_IN, dpi=DPI)
    mine = [r for r in rows if r["load_kg"] == load_kg and r["force_N"] == force_N]
    finite = [r["energy_after_3s_J"] for r in mine if r["energy_after_3s_J"] is not None]
    floor = min(finite) if finite else 0.0
    for yc in sorted({r["center_y_m"] for r in mine}):
        curve = sorted((r for r in mine if r["center_y_m"] == yc), key=lambda r: r["brace_y_m"])
        ok = [r for r in curve if r["status"] == "ok" and r["energy_after_3s_J"] is not None]
        line, = ax.plot([r["brace_y_m"] for r in ok], [r["energy_after_3s_J"] / 1000.0 for r in ok], "-",
                        label=f"{center_name(yc)} ({yc:g}, {mine[0]['center_z_m']:g}) m")
        color = line.get_color()
        for r in curve:
            marker, fill = _STATUS_MARKERS[r["status"]]
            if r["status"] == "ok" and r["run_status"] == "contact-lost":
                marker = "s"
            y = floor if r["energy_after_3s_J"] is None else r["energy_after_3s_J"]
            face = color if (fill == "full" and r["trajectory_reachable"]) else "none"
            ax.plot([r["brace_y_m"]], [y / 1000.0], marker, color=color, markerfacecolor=face, markersize=6)
        for t in optima:
            if t.force_N == force_N and t.load_kg == load_kg and t.center_y_m == yc:
                ax.plot([t.brace_y_m], [t.energy_after_3s_J / 1000.0], "*", color=color, markersize=12,
                        markeredgecolor="k")
    if paper_energy_J is not None:
        ax.axhline(paper_energy_J / 1000.0, color="0.5", ls=":", lw=1,
                   label=f"paper min E* = {paper_energy_J / 1000:.1f} kJ")
    ax.plot([], [], "s", color="k", label="lift-off before 3 s only (included)")
    ax.plot([], [], "x", color="k", label="contact lost after 3 s (excluded)")
    ax.plot([], [], "v", color="k", markerfacecolor="none", label="diverged (excluded)")
    ax.plot([], [], "o", color="k", markerfacecolor="none", label="circle partly out of reach")
    ax.plot([], [], "*", color="k", markersize=10, label="optimizer optimum")
    ax.set_xlabel("brace position y (paper: y_d2 = y_2(0)) [m]")
    ax.set_ylabel("E*_sum (3 s to T) [kJ]")
    ax.set_title(f"Energy against brace position, M = {load_kg:g} kg, f_nd = {force_N:g} N")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path
