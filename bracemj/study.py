"""The initial-value study of Sec. 4.2 (Figs. 5-8): nine initial hand positions, the hand error
e(t) of Eq. 30 and the pairwise distances e_ij(t) of Eq. 31.

.. math::
    e(t) = \\lVert r_{d4}(t) - r_4(t) \\rVert,\\qquad
    e_{ij}(t) = \\lVert r_{4i}(t) - r_{4j}(t) \\rVert \\quad (i < j,\\ 36 \\text{ pairs}).

The paper's Fig. 5 does not give the nine positions numerically; the project's reading uses a
3 x 3 grid of 0.1 m spacing centred on the trajectory centre, numbered in reading order as seen
in the y-z plane: point 1 top left (y_c - 0.1, z_c + 0.1), point 5 the centre, point 9 bottom
right (y_c + 0.1, z_c - 0.1).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from bracemj.atomic import atomic_path, atomic_write_text
from bracemj.errors import ContactLostWarning, ScenarioError
from bracemj.scenario import SETTLE_TIME_S, Scenario
from bracemj.simulate import simulate

#: Spacing of the 3 x 3 grid of initial hand positions [m] (project choice, see module doc).
GRID_SPACING_M = 0.1
#: Points per side of the grid.
GRID_SIDE = 3
#: Digits kept in a start's coordinates, so that 0.9 - 0.1 is 0.8 (starts are scenario inputs).
_DECIMALS = 12

#: R2: max e after 3 s [m]; R3: max e_ij after 3 s [m] (``reported-results.md``).
PAPER_MAX_ERROR_M = 0.019
PAPER_MAX_PAIR_ERROR_M = 5.8e-5


def initial_hand_positions(
    center_m: tuple[float, float], *, spacing_m: float = GRID_SPACING_M
) -> list[tuple[float, float]]:
    """The nine initial hand positions (y, z) [m], numbered 1..9 in reading order (see module doc)."""
    offsets = [(k - (GRID_SIDE - 1) / 2) * spacing_m for k in range(GRID_SIDE)]
    return [(round(center_m[0] + dy, _DECIMALS), round(center_m[1] + dz, _DECIMALS))
            for dz in reversed(offsets) for dy in offsets]


@dataclasses.dataclass(frozen=True)
class InitialValueStudy:
    """Results of :func:`initial_values`.

    Attributes:
        starts_m: The nine initial hand positions (y, z) [m], point i + 1 at index i.
        t_s: Time of each step [s], (steps,).
        hand_m: Hand positions, (9, steps, 2) [m].
        target_m: Target positions, (steps, 2) [m].
        error_m: e(t) of each run, (9, steps) [m].
        pair_error_m: e_ij(t) by pair (i, j), 1-based, i < j, each (steps,) [m].
        statuses: Status of each run ("ok" / "contact-lost").
    """

    starts_m: list[tuple[float, float]]
    t_s: np.ndarray
    hand_m: np.ndarray
    target_m: np.ndarray
    error_m: np.ndarray
    pair_error_m: dict[tuple[int, int], np.ndarray]
    statuses: list[str]

    @property
    def late(self) -> np.ndarray:
        """Mask of the steps at or after 3 s."""
        return self.t_s >= SETTLE_TIME_S - 0.5 * (self.t_s[1] - self.t_s[0])

    def max_error_after_3s_m(self) -> np.ndarray:
        """max e(t) for t >= 3 s per run, (9,) [m]."""
        return self.error_m[:, self.late].max(axis=1)

    def max_pair_error_after_3s_m(self) -> dict[tuple[int, int], float]:
        """max e_ij(t) for t >= 3 s per pair [m]."""
        return {p: float(e[self.late].max()) for p, e in self.pair_error_m.items()}


def initial_values(base: Scenario | None = None) -> InitialValueStudy:
    """Run the nine starts of Sec. 4.2 (braced, the paper's gains, y_d2 = 0.4 m, 30 s).

    Args:
        base: The scenario every run starts from (default: the paper's Sec. 4.1 case); its
            ``hand0_m`` is replaced by each start.

    Raises:
        ScenarioError: A start cannot be reached.
    """
    base = Scenario() if base is None else base
    starts = initial_hand_positions(base.center_m)
    results = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ContactLostWarning)  # reported as the run's status
        for k, start in enumerate(starts, 1):
            try:
                scenario = base.replace(hand0_m=start)
            except ScenarioError as exc:
                raise ScenarioError(f"initial hand position {k} {start} m: {exc}") from None
            results.append(simulate(scenario))
    hand = np.stack([r.series["hand_m"] for r in results])
    target = results[0].series["target_m"]
    pairs = {
        (i + 1, j + 1): np.hypot(*(hand[i] - hand[j]).T)
        for i, j in itertools.combinations(range(len(starts)), 2)
    }
    return InitialValueStudy(
        starts_m=starts,
        t_s=results[0].series["t_s"],
        hand_m=hand,
        target_m=target,
        error_m=np.stack([r.series["hand_error_m"] for r in results]),
        pair_error_m=pairs,
        statuses=[r.summary["status"] for r in results],
    )


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def write_initial_values(study: InitialValueStudy, *, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Figures 5-8 (plus every pair), ``initial_values.md`` and ``initial_values.json`` into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    t = study.t_s

    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    ax.plot(study.target_m[:, 0], study.target_m[:, 1], "-", color="0.6", label="target circle")
    for k, (y, z) in enumerate(study.starts_m, 1):
        ax.plot([y], [z], "o", color="C0")
        ax.annotate(str(k), (y, z), textcoords="offset points", xytext=(4, 4))
    ax.set_aspect("equal")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m]")
    ax.set_title("Fig. 5: initial hand positions")
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, out / "fig05_initial_positions.png"))
    plt.close(fig)

    late = study.late
    e12 = study.pair_error_m[(1, 2)]
    starts = [(t, study.error_m[k], f"start {k + 1}") for k in range(len(study.starts_m))]
    pair_ref = (PAPER_MAX_PAIR_ERROR_M, "paper: 5.8e-5 m after 3 s")
    figures = (
        ("fig06_hand_error.png", starts, "e(t) [m]", "Fig. 6: hand error (Eq. 30)",
         (PAPER_MAX_ERROR_M, "paper: 0.019 m after 3 s"), False),
        ("fig07_e12.png", [(t, e12, None)], "e_12(t) [m]", "Fig. 7: e_12(t) (Eq. 31)", pair_ref, True),
        ("fig08_e12_after_3s.png", [(t[late], e12[late], None)], "e_12(t) [m]", "Fig. 8: e_12(t) after 3 s",
         pair_ref, True),
        ("fig07_08_all_pairs.png", [(t, e, None) for e in study.pair_error_m.values()], "e_ij(t) [m]",
         "e_ij(t) for all 36 pairs", pair_ref, True),
    )
    for name, curves, ylabel, title, reference, log in figures:
        fig, ax = plt.subplots(figsize=(6.4, 4), dpi=120)
        for x, y, label in curves:
            ax.plot(x, y, lw=0.7, label=label)
        ax.axhline(reference[0], color="k", ls=":", lw=1, label=reference[1])
        ax.axvline(SETTLE_TIME_S, color="0.6", lw=0.8)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        files.append(_save(fig, out / name))
        plt.close(fig)

    max_e = study.max_error_after_3s_m()
    max_pair = study.max_pair_error_after_3s_m()
    worst_pair = max(max_pair, key=max_pair.get)
    table = {
        "starts_m": [list(p) for p in study.starts_m],
        "statuses": study.statuses,
        "max_error_after_3s_m": max_e.tolist(),
        "max_error_after_3s_overall_m": float(max_e.max()),
        "paper_max_error_after_3s_m": PAPER_MAX_ERROR_M,
        "max_pair_error_after_3s_m": {f"{i}-{j}": v for (i, j), v in max_pair.items()},
        "max_e12_after_3s_m": max_pair[(1, 2)],
        "max_pair_error_after_3s_overall_m": max_pair[worst_pair],
        "worst_pair": list(worst_pair),
        "paper_max_pair_error_after_3s_m": PAPER_MAX_PAIR_ERROR_M,
    }
    lines = [
        "# Initial-value study (Sec. 4.2, Figs. 5-8)", "",
        "| quantity | ours | paper |", "|---|---|---|",
        f"| max e(t), t >= 3 s, over the 9 starts [m] | {max_e.max():.4g} | {PAPER_MAX_ERROR_M:g} (R2) |",
        f"| max e_12(t), t >= 3 s [m] | {max_pair[(1, 2)]:.3g} | {PAPER_MAX_PAIR_ERROR_M:g} (R3) |",
        f"| max e_ij(t), t >= 3 s, over 36 pairs [m] (pair {worst_pair[0]}-{worst_pair[1]}) | "
        f"{max_pair[worst_pair]:.3g} | {PAPER_MAX_PAIR_ERROR_M:g} (R3, 'the same for every pair') |",
        "", "| start | (y, z) [m] | status | max e after 3 s [m] |", "|---|---|---|---|",
    ]
    for k, ((y, z), status, e) in enumerate(zip(study.starts_m, study.statuses, max_e, strict=True), 1):
        lines.append(f"| {k} | ({y:g}, {z:g}) | {status} | {e:.4g} |")
    files.append(out / "initial_values.md")
    atomic_write_text(files[-1], "\n".join(lines) + "\n")
    files.append(out / "initial_values.json")
    atomic_write_text(files[-1], json.dumps(table, indent=2) + "\n")
    return files
