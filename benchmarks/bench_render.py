"""Cost of ``bracemj render`` of a recorded run against MuJoCo's bare Renderer, in one run.

    python benchmarks/bench_render.py [--duration 10] [--fps 30] [--width 640] [--height 480] [--repeats 3]

The paper's case is simulated once and saved (``Result.save``). "render" is
:func:`bracemj.render.render` of that saved run (``bracemj render --from DIR``: drawing, overlays,
read-back, encoding, writing the MP4); "bare" is ``mujoco.Renderer`` drawing and reading back the
same frames' states (q into MjData, ``mj_forward``, ``update_scene``, ``render``) with the same
quality flags in this process, no overlays, no encoder. The OpenGL probe and the first context are
paid once in a warm-up, outside the timings. Both are timed interleaved, median of ``--repeats``;
the machine may be shared, so the ratio is the figure to compare (issue 12: goal <= 1.0, bar <= 1.3).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.case import paper_case
from bracemj.model import build_model
from bracemj.render import frame_count, frame_samples, gl_backend, render, resolve_quality
from bracemj.simulate import simulate


def bare(q_rad: np.ndarray, *, model: mujoco.MjModel, camera: mujoco.MjvCamera, width: int, height: int,
         quality) -> float:
    """Wall time [s] of drawing and reading back each posture of ``q_rad`` (frames, nq) with a bare Renderer."""
    mjcompat.prepare_offscreen(model, width=width, height=height, samples=quality.samples)
    data = mujoco.MjData(model)
    out = np.empty((height, width, 3), np.uint8)
    with mujoco.Renderer(model, height, width) as r:
        flags = r.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = quality.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = quality.reflection
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = quality.skybox
        t0 = time.perf_counter()
        for q in q_rad:
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            r.update_scene(data, camera=camera)
            r.render(out=out)
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description="bracemj render --from DIR vs bare Renderer, same frames",
                                     allow_abbrev=False)
    parser.add_argument("--duration", type=float, default=10.0, help="clip length = simulated time [s]")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    backend = gl_backend()
    case = paper_case().replace(duration_s=args.duration)
    size = dict(fps=args.fps, width=args.width, height=args.height)
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        result = simulate(case)
        result.save(run)
        out = Path(tmp) / "clip.mp4"
        report = render(source=run, out=out, **size)  # warm-up: probe, first context, ffmpeg
        times = np.arange(frame_count(args.duration, args.fps)) / args.fps
        q = result.series["q_rad"][frame_samples(result.series["t_s"], times)]
        model = build_model(case).model
        camera = report.framing.apply(mujoco.MjvCamera())
        quality = resolve_quality("auto", backend)
        ren, bar = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            report = render(source=run, out=out, **size)
            ren.append(time.perf_counter() - t0)
            bar.append(bare(q, model=model, camera=camera, width=args.width, height=args.height, quality=quality))
        r, b = statistics.median(ren), statistics.median(bar)
        n = report.frames
        print(f"OpenGL {backend.name}: {backend.renderer}; quality {quality.name}")
        print(f"{args.duration:g} s clip, {n} frames of {args.width}x{args.height} at {args.fps:g} fps, "
              f"median of {args.repeats}")
        print(f"  bare Renderer, one process   {b:7.3f} s  ({b / n * 1e3:5.1f} ms/frame)")
        print(f"  bracemj render --from DIR    {r:7.3f} s  ({r / n * 1e3:5.1f} ms/frame)")
        print(f"  ratio render / bare {r / b:.2f}  (goal <= 1.0, bar <= 1.3)")


if __name__ == "__main__":
    main()
