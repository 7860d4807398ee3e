"""A block of the ideal single run's steps in one compiled call (numba): per step ``mj_step1``,
the law (:func:`bracemj.engine.kernels_step.control_step`), ``mj_step2`` and the step's record.

The run driver (:class:`bracemj.engine.driver.Driver`) takes this path for a
:class:`~bracemj.engine.loop.ClosedLoop` whose law reads the plant's own data and runs compiled
(no ``[plant]``/``[model]``/``[sensors]``, not robust) when its only per-step probe is a recorder
that hands over its buffers (:class:`BlockRecord`; :class:`bracemj.engine.simulate.StepRows`).
Each step is the Python path's, in its order: ``mj_step1``; the law at ``data.time`` with ``ctrl``
set where rank(B) = p; ``mj_step2``; then the record: the loop's record row (state, command, B,
a, A), the motors' current ``act`` after the step and, with braces, ``sensordata`` and
``qfrc_actuator`` plus the joint-side rows' force (Eq. 1's applied torque, as
:func:`bracemj.core.compat.joint_side_force` computes it). MuJoCo's warning counters are
compared with the loop's every :data:`~bracemj.engine.loop.CHECK_EVERY_STEPS` steps of the run,
as the driver does; the block ends early at a check that finds a warning (:data:`WARNED`) or
at a step whose B lost its rank (:data:`LOST`: after that step's ``mj_step1`` and law, before
its ``mj_step2``, unrecorded), so that the driver raises the error of the Python path at the same
step and time. The MuJoCo calls are C calls (:mod:`bracemj.core.compat_compiled`, which says
what an ``mju_error`` does there).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import numba
import numpy as np

from bracemj.core import compat
from bracemj.core import compat_compiled as mjc
from bracemj.engine.kernels_step import control_step
from bracemj.law import kernels
from bracemj.law.compiled import bind

_JIT = kernels._JIT

#: :func:`run_block`'s status: every step taken.
DONE = 0
#: The last step's B lost its rank (the data is after its ``mj_step1``, ``ctrl`` as before it).
LOST = 1
#: MuJoCo's warning counters changed by the check after the last step taken.
WARNED = 2


class BlockRecord(NamedTuple):
    """The buffers one block of steps is recorded into, step i of the block in row i.

    Attributes:
        row: The loop's record row (:attr:`~bracemj.engine.loop.ClosedLoop.record`: the state the
            law read and its command, written by the law) as 8-byte words, (W,) int64 (a view).
        rows: The recorder's rows of that dtype as words, (block, W) int64: row i a copy of ``row``
            after step i (bit for bit, the structured copy of the Python path).
        current: (block + 1, nu) [A]: row i + 1 the motors' current (``act``) after step i.
        sensors: (block, nsensordata): ``sensordata`` after each step (with braces).
        applied: (block, nu) [N m]: ``qfrc_actuator`` after each step (with braces).
    """

    row: np.ndarray
    rows: np.ndarray
    current: np.ndarray
    sensors: np.ndarray
    applied: np.ndarray


def words(records: np.ndarray) -> np.ndarray:
    """A structured array of n records (every field 8 bytes) as its 8-byte words, (n, W) int64 (a view)."""
    return records.view(np.int64).reshape(len(records), -1)


class MjArrays(NamedTuple):
    """The MjData arrays a step's record reads beyond the law's, and the warning counters.

    Attributes:
        act: (nu,) [A]; sensordata: (nsensordata,); qfrc_actuator: (nv,) [N m].
        warnings: ``warning.number`` (mjNWARNING,), a view of the data; baseline: the loop's counts
            at its last check (mjNWARNING,).
        constraint: Where ``ne``, ``nf``, ``nl``, ``nefc`` and ``efc_force`` are in the data
            (:class:`~bracemj.core.compat_compiled.ConstraintFields`), (2,) int64, for Eq. 1's
            joint-side force; empty: the model has no joint-side rows.
        side: (nv,) [N m]: the joint-side force of the last step (a scratch).
    """

    act: np.ndarray
    sensordata: np.ndarray
    qfrc_actuator: np.ndarray
    warnings: np.ndarray
    baseline: np.ndarray
    constraint: np.ndarray
    side: np.ndarray


class BlockResult(NamedTuple):
    """What :func:`run_block` did: ``steps`` taken and recorded, ``status`` (:data:`DONE`,
    :data:`LOST`, :data:`WARNED`) and ``time_s`` [s] of the last state the law ran at."""

    steps: int
    status: int
    time_s: float

    @property
    def warned(self) -> bool:
        """Whether the block ended at a check that found a MuJoCo warning."""
        return self.status == WARNED


@numba.njit(**_JIT)
def run_block(model, data, count, k0, i0, check_every, braced, mj, rec, time_s, layout, arrays, params, gathered,
              out):  # pragma: no cover - compiled
    """Up to ``count`` controlled steps, recorded into rows ``i0 ..`` of ``rec`` (the module); with
    ``count`` = 0 the law alone at ``time_s`` (:func:`bind_control`).

    The one compiled entry point of the law for the engine (numba inlines ``control_step`` here;
    a second entry calling it would compile the law's code a second time).

    Args:
        model, data: The addresses of the MjModel and the MjData (:func:`bracemj.core.compat_compiled.address`).
        count: Steps to take; 0: only ``control_step`` at ``time_s`` on the data as it is (any
            number of runs; ``model``, ``data``, ``mj`` and ``rec`` unread).
        k0: Steps of the run before this block (the warning checks fall where (k0 + steps) % check_every == 0).
        i0: The block buffers' row of the first step.
        check_every: Steps between the checks of the warning counters (0: none, the caller checks).
        braced: Whether to record ``sensordata`` and ``qfrc_actuator`` (p > 0).
        mj: :class:`MjArrays`; rec: :class:`BlockRecord`.
        time_s: t [s] of the law with ``count`` = 0 (a step reads ``data.time`` after its ``mj_step1``).
        layout, arrays, params, gathered, out: :func:`~bracemj.engine.kernels_step.control_step`'s
            (last, so that :func:`bind_control` binds the others once).

    Returns:
        (steps taken, status, t [s] of the law's last state); with ``count`` = 0, (the number of
        runs whose rank(B) < p, :data:`DONE`, ``time_s``).
    """
    m, d = mjc.pointer(model), mjc.pointer(data)
    clock = np.full(1, time_s)
    g, o = gathered, out
    for i in range(max(count, 1)):   # (one call site: numba inlines control_step at every one)
        if count:
            mjc.mj_step1(m, d)
            mjc.mj_get_state(m, d, mjc.pointer(clock.ctypes.data), mjc.STATE_TIME)
        lost = control_step(clock[0], layout, arrays, params, g, o)
        if count == 0:
            return lost, DONE, time_s
        if lost:
            return i, LOST, clock[0]
        mjc.mj_step2(m, d)
        r = i0 + i
        _copy(rec.row, rec.rows[r])
        _copy(mj.act, rec.current[r + 1])
        if braced:
            _copy(mj.sensordata, rec.sensors[r])
            _copy(mj.qfrc_actuator, rec.applied[r])
            if mj.constraint.shape[0]:   # Eq. 1's applied torque: the motors' and the joint-side rows'
                _add_joint_side(m, d, data, mj.constraint, mj.side, rec.applied[r])
        if check_every and (k0 + i + 1) % check_every == 0:
            for w in range(mj.warnings.shape[0]):
                if mj.warnings[w] != mj.baseline[w]:
                    return i + 1, WARNED, clock[0]
    return count, DONE, clock[0]


@numba.njit(**_JIT)
def _add_joint_side(m, d, data, constraint, side, out):  # pragma: no cover - compiled
    """out += the joint-side rows' generalized force [N m], as
    :func:`bracemj.core.compat.joint_side_force` computes it: J^T f over the first ne + nf + nl
    rows (``mj_mulJacTVec`` with the other rows' forces zero)."""
    counts, nv, c = data + constraint[0], side.shape[0], mjc.INT_BYTES
    k = mjc.load_int(counts) + mjc.load_int(counts + c) + mjc.load_int(counts + 2 * c)   # ne + nf + nl
    nefc = mjc.load_int(counts + 3 * c)
    if k == 0:
        for j in range(nv):
            side[j] = 0.0
    else:
        force, rows = np.zeros(nefc), mjc.load_word(data + constraint[1])
        for j in range(k):
            force[j] = mjc.load_double(rows + mjc.NUM_BYTES * j)
        mjc.mj_mul_jac_t_vec(m, d, mjc.pointer(side.ctypes.data), mjc.pointer(force.ctypes.data))
    for j in range(nv):
        out[j] += side[j]


@numba.njit(**_JIT)
def _copy(src, dst):  # pragma: no cover - compiled
    """dst[:] = src for 1-d arrays (no array assignment in compiled code: its error path is slow to compile)."""
    for j in range(src.shape[0]):
        dst[j] = src[j]


class CompiledBlock:
    """A loop's blocks of steps through :func:`run_block`, its arguments bound once.

    Args:
        loop: A loop the block applies to (:func:`applies`).
        record: The recorder's buffers (None: a scratch row, for :meth:`ClosedLoop.step
            <bracemj.engine.loop.ClosedLoop.step>`, whose record is the loop's own).
        check_every: Steps between the checks of MuJoCo's warning counters (0: none).
    """

    def __init__(self, loop, *, record: BlockRecord | None, check_every: int) -> None:
        m, d = loop.arm.model, loop.data
        self._braced = loop.controller.p > 0 and record is not None
        self._loop, self._record, self._check_every = loop, record or _scratch(loop), check_every
        self._addresses = (mjc.address(m), mjc.address(d))
        fields = mjc.constraint_fields(d) if compat.has_joint_side_rows(m) else None
        self._side = (np.zeros(0, dtype=np.int64) if fields is None else np.array(fields, dtype=np.int64),
                      np.zeros(m.nv))
        self._mj = (d.act, d.sensordata, d.qfrc_actuator, d.warning.number)
        self._entry = loop.compiled_entry   # (the one bound for the loop's arguments: binding again costs ~5 ms)
        #: One step into row 0, the arguments bound now (so the warning counts of now: for a block
        #: with ``check_every`` = 0), :func:`run_block`'s plain tuple (a partial: no Python frame per call).
        self.step: Callable[[], tuple[int, int, float]] = functools.partial(
            self._entry, *self._arguments(k0=0, i0=0, count=1))

    def _arguments(self, *, k0: int, i0: int, count: int) -> tuple:
        loop = self._loop
        mj = MjArrays(*self._mj, loop.warning_baseline, *self._side)
        return (*self._addresses, count, k0, i0, self._check_every, self._braced, mj, self._record, 0.0,
                *loop.compiled_step)

    def run(self, *, k0: int, i0: int, count: int) -> BlockResult:
        """Up to ``count`` steps from step ``k0`` of the run, recorded from row ``i0`` of the buffers."""
        return BlockResult(*self._entry(*self._arguments(k0=k0, i0=i0, count=count)))


def _scratch(loop) -> BlockRecord:
    """A one-step :class:`BlockRecord` of ``loop``'s record (nothing braced recorded)."""
    row = words(loop.record)
    m, z = loop.arm.model, np.zeros
    return BlockRecord(row[0], np.zeros_like(row), z((2, m.nu)), z((1, m.nsensordata)), z((1, m.nu)))


def bind_control(layout, arrays, params, gathered, out) -> Callable[..., tuple[int, int, float]]:
    """:func:`~bracemj.engine.kernels_step.control_step` for arguments like these through
    :func:`run_block` (``count`` = 0), bound once (:func:`bracemj.law.compiled.bind`).

    Returns:
        ``control(time_s, layout, arrays, params, gathered, out) -> (lost, DONE, time_s)``: the
        law at t [s] on the data as it is, ``ctrl`` set where rank(B) = p; ``lost`` the number of
        runs whose rank(B) < p (:func:`run_block` with its leading arguments bound: a
        ``functools.partial``, no Python frame per call).
    """
    z = np.zeros
    mj = MjArrays(z(0), z(0), z(0), z(0, dtype=np.int32), z(0, dtype=np.int32), z(0, dtype=np.int64), z(0))
    rec = BlockRecord(z(0, dtype=np.int64), z((0, 0), dtype=np.int64), z((0, 0)), z((0, 0)), z((0, 0)))
    lead = (0, 0, 0, 0, 0, 0, False, mj, rec)
    return functools.partial(bind(run_block, *lead, 0.0, layout, arrays, params, gathered, out), *lead)


def applies(loop) -> bool:
    """Whether a loop's steps can run as a compiled block: the compiled law on the plant's own data
    (:attr:`~bracemj.engine.loop.ClosedLoop.compiled_step`) and, where the model has joint-side
    constraint rows (Eq. 1's applied torque, :func:`bracemj.core.compat.joint_side_force`), their
    counts and forces found in ``mjData`` (:func:`bracemj.core.compat_compiled.constraint_fields`)."""
    return loop.compiled_step is not None and (not compat.has_joint_side_rows(loop.arm.model)
                                               or mjc.constraint_fields(loop.data) is not None)
