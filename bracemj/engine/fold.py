"""A block of recorded steps folded into the running summary figures in one compiled pass (numba).

:meth:`bracemj.engine.summary.RunningSummary.reduce` hands its block here: the motors' input
energy of each step (:func:`bracemj.core.energy.winding_energy`, the formula of ``step_energy``,
compiled), the steps after 3 s, the extrema, when each brace's contact was first made and first
lost and for how many steps it was lost, the least rank of B, and the first step of each run
whose voltage or current is not finite. One pass reads each recorded value once.
:func:`tangential_drift` gives the drift of a block's brace sites.

The sums over a block's steps stay NumPy's ``sum(axis=0)`` in ``reduce`` (NumPy adds a strided
axis in order but a contiguous one pairwise, as a single run's hand error is; a sum written here
would differ from it in the last bits). Extrema propagate NaN as ``np.maximum`` and ``np.minimum``
do. ``tests/test_fold.py`` compares every figure with the NumPy expressions, bit for bit.

Both take contiguous arrays only (the callers copy a strided view), so that one compiled function
of each serves the single run, the batched engine and the online run; :func:`compile_once`
compiles them (or loads them from numba's cache) before a run's clock starts.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numba
import numpy as np

from bracemj.core.energy import winding_energy
from bracemj.core.jit import JIT_OPTIONS, compile_notice

#: :func:`bracemj.core.energy.winding_energy` compiled: the one formula of a step's motor energy.
_winding_energy = numba.njit(**JIT_OPTIONS)(winding_energy)


class Block(NamedTuple):
    """``count`` recorded steps of n runs with nu motors and p braces.

    Attributes:
        volt: The voltage held over each step, (count, n, nu) [V].
        cur: The motors' current, (count + 1, n, nu) [A], row 0 before the block's first step.
        qvel: The joint velocity at each step's start, (count, n, nu) [rad/s].
        err: The hand's error, (count, n) [m].
        found: The contact sensors' found flag, (count, n, p) [-].
        normal: Their normal force, (count, n, p) [N].
        drift: The brace sites' tangential distance from their targets, (count, n, p) [m].
        rank: rank(B), (count, n).
    """

    volt: np.ndarray
    cur: np.ndarray
    qvel: np.ndarray
    err: np.ndarray
    found: np.ndarray
    normal: np.ndarray
    drift: np.ndarray
    rank: np.ndarray


class Motors(NamedTuple):
    """Each run's motors, each (n, nu): R [Ohm], L [H], K [N m/A] and the gear ratio [-]."""

    resistance_ohm: np.ndarray
    inductance_H: np.ndarray
    motorconst_Nm_per_A: np.ndarray
    gear: np.ndarray


class Figures(NamedTuple):
    """The running figures a block is folded into (in/out; those of
    :class:`bracemj.engine.summary.RunningSummary`).

    Attributes:
        err_max: The hand error's max after 3 s, (n,) [m].
        normal_min, normal_max: The normal force's extrema after 3 s, (n, p) [N].
        drift_max: The largest drift, (n, p) [m].
        rank_min: The least rank of B, (n,).
        made, lost_first: The step contact was first made, and first lost after that (-1: not
            yet), (n, p + 1): per brace, then column p for "every brace touching".
        lost_steps, lost_late_steps: Steps without contact after it was made, all and after
            3 s, (n, p + 1).
    """

    err_max: np.ndarray
    normal_min: np.ndarray
    normal_max: np.ndarray
    drift_max: np.ndarray
    rank_min: np.ndarray
    made: np.ndarray
    lost_first: np.ndarray
    lost_steps: np.ndarray
    lost_late_steps: np.ndarray


class Folded(NamedTuple):
    """What a fold writes besides the figures.

    Attributes:
        late: Whether each step is after 3 s, (count,) bool.
        energy: Each motor's input energy in each step, (count, n, nu) [J].
        normal: The normal forces, 0 where a sensor found no contact, (count, n, p) [N].
        counted: A brace's contact lost at a step after 3 s, (count, n, p) bool.
        first_bad: The first step of the block whose voltage or current is not finite, -1
            where none, (n,).
    """

    late: np.ndarray
    energy: np.ndarray
    normal: np.ndarray
    counted: np.ndarray
    first_bad: np.ndarray


