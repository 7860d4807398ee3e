"""Offscreen video: frame count, size, content, motion, the force arrow, errors."""

from __future__ import annotations

import ctypes.util
import math
import os
import subprocess
import sys

import mediapy
import numpy as np
import pytest

from bracemj import overlay
from bracemj.model import build_model
from bracemj.render import (
    GLBackend,
    RenderError,
    configure_ffmpeg,
    frame_count,
    gl_backend,
    render,
    resolve_quality,
)
from bracemj.scenario import Scenario

# One short compare clip, checked frame by frame. 320 x 240 panels keep it fast; the
# quality is fixed to "low" (black background, no skybox) so that colours are predictable.
DURATION_S, FPS, W, H = 1.0, 30.0, 320, 240
#: Rows at the top that hold the text overlay (MuJoCo's 100 % font is about 15 px high).
TEXT_ROWS = 30
#: A pixel "changed" between two frames when a channel moved by more than this (8-bit
#: levels): well above H.264 noise at qp 20, far below the link-to-background contrast.
CHANGE_LEVELS = 25


@pytest.fixture(scope="module")
def backend() -> GLBackend:
    try:
        return gl_backend()
    except RenderError as exc:
        pytest.skip(f"no OpenGL for offscreen rendering here: {exc}")


@pytest.fixture(scope="module")
def clip(backend, tmp_path_factory):
    out = tmp_path_factory.mktemp("render")
    report = render(Scenario(duration_s=DURATION_S), out=out / "arm.mp4", fps=FPS, width=W, height=H,
                    compare=True, frames_dir=out / "frames", quality="low")
    configure_ffmpeg()
    video = mediapy.read_video(report.path)
    stills = np.stack([mediapy.read_image(out / "frames" / f"frame_{j:05d}.png") for j in range(report.frames)])
    return report, video, stills


def _px_per_m(depth_m: float) -> float:
    """Pixels per metre of the side camera at ``depth_m`` along its view axis."""
    arm = build_model(Scenario())
    cam = arm.model.camera("side")
    return (H / 2) / (depth_m * math.tan(math.radians(float(cam.fovy[0])) / 2))


def _red(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 150) & (g < 70) & (b < 70)


