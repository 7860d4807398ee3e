"""Run every check family once: the regimes are recorded once and shared between families."""

from __future__ import annotations

import time

from bracemj.validate import dynamics, energy_balance, eq1, soft_contact
from bracemj.validate.common import Section


def run_all(*, quick: bool) -> tuple[list[Section], float]:
    """All sections of the report and the wall time they took [s].

    Args:
        quick: Short runs (the tests' setting) instead of the full report's.
    """
    t0 = time.perf_counter()
    traces = eq1.record_regimes(quick=quick)
    sections = [
        eq1.run(quick=quick, traces=traces),
        soft_contact.run(quick=quick, traces={k: traces[k] for k in ("frictionless", "sticking")}),
        energy_balance.run(quick=quick),
        dynamics.run(quick=quick, trace=traces["sticking"]),
    ]
    return sections, time.perf_counter() - t0
