"""``bracemj simulate`` with ``--brace-optimizer`` and/or ``--load-schedule``: the online run's
command-line handler."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from bracemj.cli.text import fmt, fmt_point, warnings_to_stderr
from bracemj.cli.text import format_summary as _human
from bracemj.core.case import Case
from bracemj.errors import CaseError
from bracemj.online.load_schedule import parse_load_schedule
from bracemj.online.run import METHODS, OnlineSettings, check_brace, run_online


def run_simulate_online(args, *, case: Case, out_dir: Path) -> int:
    """``bracemj simulate`` with ``--brace-optimizer`` and/or ``--load-schedule``: validate,
    run, write ``summary.json`` (with ``brace_optimizer``), ``online.json``, ``timeseries.npz``.

    Raises:
        CaseError: A bad schedule or method, or a case the optimizer cannot move (exit 2,
            before any work).
    """
    schedule = None if args.load_schedule is None else parse_load_schedule(args.load_schedule)
    method = args.brace_optimizer
    if method is not None:
        if method not in METHODS:
            raise CaseError(f"--brace-optimizer must be one of {', '.join(METHODS)}, got {method!r}")
        check_brace(case, OnlineSettings().brace)
    if args.record_every < 1:
        raise CaseError(f"--record-every must be >= 1, got {args.record_every}")
    if schedule is not None and schedule.times_s[-1] >= case.duration_s:
        sys.stderr.write(f"bracemj: warning: --load-schedule switches at {schedule.times_s[-1]:g} s, not before the "
                         f"end of the run ({case.duration_s:g} s)\n")
    with warnings_to_stderr():
        result = run_online(case, optimizer=method, schedule=schedule, record_every=args.record_every)
    out = result.save(out_dir)
    if args.json:
        print(json.dumps(result.summary_dict(), indent=2))
        return 0
    bo, rep = result.brace_optimizer, result.report
    print(_human(result.summary))
    known = [e for e in bo["load_estimate_kg"] if e is not None]
    targets = bo["final_brace_target_m"]  # every brace's, (p, 3)
    print(f"  brace optimizer {bo['method']}: final target{'s' if len(targets) > 1 else ''} "
          f"{', '.join(fmt_point(t) for t in targets)}, "
          f"{len(rep['moves'])} moves, {len(rep['decisions'])} decisions"
          + (f", {failed_candidates(rep)}" if bo["method"] == "lookahead" else ""))
    periods = bo["energy_per_period_J"]
    if periods:
        print(f"  energy per period       first {fmt(periods[0], 'J')}, last {fmt(periods[-1], 'J')} "
              f"({len(periods)} periods)")
    if known:
        print(f"  load estimate           last {fmt(known[-1], 'kg')} ({len(known)} estimates)")
    for mv in rep["moves"]:
        print(f"  move {fmt(mv['t_start_s'])}-{fmt(mv['t_end_s'], 's')} {fmt_point(mv['from_m'])} -> "
              f"{fmt_point(mv['to_m'])}: hand error max {fmt(mv['hand_error_max_m'], 'm')}, "
              f"contact lost {fmt(mv['contact_lost_s'], 's')}")
    print(f"  optimizer {fmt(bo['optimizer_wall_s'], 's')} wall, realtime ratio {fmt(bo['realtime_ratio'])}")
    print(f"  wrote {out / 'summary.json'}, {out / 'online.json'} and {out / 'timeseries.npz'}")
    return 0


def failed_candidates(report: dict) -> str:
    """``N failed look-ahead candidates`` with the count of each reason, e.g. ``2 failed
    look-ahead candidates (2 contact lost in the measured period)``, from the online report."""
    reasons = report["failed_candidate_reasons"]
    why = ", ".join(f"{count} {reason}" for reason, count in sorted(reasons.items(), key=lambda kv: -kv[1]))
    return f"{report['failed_candidates']} failed look-ahead candidates" + (f" ({why})" if why else "")
