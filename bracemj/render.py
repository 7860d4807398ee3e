"""Offscreen video of a run: MuJoCo's ``Renderer`` draws, mediapy encodes H.264 with the
ffmpeg that imageio-ffmpeg ships (so ``pip install`` alone suffices).

How frames are made: simulate first, then replay. :func:`bracemj.simulate.simulate` runs the
closed loop at its own step h and records every step; frame j shows the recorded state at
t_j = j / fps (step k = round(t_j / h)): q goes into an MjData, ``mj_forward`` places the
bodies, the Renderer draws and the overlays (:mod:`bracemj.overlay`) are added. So the video
shows exactly the run whose figures ``bracemj simulate`` reports (E_sum and f_n are the
recorded values, not recomputed), physics and frame rate are independent, ``--compare`` has
one time base for both runs, and this module holds no physics.

OpenGL: on a headless Linux box MuJoCo needs ``MUJOCO_GL=egl`` or ``osmesa``.
:func:`gl_backend` tries the candidates (the user's ``MUJOCO_GL`` alone if set; else EGL
then OSMesa on headless Linux) each in a fresh Python process, so a broken driver cannot
take this process down, and uses the first that opens a context.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.atomic import atomic_path
from bracemj.errors import BracemjError
from bracemj.model import Arm, build_model
from bracemj.overlay import (
    TRAIL_SPACING_S,
    OverlayState,
    Trail,
    add_overlays,
    add_text_label,
    circle_points,
    text_line,
)
from bracemj.scenario import Scenario
from bracemj.simulate import Result, simulate
from bracemj.trajectory import Circle

#: Substrings of ``GL_RENDERER`` (lower case) that mark a CPU rasterizer.
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software")
#: What to install when no backend works (Debian/Ubuntu package names).
INSTALL_HINT = ("install Mesa's EGL ('sudo apt-get install libegl1 libgl1-mesa-dri' on Debian/Ubuntu) "
                "or OSMesa ('sudo apt-get install libosmesa6')")
#: Largest frame side accepted [px].
MAX_SIDE_PX = 4096
#: Font of the text overlay: MuJoCo's 150 % font costs about 7 ms a frame on llvmpipe, 100 % about 1 ms.
TEXT_FONT = mujoco.mjtFontScale.mjFONTSCALE_100
#: H.264 quantizer (mediapy's default for <= 640x480; lower is better and larger).
VIDEO_QP = 20
#: Extra ffmpeg output options: the container is named (the temporary file's suffix is not
#: .mp4), and x264's "veryfast" preset (measured on 300 frames of 640x480: 1.0 s of encoder
#: CPU against 1.3-1.8 s for the default "medium", 15 % more bytes) leaves more of the CPU
#: to a software rasterizer.
FFMPEG_ARGS = ("-f", "mp4", "-preset", "veryfast")
#: Seconds a backend probe may take before it counts as failed.
PROBE_TIMEOUT_S = 60.0


class RenderError(BracemjError):
    """Rendering cannot start: bad option, unknown camera, or no working OpenGL."""


@dataclasses.dataclass(frozen=True)
class Quality:
    """Rendering quality preset.

    Attributes:
        name: Preset name.
        shadows: MuJoCo's shadow mapping.
        samples: Multisampling (MSAA) samples of the offscreen buffer (0 = none).
        reflection: The table's reflection (a second pass over the scene).
        skybox: The gradient skybox (else a black background).
    """

    name: str
    shadows: bool
    samples: int
    reflection: bool
    skybox: bool


#: The presets. ``high`` is MuJoCo's default look; on a CPU rasterizer (Mesa llvmpipe) it
#: costs about eight times ``low`` per frame (README, "Quality and cost").
QUALITIES: dict[str, Quality] = {
    "high": Quality("high", shadows=True, samples=4, reflection=True, skybox=True),
    "medium": Quality("medium", shadows=False, samples=4, reflection=False, skybox=True),
    "low": Quality("low", shadows=False, samples=0, reflection=False, skybox=False),
}
#: What ``--quality`` accepts; ``auto`` is ``low`` on a software renderer, else ``high``.
QUALITY_CHOICES = ("auto", *QUALITIES)


@dataclasses.dataclass(frozen=True)
class GLBackend:
    """The OpenGL backend in use.

    Attributes:
        name: The ``MUJOCO_GL`` value (``egl``, ``osmesa``, ``glfw``, ``cgl``).
        renderer: The driver's ``GL_RENDERER`` string.
    """

    name: str
    renderer: str

    @property
    def software(self) -> bool:
        """Whether the renderer rasterizes on the CPU (Mesa llvmpipe and kin)."""
        return any(s in self.renderer.lower() for s in SOFTWARE_RENDERERS)


_PROBE = "from bracemj import mjcompat; print(mjcompat.gl_renderer_name())"


def _candidates() -> tuple[str, ...]:
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested:
        return (requested,)
    if sys.platform.startswith("linux"):
        has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        return ("egl", "glfw", "osmesa") if has_display else ("egl", "osmesa")
    if sys.platform == "darwin":
        return ("cgl", "glfw")
    return ("glfw",)


def _probe(name: str) -> str:
    """GL_RENDERER from a fresh Python process with ``MUJOCO_GL=name``; raises RuntimeError."""
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}  # the backend sets its own
    env["MUJOCO_GL"] = name
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=PROBE_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"no context within {PROBE_TIMEOUT_S:g} s") from None
    if done.returncode != 0:
        lines = [ln for ln in done.stderr.strip().splitlines() if ln.strip()]
        raise RuntimeError(lines[-1] if lines else f"exit code {done.returncode}")
    return done.stdout.strip().splitlines()[-1]


@functools.cache
def gl_backend() -> GLBackend:
    """Find a working OpenGL backend (once per process) and make the Renderer use it.

    Also sets ``MUJOCO_GL`` in this process's environment, so child processes agree.

    Raises:
        RenderError: No candidate works; the message names each failure and the system
            package that provides the backend.
    """
    failures = []
    for name in _candidates():
        try:
            renderer = _probe(name)
            mjcompat.use_gl_backend(name)
        except (RuntimeError, ImportError) as exc:
            failures.append(f"MUJOCO_GL={name}: {exc}")
            continue
        os.environ["MUJOCO_GL"] = name
        return GLBackend(name, renderer)
    unset = ", or unset MUJOCO_GL to let bracemj try EGL, then OSMesa" if "MUJOCO_GL" in os.environ else ""
    raise RenderError(f"no OpenGL for offscreen rendering ({'; '.join(failures)}); {INSTALL_HINT}{unset}")


def resolve_quality(name: str, backend: GLBackend) -> Quality:
    """The preset for ``name`` (``auto``: ``low`` on a software renderer, else ``high``).

    Raises:
        RenderError: Unknown name.
    """
    if name == "auto":
        return QUALITIES["low" if backend.software else "high"]
    if name not in QUALITIES:
        raise RenderError(f"unknown quality {name!r}; valid: {', '.join(QUALITY_CHOICES)}")
    return QUALITIES[name]


def configure_ffmpeg() -> str:
    """Point mediapy at imageio-ffmpeg's ffmpeg and return its path."""
    import imageio_ffmpeg
    import mediapy

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    mediapy.set_ffmpeg(exe)
    return exe


