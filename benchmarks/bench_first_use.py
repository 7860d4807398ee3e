"""First use after an install: the first ``bracemj simulate`` with numba's kernel cache empty.

Every ``__pycache__`` under the imported ``bracemj`` package is removed (numba caches its
compiled kernels there, next to their sources), then, each in a fresh subprocess:

1. ``bracemj simulate --json`` (cold: the law compiles);
2. the same command again (warm: everything loaded from the cache);
3. a small ``bracemj sweep`` (the batched engine after a simulate: it must compile nothing more
   for the law).

For each: wall time [s], the child's user + sys CPU time [s] (the fairer figure on a machine
shared with other jobs), the load average before and after, and numba's compilations as its
event API reports them (``numba.core.event``, kind ``"numba:compile"``): every compiled
function and signature with its inclusive wall and CPU time [s] (a callee's compile happens
inside its caller's), indented by depth, and per function the sums over its signatures.

    python benchmarks/bench_first_use.py [--case paper] [--force-law normal|contact] [--no-sweep]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict

import bracemj

#: The child: records numba's compile events, runs the console script's entry point, writes the
#: events (start [s], wall and CPU time [s], depth, function, signature) to the file named by its
#: first argument.
_CHILD = r"""
import json, pathlib, sys, time
from numba.core import event

stack, done = [], []

class _Listener(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        stack.append((time.perf_counter(), time.process_time(), f"{d.py_func.__module__}.{d.py_func.__qualname__}",
                      ", ".join(str(a) for a in ev.data["args"])))

    def on_end(self, ev):
        start, cpu, name, sig = stack.pop()
        done.append(dict(start=start, wall=time.perf_counter() - start, cpu=time.process_time() - cpu,
                         depth=len(stack), name=name, sig=sig))

event.register("numba:compile", _Listener())
path = pathlib.Path(sys.argv.pop(1))
sys.argv[0] = "bracemj"
from bracemj.__main__ import run
try:
    code = run()
finally:
    path.write_text(json.dumps(done))
raise SystemExit(code)
"""

#: A signature longer than this is cut in the listing [characters].
_SIG_CHARS = 90
#: The sweep after the simulate: two runs of 1 s on the paper's grid axes (its engine, not its figures).
_SWEEP = ("--loads", "0", "--centers-y", "0.3", "--braces", "0.35,0.4", "--forces", "10", "--duration", "1",
          "--no-optimize", "--no-progress")


def clear_cache(package: pathlib.Path) -> int:
    """Remove every ``__pycache__`` under ``package``; returns how many."""
    dirs = [p for p in package.rglob("__pycache__") if p.is_dir()]
    for p in dirs:
        shutil.rmtree(p)
    return len(dirs)


def run_child(args: list[str]) -> dict:
    """``bracemj ARGS`` in a fresh interpreter: wall [s], user + sys CPU [s], load before and
    after, its exit code, stdout and compile events."""
    with tempfile.TemporaryDirectory() as tmp:
        events_path = pathlib.Path(tmp) / "events.json"
        load_before = os.getloadavg()[0]
        usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(events_path), *args], capture_output=True,
                              text=True, check=False)
        wall = time.perf_counter() - t0
        usage1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        events = json.loads(events_path.read_text()) if events_path.exists() else []
    cpu = (usage1.ru_utime - usage0.ru_utime) + (usage1.ru_stime - usage0.ru_stime)
    return dict(args=args, wall=wall, cpu=cpu, load=(load_before, os.getloadavg()[0]), code=proc.returncode,
                stdout=proc.stdout, stderr=proc.stderr, events=events)


def report(title: str, result: dict) -> None:
    """Print one child run: its figures, its compilations (tree, then per function)."""
    events = sorted(result["events"], key=lambda e: e["start"])   # callers first: a callee starts inside
    top = sum(e["wall"] for e in events if e["depth"] == 0)
    top_cpu = sum(e["cpu"] for e in events if e["depth"] == 0)
    print(f"\n== {title}: bracemj {' '.join(result['args'])}")
    print(f"wall {result['wall']:.1f} s, user+sys CPU {result['cpu']:.1f} s, load {result['load'][0]:.2f} -> "
          f"{result['load'][1]:.2f}, exit {result['code']}, numba compiling {top:.1f} s wall, {top_cpu:.1f} s CPU "
          f"({len(events)} compilations)")
    if result["code"]:
        print(result["stderr"].strip())
    if events:
        print("  wall [s] CPU [s]  function(signature), a callee indented under its caller")
    for e in events:
        sig = e["sig"] if len(e["sig"]) <= _SIG_CHARS else e["sig"][:_SIG_CHARS] + "..."
        print(f"  {e['wall']:6.2f} {e['cpu']:6.2f}  {'  ' * e['depth']}{e['name'].removeprefix('bracemj.')}({sig})")
    per: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for e in events:
        per[e["name"]].append((e["wall"], e["cpu"]))
    if per:
        print("  per function (inclusive, summed over its signatures): wall [s], CPU [s], signatures")
        for name, times in sorted(per.items(), key=lambda kv: -sum(w for w, _ in kv[1])):
            print(f"  {sum(w for w, _ in times):6.2f} {sum(c for _, c in times):6.2f}  x{len(times)}  "
                  f"{name.removeprefix('bracemj.')}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--case", default="paper", help="the case to simulate (default: paper)")
    parser.add_argument("--force-law", choices=("normal", "contact"), default=None,
                        help="every brace's force law (default: the case's)")
    parser.add_argument("--no-sweep", action="store_true",
                        help="skip the sweep after the simulate (its grid takes the paper's case's axes)")
    args = parser.parse_args()
    package = pathlib.Path(bracemj.__file__).parent
    simulate = ["simulate", "--json", "--case", args.case]
    if args.force_law:
        simulate += ["--force-law", args.force_law]
    print(f"bracemj from {package}; removed {clear_cache(package)} __pycache__ folders")
    cold = run_child(simulate)
    report("cold (empty cache)", cold)
    if cold["code"] == 0:
        print(f"  energy_J {json.loads(cold['stdout'])['energy_J']!r}")
    report("warm", run_child(simulate))
    if not args.no_sweep:
        with tempfile.TemporaryDirectory() as out:
            report("sweep after the simulate", run_child(["sweep", "--case", args.case, *_SWEEP, "--out", out]))


if __name__ == "__main__":
    main()
