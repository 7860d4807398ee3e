"""Cost of ``bracemj render`` of a recorded run against MuJoCo's bare Renderer, in one run.

    python benchmarks/bench_render.py [--duration 10] [--fps 30] [--width 640] [--height 480] [--repeats 3]

The paper's case is simulated once and saved (``Result.save``). "bare" is ``mujoco.Renderer``
drawing and reading back the clip's frames' states (q into MjData, ``mj_forward``,
``update_scene``, ``render``, which also flips the picture as bracemj's frames are) at the same
size with the same quality flags and free camera in this process, with its default rasterizer
threads; no overlays, no encoder. Against it, timed interleaved, median of ``--repeats`` (the
machine may be shared, so the ratios are the figures to compare; goal <= 1.0, bar <= 1.3):

- "command": ``python -m bracemj render --from DIR`` as a new process, start-up (Python, imports,
  the OpenGL probe, the workers, ffmpeg) included;
- "render()": :func:`bracemj.view.render.render` of the saved run in this process (probe done, modules
  loaded), with the default workers and with ``workers=1``;
- "per frame": render()'s time from its first frame to its last, per frame (the steady state,
  start-up excluded: ``(render_s - first_frame_s) / (frames - 1)``), against bare's per frame.

The CPU time of each render() (this process and its children: workers and ffmpeg) is printed too:
divided by the CPUs it is the shortest wall time any spreading of that work could reach.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from bracemj.core import compat
from bracemj.core.case import paper_case
from bracemj.core.model import build_model
from bracemj.engine.simulate import simulate
from bracemj.view.gl import gl_backend, resolve_quality
from bracemj.view.render import frame_count, frame_samples, render


def bare(q_rad: np.ndarray, *, model: mujoco.MjModel, camera: mujoco.MjvCamera, width: int, height: int,
         quality) -> float:
    """Wall time [s] of drawing and reading back each posture of ``q_rad`` (frames, nq) with a bare Renderer."""
    compat.prepare_offscreen(model, width=width, height=height, samples=quality.samples)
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


def _cpu_s() -> float:
    """CPU time [s] used so far by this process and its ended children."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))


def _timed(fn):
    """(what ``fn()`` returns, its wall time [s], its CPU time [s])."""
    c0, t0 = _cpu_s(), time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t0, _cpu_s() - c0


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
    size = dict(fps=args.fps, width=args.width, height=args.height)
    cli_size = [f"--{k}={v:g}" for k, v in size.items()]
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        case = paper_case().replace(duration_s=args.duration)
        result = simulate(case)
        result.save(run)
        out = Path(tmp) / "clip.mp4"
        report = render(source=run, out=out, **size)  # warm-up: probe, first context, ffmpeg
        frames = frame_count(args.duration, args.fps)
        times = np.arange(frames) / args.fps
        q = result.series["q_rad"][frame_samples(result.series["t_s"], times)]
        model = build_model(case).model
        camera = report.framing.apply(mujoco.MjvCamera())
        quality = resolve_quality("auto", backend)
        command = [sys.executable, "-m", "bracemj", "render", "--from", str(run), "--out", str(out), *cli_size]
        timings = {key: [] for key in ("bare", "command", "render", "serial")}
        cpu = {key: [] for key in ("render", "serial")}
        steady = []
        for _ in range(args.repeats):
            timings["bare"].append(bare(q, model=model, camera=camera, width=args.width, height=args.height,
                                        quality=quality))
            timings["command"].append(_timed(lambda: subprocess.run(command, check=True, capture_output=True))[1])
            for key, workers in (("render", None), ("serial", 1)):
                done, wall, used = _timed(lambda w=workers: render(source=run, out=out, workers=w, **size))
                timings[key].append(wall)
                cpu[key].append(used)
                if workers is None:
                    steady.append((done.render_s - done.first_frame_s) / (frames - 1))
        med = {key: statistics.median(v) for key, v in timings.items()}
        cpus = {key: statistics.median(v) for key, v in cpu.items()}
        b = med["bare"]
        ncpu = os.cpu_count() or 1
        workers = report.workers
        print(f"OpenGL {backend.name}: {backend.renderer}; quality {quality.name}; {ncpu} CPUs; "
              f"load {os.getloadavg()[0]:.2f}")
        print(f"{args.duration:g} s clip, {frames} frames of {args.width}x{args.height} at {args.fps:g} fps, "
              f"median of {args.repeats}")
        print(f"  bare Renderer, one process        {b:7.3f} s  ({b / frames * 1e3:5.1f} ms/frame)")
        rows = (("bracemj render --from DIR", "command"), (f"render(), {workers} workers", "render"),
                ("render(), workers=1", "serial"))
        for label, key in rows:
            extra = f", CPU {cpus[key]:6.3f} s" if key in cpus else ""
            print(f"  {label:<33s}{med[key]:7.3f} s  ratio {med[key] / b:5.2f}{extra}")
        per_frame = statistics.median(steady)
        print(f"  per frame, {workers} workers: {per_frame * 1e3:5.1f} ms, ratio {per_frame / (b / frames):5.2f}")
        print(f"  ratio command / bare {med['command'] / b:.2f}  (goal <= 1.0, bar <= 1.3); render()'s CPU "
              f"/ {ncpu} CPUs / bare {cpus['render'] / ncpu / b:.2f} (the least any spreading could reach)")


if __name__ == "__main__":
    main()
