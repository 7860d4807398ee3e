"""The compiled block fold (bracemj.engine.fold) against the NumPy expressions of the same figures.

The reference below is the summary's arithmetic written with NumPy's array operations (energy by
:func:`bracemj.core.energy.step_energy`, sums of a block by ``sum(axis=0)``, extrema by
``np.maximum`` / ``np.minimum``, the first step of an event by ``argmax``). The fold evaluates the
same expressions in the same order of operations (and leaves the sums to NumPy), so every figure
must agree exactly (``array_equal``, NaN where NaN), not to a tolerance: for a batch of runs and
for a single run, whose hand error NumPy sums pairwise.
"""

from __future__ import annotations

import numpy as np
import pytest

from bracemj.core.case import SETTLE_TIME_S
from bracemj.core.energy import step_energy
from bracemj.engine import fold
from bracemj.engine.summary import RunningSummary

H = 0.01          # [s]: 3 s is step 300
NU, P = 3, 2


def _reference(acc: dict, rec: dict, *, k0: int, count: int, motor: fold.Motors) -> tuple[np.ndarray, np.ndarray]:
    """The figures folded with NumPy's array operations (the summary's definitions)."""
    e = step_energy(voltage_V=rec["volt"][:count], current_before_A=rec["cur"][:count],
                    current_after_A=rec["cur"][1:count + 1], joint_velocity_rad_per_s=rec["qvel"][:count],
                    resistance_ohm=motor.resistance_ohm[None], inductance_H=motor.inductance_H[None],
                    motorconst_Nm_per_A=motor.motorconst_Nm_per_A[None], gear=motor.gear[None], timestep_s=H)
    acc["energy"] += e.sum(axis=0)
    late = (k0 + np.arange(count)) * H >= SETTLE_TIME_S - 0.5 * H
    normal = np.where(rec["found"][:count] > 0, rec["normal"][:count], 0.0)
    if late.any():
        acc["energy_late"] += e[late].sum(axis=0)
        err = rec["err"][:count][late]
        acc["err_max"] = np.maximum(acc["err_max"], err.max(axis=0))
        acc["err_sq"] += (err * err).sum(axis=0)
        acc["normal_sum"] += normal[late].sum(axis=0)
        acc["normal_min"] = np.minimum(acc["normal_min"], normal[late].min(axis=0))
        acc["normal_max"] = np.maximum(acc["normal_max"], normal[late].max(axis=0))
        acc["late_steps"] += int(late.sum())
    per_brace = normal > 0.0
    touching = np.concatenate([per_brace, per_brace.all(axis=2, keepdims=True)], axis=2)
    steps = k0 + np.arange(count)[:, None, None]
    first_touch = np.where(touching.any(axis=0), k0 + np.argmax(touching, axis=0), -1)
    acc["made"] = np.where((acc["made"] < 0) & (first_touch >= 0), first_touch, acc["made"])
    lost = (~touching) & (acc["made"] >= 0) & (steps >= acc["made"])
    first_lost = np.where(lost.any(axis=0), k0 + np.argmax(lost, axis=0), -1)
    acc["lost_first"] = np.where((acc["lost_first"] < 0) & (first_lost >= 0), first_lost, acc["lost_first"])
    acc["lost_steps"] += lost.sum(axis=0)
    acc["lost_late_steps"] += lost[late].sum(axis=0)
    acc["drift_max"] = np.maximum(acc["drift_max"], rec["drift"][:count].max(axis=0))
    acc["rank_min"] = np.minimum(acc["rank_min"], rec["rank"][:count].min(axis=0))
    bad = ~(np.isfinite(rec["volt"][:count]).all(axis=2) & np.isfinite(rec["cur"][1:count + 1]).all(axis=2))
    for s in np.flatnonzero(bad.any(axis=0) & ~acc["diverged"]):
        acc["diverged"][s] = True
        acc["diverged_s"][s] = float((k0 + np.argmax(bad[:, s])) * H)
    return e, normal


def _block(rng: np.random.Generator, count: int, *, n: int, scale: float) -> dict[str, np.ndarray]:
    """A block of steps with contact made and lost, energies of mixed magnitude and sign (run 0
    never touches, run 1 always does)."""
    rec = {"volt": rng.normal(0.0, 12.0, (count, n, NU)) * rng.choice([1e-6, 1.0, 1e3], (count, n, NU)),
           "cur": rng.normal(0.0, 2.0, (count + 1, n, NU)), "qvel": rng.normal(0.0, 3.0, (count, n, NU)),
           "err": np.abs(rng.normal(0.0, scale, (count, n))),
           "found": (rng.random((count, n, P)) < 0.8).astype(float),
           "normal": np.abs(rng.normal(15.0, 5.0, (count, n, P))) * (rng.random((count, n, P)) < 0.9),
           "drift": np.abs(rng.normal(0.0, 1e-3, (count, n, P))), "rank": rng.integers(0, P + 1, (count, n))}
    rec["found"][:, 0] = 0.0
    rec["normal"][:, 1:2] = 20.0
    rec["found"][:, 1:2] = 1.0
    return rec


