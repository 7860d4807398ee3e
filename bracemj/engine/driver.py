"""The one run driver: a :class:`~bracemj.engine.loop.ClosedLoop` stepped in blocks, with probes.

Every user of the single closed loop (:func:`bracemj.engine.simulate.simulate`, the online
runs of :mod:`bracemj.online.run`, validate's trace and the live viewer) steps it here and
differs only in its probes. A probe is any object with some of the hooks

=====================  ======================================================================
``before_step(k)``     before step k (0-based since the start or the last :meth:`Driver.reset`)
``after_step(k)``      after step k: ``loop.record`` and ``loop.data`` hold its results
``after_block(k0, n)`` after the block of steps k0 .. k0 + n - 1 (the driver's check done)
=====================  ======================================================================

called in the order the probes are given. Where the only per-step probe is a recorder that
hands over its buffers (``block_record``, a :class:`~bracemj.engine.block.BlockRecord`, with
``begin()`` giving the row of the next step and ``took(steps)``) and the loop's steps compile
(:func:`bracemj.engine.block.applies`), a block is one compiled call
(:class:`~bracemj.engine.block.CompiledBlock`) with the same steps, records, checks and errors.
The driver checks MuJoCo's warning counters
(:meth:`~bracemj.engine.loop.ClosedLoop.check`) every :data:`~bracemj.engine.loop.CHECK_EVERY_STEPS`
steps, at the end of every block and before it reports a lost rank (MuJoCo resets the data of a
simulation that diverged, and the reset arm has lost its contact), for every user; a probe that
finds the state non-finite raises :class:`~bracemj.errors.SimulationDiverged` itself. A probe
stops a run early by raising :class:`StopRun` from ``after_step`` (the block then ends with that
step) or ``after_block``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from typing import Any

from bracemj.core import compat
from bracemj.engine import block
from bracemj.engine.loop import CHECK_EVERY_STEPS, ClosedLoop
from bracemj.errors import ControllabilityLost

#: Steps per block when the caller names none (a block's buffers are all a recording probe
#: holds beyond its kept samples).
BLOCK_STEPS = 1000

_HOOKS = ("before_step", "after_step", "after_block")


class StopRun(Exception):
    """Raised by a probe to end the run after the current step (not an error)."""


class Driver:
    """A closed loop and its probes, advanced a block at a time.

    Args:
        loop: What steps.
        probes: Objects with any of the hooks ``before_step``, ``after_step``, ``after_block``.
        messages: MuJoCo's warning texts as captured (:func:`bracemj.core.compat.captured_warnings`),
            for the divergence message; None: without its text.

    Attributes:
        loop: The closed loop.
        k: Steps taken since the start or the last :meth:`reset`.
        stopped: Whether a probe raised :class:`StopRun`.
    """

    def __init__(self, loop: ClosedLoop, *, probes: Sequence[Any] = (), messages: list[str] | None = None) -> None:
        self.loop = loop
        self.k = 0
        self.stopped = False
        self._messages = messages
        self._h = loop.case.timestep_s
        self._before, self._after, self._block = ([getattr(p, name) for p in probes if hasattr(p, name)]
                                                  for name in _HOOKS)
        self._recorder, self._compiled = _compiled_block(loop, probes)

    def advance(self, count: int) -> int:
        """Step ``count`` times as one block (fewer if a probe stops the run); return the steps taken.

        Raises:
            SimulationDiverged: MuJoCo warned (checked every ``CHECK_EVERY_STEPS`` steps and at the
                block's end), or a probe found the state non-finite.
            ControllabilityLost: rank(B) fell below p.
        """
        if self._compiled is not None:
            return self._advance_compiled(count)
        loop, h, messages = self.loop, self._h, self._messages
        before, after, step = self._before, self._after, loop.step
        k0 = k = self.k
        try:
            while k < k0 + count:
                for hook in before:
                    hook(k)
                step()
                for hook in after:
                    hook(k)
                k += 1
                if k % CHECK_EVERY_STEPS == 0:
                    loop.check(messages, time_s=k * h)
        except StopRun:
            k += 1
            self.stopped = True
        except ControllabilityLost:
            loop.check(messages, time_s=k * h)   # a divergence MuJoCo reset the data for comes first
            raise
        return self._end_block(k0, k)

    def _advance_compiled(self, count: int) -> int:
        """:meth:`advance` as one compiled call (:class:`~bracemj.engine.block.CompiledBlock`)."""
        k0, rec = self.k, self._recorder
        result = self._compiled.run(k0=k0, i0=rec.begin(), count=count)
        rec.took(result.steps)
        k = k0 + result.steps
        try:
            self.loop.took_steps(result.steps, status=result.status, time_s=result.time_s)
        except ControllabilityLost:
            self.loop.check(self._messages, time_s=k * self._h)   # as in advance
            raise
        if result.warned:
            self.loop.check(self._messages, time_s=k * self._h)
        return self._end_block(k0, k)

    def _end_block(self, k0: int, k: int) -> int:
        """The block k0 .. k - 1 taken: the check at its end and the probes' ``after_block``."""
        self.k = k
        if k > k0:
            self.loop.check(self._messages, time_s=k * self._h)
            try:
                for hook in self._block:
                    hook(k0, k - k0)
            except StopRun:
                self.stopped = True
        return k - k0

    def reset(self) -> None:
        """The loop back to its initial state and the step count to 0."""
        self.loop.reset()
        self.k = 0


def _compiled_block(loop: ClosedLoop, probes: Sequence[Any]) -> tuple[Any, block.CompiledBlock | None]:
    """The recorder among ``probes`` and the compiled block stepping for it, where it applies
    (the module docstring); else (None, None)."""
    recorders = [p for p in probes if hasattr(p, "block_record")]
    per_step = [p for p in probes if hasattr(p, "before_step") or hasattr(p, "after_step")]
    if len(recorders) != 1 or per_step != recorders or hasattr(recorders[0], "before_step") \
            or not block.applies(loop):
        return None, None
    rec = recorders[0]
    return rec, block.CompiledBlock(loop, record=rec.block_record, check_every=CHECK_EVERY_STEPS)


@contextlib.contextmanager
def driving(loop: ClosedLoop, *, probes: Sequence[Any] = ()) -> Iterator[Driver]:
    """A :class:`Driver` with MuJoCo's warnings captured for its divergence messages."""
    with compat.captured_warnings() as messages:
        yield Driver(loop, probes=probes, messages=messages)


def run(loop: ClosedLoop, steps: int, *, probes: Sequence[Any] = (), block_steps: int = BLOCK_STEPS) -> float:
    """Step ``loop`` ``steps`` times in blocks of ``block_steps`` with ``probes``.

    Args:
        loop: What steps.
        steps: Steps to take (fewer if a probe raises :class:`StopRun`).
        probes: See :class:`Driver`.
        block_steps: Steps per block (the last one may be shorter).

    Returns:
        The wall time of the stepping [s].

    Raises:
        SimulationDiverged, ControllabilityLost: See :meth:`Driver.advance`.
    """
    with driving(loop, probes=probes) as driver:
        wall0 = time.perf_counter()
        while driver.k < steps and not driver.stopped:
            driver.advance(min(block_steps, steps - driver.k))
        return time.perf_counter() - wall0