def _blue(img: np.ndarray) -> np.ndarray:
    """The links' pixels (rgb 0.35, 0.45, 0.6 under lighting); nothing else in a "low" frame is blue."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (b > r + 20) & (b > g + 10) & (b > 60)


def test_video_reads_back_with_duration_times_fps_frames_of_the_requested_size(clip):
    report, video, _ = clip
    assert report.frames == round(DURATION_S * FPS) == 30
    assert video.shape == (30, H, 2 * W, 3)
    assert video.dtype == np.uint8
    assert report.path.read_bytes()[4:8] == b"ftyp"  # an MP4 container


def test_every_frame_is_not_blank(clip):
    _, video, _ = clip
    # A blank frame has one colour (std 0); codec noise is a level or two.
    assert video.reshape(len(video), -1).std(axis=1).min() > 10


def test_the_arm_moves_between_frames(clip):
    report, _, stills = clip
    px = _px_per_m(2.6)  # the arm's plane x = 0 is 2.6 m in front of the side camera
    hand = report.results[0].series["hand_m"]
    h = report.results[0].scenario.timestep_s
    step = 3  # frames
    checked = 0
    for j in range(0, report.frames - step):
        k0, k1 = (round(report.frame_times_s[i] / h) for i in (j, j + step))
        moved_px = np.hypot(*(hand[k1] - hand[k0])) * px
        if moved_px < 3.0:
            continue
        a, b = (_blue(s[TEXT_ROWS:, :W]) for s in (stills[j], stills[j + step]))
        # A link whose end moves by >= 3 px sweeps an area of about half that times its
        # length in px (0.5 m ~ 60 px): at least 20 link pixels change.
        assert np.count_nonzero(a ^ b) >= 20, f"frames {j} and {j + step}: the arm did not move"
        checked += 1
    assert checked >= 5  # the hand moves from the centre onto the circle in the first second


def test_decoded_frames_change_where_the_arm_moves(clip):
    _, video, _ = clip
    below_text = video[:, TEXT_ROWS:].astype(int)
    changed = (np.abs(below_text[-1] - below_text[0]) > CHANGE_LEVELS).any(axis=-1)
    assert changed[:, :W].sum() >= 100  # braced panel
    assert changed[:, W:].sum() >= 100  # free panel


def test_force_arrow_present_when_braced_and_absent_when_free(clip):
    report, _, stills = clip
    px = _px_per_m(2.6)
    for j, still in enumerate(stills):
        f_braced, f_free = report.normal_force_N[j]
        assert f_free == 0.0
        assert not _red(still[:, W:]).any(), f"frame {j}: a red arrow in the free panel"
        red = np.count_nonzero(_red(still[:, :W]))
        if f_braced == 0.0:
            assert red == 0, f"frame {j}: an arrow without a contact force"
            continue
        # Projected area of the arrow ~ its length f * scale times its diameter 2 r; the head
        # tapers (less) and overhangs the shaft (more), shading darkens a rim: within 0.5x-1.5x.
        expected = f_braced * overlay.FORCE_ARROW_M_PER_N * 2 * overlay.FORCE_ARROW_RADIUS_M * px**2
        if f_braced >= 5.0:
            assert 0.5 * expected <= red <= 1.5 * expected, (
                f"frame {j}: {red} red px for {f_braced:.1f} N (expected ~{expected:.0f})")
    assert report.normal_force_N[0, 0] == 0.0  # the elbow starts exactly on the table, no force yet
    assert (report.normal_force_N[5:, 0] > 5.0).all()  # the braced elbow pushes after the first 0.15 s


def test_report_matches_the_simulation(clip):
    report, _, _ = clip
    braced, free = report.results
    assert braced.scenario.braced and not free.scenario.braced
    np.testing.assert_array_equal(report.frame_times_s, np.arange(30) / FPS)
    h = braced.scenario.timestep_s
    k = np.round(report.frame_times_s / h).astype(int)
    np.testing.assert_array_equal(report.normal_force_N[:, 0], braced.series["normal_force_N"][k])


def test_frame_count_rounds_down_but_not_below_exact_products():
    assert frame_count(2.0, 30.0) == 60
    assert frame_count(0.7, 30.0) == 21  # 0.7 * 30 = 20.999999999999996 in floating point
    assert frame_count(1.01, 30.0) == 30
    assert frame_count(0.001, 30.0) == 1


def test_auto_quality_follows_the_renderer():
    assert resolve_quality("auto", GLBackend("egl", "llvmpipe (LLVM 15.0.6, 256 bits)")).name == "low"
    assert resolve_quality("auto", GLBackend("egl", "NVIDIA GeForce RTX 3060/PCIe/SSE2")).name == "high"
    assert resolve_quality("medium", GLBackend("egl", "llvmpipe")).samples == 4


def _cli(args: list[str], env: dict[str, str] | None = None, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bracemj", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=120, check=False)


def test_unknown_camera_lists_the_valid_names_and_writes_nothing(tmp_path):
    out = tmp_path / "x.mp4"
    done = _cli(["render", "--duration", "0.1", "--camera", "top", "--out", str(out)])
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert "'top'" in done.stderr and "side" in done.stderr and "oblique" in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("opts", [["--width", "641"], ["--fps", "0"], ["--out", "arm.avi"]])
def test_bad_options_exit_2_with_one_line(tmp_path, opts):
    args = ["render", "--duration", "0.1", "--out", str(tmp_path / "x.mp4"), *opts]
    done = _cli(args, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_no_opengl_says_which_package_to_install(tmp_path):
    # GLFW cannot open a context without a display: the only candidate fails.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    done = _cli(["render", "--duration", "0.1", "--out", str(tmp_path / "x.mp4")], env=env)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert "apt-get install libegl1 libgl1-mesa-dri" in done.stderr and "libosmesa6" in done.stderr
    assert "unset MUJOCO_GL" in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_broken_egl_falls_back_to_osmesa(backend):
    if ctypes.util.find_library("OSMesa") is None:
        pytest.skip("OSMesa is not installed (apt-get install libosmesa6); CI installs it")
    # glvnd finds no EGL vendor library here, so EGL cannot initialize; OSMesa is untouched.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    env["__EGL_VENDOR_LIBRARY_FILENAMES"] = "/nonexistent/egl_vendor.json"
    code = "from bracemj.render import gl_backend; print(gl_backend().name)"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["osmesa"]


def test_cli_render_writes_the_video(backend, tmp_path):
    out = tmp_path / "arm.mp4"
    done = _cli(["render", "--duration", "0.2", "--width", "160", "--height", "120", "--out", str(out)])
    assert done.returncode == 0, done.stderr
    assert "6 frames, 160x120" in done.stdout
    configure_ffmpeg()
    assert mediapy.read_video(out).shape == (6, 120, 160, 3)
    assert [p.name for p in tmp_path.iterdir()] == ["arm.mp4"]  # no temporary file left behind
