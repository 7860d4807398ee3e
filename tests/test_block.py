"""The compiled block of steps (bracemj.engine.block) against the step-by-step Python path of the
run driver: the same records and summaries bit for bit, the same errors at the same step and time.

The Python path is the driver's own: it takes it whenever a probe other than the recorder has a
per-step hook (here a no-op ``after_step``), or where :func:`bracemj.engine.block.applies` says
no (patched here to say no)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from bracemj.core.case import load_case, paper_case
from bracemj.core.model import build_model
from bracemj.engine import block, driver
from bracemj.engine.loop import CHECK_EVERY_STEPS, ClosedLoop
from bracemj.engine.simulate import StepRows, simulate
from bracemj.errors import ControllabilityLost, SimulationDiverged

#: A posture of the paper's arm with links 1 and 2 upright: the elbow on joint 1's axis, so no
#: joint moves it along the table's normal and rank(B) = 0 < p = 1 (tests/test_controller.py).
UPRIGHT_RAD = (np.pi / 2, 0.0, -np.pi / 2, 0.0)


class _PerStep:
    """A probe with a per-step hook that does nothing: the driver then steps in Python."""

    def after_step(self, k: int) -> None:
        pass


def _python_path(monkeypatch) -> None:
    monkeypatch.setattr(block, "applies", lambda loop: False)


def _driver(case, *, per_step: bool) -> tuple[driver.Driver, StepRows]:
    loop = ClosedLoop(build_model(case), case)
    rows = StepRows(loop, block=driver.BLOCK_STEPS)
    probes = (rows, _PerStep()) if per_step else (rows,)
    return driver.Driver(loop, probes=probes), rows


def _same(a, b) -> None:
    """Equal bit for bit (NaN where NaN), dicts and arrays alike."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    else:
        np.testing.assert_array_equal(a, b, strict=True)


def _summary(result) -> dict:
    d = result.summary.to_dict()
    d.pop("wall_time_s")
    return d


@pytest.mark.parametrize("case", [
    paper_case().replace(duration_s=2.5),                     # blocks of 1000, 1000, 500 steps
    paper_case().replace(duration_s=0.5, braced=False),       # the free arm: p = 0, nothing braced recorded
    load_case("six-link-two-braces").replace(duration_s=1.2),  # two braces
    load_case("pusher").replace(duration_s=1.2),              # joint limits and dry friction: Eq. 1's joint-side rows
], ids=["paper", "free", "six-link", "pusher"])
@pytest.mark.filterwarnings("ignore::bracemj.errors.ContactLostWarning")   # (six-link: a 1 ms lift, both paths)
def test_block_and_step_by_step_give_the_same_run(case, monkeypatch):
    assert block.applies(ClosedLoop(build_model(case), case))
    compiled = simulate(case)
    _python_path(monkeypatch)
    stepped = simulate(case)
    _same(_summary(compiled), _summary(stepped))
    _same(compiled.series, stepped.series)


def test_the_recorder_buffers_are_the_same_after_each_block():
    """Rows, currents, sensors and applied torques of each block, compiled and stepped, bit for bit;
    blocks of uneven lengths (the checks fall at the run's every CHECK_EVERY_STEPS-th step)."""
    case = paper_case().replace(duration_s=0.2)
    (fast, fast_rows), (slow, slow_rows) = _driver(case, per_step=False), _driver(case, per_step=True)
    assert fast._compiled is not None and slow._compiled is None
    for count in (7, 13, 1, 25):
        assert fast.advance(count) == slow.advance(count) == count
        _same(fast_rows.rec, slow_rows.rec)
        _same(fast_rows.extra, slow_rows.extra)
        np.testing.assert_array_equal(fast_rows.rows, slow_rows.rows, strict=True)
        np.testing.assert_array_equal(fast.loop.data.qpos, slow.loop.data.qpos, strict=True)
        assert fast.loop.data.time == slow.loop.data.time


def test_a_divergence_inside_a_block_raises_the_same_error(monkeypatch):
    """The gains of tests/test_simulate.py's divergence: MuJoCo warns some steps into a block; both
    paths raise at the same check with the same message and time."""
    case = paper_case().replace(timestep_s=0.01, duration_s=1.0).replace_trajectory(kd_Ns_per_m=1e6)
    errors = []
    for python in (False, True):
        if python:
            _python_path(monkeypatch)
        with pytest.raises(SimulationDiverged) as err:
            simulate(case)
        errors.append(err.value)
    compiled, stepped = errors
    assert str(compiled) == str(stepped)
    assert "The simulation is unstable" in str(compiled)   # MuJoCo's text reached the handler from the C call
    assert (compiled.time_s, compiled.cause) == (stepped.time_s, stepped.cause)
    steps = round(compiled.time_s / case.timestep_s)
    assert steps % CHECK_EVERY_STEPS == 0 and 0 < steps < driver.BLOCK_STEPS   # inside the first block