def frame_count(duration_s: float, fps: float) -> int:
    """Number of frames of a clip: duration x fps, rounded down (frames at t = j / fps < T)."""
    x = duration_s * fps
    n = round(x) if math.isclose(x, round(x), rel_tol=1e-9, abs_tol=0.0) else math.floor(x)
    return max(1, n)


def camera_names(arm: Arm) -> list[str]:
    """Names of the model's cameras."""
    m = arm.model
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]


def camera_id(arm: Arm, name: str) -> int:
    """Id of the camera ``name``.

    Raises:
        RenderError: No such camera; the message lists the valid names.
    """
    i = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if i < 0:
        raise RenderError(f"no camera named {name!r}; valid cameras: {', '.join(camera_names(arm))}")
    return i


class _Replay:
    """One recorded run drawn frame by frame into its own Renderer."""

    def __init__(self, arm: Arm, result: Result, renderer: mujoco.Renderer, *, camera: int,
                 quality: Quality) -> None:
        self.arm, self.result, self.renderer, self.camera = arm, result, renderer, camera
        self.data = mujoco.MjData(arm.model)
        sc = result.scenario
        self.circle_m = circle_points(Circle.from_scenario(sc))
        self.trail = Trail(window_s=sc.period_s, spacing_s=TRAIL_SPACING_S)
        self._trail_k = 0  # next recorded step offered to the trail
        s = result.series
        self._q, self._hand, self._elbow = s["q_rad"], s["hand_m"], s["elbow_m"]
        self._target, self._force = s["target_m"], s["normal_force_N"]
        # Energy up to the start of step k (the series holds it at each step's end).
        total = s["energy_J"].sum(axis=1)
        self._energy = np.concatenate([[0.0], total[:-1]])
        self._h = sc.timestep_s
        self._trail_every = max(1, round(TRAIL_SPACING_S / self._h))
        flags = renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = quality.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = quality.reflection
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = quality.skybox
        self._aspect = renderer.width / renderer.height
        self._fovy = float(arm.model.cam_fovy[camera])

    def state(self, t_s: float) -> tuple[int, OverlayState]:
        """The recorded step at ``t_s`` and what the overlays show there."""
        k = min(round(t_s / self._h), len(self._q) - 1)
        st = OverlayState(
            t_s=k * self._h, braced=self.result.scenario.braced, target_m=tuple(self._target[k]),
            elbow_m=tuple(self._elbow[k]), normal_force_N=float(self._force[k]), energy_J=float(self._energy[k]),
        )
        return k, st

    def draw(self, t_s: float, out: np.ndarray) -> OverlayState:
        """Render the frame at ``t_s`` into ``out`` (height, width, 3) uint8."""
        k, st = self.state(t_s)
        m, d = self.arm.model, self.data
        d.qpos[:] = self._q[k]
        mujoco.mj_forward(m, d)
        # The trail takes the recorded hand every TRAIL_SPACING_S up to this frame, whatever the frame rate.
        i = self._trail_k
        while i <= k:
            self.trail.add(i * self._h, *self._hand[i])
            i += self._trail_every
        self._trail_k = i
        r = self.renderer
        r.update_scene(d, camera=self.camera)
        add_overlays(r.scene, circle_m=self.circle_m, trail=self.trail, state=st)
        add_text_label(r.scene, text=text_line(st), camera_pos=d.cam_xpos[self.camera],
                       camera_mat=d.cam_xmat[self.camera], fovy_deg=self._fovy, aspect=self._aspect)
        r.render(out=out)
        return st