@pytest.mark.parametrize("n", [5, 1])
def test_the_fold_gives_numpys_figures_bit_for_bit_across_blocks_and_the_3_s_boundary(n: int) -> None:
    rng = np.random.default_rng(7)
    motor = fold.Motors(*(rng.uniform(0.1, 3.0, (n, NU)) for _ in fold.Motors._fields))
    running = RunningSummary(n=n, nu=NU, p=P, h=H)
    names = [*fold.Figures._fields, "energy", "energy_late", "err_sq", "normal_sum", "late_steps", "diverged",
             "diverged_s"]
    ref = {name: np.array(getattr(running, name), copy=True) for name in names}
    ref["late_steps"] = 0
    k0 = 0
    for count in (120, 100, 97, 1, 64):   # the blocks straddle step 300 (t = 3 s)
        rec = _block(rng, count, n=n, scale=1e-2)
        if k0 == 220 and n > 3:
            rec["volt"][5, 3, 1] = np.nan   # run 3 turns non-finite at step 225
            rec["err"][90, 2] = np.nan       # a NaN hand error after 3 s propagates into the max
        e_ref, normal_ref = _reference(ref, rec, k0=k0, count=count, motor=motor)
        e, normal = running.reduce(rec, k0=k0, count=count, motor=motor)
        assert np.array_equal(e, e_ref, equal_nan=True)
        assert np.array_equal(normal, normal_ref)
        k0 += count
    for name in names:
        assert np.array_equal(np.asarray(getattr(running, name)), np.asarray(ref[name]), equal_nan=True), name
    assert (running.made[0] == -1).all() and running.late_steps == 382 - 300
    if n > 3:
        assert running.diverged_cause[3] == "non-finite state" and running.diverged_s[3] == 225 * H
        assert np.isnan(running.err_max[2]) and np.isfinite(running.err_max[4])
        assert (running.lost_steps[1] == 0).all() and (running.lost_steps[2] > 0).all()


@pytest.mark.parametrize("p", [0, 1])
def test_a_block_before_3_s_leaves_the_late_figures_and_p_0_counts_the_run_as_touching(p: int) -> None:
    rng = np.random.default_rng(p)
    motor = fold.Motors(*(np.ones((2, 1)) for _ in fold.Motors._fields))
    running = RunningSummary(n=2, nu=1, p=p, h=H)
    z = np.zeros
    rec = {"volt": rng.normal(size=(10, 2, 1)), "cur": rng.normal(size=(11, 2, 1)), "qvel": z((10, 2, 1)),
           "err": z((10, 2)), "found": np.ones((10, 2, p)), "normal": np.ones((10, 2, p)), "drift": z((10, 2, p)),
           "rank": z((10, 2), dtype=int)}
    running.reduce(rec, k0=0, count=10, motor=motor)
    assert running.late_steps == 0 and (running.energy_late == 0.0).all() and (running.err_max == -np.inf).all()
    assert (running.made[:, p] == 0).all() and (running.lost_steps == 0).all()
    assert (running.rank_min == (0 if p else np.iinfo(int).max)).all()


def test_the_drift_is_numpys_offset_without_its_normal_part_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    n = 5
    pos = rng.normal(0.0, 0.5, (40, n, P, 3))
    target = rng.normal(0.0, 0.5, (n, P, 3))
    normal = rng.normal(size=(n, P, 3))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    off = pos - target
    expected = np.linalg.norm(off - np.sum(off * normal, axis=-1, keepdims=True) * normal, axis=-1)
    out = np.empty((40, n, P))
    fold.tangential_drift(pos, target, normal, out)
    assert np.array_equal(out, expected)
    # and the geometry: an offset along the normal alone is no drift, one across it is all drift
    along = target + 0.3 * normal
    fold.tangential_drift(along[None], target, normal, out[:1])
    assert np.allclose(out[0], 0.0, atol=1e-15)
    across = rng.normal(size=(n, P, 3))
    across -= np.sum(across * normal, axis=-1, keepdims=True) * normal
    fold.tangential_drift((target + across)[None], target, normal, out[:1])
    assert np.allclose(out[0], np.linalg.norm(across, axis=-1), rtol=1e-14)