@numba.njit(**JIT_OPTIONS)
def fold_block(block, motors, h, k0, late_from_s, fig, out):  # pragma: no cover - compiled
    """Fold a :class:`Block` into the :class:`Figures` ``fig``, writing :class:`Folded` ``out``.

    Args:
        block, motors: See :class:`Block`, :class:`Motors`.
        h: Time step [s].
        k0: Steps of the run before the block.
        late_from_s: A step at time (k0 + k) h of at least this is after 3 s [s].
        fig, out: See :class:`Figures`, :class:`Folded`.

    Returns:
        (the block's steps after 3 s, whether any contact loss is ``counted``).
    """
    b, m = block, motors
    count, n, nu = b.volt.shape
    p = b.found.shape[2]
    late = out.late
    late_steps = 0
    for k in range(count):
        late[k] = (k0 + k) * h >= late_from_s
        late_steps += late[k]
    any_counted = False
    touching = np.empty(p + 1, dtype=np.bool_)
    for r in range(n):
        out.first_bad[r] = -1
        for k in range(count):
            finite = True
            for j in range(nu):
                out.energy[k, r, j] = _winding_energy(
                    b.volt[k, r, j], b.cur[k, r, j], b.cur[k + 1, r, j], b.qvel[k, r, j], m.resistance_ohm[r, j],
                    m.inductance_H[r, j], m.motorconst_Nm_per_A[r, j], m.gear[r, j], h)
                finite = finite and np.isfinite(b.volt[k, r, j]) and np.isfinite(b.cur[k + 1, r, j])
            if not finite and out.first_bad[r] < 0:
                out.first_bad[r] = k
            touching[p] = True
            for i in range(p):
                f = b.normal[k, r, i] if b.found[k, r, i] > 0 else 0.0
                out.normal[k, r, i] = f
                touching[i] = f > 0.0
                touching[p] = touching[p] and touching[i]
                fig.drift_max[r, i] = _most(fig.drift_max[r, i], b.drift[k, r, i])
                if late[k]:
                    fig.normal_min[r, i] = _least(fig.normal_min[r, i], f)
                    fig.normal_max[r, i] = _most(fig.normal_max[r, i], f)
            for c in range(p + 1):
                if touching[c] and fig.made[r, c] < 0:
                    fig.made[r, c] = k0 + k
                lost = not touching[c] and fig.made[r, c] >= 0
                if lost:
                    if fig.lost_first[r, c] < 0:
                        fig.lost_first[r, c] = k0 + k
                    fig.lost_steps[r, c] += 1
                    fig.lost_late_steps[r, c] += late[k]
                if c < p:
                    out.counted[k, r, c] = lost and late[k]
                    any_counted = any_counted or out.counted[k, r, c]
            if late[k]:
                fig.err_max[r] = _most(fig.err_max[r], b.err[k, r])
            if p and b.rank[k, r] < fig.rank_min[r]:
                fig.rank_min[r] = b.rank[k, r]
    return late_steps, any_counted


@numba.njit(**JIT_OPTIONS)
def tangential_drift(pos, target, normal, out):  # pragma: no cover - compiled
    """Each brace site's distance from its target along the surface [m]: the offset with its
    component along the target's normal removed, in the order of operations of NumPy's
    ``norm(off - sum(off * n, axis=-1) n, axis=-1)``.

    Args:
        pos: The sites' positions, (count, n, p, 3) [m].
        target: Their targets, (n, p, 3) [m].
        normal: The surface's unit normal at each target, (n, p, 3) [-].
        out: (count, n, p) [m].
    """
    off = np.empty(3)
    for k in range(pos.shape[0]):
        for r in range(pos.shape[1]):
            for i in range(pos.shape[2]):
                along = 0.0
                for c in range(3):
                    off[c] = pos[k, r, i, c] - target[r, i, c]
                    along += off[c] * normal[r, i, c]
                sq = 0.0
                for c in range(3):
                    t = off[c] - along * normal[r, i, c]
                    sq += t * t
                out[k, r, i] = np.sqrt(sq)


@functools.cache
def compile_once() -> None:
    """Compile :func:`fold_block` and :func:`tangential_drift` for their contiguous arguments, or
    load them from numba's cache (once a process; a :class:`~bracemj.core.jit.CompileNotice` says
    when they compiled)."""
    z = np.zeros
    with compile_notice(fold_block, tangential_drift, what="the summary's block fold"):
        runs, steps, ints = z((0, 1, 1)), z((0, 1)), z((1, 2), dtype=np.int64)
        fold_block(Block(runs, z((1, 1, 1)), runs, steps, runs, runs, runs, z((0, 1), dtype=np.int64)),
                   Motors(*(z((1, 1)) for _ in Motors._fields)), 1.0, 0, 0.0,
                   Figures(z(1), z((1, 1)), z((1, 1)), z((1, 1)), z(1, dtype=np.int64), ints, ints, ints, ints),
                   Folded(z(0, dtype=np.bool_), runs, runs, z((0, 1, 1), dtype=np.bool_), z(1, dtype=np.int64)))
        tangential_drift(z((0, 1, 1, 3)), z((1, 1, 3)), z((1, 1, 3)), z((0, 1, 1)))


@numba.njit(**JIT_OPTIONS)
def _most(a, b):  # pragma: no cover - compiled
    """``np.maximum(a, b)``: NaN if either is NaN."""
    return b if (b != b or b > a) else a


@numba.njit(**JIT_OPTIONS)
def _least(a, b):  # pragma: no cover - compiled
    """``np.minimum(a, b)``: NaN if either is NaN."""
    return b if (b != b or b < a) else a