@dataclasses.dataclass(frozen=True)
class RenderReport:
    """What :func:`render` produced.

    Attributes:
        path: The MP4 written.
        frames: Number of frames.
        width: Video width [px] (twice the panel width with ``compare``).
        height: Video height [px].
        fps: Frame rate [1/s].
        backend: The OpenGL backend used.
        quality: The quality preset used.
        results: The simulated runs, one per panel (braced first with ``compare``).
        frame_times_s: (frames,) time shown by each frame [s].
        normal_force_N: (frames, panels) normal force drawn by each frame's arrow [N].
        simulate_s: Wall time of the simulations [s].
        render_s: Wall time of drawing and encoding the frames [s].
    """

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    backend: GLBackend
    quality: Quality
    results: tuple[Result, ...]
    frame_times_s: np.ndarray
    normal_force_N: np.ndarray
    simulate_s: float
    render_s: float


def _check_size(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 2 <= value <= MAX_SIDE_PX or value % 2:
        raise RenderError(f"{name} must be an even number of pixels in [2, {MAX_SIDE_PX}] (H.264 needs even "
                          f"sizes), got {value!r}")
    return value


def _check_options(*, out: Path, fps: float, width: int, height: int, quality: str) -> None:
    if out.suffix.lower() != ".mp4":
        raise RenderError(f"the video is H.264 MP4: give --out a .mp4 name, got {str(out)!r}")
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise RenderError(f"fps must be a positive number, got {fps!r}")
    _check_size("width", width)
    _check_size("height", height)
    if quality not in QUALITY_CHOICES:
        raise RenderError(f"unknown quality {quality!r}; valid: {', '.join(QUALITY_CHOICES)}")


def _write_png(path: Path, image: np.ndarray) -> None:
    import mediapy

    with atomic_path(path) as tmp:
        mediapy.write_image(tmp, image, fmt="png")


def render(
    scenario: Scenario | None = None,
    *,
    out: str | os.PathLike[str],
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
    camera: str = "side",
    compare: bool = False,
    frames_dir: str | os.PathLike[str] | None = None,
    quality: str = "auto",
) -> RenderReport:
    """Simulate ``scenario`` and write its video.

    Args:
        scenario: What to run (default: the paper's braced case); its duration is the clip's.
        out: The ``.mp4`` to write (atomically: a reader never sees a partial file).
        fps: Frame rate [1/s]; frames show t = j / fps, j = 0 .. frame_count - 1.
        width: Width of one panel [px], even.
        height: Height [px], even.
        camera: A camera of ``mjcf/scene.xml`` (``side``, ``oblique``).
        compare: Two panels side by side, the scenario braced (left) and free (right), on
            one time base; the video is then ``2 * width`` wide.
        frames_dir: Also write every frame as ``frame_00000.png``, ... into this folder.
        quality: A key of :data:`QUALITIES` or ``auto``.

    Returns:
        The :class:`RenderReport`.

    Raises:
        RenderError: Bad option, unknown camera (nothing is simulated or written), or no
            working OpenGL.
        SimulationDiverged: A run diverged.
    """
    import mediapy

    scenario = Scenario() if scenario is None else scenario
    out = Path(out)
    _check_options(out=out, fps=fps, width=width, height=height, quality=quality)
    scenarios = [scenario.replace(braced=True), scenario.replace(braced=False)] if compare else [scenario]
    arms = [build_model(sc) for sc in scenarios]
    cam = camera_id(arms[0], camera)
    folders = [out.parent] + ([] if frames_dir is None else [Path(frames_dir)])
    for folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RenderError(f"cannot create the folder {str(folder)!r}: {exc.strerror}; choose another") from None
    backend = gl_backend()
    preset = resolve_quality(quality, backend)
    configure_ffmpeg()

    t0 = time.perf_counter()
    results = [simulate(sc, arm=arm) for sc, arm in zip(scenarios, arms, strict=True)]
    t1 = time.perf_counter()

    n = frame_count(scenario.duration_s, fps)
    times = np.arange(n) / fps
    forces = np.zeros((n, len(arms)))
    frame = np.empty((height, width * len(arms), 3), np.uint8)
    panels = [np.empty((height, width, 3), np.uint8) for _ in arms]
    for arm in arms:
        mjcompat.prepare_offscreen(arm.model, width=width, height=height, samples=preset.samples)
    with contextlib.ExitStack() as stack:
        replays = [
            _Replay(arm, res, stack.enter_context(mujoco.Renderer(arm.model, height, width, font_scale=TEXT_FONT)),
                    camera=cam, quality=preset)
            for arm, res in zip(arms, results, strict=True)
        ]
        tmp = stack.enter_context(atomic_path(out))
        writer = stack.enter_context(mediapy.VideoWriter(tmp, shape=(height, width * len(arms)), fps=fps,
                                                         codec="h264", qp=VIDEO_QP, ffmpeg_args=FFMPEG_ARGS))
        for j, t in enumerate(times):
            for i, (rep, panel) in enumerate(zip(replays, panels, strict=True)):
                forces[j, i] = rep.draw(float(t), panel).normal_force_N
                frame[:, i * width:(i + 1) * width] = panel
            writer.add_image(frame)
            if frames_dir is not None:
                _write_png(folders[1] / f"frame_{j:05d}.png", frame)
    t2 = time.perf_counter()
    return RenderReport(
        path=out, frames=n, width=width * len(arms), height=height, fps=fps, backend=backend, quality=preset,
        results=tuple(results), frame_times_s=times, normal_force_N=forces, simulate_s=t1 - t0, render_s=t2 - t1,
    )