def test_a_nan_state_between_blocks_raises_at_the_same_check():
    """A NaN position before a block: MuJoCo warns (BADQPOS) and resets the data at the block's first
    step; both paths step on to the next check of the run and raise there."""
    messages = []
    for per_step in (False, True):
        d, _ = _driver(paper_case().replace(duration_s=0.2), per_step=per_step)
        d.advance(3)
        d.loop.data.qpos[0] = np.nan
        with pytest.raises(SimulationDiverged) as err:
            d.advance(50)
        messages.append((str(err.value), err.value.time_s))
    assert messages[0] == messages[1]
    assert "BADQPOS" in messages[0][0]
    assert messages[0][1] == pytest.approx(CHECK_EVERY_STEPS * paper_case().timestep_s)


def test_a_rank_loss_raises_the_same_controllability_lost():
    """The upright posture put in after some steps: the next step's B has rank 0 < p = 1; both paths
    raise at that step (t of its state) with the same message, the steps before it recorded."""
    outcomes = []
    for per_step in (False, True):
        d, rows = _driver(paper_case().replace(duration_s=0.2), per_step=per_step)
        d.advance(12)
        t = d.loop.data.time
        d.loop.data.qpos[:] = UPRIGHT_RAD
        d.loop.data.qvel[:] = 0.0
        with pytest.raises(ControllabilityLost) as err:
            d.advance(20)
        assert err.value.time_s == t and err.value.rank == 0
        outcomes.append((str(err.value), err.value.time_s, d.k, rows.rows.copy(), d.loop.data.ctrl.copy()))
    (m0, t0, k0, r0, c0), (m1, t1, k1, r1, c1) = outcomes
    assert (m0, t0, k0) == (m1, t1, k1) == (m0, t0, 12)
    np.testing.assert_array_equal(r0, r1, strict=True)
    np.testing.assert_array_equal(c0, c1, strict=True)


def test_the_block_is_not_taken_where_the_python_path_is_needed(monkeypatch):
    """Per-step probes other than the recorder, a robot that is not its model, and joint-side
    constraint rows whose counts and forces are not found in mjData keep the step-by-step path."""
    case = paper_case().replace(duration_s=0.05)
    assert _driver(case, per_step=False)[0]._compiled is not None
    assert _driver(case, per_step=True)[0]._compiled is None
    real = paper_case().replace(duration_s=0.05, robust=True)
    assert not block.applies(ClosedLoop(build_model(real), real))
    arm = build_model(case)
    arm.model.jnt_limited[0], arm.model.jnt_range[0] = 1, (-3.0, 3.0)
    assert block.applies(ClosedLoop(arm, case))
    monkeypatch.setattr(block.mjc, "constraint_fields", lambda data: None)
    assert not block.applies(ClosedLoop(arm, case))
    assert block.applies(ClosedLoop(build_model(case), case))   # (no joint-side rows: not asked)


def test_a_divergence_whose_reset_loses_the_rank_is_reported_as_the_divergence():
    """MuJoCo resets a diverged simulation (``mj_resetData``, then the warning's count + 1, the
    time back to 0); where B has no rank in the reset posture, the next law call finds rank 0
    before the next warning check. The error must be the divergence, by the steps taken, not a
    rank loss at the reset's t. The reset is done here as MuJoCo does it, between two blocks, in
    the upright posture (rank 0)."""
    h = paper_case().timestep_s
    for per_step in (False, True):
        d, _ = _driver(paper_case().replace(duration_s=0.2), per_step=per_step)
        d.advance(3)
        data = d.loop.data
        mujoco.mj_resetData(d.loop.arm.model, data)
        data.qpos[:] = UPRIGHT_RAD
        data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number += 1
        with pytest.raises(SimulationDiverged) as err:
            d.advance(50)
        assert "BADQACC" in str(err.value)
        assert err.value.time_s == pytest.approx(3 * h)   # the steps taken; data.time was reset to 0
