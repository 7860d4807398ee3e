"""The horseshoe figures (Figs. 10-16): E*_sum against the brace position, one curve per centre;
and the figures of a ``--vary`` sweep: energy against one field, or a map over two."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bracemj.atomic import atomic_path
from bracemj.studies.sweep.compare import center_name
from bracemj.studies.sweep.optimum import TrueOptimum

_STATUS_MARKERS = {"ok": ("o", "full"), "contact-lost": ("x", "none"), "unreachable": ("o", "none"),
                   "not-tracking": ("s", "none"),
                   "diverged": ("v", "none")}
#: The axis label of each energy column a figure can show.
ENERGY_LABELS = {"energy_after_3s_J": "E*_sum (3 s to T) [kJ]", "energy_J": "E_sum (0 to T) [kJ]"}
#: Figure size [in] and resolution [dpi].
FIGSIZE_IN = (6.4, 4.2)
DPI = 120


def plot_load(rows: Sequence[dict[str, Any]], *, force_N: float, load_kg: float, path: str | os.PathLike[str],
              optima: Sequence[TrueOptimum] = (), paper_energy_J: float | None = None,
              paper_plane: bool = True) -> Path:
    """One figure: E*_sum against the brace position for each centre of one force and load.

    Runs that lost contact after 3 s are drawn as crosses at their energy, runs that lifted off
    only before 3 s as squares, diverged runs (and runs of 3 s or less, which have no E*) on
    the axis floor; hollow circles
    mark runs whose target circle leaves the reach of the links beyond the brace; stars are
    the optimizer's optima; a dotted line the paper's minimum, if given. Centres are labelled
    (y, z) in the paper's plane (``paper_plane``, the rows of
    :func:`~bracemj.studies.sweep.table.csv_row` with it), else (x, y, z). Written atomically (PNG).
    """
    fig, ax = _axes()
    mine = [r for r in rows if r["load_kg"] == load_kg and r["force_N"] == force_N]
    finite = [r["energy_after_3s_J"] for r in mine if r["energy_after_3s_J"] is not None]
    floor = min(finite) if finite else 0.0
    for yc in sorted({r["center_y_m"] for r in mine}):
        curve = sorted((r for r in mine if r["center_y_m"] == yc), key=lambda r: r["brace_y_m"])
        ok = [r for r in curve if r["status"] == "ok" and r["energy_after_3s_J"] is not None]
        line, = ax.plot([r["brace_y_m"] for r in ok], [r["energy_after_3s_J"] / 1000.0 for r in ok], "-",
                        label=_center_label(curve[0], paper_plane=paper_plane))
        color = line.get_color()
        groups: dict[tuple[str, str], list[tuple[float, float]]] = {}  # one artist per marker style
        for r in curve:
            marker, fill = _STATUS_MARKERS[r["status"]]
            if r["status"] == "ok" and r["run_status"] == "contact-lost":
                marker = "s"
            y = floor if r["energy_after_3s_J"] is None else r["energy_after_3s_J"]
            face = color if fill == "full" else "none"
            groups.setdefault((marker, face), []).append((r["brace_y_m"], y / 1000.0))
        for (marker, face), points in groups.items():
            xs, ys = zip(*points, strict=True)
            ax.plot(xs, ys, marker, linestyle="none", color=color, markerfacecolor=face, markersize=6)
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
    ax.plot([], [], "o", color="k", markerfacecolor="none", label="circle partly out of reach (excluded)")
    ax.plot([], [], "*", color="k", markersize=10, label="optimizer optimum")
    ax.set_xlabel("brace position y (paper: y_d2 = y_2(0)) [m]" if paper_plane else
                  "first brace's target y, on its surface [m]")
    ax.set_ylabel(ENERGY_LABELS["energy_after_3s_J"])
    ax.set_title(f"Energy against brace position, M = {load_kg:g} kg, f_nd = {force_N:g} N")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def _center_label(row: dict[str, Any], *, paper_plane: bool) -> str:
    """A curve's centre: the paper's name and (y, z), or (x, y, z) off the paper's plane."""
    y, z = row["center_y_m"], row["center_z_m"]
    if paper_plane:
        return f"{center_name(y)} ({y:g}, {z:g}) m"
    return f"centre ({row['center_x_m']:g}, {y:g}, {z:g}) m"


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as PNG, atomically."""
    fig.tight_layout()
    # tight_layout leaves a placeholder layout engine, for which savefig would lay out and draw
    # the whole figure once more, unrendered, before the real draw (the pixels are the same).
    fig.set_layout_engine(None)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def _axes() -> tuple[Any, Any]:
    """A figure on an Agg canvas and its axes, without pyplot (no GUI backend, no global figure
    list to close: its import alone costs about 0.4 s of a sweep).

    On its own Agg canvas the figure's ``tight_layout`` and ``savefig`` share one renderer, and so
    measure each text once; on matplotlib's base canvas each makes a renderer of its own (the
    same pixels).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def plot_field(rows: Sequence[dict[str, Any]], *, field: str, energy: str, title: str,
               path: str | os.PathLike[str]) -> Path:
    """A 1-D ``--vary`` sweep: the energy column ``energy`` against the varied ``field``.

    "ok" runs are joined by a line; the others are drawn with the horseshoe figures' markers
    (crosses: contact lost, hollow circles: circle partly out of reach, triangles: diverged, on
    the axis floor if they have no energy).
    Written atomically (PNG).
    """
    fig, ax = _axes()
    ordered = sorted(rows, key=lambda r: r[field])
    finite = [r[energy] for r in ordered if r[energy] is not None]
    floor = min(finite) if finite else 0.0
    ok = [r for r in ordered if r["status"] == "ok" and r[energy] is not None]
    line, = ax.plot([r[field] for r in ok], [r[energy] / 1000.0 for r in ok], "-")
    for r in ordered:
        marker, fill = _STATUS_MARKERS[r["status"]]
        y = floor if r[energy] is None else r[energy]
        ax.plot([r[field]], [y / 1000.0], marker, color=line.get_color(),
                markerfacecolor=line.get_color() if fill == "full" else "none", markersize=6)
    ax.plot([], [], "x", color="k", label="contact lost (excluded)")
    ax.plot([], [], "o", color="k", markerfacecolor="none", label="circle partly out of reach (excluded)")
    ax.plot([], [], "v", color="k", markerfacecolor="none", label="diverged (excluded)")
    ax.set_xlabel(field)
    ax.set_ylabel(ENERGY_LABELS[energy])
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def plot_map(rows: Sequence[dict[str, Any]], *, fields: tuple[str, str], energy: str, title: str,
             path: str | os.PathLike[str]) -> Path:
    """A 2-D ``--vary`` sweep: the energy column ``energy`` as a map over ``fields`` (rows of
    the map: the first field, columns: the second), one cell per grid point; runs that are not
    "ok" are blank cells with their marker, the least energy of the "ok" runs a star. Written
    atomically (PNG)."""
    import numpy as np

    fig, ax = _axes()
    ys, xs = (sorted({r[f] for r in rows}) for f in fields)
    z = np.full((len(ys), len(xs)), np.nan)
    for r in rows:
        i, j = ys.index(r[fields[0]]), xs.index(r[fields[1]])
        if r["status"] == "ok" and r[energy] is not None:
            z[i, j] = r[energy] / 1000.0
        else:
            ax.plot([j], [i], _STATUS_MARKERS[r["status"]][0], color="k", markersize=8)
    image = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
    fig.colorbar(image, ax=ax, label=ENERGY_LABELS[energy])
    if np.isfinite(z).any():
        i, j = np.unravel_index(np.nanargmin(z), z.shape)
        ax.plot([j], [i], "*", color="w", markeredgecolor="k", markersize=14, label="least energy (ok runs)")
        ax.legend(fontsize=7, loc="best")
    ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
    ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
    ax.set_xlabel(fields[1])
    ax.set_ylabel(fields[0])
    ax.set_title(title)
    return _save(fig, path)
