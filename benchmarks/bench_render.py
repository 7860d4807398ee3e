"""Cost of a rendered clip against the same simulation without rendering, in one process.

    python benchmarks/bench_render.py [--duration 10] [--fps 30] [--width 640] [--height 480] [--repeats 3]

"simulate" is :func:`bracemj.simulate.simulate` of the paper's case; "render" is
:func:`bracemj.render.render` of the same case end to end (its own simulation, drawing, encoding, writing the MP4). The
OpenGL probe and the first context are paid once in a warm-up, outside the timings. Both are
timed interleaved, median of ``--repeats``; the machine may be shared, so the ratio is the
figure to compare. Then the cost of one 640x480 frame (drawing, overlays, readback, encoding)
for each quality preset on the renderer found.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from bracemj.case import paper_case
from bracemj.render import QUALITIES, gl_backend, render
from bracemj.simulate import simulate


def main() -> None:
    parser = argparse.ArgumentParser(description="rendered clip vs bare simulation, same case and process",
                                     allow_abbrev=False)
    parser.add_argument("--duration", type=float, default=10.0, help="clip length = simulated time [s]")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    backend = gl_backend()
    case = paper_case().replace(duration_s=args.duration)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "clip.mp4"
        size = dict(fps=args.fps, width=args.width, height=args.height)
        render(case.replace(duration_s=0.2), out=out, **size)  # warm-up: probe, first context, ffmpeg
        sim, ren, frames = [], [], 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            simulate(case)
            sim.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            report = render(case, out=out, **size)
            ren.append(time.perf_counter() - t0)
            frames = report.frames
        s, r = statistics.median(sim), statistics.median(ren)
        print(f"OpenGL {backend.name}: {backend.renderer}; default quality {report.quality.name}")
        print(f"{args.duration:g} s clip, {frames} frames of {args.width}x{args.height} at {args.fps:g} fps, "
              f"median of {args.repeats}")
        print(f"  simulate() alone      {s:7.3f} s")
        print(f"  render() end to end   {r:7.3f} s  ({(r - s) / frames * 1e3:5.1f} ms/frame beyond the simulation)")
        print(f"  ratio render / simulate {r / s:.2f}")
        short = case.replace(duration_s=2.0)
        print(f"per-frame cost by quality ({args.width}x{args.height}, 2 s clips, drawing + encoding):")
        for name in QUALITIES:
            rep = render(short, out=out, quality=name, **size)
            print(f"  {name:7s} {rep.render_s / rep.frames * 1e3:6.1f} ms/frame")


if __name__ == "__main__":
    main()
