"""``bracemj render`` (offscreen video) and ``bracemj view`` (interactive viewer)."""

from __future__ import annotations

import argparse
import warnings

from bracemj.cli import add_case_arguments, case_from_args


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bracemj render`` and ``bracemj view``."""
    from bracemj.render import AUTO_CAMERA, DEFAULT_CAMERA, QUALITY_CHOICES

    p = subparsers.add_parser(
        "render", allow_abbrev=False, help="simulate and write an H.264 MP4 (offscreen, no display needed)",
        description="Simulate a case and write its video: target circle, hand trail, one force arrow per brace "
                    "and a text line (t, E_sum, f_n) over the arm.",
    )
    add_case_arguments(p)
    p.add_argument("--out", required=True, metavar="FILE.mp4", help="the video to write")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    p.add_argument("--width", type=int, default=640, metavar="PX", help="width of one panel, even (default 640)")
    p.add_argument("--height", type=int, default=480, metavar="PX", help="height, even (default 480)")
    p.add_argument("--camera", default=None, metavar="NAME",
                   help=f"a camera of the case's MJCF, or '{AUTO_CAMERA}' to frame the arm and the target circle "
                        f"(default: '{DEFAULT_CAMERA}' if the MJCF has it, else {AUTO_CAMERA})")
    p.add_argument("--compare", action="store_true",
                   help="braced (left) and free (right) side by side, one time base, the braced case's surfaces "
                        "as ghosts in the free panel; the video is 2 x width wide")
    p.add_argument("--frames", metavar="DIR", help="also write every frame as DIR/frame_00000.png, ...")
    p.add_argument("--quality", choices=QUALITY_CHOICES, default="auto",
                   help="high: shadows, 4x MSAA, reflection; medium: 4x MSAA; low: none of them, no skybox; "
                        "auto (default): low on a software renderer (Mesa llvmpipe), else high")
    p.set_defaults(run=run_render)

    v = subparsers.add_parser(
        "view", allow_abbrev=False, help="watch the controller run live in MuJoCo's viewer (needs a display)",
        description="Run the controller in real time in mujoco.viewer for --duration of simulated time (then "
                    "the picture holds). Keys: Space pause/resume, F8 reset, F9 toggle bracing. On macOS start "
                    "it with 'mjpython -m bracemj view'.",
    )
    add_case_arguments(v)
    v.add_argument("--wall-time", type=float, default=None, metavar="S",
                   help="close the viewer after S seconds of wall time (default: when the window is closed)")
    v.set_defaults(run=run_view)


def run_render(args: argparse.Namespace) -> int:
    """``bracemj render``: simulate, draw, encode; print what was written."""
    from bracemj.errors import ContactLostWarning
    from bracemj.render import render

    case = case_from_args(args)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ContactLostWarning)
        report = render(case, out=args.out, fps=args.fps, width=args.width, height=args.height,
                        camera=args.camera, compare=args.compare, frames_dir=args.frames, quality=args.quality)
    for w in caught:
        print(f"  note: {w.message}")
    print(f"wrote {report.path}: {report.frames} frames, {report.width}x{report.height} at {report.fps:g} fps "
          f"(OpenGL {report.backend.name}: {report.backend.renderer}; quality {report.quality.name}; "
          f"camera {report.camera})")
    print(f"  simulation {report.simulate_s:.2f} s, drawing and encoding {report.render_s:.2f} s wall time")
    if args.frames:
        print(f"  frames in {args.frames}/frame_00000.png ...")
    return 0


def run_view(args: argparse.Namespace) -> int:
    """``bracemj view``: the live viewer until the window closes (or ``--wall-time``)."""
    from bracemj.viewer import view

    case = case_from_args(args)
    summary = view(case, wall_time_s=args.wall_time)
    print(f"viewer closed at t = {summary.sim_time_s:.3f} s simulated after {summary.wall_time_s:.2f} s wall time "
          f"({summary.steps} steps)")
    return 0
