"""Run every check family once for one case: the regimes are recorded once and shared between
families."""

from __future__ import annotations

import time

from bracemj.case import Case
from bracemj.validate import dynamics, energy_balance, eq1, soft_contact
from bracemj.validate.common import Section


def run_all(case: Case, *, quick: bool) -> tuple[list[Section], float]:
    """All sections of the report and the wall time they took [s].

    Args:
        case: What to validate (its arm, braces, trajectory and targets; each family sets the
            friction and run length it needs).
        quick: Short runs (the tests' setting) instead of the full report's.
    """
    t0 = time.perf_counter()
    traces = eq1.record_regimes(case, quick=quick)
    sections = [
        eq1.run(traces, quick=quick),
        soft_contact.run(traces, quick=quick),
        energy_balance.run(case, quick=quick, traces=traces),
        dynamics.run(case, quick=quick, traces=traces),
    ]
    return sections, time.perf_counter() - t0
